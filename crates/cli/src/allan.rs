//! `borelink allan`: a raw time series in (see [`crate::timeseries`]), the overlapping Allan
//! deviation of every sensor axis out, with the noise terms read off it (white-noise
//! density, bias instability, random walk; `borelink_calib::allan`) and those terms under
//! the key names of Kalibr's `imu.yaml`, so visual-inertial tools can read them. Formats are
//! in docs/calibration.md, "Allan deviation".

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use borelink_calib::allan::{fit_noise, octave_clusters, overlapping_adev, AllanPoint, NoiseFit};
use serde::Serialize;

use crate::timeseries;

#[derive(clap::Args)]
pub struct AllanArgs {
    /// Time-series CSV: t,ax,ay,az,gx,gy,gz[,temp_c] (any subset of the sensor columns;
    /// accelerometer in m/s², gyroscope in rad/s for the Kalibr keys to be in their units).
    #[arg(long, value_name = "FILE.csv")]
    pub input: PathBuf,
    /// Sample rate in Hz (default: from the `t` column's median interval).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Print one JSON object on stdout instead of the report.
    #[arg(long)]
    pub json: bool,
    /// Write the noise terms as a Kalibr `imu.yaml` to this file.
    #[arg(long, value_name = "FILE.yaml")]
    pub kalibr: Option<PathBuf>,
    /// Also draw the curves, log-log, to this file (`.png` or `.svg`).
    #[arg(long, value_name = "FILE.png|svg")]
    pub plot: Option<PathBuf>,
    /// The `rostopic` written into the Kalibr file.
    #[arg(long, value_name = "TOPIC", default_value = "/imu0")]
    pub rostopic: String,
}

/// One axis: its curve and the terms read off it.
#[derive(Serialize)]
struct AxisResult {
    curve: Vec<AllanPoint>,
    #[serde(flatten)]
    fit: NoiseFit,
}

/// Kalibr's `imu.yaml` noise keys (continuous-time densities), each the largest over the
/// axes of its sensor (the conservative reading of one number for three axes); `None` when
/// no axis of that sensor resolves the term.
#[derive(Serialize, Default, PartialEq, Debug)]
struct Kalibr {
    accelerometer_noise_density: Option<f64>,
    accelerometer_random_walk: Option<f64>,
    gyroscope_noise_density: Option<f64>,
    gyroscope_random_walk: Option<f64>,
    update_rate: f64,
}

#[derive(Serialize)]
struct Report {
    input: String,
    rows: usize,
    rate_hz: f64,
    duration_s: f64,
    /// Share of intervals more than half a period off the nominal one.
    irregular_intervals: f64,
    axes: std::collections::BTreeMap<&'static str, AxisResult>,
    kalibr: Kalibr,
    notes: Vec<String>,
}

pub fn run(args: AllanArgs) -> anyhow::Result<ExitCode> {
    let series = timeseries::read(&args.input)?;
    let report = analyse(&series, args.rate, args.input.display().to_string())?;
    if let Some(path) = &args.kalibr {
        write_atomically(path, &kalibr_yaml(&report, &args.rostopic))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        crate::plot::draw(
            path,
            &crate::plot::AllanFigure {
                title: format!("Allan deviation: {}", args.input.display()),
                curves: report
                    .axes
                    .iter()
                    .map(|(name, a)| (*name, a.curve.clone()))
                    .collect(),
            },
        )?;
    }
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &report)?;
        writeln!(out)?;
    } else {
        print_report(&mut out, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn analyse(
    series: &timeseries::TimeSeries,
    rate: Option<f64>,
    input: String,
) -> anyhow::Result<Report> {
    let period = series.period(rate)?;
    let mut notes = series.notes.clone();
    if period.irregular > 0.01 {
        notes.push(format!(
            "{:.1} % of the sample intervals are more than half a period off {:.6} s: the \
             Allan deviation assumes evenly spaced samples (gaps bias it)",
            period.irregular * 100.0,
            period.tau0
        ));
    }
    let mut axes = std::collections::BTreeMap::new();
    let mut kalibr = Kalibr {
        update_rate: 1.0 / period.tau0,
        ..Kalibr::default()
    };
    for (name, values) in &series.axes {
        let curve = overlapping_adev(values, period.tau0, &octave_clusters(values.len()));
        let fit = fit_noise(&curve, period.tau0);
        let (density, walk) = if name.starts_with('a') {
            (
                &mut kalibr.accelerometer_noise_density,
                &mut kalibr.accelerometer_random_walk,
            )
        } else {
            (
                &mut kalibr.gyroscope_noise_density,
                &mut kalibr.gyroscope_random_walk,
            )
        };
        *density = max_opt(*density, fit.white_density);
        *walk = max_opt(*walk, fit.random_walk);
        axes.insert(*name, AxisResult { curve, fit });
    }
    let duration_s = series.rows as f64 * period.tau0;
    if axes.values().all(|a| a.fit.random_walk.is_none()) {
        notes.push(format!(
            "no axis shows a random walk (slope +½) in {duration_s:.0} s of data: record \
             longer (hours) to resolve it"
        ));
    }
    Ok(Report {
        input,
        rows: series.rows,
        rate_hz: 1.0 / period.tau0,
        duration_s,
        irregular_intervals: period.irregular,
        axes,
        kalibr,
        notes,
    })
}

fn max_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.max(y)),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Kalibr's `imu.yaml`; an unresolved term is written as a comment saying so, since a
/// number there would be invented.
fn kalibr_yaml(r: &Report, rostopic: &str) -> String {
    let mut s = format!(
        "# borelink allan: noise terms of {} ({} rows, {:.0} s at {:.3} Hz)\n",
        r.input, r.rows, r.duration_s, r.rate_hz
    );
    let k = &r.kalibr;
    for (key, v, unit) in [
        (
            "accelerometer_noise_density",
            k.accelerometer_noise_density,
            "m/s^2/sqrt(Hz)",
        ),
        (
            "accelerometer_random_walk",
            k.accelerometer_random_walk,
            "m/s^3/sqrt(Hz)",
        ),
        (
            "gyroscope_noise_density",
            k.gyroscope_noise_density,
            "rad/s/sqrt(Hz)",
        ),
        (
            "gyroscope_random_walk",
            k.gyroscope_random_walk,
            "rad/s^2/sqrt(Hz)",
        ),
    ] {
        match v {
            Some(v) => s.push_str(&format!("{key}: {v:.6e}  # {unit}\n")),
            None => s.push_str(&format!("# {key}: not resolved by this record\n")),
        }
    }
    s.push_str(&format!(
        "rostopic: {rostopic}\nupdate_rate: {:.3}\n",
        r.rate_hz
    ));
    s
}

fn write_atomically(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("yaml.tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.4e}"))
        .unwrap_or_else(|| "not resolved".into())
}

