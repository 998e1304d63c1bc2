//! Fixture-free calibration (issue 12 item 4): a raw time series of a sensor stood still in
//! unknown orientations, with rotations between them, calibrates the accelerometer by the
//! gravity magnitude and the gyroscope by the gravity direction across each rotation
//! (the method of imu_tk: Tedaldi, Pretto and Menegatti, ICRA 2014).
//!
//! **Static intervals** come from [`crate::static_detect`].
//!
//! **Accelerometer.** Model `measured = M·true + b` with `|true| = g` in every static
//! interval. The gravity magnitude cannot see a rotation of the true frame (`M·Qᵀ` fits as
//! well as `M`), so the frame is fixed by convention: **`M` is lower triangular with a
//! positive diagonal** — the calibrated frame's x axis is the accelerometer's x sensing axis
//! and its y axis lies in the plane of the x and y sensing axes (the convention of imu_tk and
//! the literature; any `M` is `L·Q`, `L` of this form). Nine parameters `[b_x b_y b_z M_xx
//! M_yx M_yy M_zx M_zy M_zz]` are fitted by Levenberg–Marquardt ([`crate::lm`]) on the
//! residuals `(g − |M⁻¹(a_i − b)|)/σ_i`, `a_i` the interval mean, `σ_i` its noise
//! propagated to the magnitude (`σ_i² = wᵀ (S_i/n_i) w`, `w = M⁻ᵀ ĉ_i`, `S_i` the sample
//! covariance), from `M = s·I` (`s` the mean `|a_i|/g`), `b = 0`; the weights are re-taken
//! at the optimum and the fit run again. The covariance is `(JᵀJ)⁻¹`, honest when the noise
//! is white: reduced χ² far above 1 (the solver's rule, `> 1 + 4√(2/dof)`) scales the
//! errors by its square root with a warning.
//!
//! **Gyroscope.** Model `measured = M_g·ω + b_g` (deg/s), `ω` in the accelerometer's frame
//! above. `b_g` is the mean of the gyro over all static samples (its σ from their scatter);
//! `M_g` (nine entries, general) is fitted so that the gravity direction `û_i` of one static
//! interval, carried through the rotation integrated from the corrected rate
//! `M_g⁻¹(measured − b_g)` (quaternion steps on the mean rate of consecutive samples), is the
//! direction `û_{i+1}` measured in the next: residual `(û_{i+1} − Rᵀ û_i)/σ_p`, three rows a
//! pair, Levenberg–Marquardt on a forward-difference Jacobian. `σ_p` combines the two
//! directions' noise, the angle random walk of the integration and the bias uncertainty
//! over the rotation's duration. The Earth's rate is not modelled (≤ 0.004°/s).
//!
//! **Warnings** where the poses do not determine the parameters: fewer intervals than
//! recommended, the scaled Jacobian's condition number above the warning level (with the
//! least determined combination: poses in a cone, rotations about one axis), strongly
//! correlated parameter pairs, a poor fit, no convergence, rotations skipped at a time gap.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec;
use alloc::vec::Vec;
use core::f64::consts::PI;
use core::fmt;

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

use crate::diagnostics::familywise_z;
use crate::linalg::{inv3, mat_vec3, Mat3, Vec3};
use crate::lm::{self, Decomposed, Linearised};
use crate::model::TriadParams;
use crate::params::Param;
use crate::report::{ReportCorrelation, ReportStation, SolveReport};
use crate::solve::{ParamStd, SolveError, MAX_DESIGN_CONDITION};
use crate::static_detect::{self, DetectError, DetectOptions, Detection, StaticInterval};
use crate::truth::STANDARD_GRAVITY;
use borelink_proto::Triad;

/// Iteration cap of each Levenberg–Marquardt run.
pub const MAX_ITERATIONS: usize = 100;
/// Static intervals needed for the accelerometer (nine parameters and one degree of freedom).
pub const MIN_INTERVALS: usize = 10;
/// Fewer static intervals than this get a warning.
pub const RECOMMENDED_INTERVALS: usize = 12;
/// Rotations needed for the gyroscope (two informative rows each, nine parameters).
pub const MIN_ROTATIONS: usize = 5;
/// A rotation between intervals smaller than this (degrees) does not count towards
/// [`MIN_ROTATIONS`] (it is still fitted).
pub const MIN_ROTATION_DEG: f64 = 10.0;

/// Settings of a fixture-free solve. `Default` gives the documented values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixtureFreeOptions {
    /// Static-interval detection.
    pub detect: DetectOptions,
    /// The gravity magnitude the corrected accelerometer must read, m/s² (default
    /// 9.80665).
    pub gravity: f64,
    /// Scaled-Jacobian condition number above which a warning is issued (default 1000).
    pub condition_warning: f64,
    /// |correlation| above which a parameter pair is reported (default 0.95).
    pub correlation_threshold: f64,
}

impl Default for FixtureFreeOptions {
    fn default() -> Self {
        FixtureFreeOptions {
            detect: DetectOptions::default(),
            gravity: STANDARD_GRAVITY,
            condition_warning: 1000.0,
            correlation_threshold: 0.95,
        }
    }
}

/// A raw record: times (s), accelerometer (m/s² nominal) and optionally gyroscope (deg/s
/// nominal) samples.
#[derive(Debug, Clone, Copy)]
pub struct Record<'a> {
    /// Sample times, seconds, strictly increasing.
    pub t: &'a [f64],
    /// Accelerometer samples.
    pub accel: &'a [Vec3],
    /// Gyroscope samples, if recorded.
    pub gyro: Option<&'a [Vec3]>,
}

/// Why a record cannot be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FixtureFreeError {
    /// The detection refused the record or its options.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// An option is out of range.
    #[error("{what}")]
    InvalidOption {
        /// What is wrong.
        what: String,
    },
    /// The gyroscope samples are not one per time, or not finite.
    #[error("gyroscope: {what}")]
    BadGyro {
        /// What is wrong.
        what: String,
    },
    /// Too few static intervals for the accelerometer.
    #[error(
        "{found} static interval(s) found; the fixture-free accelerometer needs at least \
         {need} (12 or more recommended) in different orientations"
    )]
    TooFewIntervals {
        /// Intervals found.
        found: usize,
        /// Intervals needed.
        need: usize,
    },
    /// The fit failed (rank deficiency, numerical failure).
    #[error("{triad}: {source}")]
    Solve {
        /// Which triad.
        triad: Triad,
        /// The failure.
        source: SolveError,
    },
}

/// Something the user should know about a fixture-free fit.
#[derive(Debug, Clone, PartialEq)]
pub enum FixtureFreeWarning {
    /// Fewer intervals than recommended.
    FewIntervals {
        /// Found.
        found: usize,
        /// Recommended.
        recommended: usize,
    },
    /// The poses (or rotations) hardly determine a parameter combination.
    IllConditioned {
        /// Which triad.
        triad: Triad,
        /// Condition number of the scaled Jacobian.
        condition_number: f64,
        /// The warning level.
        limit: f64,
        /// The least determined combination, e.g. "+0.71 b_z -0.71 M_zz".
        combination: String,
    },
    /// Two parameters are not separated by these poses.
    Correlated {
        /// Which triad.
        triad: Triad,
        /// First parameter.
        a: String,
        /// Second parameter.
        b: String,
        /// Their correlation.
        correlation: f64,
    },
    /// Reduced χ² far above 1: the errors were scaled by its square root.
    PoorFit {
        /// Which triad.
        triad: Triad,
        /// χ²/dof.
        reduced_chi2: f64,
        /// Degrees of freedom.
        dof: usize,
    },
    /// The iteration stopped at its cap.
    NotConverged {
        /// Which triad.
        triad: Triad,
        /// Iterations taken.
        iterations: usize,
    },
    /// The gyroscope was not solved.
    GyroNotSolved {
        /// Why.
        reason: String,
    },
    /// A rotation crosses a time gap and was left out.
    RotationAcrossGap {
        /// Interval before.
        from: usize,
        /// Interval after.
        to: usize,
    },
}

