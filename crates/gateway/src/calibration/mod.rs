//! The gateway's calibration service (issue 10, `docs/calibration.md`, "The service"):
//! sessions of one node, sensor and triad, each run by the sans-IO session machine
//! `borelink_capture::Calibration`, fed the node's delivered samples ([`samples`]), its rig
//! driven by [`rig`], persisted in SQLite (`crate::store::calibrations`) and resumed after a
//! restart, served over the HTTP API (`crate::api::calibration`).

pub mod rig;
pub mod samples;

#[cfg(test)]
mod tests;
