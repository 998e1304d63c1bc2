//! `borelink plot`: the lab's pictures, as PNG or SVG (by the output's extension), drawn
//! with plotters and the embedded DejaVu Sans (no system font library needed):
//!
//! - `stations`: per axis, the truth, the raw station means and the corrected means (a
//!   parameter file applied) across the stations, the form of the seed paper's Figures 4–7
//!   (before and after conversion to the reference frame);
//! - `residuals`: per axis, corrected mean − truth at every station, with the raw
//!   residual for comparison;
//! - `allan`: the overlapping Allan deviation of a time series, log-log, every axis.
//!
//! Inputs are the formats of `borelink solve` (station CSV, parameter file) and
//! `borelink allan` (time-series CSV); docs/calibration.md, "Plots".

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use borelink_calib::allan::{octave_clusters, overlapping_adev, AllanPoint};
use borelink_calib::{ParamFile, Station, TriadParams, SINGULAR_CONDITION};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::solve::csvin;
use crate::timeseries;

#[derive(clap::Args)]
pub struct PlotArgs {
    #[command(subcommand)]
    what: PlotKind,
}

#[derive(clap::Subcommand)]
enum PlotKind {
    /// Truth, raw and corrected station means per axis across the stations.
    Stations(StationPlotArgs),
    /// Corrected − truth (and raw − truth) per station and axis.
    Residuals(StationPlotArgs),
    /// Overlapping Allan deviation of a time series, log-log, every axis.
    Allan(AllanPlotArgs),
}

#[derive(clap::Args)]
struct StationPlotArgs {
    /// Station CSV (the `borelink solve` format).
    #[arg(long, value_name = "FILE.csv")]
    input: PathBuf,
    /// Parameter set to apply (borelink-params/1 TOML, as `solve --output` writes).
    #[arg(long, value_name = "FILE.toml")]
    params: PathBuf,
    /// The truth columns are in g: multiply them by G (as `borelink solve --gravity`).
    #[arg(long, value_name = "G")]
    gravity: Option<f64>,
    /// Output file: `.png` or `.svg`.
    #[arg(long, value_name = "FILE.png|svg")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct AllanPlotArgs {
    /// Time-series CSV (the `borelink allan` format).
    #[arg(long, value_name = "FILE.csv")]
    input: PathBuf,
    /// Sample rate in Hz (default: from the `t` column).
    #[arg(long, value_name = "HZ")]
    rate: Option<f64>,
    /// Output file: `.png` or `.svg`.
    #[arg(long, value_name = "FILE.png|svg")]
    out: PathBuf,
}

