//! Liveness: once the faults heal and the sensors stop, the backlog drains within the bound
//! stated in docs/simulation.md (`DRAIN_BOUND_S`).

mod common;

/// The documented bound: after the last fault heals and traffic stops, every sample of a
/// 10-node string at 5 % loss is delivered or accounted within this many seconds.
const DRAIN_BOUND_S: f64 = 60.0;

const SCENARIO: &str = r#"
name = "liveness"
duration_s = 200

[string]
nodes = 10
spacing_m = 30
radio_range_m = 65

[link]
loss = 0.05

[traffic]
sample_rate_hz = 20
samples_per_frame = 10
stop_s = 120

[[fault]]
at_s = 30
kind = "outage"
node = 3
duration_s = 60

[[fault]]
at_s = 40
kind = "partition"
node = 6
duration_s = 50

[[fault]]
at_s = 50
kind = "crash"
node = 9
duration_s = 30
"#;

#[test]
fn backlog_drains_within_the_bound_after_faults_heal() {
    let sc = common::scenario(SCENARIO);
    let healed = 120.0; // last fault ends at 90 s; sensors stop at 120 s
    for seed in 0..5 {
        let r = borelink_sim::run(&sc, Some(seed)).unwrap();
        assert!(r.passed, "seed {seed}: {:?}", r.failures);
        assert_eq!(
            r.samples_in_flight,
            0,
            "seed {seed}: backlog not drained by {} s\n{}",
            r.sim_seconds,
            r.to_text()
        );
        assert!(
            r.last_delivery_s - healed <= DRAIN_BOUND_S,
            "seed {seed}: drained {} s after healing (bound {DRAIN_BOUND_S} s)",
            r.last_delivery_s - healed
        );
        // Only the crash may lose samples (what node 9 held in RAM).
        for (reason, n) in &r.samples_lost {
            assert_eq!(
                reason, "origin_restarted",
                "seed {seed}: {n} lost to {reason}"
            );
        }
    }
}
