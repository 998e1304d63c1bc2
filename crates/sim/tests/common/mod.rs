//! Scenarios shared by the integration tests.
#![allow(dead_code)]

use borelink_sim::Scenario;

/// A short lossy string with seeded random faults, traffic stopping at 150 s so the
/// backlog drains, and pushes resolved (applied or failed) well before the end.
pub const LOSSY_RANDOM: &str = r#"
name = "lossy-random"
duration_s = 260

[string]
nodes = 8
spacing_m = 30
radio_range_m = 65

[link]
loss = 0.05
bit_error_rate = 1e-5

[traffic]
sample_rate_hz = 20
samples_per_frame = 10
stop_s = 150

[net]
push_deadline_s = 60

[random_faults]
count = 4
start_s = 10
end_s = 100
kinds = ["crash", "outage", "partition", "loss", "insert"]
min_duration_s = 3
max_duration_s = 30

[[push]]
at_s = 20
node = "all"

[[push]]
at_s = 90
nodes = [8, 4]
"#;

pub fn scenario(text: &str) -> Scenario {
    Scenario::from_toml(text).expect("test scenario parses")
}
