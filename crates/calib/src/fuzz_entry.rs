//! Fuzzing harness body (not a stable API): the function the `fuzz/` target `param_file`
//! calls and the corpus replay test (`tests/fuzz_corpus.rs`) runs every committed corpus file
//! through. See `docs/fuzzing.md`.

use crate::ParamFile;

/// The condition-number limit the harness validates with (the policy default's order).
const MAX_CONDITION: f64 = 1.0e6;

/// Target `param_file`: `data` as the TOML parameter file `solve --output` writes and
/// `push` reads: parse, validate, build the correction 10 °C off the reference; a parsed file must write back and
/// the written text must read again to the same file (compared as TOML text, NaN-safe).
pub fn param_file(data: &[u8]) {
    let Ok(text) = core::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = ParamFile::from_toml_str(text) else {
        return;
    };
    let _ = file.params().is_finite();
    if let Ok(p) = file.validate(MAX_CONDITION) {
        let (m, b) = p.at_temperature(p.ref_temp_c + 10.0);
        let _ = crate::Corrector::new(m, b);
    }
    let written = file
        .to_toml_string()
        .expect("a parsed parameter file writes");
    let again = ParamFile::from_toml_str(&written).expect("a written parameter file reads");
    let rewritten = again
        .to_toml_string()
        .expect("a parsed parameter file writes");
    assert_eq!(
        written, rewritten,
        "parameter file text is not a fixed point"
    );
}
