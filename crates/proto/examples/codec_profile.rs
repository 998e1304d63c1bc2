//! A fixed codec workload for instruction-count profiles: encodes (or decodes) the
//! `versus_mavlink` bench's 10-sample still frame `N` times into a reused buffer.
//!
//! `cargo build --release -p borelink-proto --example codec_profile` then
//! `valgrind --tool=callgrind target/release/examples/codec_profile encode 20000`
//! (`decode` for the decoder). Instruction counts do not depend on the machine's load, so they
//! compare two versions of the codec where timings on a shared machine cannot.

#[path = "../benches/common/mod.rs"]
mod common;

use borelink_proto::{decode_datagram, encode_frame, encode_frame_into};
use common::{frame, quantised, Scenario};
use std::hint::black_box;

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "encode".into());
    let n: usize = match args.next().map(|s| s.parse()) {
        None => 20_000,
        Some(Ok(n)) => n,
        Some(Err(e)) => {
            eprintln!("codec_profile: bad count: {e}");
            std::process::exit(2);
        }
    };
    let f = frame(quantised(Scenario::Still, 10, 7));
    let bytes = encode_frame(&f).expect("the bench frame encodes");
    let mut total = 0usize;
    match what.as_str() {
        "encode" => {
            let mut out = Vec::with_capacity(256);
            for _ in 0..n {
                out.clear();
                encode_frame_into(black_box(&f), &mut out).expect("encodes");
                total += out.len();
            }
        }
        "decode" => {
            for _ in 0..n {
                let d = decode_datagram(black_box(&bytes)).expect("decodes");
                total += black_box(d).link_seq as usize;
            }
        }
        other => {
            eprintln!("codec_profile: expected encode or decode, got {other:?}");
            std::process::exit(2);
        }
    }
    println!("{what} x{n}: {total}");
}
