//! Monte-Carlo check that the reported standard errors describe the actual estimation
//! errors: over hundreds of random (M, b, noise) draws, the normalized errors
//! `(θ̂ − θ)/σ̂` must have RMS ≈ 1 and ≈ 95 % must fall within 2σ.
//! The seed is printed in every assertion message; set `BORELINK_MC_SEED` to replay.

#![allow(clippy::needless_range_loop)]

mod common;

use borelink_calib::{
    solve, Param, SolveOptions, Station, StationBuilder, TemperatureModel, TriadParams, Weighting,
};
use common::{gauss, noisy, random_noise_factor, random_params, unit};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn seed() -> u64 {
    std::env::var("BORELINK_MC_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x5eed_ca1b)
}

fn estimates(sol: &borelink_calib::Solution, truth: &TriadParams, out: &mut Vec<f64>) {
    for i in 0..sol.n_params.min(12) {
        let p = Param::from_index(i).unwrap();
        let (est, tru, sd) = match p {
            Param::Bias(k) => (
                sol.params.b[k as usize],
                truth.b[k as usize],
                sol.std.b[k as usize],
            ),
            Param::M(r, c) => (
                sol.params.m[r as usize][c as usize],
                truth.m[r as usize][c as usize],
                sol.std.m[r as usize][c as usize],
            ),
            _ => unreachable!(),
        };
        out.push((est - tru) / sd);
    }
}

fn check(z: &[f64], seed: u64, what: &str) {
    let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
    let within = z.iter().filter(|v| v.abs() < 2.0).count() as f64 / z.len() as f64;
    println!(
        "{what}: {} normalized errors, RMS {rms:.3}, within 2σ {within:.3}",
        z.len()
    );
    assert!(
        (0.8..=1.2).contains(&rms),
        "{what}: RMS of normalized errors {rms:.3} (seed {seed:#x})"
    );
    assert!(
        (0.92..=0.98).contains(&within),
        "{what}: fraction within 2σ {within:.3} (seed {seed:#x})"
    );
}

#[test]
fn weighted_standard_errors_match_actual_errors() {
    let seed = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = 9.80665;
    let mut z = Vec::new();
    let mut false_alarms = 0;
    for trial in 0..200 {
        let truth = random_params(&mut rng, 0.3);
        let mut stations = Vec::new();
        for s in 0..12 {
            let d = unit(&mut rng);
            let t = [g * d[0], g * d[1], g * d[2]];
            let l = random_noise_factor(&mut rng, 0.01, 0.05);
            let mean = truth.predict(t, 25.0);
            let mut b = StationBuilder::new(format!("t{trial}s{s}"), t);
            for _ in 0..60 {
                b.push(noisy(&mut rng, mean, &l), None);
            }
            stations.push(b.finish().unwrap());
        }
        let sol = solve(&stations, &SolveOptions::default())
            .unwrap_or_else(|e| panic!("trial {trial}: {e} (seed {seed:#x})"));
        assert!(sol.weighted);
        if sol.stations.iter().any(|s| s.outlier) {
            false_alarms += 1;
        }
        estimates(&sol, &truth, &mut z);
    }
    check(&z, seed, "weighted");
    // Clean data: the family-wise outlier level keeps false alarms rare (nominal 0.27 %).
    assert!(
        false_alarms <= 6,
        "{false_alarms} of 200 clean fits flagged (seed {seed:#x})"
    );
}

#[test]
fn equal_weight_standard_errors_match_actual_errors() {
    let seed = seed() ^ 0x1;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut z = Vec::new();
    for _trial in 0..300 {
        let truth = random_params(&mut rng, 0.5);
        let sigma = 0.02;
        let stations: Vec<Station> = (0..20)
            .map(|s| {
                let t = unit(&mut rng);
                let mut m = truth.predict(t, 25.0);
                for k in 0..3 {
                    m[k] += sigma * gauss(&mut rng);
                }
                Station::from_mean(format!("s{s}"), t, m)
            })
            .collect();
        let sol = solve(&stations, &SolveOptions::default()).unwrap();
        assert!(!sol.weighted);
        estimates(&sol, &truth, &mut z);
    }
    // Normalized by an estimated σ with 48 dof: Student-t, RMS √(48/46) ≈ 1.02.
    check(&z, seed, "equal weights");
}

#[test]
fn temperature_model_recovers_the_temperature_terms() {
    let seed = seed() ^ 0x2;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut z = Vec::new();
    for trial in 0..100 {
        let mut truth = random_params(&mut rng, 0.3);
        for i in 0..3 {
            truth.b_per_c[i] = 0.005 * gauss(&mut rng);
            for j in 0..3 {
                truth.m_per_c[i][j] = 2e-4 * gauss(&mut rng);
            }
        }
        truth.ref_temp_c = 30.0;
        let mut stations = Vec::new();
        // Six orientations (±axes and two diagonals) at three temperatures.
        let dirs: Vec<[f64; 3]> = (0..6).map(|_| unit(&mut rng)).collect();
        for (ti, temp) in [10.0, 30.0, 50.0].iter().enumerate() {
            for (di, d) in dirs.iter().enumerate() {
                let mean = truth.predict(*d, *temp);
                let l = random_noise_factor(&mut rng, 0.002, 0.004);
                let mut b = StationBuilder::new(format!("T{ti}d{di}"), *d);
                for _ in 0..40 {
                    b.push(noisy(&mut rng, mean, &l), Some(*temp));
                }
                stations.push(b.finish().unwrap());
            }
        }
        let sol = solve(&stations, &SolveOptions::default())
            .unwrap_or_else(|e| panic!("trial {trial}: {e} (seed {seed:#x})"));
        assert!(sol.temperature_fitted, "seed {seed:#x}");
        assert_eq!(sol.n_params, 24);
        assert!((sol.params.ref_temp_c - 30.0).abs() < 1e-12);
        for i in 0..3 {
            z.push((sol.params.b_per_c[i] - truth.b_per_c[i]) / sol.std.b_per_c[i]);
            for j in 0..3 {
                z.push((sol.params.m_per_c[i][j] - truth.m_per_c[i][j]) / sol.std.m_per_c[i][j]);
            }
        }
        estimates(&sol, &truth, &mut z);
        // Constant-only fit of the same data is refused the T terms when asked.
        if trial == 0 {
            let opts = SolveOptions {
                temperature: TemperatureModel::Constant,
                ..SolveOptions::default()
            };
            let c = solve(&stations, &opts).unwrap();
            assert!(!c.temperature_fitted);
            assert!(c.residual_rms > 3.0 * sol.residual_rms, "seed {seed:#x}");
            let e = solve(
                &stations,
                &SolveOptions {
                    weighting: Weighting::Equal,
                    ..SolveOptions::default()
                },
            )
            .unwrap();
            assert!(e.temperature_fitted && !e.weighted);
        }
    }
    check(&z, seed, "temperature model");
}
