//! Fuzz target `net_rx`: a node's and the gateway's handling of received bytes. The body is
//! `borelink_net::fuzz_entry::net_rx`, shared with the crate's corpus replay test.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| borelink_net::fuzz_entry::net_rx(data));
