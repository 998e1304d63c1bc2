//! Reading a raw IMU time series from CSV (the contract is in docs/calibration.md, "Time
//! series"): one row per sample, header names `t` (seconds), `ax,ay,az` (accelerometer),
//! `gx,gy,gz` (gyroscope) and `temp_c`, every one optional except that at least one sensor
//! column must be there; other columns are ignored with a note. Lines starting with `#` are
//! comments. Every error names the file line (1-based, as an editor counts, CRLF or LF) and,
//! for a bad cell, the column.
//!
//! The whole series is held in memory (8 bytes per value: a 4-hour record of six axes at
//! 100 Hz is 69 MB), because the Allan deviation needs every sample at every cluster size.

use std::path::Path;

use anyhow::{bail, Context};

/// The sensor columns, in order.
pub const AXES: [&str; 6] = ["ax", "ay", "az", "gx", "gy", "gz"];

/// A series read from a file.
pub struct TimeSeries {
    /// Sample times, seconds, strictly increasing (`None` without a `t` column).
    pub t: Option<Vec<f64>>,
    /// One vector per column of [`AXES`] present in the file.
    pub axes: Vec<(&'static str, Vec<f64>)>,
    /// Rows read.
    pub rows: usize,
    /// Remarks about the file (ignored columns).
    pub notes: Vec<String>,
}

/// Sample period found for a series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Period {
    /// Seconds between samples.
    pub tau0: f64,
    /// Share of the intervals more than half a period off `tau0` (gaps or bunching); 0
    /// without times.
    pub irregular: f64,
}

impl TimeSeries {
    /// The sample period: from `rate_hz` when given, else the median interval of `t`. With
    /// both, they must agree within 1 %.
    pub fn period(&self, rate_hz: Option<f64>) -> anyhow::Result<Period> {
        let from_t = self.t.as_deref().and_then(median_interval);
        let tau0 = match (rate_hz, from_t) {
            (Some(r), _) if !(r.is_finite() && r > 0.0) => {
                bail!("--rate must be a positive number of Hz, got {r}")
            }
            (Some(r), Some(m)) if ((1.0 / r) / m - 1.0).abs() > 0.01 => bail!(
                "--rate {r} Hz disagrees with the file's times (median interval {m} s = {:.6} Hz)",
                1.0 / m
            ),
            (Some(r), _) => 1.0 / r,
            (None, Some(m)) => m,
            (None, None) => {
                bail!("no sample rate: give --rate HZ or a 't' column (seconds) with ≥ 2 rows")
            }
        };
        let irregular = match &self.t {
            Some(t) if t.len() >= 2 => {
                let off = t
                    .windows(2)
                    .filter(|w| ((w[1] - w[0]) - tau0).abs() > 0.5 * tau0)
                    .count();
                off as f64 / (t.len() - 1) as f64
            }
            _ => 0.0,
        };
        Ok(Period { tau0, irregular })
    }
}

fn median_interval(t: &[f64]) -> Option<f64> {
    if t.len() < 2 {
        return None;
    }
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    d.sort_by(|a, b| a.total_cmp(b));
    Some(d[d.len() / 2])
}

/// Read the CSV at `path`.
pub fn read(path: &Path) -> anyhow::Result<TimeSeries> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(std::io::BufReader::new(file)).with_context(|| format!("{}", path.display()))
}

