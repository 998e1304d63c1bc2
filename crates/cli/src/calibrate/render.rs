//! The end of `borelink calibrate` as text: the session's outcome, the solver's report
//! (the one text rendering of a `SolveReport`, `solve/report.rs`), the push and the
//! verification (error before and after per axis in mg for the accelerometer, deg/s for the
//! gyroscope, the noise floor, the agreement with another sensor when present); and the
//! `--json` object of a session that ended before it was solved.

use std::io::Write;

use borelink_api::{CalibrationInfo, CalibrationResult, PushSummary};
use borelink_calib::SolveReport;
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
    writeln!(
        w,
        "verification: {} stations, raw output (before) and the node's corrected output of version {} (after), in {unit}:",
        v.stations.len(),
        v.params_version
    )?;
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
        "all",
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
        writeln!(w)?;
        solve_report_text(w, &r.report)?;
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

fn opt_num(v: Option<f64>, prec: usize) -> String {
    v.map(|x| format!("{x:.prec$}"))
        .unwrap_or_else(|| "-".into())
}

fn write_matrix(
    w: &mut impl Write,
    name: &str,
    m: &[[f64; 3]; 3],
    s: &[[f64; 3]; 3],
) -> std::io::Result<()> {
    writeln!(
        w,
        "{name} (row-major; row = sensor axis, column = truth axis), ± 1σ:"
    )?;
    for (row, srow) in m.iter().zip(s) {
        write!(w, "  ")?;
        for (v, e) in row.iter().zip(srow) {
            write!(w, " {v:>12.6} ± {e:<10.2e}")?;
        }
        writeln!(w)?;
    }
    Ok(())
}

fn write_vector(w: &mut impl Write, name: &str, b: &[f64; 3], s: &[f64; 3]) -> std::io::Result<()> {
    writeln!(w, "{name}, ± 1σ:")?;
    write!(w, "  ")?;
    for (v, e) in b.iter().zip(s) {
        write!(w, " {v:>12.6} ± {e:<10.2e}")?;
    }
    writeln!(w)
}

/// The solver's report as text.
pub fn solve_report_text(w: &mut impl Write, r: &SolveReport) -> std::io::Result<()> {
    writeln!(
        w,
        "{} stations, {} parameters, {} dof, {}",
        r.stations.len(),
        r.n_params,
        r.dof,
        if r.weighted {
            "weighted by station covariances"
        } else {
            "equal weights (σ scaled by reduced chi-square)"
        }
    )?;
    writeln!(w)?;
    write_matrix(w, "M", &r.m, &r.m_std)?;
    write_vector(w, "b", &r.b, &r.b_std)?;
    if let (Some(mt), Some(bt), Some(mts), Some(bts)) =
        (&r.m_per_c, &r.b_per_c, &r.m_per_c_std, &r.b_per_c_std)
    {
        writeln!(
            w,
            "temperature model, T0 = {} °C:",
            opt_num(r.ref_temp_c, 2)
        )?;
        write_matrix(w, "Mt (per °C)", mt, mts)?;
        write_vector(w, "bt (per °C)", bt, bts)?;
    }
    writeln!(w)?;
    writeln!(
        w,
        "condition number (column-scaled weighted design): {}",
        opt_num(r.condition_number, 1)
    )?;
    writeln!(
        w,
        "residual RMS (station means): {}",
        opt_num(r.residual_rms, 6)
    )?;
    match &r.noise_estimate {
        Some(s) => writeln!(
            w,
            "noise estimate per axis (x, y, z): {:.3e} {:.3e} {:.3e}",
            s[0], s[1], s[2]
        )?,
        None => writeln!(w, "chi-square/dof: {}", opt_num(r.reduced_chi2, 3))?,
    }
    writeln!(w)?;
    writeln!(
        w,
        "{:<16} {:>6} {:>10} {:>10} {:>10} {:>11} {:>11} {:>11} {:>6}",
        "station", "n", "truth_x", "truth_y", "truth_z", "res_x", "res_y", "res_z", "stud."
    )?;
    for s in &r.stations {
        writeln!(
            w,
            "{:<16} {:>6} {:>10.4} {:>10.4} {:>10.4} {:>11.3e} {:>11.3e} {:>11.3e} {:>6}{}",
            s.station,
            s.n,
            s.truth[0],
            s.truth[1],
            s.truth[2],
            s.residual[0],
            s.residual[1],
            s.residual[2],
            opt_num(s.normalized, 2),
            if s.outlier { "  OUTLIER" } else { "" }
        )?;
    }
    if !r.warnings.is_empty() {
        writeln!(w)?;
        writeln!(w, "warnings:")?;
        for m in &r.warnings {
            writeln!(w, "  - {m}")?;
        }
    }
    Ok(())
}
