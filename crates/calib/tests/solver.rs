//! Solver behaviour beyond the paper's tables: exact recovery, refusals with a reason,
//! outliers, temperature decisions.

#![allow(clippy::needless_range_loop)]

mod common;

use borelink_calib::{
    gravity_truth, solve, SolveError, SolveOptions, Station, StationBuilder, TriadParams, Warning,
    Weighting,
};
use common::{noisy, random_params, unit};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn six_position(truth: &TriadParams, g: f64) -> Vec<Station> {
    let dirs = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    dirs.iter()
        .enumerate()
        .map(|(i, d)| {
            let t = [g * d[0], g * d[1], g * d[2]];
            Station::from_mean(format!("p{i}"), t, truth.predict(t, 25.0))
        })
        .collect()
}

#[test]
fn noise_free_data_are_recovered_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let truth = random_params(&mut rng, 0.4);
    let sol = solve(&six_position(&truth, 9.80665), &SolveOptions::default()).unwrap();
    for i in 0..3 {
        assert!((sol.params.b[i] - truth.b[i]).abs() < 1e-10);
        for j in 0..3 {
            assert!((sol.params.m[i][j] - truth.m[i][j]).abs() < 1e-10);
        }
    }
    assert!(sol.residual_rms < 1e-10);
    assert!(sol.condition_number < 2.0);
    assert!(sol.correlated.is_empty());
    // Correction with the solved parameters returns the truth.
    let t = gravity_truth(20.0, -35.0, 9.80665);
    let back = sol.params.correct(truth.predict(t, 25.0), 25.0).unwrap();
    for k in 0..3 {
        assert!((back[k] - t[k]).abs() < 1e-9);
    }
}

#[test]
fn unsolvable_designs_are_refused_with_a_reason() {
    let truth = TriadParams::IDENTITY;
    let st = six_position(&truth, 1.0);
    assert_eq!(
        solve(&st[..3], &SolveOptions::default()),
        Err(SolveError::TooFewStations { got: 3, need: 4 })
    );
    // Coplanar truths (all on the plane z = 1): affine rank 2.
    let plane: Vec<Station> = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.3]]
        .iter()
        .enumerate()
        .map(|(i, xy)| {
            let t = [xy[0], xy[1], 1.0];
            Station::from_mean(format!("q{i}"), t, truth.predict(t, 25.0))
        })
        .collect();
    assert_eq!(
        solve(&plane, &SolveOptions::default()),
        Err(SolveError::InsufficientDirections { rank: 2 })
    );
    // Repeating one direction does not help.
    let same: Vec<Station> = (0..8)
        .map(|i| Station::from_mean(format!("r{i}"), [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]))
        .collect();
    assert_eq!(
        solve(&same, &SolveOptions::default()),
        Err(SolveError::InsufficientDirections { rank: 0 })
    );
    // Non-finite input names the station.
    let mut bad = st.clone();
    bad[2].mean[1] = f64::NAN;
    match solve(&bad, &SolveOptions::default()) {
        Err(SolveError::NonFinite { station, what }) => {
            assert_eq!(station, "p2");
            assert_eq!(what, "measurement");
        }
        other => panic!("{other:?}"),
    }
    // Four stations, means only: zero dof, no uncertainty.
    // +x, +y, -y, +z: four non-coplanar truths.
    let four = [st[0].clone(), st[2].clone(), st[3].clone(), st[4].clone()];
    assert_eq!(
        solve(&four, &SolveOptions::default()),
        Err(SolveError::NoDegreesOfFreedom)
    );
    // ... but with covariances the exact fit has a known uncertainty.
    let cov = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]];
    let four_cov: Vec<Station> = four
        .iter()
        .map(|s| Station::from_summary(s.label.clone(), s.truth, s.mean, cov, 100))
        .collect();
    let sol = solve(&four_cov, &SolveOptions::default()).unwrap();
    assert_eq!(sol.dof, 0);
    assert!(sol.std.b[0] > 0.0 && sol.std.b[0].is_finite());
    // Singular covariance: refused, naming the station.
    let mut sing = four_cov.clone();
    sing[1].cov = Some([[1e-4, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1e-4]]);
    assert_eq!(
        solve(&sing, &SolveOptions::default()),
        Err(SolveError::SingularWeights {
            station: "p2".into()
        })
    );
    // ... and solvable with equal weights.
    let opts = SolveOptions {
        weighting: Weighting::Equal,
        ..SolveOptions::default()
    };
    assert!(solve(&sing, &opts).is_err()); // still zero dof
    let mut six_sing: Vec<Station> = st
        .iter()
        .map(|s| Station::from_summary(s.label.clone(), s.truth, s.mean, cov, 10))
        .collect();
    six_sing[0].cov = Some([[0.0; 3]; 3]);
    assert!(solve(&six_sing, &SolveOptions::default()).is_err());
    assert!(solve(&six_sing, &opts).is_ok());
}

