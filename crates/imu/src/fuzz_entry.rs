//! Fuzzing harness body (not a stable API): the function the `fuzz/` target `vn100` calls and
//! the corpus replay test (`tests/fuzz_corpus.rs`) runs every committed corpus file through.
//! See `docs/fuzzing.md`.

use crate::vectornav::{format_vnimu, parse_line, VnParser};

/// Target `vn100`: `data` as one line body ([`parse_line`]) and as a serial byte stream fed to
/// a [`VnParser`] whole and split at every 5th byte (both must agree). Every parsed
/// measurement is converted to a sample, formatted back as a line and parsed again.
pub fn vn100(data: &[u8]) {
    if let Ok(Some(m)) = parse_line(data) {
        let _ = m.to_sample(0.0);
    }
    let mut whole = VnParser::new();
    let mut a = Vec::new();
    whole.feed(data, &mut a);
    let mut split = VnParser::new();
    let mut b = Vec::new();
    for chunk in data.chunks(5) {
        split.feed(chunk, &mut b);
    }
    assert_eq!(a.len(), b.len(), "results depend on chunking");
    assert_eq!(
        whole.stats(),
        split.stats(),
        "statistics depend on chunking"
    );
    for m in a.into_iter().flatten() {
        let _ = m.to_sample(1.0);
        let line = format_vnimu(&m);
        let mut p = VnParser::new();
        let mut out = Vec::new();
        p.feed(line.as_bytes(), &mut out);
        let _ = out;
    }
}
