//! Replays the committed fuzz corpus `fuzz/corpus/frame_decoder` (seeds, kept fuzzer finds, crash
//! reproducers) through the fuzz target's body, `borelink_proto::fuzz_entry::frame_decoder`, on stable as part
//! of `cargo test`. See `docs/fuzzing.md`.

#[test]
fn fuzz_corpus_replays() {
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/frame_decoder");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        borelink_proto::fuzz_entry::frame_decoder(&std::fs::read(&path).unwrap());
        n += 1;
    }
    assert!(n > 0, "empty corpus {}", dir.display());
}
