//! Fuzz target `vn100`: the VN-100 `$VNIMU` parser. The body is
//! `borelink_imu::fuzz_entry::vn100`, shared with the crate's corpus replay test.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| borelink_imu::fuzz_entry::vn100(data));
