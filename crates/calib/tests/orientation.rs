//! Orientation refinement (issue 12 item 1) on synthetic sensors whose stations are off
//! their nominal pose by a random rotation perpendicular to gravity, σ = 0.5° per angle.
//!
//! For the six-position and a twelve-position set, over a seeded Monte Carlo:
//! - the corrected gravity magnitude of the stations, `|M̂⁻¹ (mean − b̂)|`, has an RMS error
//!   within 1.2× of the **noise floor**: the RMS over the stations of the σ of the magnitude
//!   that the station-mean noise alone gives with the true parameters,
//!   `σ_i = √(ĝ_iᵀ M⁻¹ (S_i/n_i) M⁻ᵀ ĝ_i)` (ĝ_i the station's actual gravity direction,
//!   `S_i/n_i` the covariance of its mean);
//! - `M` and `b` lie within their reported errors: the normalized errors `(θ̂ − θ)/σ̂` have
//!   an RMS near 1 and about 95 % of them lie within 2σ;
//! - the same data solved with the truths taken as exact fail both (so the checks can fail).
//!
//! The seed is printed in every assertion message; set `BORELINK_MC_SEED` to replay.

#![allow(clippy::needless_range_loop)]

mod common;

use borelink_calib::{
    solve, Param, Solution, SolveOptions, Station, StationBuilder, TriadParams, Vec3,
};
use common::{gauss, noisy, random_noise_factor, random_params};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const G: f64 = 9.80665;
const PRIOR_DEG: f64 = 0.5;
/// Sensors per design. A debug build (CI's overflow-check pass) runs fewer: the solves are
/// ~60× slower there, and the release run (the README's test command) has the full count.
const TRIALS: usize = if cfg!(debug_assertions) { 60 } else { 200 };
const SAMPLES: usize = 200;

fn seed() -> u64 {
    std::env::var("BORELINK_MC_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x0e1e_27a7)
}

fn six() -> Vec<Vec3> {
    vec![
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ]
}

/// The six ±axis positions and six tilts of 45° between two axes.
fn twelve() -> Vec<Vec3> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut d = six();
    d.extend([
        [h, h, 0.0],
        [-h, -h, 0.0],
        [0.0, h, h],
        [0.0, -h, -h],
        [h, 0.0, -h],
        [-h, 0.0, h],
    ]);
    d
}

struct Trial {
    truth: TriadParams,
    stations: Vec<Station>,
    /// Actual gravity vector of each station (nominal rotated by its orientation error).
    actual: Vec<Vec3>,
}

fn trial(rng: &mut ChaCha8Rng, dirs: &[Vec3], index: usize) -> Trial {
    let truth = random_params(rng, 0.3);
    let sigma = PRIOR_DEG.to_radians();
    let mut stations = Vec::new();
    let mut actual = Vec::new();
    for (s, d) in dirs.iter().enumerate() {
        let nominal = Vector3::new(d[0], d[1], d[2]) * G;
        // A rotation perpendicular to gravity, each of its two components N(0, σ²).
        let v = Vector3::new(gauss(rng), gauss(rng), gauss(rng));
        let u = nominal.normalize();
        let delta = (v - u * u.dot(&v)) * sigma;
        let a = Rotation3::new(delta) * nominal;
        let a = [a[0], a[1], a[2]];
        let l = random_noise_factor(rng, 0.01, 0.05);
        let mean = truth.predict(a, 25.0);
        let mut b = StationBuilder::new(
            format!("t{index}s{s}"),
            [nominal[0], nominal[1], nominal[2]],
        );
        for _ in 0..SAMPLES {
            b.push(noisy(rng, mean, &l), None);
        }
        stations.push(b.finish().unwrap());
        actual.push(a);
    }
    Trial {
        truth,
        stations,
        actual,
    }
}

