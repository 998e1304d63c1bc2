//! Weighted least squares for one triad (seed paper (6)–(11)).
//!
//! Each station `i` contributes three rows `Π_i θ = mean_i` (paper (8)); `R_i` is the
//! covariance of the station mean (sample covariance / n). Rows are whitened with the
//! Cholesky factor of `R_i`, columns are scaled to unit norm, and the scaled design is
//! solved by SVD: this gives the estimate of (11), the parameter covariance
//! `(ΠᵀR⁻¹Π)⁻¹`, the condition number and rank detection in one decomposition. With means
//! only (no covariances) the stations are weighted equally and the covariance is scaled by
//! the reduced chi-square. Designs that cannot determine the parameters are refused with a
//! [`SolveError`], never answered with NaN.

use alloc::format;
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;

use nalgebra::{DMatrix, DVector, Vector3};

use crate::diagnostics::{self, CorrelatedPair, StationResidual, Warning};
use crate::linalg::{cholesky3, forward_sub, Mat3, Vec3, SVD_MAX_ITER};
use crate::model::TriadParams;
use crate::orient::{self, Orientation};
use crate::params::{Param, N_CONST, N_TEMP};
use crate::station::Station;

/// Scaled-design condition number above which the parameters count as undetermined.
pub const MAX_DESIGN_CONDITION: f64 = 1e10;

/// Why a set of stations cannot be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// Fewer stations than the affine model needs.
    #[error("{got} station(s) given; at least {need} with non-coplanar truths are needed")]
    TooFewStations {
        /// Stations given.
        got: usize,
        /// Stations needed.
        need: usize,
    },
    /// A truth, mean, covariance or temperature is NaN or infinite.
    #[error("station '{station}': non-finite {what}")]
    NonFinite {
        /// Station label.
        station: String,
        /// Which field.
        what: &'static str,
    },
    /// A station's covariance is not positive definite, so it cannot weight the fit.
    #[error(
        "station '{station}': sample covariance is singular (constant or perfectly correlated \
         axes); cannot weight by it (use equal weighting)"
    )]
    SingularWeights {
        /// Station label.
        station: String,
    },
    /// The truths do not span 3-D after removing their mean (need 4 non-coplanar points).
    #[error(
        "truth vectors span only {rank} dimension(s) after removing their mean: the \
         12-parameter model needs at least 4 non-coplanar truth points"
    )]
    InsufficientDirections {
        /// Affine rank of the truths (0, 1 or 2).
        rank: usize,
    },
    /// The design matrix is (numerically) rank deficient.
    #[error(
        "design is rank deficient (condition number {condition_number:.3e}): undetermined \
         combination {combination}"
    )]
    RankDeficient {
        /// Condition number of the column-scaled whitened design.
        condition_number: f64,
        /// The least determined parameter combination, e.g. "+0.71 b_z -0.71 M_zz".
        combination: String,
    },
    /// Means only and exactly as many equations as parameters: no uncertainty estimate.
    #[error(
        "exact fit with zero degrees of freedom and no station covariances: uncertainty \
         cannot be estimated; add a station or give samples"
    )]
    NoDegreesOfFreedom,
    /// The SVD did not converge (should not happen for finite input).
    #[error("numerical failure in the SVD")]
    NumericalFailure,
    /// A solver option or an input it needs is out of range (the message says which).
    #[error("{what}")]
    InvalidOption {
        /// What is wrong.
        what: String,
    },
}

/// How stations are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Weighting {
    /// Weight by each station's covariance when every station has one, else equally.
    Auto,
    /// Weight all stations equally; scale the covariance by the reduced chi-square.
    Equal,
}

/// Whether to fit temperature terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TemperatureModel {
    /// Fit `Mt`, `bt` when every station has a temperature and they span enough.
    Auto,
    /// Constant parameters only.
    Constant,
}

