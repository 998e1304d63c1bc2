//! Shared loopback harness of the `relay_bench`, `hop_latency` and `calibration_load`
//! examples: a realistic still-sensor batch generator (`sensor`), real
//! `borelink_net::{Node, Gateway}` machines driven on non-blocking loopback UDP sockets in
//! bench threads (`machines` over `udp`: each wake-up handles every datagram waiting, up to
//! [`RX_BURST`], before transmitting), `borelink node` daemon processes (`procs`: config
//! rendering, spawning, a Drop guard that stops them, CPU accounting from `/proc`),
//! percentile statistics (`stats`), and a star of `borelink gateway` and sensor-node daemons
//! (`star`) driven through a tiny blocking HTTP client (`http`). The examples use it all
//! through this module's re-exports.
#![allow(dead_code)]

pub mod http;
pub mod lean;
mod machines;
mod procs;
mod sensor;
mod star;
mod stats;
mod udp;

#[allow(unused_imports)]
pub use borelink_link::DEFAULT_PACK_BYTES;
pub use machines::*;
pub use procs::*;
pub use sensor::*;
#[allow(unused_imports)]
pub use star::*;
pub use stats::*;
pub use udp::*;