/// Parse a series from a reader, one record at a time.
pub fn parse(input: impl std::io::Read) -> anyhow::Result<TimeSeries> {
    let expected = format!("t,{},temp_c", AXES.join(","));
    let (mut table, header) = crate::csvlines::table(
        input,
        |h| h == "t" || h == "temp_c" || AXES.contains(&h),
        &expected,
    )?;
    let (col, notes) = (header.columns, header.notes);
    let present: Vec<(&'static str, usize)> = AXES
        .iter()
        .filter_map(|&a| col.get(a).map(|&i| (a, i)))
        .collect();
    if present.is_empty() {
        bail!(
            "header: no sensor column (need at least one of {}; optional t, temp_c)",
            AXES.join(",")
        );
    }
    let t_col = col.get("t").copied();
    let mut t = t_col.map(|_| Vec::new());
    let mut axes: Vec<(&'static str, Vec<f64>)> =
        present.iter().map(|&(a, _)| (a, Vec::new())).collect();
    let mut rows = 0usize;
    while let Some((rec, line)) = table.next_row()? {
        if let (Some(i), Some(t)) = (t_col, t.as_mut()) {
            let v = crate::csvlines::required_number(rec, i, "t", line)?;
            if let Some(&prev) = t.last() {
                if v <= prev {
                    bail!(
                        "line {line}, column 't': {v} s is not after the previous row's {prev} s"
                    );
                }
            }
            t.push(v);
        }
        for (k, &(name, i)) in present.iter().enumerate() {
            axes[k]
                .1
                .push(crate::csvlines::required_number(rec, i, name, line)?);
        }
        rows += 1;
    }
    if rows == 0 {
        bail!("no data rows");
    }
    Ok(TimeSeries {
        t,
        axes,
        rows,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        format!("{:#}", parse(text.as_bytes()).err().expect("an error"))
    }

    #[test]
    fn reads_columns_and_finds_the_period() {
        let ts = parse("t,gx,gy,extra\n0,1,2,x\n0.01,3,4,y\n0.02,5,6,z\n".as_bytes()).unwrap();
        assert_eq!(ts.rows, 3);
        assert_eq!(ts.axes.len(), 2);
        assert_eq!(ts.axes[0], ("gx", vec![1.0, 3.0, 5.0]));
        assert_eq!(ts.notes, vec!["ignored column 'extra'"]);
        let p = ts.period(None).unwrap();
        assert!((p.tau0 - 0.01).abs() < 1e-12 && p.irregular == 0.0);
        assert!((ts.period(Some(100.0)).unwrap().tau0 - 0.01).abs() < 1e-12);
        let e = ts.period(Some(50.0)).unwrap_err().to_string();
        assert!(e.contains("disagrees"), "{e}");
    }

    #[test]
    fn without_times_the_rate_is_required() {
        let ts = parse("ax\n1\n2\n".as_bytes()).unwrap();
        assert!(ts.period(None).unwrap_err().to_string().contains("--rate"));
        assert_eq!(ts.period(Some(200.0)).unwrap().tau0, 0.005);
        assert!(ts.period(Some(-1.0)).is_err());
        assert!(ts.period(Some(f64::NAN)).is_err());
    }

    #[test]
    fn gaps_are_measured() {
        let ts = parse("t,ax\n0,1\n1,1\n2,1\n5,1\n6,1\n".as_bytes()).unwrap();
        let p = ts.period(None).unwrap();
        assert_eq!(p.tau0, 1.0);
        assert!((p.irregular - 0.25).abs() < 1e-12);
    }

    #[test]
    fn errors_name_the_file_line_with_lf_and_crlf() {
        for nl in ["\n", "\r\n"] {
            let text = ["# comment", "t,ax", "0,1", "0.1,oops"].join(nl);
            let e = err(&text);
            assert!(e.contains("line 4, column 'ax'"), "{nl:?}: {e}");
            // A comment after the header counts too.
            let text = ["t,ax", "0,1", "# note", "0.1,oops"].join(nl);
            let e = err(&text);
            assert!(e.contains("line 4, column 'ax'"), "{nl:?}: {e}");
        }
        assert!(err("t,ax\n0,1\n0,2\n").contains("line 3, column 't'"));
        assert!(err("t,ax\n0,1\n1\n").contains("line 3"));
        assert!(err("t,ax\n0,inf\n").contains("non-finite"));
        assert!(err("t,ax\n0,\n").contains("empty cell"));
        assert!(err("t,temp_c\n0,1\n").contains("no sensor column"));
        assert!(err("t,ax,ax\n").contains("twice"));
        assert!(err("t,ax\n").contains("no data rows"));
    }
}