/// Solver settings. `Default` gives the documented thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// Station weighting.
    pub weighting: Weighting,
    /// Temperature model.
    pub temperature: TemperatureModel,
    /// Minimum temperature span (°C) to fit temperature terms (default 10).
    pub min_temp_span_c: f64,
    /// Reference temperature `T0`; default: mean of the station temperatures.
    pub ref_temp_c: Option<f64>,
    /// |correlation| above which a parameter pair is reported (default 0.95).
    pub correlation_threshold: f64,
    /// Outlier level in σ for one residual component (default 3); the level applied is the
    /// family-wise one: the same tail probability shared among all 3·stations components.
    pub outlier_threshold: f64,
    /// Design condition number above which a warning is issued (default 100).
    pub condition_warning: f64,
    /// Accelerometer stations: estimate a small orientation error per station with this
    /// prior σ in degrees (0 < σ ≤ 10), jointly with `M` and `b` ([`crate::orient`]).
    /// Needs station covariances (a weighted fit); otherwise a warning says it was not
    /// done. `None` (the default): truths are taken as exact.
    pub orientation_prior_deg: Option<f64>,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            weighting: Weighting::Auto,
            temperature: TemperatureModel::Auto,
            min_temp_span_c: 10.0,
            ref_temp_c: None,
            correlation_threshold: 0.95,
            outlier_threshold: 3.0,
            condition_warning: 100.0,
            orientation_prior_deg: None,
        }
    }
}

/// Standard errors, laid out like [`TriadParams`]. Temperature entries are zero when the
/// temperature model was not fitted.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParamStd {
    /// σ of `M0`.
    pub m: Mat3,
    /// σ of `b0`.
    pub b: Vec3,
    /// σ of `Mt`.
    pub m_per_c: Mat3,
    /// σ of `bt`.
    pub b_per_c: Vec3,
}

/// The result of a solve: estimate, uncertainty and diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Estimated parameters.
    pub params: TriadParams,
    /// Their standard errors.
    pub std: ParamStd,
    /// Whether `m_per_c`/`b_per_c` were estimated (24 parameters) or fixed at zero (12).
    pub temperature_fitted: bool,
    /// Parameter covariance, `n_params × n_params`, row-major, θ layout of [`crate::params`].
    pub covariance: Vec<f64>,
    /// 12 or 24.
    pub n_params: usize,
    /// True if stations were weighted by their covariances, false for equal weights.
    pub weighted: bool,
    /// 2-norm condition number of the whitened design with unit-norm columns.
    pub condition_number: f64,
    /// Sum of squared whitened residuals (equal weights: plain squared residuals).
    pub chi2: f64,
    /// Degrees of freedom `3·stations − n_params`.
    pub dof: usize,
    /// RMS over all components of the station-mean residuals, in measurement units.
    pub residual_rms: f64,
    /// Equal weights: the per-axis noise estimate `s_k = √(RSS_k/dof_k)` that scales the
    /// standard errors (measurement units). `None` for weighted fits.
    pub noise_estimate: Option<Vec3>,
    /// Per-station residuals.
    pub stations: Vec<StationResidual>,
    /// Parameter pairs with |correlation| above the threshold.
    pub correlated: Vec<CorrelatedPair>,
    /// Everything the user should know about this fit.
    pub warnings: Vec<Warning>,
    /// The estimated orientation errors when the refinement ran.
    pub orientation: Option<Orientation>,
    /// Weighted fit with a poor fit (see [`Warning::PoorFit`]): the factor `√(χ²/dof)` the
    /// standard errors and the covariance were scaled by. `None`: not scaled.
    pub std_scale: Option<f64>,
    /// Equal weights: the degrees of freedom of each axis' regression (`stations − 4`, − 8
    /// with temperature), the Student-t degrees of freedom of its standard errors.
    pub dof_per_axis: Option<usize>,
}

