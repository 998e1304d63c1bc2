//! `borelink solve --triad gyro` on a known-angle time series (issue 12 item 3; the
//! contract is in docs/calibration.md, "Known-angle gyroscope"): the CSV reader and the
//! run. The math is `borelink_calib::known_angle`.
//!
//! Columns by exact name, any order: `station,t,meas_x,meas_y,meas_z,angle_x,angle_y,
//! angle_z`; other columns are ignored with a note; `#` lines are comments. The rows of a
//! station are consecutive samples at strictly increasing times `t` (seconds); its angle
//! (the rotation vector of the turn, degrees; zero for a static station) is the same on
//! every row. Each station is integrated as it streams by (O(1) memory per station). Every
//! error names the file line (as an editor counts: `crate::csvlines`) and, for a cell, the
//! column.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{bail, Context};
use borelink_calib::{
    solve_known_angle, AngleIntegrator, ParamFile, Provenance, SolveOptions, SolveReport,
    TemperatureModel, Triad, TurnRecord, Weighting,
};

use super::SolveArgs;

/// The required columns.
pub const REQUIRED: [&str; 8] = [
    "station", "t", "meas_x", "meas_y", "meas_z", "angle_x", "angle_y", "angle_z",
];

/// The stations of a file, integrated.
pub struct TurnInput {
    pub records: Vec<TurnRecord>,
    pub rows: usize,
    pub notes: Vec<String>,
}

/// Is the file's header (first non-comment line) a known-angle time series (it names an
/// `angle_*` column)? Unreadable files say no: the station reader then reports them.
pub fn is_known_angle(path: &Path) -> bool {
    let Ok(file) = std::fs::File::open(path) else {
        return false;
    };
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(std::io::BufReader::new(file));
    match rdr.headers() {
        Ok(h) => h
            .iter()
            .any(|c| matches!(c, "angle_x" | "angle_y" | "angle_z")),
        Err(_) => false,
    }
}

/// Read and integrate the file at `path`.
pub fn read(path: &Path) -> anyhow::Result<TurnInput> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(std::io::BufReader::new(file)).with_context(|| format!("{}", path.display()))
}

/// Parse and integrate, one record at a time.
pub fn parse(input: impl std::io::Read) -> anyhow::Result<TurnInput> {
    let (mut table, header) =
        crate::csvlines::table(input, |h| REQUIRED.contains(&h), &REQUIRED.join(","))?;
    let need = format!("a known-angle time series needs {}", REQUIRED.join(","));
    let [station_col, t_col, mx, my, mz, ax, ay, az] = header.require(REQUIRED, &need)?;
    let notes = header.notes;

    let mut records: Vec<TurnRecord> = Vec::new();
    // The station being read: integrator, first line, angle.
    let mut current: Option<(AngleIntegrator, u64)> = None;
    // Every finished station's label and first line (rows must be consecutive).
    let mut seen: HashMap<String, u64> = HashMap::new();
    let mut rows = 0usize;
    let finish = |cur: (AngleIntegrator, u64),
                  records: &mut Vec<TurnRecord>,
                  seen: &mut HashMap<String, u64>|
     -> anyhow::Result<()> {
        let (it, first) = cur;
        seen.insert(it.label().to_string(), first);
        let r = it
            .finish()
            .map_err(|e| anyhow::anyhow!("station starting on line {first}: {e}"))?;
        records.push(r);
        Ok(())
    };
    while let Some((rec, line)) = table.next_row()? {
        let num = |i: usize, name: &str| crate::csvlines::required_number(rec, i, name, line);
        let label = rec.get(station_col).unwrap_or("").trim();
        if label.is_empty() {
            bail!("line {line}, column 'station': empty station label");
        }
        let t = num(t_col, "t")?;
        let meas = [num(mx, "meas_x")?, num(my, "meas_y")?, num(mz, "meas_z")?];
        let angle = [
            num(ax, "angle_x")?,
            num(ay, "angle_y")?,
            num(az, "angle_z")?,
        ];
        rows += 1;
        let same = current.as_ref().is_some_and(|(it, _)| it.label() == label);
        if !same {
            if let Some(cur) = current.take() {
                finish(cur, &mut records, &mut seen)?;
            }
            if let Some(first) = seen.get(label) {
                bail!(
                    "line {line}: station '{label}' (first rows from line {first}) appears \
                     again after another station: a station's rows must be consecutive"
                );
            }
            current = Some((AngleIntegrator::new(label, angle), line));
        }
        let Some((it, first)) = current.as_mut() else {
            bail!("line {line}: internal error: no station");
        };
        if it.angle_deg() != angle {
            bail!(
                "line {line}: station '{label}' has a different angle than its first row \
                 (line {first})"
            );
        }
        it.push(t, meas)
            .map_err(|e| anyhow::anyhow!("line {line}: {e}"))?;
    }
    if let Some(cur) = current.take() {
        finish(cur, &mut records, &mut seen)?;
    }
    if rows == 0 {
        bail!("no data rows after the header");
    }
    Ok(TurnInput {
        records,
        rows,
        notes,
    })
}

