//! The golden vectors' side of `docs/protocol.md`: reading the `name = hex` lines of a
//! marked block, and hex both ways. Shared by `borelink-proto`'s frame vectors and
//! `borelink-keys`' signing vectors (included there by path), so the document is read one
//! way.
#![allow(dead_code)]

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn unhex(s: &str) -> Vec<u8> {
    assert!(s.len().is_multiple_of(2), "odd hex length: {s}");
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap_or_else(|_| panic!("bad hex {s}")))
        .collect()
}

/// The `name = hex` lines of the fenced block after `marker` in `docs/protocol.md`.
pub fn documented(marker: &str) -> Vec<(String, String)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/protocol.md");
    let doc = std::fs::read_to_string(path).expect("docs/protocol.md");
    let start = doc
        .find(marker)
        .unwrap_or_else(|| panic!("{marker:?} not in docs/protocol.md"));
    let block = &doc[start..];
    let open = block
        .find("```text\n")
        .expect("a ```text block after the marker")
        + 8;
    let close = block[open..].find("```").expect("the block's end") + open;
    block[open..close]
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|l| {
            let (name, value) = l
                .split_once('=')
                .unwrap_or_else(|| panic!("bad line {l:?}"));
            (name.trim().to_string(), value.trim().to_string())
        })
        .collect()
}