impl fmt::Display for FixtureFreeWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FixtureFreeWarning::FewIntervals { found, recommended } => write!(
                f,
                "only {found} static intervals: {recommended} or more in different \
                 orientations are recommended"
            ),
            FixtureFreeWarning::IllConditioned {
                triad,
                condition_number,
                limit,
                combination,
            } => write!(
                f,
                "{triad}: the poses do not determine the parameters well (condition number \
                 {condition_number:.0} > {limit:.0}); least determined: {combination}; stand \
                 the string at more varied angles"
            ),
            FixtureFreeWarning::Correlated {
                triad,
                a,
                b,
                correlation,
            } => write!(
                f,
                "{triad}: {a} and {b} are not separated by these poses (correlation \
                 {correlation:+.3})"
            ),
            FixtureFreeWarning::PoorFit {
                triad,
                reduced_chi2,
                dof,
            } => write!(
                f,
                "{triad}: poor fit (chi-square/dof {reduced_chi2:.2} with {dof} dof): the \
                 standard errors are scaled by its square root"
            ),
            FixtureFreeWarning::NotConverged { triad, iterations } => write!(
                f,
                "{triad}: the fit did not converge in {iterations} iterations (best point \
                 reported)"
            ),
            FixtureFreeWarning::GyroNotSolved { reason } => {
                write!(f, "gyro: not solved: {reason}")
            }
            FixtureFreeWarning::RotationAcrossGap { from, to } => write!(
                f,
                "gyro: the rotation between intervals s{from} and s{to} crosses a time gap and \
                 was left out"
            ),
        }
    }
}

/// One static interval with its statistics and accelerometer residual.
#[derive(Debug, Clone, PartialEq)]
pub struct IntervalFit {
    /// Where it is.
    pub interval: StaticInterval,
    /// Mean of the accelerometer.
    pub accel_mean: Vec3,
    /// Mean of the gyroscope (when recorded).
    pub gyro_mean: Option<Vec3>,
    /// `|M⁻¹(mean − b)| − g`, m/s².
    pub residual: f64,
    /// σ of the corrected magnitude from the mean's noise, m/s².
    pub sigma: f64,
    /// The residual studentized by its σ and leverage.
    pub normalized: f64,
    /// Flagged as an outlier (family-wise 3σ level).
    pub outlier: bool,
}

/// One rotation between consecutive static intervals.
#[derive(Debug, Clone, PartialEq)]
pub struct RotationFit {
    /// Index of the interval before.
    pub from: usize,
    /// Index of the interval after.
    pub to: usize,
    /// Gyro samples integrated.
    pub samples: usize,
    /// The integrated rotation (rotation vector, degrees, in the frame of `from`).
    pub rotation_deg: Vec3,
    /// Gravity-direction misfit after the fit (rotation vector `predicted × measured`,
    /// degrees).
    pub misfit_deg: Vec3,
    /// σ of each misfit component, degrees.
    pub sigma_deg: f64,
}

/// A triad's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct TriadFit {
    /// The parameters (constant).
    pub params: TriadParams,
    /// Their standard errors (zero for what the convention fixes).
    pub std: ParamStd,
    /// Names of the fitted parameters, in the covariance's order.
    pub names: Vec<String>,
    /// Covariance of the fitted parameters, row-major.
    pub covariance: Vec<f64>,
    /// χ² of the whitened residuals.
    pub chi2: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// Condition number of the column-scaled Jacobian.
    pub condition_number: f64,
    /// RMS of the residuals (m/s² for the accelerometer, degrees for the gyroscope).
    pub residual_rms: f64,
    /// Levenberg–Marquardt iterations of the last run.
    pub iterations: usize,
    /// The last run converged.
    pub converged: bool,
    /// Poor fit: the factor the errors were scaled by.
    pub std_scale: Option<f64>,
    /// Strongly correlated pairs (a, b, ρ).
    pub correlated: Vec<(String, String, f64)>,
}

/// The result of a fixture-free solve.
#[derive(Debug, Clone, PartialEq)]
pub struct FixtureFree {
    /// The gravity magnitude used, m/s².
    pub gravity: f64,
    /// What the detection found.
    pub detection: Detection,
    /// Per static interval.
    pub intervals: Vec<IntervalFit>,
    /// The accelerometer.
    pub accel: TriadFit,
    /// The gyroscope, when the record has one and enough rotations.
    pub gyro: Option<TriadFit>,
    /// The rotations fitted (empty without a gyroscope fit).
    pub rotations: Vec<RotationFit>,
    /// Everything the user should know.
    pub warnings: Vec<FixtureFreeWarning>,
}

/// Mean and covariance of the mean of `v[start..end]` (≥ 2 samples).
fn mean_cov(v: &[Vec3]) -> (Vec3, Mat3) {
    let n = v.len() as f64;
    let mut m = [0.0; 3];
    for s in v {
        for k in 0..3 {
            m[k] += s[k] / n;
        }
    }
    let mut c = [[0.0; 3]; 3];
    for s in v {
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] += (s[i] - m[i]) * (s[j] - m[j]);
            }
        }
    }
    for row in c.iter_mut() {
        for e in row.iter_mut() {
            *e /= (n - 1.0) * n;
        }
    }
    (m, c)
}

/// The accelerometer's parameter vector → `M` (lower triangular) and `b`.
fn accel_params(x: &[f64]) -> (Mat3, Vec3) {
    let m = [[x[3], 0.0, 0.0], [x[4], x[5], 0.0], [x[6], x[7], x[8]]];
    (m, [x[0], x[1], x[2]])
}

/// Position of `M_jk` (lower triangle) in the accelerometer's parameter vector.
const ACCEL_M_INDEX: [(usize, usize); 6] = [(0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2)];

fn accel_names() -> Vec<String> {
    let mut v: Vec<String> = (0..3u8).map(|k| Param::Bias(k).to_string()).collect();
    for &(j, k) in &ACCEL_M_INDEX {
        v.push(Param::M(j as u8, k as u8).to_string());
    }
    v
}

fn gyro_names() -> Vec<String> {
    let mut v = Vec::new();
    for j in 0..3u8 {
        for k in 0..3u8 {
            v.push(Param::M(j, k).to_string());
        }
    }
    v
}

struct Sys {
    j: DMatrix<f64>,
    r: DVector<f64>,
}

impl Linearised for Sys {
    fn jacobian(&self) -> &DMatrix<f64> {
        &self.j
    }
    fn residual(&self) -> &DVector<f64> {
        &self.r
    }
}

