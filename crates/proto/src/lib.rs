//! borelink wire format.
//!
//! Owns every message the network carries ([`message`]), the quantisation of IMU samples
//! ([`quant`]), the compact sample coding ([`samples`]), and the framing
//! `COBS(postcard(frame) ++ CRC-32C) ++ 0x00` with its datagram and streaming decoders
//! ([`frame`], [`stream`], [`cobs`]). No I/O, no clock, builds without `std` (with `alloc`).
//! Layout and rules: `docs/protocol.md`.
//!
//! Panic-freedom contract: every decoder in this crate accepts arbitrary bytes and returns a
//! value or an error; none panics, none allocates more than the largest legal frame.
//!
//! ```
//! use borelink_proto::*;
//!
//! let frame = Frame {
//!     version: PROTOCOL_VERSION,
//!     sender: 2,
//!     receiver: Some(1),
//!     link_seq: 7,
//!     message: Message::LinkAck(LinkAck { cumulative: 6, selective: 0 }),
//! };
//! // Datagram media: one frame per datagram.
//! let bytes = encode_frame(&frame).unwrap();
//! assert_eq!(decode_datagram(&bytes).unwrap(), frame);
//!
//! // Byte streams: garbage before a frame is rejected and counted, the frame survives.
//! let mut stream = vec![0x42, 0x17, 0x00];
//! stream.extend_from_slice(&bytes);
//! let mut decoder = FrameDecoder::new();
//! let results: Vec<_> = decoder.push(&stream).collect();
//! assert!(results[0].is_err());
//! assert_eq!(results[1], Ok(frame));
//! assert_eq!(decoder.stats().errors(), 1);
//!
//! // Quantisation: physical units to counts and back, within half a quantum.
//! let counts = ACCEL.to_counts(9.80665).unwrap();
//! assert!((ACCEL.to_physical(counts) - 9.80665).abs() <= ACCEL.quantum / 2.0);
//! ```
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]

extern crate alloc;

mod bits;
mod bounded;
pub mod cobs;
pub mod context;
pub mod frame;
#[doc(hidden)]
pub mod fuzz_entry;
pub mod message;
mod names;
pub mod quant;
#[doc(hidden)]
pub mod receiver;
pub mod samples;
pub mod stream;

pub use context::{CompactBatch, ResolveError, StreamContext, CONTEXT_GEN_MOD, MAX_INLINE_SENSOR};
pub use frame::{
    decode_datagram, decode_datagram_header, encode_frame, encode_frame_into, DecodeError,
    EncodeError, FrameHeader, COMMAND_SIGNING_DOMAIN, CRC32C, FRAME_DELIMITER, MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN, PARAMS_SIGNING_DOMAIN,
};
pub use message::*;
pub use names::UnknownTriad;
pub use quant::{PhysicalSample, QuantError, Quantum, ACCEL, GYRO, TEMP};
pub use samples::{decode_samples, encode_samples, SampleCodecError, MAX_SAMPLES_PER_BATCH};
pub use stream::{DecoderStats, FrameDecoder, Frames};
