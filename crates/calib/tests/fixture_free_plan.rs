//! Fixture-free plans (issue 12 item 4): `kind = "unknown"` stations parse with an optional
//! pose hint (errors name the station and the key), a plan is all unknown or all known
//! (mixing refused), the shipped `accel-fixture-free.toml` gets its verdict, the check
//! refuses fewer than 10 poses and warns below 12 and about what the hints predict (an
//! axis that never sees gravity both ways, coplanar poses), and the rig lines and
//! sentences use the hint only.

use std::path::PathBuf;

use borelink_calib::plan::{RigStep, StationKind};
use borelink_calib::{Plan, Triad};

fn plan_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/plans")
        .join(name)
}

const BASE: &str = r#"
name = "ff"
triad = "accel"
settle_s = 1.0
[stillness]
window_s = 1.0
accel_std = 0.05
gyro_std = 0.5
"#;

fn unknown(label: &str, pitch: f64, roll: f64) -> String {
    format!(
        "[[station]]\nlabel = \"{label}\"\nkind = \"unknown\"\npitch = {pitch}\nroll = {roll}\n"
    )
}

/// The shipped plan's 14 hints as (pitch, roll).
fn shipped_hints() -> Vec<(f64, f64)> {
    let plan = Plan::load(&plan_path("accel-fixture-free.toml")).unwrap();
    plan.stations
        .iter()
        .map(|s| match s.kind {
            StationKind::Unknown { hint: Some(h) } => (h.pitch_deg, h.roll_deg),
            other => panic!("not a hinted unknown pose: {other:?}"),
        })
        .collect()
}

fn plan_of(hints: &[(f64, f64)]) -> Result<Plan, String> {
    let mut text = String::from(BASE);
    for (i, (p, r)) in hints.iter().enumerate() {
        text.push_str(&unknown(&format!("u{i}"), *p, *r));
    }
    Plan::from_toml_str(&text, "ff.toml").map_err(|e| e.to_string())
}

