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
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]

extern crate alloc;

mod bits;
mod bounded;
pub mod cobs;
pub mod frame;
pub mod message;
pub mod quant;
pub mod samples;
pub mod stream;

pub use frame::{
    decode_datagram, encode_frame, encode_frame_into, DecodeError, EncodeError, CRC32C,
    FRAME_DELIMITER, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, PARAMS_SIGNING_DOMAIN,
};
pub use message::*;
pub use quant::{PhysicalSample, QuantError, Quantum, ACCEL, GYRO, TEMP};
pub use samples::{decode_samples, encode_samples, SampleCodecError, MAX_SAMPLES_PER_BATCH};
pub use stream::{DecoderStats, FrameDecoder, Frames};