fn na(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// (Σ squared magnitude errors of the corrected stations, Σ squared noise-floor σ).
fn magnitudes(sol: &Solution, t: &Trial) -> (f64, f64) {
    let m_hat_inv = na(&sol.params.m).try_inverse().unwrap();
    let m_inv = na(&t.truth.m).try_inverse().unwrap();
    let (mut err2, mut floor2) = (0.0, 0.0);
    for (s, a) in t.stations.iter().zip(&t.actual) {
        let mean = Vector3::new(s.mean[0], s.mean[1], s.mean[2]);
        let b = Vector3::from(sol.params.b);
        let corrected = m_hat_inv * (mean - b);
        err2 += (corrected.norm() - G).powi(2);
        let g_hat = Vector3::new(a[0], a[1], a[2]).normalize();
        let c = na(&s.mean_cov().unwrap());
        let w = m_inv.transpose() * g_hat;
        floor2 += (w.transpose() * c * w)[(0, 0)];
    }
    (err2, floor2)
}

fn normalized_errors(sol: &Solution, truth: &TriadParams, out: &mut Vec<f64>) {
    for i in 0..12 {
        let (est, tru, sd) = match Param::from_index(i).unwrap() {
            Param::Bias(k) => {
                let k = k as usize;
                (sol.params.b[k], truth.b[k], sol.std.b[k])
            }
            Param::M(r, c) => {
                let (r, c) = (r as usize, c as usize);
                (sol.params.m[r][c], truth.m[r][c], sol.std.m[r][c])
            }
            _ => unreachable!(),
        };
        out.push((est - tru) / sd);
    }
}

struct Summary {
    magnitude_rms: f64,
    floor: f64,
    z_rms: f64,
    within_2sigma: f64,
    mean_reduced_chi2: f64,
}

fn run(dirs: &[Vec3], seed: u64, prior: Option<f64>, what: &str) -> Summary {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let opts = SolveOptions {
        orientation_prior_deg: prior,
        ..SolveOptions::default()
    };
    let (mut err2, mut floor2, mut n) = (0.0, 0.0, 0usize);
    let mut z = Vec::new();
    let mut chi2 = 0.0;
    for k in 0..TRIALS {
        let t = trial(&mut rng, dirs, k);
        let sol = solve(&t.stations, &opts)
            .unwrap_or_else(|e| panic!("{what}: trial {k}: {e} (seed {seed:#x})"));
        assert!(sol.weighted);
        assert_eq!(sol.orientation.is_some(), prior.is_some(), "seed {seed:#x}");
        if let Some(o) = &sol.orientation {
            assert!(
                o.converged,
                "{what}: trial {k} not converged (seed {seed:#x})"
            );
            assert_eq!(o.stations.len(), dirs.len());
        }
        let (e, f) = magnitudes(&sol, &t);
        err2 += e;
        floor2 += f;
        n += dirs.len();
        normalized_errors(&sol, &t.truth, &mut z);
        chi2 += sol.reduced_chi2();
    }
    let s = Summary {
        magnitude_rms: (err2 / n as f64).sqrt(),
        floor: (floor2 / n as f64).sqrt(),
        z_rms: (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt(),
        within_2sigma: z.iter().filter(|v| v.abs() < 2.0).count() as f64 / z.len() as f64,
        mean_reduced_chi2: chi2 / TRIALS as f64,
    };
    println!(
        "{what}: |g| RMS {:.3e} m/s², noise floor {:.3e} m/s² (ratio {:.3}); normalized \
         errors RMS {:.3}, within 2σ {:.3}; mean χ²/dof {:.3} (seed {seed:#x})",
        s.magnitude_rms,
        s.floor,
        s.magnitude_rms / s.floor,
        s.z_rms,
        s.within_2sigma,
        s.mean_reduced_chi2
    );
    s
}

fn check(dirs: &[Vec3], seed: u64, name: &str) {
    let s = run(dirs, seed, Some(PRIOR_DEG), &format!("{name}, refined"));
    assert!(
        s.magnitude_rms <= 1.2 * s.floor,
        "{name}: corrected |g| RMS {:.3e} > 1.2 × noise floor {:.3e} (seed {seed:#x})",
        s.magnitude_rms,
        s.floor
    );
    assert!(
        (0.8..=1.2).contains(&s.z_rms),
        "{name}: RMS of normalized errors {:.3} (seed {seed:#x})",
        s.z_rms
    );
    assert!(
        (0.92..=0.98).contains(&s.within_2sigma),
        "{name}: fraction within 2σ {:.3} (seed {seed:#x})",
        s.within_2sigma
    );
    assert!(
        (0.7..=1.3).contains(&s.mean_reduced_chi2),
        "{name}: mean χ²/dof {:.3} (seed {seed:#x})",
        s.mean_reduced_chi2
    );
    // The same sensors with the truths taken as exact: both checks fail by far.
    let base = run(dirs, seed, None, &format!("{name}, truths exact"));
    assert!(
        base.magnitude_rms > 3.0 * base.floor,
        "{name}: the unrefined fit already meets the floor ({:.3e} vs {:.3e}): the test \
         would not see a broken refinement (seed {seed:#x})",
        base.magnitude_rms,
        base.floor
    );
    // Its errors, even scaled by √(χ²/dof) for the poor fit, do not cover the truth.
    assert!(
        !(0.8..=1.2).contains(&base.z_rms) || !(0.92..=0.98).contains(&base.within_2sigma),
        "{name}: the unrefined fit's errors cover the truth (RMS {:.3}, within 2σ {:.3}): \
         the coverage check would not see a broken refinement (seed {seed:#x})",
        base.z_rms,
        base.within_2sigma
    );
    assert!(base.mean_reduced_chi2 > 10.0, "seed {seed:#x}");
}

#[test]
fn six_positions_with_orientation_errors() {
    check(&six(), seed(), "six positions");
}

#[test]
fn twelve_positions_with_orientation_errors() {
    check(&twelve(), seed() ^ 0x12, "twelve positions");
}

#[test]
fn exact_truths_are_refined_to_nearly_zero_and_the_fit_stays_honest() {
    // No orientation errors at all: the refined angles are small against the prior and
    // the linear and refined estimates agree within their errors.
    let seed = seed() ^ 0x3;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = random_params(&mut rng, 0.3);
    let mut stations = Vec::new();
    for (s, d) in twelve().iter().enumerate() {
        let t = [d[0] * G, d[1] * G, d[2] * G];
        let l = random_noise_factor(&mut rng, 0.01, 0.05);
        let mut b = StationBuilder::new(format!("s{s}"), t);
        for _ in 0..SAMPLES {
            b.push(noisy(&mut rng, truth.predict(t, 25.0), &l), None);
        }
        stations.push(b.finish().unwrap());
    }
    let lin = solve(&stations, &SolveOptions::default()).unwrap();
    let opts = SolveOptions {
        orientation_prior_deg: Some(PRIOR_DEG),
        ..SolveOptions::default()
    };
    let sol = solve(&stations, &opts).unwrap();
    let o = sol.orientation.as_ref().unwrap();
    for (so, s) in o.stations.iter().zip(&stations) {
        let r = so.rotation_deg;
        let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        assert!(len < 0.1, "{}: {len}° (seed {seed:#x})", s.label);
        // Perpendicular to the truth.
        let dot = r[0] * s.truth[0] + r[1] * s.truth[1] + r[2] * s.truth[2];
        assert!(dot.abs() < 1e-9 * G, "seed {seed:#x}");
        assert!(so.std_deg > 0.0 && so.std_deg <= PRIOR_DEG + 1e-12);
    }
    for i in 0..3 {
        assert!((sol.params.b[i] - lin.params.b[i]).abs() < 3.0 * sol.std.b[i]);
        // The orientation uncertainty is in the errors: never smaller than the linear ones.
        assert!(sol.std.b[i] >= lin.std.b[i] * (1.0 - 1e-9));
        for j in 0..3 {
            assert!(sol.std.m[i][j] >= lin.std.m[i][j] * (1.0 - 1e-9));
        }
    }
    // Means only: the refinement is not done, and the warning says so.
    let means: Vec<Station> = stations
        .iter()
        .map(|s| Station::from_mean(s.label.clone(), s.truth, s.mean))
        .collect();
    let sol = solve(&means, &opts).unwrap();
    assert!(sol.orientation.is_none());
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, borelink_calib::Warning::OrientationNeedsWeights)));
    // A prior out of range is refused.
    let bad = SolveOptions {
        orientation_prior_deg: Some(0.0),
        ..SolveOptions::default()
    };
    assert!(solve(&stations, &bad).is_err());
}

