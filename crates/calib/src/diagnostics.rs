//! Diagnostics of a solve: per-station residuals, outlier detection, strongly correlated
//! parameter pairs with advice on which stations would separate them, and the warnings.
//!
//! Definitions (also in docs/calibration.md):
//! - residual of a station: `mean − (M·truth + b)` (measurement units);
//! - studentized residual of one component: whitened residual `e / (s·√(1 − h))`, with `h`
//!   the leverage (diagonal of the hat matrix). Weighted fits use `s = 1` (the covariances
//!   are taken as known); equal-weight fits use the leave-one-out estimate of `s`
//!   (externally studentized). A station is an outlier when its largest |studentized
//!   residual| exceeds the family-wise level: the tail probability of 3σ shared among all
//!   residual components (Bonferroni), turned into a t quantile for equal weights;
//! - correlation `ρ_ij = C_ij / √(C_ii C_jj)` of the parameter covariance `C`.

use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;
use core::fmt;

use crate::linalg::Vec3;
use crate::model::TriadParams;
use crate::params::{axis_name, Param, N_TEMP};
use crate::solve::{ParamStd, RawFit, Solution, SolveOptions};
use crate::station::Station;

/// Residual of one station.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StationResidual {
    /// Station label.
    pub label: String,
    /// Samples behind the station mean.
    pub n: usize,
    /// Truth used.
    pub truth: Vec3,
    /// `mean − prediction`, measurement units.
    pub residual: Vec3,
    /// Largest |studentized residual| of the three components; `None` when the fit has
    /// too few degrees of freedom to test stations (equal weights, < 4 dof per axis).
    pub normalized: Option<f64>,
    /// Flagged as an outlier.
    pub outlier: bool,
    /// Station temperature, if any.
    pub temp_c: Option<f64>,
}

/// A strongly correlated pair of parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CorrelatedPair {
    /// First parameter name, e.g. "b_z".
    pub a: String,
    /// Second parameter name, e.g. "M_zz".
    pub b: String,
    /// Their correlation.
    pub correlation: f64,
    /// Which stations would separate them.
    pub advice: String,
}

