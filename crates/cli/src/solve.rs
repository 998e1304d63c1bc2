//! `borelink solve`: CSV of stations in, calibration report / JSON / parameter file out.
//!
//! Reads the station CSV (see [`csvin`]), solves M and b (and temperature terms when the
//! stations span ≥ 10 °C) by weighted least squares with `borelink-calib`, prints a
//! readable report or one JSON object, and optionally writes a `borelink-params/1` TOML
//! file atomically (only on success). A known-angle gyroscope time series (`angle_*`
//! columns) goes to [`known_angle`] instead. Formats are documented in docs/calibration.md.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use borelink_calib::{
    solve, ParamFile, Provenance, SolveError, SolveOptions, TemperatureModel, Triad, Weighting,
};

pub(crate) mod csvin;
mod fixture_free;
pub(crate) mod known_angle;
pub(crate) mod report;

#[derive(clap::Args)]
pub struct SolveArgs {
    /// Station CSV: truth_x,truth_y,truth_z,meas_x,meas_y,meas_z [,station] [,temp_c];
    /// or a known-angle gyroscope time series:
    /// station,t,meas_x,meas_y,meas_z,angle_x,angle_y,angle_z.
    #[arg(long, value_name = "FILE.csv")]
    pub input: PathBuf,
    /// The truth columns are in units of g: multiply them by G (local gravity, m/s²;
    /// standard gravity is 9.80665). Without it the truths are used as given, in the same
    /// units as the measurements.
    #[arg(long, value_name = "G")]
    pub gravity: Option<f64>,
    /// Print one JSON object on stdout instead of the report.
    #[arg(long)]
    pub json: bool,
    /// Write the parameter set (borelink-params/1 TOML) to this file, atomically.
    #[arg(long, value_name = "FILE.toml")]
    pub output: Option<PathBuf>,
    /// Record the triad in the parameter file: `accel` or `gyro`.
    #[arg(long, value_name = "accel|gyro", value_parser = parse_triad)]
    pub triad: Option<Triad>,
    /// Weight all stations equally even when they have sample covariances.
    #[arg(long)]
    pub unweighted: bool,
    /// Never fit temperature terms.
    #[arg(long)]
    pub no_temperature: bool,
    /// Reference temperature T0 in °C (default: mean station temperature).
    #[arg(long, value_name = "CELSIUS")]
    pub ref_temp: Option<f64>,
    /// Accelerometer stations: estimate each station's orientation error (a small tilt of
    /// its truth direction) jointly with M and b, with this prior σ in degrees (0 < DEG ≤
    /// 10; the flag alone: 0.5). Needs sampled stations (a `station` column).
    #[arg(
        long,
        value_name = "DEG",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = "0.5"
    )]
    pub refine_orientation: Option<f64>,
    /// Fixture-free calibration: `--input` is a raw time series (t,ax,ay,az[,gx,gy,gz]
    /// [,temp_c]); static intervals are detected, the accelerometer solved by |a| = G
    /// (`--gravity`, default 9.80665) and the gyroscope by the rotations between them.
    #[arg(long)]
    pub fixture_free: bool,
    /// Fixture-free: write the gyroscope's parameter set to this file (`--output` holds the
    /// accelerometer's).
    #[arg(long, value_name = "FILE.toml", requires = "fixture_free")]
    pub output_gyro: Option<PathBuf>,
    /// Fixture-free: the initial still period T_init, seconds (default 10).
    #[arg(long, value_name = "SECONDS", requires = "fixture_free")]
    pub static_init: Option<f64>,
    /// Fixture-free: the variance window, seconds (default 1).
    #[arg(long, value_name = "SECONDS", requires = "fixture_free")]
    pub static_window: Option<f64>,
    /// Fixture-free: the threshold as a multiple of the initial period's variance (default 4).
    #[arg(long, value_name = "K", requires = "fixture_free")]
    pub static_threshold: Option<f64>,
    /// Fixture-free: the shortest static interval kept, seconds (default 1).
    #[arg(long, value_name = "SECONDS", requires = "fixture_free")]
    pub static_min: Option<f64>,
}

/// `--triad`: the one `Triad` type's own names (`Triad::from_str`).
fn parse_triad(s: &str) -> Result<Triad, String> {
    s.parse::<Triad>().map_err(|e| e.to_string())
}

pub fn run(args: SolveArgs) -> anyhow::Result<ExitCode> {
    if args.fixture_free {
        return fixture_free::run(&args);
    }
    if known_angle::is_known_angle(&args.input) {
        return known_angle::run(&args);
    }
    let scale = match args.gravity {
        Some(g) if g.is_finite() && g > 0.0 => g,
        Some(g) => anyhow::bail!("--gravity must be a positive number, got {g}"),
        None => 1.0,
    };
    if let Some(t) = args.ref_temp {
        anyhow::ensure!(t.is_finite(), "--ref-temp must be finite");
    }
    if let Some(deg) = args.refine_orientation {
        anyhow::ensure!(
            args.triad != Some(Triad::Gyro),
            "--refine-orientation is for accelerometer stations (gravity truths), not --triad gyro"
        );
        anyhow::ensure!(
            deg.is_finite() && deg > 0.0 && deg <= borelink_calib::orient::MAX_PRIOR_DEG,
            "--refine-orientation must be a prior σ in degrees in (0, {}], got {deg}",
            borelink_calib::orient::MAX_PRIOR_DEG
        );
    }
    let input = csvin::read(&args.input, scale)?;
    let opts = SolveOptions {
        weighting: if args.unweighted {
            Weighting::Equal
        } else {
            Weighting::Auto
        },
        temperature: if args.no_temperature {
            TemperatureModel::Constant
        } else {
            TemperatureModel::Auto
        },
        ref_temp_c: args.ref_temp,
        orientation_prior_deg: args.refine_orientation,
        ..SolveOptions::default()
    };
    let sol = solve(&input.stations, &opts).map_err(|e| {
        let hint = match e {
            SolveError::SingularWeights { .. } => " (rerun with --unweighted)",
            _ => "",
        };
        anyhow::anyhow!("{}: cannot solve: {e}{hint}", args.input.display())
    })?;
    tracing::debug!(
        stations = input.stations.len(),
        rows = input.rows,
        residual_rms = sol.residual_rms,
        "solved"
    );

    if let Some(out) = &args.output {
        let file = ParamFile::new(
            args.triad,
            &sol.params,
            Some(Provenance {
                source: Some(args.input.display().to_string()),
                residual_rms: Some(sol.residual_rms),
                condition_number: Some(sol.condition_number),
                dof: Some(sol.dof as u64),
                created: Some(report::rfc3339_now()),
            }),
        );
        let text = file
            .to_toml_string()
            .context("serialising the parameter file")?;
        write_atomic(out, text.as_bytes())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }

    let stdout = std::io::stdout();
    let mut w = stdout.lock();
    if args.json {
        let v = report::json(&args.input, &input, &sol);
        serde_json::to_writer(&mut w, &v)?;
        writeln!(w)?;
    } else {
        report::text(&mut w, &args.input, &input, &sol, args.output.as_deref())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Write to a temporary file in the same directory, fsync, then rename over `path`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "params.toml".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
