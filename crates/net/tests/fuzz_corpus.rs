//! Replays the committed fuzz corpora `fuzz/corpus/net_rx` and `fuzz/corpus/net_rx_auth`
//! (seeds, kept fuzzer finds, crash reproducers) through the fuzz targets' bodies,
//! `borelink_net::fuzz_entry::net_rx` and `net_rx_auth`, on stable as part of `cargo test`.
//! See `docs/fuzzing.md`.

fn replay(target: &str, body: fn(&[u8])) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        body(&std::fs::read(&path).unwrap());
        n += 1;
    }
    assert!(n > 0, "empty corpus {}", dir.display());
}

#[test]
fn fuzz_corpus_replays() {
    replay("net_rx", borelink_net::fuzz_entry::net_rx);
}

/// The `[auth]` receive path: every corpus input sealed as its claimed senders would.
#[test]
fn fuzz_corpus_replays_with_auth() {
    replay("net_rx_auth", borelink_net::fuzz_entry::net_rx_auth);
}
