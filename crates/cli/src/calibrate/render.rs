//! The end of `borelink calibrate` as text: the session's outcome, the solver's report
//! (the one text rendering of a `SolveReport`, `solve/report.rs`), the push and the
//! verification (error before and after per axis in mg for the accelerometer, deg/s for the
//! gyroscope, the noise floor, the agreement with another sensor when present); and the
//! `--json` object of a session that ended before it was solved.

use std::io::Write;

use borelink_api::{CalibrationInfo, CalibrationResult, PushSummary};
use borelink_capture::VerifyReport;
use serde_json::json;

/// 1 mg in m/s² (standard gravity / 1000).
pub const MG: f64 = 9.80665e-3;

/// How a verification figure is shown: (factor from the report's unit, unit shown).
pub fn display_unit(report_unit: &str) -> (f64, &'static str) {
    if report_unit == "deg/s" {
        (1.0, "deg/s")
    } else {
        (1.0 / MG, "mg")
    }
}

/// `push 12: version 2 applied`.
pub fn push_line(p: &PushSummary) -> String {
    format!("push {}: version {} {}", p.id, p.version, p.state)
}

/// The verification table.
pub fn verify_text(w: &mut impl Write, v: &VerifyReport) -> std::io::Result<()> {
    let (k, unit) = display_unit(&v.unit);
    // A fixture-free session: no truth per axis, the figures are the gravity magnitude's.
    let magnitude = v.gravity_magnitude.as_ref();
    writeln!(
        w,
        "verification: {} stations, raw output (before) and the node's corrected output of version {} (after), in {unit}:",
        magnitude.map_or(v.stations.len(), |m| m.stations.len()),
        v.params_version
    )?;
    if let Some(m) = magnitude {
        writeln!(
            w,
            "  (fixture-free: the poses' truth is unknown; |a| is the error of the gravity magnitude against g = {} m/s²)",
            m.gravity
        )?;
    }
    writeln!(
        w,
        "  {:<5} {:>12} {:>12} {:>12}",
        "axis", "before", "after", "noise floor"
    )?;
    for a in &v.per_axis {
        writeln!(
            w,
            "  {:<5} {:>12.4} {:>12.4} {:>12.4}",
            a.axis,
            a.error_before * k,
            a.error_after * k,
            a.noise_floor * k
        )?;
    }
    writeln!(
        w,
        "  {:<5} {:>12.4} {:>12.4} {:>12.4}",
        if magnitude.is_some() { "|a|" } else { "all" },
        v.error_before * k,
        v.error_after * k,
        v.noise_floor * k
    )?;
    if let Some(a) = &v.agreement {
        writeln!(
            w,
            "agreement with sensor {}: {:.4} {unit} RMS difference of the corrected outputs over {} stations",
            a.reference_sensor,
            a.rms_difference * k,
            a.stations
        )?;
    }
    if v.noise_floor > 0.0 {
        writeln!(
            w,
            "error after = {:.2} × the noise floor (before: {:.1} ×){}",
            v.error_after / v.noise_floor,
            v.error_before / v.noise_floor,
            if v.error_after > v.error_before {
                "; WORSE than before"
            } else {
                ""
            }
        )?;
    }
    Ok(())
}

/// The whole text report of a finished session.
pub fn text(
    w: &mut impl Write,
    info: &CalibrationInfo,
    result: Option<&CalibrationResult>,
) -> std::io::Result<()> {
    writeln!(
        w,
        "borelink calibrate: session {}, node {} sensor {} {}, plan {}, rig {}: {}",
        info.id, info.node, info.sensor, info.triad, info.plan, info.rig, info.state
    )?;
    if let Some(r) = result {
        writeln!(
            w,
            "{} stations, {}",
            r.report.stations.len(),
            crate::solve::report::fit_line(&r.report)
        )?;
        crate::solve::report::report_text(w, &r.report)?;
        if let Some(p) = &r.push {
            writeln!(w)?;
            writeln!(w, "{}", push_line(p))?;
        }
        if let Some(v) = &r.verify {
            writeln!(w)?;
            verify_text(w, v)?;
        }
    } else if let Some(p) = &info.push_info {
        writeln!(w, "{}", push_line(p))?;
    }
    if let Some(f) = &info.failure {
        writeln!(w)?;
        writeln!(w, "failed ({}): {}", f.kind, f.message)?;
    }
    Ok(())
}

/// `--json` of a session that has no result (it ended before the solve): the result's
/// identifying keys, its state and failure.
pub fn unsolved_json(info: &CalibrationInfo) -> serde_json::Value {
    json!({
        "session": info.id,
        "node": info.node,
        "sensor": info.sensor,
        "triad": info.triad,
        "state": info.state,
        "failure": info.failure,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_calib::Triad;
    use borelink_capture::AxisError;

    fn report(triad: Triad, unit: &str, before: f64, after: f64, floor: f64) -> VerifyReport {
        VerifyReport {
            triad,
            error_before: before,
            error_after: after,
            noise_floor: floor,
            unit: unit.into(),
            per_axis: ["x", "y", "z"]
                .map(|a| AxisError {
                    axis: a.into(),
                    error_before: before,
                    error_after: after,
                    noise_floor: floor,
                })
                .to_vec(),
            stations: Vec::new(),
            params_version: 3,
            agreement: None,
            gravity_magnitude: None,
        }
    }

    fn shown(v: &VerifyReport) -> String {
        let mut out = Vec::new();
        verify_text(&mut out, v).unwrap();
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn accelerometer_errors_are_shown_in_mg_and_gyro_in_deg_per_s() {
        let t = shown(&report(
            Triad::Accel,
            "m/s^2",
            50.0 * MG,
            0.25 * MG,
            0.2 * MG,
        ));
        assert!(t.contains("in mg"), "{t}");
        assert!(t.contains("50.0000       0.2500       0.2000"), "{t}");
        assert!(t.contains("version 3"), "{t}");
        assert!(t.contains("1.25 × the noise floor"), "{t}");
        assert!(!t.contains("WORSE"), "{t}");
        let t = shown(&report(Triad::Gyro, "deg/s", 0.5, 0.75, 0.01));
        assert!(
            t.contains("in deg/s") && t.contains("0.5000       0.7500"),
            "{t}"
        );
        assert!(t.contains("WORSE than before"), "{t}");
    }

    #[test]
    fn a_fixture_free_verification_is_shown_as_the_gravity_magnitude() {
        let mut v = report(Triad::Accel, "m/s^2", 20.0 * MG, 0.1 * MG, 0.1 * MG);
        v.per_axis.clear();
        v.gravity_magnitude = Some(borelink_capture::MagnitudeCheck {
            gravity: 9.80665,
            error_before: v.error_before,
            error_after: v.error_after,
            noise_floor: v.noise_floor,
            stations: vec![
                borelink_capture::MagnitudeStation {
                    label: "verify p30 r30".into(),
                    raw_mean: [0.0; 3],
                    corrected_mean: [0.0; 3],
                    raw_magnitude: 9.9,
                    corrected_magnitude: 9.8,
                    corrected_std_error: 1e-3,
                };
                8
            ],
        });
        let t = shown(&v);
        assert!(t.contains("verification: 8 stations"), "{t}");
        assert!(
            t.contains("fixture-free") && t.contains("g = 9.80665 m/s²"),
            "{t}"
        );
        assert!(t.contains("|a|        20.0000       0.1000"), "{t}");
        assert!(!t.contains("  x "), "{t}");
    }
}
