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
//!
//! [`Machine`] is that contract as a trait (implemented by both machines, with an associated
//! `Event` type) and [`pump`] the step a driver runs after each input: drain events to the
//! driver's [`Host`], give the transmitter a frame while it is free, return the next timer.
//! The simulator and both daemons (through `borelink-drive`) drive the machines with it.
//!
//! Public API (everything else is crate-private): the machines [`Node`] and [`Gateway`] with
//! their configs ([`NodeConfig`], [`GatewayConfig`], with frame authentication in
//! [`NodeAuth`] and [`GatewayAuth`]: `None` is off and the wire bytes are those of the
//! unauthenticated protocol), the events they emit ([`NodeEvent`],
//! [`GatewayEvent`], [`LostSamples`], [`PushId`], [`PushState`], [`CommandId`],
//! [`CommandState`], both states a [`DownlinkState`]) and the reasons in them
//! ([`DropReason`], [`LossReason`], each with a stable `as_str()` name), their read-only views
//! ([`NodeStats`], [`GatewayStats`], [`DropCounts`], [`LossCounts`], [`StreamInfo`],
//! [`NeighborInfo`]), the clock ([`Instant`], [`Duration`]) and [`Transmit`].
//!
//! Feature `internals` (off by default; the loopback benches in `crates/cli/examples` enable
//! it as a dev-dependency feature): `borelink_net::internals` re-exports the pieces below the machines
//! (hop-by-hop ARQ sender and receiver, link timing, the frame codec). Not a stable API.

mod arq;
#[cfg(test)]
mod authtests;
mod config;
mod congestion;
mod drive;
mod event;
#[doc(hidden)]
pub mod fuzz_entry;
mod gateway;
mod inspect;
mod linkauth;
mod links;
mod mac;
mod node;
mod origin;
mod overhear;
mod push;
mod queue;
mod relay;
mod ring;
mod routing;
mod stats;
mod stream;
mod time;
mod wire;

pub use config::{
    GatewayAuth, GatewayConfig, NodeAuth, NodeConfig, LARGE_FRAME_BYTES, MIN_QUEUE_BYTES,
    MIN_TIMER_S,
};
pub use drive::{pump, Host, Machine};
pub use event::{
    AckOutcome, CommandId, CommandState, DownlinkState, DropReason, GatewayEvent, LossReason,
    LostSamples, NodeEvent, PushId, PushState,
};
pub use gateway::Gateway;
pub use inspect::NeighborInfo;
pub use mac::{Mac, MacConfig, MacKind, MAX_MAC_EXPONENT};
pub use node::Node;
pub use overhear::peek_header;
pub use stats::{DropCounts, GatewayStats, LossCounts, NodeStats};
pub use stream::StreamInfo;
pub use time::{Duration, Instant};

/// Protocol pieces below the machines, for the loopback benches and harnesses only (feature
/// `internals`, enabled as a dev-dependency feature; not a stable API).
#[cfg(feature = "internals")]
#[doc(hidden)]
pub mod internals {
    pub use crate::arq::{RttEstimator, RxLink, TxLink};
    pub use crate::links::{LinkTiming, ACK_DELAY_FLOOR};

    /// Frame building and the datagram codec of the machines.
    pub mod wire {
        pub use crate::wire::*;
    }
}

/// One frame to put on the medium: the complete datagram (framing included).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Transmit {
    pub bytes: Vec<u8>,
}
