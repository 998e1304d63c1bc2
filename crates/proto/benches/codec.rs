//! Codec throughput: frame encode / decode (datagram and streaming) per workload and batch
//! size, reported per sample (criterion `Throughput::Elements` = samples).
//!
//! `cargo bench -p borelink-proto --bench codec`
//!
//! The `versus_mavlink` group times the same samples in one run both ways: one borelink frame
//! of 10 still samples (batch, sample coding, framing and CRC, no authentication tags), and
//! rust-mavlink's MAVLink 2 RAW_IMU, one unsigned frame per sample, both written into a
//! reused buffer and both reported per sample. `cargo bench -p borelink-proto --bench codec
//! -- versus_mavlink`. On a loaded machine the `codec_profile` example's `versus` mode (the
//! same work in alternating rounds, fastest and median) compares the two more steadily.

mod common;

use borelink_proto::{decode_datagram, decode_samples, encode_frame, encode_samples, FrameDecoder};
use common::versus::{self, Versus};
use common::{frame, quantised, Scenario};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn bench_frames(c: &mut Criterion) {
    for scenario in Scenario::ALL {
        let mut g = c.benchmark_group(format!("frame/{}", scenario.name()));
        for n in [1usize, 10, 50] {
            let f = frame(quantised(scenario, n, 7));
            let bytes = encode_frame(&f).unwrap();
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::new("encode", n), &f, |b, f| {
                b.iter(|| encode_frame(black_box(f)).unwrap())
            });
            g.bench_with_input(
                BenchmarkId::new("decode_datagram", n),
                &bytes,
                |b, bytes| b.iter(|| decode_datagram(black_box(bytes)).unwrap()),
            );
            g.bench_with_input(BenchmarkId::new("decode_stream", n), &bytes, |b, bytes| {
                let mut d = FrameDecoder::new();
                b.iter(|| d.push(black_box(bytes)).next().unwrap().unwrap())
            });
        }
        g.finish();
    }
}

/// The streaming decoder over a long stream of mixed frames, in bytes per second.
fn bench_stream(c: &mut Criterion) {
    let mut stream = Vec::new();
    for seed in 0..100 {
        let scenario = Scenario::ALL[seed as usize % 3];
        stream.extend_from_slice(&encode_frame(&frame(quantised(scenario, 10, seed))).unwrap());
    }
    let mut g = c.benchmark_group("stream");
    g.throughput(Throughput::Bytes(stream.len() as u64));
    g.bench_function("decode_100_frames", |b| {
        let mut d = FrameDecoder::new();
        b.iter(|| d.push(black_box(&stream)).filter(|r| r.is_ok()).count())
    });
    g.finish();
}

fn bench_samples(c: &mut Criterion) {
    let mut g = c.benchmark_group("samples/still");
    for n in [10usize, 50] {
        let s = quantised(Scenario::Still, n, 7);
        let bytes = encode_samples(&s).unwrap();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("encode", n), &s, |b, s| {
            b.iter(|| encode_samples(black_box(s)).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("decode", n), &bytes, |b, bytes| {
            b.iter(|| decode_samples(black_box(bytes)).unwrap())
        });
    }
    g.finish();
}

fn bench_versus_mavlink(c: &mut Criterion) {
    let v = Versus::new();
    let mut g = c.benchmark_group("versus_mavlink");
    g.throughput(Throughput::Elements(versus::N as u64));
    g.bench_function("borelink_encode", |b| {
        let mut out = Vec::with_capacity(256);
        b.iter(|| black_box(&v).borelink_encode(&mut out))
    });
    g.bench_function("mavlink_encode", |b| {
        let mut out = Vec::with_capacity(512);
        b.iter(|| black_box(&v).mavlink_encode(&mut out))
    });
    g.bench_function("borelink_decode", |b| {
        b.iter(|| decode_datagram(black_box(&v.ours)).unwrap())
    });
    g.bench_function("mavlink_decode", |b| {
        b.iter(|| Versus::mavlink_decode(black_box(&v.mav_stream[..])))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2))
        .sample_size(30);
    targets = bench_versus_mavlink, bench_frames, bench_stream, bench_samples
}
criterion_main!(benches);
