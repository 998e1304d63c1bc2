//! Same scenario and seed ⇒ the same report, byte for byte (minus wall_seconds).

mod common;

#[test]
fn one_seed_twice_gives_identical_reports() {
    let sc = common::scenario(common::LOSSY_RANDOM);
    let a = borelink_sim::run(&sc, Some(42)).unwrap();
    let b = borelink_sim::run(&sc, Some(42)).unwrap();
    assert_eq!(a.deterministic_json(), b.deterministic_json());
    assert!(a.events > 1000);
    let c = borelink_sim::run(&sc, Some(43)).unwrap();
    assert_ne!(
        a.deterministic_json(),
        c.deterministic_json(),
        "the seed must matter"
    );
}

#[test]
fn shipped_scenarios_parse() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
    for name in [
        "smoke.toml",
        "lossy-chain.toml",
        "soak.toml",
        "overload.toml",
    ] {
        let sc = borelink_sim::load(&dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(sc.duration_s > 0.0, "{name}");
    }
}
