//! The shared medium (`[link] medium = "shared"`) with and without a MAC (`[net] mac =
//! "csma"` or `"schedule"`): without one a loaded chain collides at its receivers (hidden
//! terminals two hops apart included); the schedule collides far less, and both deliver
//! more samples. The checker's guarantees hold on both. Seeds are printed on failure.

mod common;

use borelink_sim::Report;

/// A loaded chain of one-hop radio range (every relay a hidden-terminal receiver between
/// its two neighbours), traffic stopping at 40 s so the backlog drains.
fn chain(mac: &str, seed: u64) -> String {
    format!(
        r#"
name = "shared-chain"
seed = {seed}
duration_s = 70

[string]
nodes = 8
spacing_m = 30
radio_range_m = 30

[link]
medium = "shared"

[traffic]
sample_rate_hz = 100
samples_per_frame = 20
stop_s = 40

[net]
mac = "{mac}"
"#
    )
}

fn run(mac: &str, seed: u64) -> Report {
    let sc = common::scenario(&chain(mac, seed));
    borelink_sim::run(&sc, None).expect("runs")
}

fn check(r: &Report, what: &str, seed: u64) {
    assert!(
        r.passed,
        "seed {seed} {what}: checker failed: {:?}",
        r.failures
    );
    assert_eq!(r.samples_unaccounted, 0, "seed {seed} {what}");
    assert_eq!(r.duplicates_delivered, 0, "seed {seed} {what}");
    assert_eq!(r.air.medium, "shared", "seed {seed} {what}");
}

#[test]
fn the_macs_collide_far_less_and_deliver_more_than_no_mac() {
    for seed in [1u64, 2] {
        let none = run("none", seed);
        let csma = run("csma", seed);
        let sched = run("schedule", seed);
        check(&none, "mac none", seed);
        check(&csma, "mac csma", seed);
        check(&sched, "mac schedule", seed);
        let lost = |r: &Report| r.air.collisions + r.air.half_duplex;
        eprintln!(
            "seed {seed}: delivered none {} csma {} schedule {}; lost on the air none {} {:?} csma {} schedule {}; csma deferrals {}",
            none.samples_delivered, csma.samples_delivered, sched.samples_delivered,
            lost(&none), none.air.collisions_by_hop, lost(&csma), lost(&sched),
            csma.air.mac_deferrals
        );
        // Without a MAC the chain collides, hidden terminals at the relays included.
        assert!(none.air.collisions > 100, "seed {seed}: {:?}", none.air);
        assert!(
            none.air.collisions_by_hop.iter().skip(1).sum::<u64>() > 0,
            "seed {seed}: {:?}",
            none.air
        );
        assert!(lost(&none) > 1000, "seed {seed}: {:?}", none.air);
        // The schedule (reuse every 3 hops at one hop of range) collides far less.
        assert!(
            lost(&sched) * 10 < lost(&none),
            "seed {seed}: schedule {:?} vs none {:?}",
            sched.air,
            none.air
        );
        // Both MACs deliver more; carrier sense deferred.
        assert!(csma.air.mac_deferrals > 0, "seed {seed}: {:?}", csma.air);
        for (r, what) in [(&csma, "csma"), (&sched, "schedule")] {
            assert!(
                r.samples_delivered > none.samples_delivered,
                "seed {seed}: {what} delivered {} vs none {}",
                r.samples_delivered,
                none.samples_delivered
            );
        }
    }
}

#[test]
fn the_collision_free_default_has_no_air_and_mac_none() {
    let sc = common::scenario(common::LOSSY_RANDOM);
    let r = borelink_sim::run(&sc, Some(5)).expect("runs");
    assert_eq!((r.air.medium, r.air.mac), ("collision-free", "none"));
    assert_eq!(
        r.air.collisions + r.air.half_duplex + r.air.mac_deferrals,
        0
    );
    assert!(!r.to_text().contains("air:"));
}
