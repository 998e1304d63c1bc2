//! borelink calibration math.
#![cfg_attr(not(feature = "std"), no_std)]

extern crate alloc;
