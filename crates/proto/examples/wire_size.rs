//! Prints bytes on the wire per sample (all framing included) for the three workloads and
//! batches of 1, 10 and 50 samples, with the noise entropy and the MAVLink 2 anchor.
//!
//! `cargo run --release -p borelink-proto --example wire_size`

#[path = "../benches/common/mod.rs"]
mod common;

use borelink_proto::{decode_datagram, encode_frame, encode_samples, QuantSample, ACCEL, GYRO};
use common::{frame, quantised, Scenario, STILL_ACCEL_NOISE, STILL_GYRO_NOISE};
use std::time::Instant;

/// Entropy in bits of a Gaussian of `sigma` counts rounded to integers.
fn discrete_gauss_entropy(sigma: f64) -> f64 {
    let lim = (sigma * 12.0).ceil() as i64 + 1;
    let cdf = |x: f64| 0.5 * (1.0 + libm::erf(x / (sigma * std::f64::consts::SQRT_2)));
    (-lim..=lim)
        .map(|r| cdf(r as f64 + 0.5) - cdf(r as f64 - 0.5))
        .filter(|&p| p > 0.0)
        .map(|p| -p * p.log2())
        .sum()
}

/// Baseline: derived postcard (zigzag varints) of every field of every sample.
fn plain_varint_len(s: &[QuantSample]) -> usize {
    s.iter()
        .map(|q| {
            postcard::to_allocvec(&(q.accel, q.gyro, q.temp))
                .unwrap()
                .len()
        })
        .sum()
}

/// Baseline: zigzag varints of deltas against the previous sample.
fn delta_varint_len(s: &[QuantSample]) -> usize {
    let mut prev = QuantSample::default();
    let mut total = 0;
    for q in s {
        let d = (
            [0, 1, 2].map(|i| q.accel[i].wrapping_sub(prev.accel[i])),
            [0, 1, 2].map(|i| q.gyro[i].wrapping_sub(prev.gyro[i])),
            q.temp.wrapping_sub(prev.temp),
        );
        total += postcard::to_allocvec(&d).unwrap().len();
        prev = *q;
    }
    total
}

/// Encode and decode time per sample, ns: the best of 30 rounds of 200 calls each (the minimum
/// filters out preemption on a shared machine).
fn codec_ns(scenario: Scenario, n: usize) -> (f64, f64) {
    let f = frame(quantised(scenario, n, 1));
    let bytes = encode_frame(&f).unwrap();
    let calls = 200;
    let (mut enc, mut dec) = (f64::MAX, f64::MAX);
    for _ in 0..30 {
        let t0 = Instant::now();
        for _ in 0..calls {
            std::hint::black_box(encode_frame(std::hint::black_box(&f)).unwrap());
        }
        let t1 = Instant::now();
        for _ in 0..calls {
            std::hint::black_box(decode_datagram(std::hint::black_box(&bytes)).unwrap());
        }
        let t2 = Instant::now();
        enc = enc.min((t1 - t0).as_nanos() as f64);
        dec = dec.min((t2 - t1).as_nanos() as f64);
    }
    let per = (calls * n) as f64;
    (enc / per, dec / per)
}

fn main() {
    let seeds = 200u64;
    let h_acc = discrete_gauss_entropy(STILL_ACCEL_NOISE / ACCEL.quantum);
    let h_gyr = discrete_gauss_entropy(STILL_GYRO_NOISE / GYRO.quantum);
    let h = 3.0 * h_acc + 3.0 * h_gyr;
    println!("still-sensor noise: accel {:.1} counts rms -> {h_acc:.2} bit, gyro {:.1} counts rms -> {h_gyr:.2} bit",
        STILL_ACCEL_NOISE / ACCEL.quantum, STILL_GYRO_NOISE / GYRO.quantum);
    println!(
        "entropy of the noise: {h:.1} bit = {:.2} B/sample (temperature constant: 0)",
        h / 8.0
    );
    let uniform =
        |q: &borelink_proto::Quantum, lo: f64, hi: f64| ((hi - lo) / q.quantum + 1.0).log2();
    let h_rand = 3.0 * uniform(&ACCEL, -16.0 * common::G, 16.0 * common::G)
        + 3.0 * uniform(&GYRO, -2000.0, 2000.0)
        + uniform(&borelink_proto::TEMP, -40.0, 125.0);
    println!(
        "entropy of the uniform full-scale workload: {h_rand:.1} bit = {:.2} B/sample",
        h_rand / 8.0
    );
    println!("anchor: MAVLink 2 RAW_IMU = 41 B/sample (one sample per frame)\n");
    println!(
        "{:<9} {:>3} {:>9} {:>8} {:>8} {:>9} {:>9} {:>9} {:>11} {:>11}",
        "workload",
        "n",
        "frame B",
        "B/smpl",
        "max B",
        "samples B",
        "hdr+fr B",
        "plain B",
        "delta-vB",
        "ns enc/dec"
    );
    for scenario in Scenario::ALL {
        for n in [1usize, 10, 50] {
            let (mut frame_b, mut samp_b, mut plain_b, mut delta_b, mut max_b) = (0, 0, 0, 0, 0);
            for seed in 0..seeds {
                let s = quantised(scenario, n, seed);
                samp_b += encode_samples(&s).unwrap().len();
                plain_b += plain_varint_len(&s);
                delta_b += delta_varint_len(&s);
                let f = frame(s);
                let bytes = encode_frame(&f).unwrap();
                assert_eq!(decode_datagram(&bytes).unwrap(), f);
                frame_b += bytes.len();
                max_b = max_b.max(bytes.len());
            }
            let (enc_ns, dec_ns) = codec_ns(scenario, n);
            let per = |x: usize| x as f64 / seeds as f64;
            let frame_avg = per(frame_b);
            let samp_avg = per(samp_b);
            println!(
                "{:<9} {:>3} {:>9.1} {:>8.2} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>11.1} {:>5.0}/{:<5.0}",
                scenario.name(),
                n,
                frame_avg,
                frame_avg / n as f64,
                max_b,
                samp_avg,
                frame_avg - samp_avg,
                per(plain_b),
                per(delta_b),
                enc_ns,
                dec_ns,
            );
        }
    }
    println!("\nframe B: whole frame on the wire (COBS + CRC-32C + delimiter + header), mean of {seeds} seeds");
    println!("max B: largest frame over the seeds");
    println!("samples B: the coded Samples byte string alone (without its length prefix)");
    println!("plain B / delta-vB: the samples as postcard zigzag varints, raw / delta vs previous sample");
    println!("ns enc/dec: encode_frame / decode_datagram time per sample, best of 30 x 200 calls");
}