/// Corrected vector `c = M⁻¹(a − b)` and the gradient `w = M⁻ᵀ ĉ` of `|c|` by `a`.
fn corrected(m_inv: &Mat3, a: &Vec3, b: &Vec3) -> (Vec3, f64, Vec3) {
    let c = mat_vec3(m_inv, &[a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
    let norm = libm::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
    let u = [c[0] / norm, c[1] / norm, c[2] / norm];
    let mut w = [0.0; 3];
    for j in 0..3 {
        for i in 0..3 {
            w[j] += m_inv[i][j] * u[i];
        }
    }
    (c, norm, w)
}

fn accel_system(means: &[Vec3], sigma: &[f64], g: f64, x: &[f64]) -> Result<Sys, SolveError> {
    let (m, b) = accel_params(x);
    let m_inv = inv3(&m).ok_or(SolveError::NumericalFailure)?;
    let n = means.len();
    let mut j = DMatrix::zeros(n, 9);
    let mut r = DVector::zeros(n);
    for (i, a) in means.iter().enumerate() {
        let (c, norm, w) = corrected(&m_inv, a, &b);
        if !(norm.is_finite() && norm > 0.0) {
            return Err(SolveError::NumericalFailure);
        }
        let s = sigma[i];
        r[i] = (g - norm) / s;
        // ∂|c|/∂b = −w, ∂|c|/∂M_jk = −w_j c_k.
        for k in 0..3 {
            j[(i, k)] = -w[k] / s;
        }
        for (p, &(row, col)) in ACCEL_M_INDEX.iter().enumerate() {
            j[(i, 3 + p)] = -w[row] * c[col] / s;
        }
    }
    Ok(Sys { j, r })
}

/// σ of the corrected magnitude of each interval mean at the parameters `x`.
fn accel_sigmas(means: &[Vec3], covs: &[Mat3], x: &[f64]) -> Result<Vec<f64>, SolveError> {
    let (m, b) = accel_params(x);
    let m_inv = inv3(&m).ok_or(SolveError::NumericalFailure)?;
    means
        .iter()
        .zip(covs)
        .map(|(a, c)| {
            let (_, _, w) = corrected(&m_inv, a, &b);
            let cw = mat_vec3(c, &w);
            let v = w[0] * cw[0] + w[1] * cw[1] + w[2] * cw[2];
            if v.is_finite() && v > 0.0 {
                Ok(libm::sqrt(v))
            } else {
                Err(SolveError::NumericalFailure)
            }
        })
        .collect()
}

/// The least determined combination, as "+0.71 b_z -0.71 M_zz" (entries ≥ 0.1).
fn combination(d: &Decomposed, names: &[String]) -> String {
    let v = d.weakest();
    let mut idx: Vec<usize> = (0..v.len()).filter(|&i| libm::fabs(v[i]) >= 0.1).collect();
    idx.sort_by(|&a, &b| libm::fabs(v[b]).total_cmp(&libm::fabs(v[a])));
    let mut s = String::new();
    for (k, &i) in idx.iter().enumerate() {
        if k > 0 {
            s.push(' ');
        }
        s.push_str(&format!("{:+.2} {}", v[i], names[i]));
    }
    s
}

/// Covariance, condition, correlations, poor-fit scaling and their warnings at a minimum.
struct Stats {
    cov: Vec<f64>,
    chi2: f64,
    dof: usize,
    condition_number: f64,
    std_scale: Option<f64>,
    leverage: Vec<f64>,
}

fn stats(
    triad: Triad,
    sys: &Sys,
    names: &[String],
    dof: usize,
    opts: &FixtureFreeOptions,
    warnings: &mut Vec<FixtureFreeWarning>,
) -> Result<Stats, FixtureFreeError> {
    let err = |source| FixtureFreeError::Solve { triad, source };
    let d = lm::decompose(&sys.j).map_err(err)?;
    let p = names.len();
    let condition_number = d.condition_number();
    if condition_number.is_nan() || condition_number > MAX_DESIGN_CONDITION {
        return Err(err(SolveError::RankDeficient {
            condition_number,
            combination: combination(&d, names),
        }));
    }
    if condition_number > opts.condition_warning {
        warnings.push(FixtureFreeWarning::IllConditioned {
            triad,
            condition_number,
            limit: opts.condition_warning,
            combination: combination(&d, names),
        });
    }
    let chi2 = sys.cost();
    let std_scale = (dof > 0 && {
        let red = chi2 / dof as f64;
        red > 1.0 + 4.0 * libm::sqrt(2.0 / dof as f64)
    })
    .then(|| libm::sqrt(chi2 / dof as f64));
    if let Some(k) = std_scale {
        warnings.push(FixtureFreeWarning::PoorFit {
            triad,
            reduced_chi2: k * k,
            dof,
        });
    }
    let s2 = std_scale.map_or(1.0, |k| k * k);
    let mut cov = vec![0.0; p * p];
    for i in 0..p {
        for k in 0..p {
            cov[i * p + k] = d.cov(i, k) * s2;
        }
    }
    let leverage = (0..sys.j.nrows())
        .map(|r| d.u.row(r).norm_squared())
        .collect();
    Ok(Stats {
        cov,
        chi2,
        dof,
        condition_number,
        std_scale,
        leverage,
    })
}

/// The parameter pairs of `cov` (`p × p`, `names`) correlated above the threshold, each
/// also a warning.
fn correlations(
    triad: Triad,
    cov: &[f64],
    names: &[String],
    opts: &FixtureFreeOptions,
    warnings: &mut Vec<FixtureFreeWarning>,
) -> Vec<(String, String, f64)> {
    let p = names.len();
    let mut correlated = Vec::new();
    for i in 0..p {
        for k in i + 1..p {
            let den = libm::sqrt(cov[i * p + i] * cov[k * p + k]);
            let rho = if den > 0.0 { cov[i * p + k] / den } else { 0.0 };
            if libm::fabs(rho) > opts.correlation_threshold {
                correlated.push((names[i].clone(), names[k].clone(), rho));
                warnings.push(FixtureFreeWarning::Correlated {
                    triad,
                    a: names[i].clone(),
                    b: names[k].clone(),
                    correlation: rho,
                });
            }
        }
    }
    correlated
}

fn check_options(opts: &FixtureFreeOptions) -> Result<(), FixtureFreeError> {
    let bad = |what: &str| FixtureFreeError::InvalidOption { what: what.into() };
    if !(opts.gravity.is_finite() && opts.gravity > 0.0) {
        return Err(bad(
            "the gravity magnitude must be a positive number of m/s²",
        ));
    }
    if !(opts.condition_warning.is_finite() && opts.condition_warning >= 1.0) {
        return Err(bad("the condition warning level must be a number ≥ 1"));
    }
    if !(opts.correlation_threshold > 0.0 && opts.correlation_threshold <= 1.0) {
        return Err(bad("the correlation threshold must be in (0, 1]"));
    }
    Ok(())
}

/// Solve the accelerometer (and the gyroscope when `rec.gyro` is given and the record
/// rotates between enough of its static intervals) from a raw record.
pub fn solve_fixture_free(
    rec: &Record<'_>,
    opts: &FixtureFreeOptions,
) -> Result<FixtureFree, FixtureFreeError> {
    check_options(opts)?;
    if let Some(gy) = rec.gyro {
        if gy.len() != rec.t.len() {
            return Err(FixtureFreeError::BadGyro {
                what: format!("{} samples for {} times", gy.len(), rec.t.len()),
            });
        }
        if let Some(i) = gy.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(FixtureFreeError::BadGyro {
                what: format!("sample {i}: non-finite value"),
            });
        }
    }
    let detection = static_detect::detect(rec.t, rec.accel, &opts.detect)?;
    let ivs = &detection.intervals;
    if ivs.len() < MIN_INTERVALS {
        return Err(FixtureFreeError::TooFewIntervals {
            found: ivs.len(),
            need: MIN_INTERVALS,
        });
    }
    let mut warnings = Vec::new();
    if ivs.len() < RECOMMENDED_INTERVALS {
        warnings.push(FixtureFreeWarning::FewIntervals {
            found: ivs.len(),
            recommended: RECOMMENDED_INTERVALS,
        });
    }
    let g = opts.gravity;
    let stats_of: Vec<(Vec3, Mat3)> = ivs
        .iter()
        .map(|iv| mean_cov(&rec.accel[iv.start..iv.end]))
        .collect();
    let means: Vec<Vec3> = stats_of.iter().map(|s| s.0).collect();
    let covs: Vec<Mat3> = stats_of.iter().map(|s| s.1).collect();

    let core = fit_accel(&means, &covs, opts, &mut warnings)?;
    let x = core.x;
    let accel = core.fit;
    let mut intervals = Vec::with_capacity(ivs.len());
    let mut dirs = Vec::with_capacity(ivs.len());
    for (iv, pose) in ivs.iter().zip(&core.poses) {
        let u = pose.direction;
        dirs.push(Vector3::new(u[0], u[1], u[2]));
        intervals.push(IntervalFit {
            interval: *iv,
            accel_mean: pose.mean,
            gyro_mean: rec.gyro.map(|gy| mean_cov(&gy[iv.start..iv.end]).0),
            residual: pose.residual,
            sigma: pose.sigma,
            normalized: pose.normalized,
            outlier: pose.outlier,
        });
    }

    let (gyro, rotations) = match rec.gyro {
        None => {
            warnings.push(FixtureFreeWarning::GyroNotSolved {
                reason: "the record has no gyroscope columns".into(),
            });
            (None, Vec::new())
        }
        Some(gy) => {
            let accel_in = AccelInput {
                x: &x,
                cov: &accel.covariance,
                means: &means,
                covs: &covs,
            };
            match solve_gyro(
                rec.t,
                gy,
                &detection,
                &dirs,
                &accel_in,
                g,
                opts,
                &mut warnings,
            )? {
                Some((fit, rot)) => (Some(fit), rot),
                None => (None, Vec::new()),
            }
        }
    };
    Ok(FixtureFree {
        gravity: g,
        detection,
        intervals,
        accel,
        gyro,
        rotations,
        warnings,
    })
}

/// One still pose of the accelerometer's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFit {
    /// Mean of the accelerometer.
    pub mean: Vec3,
    /// The corrected gravity direction (unit vector, calibrated frame).
    pub direction: Vec3,
    /// `|M⁻¹(mean − b)| − g`, m/s².
    pub residual: f64,
    /// σ of the corrected magnitude from the mean's noise, m/s².
    pub sigma: f64,
    /// The residual studentized by its σ and leverage.
    pub normalized: f64,
    /// Flagged as an outlier (family-wise 3σ level).
    pub outlier: bool,
}

