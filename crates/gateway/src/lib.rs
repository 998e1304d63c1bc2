//! borelink surface gateway runtime: drives the sans-IO `borelink_net::Gateway` over a
//! `borelink-link` medium, stores every delivered sample and protocol record in SQLite
//! ([`store`]), signs and pushes parameter sets (resumed across restarts: [`pushes`]) after
//! refusing what the target node would refuse ([`accept`]), sends signed node commands
//! ([`commands`]: [`CommandHandle`]), serves the HTTP API ([`api`]) and publishes to an MQTT
//! broker after Sparkplug B ([`mqtt`], when `[mqtt]` is configured) and WITS level 0 records on
//! a TCP port ([`wits`], with `[wits]`).

pub mod accept;
pub mod api;
pub mod calibration;
pub mod commands;
pub mod config;
pub mod metrics;
pub mod mqtt;
pub mod pushes;
pub mod runtime;
pub mod store;
pub mod units;
pub mod wits;

pub use commands::{CommandError, CommandHandle, CommandStatus, CommandTicket};
pub use config::GatewayFileConfig;
pub use runtime::{start, GatewayError, RunSummary, RunningGateway};