impl Solution {
    /// Correlation of parameters `a` and `b` (0 if either is not estimated).
    pub fn correlation(&self, a: Param, b: Param) -> f64 {
        let (i, j) = (a.index(), b.index());
        if i >= self.n_params || j >= self.n_params {
            return 0.0;
        }
        let p = self.n_params;
        let d = libm::sqrt(self.covariance[i * p + i] * self.covariance[j * p + j]);
        if d > 0.0 {
            self.covariance[i * p + j] / d
        } else {
            0.0
        }
    }

    /// Reduced chi-square `chi2 / dof` (0 when dof = 0).
    pub fn reduced_chi2(&self) -> f64 {
        if self.dof == 0 {
            0.0
        } else {
            self.chi2 / self.dof as f64
        }
    }
}

/// Solve one triad from `stations`.
pub fn solve(stations: &[Station], opts: &SolveOptions) -> Result<Solution, SolveError> {
    check_inputs(stations)?;
    let mut warnings = Vec::new();

    // Weighting.
    let all_cov = stations.iter().all(|s| s.cov.is_some());
    let any_cov = stations.iter().any(|s| s.cov.is_some());
    let weighted = opts.weighting == Weighting::Auto && all_cov;
    if !weighted {
        warnings.push(Warning::EqualWeights {
            reason: if opts.weighting == Weighting::Equal {
                "equal weighting requested"
            } else if any_cov {
                "some stations have too few samples for a covariance"
            } else {
                "stations have means only"
            },
        });
    }
    let whiten = if weighted {
        let mut w = Vec::with_capacity(stations.len());
        for s in stations {
            let c = s.mean_cov().ok_or(SolveError::SingularWeights {
                station: s.label.clone(),
            })?;
            let l = cholesky3(&c, 1e-12).ok_or_else(|| SolveError::SingularWeights {
                station: s.label.clone(),
            })?;
            w.push(Some(l));
        }
        w
    } else {
        vec![None; stations.len()]
    };

    let prior = match opts.orientation_prior_deg {
        Some(deg) => {
            let deg = orient::check_prior(deg)?;
            if weighted {
                Some(deg)
            } else {
                warnings.push(Warning::OrientationNeedsWeights);
                None
            }
        }
        None => None,
    };

    let (ref_temp, try_temp) = temperature_choice(stations, opts, &mut warnings);
    let mut raw = fit_model(
        stations,
        &whiten,
        ref_temp,
        try_temp,
        weighted,
        &mut warnings,
    )?;
    let t = (raw.n_params == N_TEMP).then_some(ref_temp);
    if let Some(deg) = prior {
        raw = orient::refine(stations, &whiten, t, &raw, deg)?;
    }
    // The outlier scan refits subsets with the same model (refined when asked).
    let refit = |st: &[Station], w: &[Option<nalgebra::Matrix3<f64>>]| {
        let lin = fit(st, w, t, weighted)?;
        match prior {
            Some(deg) => orient::refine(st, w, t, &lin, deg),
            None => Ok(lin),
        }
    };
    let scan = crate::outliers::scan(
        stations,
        &whiten,
        weighted,
        opts.outlier_threshold,
        &raw,
        &refit,
    );
    Ok(diagnostics::finish(
        stations, raw, ref_temp, weighted, opts, scan, warnings,
    ))
}