pub fn run(args: PlotArgs) -> anyhow::Result<ExitCode> {
    match args.what {
        PlotKind::Stations(a) => stations_plot(&a, Figure::Stations)?,
        PlotKind::Residuals(a) => stations_plot(&a, Figure::Residuals)?,
        PlotKind::Allan(a) => {
            let series = timeseries::read(&a.input)?;
            let tau0 = series.period(a.rate)?.tau0;
            let curves: Vec<(&'static str, Vec<AllanPoint>)> = series
                .axes
                .iter()
                .map(|(name, v)| (*name, overlapping_adev(v, tau0, &octave_clusters(v.len()))))
                .collect();
            draw(
                &a.out,
                &AllanFigure {
                    title: format!("Allan deviation: {}", a.input.display()),
                    curves,
                },
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Clone, Copy, PartialEq)]
enum Figure {
    Stations,
    Residuals,
}

/// Per station: truth, raw mean, corrected mean.
struct StationRows {
    labels: Vec<String>,
    truth: Vec<[f64; 3]>,
    raw: Vec<[f64; 3]>,
    corrected: Vec<[f64; 3]>,
}

fn corrected_stations(stations: &[Station], params: &TriadParams) -> anyhow::Result<StationRows> {
    let mut rows = StationRows {
        labels: Vec::new(),
        truth: Vec::new(),
        raw: Vec::new(),
        corrected: Vec::new(),
    };
    for s in stations {
        let temp = s.temp_c.unwrap_or(params.ref_temp_c);
        let c = params
            .correct(s.mean, temp)
            .with_context(|| format!("station '{}': cannot correct", s.label))?;
        rows.labels.push(s.label.clone());
        rows.truth.push(s.truth);
        rows.raw.push(s.mean);
        rows.corrected.push(c);
    }
    Ok(rows)
}

fn read_params(path: &Path) -> anyhow::Result<TriadParams> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let file = ParamFile::from_toml_str(&text).with_context(|| format!("{}", path.display()))?;
    file.validate(SINGULAR_CONDITION)
        .with_context(|| format!("{}: not a usable parameter set", path.display()))
}

fn stations_plot(a: &StationPlotArgs, figure: Figure) -> anyhow::Result<()> {
    let scale = match a.gravity {
        Some(g) if g.is_finite() && g > 0.0 => g,
        Some(g) => bail!("--gravity must be a positive number, got {g}"),
        None => 1.0,
    };
    let stations = csvin::read(&a.input, scale)?.stations;
    if stations.is_empty() {
        bail!("{}: no stations", a.input.display());
    }
    let params = read_params(&a.params)?;
    let rows = corrected_stations(&stations, &params)?;
    let title = format!(
        "{} ({} stations, {})",
        a.input.display(),
        rows.labels.len(),
        a.params.display()
    );
    draw(
        &a.out,
        &StationFigure {
            title,
            rows,
            figure,
        },
    )
}

/// A figure that draws itself on any plotters backend.
pub(crate) trait Render {
    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>;
}

/// Turn a plotters error (generic over the backend) into an `anyhow` error.
fn pe<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing: {e}")
}

/// Draw `fig` on a PNG or SVG chosen by the extension of `out`.
pub(crate) fn draw(out: &Path, fig: &impl Render) -> anyhow::Result<()> {
    register_font()?;
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let size = (1200, 900);
    match ext.as_deref() {
        Some("png") => {
            let root = BitMapBackend::new(out, size).into_drawing_area();
            fig.render(&root)?;
            root.present().map_err(pe)?;
        }
        Some("svg") => {
            let root = SVGBackend::new(out, size).into_drawing_area();
            fig.render(&root)?;
            root.present().map_err(pe)?;
        }
        _ => bail!(
            "--out {}: the extension must be .png or .svg",
            out.display()
        ),
    }
    if !out.exists() {
        bail!("{}: nothing was written", out.display());
    }
    Ok(())
}

fn register_font() -> anyhow::Result<()> {
    // DejaVu Sans (Bitstream Vera licence, crates/cli/assets/DejaVuSans.LICENSE).
    static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
    static LOADED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *LOADED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if !ok {
        bail!("the embedded font could not be loaded");
    }
    Ok(())
}

const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

/// Tick label on a log axis: plain decimals between 0.01 and 10⁴, else scientific.
fn log_label(v: f64) -> String {
    if (0.01..1e4).contains(&v.abs()) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.1e}")
    }
}

struct StationFigure {
    title: String,
    rows: StationRows,
    figure: Figure,
}

/// Range of `values` with 5 % margin (a flat series gets ±1).
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-12);
    if hi - lo < 1e-12 {
        return (lo - 1.0, hi + 1.0);
    }
    (lo - pad, hi + pad)
}

impl Render for StationFigure {
    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        root.fill(&WHITE).map_err(pe)?;
        let root = root.titled(&self.title, ("sans-serif", 22)).map_err(pe)?;
        let panels = root.split_evenly((3, 1));
        let n = self.rows.labels.len();
        let r = &self.rows;
        for (axis, panel) in panels.iter().enumerate() {
            // (name, colour, values) per series of this panel.
            let series: Vec<(&str, RGBColor, Vec<f64>)> = match self.figure {
                Figure::Stations => vec![
                    ("truth", BLACK, r.truth.iter().map(|v| v[axis]).collect()),
                    ("raw", RED, r.raw.iter().map(|v| v[axis]).collect()),
                    (
                        "corrected",
                        BLUE,
                        r.corrected.iter().map(|v| v[axis]).collect(),
                    ),
                ],
                Figure::Residuals => vec![
                    (
                        "raw - truth",
                        RED,
                        r.raw
                            .iter()
                            .zip(&r.truth)
                            .map(|(m, t)| m[axis] - t[axis])
                            .collect(),
                    ),
                    (
                        "corrected - truth",
                        BLUE,
                        r.corrected
                            .iter()
                            .zip(&r.truth)
                            .map(|(c, t)| c[axis] - t[axis])
                            .collect(),
                    ),
                ],
            };
            let (lo, hi) = padded_range(series.iter().flat_map(|s| s.2.iter().copied()));
            let caption = match self.figure {
                Figure::Stations => format!("{} axis", AXIS_NAMES[axis]),
                Figure::Residuals => format!("{} axis residual", AXIS_NAMES[axis]),
            };
            let mut chart = ChartBuilder::on(panel)
                .caption(caption, ("sans-serif", 18))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(70)
                .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), lo..hi)
                .map_err(pe)?;
            let labels = &r.labels;
            chart
                .configure_mesh()
                .x_labels(n.min(24))
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                        labels[i as usize].clone()
                    } else {
                        String::new()
                    }
                })
                .draw()
                .map_err(pe)?;
            for (name, colour, values) in &series {
                let pts = values.iter().enumerate().map(|(i, v)| (i as f64, *v));
                line_with_points(&mut chart, name, *colour, 1, pts.collect())?;
            }
            legend(&mut chart)?;
        }
        Ok(())
    }
}

