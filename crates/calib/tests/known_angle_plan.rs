//! Known-angle plans (issue 12 item 3): `kind = "turn"` and `kind = "still"` stations parse
//! (errors name the station and the key), the shipped `gyro-known-angle.toml` gets its
//! verdict, the check refuses turns about two axes and warns about one-way turns, and the
//! rig lines and sentences follow the control socket's `turn` line.

use std::path::PathBuf;

use borelink_calib::plan::{RigStep, StationKind};
use borelink_calib::{Plan, Triad};

fn plan_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/plans")
        .join(name)
}

const BASE: &str = r#"
name = "t"
triad = "gyro"
settle_s = 1.0
[stillness]
window_s = 1.0
accel_std = 0.05
gyro_std = 0.5
"#;

fn turn(label: &str, axis: &str, angle: f64) -> String {
    format!(
        "[[station]]\nlabel = \"{label}\"\nkind = \"turn\"\naxis = \"{axis}\"\nangle_deg = {angle}\nrate_deg_s = 90.0\n"
    )
}

fn still(label: &str) -> String {
    format!("[[station]]\nlabel = \"{label}\"\nkind = \"still\"\n")
}

#[test]
fn the_shipped_plan_determines_the_twelve_parameters() {
    let plan = Plan::load(&plan_path("gyro-known-angle.toml")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(plan.triad, Triad::Gyro);
    let t = plan.expanded();
    assert_eq!(t.len(), 8);
    assert_eq!(t[0].truth, [0.0; 3]);
    // A turn's design truth is its mean rate: ±90 °/s about its axis.
    assert_eq!(t[1].truth, [90.0, 0.0, 0.0]);
    assert_eq!(t[2].truth, [-90.0, 0.0, 0.0]);
    assert_eq!(t[6].truth, [0.0, 0.0, -90.0]);
    assert_eq!(
        t[2].rig.control_lines("0", None),
        vec!["turn 0 1 0 0 -360 90".to_string()]
    );
    assert_eq!(
        t[2].rig.sentence(None),
        "turn the sensor 360° anticlockwise about x at 90 °/s, then hold it still"
    );
    assert_eq!(
        t[7].rig.control_lines("0", None),
        vec!["still 0".to_string(), "pose 0 0 180 0".to_string()]
    );
    assert_eq!(
        plan.stations[1].kind.angle_vector(),
        Some([360.0, 0.0, 0.0])
    );
    assert_eq!(plan.stations[0].kind.angle_vector(), Some([0.0; 3]));
    let check = plan.check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert_eq!(check.n_params, 12);
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
    let c = check.condition_number.unwrap();
    assert!((c - 1.0).abs() < 1e-9, "{c}");
}

#[test]
fn turns_about_two_axes_are_refused_and_one_way_turns_warned() {
    let two: String = [
        still("s"),
        turn("a", "x", 360.0),
        turn("b", "x", -360.0),
        turn("c", "y", 360.0),
        turn("d", "y", -360.0),
    ]
    .concat();
    let check = Plan::from_toml_str(&format!("{BASE}{two}"), "two.toml")
        .unwrap()
        .check();
    assert!(check.refused());
    assert_eq!(check.n_params, 0);
    assert!(
        check.errors.iter().any(|e| e.contains("cannot determine")),
        "{:?}",
        check.errors
    );
    let oneway: String = [
        still("s"),
        still("s2"),
        turn("a", "x", 360.0),
        turn("b", "y", 360.0),
        turn("c", "z", 360.0),
        turn("d", "z", 720.0),
    ]
    .concat();
    let check = Plan::from_toml_str(&format!("{BASE}{oneway}"), "oneway.toml")
        .unwrap()
        .check();
    assert!(!check.refused(), "{:?}", check.errors);
    assert!(
        check
            .warnings
            .iter()
            .any(|w| w.contains("axis x is turned one way only")),
        "{:?}",
        check.warnings
    );
    // An arbitrary axis: the sentence names it.
    let p = Plan::from_toml_str(
        &format!(
            "{BASE}[[station]]\nkind = \"turn\"\naxis = [1.0, 1.0, 0.0]\nangle_deg = 90\nrate_deg_s = 45\n"
        ),
        "diag.toml",
    )
    .unwrap();
    let StationKind::Turn { angle_deg, .. } = p.stations[0].kind else {
        panic!("{:?}", p.stations[0].kind)
    };
    assert_eq!(angle_deg, 90.0);
    let RigStep::Turn { rate_deg_s, .. } = p.stations[0].kind.rig() else {
        panic!()
    };
    assert_eq!(rate_deg_s, 45.0);
    assert!(p.expanded()[0]
        .rig
        .sentence(None)
        .contains("clockwise about axis (1, 1, 0) at 45 °/s"));
}

fn refused_with(stations: &str, key: &str) {
    let e = Plan::from_toml_str(&format!("{BASE}{stations}"), "bad.toml").unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("bad.toml") && msg.contains(key),
        "{msg} should name {key}"
    );
    assert_eq!(e.station.as_ref().map(|s| s.1), Some(0), "{msg}");
}

#[test]
fn bad_turn_stations_are_refused_naming_the_key() {
    refused_with("[[station]]\nkind = \"spin\"\n", "'kind'");
    refused_with(
        "[[station]]\nkind = \"turn\"\naxis = \"x\"\nrate_deg_s = 90\n",
        "'angle_deg'",
    );
    refused_with(
        "[[station]]\nkind = \"turn\"\naxis = \"x\"\nangle_deg = 0\nrate_deg_s = 90\n",
        "'angle_deg'",
    );
    refused_with(
        "[[station]]\nkind = \"turn\"\naxis = \"x\"\nangle_deg = 90\nrate_deg_s = -1\n",
        "'rate_deg_s'",
    );
    refused_with(
        "[[station]]\nkind = \"turn\"\naxis = \"w\"\nangle_deg = 90\nrate_deg_s = 1\n",
        "'axis'",
    );
    refused_with(
        "[[station]]\nkind = \"turn\"\naxis = \"x\"\nangle_deg = 90\nrate_deg_s = 9\npitch = 1\n",
        "axis, angle_deg and rate_deg_s only",
    );
    refused_with(
        "[[station]]\naxis = \"x\"\nangle_deg = 90\nrate_deg_s = 9\n",
        "kind = \"turn\"",
    );
    refused_with(
        "[[station]]\nkind = \"still\"\nangle_deg = 9\n",
        "pitch, roll and yaw only",
    );
    refused_with("[[station]]\nkind = \"still\"\npitch = 91\n", "'pitch'");
    // A gyroscope station in an accelerometer plan.
    let e = Plan::from_toml_str(
        &format!(
            "{}{}",
            BASE.replace("\"gyro\"", "\"accel\""),
            turn("a", "x", 90.0)
        ),
        "bad.toml",
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("a gyro station in a accel plan"),
        "{e}"
    );
}