struct AccelCore {
    x: Vec<f64>,
    fit: TriadFit,
    poses: Vec<PoseFit>,
}

/// The accelerometer from still-pose means and the covariances of those means.
fn fit_accel(
    means: &[Vec3],
    covs: &[Mat3],
    opts: &FixtureFreeOptions,
    warnings: &mut Vec<FixtureFreeWarning>,
) -> Result<AccelCore, FixtureFreeError> {
    let g = opts.gravity;
    // Accelerometer: two weighted runs (weights from the start, then from the first fit).
    let aerr = |source| FixtureFreeError::Solve {
        triad: Triad::Accel,
        source,
    };
    let scale = means
        .iter()
        .map(|a| libm::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
        .sum::<f64>()
        / (means.len() as f64 * g);
    let mut x = vec![0.0, 0.0, 0.0, scale, 0.0, scale, 0.0, 0.0, scale];
    let mut run = None;
    for _ in 0..2 {
        let sigma = accel_sigmas(means, covs, &x).map_err(aerr)?;
        let m = lm::minimise(x.clone(), MAX_ITERATIONS, |x| {
            accel_system(means, &sigma, g, x)
        })
        .map_err(aerr)?;
        x = m.x.clone();
        run = Some((m, sigma));
    }
    let Some((min, sigma)) = run else {
        return Err(aerr(SolveError::NumericalFailure));
    };
    if !min.converged {
        warnings.push(FixtureFreeWarning::NotConverged {
            triad: Triad::Accel,
            iterations: min.iterations,
        });
    }
    // The canonical sign: a positive diagonal (flipping a column of M and the sign of the
    // corrected axis leaves every magnitude unchanged).
    for (col, di) in [(0usize, 3usize), (1, 5), (2, 8)] {
        if x[di] < 0.0 {
            for (p, &(_, c)) in ACCEL_M_INDEX.iter().enumerate() {
                if c == col {
                    x[3 + p] = -x[3 + p];
                }
            }
        }
    }
    let sys = accel_system(means, &sigma, g, &x).map_err(aerr)?;
    let names = accel_names();
    let st = stats(Triad::Accel, &sys, &names, means.len() - 9, opts, warnings)?;
    let (m, b) = accel_params(&x);
    let m_inv = inv3(&m).ok_or_else(|| aerr(SolveError::NumericalFailure))?;
    let mut std = ParamStd {
        m: [[0.0; 3]; 3],
        b: [0.0; 3],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.0; 3],
    };
    for k in 0..3 {
        std.b[k] = libm::sqrt(st.cov[k * 9 + k]);
    }
    for (p, &(j, k)) in ACCEL_M_INDEX.iter().enumerate() {
        std.m[j][k] = libm::sqrt(st.cov[(3 + p) * 9 + 3 + p]);
    }
    let z_out = familywise_z(3.0, means.len());
    let k_scale = st.std_scale.unwrap_or(1.0);
    let mut poses = Vec::with_capacity(means.len());
    let mut sq = 0.0;
    for (i, mean) in means.iter().enumerate() {
        let (c, norm, _) = corrected(&m_inv, mean, &b);
        let resid = norm - g;
        sq += resid * resid;
        let h = st.leverage[i].min(1.0 - 1e-12);
        let normalized = resid / (sigma[i] * k_scale * libm::sqrt(1.0 - h));
        poses.push(PoseFit {
            mean: *mean,
            direction: [c[0] / norm, c[1] / norm, c[2] / norm],
            residual: resid,
            sigma: sigma[i],
            normalized,
            outlier: libm::fabs(normalized) > z_out,
        });
    }
    let correlated = correlations(Triad::Accel, &st.cov, &names, opts, warnings);
    let fit = TriadFit {
        params: TriadParams::constant(m, b),
        std,
        names,
        covariance: st.cov,
        chi2: st.chi2,
        dof: st.dof,
        condition_number: st.condition_number,
        residual_rms: libm::sqrt(sq / means.len() as f64),
        iterations: min.iterations,
        converged: min.converged,
        std_scale: st.std_scale,
        correlated,
    };
    Ok(AccelCore { x, fit, poses })
}

