//! The simulated rig's `turn` (known-angle gyroscope, issue 12 item 3) feeds the known-angle
//! solve: a simulated gyroscope with a configured `M`, `b` and its default noise, turned
//! ±360° about each axis at 70 °/s (5.14 s: not a whole number of samples) by
//! `SimulatedImu::start_turn` (the control socket's `turn` line) with still samples before
//! and after each turn, plus two static stations, integrated by
//! `borelink_calib::AngleIntegrator` and solved by `solve_known_angle`: the configured `M`
//! and `b` come back within 4σ of their reported errors. (With the instantaneous rate in
//! place of the mean over each sample period, `M` is off by ~50σ: the test fails.)

#![allow(clippy::needless_range_loop)]

use borelink_calib::{solve_known_angle, AngleIntegrator, SolveOptions, TurnRecord};
use borelink_imu::config::TriadConfig;
use borelink_imu::{SimulatedConfig, SimulatedImu, Turn};

const M: [[f64; 3]; 3] = [
    [1.015, -0.009, 0.011],
    [0.007, 0.982, -0.013],
    [-0.012, 0.010, 1.024],
];
const B: [f64; 3] = [0.8, -1.5, 0.6];

fn station(imu: &mut SimulatedImu, label: &str, angle: [f64; 3], turn: Option<Turn>) -> TurnRecord {
    let mut it = AngleIntegrator::new(label, angle);
    // Still samples first (the turn must start and end inside the station's samples).
    for _ in 0..20 {
        let s = imu.next_sample();
        it.push(s.t, s.gyro).unwrap();
    }
    let n = match turn {
        Some(t) => {
            imu.start_turn(t).unwrap();
            // The turn and 1 s still after it.
            ((t.duration_s() + 1.0) * imu.rate_hz()).round() as usize
        }
        None => 980,
    };
    for _ in 0..n {
        let s = imu.next_sample();
        it.push(s.t, s.gyro).unwrap();
    }
    assert!(!imu.rig().turning(), "{label}: the turn must have ended");
    it.finish().unwrap()
}

#[test]
fn turns_on_the_simulated_rig_recover_the_configured_gyro() {
    let cfg = SimulatedConfig {
        rate_hz: 100.0,
        seed: 12,
        gyro: TriadConfig {
            m: Some(M),
            b: Some(B),
            mt: Some([[0.0; 3]; 3]),
            bt: Some([0.0; 3]),
            noise_density: None,
            bias_walk: Some(0.0),
        },
        ..SimulatedConfig::default()
    };
    let mut imu = SimulatedImu::new(&cfg).unwrap();
    let mut recs = vec![station(&mut imu, "still a", [0.0; 3], None)];
    for (k, name) in ["x", "y", "z"].iter().enumerate() {
        for sign in [1.0, -1.0] {
            let mut axis = [0.0; 3];
            axis[k] = 1.0;
            let turn = Turn {
                axis,
                angle_deg: 360.0 * sign,
                rate_deg_s: 70.0,
            };
            let angle = axis.map(|a| a * 360.0 * sign);
            recs.push(station(
                &mut imu,
                &format!("{sign:+}{name}"),
                angle,
                Some(turn),
            ));
        }
    }
    recs.push(station(&mut imu, "still b", [0.0; 3], None));
    let sol = solve_known_angle(&recs, &SolveOptions::default()).unwrap();
    let s = &sol.solution;
    assert!(s.weighted, "{:?}", sol.warnings);
    assert!(sol.warnings.is_empty(), "{:?}", sol.warnings);
    for i in 0..3 {
        let z = (s.params.b[i] - B[i]) / s.std.b[i];
        assert!(z.abs() < 4.0, "b_{i} {} ± {}", s.params.b[i], s.std.b[i]);
        for j in 0..3 {
            let z = (s.params.m[i][j] - M[i][j]) / s.std.m[i][j];
            assert!(
                z.abs() < 4.0,
                "M_{i}{j} {} ± {}",
                s.params.m[i][j],
                s.std.m[i][j]
            );
        }
    }
    // The rig turned exactly: angle residuals are noise (a few hundredths of a degree).
    for t in &sol.turns {
        assert!(t.residual_deg.iter().all(|r| r.abs() < 0.2), "{t:?}");
    }
    assert!(s.reduced_chi2() < 2.5, "{}", s.reduced_chi2());
}
