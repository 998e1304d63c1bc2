//! The verification report of a calibration session: the error of the node's raw and
//! corrected output against the truth at verification stations (a different set from the
//! plan's), per axis and overall, with the noise floor of the station means, and, for a
//! second sensor on the same node, how closely its corrected output agrees with the
//! first's. Its keys are a contract (`borelink calibrate --json`, `docs/calibration.md`).
//!
//! Definitions: `error_before` is the RMS over verification stations and axes of
//! `raw mean − truth`; `error_after` the same of `corrected mean − truth`; `noise_floor`
//! the RMS over stations and axes of the standard error `√(cov_kk / n)` of the corrected
//! station means. Units: `m/s^2` (accelerometer) or `deg/s` (gyroscope).

use alloc::string::String;
use alloc::vec::Vec;

use borelink_calib::{Triad, Vec3};

/// One axis of a verification report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisError {
    /// `x`, `y` or `z`.
    pub axis: String,
    /// RMS over stations of `raw mean − truth` on this axis.
    pub error_before: f64,
    /// RMS over stations of `corrected mean − truth` on this axis.
    pub error_after: f64,
    /// RMS over stations of the corrected mean's standard error on this axis.
    pub noise_floor: f64,
}

/// One verification station.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VerifyStation {
    /// Station label.
    pub label: String,
    /// Truth.
    pub truth: Vec3,
    /// Mean raw output.
    pub raw_mean: Vec3,
    /// Mean corrected output (the node's correction stage).
    pub corrected_mean: Vec3,
    /// Standard error of the corrected mean, per axis.
    pub corrected_std_error: Vec3,
}

/// Agreement of this sensor's corrected output with another sensor's at the same stations.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Agreement {
    /// The other sensor (already calibrated and verified).
    pub reference_sensor: u8,
    /// RMS over matching stations and axes of the difference of corrected means.
    pub rms_difference: f64,
    /// Stations matched (same label and truth).
    pub stations: usize,
}

/// The verification report (see the module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VerifyReport {
    /// The triad verified.
    pub triad: Triad,
    /// RMS of `raw mean − truth` over stations and axes.
    pub error_before: f64,
    /// RMS of `corrected mean − truth` over stations and axes.
    pub error_after: f64,
    /// RMS standard error of the corrected station means.
    pub noise_floor: f64,
    /// `m/s^2` or `deg/s`.
    pub unit: String,
    /// Per axis.
    pub per_axis: Vec<AxisError>,
    /// The stations.
    pub stations: Vec<VerifyStation>,
    /// Parameter-set version whose corrected output was verified.
    pub params_version: u64,
    /// Agreement with another sensor of the node, when one was verified before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agreement: Option<Agreement>,
}
