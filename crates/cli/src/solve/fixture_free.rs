//! `borelink solve --fixture-free`: a raw time series (the time-series CSV of
//! [`crate::timeseries`], columns `t,ax,ay,az[,gx,gy,gz][,temp_c]`) in, static intervals
//! found and the accelerometer (and the gyroscope, when the record has one and rotates
//! between its intervals) solved by `borelink_calib::fixture_free`; the report as text or
//! one JSON object (`FixtureFreeReport` plus `input` and `rows`), and a parameter file per
//! triad: `--output` the accelerometer, `--output-gyro` the gyroscope (docs/calibration.md,
//! "Fixture-free calibration").

use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{bail, Context};
use borelink_calib::fixture_free::{
    solve_fixture_free, FixtureFree, FixtureFreeOptions, FixtureFreeReport, Record,
};
use borelink_calib::static_detect::DetectOptions;
use borelink_calib::{ParamFile, Provenance, Triad, Vec3, STANDARD_GRAVITY};
use serde_json::json;

use super::report::{report_text, rfc3339_now};
use super::{write_atomic, SolveArgs};
use crate::timeseries::{self, TimeSeries};

/// The options of `args` for a fixture-free solve; flags of the station solve are refused.
fn options(args: &SolveArgs) -> anyhow::Result<FixtureFreeOptions> {
    let refused = [
        (args.triad.is_some(), "--triad"),
        (args.unweighted, "--unweighted"),
        (args.no_temperature, "--no-temperature"),
        (args.ref_temp.is_some(), "--ref-temp"),
        (args.refine_orientation.is_some(), "--refine-orientation"),
    ];
    for (given, flag) in refused {
        if given {
            bail!("{flag} is for station CSVs; --fixture-free solves both triads of a raw record");
        }
    }
    let gravity = match args.gravity {
        Some(g) if g.is_finite() && g > 0.0 => g,
        Some(g) => bail!("--gravity must be a positive number of m/s², got {g}"),
        None => STANDARD_GRAVITY,
    };
    let d = DetectOptions::default();
    Ok(FixtureFreeOptions {
        gravity,
        detect: DetectOptions {
            init_s: args.static_init.unwrap_or(d.init_s),
            window_s: args.static_window.unwrap_or(d.window_s),
            threshold_multiple: args.static_threshold.unwrap_or(d.threshold_multiple),
            min_interval_s: args.static_min.unwrap_or(d.min_interval_s),
        },
        ..FixtureFreeOptions::default()
    })
}

/// The columns `names` of `ts` as vectors, `None` if none is present; some but not all is
/// an error.
fn triad_columns(
    ts: &TimeSeries,
    names: [&str; 3],
    what: &str,
) -> anyhow::Result<Option<Vec<Vec3>>> {
    let cols: Vec<Option<&Vec<f64>>> = names
        .iter()
        .map(|n| ts.axes.iter().find(|(a, _)| a == n).map(|(_, v)| v))
        .collect();
    match (cols[0], cols[1], cols[2]) {
        (Some(x), Some(y), Some(z)) => Ok(Some((0..x.len()).map(|i| [x[i], y[i], z[i]]).collect())),
        (None, None, None) => Ok(None),
        _ => bail!(
            "header: the {what} needs all of {} (or none of them)",
            names.join(",")
        ),
    }
}

fn param_file(triad: Triad, ff: &FixtureFree, input: &Path) -> Option<ParamFile> {
    let fit = match triad {
        Triad::Accel => &ff.accel,
        Triad::Gyro => ff.gyro.as_ref()?,
    };
    Some(ParamFile::new(
        Some(triad),
        &fit.params,
        Some(Provenance {
            source: Some(format!("{} (fixture-free)", input.display())),
            residual_rms: Some(fit.residual_rms),
            condition_number: Some(fit.condition_number),
            dof: Some(fit.dof as u64),
            created: Some(rfc3339_now()),
        }),
    ))
}

