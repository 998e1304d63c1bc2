//! Fixture-free calibration (issue 12 item 4) on synthetic MEMS sensors in random poses
//! (`support/ffsim.rs`): 15 static poses with smooth turns between them at 100 Hz.
//!
//! Over a seeded Monte Carlo the accelerometer's `M` (lower triangular, the calibrated
//! frame's convention) and `b`, and the gyroscope's `M`, lie within their reported errors:
//! the normalized errors `(θ̂ − θ)/σ̂` have an RMS near 1 and about 95 % lie within 2σ. A
//! set turned always about one axis gets the warning that the poses do not determine the
//! parameters. The seed is printed in every assertion message; set `BORELINK_MC_SEED` to
//! replay.

#![allow(clippy::needless_range_loop)]

#[path = "support/ffsim.rs"]
mod ffsim;

use borelink_calib::fixture_free::{
    solve_fixture_free, FixtureFreeError, FixtureFreeOptions, FixtureFreeWarning, Record,
};
use borelink_calib::SolveError;
use ffsim::{mems, simulate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Sensors per run. A debug build (CI's overflow-check pass) runs a few, ~100× slower
/// there, and checks each error against 5σ; the release run (the README's test command)
/// has the full count and the coverage figures.
const TRIALS: usize = if cfg!(debug_assertions) { 3 } else { 150 };
/// Degenerate sets per kind.
const DEGENERATE: usize = if cfg!(debug_assertions) { 1 } else { 5 };

fn seed() -> u64 {
    std::env::var("BORELINK_MC_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0xf1f0_0012)
}

fn record(s: &ffsim::Simulated) -> Record<'_> {
    Record {
        t: &s.t,
        accel: &s.accel,
        gyro: Some(&s.gyro),
    }
}

fn summary(z: &[f64]) -> (f64, f64) {
    let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
    let within = z.iter().filter(|v| v.abs() < 2.0).count() as f64 / z.len() as f64;
    (rms, within)
}

#[test]
fn random_poses_give_m_and_b_within_their_reported_errors() {
    let seed = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let opts = FixtureFreeOptions::default();
    let (mut za, mut zg) = (Vec::new(), Vec::new());
    let mut chi2 = 0.0;
    for trial in 0..TRIALS {
        let sc = mems(&mut rng, 15);
        let sim = simulate(&mut rng, &sc);
        let ff = solve_fixture_free(&record(&sim), &opts)
            .unwrap_or_else(|e| panic!("trial {trial}: {e} (seed {seed:#x})"));
        assert_eq!(
            ff.intervals.len(),
            16,
            "trial {trial}: intervals {:?} (seed {seed:#x})",
            ff.intervals.iter().map(|i| i.interval).collect::<Vec<_>>()
        );
        // Each interval lies inside a generated still stretch (give or take the first
        // samples of a turn, whose raised-cosine start moves the sensor by less than the
        // noise).
        for (iv, &(s, e)) in ff.intervals.iter().zip(&sim.still) {
            assert!(
                iv.interval.t_start >= s - 0.15 && iv.interval.t_end <= e + 0.15,
                "trial {trial}: {:?} in {s}..{e} (seed {seed:#x})",
                iv.interval
            );
        }
        let a = &ff.accel;
        for i in 0..3 {
            za.push((a.params.b[i] - sc.b_a[i]) / a.std.b[i]);
            for j in 0..=i {
                za.push((a.params.m[i][j] - sim.m_a_frame[i][j]) / a.std.m[i][j]);
            }
            for j in i + 1..3 {
                assert_eq!(a.params.m[i][j], 0.0);
            }
        }
        chi2 += a.chi2 / a.dof as f64;
        let g = ff.gyro.as_ref().unwrap_or_else(|| {
            panic!(
                "trial {trial}: no gyro fit {:?} (seed {seed:#x})",
                ff.warnings
            )
        });
        for i in 0..3 {
            for j in 0..3 {
                zg.push((g.params.m[i][j] - sim.m_g_frame[i][j]) / g.std.m[i][j]);
            }
            assert!(
                (g.params.b[i] - sc.b_g[i]).abs() < 5.0 * g.std.b[i],
                "trial {trial}: gyro bias {:?} vs {:?} ± {:?} (seed {seed:#x})",
                g.params.b,
                sc.b_g,
                g.std.b
            );
        }
        assert!(
            !ff.warnings
                .iter()
                .any(|w| matches!(w, FixtureFreeWarning::IllConditioned { .. })),
            "trial {trial}: {:?} (seed {seed:#x})",
            ff.warnings
        );
    }
    let (ra, wa) = summary(&za);
    let (rg, wg) = summary(&zg);
    eprintln!(
        "accel: z RMS {ra:.3}, within 2σ {wa:.3}, mean χ²/dof {:.3}; gyro: z RMS {rg:.3}, \
         within 2σ {wg:.3} (seed {seed:#x})",
        chi2 / TRIALS as f64
    );
    for z in za.iter().chain(&zg) {
        assert!(z.abs() < 5.0, "normalized error {z} (seed {seed:#x})");
    }
    if cfg!(debug_assertions) {
        return;
    }
    assert!(
        (0.8..=1.2).contains(&ra),
        "accel z RMS {ra:.3} (seed {seed:#x})"
    );
    assert!(
        (0.92..=0.98).contains(&wa),
        "accel within 2σ {wa:.3} (seed {seed:#x})"
    );
    assert!(
        (0.8..=1.2).contains(&rg),
        "gyro z RMS {rg:.3} (seed {seed:#x})"
    );
    assert!(
        (0.92..=0.98).contains(&wg),
        "gyro within 2σ {wg:.3} (seed {seed:#x})"
    );
}

#[test]
fn poses_that_do_not_determine_the_parameters_get_the_warning() {
    let seed = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xdead);
    let opts = FixtureFreeOptions::default();
    // Every turn about the body's x axis: gravity stays in one plane of the sensor.
    for trial in 0..DEGENERATE {
        let mut sc = mems(&mut rng, 15);
        sc.axis = Some([1.0, 0.0, 0.0]);
        let sim = simulate(&mut rng, &sc);
        match solve_fixture_free(&record(&sim), &opts) {
            Ok(ff) => assert!(
                ff.warnings
                    .iter()
                    .any(|w| matches!(w, FixtureFreeWarning::IllConditioned { .. })),
                "trial {trial}: {:?} (seed {seed:#x})",
                ff.warnings
            ),
            Err(e) => assert!(
                matches!(
                    e,
                    FixtureFreeError::Solve {
                        source: SolveError::RankDeficient { .. },
                        ..
                    }
                ),
                "trial {trial}: {e} (seed {seed:#x})"
            ),
        }
    }
    // Small turns: every pose within a narrow cone.
    for trial in 0..DEGENERATE {
        let mut sc = mems(&mut rng, 15);
        sc.angle_deg = (4.0, 8.0);
        let sim = simulate(&mut rng, &sc);
        let ff = solve_fixture_free(&record(&sim), &opts)
            .unwrap_or_else(|e| panic!("trial {trial}: {e} (seed {seed:#x})"));
        let ill = ff
            .warnings
            .iter()
            .find(|w| matches!(w, FixtureFreeWarning::IllConditioned { .. }));
        let text = ill
            .unwrap_or_else(|| panic!("trial {trial}: {:?} (seed {seed:#x})", ff.warnings))
            .to_string();
        assert!(text.contains("least determined"), "{text}");
    }
}