#[test]
fn nearly_coplanar_truths_are_rank_deficient_not_nan() {
    // Truths on z = 1 except one lifted by 1e-10: affinely 3-D, numerically hopeless.
    let truth = TriadParams::IDENTITY;
    let st: Vec<Station> = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 1.0, 1e-10],
        [0.5, 0.2, 0.0],
    ]
    .iter()
    .enumerate()
    .map(|(i, d)| {
        let t = [d[0], d[1], 1.0 + d[2]];
        Station::from_mean(format!("n{i}"), t, truth.predict(t, 25.0))
    })
    .collect();
    match solve(&st, &SolveOptions::default()) {
        Err(SolveError::RankDeficient {
            condition_number,
            combination,
        }) => {
            assert!(condition_number > 1e10);
            assert!(
                combination.contains("M_") && combination.contains("b_"),
                "{combination}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_outlier_station_is_named() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = random_params(&mut rng, 0.2);
    let l = [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]];
    let mut stations = Vec::new();
    for s in 0..14 {
        let t = unit(&mut rng);
        let mut mean = truth.predict(t, 25.0);
        if s == 5 {
            mean[1] += 0.02; // 20σ of the station mean (σ/√100 = 0.001)
        }
        let mut b = StationBuilder::new(format!("s{s}"), t);
        for _ in 0..100 {
            b.push(noisy(&mut rng, mean, &l), None);
        }
        stations.push(b.finish().unwrap());
    }
    let sol = solve(&stations, &SolveOptions::default()).unwrap();
    let outliers: Vec<&str> = sol
        .stations
        .iter()
        .filter(|s| s.outlier)
        .map(|s| s.label.as_str())
        .collect();
    assert_eq!(outliers, vec!["s5"]);
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::Outlier { station, .. } if station == "s5")));
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::PoorFit { .. })));
    // Without it, the fit is clean.
    stations.remove(5);
    let sol = solve(&stations, &SolveOptions::default()).unwrap();
    assert!(sol.stations.iter().all(|s| !s.outlier));
    assert!(!sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::PoorFit { .. })));
}

#[test]
fn temperature_decisions_are_reported() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = random_params(&mut rng, 0.2);
    let mut st = six_position(&truth, 1.0);
    st.extend(six_position(&truth, 1.0));
    // Span of 4 °C: constants with a warning.
    for (i, s) in st.iter_mut().enumerate() {
        s.temp_c = Some(20.0 + (i % 5) as f64);
    }
    let sol = solve(&st, &SolveOptions::default()).unwrap();
    assert!(!sol.temperature_fitted);
    assert!(
        (sol.params.ref_temp_c - st.iter().map(|s| s.temp_c.unwrap()).sum::<f64>() / 12.0).abs()
            < 1e-12
    );
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::TemperatureSpanTooSmall { .. })));
    // Some stations lack a temperature.
    st[3].temp_c = None;
    let sol = solve(&st, &SolveOptions::default()).unwrap();
    assert!(sol.warnings.contains(&Warning::TemperatureIncomplete));
    // Enough span but temperature confounded with orientation (T follows truth_x).
    for s in st.iter_mut() {
        s.temp_c = Some(25.0 + 10.0 * s.truth[0]);
    }
    let sol = solve(&st, &SolveOptions::default()).unwrap();
    assert!(!sol.temperature_fitted);
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::TemperatureNotIdentifiable { .. })));
}

#[test]
fn equal_weight_outliers_use_per_axis_noise_and_t_levels() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = random_params(&mut rng, 0.2);
    // Axis noise differs by 10x: x 0.001, y 0.01, z 0.001.
    let sig = [0.001, 0.01, 0.001];
    let mut stations: Vec<Station> = (0..24)
        .map(|s| {
            let t = unit(&mut rng);
            let mut m = truth.predict(t, 25.0);
            for k in 0..3 {
                m[k] += sig[k] * common::gauss(&mut rng);
            }
            Station::from_mean(format!("s{s}"), t, m)
        })
        .collect();
    let clean = solve(&stations, &SolveOptions::default()).unwrap();
    assert!(clean.stations.iter().all(|s| !s.outlier));
    // Per-axis standard errors follow the per-axis noise.
    assert!(clean.std.b[1] > 4.0 * clean.std.b[0]);
    stations[7].mean[2] += 0.02; // 20σ on the quiet z axis
    let sol = solve(&stations, &SolveOptions::default()).unwrap();
    let flagged: Vec<&str> = sol
        .stations
        .iter()
        .filter(|s| s.outlier)
        .map(|s| s.label.as_str())
        .collect();
    assert_eq!(flagged, vec!["s7"]);
}