/// The accelerometer alone from still poses whose orientation is unknown, e.g. the stations
/// of a fixture-free plan captured by the existing stillness capture (the `truth` of each
/// station is ignored; its sample covariance and count weight it). The same fit as the
/// accelerometer of [`solve_fixture_free`].
pub fn solve_accel_poses(
    poses: &[crate::station::Station],
    opts: &FixtureFreeOptions,
) -> Result<(TriadFit, Vec<PoseFit>, Vec<FixtureFreeWarning>), FixtureFreeError> {
    check_options(opts)?;
    if poses.len() < MIN_INTERVALS {
        return Err(FixtureFreeError::TooFewIntervals {
            found: poses.len(),
            need: MIN_INTERVALS,
        });
    }
    let mut means = Vec::with_capacity(poses.len());
    let mut covs = Vec::with_capacity(poses.len());
    for s in poses {
        let Some(c) = s.cov.filter(|_| s.n >= 2) else {
            return Err(FixtureFreeError::InvalidOption {
                what: format!("pose '{}': no sample covariance to weight it by", s.label),
            });
        };
        let finite = s
            .mean
            .iter()
            .chain(c.iter().flatten())
            .all(|v| v.is_finite());
        if !finite {
            return Err(FixtureFreeError::InvalidOption {
                what: format!("pose '{}': non-finite mean or covariance", s.label),
            });
        }
        means.push(s.mean);
        covs.push(c.map(|row| row.map(|v| v / s.n as f64)));
    }
    let mut warnings = Vec::new();
    if poses.len() < RECOMMENDED_INTERVALS {
        warnings.push(FixtureFreeWarning::FewIntervals {
            found: poses.len(),
            recommended: RECOMMENDED_INTERVALS,
        });
    }
    let core = fit_accel(&means, &covs, opts, &mut warnings)?;
    Ok((core.fit, core.poses, warnings))
}

/// One rotation's fixed data.
struct Pair {
    from: usize,
    to: usize,
    /// Sample indices integrated: steps k → k+1 for k in `first..last`.
    first: usize,
    last: usize,
    sigma: f64,
}

const DEG: f64 = PI / 180.0;

/// Rotation from the corrected rate over a pair's samples (`k_inv` = `M_g⁻¹`).
fn integrate(
    t: &[f64],
    gy: &[Vec3],
    bias: &Vec3,
    k_inv: &Matrix3<f64>,
    p: &Pair,
) -> UnitQuaternion<f64> {
    let mut q = UnitQuaternion::identity();
    let b = Vector3::new(bias[0], bias[1], bias[2]);
    for k in p.first..p.last {
        let a = Vector3::new(gy[k][0], gy[k][1], gy[k][2]);
        let c = Vector3::new(gy[k + 1][0], gy[k + 1][1], gy[k + 1][2]);
        let w = k_inv * ((a + c) * 0.5 - b) * (DEG * (t[k + 1] - t[k]));
        q *= UnitQuaternion::from_scaled_axis(w);
    }
    q
}

fn gyro_matrix(x: &[f64]) -> Matrix3<f64> {
    Matrix3::new(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8])
}

fn gyro_residual(
    t: &[f64],
    gy: &[Vec3],
    bias: &Vec3,
    dirs: &[Vector3<f64>],
    pairs: &[Pair],
    x: &[f64],
) -> Result<DVector<f64>, SolveError> {
    let k_inv = gyro_matrix(x)
        .try_inverse()
        .ok_or(SolveError::NumericalFailure)?;
    let mut r = DVector::zeros(3 * pairs.len());
    for (i, p) in pairs.iter().enumerate() {
        let q = integrate(t, gy, bias, &k_inv, p);
        let pred = q.inverse_transform_vector(&dirs[p.from]);
        let e = (dirs[p.to] - pred) / p.sigma;
        for k in 0..3 {
            r[3 * i + k] = e[k];
        }
    }
    if r.iter().all(|v| v.is_finite()) {
        Ok(r)
    } else {
        Err(SolveError::NumericalFailure)
    }
}

/// The accelerometer's fit as the gyroscope sees it: its parameter vector and covariance
/// (whose uncertainty moves every gravity direction together) and the interval means.
struct AccelInput<'a> {
    x: &'a [f64],
    cov: &'a [f64],
    means: &'a [Vec3],
    covs: &'a [Mat3],
}

/// The gravity direction of each interval mean under the accelerometer parameters `x`.
fn directions(means: &[Vec3], x: &[f64]) -> Result<Vec<Vector3<f64>>, SolveError> {
    let (m, b) = accel_params(x);
    let m_inv = inv3(&m).ok_or(SolveError::NumericalFailure)?;
    Ok(means
        .iter()
        .map(|a| {
            let (c, norm, _) = corrected(&m_inv, a, &b);
            Vector3::new(c[0] / norm, c[1] / norm, c[2] / norm)
        })
        .collect())
}

