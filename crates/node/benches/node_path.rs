//! Per-sample and per-push costs of the node runtime: correction stage (with temperature
//! terms), quantisation + batching, push validation (the `borelink-params` rule book: Ed25519
//! verify + condition number + plausibility) and
//! the durable store write (write, fsync, rename, directory fsync).
//!
//! Run: `cargo bench -p borelink-node --bench node_path`. Figures: docs/operations.md.

use std::hint::black_box;
use std::time::Duration;

use borelink_imu::Sample;
use borelink_keys::SigningKey;
use borelink_node::batch::Batcher;
use borelink_node::store::ParamStore;
use borelink_params::{CorrectionStage, NodeLimits, Reading, Validator};
use borelink_proto::{ParamBody, SampleKind, Triad};
use criterion::{criterion_group, criterion_main, Criterion};

fn body(version: u64) -> ParamBody {
    ParamBody {
        target: 1,
        sensor: 0,
        triad: Triad::Accel,
        version,
        m: [
            [1.02, 0.01, -0.005],
            [-0.01, 0.98, 0.012],
            [0.004, -0.008, 1.01],
        ],
        b: [0.4, -0.3, 0.5],
        m_per_c: [[2e-4, 0.0, 0.0], [0.0, -1e-4, 0.0], [0.0, 0.0, 3e-4]],
        b_per_c: [0.005, -0.004, 0.007],
        ref_temp_c: 25.0,
        key_id: [0; 8],
    }
}

fn reading(s: &Sample) -> Reading {
    Reading {
        accel: s.accel,
        gyro: s.gyro,
        temp_c: s.temp_c,
    }
}

fn sample(i: u32) -> Sample {
    Sample {
        t: f64::from(i) * 0.01,
        accel: [0.1 + 1e-4 * f64::from(i % 7), -0.2, 9.81],
        gyro: [0.5, -1.0, 0.25],
        temp_c: 31.5,
    }
}

fn benches(c: &mut Criterion) {
    let mut stage = CorrectionStage::new(1);
    stage.install(&body(1)).unwrap();
    let mut gyro = body(1);
    gyro.triad = Triad::Gyro;
    stage.install(&gyro).unwrap();
    let s = reading(&sample(3));
    c.bench_function("correct_sample_both_triads_with_T_terms", |b| {
        b.iter(|| black_box(stage.correct(0, black_box(&s))))
    });

    let mut n = 0u32;
    c.bench_function("correct_sample_new_temperature_each_sample", |b| {
        b.iter(|| {
            n = n.wrapping_add(1);
            let mut s = s;
            s.temp_c = 20.0 + f64::from(n % 1000) * 0.01;
            black_box(stage.correct(0, black_box(&s)))
        })
    });

    let mut batcher = Batcher::new(1, 0, 1, 100.0, SampleKind::Raw, 10);
    let mut out = Vec::with_capacity(2);
    let mut i = 0u32;
    c.bench_function("quantise_and_batch_sample", |b| {
        b.iter(|| {
            i = i.wrapping_add(1);
            batcher.push(&sample(i), u64::from(i), (1, 1), &mut out);
            out.clear();
        })
    });

    let key = SigningKey::from_bytes(&[3; 32]);
    let vk = key.verifying_key();
    let set = borelink_keys::sign(&key, body(2));
    let active = borelink_keys::sign(&key, body(1));
    let v = Validator {
        node: 1,
        sensor_count: 1,
        gateway_key: &vk,
        limits: NodeLimits::default(),
    };
    c.bench_function("validate_push", |b| {
        b.iter(|| black_box(v.check(black_box(&set), Some(&active))))
    });

    let dir = std::env::temp_dir().join(format!("borelink-node-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut store = ParamStore::open(&dir, 1, &key.verifying_key()).unwrap();
    let mut version = 1;
    c.bench_function("store_put_durable", |b| {
        b.iter(|| {
            version += 1;
            store.put(borelink_keys::sign(&key, body(version))).unwrap();
        })
    });
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group! {
    name = node_path;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(20);
    targets = benches
}
criterion_main!(node_path);