/// Something the user should know about a fit.
#[derive(Debug, Clone, PartialEq)]
pub enum Warning {
    /// Stations weighted equally; standard errors scaled by the reduced chi-square.
    EqualWeights {
        /// Why.
        reason: &'static str,
    },
    /// The design's condition number exceeds the warning level.
    IllConditioned {
        /// Condition number of the scaled design.
        condition_number: f64,
        /// Warning level.
        limit: f64,
    },
    /// Two parameters cannot be separated by this design.
    Correlated(CorrelatedPair),
    /// A station does not fit the others.
    Outlier {
        /// Station label.
        station: String,
        /// Largest |studentized residual|.
        normalized: f64,
    },
    /// Weighted fit with a reduced chi-square far above 1: the model or the truths are off.
    /// The standard errors are scaled by `√(χ²/dof)` (see `docs/calibration.md`).
    PoorFit {
        /// χ²/dof.
        reduced_chi2: f64,
        /// Degrees of freedom.
        dof: usize,
    },
    /// Orientation refinement asked for, but the stations have no covariances (means only,
    /// too few samples, or equal weighting asked): truths taken as exact.
    OrientationNeedsWeights,
    /// Some stations' orientation errors are determined mostly by the prior, not the data.
    OrientationNotIdentifiable {
        /// How many stations.
        count: usize,
        /// Of how many.
        of: usize,
        /// Their labels (the first few).
        stations: String,
    },
    /// The orientation refinement stopped at its iteration cap before converging.
    OrientationNotConverged {
        /// Iterations taken.
        iterations: usize,
    },
    /// Temperatures span too little to fit temperature terms; constants fitted.
    TemperatureSpanTooSmall {
        /// Observed span, °C.
        span_c: f64,
        /// Required span, °C.
        min_c: f64,
    },
    /// Only some stations have a temperature; constants fitted.
    TemperatureIncomplete,
    /// Temperatures span enough but the 24-parameter design is singular; constants fitted.
    TemperatureNotIdentifiable {
        /// Undetermined combination.
        combination: String,
    },
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::EqualWeights { reason } => write!(
                f,
                "{reason}: stations weighted equally, standard errors scaled by the reduced \
                 chi-square"
            ),
            Warning::IllConditioned {
                condition_number,
                limit,
            } => write!(
                f,
                "design is ill-conditioned: condition number {condition_number:.0} > {limit:.0}"
            ),
            Warning::Correlated(p) => write!(
                f,
                "{} and {} cannot be separated by this design (correlation {:+.3}): {}",
                p.a, p.b, p.correlation, p.advice
            ),
            Warning::Outlier {
                station,
                normalized,
            } => write!(
                f,
                "station '{station}' is an outlier (studentized residual {normalized:.1}); \
                 check its truth and data"
            ),
            Warning::PoorFit { reduced_chi2, dof } => write!(
                f,
                "poor fit: chi-square/dof = {reduced_chi2:.2} with {dof} dof; the residuals \
                 are larger than the station noise explains (truth errors, drift or model \
                 error); standard errors scaled by √(chi-square/dof) = {:.2}, an approximation \
                 that holds only if the misfit acts like extra random noise",
                libm::sqrt(*reduced_chi2)
            ),
            Warning::OrientationNeedsWeights => write!(
                f,
                "orientation refinement needs station covariances (samples per station): not \
                 done, truths taken as exact"
            ),
            Warning::OrientationNotIdentifiable {
                count,
                of,
                stations,
            } => write!(
                f,
                "orientation errors of {count} of {of} stations are not identifiable from these \
                 stations ({stations}): their estimates are mostly the prior, and that \
                 uncertainty is in the reported errors of M and b; add stations in new \
                 orientations (tilts between the axes) to determine them"
            ),
            Warning::OrientationNotConverged { iterations } => write!(
                f,
                "orientation refinement did not converge in {iterations} iterations: the best \
                 point found is reported"
            ),
            Warning::TemperatureSpanTooSmall { span_c, min_c } => write!(
                f,
                "station temperatures span {span_c:.1} °C < {min_c:.1} °C: temperature terms \
                 not fitted (constant parameters)"
            ),
            Warning::TemperatureIncomplete => write!(
                f,
                "only some stations have a temperature: temperature terms not fitted"
            ),
            Warning::TemperatureNotIdentifiable { combination } => write!(
                f,
                "temperature terms not identifiable from these stations ({combination}): \
                 constant parameters fitted; repeat every orientation at each temperature"
            ),
        }
    }
}