#[allow(clippy::too_many_arguments)]
fn solve_gyro(
    t: &[f64],
    gy: &[Vec3],
    det: &Detection,
    dirs: &[Vector3<f64>],
    accel_in: &AccelInput<'_>,
    g: f64,
    opts: &FixtureFreeOptions,
    warnings: &mut Vec<FixtureFreeWarning>,
) -> Result<Option<(TriadFit, Vec<RotationFit>)>, FixtureFreeError> {
    let gerr = |source| FixtureFreeError::Solve {
        triad: Triad::Gyro,
        source,
    };
    let ivs = &det.intervals;
    // Bias and per-sample noise from every static sample.
    let mut n_static = 0usize;
    let mut sum = [0.0; 3];
    for iv in ivs {
        for s in &gy[iv.start..iv.end] {
            for k in 0..3 {
                sum[k] += s[k];
            }
        }
        n_static += iv.len();
    }
    let bias = sum.map(|v| v / n_static as f64);
    let mut ss = [0.0; 3];
    for iv in ivs {
        let (m, _) = mean_cov(&gy[iv.start..iv.end]);
        for s in &gy[iv.start..iv.end] {
            for k in 0..3 {
                ss[k] += (s[k] - m[k]) * (s[k] - m[k]);
            }
        }
    }
    let dof_noise = n_static.saturating_sub(ivs.len()).max(1) as f64;
    let noise = ss.map(|v| libm::sqrt(v / dof_noise));
    let noise_rms =
        libm::sqrt((noise[0] * noise[0] + noise[1] * noise[1] + noise[2] * noise[2]) / 3.0);
    let bias_std = noise.map(|s| s / libm::sqrt(n_static as f64));
    let bias_rms = noise_rms / libm::sqrt(n_static as f64);
    // Direction noise of each interval: the mean's per-axis variance over g².
    let dir_var: Vec<f64> = accel_in
        .covs
        .iter()
        .map(|c| (c[0][0] + c[1][1] + c[2][2]) / (3.0 * g * g))
        .collect();
    let gap = 5.0 * det.period_s;
    let mut pairs = Vec::new();
    for i in 0..ivs.len().saturating_sub(1) {
        let (first, last) = (ivs[i].end - 1, ivs[i + 1].start);
        if t[first..=last].windows(2).any(|w| w[1] - w[0] > gap) {
            warnings.push(FixtureFreeWarning::RotationAcrossGap { from: i, to: i + 1 });
            continue;
        }
        let steps = (last - first) as f64;
        let dur = t[last] - t[first];
        let arw = noise_rms * DEG * det.period_s;
        let var = dir_var[i]
            + dir_var[i + 1]
            + arw * arw * steps
            + (bias_rms * DEG * dur) * (bias_rms * DEG * dur);
        pairs.push(Pair {
            from: i,
            to: i + 1,
            first,
            last,
            sigma: libm::sqrt(var),
        });
    }
    // Rotations that turn the sensor by at least MIN_ROTATION_DEG, nominally.
    let ident = Matrix3::identity();
    let turned = pairs
        .iter()
        .filter(|p| integrate(t, gy, &bias, &ident, p).angle() >= MIN_ROTATION_DEG * DEG)
        .count();
    if turned < MIN_ROTATIONS {
        warnings.push(FixtureFreeWarning::GyroNotSolved {
            reason: format!(
                "{turned} rotation(s) of {MIN_ROTATION_DEG}° or more between static intervals; \
                 at least {MIN_ROTATIONS} are needed"
            ),
        });
        return Ok(None);
    }
    let eval = |x: &[f64]| -> Result<Sys, SolveError> {
        let r = gyro_residual(t, gy, &bias, dirs, &pairs, x)?;
        let mut j = DMatrix::zeros(r.len(), 9);
        for c in 0..9 {
            let h = 1e-7 * libm::fabs(x[c]).max(1.0);
            let mut xh = x.to_vec();
            xh[c] += h;
            let rh = gyro_residual(t, gy, &bias, dirs, &pairs, &xh)?;
            // r = y − pred: ∂pred/∂x = −∂r/∂x.
            for row in 0..r.len() {
                j[(row, c)] = -(rh[row] - r[row]) / h;
            }
        }
        Ok(Sys { j, r })
    };
    let x0 = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let min = lm::minimise(x0, MAX_ITERATIONS, eval).map_err(gerr)?;
    if !min.converged {
        warnings.push(FixtureFreeWarning::NotConverged {
            triad: Triad::Gyro,
            iterations: min.iterations,
        });
    }
    let names = gyro_names();
    let dof = (2 * pairs.len()).saturating_sub(9);
    let mut st = stats(Triad::Gyro, &min.sys, &names, dof, opts, warnings)?;
    let x = &min.x;
    // The accelerometer's uncertainty moves every direction together: its covariance
    // carried into M_g by the fit's sensitivity S = (JᵀJ)⁻¹ Jᵀ ∂r/∂θ_a (forward
    // differences over the nine accelerometer parameters), added as S Σ_a Sᵀ.
    {
        let jac = &min.sys.j;
        let r0 = &min.sys.r;
        let mut ra = DMatrix::zeros(r0.len(), 9);
        for c in 0..9 {
            let h = 1e-6 * libm::fabs(accel_in.x[c]).max(1.0);
            let mut xa = accel_in.x.to_vec();
            xa[c] += h;
            let d = directions(accel_in.means, &xa).map_err(gerr)?;
            let rh = gyro_residual(t, gy, &bias, &d, &pairs, x).map_err(gerr)?;
            for row in 0..r0.len() {
                ra[(row, c)] = (rh[row] - r0[row]) / h;
            }
        }
        let d = lm::decompose(jac).map_err(gerr)?;
        let cov0 = DMatrix::from_fn(9, 9, |i, k| d.cov(i, k));
        let sens = &cov0 * jac.transpose() * ra;
        let sa = DMatrix::from_row_slice(9, 9, accel_in.cov);
        let add = &sens * sa * sens.transpose();
        for i in 0..9 {
            for k in 0..9 {
                st.cov[i * 9 + k] += add[(i, k)];
            }
        }
    }
    let mut std = ParamStd {
        m: [[0.0; 3]; 3],
        b: bias_std,
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.0; 3],
    };
    let mut m = [[0.0; 3]; 3];
    for j in 0..3 {
        for k in 0..3 {
            m[j][k] = x[3 * j + k];
            std.m[j][k] = libm::sqrt(st.cov[(3 * j + k) * 9 + 3 * j + k]);
        }
    }
    let k_inv = gyro_matrix(x)
        .try_inverse()
        .ok_or_else(|| gerr(SolveError::NumericalFailure))?;
    let mut rotations = Vec::with_capacity(pairs.len());
    let mut sq = 0.0;
    for p in &pairs {
        let q = integrate(t, gy, &bias, &k_inv, p);
        let rv = q.scaled_axis() / DEG;
        let pred = q.inverse_transform_vector(&dirs[p.from]);
        let mis = pred.cross(&dirs[p.to]) / DEG;
        sq += mis.norm_squared();
        rotations.push(RotationFit {
            from: p.from,
            to: p.to,
            samples: p.last - p.first + 1,
            rotation_deg: [rv[0], rv[1], rv[2]],
            misfit_deg: [mis[0], mis[1], mis[2]],
            sigma_deg: p.sigma / DEG,
        });
    }
    let correlated = correlations(Triad::Gyro, &st.cov, &names, opts, warnings);
    let fit = TriadFit {
        params: TriadParams::constant(m, bias),
        std,
        names,
        covariance: st.cov,
        chi2: st.chi2,
        dof: st.dof,
        condition_number: st.condition_number,
        residual_rms: libm::sqrt(sq / (2 * pairs.len()) as f64),
        iterations: min.iterations,
        converged: min.converged,
        std_scale: st.std_scale,
        correlated,
    };
    Ok(Some((fit, rotations)))
}

/// The report of a fixture-free solve: the two triads in the solver's report shape (one
/// renderer), the detection and its intervals, the rotations, the warnings. Key names are a
/// contract (`docs/calibration.md`, "Fixture-free calibration").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FixtureFreeReport {
    /// The gravity magnitude used, m/s².
    pub gravity: f64,
    /// The detection's settings and figures.
    pub detection: DetectionReport,
    /// The static intervals found.
    pub intervals: Vec<IntervalReport>,
    /// The accelerometer (`stations`: one per interval, `truth` the estimated gravity
    /// vector in the calibrated frame).
    pub accel: SolveReport,
    /// The gyroscope (`stations`: one per rotation, `truth` the integrated rotation vector
    /// in degrees, `residual` the gravity-direction misfit in degrees), when solved.
    pub gyro: Option<SolveReport>,
    /// Everything the user should know (also in each triad's `warnings`).
    pub warnings: Vec<String>,
}

/// The detection in the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectionReport {
    /// `T_init`, seconds.
    pub init_s: f64,
    /// Window, seconds.
    pub window_s: f64,
    /// Samples per window.
    pub window_samples: usize,
    /// Threshold multiple.
    pub threshold_multiple: f64,
    /// Minimum interval, seconds.
    pub min_interval_s: f64,
    /// The statistic over the initial still period, (m/s²)².
    pub init_statistic: f64,
    /// The threshold applied, (m/s²)².
    pub threshold: f64,
    /// Median sample period, seconds.
    pub period_s: f64,
}

