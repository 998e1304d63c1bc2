//! borelink wire format.
//!
//! Owns every message the network carries ([`message`]), and (added by the codec work)
//! the quantisation of IMU samples, the framing `COBS(postcard(frame) ++ CRC-32C) ++ 0x00`
//! and the streaming / datagram decoders. No I/O, no clock, builds without `std`.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]

extern crate alloc;

pub mod message;

pub use message::*;
