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
        "harsh.toml",
        "long-string.toml",
    ] {
        let sc = borelink_sim::load(&dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(sc.duration_s > 0.0, "{name}");
    }
}

/// The run with the simulator's shortcuts (the overheard shortcut, `sim::overheard`) and the
/// same run with every reception through `handle_frame` and `pump`.
fn with_and_without_shortcuts(sc: &borelink_sim::Scenario, seed: u64) -> (String, String) {
    let mut out = Vec::new();
    for on in [true, false] {
        let mut sim = borelink_sim::Sim::new(sc, seed).unwrap();
        sim.set_shortcuts(on);
        sim.run().unwrap();
        out.push(sim.report(0.0).deterministic_json());
    }
    (out.remove(0), out.remove(0))
}

#[test]
fn shortcuts_leave_the_report_unchanged() {
    // The lossy random-fault string (crashes, outages, partitions, loss bursts, BER) over
    // several seeds, and the first minutes of the 300-node long string (its start: every
    // node joining, the heaviest churn of neighbours).
    let sc = common::scenario(common::LOSSY_RANDOM);
    for seed in [1, 2, 3] {
        let (fast, full) = with_and_without_shortcuts(&sc, seed);
        assert_eq!(fast, full, "seed {seed}");
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
    let mut long = borelink_sim::load(&dir.join("long-string.toml")).unwrap();
    long.duration_s = 60.0;
    let (fast, full) = with_and_without_shortcuts(&long, long.seed);
    assert_eq!(fast, full, "long-string, 60 s, seed {}", long.seed);
}