/// One static interval in the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IntervalReport {
    /// Label, `s0`, `s1`, … (the accelerometer's station names).
    pub label: String,
    /// Time of the first sample, s.
    pub t_start: f64,
    /// Time of the last sample, s.
    pub t_end: f64,
    /// Samples.
    pub count: usize,
    /// Mean of the accelerometer.
    pub accel_mean: Vec3,
    /// Mean of the gyroscope.
    pub gyro_mean: Option<Vec3>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn triad_report(
    fit: &TriadFit,
    n_params: usize,
    stations: Vec<ReportStation>,
    warnings: Vec<String>,
) -> SolveReport {
    SolveReport {
        n_params,
        weighted: true,
        m: fit.params.m,
        b: fit.params.b,
        m_std: fit.std.m,
        b_std: fit.std.b,
        temperature_fitted: false,
        ref_temp_c: None,
        condition_number: finite(fit.condition_number),
        residual_rms: finite(fit.residual_rms),
        chi2: finite(fit.chi2),
        reduced_chi2: (fit.dof > 0).then(|| fit.chi2 / fit.dof as f64),
        dof: fit.dof,
        dof_per_axis: None,
        std_scale: fit.std_scale,
        orientation_refined: false,
        orientation_prior_deg: None,
        orientation_identifiable: None,
        known_angle: false,
        noise_estimate: None,
        correlated: fit
            .correlated
            .iter()
            .map(|(a, b, r)| ReportCorrelation {
                a: a.clone(),
                b: b.clone(),
                correlation: finite(*r),
                advice: String::from("stand the string at more varied angles"),
            })
            .collect(),
        stations,
        warnings,
        m_per_c: None,
        b_per_c: None,
        m_per_c_std: None,
        b_per_c_std: None,
    }
}

impl FixtureFree {
    /// The report (see [`FixtureFreeReport`]); `extra_warnings` (e.g. notes from reading the
    /// input) are added to the overall warnings.
    pub fn report(&self, opts: &DetectOptions, extra_warnings: &[String]) -> FixtureFreeReport {
        let mut all: Vec<String> = self.warnings.iter().map(|w| w.to_string()).collect();
        all.extend(extra_warnings.iter().cloned());
        let for_triad = |prefix: &str| -> Vec<String> {
            self.warnings
                .iter()
                .map(|w| w.to_string())
                .filter(|w| {
                    (!w.starts_with("gyro:") && !w.starts_with("accel:")) || w.starts_with(prefix)
                })
                .collect()
        };
        let g = self.gravity;
        let m = &self.accel.params.m;
        let b = &self.accel.params.b;
        let m_inv = inv3(m);
        let accel_stations = self
            .intervals
            .iter()
            .enumerate()
            .map(|(i, iv)| {
                let truth = match &m_inv {
                    Some(mi) => {
                        let (c, norm, _) = corrected(mi, &iv.accel_mean, b);
                        [g * c[0] / norm, g * c[1] / norm, g * c[2] / norm]
                    }
                    None => [f64::NAN; 3],
                };
                let pred = mat_vec3(m, &truth);
                ReportStation {
                    station: format!("s{i}"),
                    n: iv.interval.len(),
                    truth,
                    residual: core::array::from_fn(|k| iv.accel_mean[k] - pred[k] - b[k]),
                    normalized: finite(libm::fabs(iv.normalized)),
                    outlier: iv.outlier,
                    temp_c: None,
                    orientation_errors_deg: None,
                    orientation_std_deg: None,
                    orientation_identifiable: None,
                    angle_deg: None,
                    duration_s: None,
                    residual_deg: None,
                }
            })
            .collect();
        let accel = triad_report(&self.accel, 9, accel_stations, for_triad("accel:"));
        let gyro = self.gyro.as_ref().map(|fit| {
            let stations = self
                .rotations
                .iter()
                .map(|r| {
                    let mis = libm::sqrt(r.misfit_deg.iter().map(|v| v * v).sum::<f64>());
                    ReportStation {
                        station: format!("s{}->s{}", r.from, r.to),
                        n: r.samples,
                        truth: r.rotation_deg,
                        residual: r.misfit_deg,
                        normalized: finite(mis / r.sigma_deg),
                        outlier: false,
                        temp_c: None,
                        orientation_errors_deg: None,
                        orientation_std_deg: None,
                        orientation_identifiable: None,
                        angle_deg: None,
                        duration_s: None,
                        residual_deg: None,
                    }
                })
                .collect();
            triad_report(fit, 12, stations, for_triad("gyro:"))
        });
        FixtureFreeReport {
            gravity: g,
            detection: DetectionReport {
                init_s: opts.init_s,
                window_s: opts.window_s,
                window_samples: self.detection.window_samples,
                threshold_multiple: opts.threshold_multiple,
                min_interval_s: opts.min_interval_s,
                init_statistic: self.detection.init_statistic,
                threshold: self.detection.threshold,
                period_s: self.detection.period_s,
            },
            intervals: self
                .intervals
                .iter()
                .enumerate()
                .map(|(i, iv)| IntervalReport {
                    label: format!("s{i}"),
                    t_start: iv.interval.t_start,
                    t_end: iv.interval.t_end,
                    count: iv.interval.len(),
                    accel_mean: iv.accel_mean,
                    gyro_mean: iv.gyro_mean,
                })
                .collect(),
            accel,
            gyro,
            warnings: all,
        }
    }
}