/// The temperature model decision shared by [`solve`] and [`crate::design::analyse`]: the
/// reference temperature and whether to try the 24-parameter model (every station has a
/// temperature and they span at least `min_temp_span_c`); explains a refusal in `warnings`.
pub(crate) fn temperature_choice(
    stations: &[Station],
    opts: &SolveOptions,
    warnings: &mut Vec<Warning>,
) -> (f64, bool) {
    let temps: Option<Vec<f64>> = stations.iter().map(|s| s.temp_c).collect();
    let any_temp = stations.iter().any(|s| s.temp_c.is_some());
    let ref_temp = match (&opts.ref_temp_c, &temps) {
        (Some(t), _) => *t,
        (None, Some(t)) => t.iter().sum::<f64>() / t.len() as f64,
        (None, None) => TriadParams::IDENTITY.ref_temp_c,
    };
    let mut try_temp = false;
    if opts.temperature == TemperatureModel::Auto {
        match &temps {
            Some(t) => {
                let lo = t.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = t.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                if hi - lo >= opts.min_temp_span_c {
                    try_temp = true;
                } else {
                    warnings.push(Warning::TemperatureSpanTooSmall {
                        span_c: hi - lo,
                        min_c: opts.min_temp_span_c,
                    });
                }
            }
            None if any_temp => warnings.push(Warning::TemperatureIncomplete),
            None => {}
        }
    }
    (ref_temp, try_temp)
}

/// Fit the 24-parameter model when `try_temp` and it is identifiable (else say why in
/// `warnings`), otherwise the 12-parameter one. Shared by [`solve`] and
/// [`crate::design::analyse`].
pub(crate) fn fit_model(
    stations: &[Station],
    whiten: &[Option<nalgebra::Matrix3<f64>>],
    ref_temp: f64,
    try_temp: bool,
    weighted: bool,
    warnings: &mut Vec<Warning>,
) -> Result<RawFit, SolveError> {
    let temp_fit = if try_temp {
        match fit(stations, whiten, Some(ref_temp), weighted) {
            Ok(f) => Some(f),
            Err(SolveError::RankDeficient { combination, .. }) => {
                warnings.push(Warning::TemperatureNotIdentifiable { combination });
                None
            }
            Err(SolveError::NoDegreesOfFreedom) => {
                warnings.push(Warning::TemperatureNotIdentifiable {
                    combination: String::from("(no degrees of freedom left for 24 parameters)"),
                });
                None
            }
            Err(e) => return Err(e),
        }
    } else {
        None
    };
    match temp_fit {
        Some(f) => Ok(f),
        None => fit(stations, whiten, None, weighted),
    }
}

pub(crate) fn check_inputs(stations: &[Station]) -> Result<(), SolveError> {
    if stations.len() < 4 {
        return Err(SolveError::TooFewStations {
            got: stations.len(),
            need: 4,
        });
    }
    for s in stations {
        let bad = |what| SolveError::NonFinite {
            station: s.label.clone(),
            what,
        };
        if !s.truth.iter().all(|v| v.is_finite()) {
            return Err(bad("truth"));
        }
        if !s.mean.iter().all(|v| v.is_finite()) {
            return Err(bad("measurement"));
        }
        if let Some(c) = &s.cov {
            if !c.iter().flatten().all(|v| v.is_finite()) {
                return Err(bad("covariance"));
            }
        }
        if let Some(t) = s.temp_c {
            if !t.is_finite() {
                return Err(bad("temperature"));
            }
        }
    }
    // Affine span of the truths.
    let n = stations.len() as f64;
    let mut c = [0.0; 3];
    for s in stations {
        for k in 0..3 {
            c[k] += s.truth[k] / n;
        }
    }
    let centred = DMatrix::from_fn(stations.len(), 3, |r, k| stations[r].truth[k] - c[k]);
    let sv = centred
        .try_svd(false, false, f64::EPSILON, SVD_MAX_ITER)
        .ok_or(SolveError::NumericalFailure)?
        .singular_values;
    let smax = sv.iter().cloned().fold(0.0, f64::max);
    let rank = sv.iter().filter(|&&v| v > 1e-12 * smax && v > 0.0).count();
    if rank < 3 {
        return Err(SolveError::InsufficientDirections { rank });
    }
    Ok(())
}

