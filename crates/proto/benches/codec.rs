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

use borelink_proto::{
    decode_datagram, decode_samples, encode_frame, encode_frame_into, encode_samples, FrameDecoder,
    QuantSample,
};
use common::{frame, quantised, Scenario};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mavlink::dialects::common::{MavMessage, RAW_IMU_DATA};
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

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

/// A sample as a MAVLink RAW_IMU message (its fields are i16: the quantised values are
/// clamped, which changes nothing of the cost).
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

fn bench_versus_mavlink(c: &mut Criterion) {
    const N: usize = 10;
    let samples = quantised(Scenario::Still, N, 7);
    let f = frame(samples.clone());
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
        mavlink::write_v2_msg(&mut mav_stream, header, m).unwrap();
    }
    let ours = encode_frame(&f).unwrap();

    let mut g = c.benchmark_group("versus_mavlink");
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("borelink_encode", |b| {
        let mut out = Vec::with_capacity(256);
        b.iter(|| {
            out.clear();
            encode_frame_into(black_box(&f), &mut out).unwrap();
            out.len()
        })
    });
    g.bench_function("mavlink_encode", |b| {
        let mut out = Vec::with_capacity(512);
        b.iter(|| {
            out.clear();
            for m in black_box(&msgs) {
                mavlink::write_v2_msg(&mut out, header, m).unwrap();
            }
            out.len()
        })
    });
    g.bench_function("borelink_decode", |b| {
        b.iter(|| decode_datagram(black_box(&ours)).unwrap())
    });
    g.bench_function("mavlink_decode", |b| {
        b.iter(|| {
            let mut r = MavlinkReader::new(black_box(&mav_stream[..]));
            let mut n = 0;
            for _ in 0..N {
                let (_, m): (MavHeader, MavMessage) = r.read_message(MavlinkVersion::V2).unwrap();
                n += matches!(m, MavMessage::RAW_IMU(_)) as usize;
            }
            n
        })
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
