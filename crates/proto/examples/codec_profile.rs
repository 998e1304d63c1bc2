//! A fixed codec workload for instruction-count profiles: encodes (or decodes) the
//! `versus_mavlink` bench's 10-sample still frame `N` times into a reused buffer.
//!
//! `cargo build --release -p borelink-proto --example codec_profile` then
//! `valgrind --tool=callgrind target/release/examples/codec_profile encode 20000`
//! (`decode` for the decoder). Instruction counts do not depend on the machine's load, so they
//! compare two versions of the codec where timings on a shared machine cannot.
//!
//! `versus ROUNDS` times the `versus_mavlink` bench's work (the same frame, and rust-mavlink
//! writing and reading one unsigned MAVLink 2 RAW_IMU frame per sample, both into reused
//! buffers) in alternating rounds of 2000 calls and prints, per sample, the fastest and the
//! median round of each side: alternating rounds see the same load, and the fastest round
//! filters out preemption on a shared machine.

#[path = "../benches/common/mod.rs"]
mod common;

use borelink_proto::decode_datagram;
use common::versus::{Versus, N};
use std::hint::black_box;
use std::time::Instant;

/// Nanoseconds per sample of `calls` runs of `f`, each handling `per_call` samples.
fn ns_per_sample(calls: usize, per_call: usize, mut f: impl FnMut() -> usize) -> f64 {
    let t = Instant::now();
    let mut sink = 0usize;
    for _ in 0..calls {
        sink = sink.wrapping_add(f());
    }
    black_box(sink);
    t.elapsed().as_nanos() as f64 / (calls * per_call) as f64
}

fn versus(rounds: usize) {
    const CALLS: usize = 2000;
    let v = Versus::new();
    let mut out = Vec::with_capacity(256);
    let mut mav_out = Vec::with_capacity(512);
    let mut times = [(); 4].map(|_| Vec::with_capacity(rounds));
    for _ in 0..rounds {
        times[0].push(ns_per_sample(CALLS, N, || {
            black_box(&v).borelink_encode(&mut out)
        }));
        times[1].push(ns_per_sample(CALLS, N, || {
            black_box(&v).mavlink_encode(&mut mav_out)
        }));
        times[2].push(ns_per_sample(CALLS, N, || {
            decode_datagram(black_box(&v.ours))
                .expect("decodes")
                .link_seq as usize
        }));
        times[3].push(ns_per_sample(CALLS, N, || {
            Versus::mavlink_decode(black_box(&v.mav_stream[..]))
        }));
    }
    let stat = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2])
    };
    let [mut be, mut me, mut bd, mut md] = times;
    let (be, me, bd, md) = (stat(&mut be), stat(&mut me), stat(&mut bd), stat(&mut md));
    println!("ns per sample over {rounds} alternating rounds of {CALLS} calls (fastest, median):");
    println!(
        "encode: borelink {:.1} / {:.1}, MAVLink 2 RAW_IMU {:.1} / {:.1}, ratio {:.2} / {:.2}",
        be.0,
        be.1,
        me.0,
        me.1,
        be.0 / me.0,
        be.1 / me.1
    );
    println!(
        "decode: borelink {:.1} / {:.1}, MAVLink 2 RAW_IMU {:.1} / {:.1}, ratio {:.2} / {:.2}",
        bd.0,
        bd.1,
        md.0,
        md.1,
        bd.0 / md.0,
        bd.1 / md.1
    );
}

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
    if what == "versus" {
        versus(n.clamp(1, 100_000));
        return;
    }
    let v = Versus::new();
    let mut total = 0usize;
    match what.as_str() {
        "encode" => {
            let mut out = Vec::with_capacity(256);
            for _ in 0..n {
                total += black_box(&v).borelink_encode(&mut out);
            }
        }
        "decode" => {
            for _ in 0..n {
                let d = decode_datagram(black_box(&v.ours)).expect("decodes");
                total += black_box(d).link_seq as usize;
            }
        }
        other => {
            eprintln!("codec_profile: expected encode, decode or versus, got {other:?}");
            std::process::exit(2);
        }
    }
    println!("{what} x{n}: {total}");
}
