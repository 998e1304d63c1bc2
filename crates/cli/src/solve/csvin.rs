//! Reading the station CSV of `borelink solve` (the contract is in docs/calibration.md).
//!
//! Required columns (exact header names): `truth_x,truth_y,truth_z,meas_x,meas_y,meas_z`;
//! optional: `station` (rows with the same label form one station, averaged, covariance
//! estimated) and `temp_c`. Lines starting with `#` are comments. Every error names the
//! line (1-based, as an editor counts) and, for a bad cell, the column.
//!
//! The file is streamed: each row goes straight into its station's Welford accumulator
//! (`borelink_calib::StationBuilder`), so memory grows with the number of stations, not rows
//! (a file without a `station` column has one station per row).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context};
use borelink_calib::{Station, StationBuilder};

const REQUIRED: [&str; 6] = [
    "truth_x", "truth_y", "truth_z", "meas_x", "meas_y", "meas_z",
];
const OPTIONAL: [&str; 2] = ["station", "temp_c"];

/// Stations read from a file, plus notes about it.
pub struct CsvStations {
    pub stations: Vec<Station>,
    pub rows: usize,
    pub notes: Vec<String>,
}

/// Read and group the CSV at `path` (streamed); truths are multiplied by `truth_scale`.
pub fn read(path: &Path, truth_scale: f64) -> anyhow::Result<CsvStations> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(std::io::BufReader::new(file), truth_scale).with_context(|| format!("{}", path.display()))
}

/// Parse CSV from a reader, one record at a time.
pub fn parse(input: impl std::io::Read, truth_scale: f64) -> anyhow::Result<CsvStations> {
    let (mut table, header) = crate::csvlines::table(
        input,
        |h| REQUIRED.contains(&h) || OPTIONAL.contains(&h),
        &REQUIRED.join(","),
    )?;
    let need = format!("need {}; optional station, temp_c", REQUIRED.join(","));
    let cols = header.require(REQUIRED, &need)?;
    let station_col = header.get("station");
    let temp_col = header.get("temp_c");
    let notes = header.notes;

    // label -> (builder, first line, truth)
    let mut order: Vec<String> = Vec::new();
    let mut groups: HashMap<String, (StationBuilder, u64, [f64; 3])> = HashMap::new();
    let mut rows = 0usize;
    while let Some((rec, line)) = table.next_row()? {
        let mut vals = [0.0; 6];
        for (k, name) in REQUIRED.iter().enumerate() {
            vals[k] = crate::csvlines::required_number(rec, cols[k], name, line)?;
        }
        let truth = [
            vals[0] * truth_scale,
            vals[1] * truth_scale,
            vals[2] * truth_scale,
        ];
        let meas = [vals[3], vals[4], vals[5]];
        let temp = match temp_col {
            Some(i) => crate::csvlines::number_cell(rec, i, "temp_c", line)?,
            None => None,
        };
        let row_label;
        let label = match station_col {
            Some(i) => {
                let l = rec.get(i).unwrap_or("").trim();
                if l.is_empty() {
                    bail!("line {line}, column 'station': empty station label");
                }
                l
            }
            None => {
                row_label = format!("line {line}");
                row_label.as_str()
            }
        };
        rows += 1;
        match groups.get_mut(label) {
            Some((b, first, t)) => {
                if *t != truth {
                    bail!(
                        "line {line}: station '{label}' has a different truth than its first \
                         row (line {first})"
                    );
                }
                b.push(meas, temp);
            }
            None => {
                let mut b = StationBuilder::new(label, truth);
                b.push(meas, temp);
                groups.insert(label.to_string(), (b, line, truth));
                order.push(label.to_string());
            }
        }
    }
    if rows == 0 {
        bail!("no data rows after the header");
    }
    let mut stations = Vec::with_capacity(order.len());
    for label in order {
        if let Some((b, _, _)) = groups.remove(&label) {
            if let Some(s) = b.finish() {
                stations.push(s);
            }
        }
    }
    Ok(CsvStations {
        stations,
        rows,
        notes,
    })
}

