//! borelink node agent runtime: sensor sources feed the correction stage ([`correct`]),
//! samples are quantised and batched ([`batch`]), and a `borelink_net::Node` machine carries
//! them over a link; pushed parameter sets are validated ([`validate`]), persisted in the
//! parameter store ([`store`]) and applied. The daemon loop lives in [`runtime`], the TOML
//! configuration in [`config`], the local rig-control socket in [`control`].
#![forbid(unsafe_code)]

pub mod correct;
pub mod store;
pub mod validate;

#[cfg(test)]
mod testutil;
