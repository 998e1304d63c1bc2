//! Output of `borelink solve`: the readable report and the JSON object; the one text
//! rendering of a `SolveReport` ([`report_text`]), which `borelink calibrate` prints too.

use std::io::Write;
use std::path::Path;

use borelink_calib::{Solution, SolveReport};
use serde_json::{json, Value};

use super::csvin::CsvStations;

/// The solver's report ([`SolveReport`], the one builder of its keys) with the notes from
/// reading the file among its warnings.
fn solve_report(input: &CsvStations, sol: &Solution) -> SolveReport {
    SolveReport::from_solution(sol, &input.notes)
}

/// The `--json` object: the solver's report plus `input` (the file) and `rows` (CSV rows
/// read).
pub fn json(path: &Path, input: &CsvStations, sol: &Solution) -> Value {
    report_json(path, &solve_report(input, sol), input.rows)
}

/// The `--json` object of a report: its keys plus `input` (the file) and `rows` (CSV rows
/// read).
pub fn report_json(path: &Path, r: &SolveReport, rows: usize) -> Value {
    // A struct of numbers, strings and maps with string keys: serialisation cannot fail
    // (serde_json writes non-finite floats as null).
    let mut v = serde_json::to_value(r).unwrap_or(Value::Null);
    if let Value::Object(map) = &mut v {
        map.insert("input".into(), json!(path.display().to_string()));
        map.insert("rows".into(), json!(rows));
    }
    v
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

/// `P parameters, D dof, weighting` of a report (after its stations count).
pub fn fit_line(r: &SolveReport) -> String {
    format!(
        "{} parameters, {} dof, {}",
        r.n_params,
        r.dof,
        if r.weighted {
            "weighted by station covariances"
        } else {
            "equal weights (σ scaled by reduced chi-square)"
        }
    )
}

fn opt_num(v: Option<f64>, prec: usize) -> String {
    v.map(|x| format!("{x:.prec$}"))
        .unwrap_or_else(|| "-".into())
}

/// The one text rendering of a [`SolveReport`] (`borelink solve` and `borelink calibrate`):
/// `M`, `b` (and the temperature terms) ± 1σ, condition number, residual RMS, noise
/// estimate or chi-square/dof, the station table and the warnings.
pub fn report_text(w: &mut impl Write, r: &SolveReport) -> std::io::Result<()> {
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
        Some(s) => {
            write!(
                w,
                "noise estimate per axis (x, y, z): {:.3e} {:.3e} {:.3e}",
                s[0], s[1], s[2]
            )?;
            match r.dof_per_axis {
                Some(d) => writeln!(w, " (errors Student-t with {d} dof per axis)")?,
                None => writeln!(w)?,
            }
        }
        None => writeln!(w, "chi-square/dof: {}", opt_num(r.reduced_chi2, 3))?,
    }
    if let Some(k) = r.std_scale {
        writeln!(
            w,
            "note: poor fit: the standard errors above are scaled by √(chi-square/dof) = {k:.2}"
        )?;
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
    if r.orientation_refined {
        writeln!(w)?;
        writeln!(
            w,
            "orientation errors (rotation of each truth direction, degrees, prior σ {}°; \
             ± 1σ of the least determined tilt):",
            opt_num(r.orientation_prior_deg, 2)
        )?;
        writeln!(
            w,
            "{:<16} {:>9} {:>9} {:>9} {:>8} {:>8}",
            "station", "rot_x", "rot_y", "rot_z", "angle", "± 1σ"
        )?;
        for s in &r.stations {
            let Some(d) = s.orientation_errors_deg else {
                continue;
            };
            let angle = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            writeln!(
                w,
                "{:<16} {:>9.4} {:>9.4} {:>9.4} {:>8.4} {:>8}{}",
                s.station,
                d[0],
                d[1],
                d[2],
                angle,
                opt_num(s.orientation_std_deg, 4),
                if s.orientation_identifiable == Some(false) {
                    "  not identifiable"
                } else {
                    ""
                }
            )?;
        }
    }
    if r.known_angle {
        writeln!(w)?;
        writeln!(
            w,
            "known-angle stations (truth above = the turn's mean rate θ/T; residual of the \
             integrated angle ∫meas dt − (M·θ + b·T), degrees):"
        )?;
        writeln!(
            w,
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>11} {:>11} {:>11}",
            "station",
            "angle_x",
            "angle_y",
            "angle_z",
            "T (s)",
            "res_x (°)",
            "res_y (°)",
            "res_z (°)"
        )?;
        for s in &r.stations {
            let (Some(a), Some(t), Some(d)) = (s.angle_deg, s.duration_s, s.residual_deg) else {
                continue;
            };
            writeln!(
                w,
                "{:<16} {:>9.2} {:>9.2} {:>9.2} {:>9.3} {:>11.4} {:>11.4} {:>11.4}",
                s.station, a[0], a[1], a[2], t, d[0], d[1], d[2]
            )?;
        }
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

pub fn text(
    w: &mut impl Write,
    path: &Path,
    input: &CsvStations,
    sol: &Solution,
    output: Option<&Path>,
) -> std::io::Result<()> {
    report_file_text(w, path, &solve_report(input, sol), input.rows, output)
}

/// `borelink solve`'s text of a report read from `path` (`rows` CSV rows).
pub fn report_file_text(
    w: &mut impl Write,
    path: &Path,
    r: &SolveReport,
    rows: usize,
    output: Option<&Path>,
) -> std::io::Result<()> {
    writeln!(w, "borelink solve: {}", path.display())?;
    writeln!(
        w,
        "{} stations from {} rows, {}",
        r.stations.len(),
        rows,
        fit_line(r)
    )?;
    report_text(w, r)?;
    if let Some(o) = output {
        writeln!(w)?;
        writeln!(w, "parameter set written to {}", o.display())?;
    }
    Ok(())
}

/// Current UTC time as RFC 3339 (seconds), without a date library.
pub fn rfc3339_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    rfc3339(secs)
}

fn rfc3339(secs: i64) -> String {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        (rem % 3600) / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_798_761_599), "2026-12-31T23:59:59Z");
    }
}
