//! Fuzz target `frame_decoder`: the frame decoder (datagram, stream, and sealed-body forms).
//! The body is `borelink_proto::fuzz_entry::frame_decoder`, shared with the crate's corpus
//! replay test.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| borelink_proto::fuzz_entry::frame_decoder(data));
