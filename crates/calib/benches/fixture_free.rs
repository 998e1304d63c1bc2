//! Fixture-free solve time (issue 12): 50 static intervals from a 10-minute 100 Hz record
//! (a first still period of 12 s, then 49 turns of 2.5 s each followed by 9.5 s still;
//! 60 000 samples of a MEMS sensor, calib's `tests/support/ffsim.rs`): the detection alone,
//! the accelerometer (record without a gyroscope), and both triads.

use borelink_calib::fixture_free::{solve_fixture_free, FixtureFreeOptions, Record};
use borelink_calib::static_detect::{detect, DetectOptions};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[path = "../tests/support/ffsim.rs"]
mod ffsim;

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut sc = ffsim::mems(&mut rng, 49);
    sc.still_s = 9.5;
    let sim = ffsim::simulate(&mut rng, &sc);
    assert_eq!(sim.t.len(), 60_000);
    let opts = FixtureFreeOptions::default();
    let with_gyro = Record {
        t: &sim.t,
        accel: &sim.accel,
        gyro: Some(&sim.gyro),
    };
    let ff = solve_fixture_free(&with_gyro, &opts).unwrap();
    assert_eq!(ff.intervals.len(), 50);
    assert!(ff.gyro.is_some());
    c.bench_function("fixture-free, 10 min at 100 Hz: static detection", |b| {
        b.iter(|| black_box(detect(&sim.t, &sim.accel, &DetectOptions::default()).unwrap()))
    });
    let accel_only = Record {
        gyro: None,
        ..with_gyro
    };
    c.bench_function(
        "fixture-free, 10 min at 100 Hz, 50 intervals: accelerometer",
        |b| b.iter(|| black_box(solve_fixture_free(black_box(&accel_only), &opts).unwrap())),
    );
    let mut g = c.benchmark_group("fixture-free both");
    g.sample_size(10);
    g.bench_function(
        "fixture-free, 10 min at 100 Hz, 50 intervals: accelerometer + gyroscope",
        |b| b.iter(|| black_box(solve_fixture_free(black_box(&with_gyro), &opts).unwrap())),
    );
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