/// Output of the linear algebra, before diagnostics.
pub(crate) struct RawFit {
    pub theta: Vec<f64>,
    /// Unscaled covariance `(AᵀA)⁻¹` of θ (not yet multiplied by s²).
    pub cov: Vec<f64>,
    pub n_params: usize,
    pub condition_number: f64,
    /// Whitened residuals, 3 per station.
    pub white_resid: Vec<f64>,
    /// Leverages (diagonal of the hat matrix), 3 per station.
    pub leverage: Vec<f64>,
    /// Unwhitened residuals per station.
    pub resid: Vec<Vec3>,
    /// The orientation prior's share of the objective, `Σ (α² + β²)/σ²` (0 without it).
    pub prior_chi2: f64,
    /// The orientation errors (refined fits only).
    pub orientation: Option<Orientation>,
}

/// The unwhitened 3×p block `Π_i` of one station (paper (8), row-major θ): the rows of
/// `measured_k = b_k + M_k·truth (+ dt·(bt_k + Mt_k·truth))`, for `p` = 12 or 24.
pub(crate) fn design_block(truth: &Vec3, dt: f64, p: usize) -> [[f64; N_TEMP]; 3] {
    let mut block = [[0.0f64; N_TEMP]; 3];
    for k in 0..3 {
        block[k][k] = 1.0;
        for j in 0..3 {
            block[k][3 + 3 * k + j] = truth[j];
        }
        if p == N_TEMP {
            block[k][12 + k] = dt;
            for j in 0..3 {
                block[k][15 + 3 * k + j] = dt * truth[j];
            }
        }
    }
    block
}

/// Each station's `T − T0` for the temperature model (`ref_temp`), or 0 without it.
pub(crate) fn temp_offsets(stations: &[Station], ref_temp: Option<f64>) -> Vec<f64> {
    stations
        .iter()
        .map(|s| match ref_temp {
            Some(t0) => s.temp_c.unwrap_or(t0) - t0,
            None => 0.0,
        })
        .collect()
}

