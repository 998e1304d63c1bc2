//! The shipped calibration plans (`config/plans/*.toml`) parse and get the verdict they
//! exist for; bad plans are refused naming the key; the plan check's numbers are the
//! solver's on the same stations; truths and rig instructions follow one convention.

use std::path::PathBuf;

use borelink_calib::plan::{RigStep, DEFAULT_SAMPLES};
use borelink_calib::{
    gravity_truth, solve, Plan, SolveOptions, Station, Triad, Warning, STANDARD_GRAVITY,
};

fn plan_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/plans")
        .join(name)
}

fn load(name: &str) -> Plan {
    Plan::load(&plan_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

const BASE: &str = r#"
name = "t"
triad = "accel"
settle_s = 1.0
[stillness]
window_s = 1.0
accel_std = 0.05
gyro_std = 0.5
"#;

fn with_stations(stations: &str) -> String {
    format!("{BASE}\n{stations}")
}

fn tilts(list: &[(f64, f64)]) -> String {
    list.iter()
        .enumerate()
        .map(|(i, (p, r))| format!("[[station]]\nlabel = \"st{i}\"\npitch = {p}\nroll = {r}\n"))
        .collect()
}

#[test]
fn paper_table1_has_the_nine_positions_and_warns_about_bz_mzz() {
    let plan = load("paper-table1.toml");
    assert_eq!(plan.triad, Triad::Accel);
    assert_eq!(plan.stations.len(), 9);
    assert_eq!(plan.stations[0].label, "hm_pos");
    assert_eq!(plan.stations[8].label, "pos_8");
    let t = plan.expanded();
    assert_eq!(t[0].truth, [0.0, 0.0, STANDARD_GRAVITY]);
    assert_eq!(t[1].truth, gravity_truth(-10.0, 0.0, STANDARD_GRAVITY));
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert!(
        check
            .correlated
            .iter()
            .any(|p| (p.a == "b_z" && p.b == "M_zz") || (p.a == "M_zz" && p.b == "b_z")),
        "{:?}",
        check.correlated
    );
    assert!(
        check
            .warnings
            .iter()
            .any(|w| w.contains("b_z") && w.contains("M_zz") && w.contains("add stations")),
        "{:?}",
        check.warnings
    );
}

#[test]
fn six_position_determines_the_twelve_parameters() {
    let plan = load("six-position.toml");
    assert_eq!(plan.stations.len(), 6);
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert_eq!(check.n_params, 12);
    // The one warning: the plan check predicts what every capture of it reports, that the
    // six ±axis stations cannot tell their orientation errors from M's columns.
    assert_eq!(check.warnings.len(), 1, "{:?}", check.warnings);
    assert!(
        check.warnings[0].contains("orientation errors of 6 of 6 stations")
            && check.warnings[0].contains("however quiet"),
        "{:?}",
        check.warnings
    );
    assert!(check.condition_number.unwrap() < 1.5);
    // With the refinement off there is nothing to predict.
    let mut exact = plan.clone();
    exact.orientation_prior_deg = None;
    assert!(exact.check().warnings.is_empty());
}

#[test]
fn recommended_accel_is_well_conditioned_and_warning_free() {
    let plan = load("recommended-accel.toml");
    assert!(plan.stations.len() >= 12);
    assert_eq!(plan.samples, DEFAULT_SAMPLES);
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert_eq!(check.n_params, 12);
    let c = check.condition_number.unwrap();
    assert!(c < 5.0, "condition number {c}");
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
    assert!(check.correlated.is_empty());
    // The default verification set is derived and repeats no calibration station.
    assert!(plan.verify.len() >= 6);
    for v in plan.verify_stations() {
        for s in plan.expanded() {
            assert_ne!(v.truth, s.truth);
        }
    }
}

#[test]
fn recommended_accel_temp_determines_24_parameters() {
    let plan = load("recommended-accel-temp.toml");
    let base = load("recommended-accel.toml");
    assert_eq!(plan.temperatures_c.len(), 3);
    assert_eq!(plan.stations, base.stations);
    assert_eq!(plan.expanded().len(), 3 * base.stations.len());
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert_eq!(check.n_params, 24);
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
}

#[test]
fn turntable_200_is_the_papers_table_three() {
    let plan = load("turntable-200.toml");
    assert_eq!(plan.triad, Triad::Gyro);
    let t = plan.expanded();
    assert_eq!(t.len(), 6);
    assert_eq!(t[0].truth, [200.0, 0.0, 0.0]);
    assert_eq!(t[1].truth, [-200.0, 0.0, 0.0]);
    assert_eq!(t[5].truth, [0.0, 0.0, -200.0]);
    assert_eq!(
        t[1].rig.control_lines("imu0", None),
        vec!["rotate imu0 1 0 0 -200".to_string()]
    );
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert_eq!(check.n_params, 12);
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
    assert!(plan.verify.len() == 6);
}

#[test]
fn coplanar_truths_are_refused() {
    // Pitch only: every truth lies in the x-z plane.
    let text = with_stations(&tilts(&[
        (0.0, 0.0),
        (30.0, 0.0),
        (-30.0, 0.0),
        (60.0, 0.0),
        (-60.0, 0.0),
    ]));
    let plan = Plan::from_toml_str(&text, "coplanar.toml").unwrap();
    let check = plan.check();
    assert!(check.refused());
    assert_eq!(check.n_params, 0);
    assert!(
        check.errors[0].contains("non-coplanar"),
        "{:?}",
        check.errors
    );
}

#[test]
fn temperatures_that_cannot_give_24_parameters_are_refused() {
    // Set points 2 °C apart: below the solver's 10 °C span, so no temperature terms.
    let stations = load("recommended-accel.toml");
    let mut text = std::fs::read_to_string(plan_path("recommended-accel.toml")).unwrap();
    text = text.replace(
        "triad = \"accel\"",
        "triad = \"accel\"\ntemperatures_c = [24.0, 26.0]",
    );
    let plan = Plan::from_toml_str(&text, "narrow.toml").unwrap();
    assert_eq!(plan.stations, stations.stations);
    let check = plan.check();
    assert!(check.refused());
    assert!(
        check.errors[0].contains("24 parameters"),
        "{:?}",
        check.errors
    );
}

fn refused_with(text: &str, key: &str, station: Option<usize>) {
    let e = Plan::from_toml_str(text, "bad.toml").unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("bad.toml"), "{msg}");
    assert!(msg.contains(key), "{msg} should name {key}");
    assert_eq!(e.station.as_ref().map(|s| s.1), station, "{msg}");
}

#[test]
fn bad_plans_are_refused_naming_the_key() {
    let ok = tilts(&[(0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (0.0, 180.0)]);
    assert!(Plan::from_toml_str(&with_stations(&ok), "ok.toml").is_ok());
    refused_with(&format!("{BASE}\nbogus = 1\n{ok}"), "bogus", None);
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\nlabel = \"x\"\npitch = 1.0\nroll = 2.0\nspin = 3\n"
        )),
        "spin",
        None,
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\nlabel = \"steep\"\npitch = 95.0\nroll = 0.0\n"
        )),
        "pitch",
        Some(4),
    );
    refused_with(
        &with_stations(&format!("{ok}[[station]]\nlabel = \"half\"\npitch = 5.0\n")),
        "'half', key 'roll'",
        Some(4),
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\nlabel = \"nan\"\npitch = nan\nroll = 0.0\n"
        )),
        "pitch",
        Some(4),
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\nlabel = \"zero\"\ngravity = [0.0, 0.0, 0.0]\n"
        )),
        "gravity",
        Some(4),
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\nlabel = \"spin\"\naxis = \"x\"\nrate = 200.0\ndirection = \"cw\"\n"
        )),
        "gyro station in a accel plan",
        Some(4),
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[station]]\npitch = 1.0\nroll = 1.0\ngravity = [1.0, 0.0, 0.0]\n"
        )),
        "'s4'",
        Some(4),
    );
    refused_with(
        &format!("samples = 5\n{}", with_stations(&ok)),
        "samples",
        None,
    );
    refused_with(
        &with_stations(&ok).replace("accel_std = 0.05", "accel_std = 0.0"),
        "stillness.accel_std",
        None,
    );
    refused_with(
        &with_stations(&ok).replace("settle_s = 1.0", "settle_s = -1.0"),
        "settle_s",
        None,
    );
    refused_with(
        &format!("gravity = 1.0\n{}", with_stations(&ok)),
        "gravity",
        None,
    );
    refused_with(
        &format!("temperatures_c = [20.0, 20.0]\n{}", with_stations(&ok)),
        "temperatures_c",
        None,
    );
    refused_with(
        &format!("station_timeout_s = 0.5\n{}", with_stations(&ok)),
        "station_timeout_s",
        None,
    );
    refused_with(
        &with_stations(&format!(
            "{ok}[[verify]]\nlabel = \"again\"\npitch = 10.0\nroll = 0.0\n"
        )),
        "'again'",
        Some(0),
    );
    let gyro = |extra: &str| {
        format!(
            "{}\n[[station]]\nlabel = \"g\"\naxis = \"x\"\n{extra}",
            BASE.replace("\"accel\"", "\"gyro\"")
        )
    };
    refused_with(&gyro("rate = 0.0\ndirection = \"cw\"\n"), "rate", Some(0));
    refused_with(
        &gyro("rate = 10.0\ndirection = \"up\"\n"),
        "direction",
        Some(0),
    );
    refused_with(
        &gyro("rate = 10.0\ndirection = \"cw\"\n").replace("axis = \"x\"", "axis = \"w\""),
        "axis",
        Some(0),
    );
}

