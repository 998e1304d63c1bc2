//! borelink tokio media. A [`Link`] moves opaque frames: on UDP one datagram per send,
//! broadcast to every configured peer as a radio modem would (frames ready together may be
//! packed into one datagram, [`pack`]), or delimited by `0x00` on a serial byte stream (the wire format's COBS framing guarantees the only `0x00` in a frame is
//! its last byte). It does not decode frames; `borelink-proto` does that above it.
//!
//! Modules: [`config`] (the `[link]` TOML the daemons embed), [`impair`] (the sans-IO
//! impairment model: loss, corruption, duplication, delay, jitter, rate limit), [`split`]
//! (the `0x00` stream splitter), [`pack`] (frames ready together packed into one UDP
//! datagram, and split again) and [`link`] (the tokio runtime side, counters; the media in
//! `link::udp` and `link::stream`).
#![forbid(unsafe_code)]

pub mod config;
pub mod impair;
pub mod link;
pub mod pack;
pub mod split;

pub use config::{Impairment, LinkConfig, SerialConfig, UdpConfig, DEFAULT_PACK_BYTES};
pub use impair::{ImpairStats, Impairer, Plan};
pub use link::{Link, LinkDrop, LinkSender, LinkStats};
pub use pack::{packable, split_datagram, Packer};
pub use split::FrameSplitter;

/// Default bound on one frame's bytes (including the trailing `0x00` delimiter): the wire
/// format's largest frame, `borelink_proto::MAX_FRAME_LEN`. The link uses only this constant
/// from the protocol crate; it never decodes.
pub const DEFAULT_MAX_FRAME: usize = borelink_proto::MAX_FRAME_LEN;

/// Failures of a link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A configuration value is unusable.
    #[error("link config: {0}")]
    Config(String),
    /// The UDP socket could not be bound.
    #[error("cannot bind {addr}: {source}")]
    Bind {
        /// The address.
        addr: std::net::SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The serial port could not be opened.
    #[error("cannot open serial port {path}: {source}")]
    SerialOpen {
        /// The device path.
        path: String,
        /// Why.
        source: tokio_serial::Error,
    },
    /// A frame to send is empty or larger than the link's maximum.
    #[error("frame of {len} bytes (allowed 1..={max})")]
    FrameSize {
        /// Its length.
        len: usize,
        /// The bound.
        max: usize,
    },
    /// A frame may hold `0x00` only as its last byte (on a byte stream it must end with it).
    #[error("frame must hold 0x00 only as its last byte (a stream frame must end with it)")]
    NotDelimited,
    /// The medium failed.
    #[error("link I/O: {0}")]
    Io(#[from] std::io::Error),
    /// The byte stream ended (the serial peer closed).
    #[error("link closed")]
    Closed,
}
