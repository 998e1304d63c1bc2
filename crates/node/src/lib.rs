//! borelink node agent runtime: sensor sources ([`sensors`]) feed the correction stage
//! ([`correct`]), samples are quantised and batched ([`batch`]), and a `borelink_net::Node`
//! machine carries them over a `borelink_link::Link`; pushed parameter sets are validated
//! ([`validate`]), persisted in the parameter store ([`store`]) and applied. The daemon loop
//! lives in [`runtime`], the TOML configuration in [`config`], the local rig-control socket
//! in [`control`], the simulated rig's schedule in [`schedule`].
#![forbid(unsafe_code)]

pub mod batch;
pub mod config;
pub mod control;
pub mod correct;
pub mod runtime;
pub mod schedule;
pub mod sensors;
pub mod store;
pub mod validate;

pub use config::{NodeConfig, SendMode};
pub use runtime::{shutdown_signal, NodeError, NodeHandle, NodeRuntime, Snapshot};

#[cfg(test)]
mod testutil;
