//! Solve-time benchmarks: 9 stations × 1000 samples (the seed paper's Table I/II capture),
//! 12 stations × 1000 samples with orientation errors (linear, and with the orientation
//! refinement), 100 stations (constant and temperature model), a known-angle gyroscope set
//! (six ±360° turns and two static stations at 100 Hz), and the per-sample correction.

use borelink_calib::{
    gravity_truth, solve, solve_known_angle, AngleIntegrator, Corrector, SolveOptions, Station,
    StationBuilder, TriadParams,
};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn params() -> TriadParams {
    let mut p = TriadParams::constant(
        [
            [0.99, 0.02, -0.01],
            [-0.015, 1.02, 0.004],
            [0.01, -0.003, 0.98],
        ],
        [0.2, -0.15, 0.3],
    );
    p.b_per_c = [0.004, -0.002, 0.006];
    p.ref_temp_c = 30.0;
    p
}

fn noise(rng: &mut ChaCha8Rng) -> f64 {
    (0..4).map(|_| rng.gen_range(-0.5..0.5)).sum::<f64>() * 0.02
}

fn samples_9x1000(rng: &mut ChaCha8Rng) -> Vec<(TruthSamples, Vec<[f64; 3]>)> {
    let p = params();
    let pos = [
        (0.0, 0.0),
        (-10.0, 0.0),
        (10.0, 0.0),
        (0.0, -10.0),
        (0.0, 10.0),
        (90.0, 0.0),
        (-90.0, 0.0),
        (0.0, 90.0),
        (180.0, 0.0),
    ];
    pos.iter()
        .map(|(pi, ro)| {
            let t = gravity_truth(*pi, *ro, 9.80665);
            let m = p.predict(t, 30.0);
            let s = (0..1000)
                .map(|_| [m[0] + noise(rng), m[1] + noise(rng), m[2] + noise(rng)])
                .collect();
            (t, s)
        })
        .collect()
}

type TruthSamples = [f64; 3];

/// Twelve positions (±axes, six 45° tilts), each off by a rotation of ~0.5° perpendicular
/// to gravity, 1000 samples each.
fn samples_12x1000_tilted(rng: &mut ChaCha8Rng) -> Vec<(TruthSamples, Vec<[f64; 3]>)> {
    let p = params();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let dirs = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [h, h, 0.0],
        [-h, -h, 0.0],
        [0.0, h, h],
        [0.0, -h, -h],
        [h, 0.0, -h],
        [-h, 0.0, h],
    ];
    dirs.iter()
        .map(|d: &[f64; 3]| {
            let t = d.map(|x| x * 9.80665);
            // Small rotation δ × t with |δ| ≈ 0.5°, perpendicular to t.
            let v = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.3];
            let c = [
                v[1] * d[2] - v[2] * d[1],
                v[2] * d[0] - v[0] * d[2],
                v[0] * d[1] - v[1] * d[0],
            ];
            let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            let delta = c.map(|x| x / n * 0.5f64.to_radians());
            let tilt = [
                t[0] + delta[1] * t[2] - delta[2] * t[1],
                t[1] + delta[2] * t[0] - delta[0] * t[2],
                t[2] + delta[0] * t[1] - delta[1] * t[0],
            ];
            let m = p.predict(tilt, 30.0);
            let s = (0..1000)
                .map(|_| [m[0] + noise(rng), m[1] + noise(rng), m[2] + noise(rng)])
                .collect();
            (t, s)
        })
        .collect()
}

fn stations_100(rng: &mut ChaCha8Rng, temperature: bool) -> Vec<Station> {
    let p = params();
    (0..100)
        .map(|i| {
            let t = gravity_truth(
                rng.gen_range(-180.0..180.0),
                rng.gen_range(-90.0..90.0),
                9.80665,
            );
            let temp = if temperature {
                10.0 + 0.4 * i as f64
            } else {
                30.0
            };
            let m = p.predict(t, temp);
            let mut b = StationBuilder::new(format!("s{i}"), t);
            for _ in 0..20 {
                b.push(
                    [m[0] + noise(rng), m[1] + noise(rng), m[2] + noise(rng)],
                    Some(temp),
                );
            }
            b.finish().unwrap()
        })
        .collect()
}

/// One known-angle station at 100 Hz: (label, angle, samples `(t, rate)`): a turn through
/// `angle` at a mean 90 °/s (raised-cosine rate, 0.5 s still either side) or, for a zero
/// angle, 10 s still.
type KnownAngleStation = (String, [f64; 3], Vec<(f64, [f64; 3])>);