pub(crate) struct AllanFigure {
    pub title: String,
    pub curves: Vec<(&'static str, Vec<AllanPoint>)>,
}

impl Render for AllanFigure {
    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        root.fill(&WHITE).map_err(pe)?;
        let pts = || {
            self.curves
                .iter()
                .flat_map(|(_, c)| c.iter())
                .filter(|p| p.tau > 0.0 && p.adev > 0.0 && p.adev.is_finite())
        };
        if pts().next().is_none() {
            bail!("no Allan deviation to plot (too few samples)");
        }
        let (tlo, thi) = pts().fold((f64::INFINITY, 0.0f64), |(lo, hi), p| {
            (lo.min(p.tau), hi.max(p.tau))
        });
        let (alo, ahi) = pts().fold((f64::INFINITY, 0.0f64), |(lo, hi), p| {
            (lo.min(p.adev), hi.max(p.adev))
        });
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(90)
            .build_cartesian_2d(
                (tlo / 1.5..thi * 1.5).log_scale(),
                (alo / 1.5..ahi * 1.5).log_scale(),
            )
            .map_err(pe)?;
        chart
            .configure_mesh()
            .x_desc("averaging time τ, s")
            .y_desc("Allan deviation (units of the samples)")
            .x_label_formatter(&|v| log_label(*v))
            .y_label_formatter(&|v| log_label(*v))
            .draw()
            .map_err(pe)?;
        let palette = [RED, GREEN, BLUE, MAGENTA, CYAN, BLACK];
        for (k, (name, curve)) in self.curves.iter().enumerate() {
            let c = palette[k % palette.len()];
            let line = curve
                .iter()
                .filter(|p| p.tau > 0.0 && p.adev > 0.0 && p.adev.is_finite())
                .map(|p| (p.tau, p.adev));
            line_with_points(&mut chart, name, c, 2, line.collect())?;
        }
        legend(&mut chart)
    }
}

/// One named series: a line of `width` through `pts` with a dot at each point, and its
/// legend entry (the one way every figure draws a series).
fn line_with_points<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    name: &str,
    c: RGBColor,
    width: u32,
    pts: Vec<(f64, f64)>,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(width)))
        .map_err(pe)?
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    chart
        .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, c.filled())))
        .map_err(pe)?;
    Ok(())
}

/// The legend box every figure draws over its chart.
fn legend<'a, DB, X, Y>(chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(pe)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_labels_are_short() {
        assert_eq!(log_label(0.1), "0.1");
        assert_eq!(log_label(100.0), "100");
        assert_eq!(log_label(1e-4), "1.0e-4");
        assert_eq!(log_label(2.5e5), "2.5e5");
    }

    #[test]
    fn padded_ranges_handle_flat_and_empty_series() {
        assert_eq!(padded_range([].into_iter()), (-1.0, 1.0));
        assert_eq!(padded_range([2.0, 2.0].into_iter()), (1.0, 3.0));
        let (lo, hi) = padded_range([0.0, 10.0, f64::NAN].into_iter());
        assert!((lo + 0.5).abs() < 1e-9 && (hi - 10.5).abs() < 1e-9);
    }

    #[test]
    fn corrected_means_undo_the_parameter_set() {
        let p = TriadParams::constant(
            [[1.01, 0.002, 0.0], [0.0, 0.99, 0.001], [0.003, 0.0, 1.02]],
            [0.1, -0.2, 0.05],
        );
        let truth = [0.0, 0.0, 9.80665];
        let s = Station::from_mean("z up", truth, p.predict(truth, 25.0));
        let rows = corrected_stations(&[s], &p).unwrap();
        for (c, t) in rows.corrected[0].iter().zip(truth) {
            assert!((c - t).abs() < 1e-9);
        }
        assert!((rows.raw[0][0] - truth[0]).abs() > 0.05);
    }
}