/// `borelink solve` on a known-angle time series (`solve::run` hands over when the header
/// has `angle_*` columns).
pub fn run(args: &SolveArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.triad != Some(Triad::Accel),
        "{}: a known-angle time series (angle_x, angle_y, angle_z columns) calibrates a \
         gyroscope: use --triad gyro",
        args.input.display()
    );
    anyhow::ensure!(
        args.gravity.is_none(),
        "--gravity does not apply to a known-angle time series (its truths are angles)"
    );
    anyhow::ensure!(
        args.refine_orientation.is_none(),
        "--refine-orientation is for accelerometer stations, not a known-angle time series"
    );
    let input = read(&args.input)?;
    let opts = SolveOptions {
        weighting: if args.unweighted {
            Weighting::Equal
        } else {
            Weighting::Auto
        },
        temperature: TemperatureModel::Constant,
        ref_temp_c: args.ref_temp,
        ..SolveOptions::default()
    };
    let sol = solve_known_angle(&input.records, &opts)
        .map_err(|e| anyhow::anyhow!("{}: cannot solve: {e}", args.input.display()))?;
    let s = &sol.solution;
    tracing::debug!(
        stations = input.records.len(),
        rows = input.rows,
        residual_rms = s.residual_rms,
        "known-angle solve"
    );
    if let Some(out) = &args.output {
        let file = ParamFile::new(
            Some(Triad::Gyro),
            &s.params,
            Some(Provenance {
                source: Some(args.input.display().to_string()),
                residual_rms: Some(s.residual_rms),
                condition_number: Some(s.condition_number),
                dof: Some(s.dof as u64),
                created: Some(super::report::rfc3339_now()),
            }),
        );
        let text = file
            .to_toml_string()
            .context("serialising the parameter file")?;
        super::write_atomic(out, text.as_bytes())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    let r: SolveReport = sol.report(&input.notes);
    let stdout = std::io::stdout();
    let mut w = stdout.lock();
    if args.json {
        let v = super::report::report_json(&args.input, &r, input.rows);
        serde_json::to_writer(&mut w, &v)?;
        writeln!(w)?;
    } else {
        super::report::report_file_text(
            &mut w,
            &args.input,
            &r,
            input.rows,
            args.output.as_deref(),
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "station,t,meas_x,meas_y,meas_z,angle_x,angle_y,angle_z";

    fn err(csv: &str) -> String {
        format!("{:#}", parse(csv.as_bytes()).err().expect("should fail"))
    }

    #[test]
    fn stations_are_integrated_in_file_order_any_column_order() {
        let csv = "# known angle\nangle_z,note,t,meas_x,meas_y,meas_z,station,angle_x,angle_y\n\
                   0,a,0.0,1,0,0,s,0,0\n0,b,0.5,1,0,0,s,0,0\n\
                   90,c,1.0,0,0,0,x,0,0\n90,d,1.5,0,0,180,x,0,0\n90,e,2.0,0,0,0,x,0,0\n";
        let s = parse(csv.as_bytes()).unwrap();
        assert_eq!(s.rows, 5);
        assert_eq!(s.notes, vec!["ignored column 'note'".to_string()]);
        assert_eq!(s.records.len(), 2);
        assert_eq!(s.records[0].label, "s");
        assert!(s.records[0].is_static());
        assert_eq!(s.records[1].angle_deg, [0.0, 0.0, 90.0]);
        assert_eq!(s.records[1].integral, [0.0, 0.0, 90.0]);
        assert_eq!(s.records[1].duration_s, 1.0);
    }

    #[test]
    fn errors_name_line_and_column() {
        assert!(err("").contains("empty file"));
        assert!(
            err("station,t,meas_x,meas_y,meas_z,angle_x,angle_y\ns,0,0,0,0,0,0\n")
                .contains("'angle_z'")
        );
        assert!(err(&format!("{HEAD}\n")).contains("no data rows"));
        let e = err(&format!("{HEAD}\ns,0,0,0,0,0,0,0\ns,1,0,x,0,0,0,0\n"));
        assert!(e.contains("line 3") && e.contains("'meas_y'"), "{e}");
        let e = err(&format!(
            "{HEAD}\r\n# c\r\ns,0,0,0,0,0,0,0\r\ns,0,0,0,0,0,0,0\r\n"
        ));
        assert!(e.contains("line 4") && e.contains("not after"), "{e}");
        let e = err(&format!("{HEAD}\ns,0,0,0,0,0,0,0\ns,1,0,0,0,9,0,0\n"));
        assert!(e.contains("line 3") && e.contains("different angle") && e.contains("line 2"));
        let e = err(&format!(
            "{HEAD}\ns,0,0,0,0,0,0,0\nx,0,0,0,0,90,0,0\nx,1,0,0,0,90,0,0\ns,2,0,0,0,0,0,0\n"
        ));
        assert!(e.contains("line 5") && e.contains("consecutive"), "{e}");
        let e = err(&format!("{HEAD}\nx,0,0,0,0,90,0,0\ns,1,0,0,0,0,0,0\n"));
        assert!(
            e.contains("line 2") && e.contains("at least 2 samples"),
            "{e}"
        );
        let e = err(&format!("{HEAD}\ns,0,0,0,0,0,0\n"));
        assert!(e.contains("line 2") && e.contains("expected 8"), "{e}");
        let e = err(&format!("{HEAD}\n,0,0,0,0,0,0,0\n"));
        assert!(e.contains("empty station label"), "{e}");
    }
}
