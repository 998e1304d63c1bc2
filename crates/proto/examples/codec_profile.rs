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

use borelink_proto::{decode_datagram, encode_frame, encode_frame_into, QuantSample};
use common::{frame, quantised, Scenario};
use mavlink::dialects::common::{MavMessage, RAW_IMU_DATA};
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use std::hint::black_box;
use std::time::Instant;

/// A sample as the bench's MAVLink RAW_IMU message (i16 fields: values clamped).
fn raw_imu(i: usize, s: &QuantSample) -> MavMessage {
    let c = |v: i32| v.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16;
    MavMessage::RAW_IMU(RAW_IMU_DATA {
        time_usec: 1_000_000 + 50_000 * i as u64,
        xacc: c(s.accel[0]),
        yacc: c(s.accel[1]),
        zacc: c(s.accel[2]),
        xgyro: c(s.gyro[0]),
        ygyro: c(s.gyro[1]),
        zgyro: c(s.gyro[2]),
        xmag: 0,
        ymag: 0,
        zmag: 0,
    })
}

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
    const N: usize = 10;
    const CALLS: usize = 2000;
    let samples = quantised(Scenario::Still, N, 7);
    let f = frame(samples.clone());
    let ours = encode_frame(&f).expect("the bench frame encodes");
    let msgs: Vec<MavMessage> = samples
        .iter()
        .enumerate()
        .map(|(i, s)| raw_imu(i, s))
        .collect();
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let mut mav_stream = Vec::new();
    for m in &msgs {
        mavlink::write_v2_msg(&mut mav_stream, header, m).expect("writes");
    }
    let mut out = Vec::with_capacity(256);
    let mut mav_out = Vec::with_capacity(512);
    let mut times = [(); 4].map(|_| Vec::with_capacity(rounds));
    for _ in 0..rounds {
        times[0].push(ns_per_sample(CALLS, N, || {
            out.clear();
            encode_frame_into(black_box(&f), &mut out).expect("encodes");
            out.len()
        }));
        times[1].push(ns_per_sample(CALLS, N, || {
            mav_out.clear();
            for m in black_box(&msgs) {
                mavlink::write_v2_msg(&mut mav_out, header, m).expect("writes");
            }
            mav_out.len()
        }));
        times[2].push(ns_per_sample(CALLS, N, || {
            decode_datagram(black_box(&ours)).expect("decodes").link_seq as usize
        }));
        times[3].push(ns_per_sample(CALLS, N, || {
            let mut r = MavlinkReader::new(black_box(&mav_stream[..]));
            let mut n = 0;
            for _ in 0..N {
                let (_, m): (MavHeader, MavMessage) =
                    r.read_message(MavlinkVersion::V2).expect("reads");
                n += matches!(m, MavMessage::RAW_IMU(_)) as usize;
            }
            n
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
            eprintln!("codec_profile: expected encode, decode or versus, got {other:?}");
            std::process::exit(2);
        }
    }
    println!("{what} x{n}: {total}");
}
