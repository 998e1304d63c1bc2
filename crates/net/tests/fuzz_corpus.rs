//! Replays the committed fuzz corpus `fuzz/corpus/net_rx` (seeds, kept fuzzer finds, crash
//! reproducers) through the fuzz target's body, `borelink_net::fuzz_entry::net_rx`, on stable as part
//! of `cargo test`. See `docs/fuzzing.md`.

#[test]
fn fuzz_corpus_replays() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/net_rx");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        borelink_net::fuzz_entry::net_rx(&std::fs::read(&path).unwrap());
        n += 1;
    }
    assert!(n > 0, "empty corpus {}", dir.display());
}
