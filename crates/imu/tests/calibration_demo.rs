//! End-to-end calibration demonstration on the simulated sensor: script rig poses and
//! turntable rates, capture samples, solve with `borelink-calib`, and check the fit recovers
//! the configured truth within its own standard errors. This pins the simulator's
//! conventions (row-major M, Table I gravity, deg/s) to the calibration math's.

use borelink_calib::{gravity_truth, solve, SolveOptions, Station, TemperatureModel};
use borelink_imu::{Pose, Rotation, SimulatedConfig, SimulatedImu, TemperatureProfile};

fn cfg() -> SimulatedConfig {
    let mut c = SimulatedConfig {
        rate_hz: 100.0,
        seed: 21,
        ..Default::default()
    };
    c.accel.bias_walk = Some(0.0);
    c.gyro.bias_walk = Some(0.0);
    c
}

/// Six faces plus 45° tilts: separates every bias from every scale term.
fn poses() -> Vec<(f64, f64)> {
    vec![
        (0.0, 0.0),
        (0.0, 180.0),
        (90.0, 0.0),
        (-90.0, 0.0),
        (0.0, 90.0),
        (0.0, -90.0),
        (45.0, 45.0),
        (-45.0, 45.0),
        (45.0, -135.0),
        (30.0, 120.0),
    ]
}

fn check(name: &str, got: f64, want: f64, sd: f64) {
    assert!(
        (got - want).abs() <= 5.0 * sd + 1e-9,
        "{name}: fit {got} vs truth {want} (σ {sd})"
    );
}

#[test]
fn simulator_matches_calib_gravity_convention() {
    for (p, r) in poses() {
        let mine = Pose::new(p, r).gravity_direction().map(|d| d * 9.80665);
        let theirs = gravity_truth(p, r, 9.80665);
        for i in 0..3 {
            assert!((mine[i] - theirs[i]).abs() < 1e-12, "({p},{r})");
        }
    }
}

#[test]
fn accelerometer_fit_recovers_configured_truth() {
    let mut imu = SimulatedImu::new(&cfg()).unwrap();
    let mut stations = Vec::new();
    for (p, r) in poses() {
        imu.set_pose(Pose::new(p, r));
        let truth = imu.truth().accel;
        let samples: Vec<[f64; 3]> = imu.samples(500).iter().map(|s| s.accel).collect();
        stations.push(Station::from_samples(format!("p{p} r{r}"), truth, &samples).unwrap());
    }
    let sol = solve(&stations, &SolveOptions::default()).unwrap();
    let want = *imu.accel_model();
    for i in 0..3 {
        check(&format!("b{i}"), sol.params.b[i], want.b[i], sol.std.b[i]);
        for j in 0..3 {
            check(
                &format!("m{i}{j}"),
                sol.params.m[i][j],
                want.m[i][j],
                sol.std.m[i][j],
            );
        }
    }
    // The noise-limited residual: per-sample 2.1e-2 m/s² averaged over 500 samples.
    assert!(sol.residual_rms < 5e-3, "residual {}", sol.residual_rms);
}

#[test]
fn gyroscope_turntable_fit_recovers_configured_truth() {
    let mut imu = SimulatedImu::new(&cfg()).unwrap();
    let mut stations = Vec::new();
    let axes = [
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [1.0, 1.0, 0.0],
    ];
    for axis in axes {
        for rate in [-90.0, -30.0, 30.0, 90.0] {
            imu.set_rotation(Some(Rotation {
                axis,
                rate_deg_s: rate,
            }))
            .unwrap();
            let truth = imu.truth().gyro;
            let samples: Vec<[f64; 3]> = imu.samples(300).iter().map(|s| s.gyro).collect();
            stations
                .push(Station::from_samples(format!("{axis:?} {rate}"), truth, &samples).unwrap());
        }
    }
    let sol = solve(&stations, &SolveOptions::default()).unwrap();
    let want = *imu.gyro_model();
    for i in 0..3 {
        check(
            &format!("gyro b{i}"),
            sol.params.b[i],
            want.b[i],
            sol.std.b[i],
        );
        for j in 0..3 {
            check(
                &format!("gyro m{i}{j}"),
                sol.params.m[i][j],
                want.m[i][j],
                sol.std.m[i][j],
            );
        }
    }
}

#[test]
fn temperature_terms_recovered_over_a_30_degree_span() {
    let mut c = cfg();
    c.temperature = TemperatureProfile::Constant { celsius: 25.0 };
    let mut imu = SimulatedImu::new(&c).unwrap();
    let mut stations = Vec::new();
    for temp in [10.0, 25.0, 40.0] {
        imu.set_temperature(Some(temp));
        for (p, r) in poses() {
            imu.set_pose(Pose::new(p, r));
            let truth = imu.truth().accel;
            let s = imu.samples(400);
            let mean_t = s.iter().map(|s| s.temp_c).sum::<f64>() / s.len() as f64;
            let acc: Vec<[f64; 3]> = s.iter().map(|s| s.accel).collect();
            stations.push(
                Station::from_samples(format!("{temp} {p} {r}"), truth, &acc)
                    .unwrap()
                    .with_temp(mean_t),
            );
        }
    }
    let opts = SolveOptions {
        temperature: TemperatureModel::Auto,
        ref_temp_c: Some(imu.t0_c()),
        ..Default::default()
    };
    let sol = solve(&stations, &opts).unwrap();
    assert!(sol.temperature_fitted);
    let want = *imu.accel_model();
    for i in 0..3 {
        check(
            &format!("bt{i}"),
            sol.params.b_per_c[i],
            want.bt[i],
            sol.std.b_per_c[i],
        );
        check(&format!("b{i}"), sol.params.b[i], want.b[i], sol.std.b[i]);
        check(
            &format!("mt{i}{i}"),
            sol.params.m_per_c[i][i],
            want.mt[i][i],
            sol.std.m_per_c[i][i],
        );
    }
}