fn print_report(out: &mut impl Write, r: &Report) -> std::io::Result<()> {
    writeln!(
        out,
        "{}: {} rows, {:.0} s at {:.3} Hz",
        r.input, r.rows, r.duration_s, r.rate_hz
    )?;
    writeln!(
        out,
        "{:<5} {:>14} {:>14} {:>10} {:>14}",
        "axis", "white N /√Hz", "bias inst. B", "τ(B) s", "random walk K"
    )?;
    for (name, a) in &r.axes {
        writeln!(
            out,
            "{:<5} {:>14} {:>14} {:>10} {:>14}",
            name,
            fmt_opt(a.fit.white_density),
            fmt_opt(a.fit.bias_instability),
            a.fit
                .tau_min
                .map(|t| format!("{t:.3}"))
                .unwrap_or_else(|| "-".into()),
            fmt_opt(a.fit.random_walk),
        )?;
    }
    writeln!(out, "Kalibr imu.yaml keys (largest over the axes):")?;
    let k = &r.kalibr;
    for (key, v) in [
        ("accelerometer_noise_density", k.accelerometer_noise_density),
        ("accelerometer_random_walk", k.accelerometer_random_walk),
        ("gyroscope_noise_density", k.gyroscope_noise_density),
        ("gyroscope_random_walk", k.gyroscope_random_walk),
    ] {
        writeln!(out, "  {key}: {}", fmt_opt(v))?;
    }
    for n in &r.notes {
        writeln!(out, "note: {n}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// White noise of density `n` per axis, via a small deterministic generator (xorshift +
    /// Box–Muller), so the test needs no dependency.
    fn csv_series(n: f64, rate: f64, rows: usize) -> String {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut s = String::from("t,ax,gz\n");
        let sd = n * rate.sqrt();
        for i in 0..rows {
            let g1 =
                (-2.0 * uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * uniform()).cos();
            let g2 =
                (-2.0 * uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * uniform()).cos();
            s.push_str(&format!(
                "{},{},{}\n",
                i as f64 / rate,
                9.81 + sd * g1,
                1e-3 + 0.1 * sd * g2
            ));
        }
        s
    }

    #[test]
    fn white_noise_densities_land_under_the_kalibr_keys() {
        let n = 2e-3;
        let ts = timeseries::parse(csv_series(n, 100.0, 60_000).as_bytes()).unwrap();
        let r = analyse(&ts, None, "mem".into()).unwrap();
        assert!((r.rate_hz - 100.0).abs() < 1e-6);
        let a = r.kalibr.accelerometer_noise_density.unwrap();
        let g = r.kalibr.gyroscope_noise_density.unwrap();
        assert!((a / n - 1.0).abs() < 0.05, "{a}");
        assert!((g / (0.1 * n) - 1.0).abs() < 0.05, "{g}");
        // Ten minutes of white noise: no random walk is claimed.
        assert_eq!(r.kalibr.accelerometer_random_walk, None);
        assert!(r.notes.iter().any(|n| n.contains("random walk")));
        let yaml = kalibr_yaml(&r, "/imu0");
        assert!(yaml.contains("accelerometer_noise_density: "));
        assert!(yaml.contains("# accelerometer_random_walk: not resolved"));
        assert!(yaml.contains("update_rate: 100.000"));
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["axes"]["gz"]["curve"].as_array().unwrap().len() > 10);
        assert!(json["kalibr"]["gyroscope_random_walk"].is_null());
        assert!(json["axes"]["ax"]["white_density"].as_f64().is_some());
    }
}