#[test]
fn the_temperature_model_is_refined_too() {
    // The six positions at 10, 30 and 50 °C, every station off by its own 0.5° tilt: the
    // 24-parameter fit with orientation errors recovers M0, b0 and the temperature terms
    // within their errors. (Fewer sensors in a debug build, as above.)
    let seed = seed() ^ 0x24;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sigma = PRIOR_DEG.to_radians();
    let mut z = Vec::new();
    let trials = if cfg!(debug_assertions) { 8 } else { 40 };
    for trial in 0..trials {
        let mut truth = random_params(&mut rng, 0.3);
        for i in 0..3 {
            truth.b_per_c[i] = 0.005 * gauss(&mut rng);
            for j in 0..3 {
                truth.m_per_c[i][j] = 2e-4 * gauss(&mut rng);
            }
        }
        truth.ref_temp_c = 30.0;
        let mut stations = Vec::new();
        for temp in [10.0, 30.0, 50.0] {
            for (s, d) in six().iter().enumerate() {
                let nominal = Vector3::new(d[0], d[1], d[2]) * G;
                let u = nominal.normalize();
                let v = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng));
                let a = Rotation3::new((v - u * u.dot(&v)) * sigma) * nominal;
                let l = random_noise_factor(&mut rng, 0.01, 0.03);
                let mean = truth.predict([a[0], a[1], a[2]], temp);
                let mut b = StationBuilder::new(
                    format!("s{s}@{temp}"),
                    [nominal[0], nominal[1], nominal[2]],
                );
                for _ in 0..100 {
                    b.push(noisy(&mut rng, mean, &l), Some(temp));
                }
                stations.push(b.finish().unwrap());
            }
        }
        let opts = SolveOptions {
            orientation_prior_deg: Some(PRIOR_DEG),
            ..SolveOptions::default()
        };
        let sol = solve(&stations, &opts)
            .unwrap_or_else(|e| panic!("trial {trial}: {e} (seed {seed:#x})"));
        assert!(sol.temperature_fitted, "seed {seed:#x}");
        assert_eq!(sol.orientation.as_ref().unwrap().stations.len(), 18);
        assert!(
            sol.std_scale.is_none(),
            "χ²/dof {} (seed {seed:#x})",
            sol.reduced_chi2()
        );
        normalized_errors(&sol, &truth, &mut z);
        for i in 0..3 {
            z.push((sol.params.b_per_c[i] - truth.b_per_c[i]) / sol.std.b_per_c[i]);
        }
    }
    let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
    println!("temperature model, refined: normalized errors RMS {rms:.3} (seed {seed:#x})");
    assert!(
        (0.75..=1.25).contains(&rms),
        "RMS {rms:.3} (seed {seed:#x})"
    );
}