fn known_angle_set(rng: &mut ChaCha8Rng) -> Vec<KnownAngleStation> {
    let p = params();
    let mut out = Vec::new();
    let mut angles = vec![[0.0; 3]];
    for k in 0..3 {
        for sign in [1.0, -1.0] {
            let mut a = [0.0; 3];
            a[k] = 360.0 * sign;
            angles.push(a);
        }
    }
    angles.push([0.0; 3]);
    for (i, a) in angles.into_iter().enumerate() {
        let still = a == [0.0; 3];
        let (lead, dur) = if still { (5.0, 0.0) } else { (0.5, 4.0) };
        let n = ((2.0 * lead + dur) * 100.0) as usize + 1;
        let frac = |t: f64| {
            if dur == 0.0 {
                return 0.0;
            }
            let u = ((t - lead) / dur).clamp(0.0, 1.0);
            u - (2.0 * std::f64::consts::PI * u).sin() / (2.0 * std::f64::consts::PI)
        };
        let s = (0..n)
            .map(|j| {
                let t = j as f64 * 0.01;
                let df = if j == 0 {
                    0.0
                } else {
                    frac(t) - frac(t - 0.01)
                };
                let m = p.predict(a.map(|x| x * df / 0.01), 30.0);
                (t, [m[0] + noise(rng), m[1] + noise(rng), m[2] + noise(rng)])
            })
            .collect();
        out.push((format!("k{i}"), a, s));
    }
    out
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let ka = known_angle_set(&mut rng);
    let opts = SolveOptions::default();
    c.bench_function(
        "known angle: 6 turns + 2 static at 100 Hz: integrate + solve",
        |b| {
            b.iter(|| {
                let recs: Vec<_> = ka
                    .iter()
                    .map(|(l, a, s)| {
                        let mut it = AngleIntegrator::new(l.clone(), *a);
                        for (t, y) in s {
                            it.push(*t, *y).unwrap();
                        }
                        it.finish().unwrap()
                    })
                    .collect();
                black_box(solve_known_angle(&recs, &opts).unwrap())
            })
        },
    );
    let raw = samples_9x1000(&mut rng);
    let opts = SolveOptions::default();
    c.bench_function("9 stations x 1000 samples: accumulate + solve", |b| {
        b.iter(|| {
            let st: Vec<Station> = raw
                .iter()
                .enumerate()
                .map(|(i, (t, s))| Station::from_samples(format!("p{i}"), *t, s).unwrap())
                .collect();
            black_box(solve(&st, &opts).unwrap())
        })
    });
    let st9: Vec<Station> = raw
        .iter()
        .enumerate()
        .map(|(i, (t, s))| Station::from_samples(format!("p{i}"), *t, s).unwrap())
        .collect();
    c.bench_function("9 stations: solve only", |b| {
        b.iter(|| black_box(solve(black_box(&st9), &opts).unwrap()))
    });
    let raw12 = samples_12x1000_tilted(&mut rng);
    let refine = SolveOptions {
        orientation_prior_deg: Some(0.5),
        ..SolveOptions::default()
    };
    c.bench_function(
        "12 stations x 1000 samples, orientation refined: accumulate + solve",
        |b| {
            b.iter(|| {
                let st: Vec<Station> = raw12
                    .iter()
                    .enumerate()
                    .map(|(i, (t, s))| Station::from_samples(format!("p{i}"), *t, s).unwrap())
                    .collect();
                black_box(solve(&st, &refine).unwrap())
            })
        },
    );
    let st12: Vec<Station> = raw12
        .iter()
        .enumerate()
        .map(|(i, (t, s))| Station::from_samples(format!("p{i}"), *t, s).unwrap())
        .collect();
    c.bench_function("12 stations: solve only, truths exact (linear)", |b| {
        b.iter(|| black_box(solve(black_box(&st12), &opts).unwrap()))
    });
    c.bench_function("12 stations: solve only, orientation refined", |b| {
        b.iter(|| {
            let s = solve(black_box(&st12), &refine).unwrap();
            assert!(s.orientation.is_some());
            black_box(s)
        })
    });
    let st100 = stations_100(&mut rng, false);
    c.bench_function("100 stations: solve (12 parameters)", |b| {
        b.iter(|| black_box(solve(black_box(&st100), &opts).unwrap()))
    });
    let st100t = stations_100(&mut rng, true);
    c.bench_function("100 stations over 40 °C: solve (24 parameters)", |b| {
        b.iter(|| {
            let s = solve(black_box(&st100t), &opts).unwrap();
            assert!(s.temperature_fitted);
            black_box(s)
        })
    });
    let p = params();
    let corr = Corrector::new(p.m, p.b).unwrap();
    c.bench_function("correct one sample (precomputed inverse)", |b| {
        b.iter(|| black_box(corr.apply(black_box([0.1, -0.2, 9.8])).unwrap()))
    });
    c.bench_function("correct one sample at temperature (invert M(T))", |b| {
        b.iter(|| {
            black_box(
                p.correct(black_box([0.1, -0.2, 9.8]), black_box(41.0))
                    .unwrap(),
            )
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