#[test]
fn the_shipped_plan_determines_the_nine_parameters_without_a_warning() {
    let plan = Plan::load(&plan_path("accel-fixture-free.toml")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(plan.triad, Triad::Accel);
    assert!(plan.fixture_free());
    assert_eq!(plan.stations.len(), 14);
    assert_eq!(plan.orientation_prior_deg, None);
    let c = plan.check();
    println!("accel-fixture-free.toml: {c:?}");
    assert!(c.errors.is_empty(), "{:?}", c.errors);
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    assert_eq!(c.n_params, 9);
    let k = c.condition_number.unwrap();
    assert!(k > 1.0 && k < 10.0, "condition number {k}");
    // Every station's truth is zero (unknown), its rig step the hint.
    for s in plan.expanded() {
        assert_eq!(s.truth, [0.0; 3]);
        assert!(matches!(s.rig, RigStep::Stand { hint: Some(_) }));
    }
    // Derived verification: the eight tilts as unknown poses with hints.
    let v = plan.verify_stations();
    assert_eq!(v.len(), 8);
    assert!(plan
        .verify
        .iter()
        .all(|s| matches!(s.kind, StationKind::Unknown { hint: Some(_) })));
}

#[test]
fn the_local_gravity_is_one_key_under_either_name() {
    let hints = shipped_hints();
    let mut text = String::from(BASE);
    for (i, (p, r)) in hints.iter().enumerate() {
        text.push_str(&unknown(&format!("u{i}"), *p, *r));
    }
    assert_eq!(
        Plan::from_toml_str(&text, "ff.toml").unwrap().gravity,
        9.80665
    );
    let named = text.replacen("settle_s = 1.0", "settle_s = 1.0\ngravity_m_s2 = 9.7801", 1);
    assert_eq!(
        Plan::from_toml_str(&named, "ff.toml").unwrap().gravity,
        9.7801
    );
    let plain = text.replacen("settle_s = 1.0", "settle_s = 1.0\ngravity = 9.7801", 1);
    assert_eq!(
        Plan::from_toml_str(&plain, "ff.toml").unwrap().gravity,
        9.7801
    );
    let both = named.replacen("settle_s = 1.0", "settle_s = 1.0\ngravity = 9.8", 1);
    let e = Plan::from_toml_str(&both, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gravity_m_s2") && e.contains("not both"), "{e}");
    let out = named.replace("9.7801", "10.5");
    let e = Plan::from_toml_str(&out, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("key 'gravity_m_s2'"), "{e}");
}

#[test]
fn lines_and_sentences_use_the_hint() {
    let text = format!(
        "{BASE}{}[[station]]\nlabel = \"free\"\nkind = \"unknown\"\n[[station]]\nlabel = \"yawed\"\nkind = \"unknown\"\npitch = -10.0\nroll = 20.0\nyaw = 30.0\n",
        unknown("a", 45.0, -135.0)
    );
    let plan = Plan::from_toml_str(&text, "ff.toml").unwrap_or_else(|e| panic!("{e}"));
    let st = plan.expanded();
    assert_eq!(
        st[0].rig.control_lines("2", None),
        ["still 2", "pose 2 45 -135 0"]
    );
    assert_eq!(
        st[0].rig.sentence(None),
        "stand the string at about pitch 45°, roll −135° and hold it still"
    );
    assert_eq!(st[1].rig.control_lines("0", None), ["still 0"]);
    assert!(st[1]
        .rig
        .sentence(None)
        .starts_with("stand the string at a new angle"));
    assert_eq!(
        st[2].rig.sentence(None),
        "stand the string at about pitch −10°, roll 20°, yaw 30° and hold it still"
    );
    assert_eq!(st[2].rig.control_lines("0", None)[1], "pose 0 -10 20 30");
}

#[test]
fn too_few_poses_are_refused_and_fewer_than_twelve_warned() {
    let hints = shipped_hints();
    let nine = plan_of(&hints[..9]).unwrap().check();
    assert!(nine.refused());
    assert!(
        nine.errors[0].contains("at least 10 poses"),
        "{:?}",
        nine.errors
    );
    let eleven = plan_of(&hints[..11]).unwrap().check();
    assert!(!eleven.refused(), "{:?}", eleven.errors);
    assert!(
        eleven.warnings.iter().any(|w| w.contains("only 11 poses")),
        "{:?}",
        eleven.warnings
    );
}

#[test]
fn the_hints_predict_what_the_poses_cannot_determine() {
    // z never points down: every hint has the z axis at or above horizontal.
    let upper: Vec<(f64, f64)> = [
        (0.0, 0.0),
        (90.0, 0.0),
        (-90.0, 0.0),
        (0.0, 90.0),
        (0.0, -90.0),
        (45.0, 0.0),
        (-45.0, 0.0),
        (0.0, 45.0),
        (0.0, -45.0),
        (30.0, 30.0),
        (-30.0, -30.0),
        (30.0, -30.0),
    ]
    .to_vec();
    let c = plan_of(&upper).unwrap().check();
    assert!(!c.refused());
    assert!(
        c.warnings
            .iter()
            .any(|w| w.contains("never point the z axis")),
        "{:?}",
        c.warnings
    );
    // All in one plane (roll 0: gravity in the x-z plane): y is never excited.
    let plane: Vec<(f64, f64)> = (0..12)
        .map(|i| {
            let a = -180.0 + 30.0 * i as f64;
            // pitch in [−90, 90] with roll 0 or 180 covers the x-z circle.
            if a.abs() <= 90.0 {
                (a, 0.0)
            } else {
                (a.signum() * 180.0 - a, 180.0)
            }
        })
        .collect();
    let c = plan_of(&plane).unwrap().check();
    assert!(!c.refused());
    assert!(
        c.warnings.iter().any(|w| w.contains("nearly coplanar")),
        "{:?}",
        c.warnings
    );
    assert!(
        c.warnings
            .iter()
            .any(|w| w.contains("would not determine") || w.contains("at the hinted poses")),
        "{:?}",
        c.warnings
    );
    // No hints: nothing to predict, said so.
    let mut text = String::from(BASE);
    for i in 0..12 {
        text.push_str(&format!(
            "[[station]]\nlabel = \"u{i}\"\nkind = \"unknown\"\n"
        ));
    }
    let c = Plan::from_toml_str(&text, "ff.toml").unwrap().check();
    assert!(!c.refused());
    assert!(
        c.warnings[0].contains("12 of 12 poses have no hint"),
        "{:?}",
        c.warnings
    );
}

#[test]
fn refusals_name_the_station_and_key() {
    let mixed = format!(
        "{BASE}{}[[station]]\nlabel = \"known\"\npitch = 0.0\nroll = 0.0\n",
        unknown("a", 0.0, 0.0)
    );
    let e = Plan::from_toml_str(&mixed, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("station 1 'known'") && e.contains("mixing is refused"),
        "{e}"
    );
    let bad = [
        ("kind = \"unknown\"\nroll = 10.0\n", "key 'pitch'"),
        ("kind = \"unknown\"\npitch = 10.0\n", "key 'roll'"),
        (
            "kind = \"unknown\"\npitch = 100.0\nroll = 0.0\n",
            "key 'pitch'",
        ),
        (
            "kind = \"unknown\"\ngravity = [0.0, 0.0, 1.0]\n",
            "optional pitch, roll and yaw",
        ),
        ("kind = \"unknwn\"\n", "key 'kind'"),
    ];
    for (body, want) in bad {
        let text = format!("{BASE}[[station]]\nlabel = \"b\"\n{body}");
        let e = Plan::from_toml_str(&text, "ff.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("station 0 'b'") && e.contains(want),
            "{body}: {e}"
        );
    }
    let hints = shipped_hints();
    let mut text = String::from(BASE);
    for (i, (p, r)) in hints.iter().enumerate() {
        text.push_str(&unknown(&format!("u{i}"), *p, *r));
    }
    let temps = text.replacen(
        "settle_s = 1.0",
        "settle_s = 1.0\ntemperatures_c = [0.0, 30.0]",
        1,
    );
    let e = Plan::from_toml_str(&temps, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("temperatures_c"), "{e}");
    let prior = text.replacen(
        "settle_s = 1.0",
        "settle_s = 1.0\norientation_prior_deg = 0.5",
        1,
    );
    let e = Plan::from_toml_str(&prior, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("orientation_prior_deg"), "{e}");
    let known_verify = format!("{text}[[verify]]\nlabel = \"v\"\npitch = 30.0\nroll = 30.0\n");
    let e = Plan::from_toml_str(&known_verify, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("verify 0 'v'") && e.contains("unknown poses"),
        "{e}"
    );
    let repeat = format!(
        "{text}{}",
        unknown("v", hints[3].0, hints[3].1).replace("[[station]]", "[[verify]]")
    );
    let e = Plan::from_toml_str(&repeat, "ff.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("repeats a calibration station"), "{e}");
    // A known plan may not verify at unknown poses.
    let known = Plan::load(&plan_path("six-position.toml")).unwrap();
    assert!(!known.fixture_free());
    let six = std::fs::read_to_string(plan_path("six-position.toml")).unwrap();
    let e = Plan::from_toml_str(
        &format!("{six}\n[[verify]]\nlabel = \"v\"\nkind = \"unknown\"\n"),
        "six.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs a fixture-free plan"), "{e}");
}
