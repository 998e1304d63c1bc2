//! Fuzz target `net_rx_auth`: a node's and the gateway's handling of received bytes with
//! `[auth]` on (a fixed test master key); the harness seals each frame as its claimed sender
//! would, so the handlers behind the link and end-to-end checks are reached. The body is
//! `borelink_net::fuzz_entry::net_rx_auth`, shared with the crate's corpus replay test.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| borelink_net::fuzz_entry::net_rx_auth(data));