/// Fuzzing harness body (not a stable API; `docs/fuzzing.md`): the target `solve_csv` in
/// `fuzz/` includes this file by `#[path]` and calls it, and the corpus replay test below runs
/// every committed corpus file through it. Parses `data` as the station CSV and, when that
/// succeeds, runs the solver with the default options and writes and re-reads the parameter
/// file `solve --output` would write.
#[allow(dead_code)]
pub fn fuzz_entry(data: &[u8]) {
    let Ok(input) = parse(data, 1.0) else { return };
    let Ok(sol) = borelink_calib::solve(&input.stations, &borelink_calib::SolveOptions::default())
    else {
        return;
    };
    let file = borelink_calib::ParamFile::new(None, &sol.params, None);
    if let Ok(text) = file.to_toml_string() {
        borelink_calib::ParamFile::from_toml_str(&text).expect("a written parameter file reads");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "truth_x,truth_y,truth_z,meas_x,meas_y,meas_z";

    #[test]
    fn rows_group_by_station_and_comments_are_skipped() {
        let csv = "# comment\nstation,truth_x,truth_y,truth_z,meas_x,meas_y,meas_z,temp_c,note\n\
                   a,0,0,1,0.1,0,1.0,20,x\na,0,0,1,0.1,0,1.2,22,y\nb,1,0,0,1,0,0,,z\n";
        let s = parse(csv.as_bytes(), 2.0).unwrap();
        assert_eq!(s.rows, 3);
        assert_eq!(s.stations.len(), 2);
        assert_eq!(s.stations[0].label, "a");
        assert_eq!(s.stations[0].n, 2);
        assert_eq!(s.stations[0].truth, [0.0, 0.0, 2.0]);
        assert!((s.stations[0].mean[2] - 1.1).abs() < 1e-12);
        assert_eq!(s.stations[0].temp_c, Some(21.0));
        assert_eq!(s.stations[1].temp_c, None);
        assert_eq!(s.notes, vec!["ignored column 'note'".to_string()]);
    }

    #[test]
    fn without_station_column_each_row_is_a_station() {
        let csv = format!("{HEAD}\n0,0,1,0,0,1\n1,0,0,1,0,0\n");
        let s = parse(csv.as_bytes(), 1.0).unwrap();
        assert_eq!(s.stations.len(), 2);
        assert_eq!(s.stations[1].label, "line 3");
    }

    fn err(csv: &str) -> String {
        format!(
            "{:#}",
            parse(csv.as_bytes(), 1.0).err().expect("should fail")
        )
    }

    #[test]
    fn errors_name_line_and_column() {
        assert!(err("").contains("empty file"));
        assert!(err("truth_x,truth_y,truth_z,meas_x,meas_y\n0,0,1,0,0\n").contains("'meas_z'"));
        assert!(err(&format!("{HEAD}\n")).contains("no data rows"));
        let e = err(&format!("{HEAD}\n0,0,1,0,0,1\n0,0,1,0,abc,1\n"));
        assert!(
            e.contains("line 3") && e.contains("'meas_y'") && e.contains("abc"),
            "{e}"
        );
        let e = err(&format!("{HEAD}\n0,0,1,0,0,1\n0,0,1,0,0\n"));
        assert!(e.contains("line 3") && e.contains("expected 6"), "{e}");
        let e = err(&format!("{HEAD}\n0,,1,0,0,1\n"));
        assert!(
            e.contains("line 2") && e.contains("'truth_y'") && e.contains("empty"),
            "{e}"
        );
        let e = err(&format!("{HEAD}\n0,0,1,0,0,NaN\n"));
        assert!(e.contains("non-finite"), "{e}");
        let e = err(
            "station,truth_x,truth_y,truth_z,meas_x,meas_y,meas_z\na,0,0,1,0,0,1\na,0,1,0,0,0,1\n",
        );
        assert!(e.contains("line 3") && e.contains("line 2"), "{e}");
        let e = err(&format!("{HEAD},meas_x\n0,0,1,0,0,1,1\n"));
        assert!(e.contains("twice"), "{e}");
    }

    #[test]
    fn windows_line_endings_report_the_editors_line() {
        // As Excel writes it: CRLF everywhere, a comment, the header, then data.
        for (csv, line) in [
            (format!("{HEAD}\r\n0,0,1,0,0,1\r\n0,0,1,0,abc,1\r\n"), 3),
            (
                format!("# c\r\n{HEAD}\r\n0,0,1,0,0,1\r\n0,0,1,0,abc,1\r\n"),
                4,
            ),
            (
                format!("# c\r\n# d\r\n{HEAD}\r\n0,0,1,0,0,1\r\n0,0,1,0,abc,1\r\n"),
                5,
            ),
            (format!("# c\n{HEAD}\n0,0,1,0,0,1\n# e\n0,0,1,0,abc,1\n"), 5),
            (
                format!("# c\r\n{HEAD}\r\n0,0,1,0,0,1\r\n# e\r\n0,0,1,0,abc,1\r\n"),
                5,
            ),
            (format!("# c\r\n{HEAD}\r\n0,0,1,0,0,1\r\n0,0,1,0,0\r\n"), 4),
        ] {
            let e = err(&csv);
            assert!(e.contains(&format!("line {line}")), "{csv:?}: {e}");
        }
    }

    /// Every file of `fuzz/corpus/solve_csv` (seeds, kept fuzzer finds, crash reproducers)
    /// through the fuzz target's body.
    #[test]
    fn fuzz_corpus_replays() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/solve_csv");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            fuzz_entry(&std::fs::read(&path).unwrap());
            n += 1;
        }
        assert!(n > 0, "empty corpus {}", dir.display());
    }
}