pub fn run(args: &SolveArgs) -> anyhow::Result<ExitCode> {
    let opts = options(args)?;
    let ts = timeseries::read(&args.input)?;
    let path = args.input.display();
    let Some(t) = ts.t.as_deref() else {
        bail!("{path}: the fixture-free solve needs a 't' column (seconds)");
    };
    let accel = triad_columns(&ts, ["ax", "ay", "az"], "accelerometer")
        .with_context(|| format!("{path}"))?
        .with_context(|| format!("{path}: the fixture-free solve needs the columns ax,ay,az"))?;
    let gyro =
        triad_columns(&ts, ["gx", "gy", "gz"], "gyroscope").with_context(|| format!("{path}"))?;
    let rec = Record {
        t,
        accel: &accel,
        gyro: gyro.as_deref(),
    };
    let ff = solve_fixture_free(&rec, &opts)
        .map_err(|e| anyhow::anyhow!("{path}: cannot solve: {e}"))?;
    tracing::debug!(
        rows = ts.rows,
        intervals = ff.intervals.len(),
        gyro = ff.gyro.is_some(),
        "fixture-free solved"
    );
    // Everything asked for must exist before anything is written.
    let gyro_file = match &args.output_gyro {
        Some(_) => match param_file(Triad::Gyro, &ff, &args.input) {
            Some(f) => Some(f),
            None => {
                let why = ff
                    .warnings
                    .iter()
                    .map(|w| w.to_string())
                    .find(|w| w.starts_with("gyro: not solved"))
                    .unwrap_or_else(|| "gyro: not solved".into());
                bail!("{path}: --output-gyro: {why}; nothing written");
            }
        },
        None => None,
    };
    if let Some(out) = &args.output {
        let f = param_file(Triad::Accel, &ff, &args.input).context("the accelerometer fit")?;
        let text = f
            .to_toml_string()
            .context("serialising the parameter file")?;
        write_atomic(out, text.as_bytes())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    if let (Some(out), Some(f)) = (&args.output_gyro, gyro_file) {
        let text = f
            .to_toml_string()
            .context("serialising the parameter file")?;
        write_atomic(out, text.as_bytes())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    let report = ff.report(&opts.detect, &ts.notes);
    let stdout = std::io::stdout();
    let mut w = stdout.lock();
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        if let serde_json::Value::Object(map) = &mut v {
            map.insert("input".into(), json!(args.input.display().to_string()));
            map.insert("rows".into(), json!(ts.rows));
        }
        serde_json::to_writer(&mut w, &v)?;
        writeln!(w)?;
    } else {
        text(&mut w, args, &ts, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn text(
    w: &mut impl Write,
    args: &SolveArgs,
    ts: &TimeSeries,
    r: &FixtureFreeReport,
) -> std::io::Result<()> {
    let d = &r.detection;
    writeln!(w, "borelink solve --fixture-free: {}", args.input.display())?;
    writeln!(
        w,
        "{} rows; {} static intervals (window {} samples, threshold {:.3e} = {} × the first {} s); gravity {} m/s²",
        ts.rows,
        r.intervals.len(),
        d.window_samples,
        d.threshold,
        d.threshold_multiple,
        d.init_s,
        r.gravity
    )?;
    writeln!(w)?;
    writeln!(
        w,
        "{:<8} {:>10} {:>10} {:>7}",
        "interval", "t_start", "t_end", "count"
    )?;
    for iv in &r.intervals {
        writeln!(
            w,
            "{:<8} {:>10.3} {:>10.3} {:>7}",
            iv.label, iv.t_start, iv.t_end, iv.count
        )?;
    }
    writeln!(w)?;
    writeln!(
        w,
        "accelerometer (frame: x along the accelerometer's x axis, y in its x-y plane; M lower triangular), {} parameters, {} dof:",
        r.accel.n_params, r.accel.dof
    )?;
    report_text(w, &r.accel)?;
    match &r.gyro {
        Some(g) => {
            writeln!(w)?;
            writeln!(
                w,
                "gyroscope (bias from the static intervals; stations are the rotations: truth = integrated rotation, residual = gravity-direction misfit, degrees), {} dof:",
                g.dof
            )?;
            report_text(w, g)?;
        }
        None => writeln!(w, "\ngyroscope: not solved")?,
    }
    let general: Vec<&String> = r
        .warnings
        .iter()
        .filter(|m| {
            (!m.starts_with("accel:") && !m.starts_with("gyro: "))
                || m.starts_with("gyro: not solved")
        })
        .collect();
    if !general.is_empty() {
        writeln!(w)?;
        writeln!(w, "warnings:")?;
        for m in general {
            writeln!(w, "  - {m}")?;
        }
    }
    for (o, what) in [
        (&args.output, "accelerometer"),
        (&args.output_gyro, "gyroscope"),
    ] {
        if let Some(o) = o {
            writeln!(w, "{what} parameter set written to {}", o.display())?;
        }
    }
    Ok(())
}