#[test]
fn the_check_reports_the_solvers_numbers_on_the_same_stations() {
    for name in [
        "paper-table1.toml",
        "recommended-accel.toml",
        "recommended-accel-temp.toml",
    ] {
        let plan = load(name);
        let check = plan.check();
        // The same truths, now measured by a sensor with a gain, a cross-axis term and a
        // bias, and per-axis noise: the design analysis must not depend on the measurements.
        let stations: Vec<Station> = plan
            .expanded()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let t = s.truth;
                // Deterministic "noise" of a few mg so the equal-weight fit has residuals.
                let e = |k: usize| 0.02 * ((7 * i + 3 * k) as f64).sin();
                let m = [
                    1.02 * t[0] + 0.01 * t[1] + 0.05 + e(0),
                    0.98 * t[1] - 0.02 * t[2] - 0.03 + e(1),
                    1.01 * t[2] + 0.2 + e(2),
                ];
                let cov = [[2e-6, 0.0, 0.0], [0.0, 2e-6, 0.0], [0.0, 0.0, 2e-6]];
                let st = Station::from_summary(s.label.clone(), t, m, cov, 1000);
                match s.temp_c {
                    Some(c) => st.with_temp(c),
                    None => st,
                }
            })
            .collect();
        let sol = solve(&stations, &SolveOptions::default()).unwrap();
        let c = check.condition_number.unwrap();
        assert!(
            (c - sol.condition_number).abs() <= 1e-9 * c,
            "{name}: {c} vs {}",
            sol.condition_number
        );
        assert_eq!(check.n_params, sol.n_params, "{name}");
        // Equal weights (means only): the solver's condition number is the same design's.
        let means: Vec<Station> = stations
            .iter()
            .map(|s| {
                let st = Station::from_mean(s.label.clone(), s.truth, s.mean);
                match s.temp_c {
                    Some(c) => st.with_temp(c),
                    None => st,
                }
            })
            .collect();
        let eq = solve(&means, &SolveOptions::default()).unwrap();
        assert!(
            (c - eq.condition_number).abs() <= 1e-9 * c,
            "{name}: {c} vs equal-weight {}",
            eq.condition_number
        );
        assert_eq!(check.correlated.len(), eq.correlated.len(), "{name}");
        let solver_pairs: Vec<(String, String)> = sol
            .warnings
            .iter()
            .filter_map(|w| match w {
                Warning::Correlated(p) => Some((p.a.clone(), p.b.clone())),
                _ => None,
            })
            .collect();
        let plan_pairs: Vec<(String, String)> = check
            .correlated
            .iter()
            .map(|p| (p.a.clone(), p.b.clone()))
            .collect();
        assert_eq!(plan_pairs, solver_pairs, "{name}");
        for (p, q) in check.correlated.iter().zip(&sol.correlated) {
            assert!((p.correlation - q.correlation).abs() < 1e-9, "{name}");
            assert_eq!(p.advice, q.advice, "{name}");
        }
    }
}