/// Advice on which stations would separate parameters `a` and `b` (`orientation`: the fit
/// estimated the stations' orientation errors).
fn advice(a: Param, b: Param, stations: &[Station], orientation: bool) -> String {
    let range = |j: usize| {
        let lo = stations
            .iter()
            .map(|s| s.truth[j])
            .fold(f64::INFINITY, f64::min);
        let hi = stations
            .iter()
            .map(|s| s.truth[j])
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let (p, q) = if matches!(a, Param::Bias(_)) {
        (a, b)
    } else {
        (b, a)
    };
    match (p, q) {
        (Param::M(i1, j1), Param::M(i2, j2)) if orientation && i1 == j2 && j1 == i2 => {
            String::from(
                "with orientation errors estimated, a rotation common to all stations looks \
                 exactly like a rotation of M (its antisymmetric part); only the orientation \
                 prior sets it, and its uncertainty is in these errors. No station separates \
                 them: an absolute reference (the rig's datum) would",
            )
        }
        (Param::Bias(i), Param::M(k, j)) if i == k => {
            let j = j as usize;
            let (lo, hi) = range(j);
            format!(
                "truth_{ax} only spans {lo:.4} to {hi:.4} across the stations, so a bias on \
                 {bx} looks like a scale/cross-axis term on {ax}; add stations with the {ax} \
                 axis inverted or tilted by 45° or more (turntable: the opposite rotation)",
                ax = axis_name(j),
                bx = axis_name(i as usize)
            )
        }
        (Param::M(i1, j1), Param::M(i2, j2)) if i1 == i2 => format!(
            "truth_{} and truth_{} vary together across the stations; add stations that move \
             them independently (tilts or rotations about other axes)",
            axis_name(j1 as usize),
            axis_name(j2 as usize)
        ),
        _ if a.is_temperature_term() || b.is_temperature_term() => String::from(
            "temperature and orientation are confounded; repeat the same orientations at \
             several temperatures",
        ),
        _ => String::from("add stations in new orientations (inverted axes, larger tilts)"),
    }
}

/// Parameter pairs of the `p × p` covariance `cov` (row-major, θ layout) with |correlation|
/// above `threshold`, each with advice from the stations' truths. Correlations are
/// invariant under per-axis scaling of `cov`, so the unscaled `(AᵀA)⁻¹` gives the same pairs.
pub(crate) fn correlated_pairs(
    cov: &[f64],
    p: usize,
    threshold: f64,
    stations: &[Station],
    orientation: bool,
) -> Vec<CorrelatedPair> {
    let mut correlated = Vec::new();
    for i in 0..p {
        for j in (i + 1)..p {
            let d = libm::sqrt(cov[i * p + i] * cov[j * p + j]);
            if d.is_nan() || d <= 0.0 {
                continue;
            }
            let rho = cov[i * p + j] / d;
            if rho.abs() > threshold {
                let (a, b) = match (Param::from_index(i), Param::from_index(j)) {
                    (Some(a), Some(b)) => (a, b),
                    _ => continue,
                };
                correlated.push(CorrelatedPair {
                    a: format!("{a}"),
                    b: format!("{b}"),
                    correlation: rho,
                    advice: advice(a, b, stations, orientation),
                });
            }
        }
    }
    correlated
}

/// Sensor axis (row of `M`) a parameter belongs to.
fn param_row(i: usize) -> usize {
    match Param::from_index(i) {
        Some(Param::Bias(k)) | Some(Param::BiasPerC(k)) => k as usize,
        Some(Param::M(k, _)) | Some(Param::MPerC(k, _)) => k as usize,
        None => 0,
    }
}

/// Per-axis residual sums of squares and degrees of freedom. With equal weights the
/// design is block diagonal (each sensor axis is its own regression on the truths), so each
/// axis gets its own noise estimate `s_k² = RSS_k / dof_k`.
fn axis_rss(stations: &[Station], raw: &RawFit) -> ([f64; 3], usize) {
    let mut rss = [0.0; 3];
    for (r, e) in raw.white_resid.iter().enumerate() {
        rss[r % 3] += e * e;
    }
    (rss, stations.len().saturating_sub(raw.n_params / 3))
}

/// The normal level for testing all `components` residuals at once: the two-sided tail
/// probability of `z_single` σ (0.27 % for 3σ) is shared among the components (Bonferroni),
/// so a clean fit raises a false alarm in about that fraction of solves whatever the number
/// of stations. Solved by bisection on `erfc`.
pub(crate) fn familywise_z(z_single: f64, components: usize) -> f64 {
    let p = libm::erfc(z_single / core::f64::consts::SQRT_2) / components.max(1) as f64;
    let (mut lo, mut hi) = (0.0f64, 40.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if libm::erfc(mid / core::f64::consts::SQRT_2) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Two-sided Student-t quantile with the same tail probability as `z` standard deviations
/// of a normal (Cornish–Fisher expansion; within a few % for ν ≥ 3).
pub(crate) fn t_threshold(z: f64, nu: f64) -> f64 {
    let z3 = z * z * z;
    let z5 = z3 * z * z;
    let z7 = z5 * z * z;
    z + (z3 + z) / (4.0 * nu)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * nu * nu)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * nu * nu * nu)
}

/// Largest |studentized residual| of each station of `raw` (see the module docs), and the
/// level above which a station counts as an outlier. Weighted fits take the covariances as
/// known (normal reference, level = `threshold`). Equal-weight fits use the externally
/// studentized residual with the leave-one-out noise estimate of the component's axis,
/// which is Student-t with `dof_axis − 1` degrees of freedom: the level is the t quantile
/// of the same tail probability, and no station is tested (level ∞) below 3 of them. The
/// scale is floored at `(1e-10 · RMS of the means)²` so an exact fit reports zeros.
pub(crate) fn studentized(
    stations: &[Station],
    raw: &RawFit,
    weighted: bool,
    threshold: f64,
) -> (Vec<f64>, f64) {
    let rows = 3 * stations.len();
    let (rss, dof_axis) = axis_rss(stations, raw);
    let mean_ss: f64 = stations
        .iter()
        .flat_map(|s| s.mean)
        .map(|v| v * v)
        .sum::<f64>();
    let floor2 = 1e-20 * mean_ss / rows.max(1) as f64 + 1e-300;
    let z = familywise_z(threshold, rows);
    let level = if weighted {
        z
    } else if dof_axis >= 4 {
        t_threshold(z, (dof_axis - 1) as f64)
    } else {
        f64::INFINITY
    };
    let mut out = Vec::with_capacity(stations.len());
    for si in 0..stations.len() {
        let mut worst: f64 = 0.0;
        for k in 0..3 {
            let r = 3 * si + k;
            let e = raw.white_resid[r];
            let one_minus_h = 1.0 - raw.leverage[r];
            if one_minus_h < 1e-10 {
                continue;
            }
            let scale2 = if weighted {
                1.0
            } else if dof_axis >= 2 {
                ((rss[k] - e * e / one_minus_h) / (dof_axis - 1) as f64).max(floor2)
            } else {
                continue;
            };
            let t = e / libm::sqrt(scale2 * one_minus_h);
            worst = worst.max(t.abs());
        }
        out.push(worst);
    }
    (out, level)
}

pub(crate) fn finish(
    stations: &[Station],
    raw: RawFit,
    ref_temp: f64,
    weighted: bool,
    opts: &SolveOptions,
    (normalized, flags): (Vec<Option<f64>>, Vec<bool>),
    mut warnings: Vec<Warning>,
) -> Solution {
    let p = raw.n_params;
    let rows = 3 * stations.len();
    let dof = rows - p;
    // With orientation refinement the prior's rows count as observations: 5·n rows for
    // p + 2·n parameters leave the same 3·n − p degrees of freedom.
    let chi2: f64 = raw.white_resid.iter().map(|e| e * e).sum::<f64>() + raw.prior_chi2;
    let poor_fit = weighted && dof > 0 && {
        let red = chi2 / dof as f64;
        red > 1.0 + 4.0 * libm::sqrt(2.0 / dof as f64)
    };
    // A poor weighted fit: the errors are scaled by the Birge ratio √(χ²/dof).
    let std_scale = poor_fit.then(|| libm::sqrt(chi2 / dof as f64));
    // Equal weights: scale each axis block by its own reduced chi-square (the blocks are
    // uncorrelated, so cross terms stay zero).
    let (rss, dof_axis) = axis_rss(stations, &raw);
    let s_axis: [f64; 3] = core::array::from_fn(|k| {
        if weighted || dof_axis == 0 {
            std_scale.unwrap_or(1.0)
        } else {
            libm::sqrt(rss[k] / dof_axis as f64)
        }
    });
    let cov: Vec<f64> = (0..p * p)
        .map(|ij| raw.cov[ij] * s_axis[param_row(ij / p)] * s_axis[param_row(ij % p)])
        .collect();

    // Parameters and standard errors.
    let th = &raw.theta;
    let sd = |i: usize| libm::sqrt(cov[i * p + i].max(0.0));
    let mut params = TriadParams::constant([[0.0; 3]; 3], [0.0; 3]);
    params.ref_temp_c = ref_temp;
    let mut std = ParamStd {
        m: [[0.0; 3]; 3],
        b: [0.0; 3],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.0; 3],
    };
    for i in 0..3 {
        params.b[i] = th[i];
        std.b[i] = sd(i);
        for j in 0..3 {
            params.m[i][j] = th[3 + 3 * i + j];
            std.m[i][j] = sd(3 + 3 * i + j);
        }
        if p == N_TEMP {
            params.b_per_c[i] = th[12 + i];
            std.b_per_c[i] = sd(12 + i);
            for j in 0..3 {
                params.m_per_c[i][j] = th[15 + 3 * i + j];
                std.m_per_c[i][j] = sd(15 + 3 * i + j);
            }
        }
    }

    // Per-station residuals; outlier flags from the backward-deletion scan.
    let mut station_res = Vec::with_capacity(stations.len());
    for (si, s) in stations.iter().enumerate() {
        let outlier = flags[si];
        if outlier {
            warnings.push(Warning::Outlier {
                station: s.label.clone(),
                normalized: normalized[si].unwrap_or(f64::INFINITY),
            });
        }
        station_res.push(StationResidual {
            label: s.label.clone(),
            n: s.n,
            truth: s.truth,
            residual: raw.resid[si],
            normalized: normalized[si],
            outlier,
            temp_c: s.temp_c,
        });
    }

    let residual_rms =
        libm::sqrt(raw.resid.iter().flatten().map(|r| r * r).sum::<f64>() / rows as f64);

    if raw.condition_number > opts.condition_warning {
        warnings.push(Warning::IllConditioned {
            condition_number: raw.condition_number,
            limit: opts.condition_warning,
        });
    }
    // Correlated pairs.
    let correlated = correlated_pairs(
        &cov,
        p,
        opts.correlation_threshold,
        stations,
        raw.orientation.is_some(),
    );
    for pair in &correlated {
        warnings.push(Warning::Correlated(pair.clone()));
    }
    if poor_fit {
        warnings.push(Warning::PoorFit {
            reduced_chi2: chi2 / dof as f64,
            dof,
        });
    }
    let mut orientation = raw.orientation;
    if let Some(o) = &mut orientation {
        if !o.converged {
            warnings.push(Warning::OrientationNotConverged {
                iterations: o.iterations,
            });
        }
        let count = o.stations.iter().filter(|s| !s.identifiable).count();
        if count > 0 {
            warnings.push(Warning::OrientationNotIdentifiable {
                count,
                of: o.stations.len(),
                stations: crate::orient::unidentified_labels(o, stations, 8),
            });
        }
        // Every reported standard error carries the same scale.
        if let Some(k) = std_scale {
            for so in &mut o.stations {
                so.std_deg *= k;
            }
        }
    }

    Solution {
        params,
        std,
        temperature_fitted: p == N_TEMP,
        covariance: cov,
        n_params: p,
        weighted,
        condition_number: raw.condition_number,
        chi2,
        dof,
        residual_rms,
        noise_estimate: (!weighted).then_some(s_axis),
        stations: station_res,
        correlated,
        warnings,
        orientation,
        std_scale,
        dof_per_axis: (!weighted).then_some(dof_axis),
    }
}

#[cfg(test)]
mod tests {
    use super::{familywise_z, t_threshold};

    #[test]
    fn familywise_level_grows_with_the_number_of_components() {
        assert!((familywise_z(3.0, 1) - 3.0).abs() < 1e-9);
        let z27 = familywise_z(3.0, 27);
        assert!((3.85..3.95).contains(&z27), "{z27}");
        let z300 = familywise_z(3.0, 300);
        assert!((4.35..4.5).contains(&z300), "{z300}");
    }

    #[test]
    fn t_threshold_tends_to_normal_and_is_monotone() {
        assert!((t_threshold(3.0, 1e9) - 3.0).abs() < 1e-6);
        let t20 = t_threshold(3.0, 20.0);
        assert!((3.35..3.5).contains(&t20), "{t20}");
        let t4 = t_threshold(3.0, 4.0);
        assert!((6.0..7.2).contains(&t4), "{t4}");
        let mut prev = f64::INFINITY;
        for nu in 3..60 {
            let t = t_threshold(3.0, nu as f64);
            assert!(t < prev);
            prev = t;
        }
    }
}