/// The solver's report of [`solve_accel_poses`] (the shape of `borelink solve --json`, as
/// the accelerometer of [`FixtureFreeReport`]): one station per pose with the pose's
/// label and count, `truth` the estimated gravity vector `g·ĉ_i` in the calibrated frame,
/// `residual` = mean − (M·truth + b); `warnings` as given (the fit's, rendered). Used by the
/// calibration session of a fixture-free plan.
pub fn poses_report(
    fit: &TriadFit,
    fits: &[PoseFit],
    poses: &[crate::station::Station],
    gravity: f64,
    warnings: Vec<String>,
) -> SolveReport {
    let m = &fit.params.m;
    let b = &fit.params.b;
    let stations = fits
        .iter()
        .zip(poses)
        .map(|(p, s)| {
            let truth = p.direction.map(|d| gravity * d);
            let pred = mat_vec3(m, &truth);
            ReportStation {
                station: s.label.clone(),
                n: s.n,
                truth,
                residual: core::array::from_fn(|k| p.mean[k] - pred[k] - b[k]),
                normalized: finite(libm::fabs(p.normalized)),
                outlier: p.outlier,
                temp_c: s.temp_c,
                orientation_errors_deg: None,
                orientation_std_deg: None,
                orientation_identifiable: None,
                angle_deg: None,
                duration_s: None,
                residual_deg: None,
            }
        })
        .collect();
    triad_report(fit, 9, stations, warnings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// A known sensor stood in `dirs` (3 s each after 12 s in the first), jumping between
    /// them; uniform noise of ±0.02 m/s² (σ 0.0115) at 100 Hz.
    fn record(m: &Mat3, b: &Vec3, dirs: &[Vec3]) -> (Vec<f64>, Vec<Vec3>) {
        let mut st = 11u64;
        let (mut t, mut a) = (Vec::new(), Vec::new());
        for (i, d) in dirs.iter().enumerate() {
            let n = libm::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            let f = d.map(|v| STANDARD_GRAVITY * v / n);
            let mf = mat_vec3(m, &f);
            let secs = if i == 0 { 1200 } else { 300 };
            for _ in 0..secs {
                t.push(t.len() as f64 * 0.01);
                a.push(core::array::from_fn(|k| mf[k] + b[k] + 0.02 * lcg(&mut st)));
            }
        }
        (t, a)
    }

    fn dirs() -> Vec<Vec3> {
        vec![
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, -1.0],
            [1.0, 1.0, 1.0],
            [-1.0, 1.0, 1.0],
            [1.0, -1.0, 1.0],
            [1.0, 1.0, -1.0],
            [-1.0, -1.0, 1.0],
            [1.0, -1.0, -1.0],
            [-1.0, 1.0, -1.0],
            [-1.0, -1.0, -1.0],
        ]
    }

    #[test]
    fn a_known_sensor_is_recovered_within_its_errors() {
        let m = [[1.02, 0.0, 0.0], [0.011, 0.985, 0.0], [-0.007, 0.013, 1.01]];
        let b = [0.15, -0.2, 0.05];
        let (t, a) = record(&m, &b, &dirs());
        let rec = Record {
            t: &t,
            accel: &a,
            gyro: None,
        };
        let ff = solve_fixture_free(&rec, &FixtureFreeOptions::default()).unwrap();
        assert_eq!(ff.intervals.len(), 14);
        let fit = &ff.accel;
        assert!(fit.converged && fit.dof == 5);
        for i in 0..3 {
            let e = fit.params.b[i] - b[i];
            assert!(
                e.abs() < 4.0 * fit.std.b[i] && fit.std.b[i] < 2e-3,
                "b{i}: {e}"
            );
            for j in 0..3 {
                let e = fit.params.m[i][j] - m[i][j];
                if j > i {
                    assert_eq!((fit.params.m[i][j], fit.std.m[i][j]), (0.0, 0.0));
                } else {
                    assert!(e.abs() < 4.0 * fit.std.m[i][j], "M{i}{j}: {e}");
                }
            }
        }
        // The corrected magnitudes are g to the noise.
        assert!(fit.residual_rms < 3e-3, "{}", fit.residual_rms);
        assert!(ff.gyro.is_none());
        assert!(ff
            .warnings
            .iter()
            .any(|w| matches!(w, FixtureFreeWarning::GyroNotSolved { .. })));
        // The report: nine parameters, one station per interval, the intervals' times.
        let r = ff.report(&DetectOptions::default(), &[String::from("note")]);
        assert_eq!(r.accel.n_params, 9);
        assert_eq!(r.accel.stations.len(), 14);
        assert_eq!(r.intervals[1].label, "s1");
        assert!((r.intervals[1].t_start - 12.0).abs() < 0.6);
        assert_eq!(r.warnings.last().map(String::as_str), Some("note"));
        let s = &r.accel.stations[3];
        let tn = libm::sqrt(s.truth.iter().map(|v| v * v).sum::<f64>());
        assert!((tn - STANDARD_GRAVITY).abs() < 1e-9);
        assert!(r.gyro.is_none());
    }

    #[test]
    fn captured_poses_give_the_same_accelerometer_fit() {
        use crate::station::Station;
        let m = [[0.99, 0.0, 0.0], [-0.02, 1.01, 0.0], [0.004, 0.009, 1.003]];
        let b = [-0.1, 0.05, 0.2];
        let (t, a) = record(&m, &b, &dirs());
        let rec = Record {
            t: &t,
            accel: &a,
            gyro: None,
        };
        let opts = FixtureFreeOptions::default();
        let ff = solve_fixture_free(&rec, &opts).unwrap();
        // The same intervals as stations with a made-up truth (ignored).
        let stations: Vec<Station> = ff
            .intervals
            .iter()
            .enumerate()
            .map(|(i, iv)| {
                let s = &a[iv.interval.start..iv.interval.end];
                Station::from_samples(format!("pose {i}"), [0.0, 0.0, 9.8], s).unwrap()
            })
            .collect();
        let (fit, poses, warnings) = solve_accel_poses(&stations, &opts).unwrap();
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(poses.len(), 14);
        for i in 0..3 {
            assert!((fit.params.b[i] - ff.accel.params.b[i]).abs() < 1e-9);
            for j in 0..3 {
                assert!((fit.params.m[i][j] - ff.accel.params.m[i][j]).abs() < 1e-9);
                assert!((fit.std.m[i][j] - ff.accel.std.m[i][j]).abs() < 1e-9);
            }
        }
        assert!((poses[2].residual - ff.intervals[2].residual).abs() < 1e-9);
        assert!(matches!(
            solve_accel_poses(&stations[..9], &opts),
            Err(FixtureFreeError::TooFewIntervals { found: 9, need: 10 })
        ));
        let mut bare = stations.clone();
        bare[4] = Station::from_mean("bare", [0.0; 3], bare[4].mean);
        let e = solve_accel_poses(&bare, &opts).unwrap_err().to_string();
        assert!(e.contains("'bare'") && e.contains("covariance"), "{e}");
    }

    #[test]
    fn too_few_poses_and_bad_options_are_refused() {
        let m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let (t, a) = record(&m, &[0.0; 3], &dirs()[..8]);
        let rec = Record {
            t: &t,
            accel: &a,
            gyro: None,
        };
        let opts = FixtureFreeOptions::default();
        assert_eq!(
            solve_fixture_free(&rec, &opts).unwrap_err(),
            FixtureFreeError::TooFewIntervals { found: 8, need: 10 }
        );
        let (t, a) = record(&m, &[0.0; 3], &dirs()[..11]);
        let rec = Record {
            t: &t,
            accel: &a,
            gyro: None,
        };
        let ff = solve_fixture_free(&rec, &opts).unwrap();
        assert!(ff
            .warnings
            .iter()
            .any(|w| matches!(w, FixtureFreeWarning::FewIntervals { found: 11, .. })));
        for bad in [0.0, -9.8, f64::NAN] {
            let o = FixtureFreeOptions {
                gravity: bad,
                ..opts
            };
            assert!(matches!(
                solve_fixture_free(&rec, &o),
                Err(FixtureFreeError::InvalidOption { .. })
            ));
        }
        let short = vec![[0.0; 3]; 10];
        let gy = Record {
            gyro: Some(&short),
            ..rec
        };
        assert!(matches!(
            solve_fixture_free(&gy, &opts),
            Err(FixtureFreeError::BadGyro { .. })
        ));
        let mut nan = vec![[0.0; 3]; t.len()];
        nan[3][2] = f64::INFINITY;
        let gy = Record {
            gyro: Some(&nan),
            ..rec
        };
        assert!(matches!(
            solve_fixture_free(&gy, &opts),
            Err(FixtureFreeError::BadGyro { .. })
        ));
        // Still gyro samples: no rotation, so no gyro fit, with the reason.
        let still = vec![[0.1, 0.0, -0.1]; t.len()];
        let gy = Record {
            gyro: Some(&still),
            ..rec
        };
        let ff = solve_fixture_free(&gy, &opts).unwrap();
        assert!(ff.gyro.is_none());
        assert!(ff.warnings.iter().any(|w| matches!(
            w,
            FixtureFreeWarning::GyroNotSolved { reason } if reason.contains("0 rotation")
        )));
    }
}
