//! Fuzz target `param_file`: the parameter file (TOML). The body is
//! `borelink_calib::fuzz_entry::param_file`, shared with the crate's corpus replay test.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| borelink_calib::fuzz_entry::param_file(data));