#[test]
fn gravity_vectors_become_the_pose_that_gives_them() {
    let text = with_stations(
        "[[station]]\nlabel = \"a\"\ngravity = [1.0, 0.0, 0.0]\n\
         [[station]]\nlabel = \"b\"\ngravity = [0.0, 0.0, -2.0]\n\
         [[station]]\nlabel = \"c\"\ngravity = [0.5, -0.5, 0.7071067811865476]\n\
         [[station]]\nlabel = \"d\"\npitch = -10.0\nroll = 0.0\nyaw = 30.0\n",
    );
    let plan = Plan::from_toml_str(&text, "g.toml").unwrap();
    let g = STANDARD_GRAVITY;
    for s in plan.expanded() {
        // The rig pose, through the control socket's (= gravity_truth's) convention,
        // reproduces the station's truth.
        let RigStep::Pose {
            pitch_deg,
            roll_deg,
            ..
        } = s.rig
        else {
            panic!("not a pose")
        };
        let back = gravity_truth(pitch_deg, roll_deg, g);
        for k in 0..3 {
            assert!(
                (back[k] - s.truth[k]).abs() < 1e-9,
                "{}: {back:?} vs {:?}",
                s.label,
                s.truth
            );
        }
    }
    let st = plan.expanded();
    assert_eq!(
        st[0].rig.control_lines("imu0", None),
        vec!["still imu0".to_string(), "pose imu0 90 0 0".to_string()]
    );
    assert_eq!(
        st[3].rig.control_lines("imu1", Some(50.0)),
        vec![
            "temp imu1 50".to_string(),
            "still imu1".to_string(),
            "pose imu1 -10 0 30".to_string()
        ]
    );
    assert_eq!(
        st[3].rig.sentence(None),
        "set the rig to pitch −10°, roll 0°, yaw 30° and hold it still"
    );
}

