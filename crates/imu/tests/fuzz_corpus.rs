//! Replays the committed fuzz corpus `fuzz/corpus/vn100` (seeds, kept fuzzer finds, crash
//! reproducers) through the fuzz target's body, `borelink_imu::fuzz_entry::vn100`, on stable as part
//! of `cargo test`. See `docs/fuzzing.md`.

#[test]
fn fuzz_corpus_replays() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/vn100");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        borelink_imu::fuzz_entry::vn100(&std::fs::read(&path).unwrap());
        n += 1;
    }
    assert!(n > 0, "empty corpus {}", dir.display());
}
