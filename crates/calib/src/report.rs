//! The solver's report as data: the one JSON shape of a solve, written by `borelink solve
//! --json`, stored with a calibration session by the gateway and printed by `borelink
//! calibrate --json` (its keys are a contract, listed in `docs/calibration.md`).
//!
//! Non-finite numbers (a condition number of a degenerate design, say) are written as JSON
//! `null`: the scalar fields that can be non-finite are `Option<f64>`.

use alloc::string::String;
use alloc::vec::Vec;

use crate::linalg::{Mat3, Vec3};

/// One station's line of the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReportStation {
    /// Station label.
    pub station: String,
    /// Samples behind the station mean.
    pub n: usize,
    /// Truth used.
    pub truth: Vec3,
    /// `mean − prediction`, measurement units.
    pub residual: Vec3,
    /// Largest |studentized residual| (`None`: too few degrees of freedom to test).
    pub normalized: Option<f64>,
    /// Flagged as an outlier.
    pub outlier: bool,
    /// Station temperature, °C.
    pub temp_c: Option<f64>,
}

/// A strongly correlated parameter pair in the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReportCorrelation {
    /// First parameter, e.g. `b_z`.
    pub a: String,
    /// Second parameter, e.g. `M_zz`.
    pub b: String,
    /// Their correlation.
    pub correlation: Option<f64>,
    /// Which stations would separate them.
    pub advice: String,
}

/// The solver's report (see the module doc). Key names are a contract.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolveReport {
    /// 12 or 24.
    pub n_params: usize,
    /// Stations weighted by their covariances.
    pub weighted: bool,
    /// `M0`, row-major (row = sensor axis).
    pub m: Mat3,
    /// `b0`.
    pub b: Vec3,
    /// σ of `M0`.
    pub m_std: Mat3,
    /// σ of `b0`.
    pub b_std: Vec3,
    /// Temperature terms estimated.
    pub temperature_fitted: bool,
    /// Reference temperature of the temperature terms, °C.
    pub ref_temp_c: Option<f64>,
    /// Condition number of the column-scaled design.
    pub condition_number: Option<f64>,
    /// RMS of the station-mean residuals, measurement units.
    pub residual_rms: Option<f64>,
    /// Sum of squared whitened residuals.
    pub chi2: Option<f64>,
    /// `chi2 / dof`.
    pub reduced_chi2: Option<f64>,
    /// Degrees of freedom.
    pub dof: usize,
    /// Equal weights: per-axis noise estimate.
    pub noise_estimate: Option<Vec3>,
    /// Strongly correlated pairs.
    pub correlated: Vec<ReportCorrelation>,
    /// Per-station residuals.
    pub stations: Vec<ReportStation>,
    /// Everything the user should know about the fit (and its input).
    pub warnings: Vec<String>,
    /// `Mt` (only with temperature terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_per_c: Option<Mat3>,
    /// `bt` (only with temperature terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b_per_c: Option<Vec3>,
    /// σ of `Mt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_per_c_std: Option<Mat3>,
    /// σ of `bt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b_per_c_std: Option<Vec3>,
}