#[test]
fn the_orientation_prior_is_on_for_accelerometer_plans_unless_turned_off() {
    let ok = tilts(&[(0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (0.0, 180.0)]);
    let p = Plan::from_toml_str(&with_stations(&ok), "ok.toml").unwrap();
    assert_eq!(p.orientation_prior_deg, Some(0.5));
    assert_eq!(load("six-position.toml").orientation_prior_deg, Some(0.5));
    let p = Plan::from_toml_str(
        &format!("orientation_prior_deg = 1.25\n{BASE}\n{ok}"),
        "ok.toml",
    )
    .unwrap();
    assert_eq!(p.orientation_prior_deg, Some(1.25));
    let p = Plan::from_toml_str(
        &format!("orientation_prior_deg = 0\n{BASE}\n{ok}"),
        "ok.toml",
    )
    .unwrap();
    assert_eq!(p.orientation_prior_deg, None);
    for bad in ["-1", "10.5", "nan"] {
        refused_with(
            &format!("orientation_prior_deg = {bad}\n{BASE}\n{ok}"),
            "orientation_prior_deg",
            None,
        );
    }
    // Gyroscope plans have no gravity truths to refine.
    let gyro = load("turntable-200.toml");
    assert_eq!(gyro.orientation_prior_deg, None);
    let text = std::fs::read_to_string(plan_path("turntable-200.toml")).unwrap();
    let text = text.replacen("\n[", "\norientation_prior_deg = 0.5\n[", 1);
    refused_with(&text, "orientation_prior_deg", None);
}