pub(crate) fn fit(
    stations: &[Station],
    whiten: &[Option<nalgebra::Matrix3<f64>>],
    ref_temp: Option<f64>,
    weighted: bool,
) -> Result<RawFit, SolveError> {
    let p = if ref_temp.is_some() { N_TEMP } else { N_CONST };
    let rows = 3 * stations.len();
    if rows < p {
        return Err(SolveError::RankDeficient {
            condition_number: f64::INFINITY,
            combination: format!("({} equations for {} parameters)", rows, p),
        });
    }
    if !weighted && rows == p {
        return Err(SolveError::NoDegreesOfFreedom);
    }
    let dt = temp_offsets(stations, ref_temp);
    let mut a = DMatrix::<f64>::zeros(rows, p);
    let mut y = DVector::<f64>::zeros(rows);
    for (si, s) in stations.iter().enumerate() {
        // Unwhitened 3×p block Π_i (paper (8), row-major θ) and observation.
        let mut block = design_block(&s.truth, dt[si], p);
        let obs = Vector3::new(s.mean[0], s.mean[1], s.mean[2]);
        let wy = match &whiten[si] {
            Some(l) => {
                for c in 0..p {
                    let col = Vector3::new(block[0][c], block[1][c], block[2][c]);
                    let w = forward_sub(l, &col);
                    for k in 0..3 {
                        block[k][c] = w[k];
                    }
                }
                forward_sub(l, &obs)
            }
            None => obs,
        };
        for k in 0..3 {
            for c in 0..p {
                a[(3 * si + k, c)] = block[k][c];
            }
            y[3 * si + k] = wy[k];
        }
    }
    if !a.iter().all(|v| v.is_finite()) || !y.iter().all(|v| v.is_finite()) {
        return Err(SolveError::NumericalFailure);
    }
    // Column scaling.
    let mut scale = vec![0.0; p];
    for c in 0..p {
        let nrm = a.column(c).norm();
        if nrm == 0.0 {
            return Err(SolveError::RankDeficient {
                condition_number: f64::INFINITY,
                combination: format!(
                    "{} (never excited)",
                    Param::from_index(c).unwrap_or(Param::Bias(0))
                ),
            });
        }
        scale[c] = 1.0 / nrm;
    }
    for c in 0..p {
        let s = scale[c];
        a.column_mut(c).scale_mut(s);
    }
    let svd = a
        .clone()
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITER)
        .ok_or(SolveError::NumericalFailure)?;
    let u = svd.u.as_ref().ok_or(SolveError::NumericalFailure)?;
    let v_t = svd.v_t.as_ref().ok_or(SolveError::NumericalFailure)?;
    let sv = &svd.singular_values;
    let (mut imax, mut imin) = (0, 0);
    for k in 0..sv.len() {
        if sv[k] > sv[imax] {
            imax = k;
        }
        if sv[k] < sv[imin] {
            imin = k;
        }
    }
    let cond = if sv[imin] > 0.0 {
        sv[imax] / sv[imin]
    } else {
        f64::INFINITY
    };
    if cond.is_nan() || cond > MAX_DESIGN_CONDITION {
        // Least determined direction, back in parameter units, normalised.
        let mut comb: Vec<(usize, f64)> = (0..p).map(|c| (c, v_t[(imin, c)] * scale[c])).collect();
        let nrm = libm::sqrt(comb.iter().map(|(_, x)| x * x).sum::<f64>());
        let mut text = String::new();
        comb.sort_by(|x, y| {
            y.1.abs()
                .partial_cmp(&x.1.abs())
                .unwrap_or(core::cmp::Ordering::Equal)
        });
        for (c, x) in comb
            .iter()
            .filter(|(_, x)| nrm > 0.0 && x.abs() / nrm > 0.2)
        {
            let name = Param::from_index(*c).unwrap_or(Param::Bias(0));
            text.push_str(&format!("{:+.2} {} ", x / nrm, name));
        }
        return Err(SolveError::RankDeficient {
            condition_number: cond,
            combination: String::from(text.trim_end()),
        });
    }
    // θ_s = V Σ⁻¹ Uᵀ y ; θ = D θ_s ; Cov = D V Σ⁻² Vᵀ D.
    let uty = u.transpose() * &y;
    let k = sv.len();
    let mut theta = vec![0.0; p];
    for c in 0..p {
        let mut acc = 0.0;
        for r in 0..k {
            acc += v_t[(r, c)] * uty[r] / sv[r];
        }
        theta[c] = acc * scale[c];
    }
    let mut cov = vec![0.0; p * p];
    for i in 0..p {
        for j in 0..p {
            let mut acc = 0.0;
            for r in 0..k {
                acc += v_t[(r, i)] * v_t[(r, j)] / (sv[r] * sv[r]);
            }
            cov[i * p + j] = acc * scale[i] * scale[j];
        }
    }
    // Residuals (whitened, from the scaled system) and leverages.
    let theta_s = DVector::from_fn(p, |c, _| theta[c] / scale[c]);
    let white = &y - &a * theta_s;
    let leverage: Vec<f64> = (0..rows).map(|r| u.row(r).norm_squared()).collect();
    let resid: Vec<Vec3> = stations
        .iter()
        .enumerate()
        .map(|(si, s)| {
            let mut r = [0.0; 3];
            for k in 0..3 {
                let mut pred = theta[k];
                for j in 0..3 {
                    pred += theta[3 + 3 * k + j] * s.truth[j];
                }
                if p == N_TEMP {
                    pred += dt[si] * theta[12 + k];
                    for j in 0..3 {
                        pred += dt[si] * theta[15 + 3 * k + j] * s.truth[j];
                    }
                }
                r[k] = s.mean[k] - pred;
            }
            r
        })
        .collect();
    Ok(RawFit {
        theta,
        cov,
        n_params: p,
        condition_number: cond,
        white_resid: white.iter().cloned().collect(),
        leverage,
        resid,
        prior_chi2: 0.0,
        orientation: None,
    })
}
