//! borelink node agent runtime: sensor sources ([`sensors`]) feed the correction stage
//! (`borelink_params::CorrectionStage`), samples are quantised and batched ([`batch`]), and a
//! `borelink_net::Node` machine carries them over a `borelink_link::Link`; pushed parameter
//! sets are validated by the rule book (`borelink_params::Validator`, the same rules the
//! gateway and the simulator apply), persisted in the parameter store ([`store`]) and
//! applied. The daemon loop
//! lives in [`runtime`], the TOML configuration in [`config`], the local rig-control socket
//! in [`control`], the simulated rig's schedule in [`schedule`].
#![forbid(unsafe_code)]

pub mod batch;
pub mod config;
pub mod control;
pub mod runtime;
pub mod schedule;
pub mod sensors;
pub mod store;

pub use config::{NodeConfig, SendMode};
pub use runtime::{shutdown_signal, NodeError, NodeHandle, NodeRuntime, Snapshot};

#[cfg(test)]
mod testutil;
