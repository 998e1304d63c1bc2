//! borelink-sim: a deterministic discrete-event simulation of a whole drill string.
//!
//! It drives the real [`borelink_net::Node`] and [`borelink_net::Gateway`] machines on a
//! virtual clock (µs) with seeded ChaCha8 random streams, over a broadcast medium with
//! per-receiver loss, bit errors, serialisation delay and latency ([`channel`]), injects
//! faults ([`faults`]), generates sensor traffic ([`traffic`]) and pushes, and checks at the
//! end that every generated sample is delivered, lost with a reason, or in flight
//! ([`checker`]). Same scenario + seed ⇒ same report, byte for byte (except `wall_seconds`).
//! Formats and models: `docs/simulation.md`.

pub mod air;
pub mod channel;
pub mod checker;
mod engine;
pub mod faults;
pub mod histogram;
mod overheard;
mod owner;
pub mod queue;
pub mod ranges;
pub mod report;
pub mod scenario;
pub mod traffic;
pub mod wire;

pub use engine::Sim;
pub use report::Report;
pub use scenario::{Scenario, ScenarioError};

/// Errors of a simulation run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("cannot read scenario {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Run `scenario` with `seed` (or the scenario's own seed) and return the report.
pub fn run(scenario: &Scenario, seed: Option<u64>) -> Result<Report, SimError> {
    let started = std::time::Instant::now();
    let seed = seed.unwrap_or(scenario.seed);
    let mut sim = Sim::new(scenario, seed)?;
    sim.run()?;
    Ok(sim.report(started.elapsed().as_secs_f64()))
}

/// Read and parse a scenario file.
pub fn load(path: &std::path::Path) -> Result<Scenario, SimError> {
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(Scenario::from_toml(&text)?)
}
