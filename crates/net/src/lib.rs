//! borelink sans-IO protocol machines.
//!
//! [`Node`] and [`Gateway`] are fed received frame bytes and the current time and hand back
//! frames to transmit, the next timer and events. No sockets, no tokio, no clock: the daemons
//! (`borelink-node`, `borelink-gateway`) and the simulator (`borelink-sim`) drive them.
//!
//! Driving contract (the same for both machines):
//! - `handle_frame(now, bytes)` for every frame heard on the medium (datagram form: one
//!   encoded frame, framing included). Corrupt frames are counted, never a panic.
//! - `handle_timeout(now)` when `now >= poll_timeout()`.
//! - `poll_transmit(now)` whenever the transmitter is free; the returned bytes go out as one
//!   broadcast on the medium (every neighbour in range hears them). Call repeatedly.
//! - `poll_event()` until `None` after every call above.

pub mod time;

pub use time::{Duration, Instant};

pub mod arq;
pub mod config;
pub mod event;
pub mod gateway;
pub mod inspect;
pub mod links;
pub mod node;
pub mod push;
pub mod queue;
pub mod ring;
pub mod routing;
pub mod stats;
pub mod stream;
pub mod wire;

pub use config::{GatewayConfig, NodeConfig};
pub use event::{DropReason, GatewayEvent, LossReason, NodeEvent, PushId, PushState};
pub use gateway::Gateway;
pub use inspect::NeighborInfo;
pub use node::Node;
pub use stats::{DropCounts, GatewayStats, LossCounts, NodeStats};
pub use stream::StreamInfo;

/// One frame to put on the medium: the complete datagram (framing included).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Transmit {
    pub bytes: Vec<u8>,
}
