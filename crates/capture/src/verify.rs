//! The verification report of a calibration session: the error of the node's raw and
//! corrected output against the truth at verification stations (a different set from the
//! plan's), per axis and overall, with the noise floor of the station means, and, for a
//! second sensor on the same node, how closely its corrected output agrees with the
//! first's. Its keys are a contract (`borelink calibrate --json`, `docs/calibration.md`).
//!
//! Definitions: `error_before` is the RMS over verification stations and axes of
//! `raw mean − truth`; `error_after` the same of `corrected mean − truth`; `noise_floor`
//! the RMS over stations and axes of the standard error `√(cov_kk / n)` of the corrected
//! station means. Units: `m/s^2` (accelerometer) or `deg/s` (gyroscope). Per axis the
//! same RMS over stations only. `agreement.rms_difference` is the RMS over the stations
//! matched with the reference sensor's (same label, truth equal to 1e-9 relative) and axes
//! of `corrected mean − reference corrected mean`.
//!
//! [`VerifyReport::from_stations`] computes the report from the raw and corrected
//! verification stations in plan order; [`VerifyReport::from_magnitudes`] (`verify/
//! magnitude.rs`) that of a fixture-free session, by the gravity magnitude.

use alloc::string::{String, ToString};
use alloc::vec::Vec;

use borelink_calib::{Station, Triad, Vec3};

mod magnitude;
pub use magnitude::{MagnitudeCheck, MagnitudeStation};

/// [`VerifyReport::unit`] of an accelerometer report.
pub const UNIT_ACCEL: &str = "m/s^2";
/// [`VerifyReport::unit`] of a gyroscope report.
pub const UNIT_GYRO: &str = "deg/s";
/// Axis names of [`AxisError::axis`].
pub const AXES: [&str; 3] = ["x", "y", "z"];

/// The unit of a triad's report.
pub fn unit(triad: Triad) -> &'static str {
    match triad {
        Triad::Accel => UNIT_ACCEL,
        Triad::Gyro => UNIT_GYRO,
    }
}

/// Why a verification report cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VerifyError {
    /// No stations.
    #[error("no verification stations")]
    Empty,
    /// Not as many corrected stations as raw ones.
    #[error("{raw} raw but {corrected} corrected verification stations")]
    Count {
        /// Raw stations.
        raw: usize,
        /// Corrected stations.
        corrected: usize,
    },
    /// The raw and corrected stations at an index are not the same station.
    #[error(
        "verification station {index}: raw '{raw}' and corrected '{corrected}' differ in \
         label or truth"
    )]
    Mismatch {
        /// Index.
        index: usize,
        /// Raw station label.
        raw: String,
        /// Corrected station label.
        corrected: String,
    },
    /// A station without a covariance (too few samples) or with non-finite numbers.
    #[error("verification station '{label}': {what}")]
    Station {
        /// Label.
        label: String,
        /// What is wrong.
        what: &'static str,
    },
}

/// Same station: same label, truths equal to 1e-9 relative.
fn same_station(a_label: &str, a: &Vec3, b_label: &str, b: &Vec3) -> bool {
    a_label == b_label
        && (0..3).all(|k| (a[k] - b[k]).abs() <= 1e-9 * (1.0 + a[k].abs().max(b[k].abs())))
}

/// Root of the mean of the squares; 0 for none.
fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v * v;
        n += 1;
    }
    if n == 0 {
        0.0
    } else {
        libm::sqrt(sum / n as f64)
    }
}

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
    /// Fixture-free sessions: the gravity-magnitude check (no truth per axis); the
    /// top-level errors are then its figures ([`VerifyReport::from_magnitudes`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity_magnitude: Option<MagnitudeCheck>,
}

impl Agreement {
    /// The agreement of `stations` with `reference` (another sensor's verification
    /// stations): matched by label and truth; `None` if none matches.
    pub fn between(
        reference_sensor: u8,
        stations: &[VerifyStation],
        reference: &[VerifyStation],
    ) -> Option<Agreement> {
        let pairs: Vec<(&VerifyStation, &VerifyStation)> = stations
            .iter()
            .filter_map(|s| {
                reference
                    .iter()
                    .find(|r| same_station(&s.label, &s.truth, &r.label, &r.truth))
                    .map(|r| (s, r))
            })
            .collect();
        if pairs.is_empty() {
            return None;
        }
        let diffs = pairs
            .iter()
            .flat_map(|(s, r)| (0..3).map(|k| s.corrected_mean[k] - r.corrected_mean[k]));
        Some(Agreement {
            reference_sensor,
            rms_difference: rms(diffs),
            stations: pairs.len(),
        })
    }
}

impl VerifyReport {
    /// The report from the verification stations captured from the node's raw output
    /// (`raw`) and from its corrected output under parameter set `params_version`
    /// (`corrected`), in the same (plan) order; `reference`: another sensor's verified
    /// stations, for [`VerifyReport::agreement`]. Definitions in the module doc.
    pub fn from_stations(
        triad: Triad,
        raw: &[Station],
        corrected: &[Station],
        params_version: u64,
        reference: Option<(u8, &[VerifyStation])>,
    ) -> Result<VerifyReport, VerifyError> {
        if raw.is_empty() {
            return Err(VerifyError::Empty);
        }
        if raw.len() != corrected.len() {
            return Err(VerifyError::Count {
                raw: raw.len(),
                corrected: corrected.len(),
            });
        }
        let mut stations = Vec::with_capacity(raw.len());
        for (index, (r, c)) in raw.iter().zip(corrected).enumerate() {
            if !same_station(&r.label, &r.truth, &c.label, &c.truth) {
                return Err(VerifyError::Mismatch {
                    index,
                    raw: r.label.clone(),
                    corrected: c.label.clone(),
                });
            }
            let bad = |what| VerifyError::Station {
                label: c.label.clone(),
                what,
            };
            let cov = c
                .cov
                .ok_or_else(|| bad("no covariance (too few samples)"))?;
            let n = c.n as f64;
            let se = [0, 1, 2].map(|k| libm::sqrt(cov[k][k] / n));
            let finite = |v: &Vec3| v.iter().all(|x| x.is_finite());
            if !(finite(&r.mean) && finite(&c.mean) && finite(&r.truth) && finite(&se)) {
                return Err(bad("non-finite mean, truth or standard error"));
            }
            stations.push(VerifyStation {
                label: c.label.clone(),
                truth: c.truth,
                raw_mean: r.mean,
                corrected_mean: c.mean,
                corrected_std_error: se,
            });
        }
        let before = |k: usize| stations.iter().map(move |s| s.raw_mean[k] - s.truth[k]);
        let after = |k: usize| {
            stations
                .iter()
                .map(move |s| s.corrected_mean[k] - s.truth[k])
        };
        let noise = |k: usize| stations.iter().map(move |s| s.corrected_std_error[k]);
        let per_axis = (0..3)
            .map(|k| AxisError {
                axis: AXES[k].to_string(),
                error_before: rms(before(k)),
                error_after: rms(after(k)),
                noise_floor: rms(noise(k)),
            })
            .collect();
        let agreement =
            reference.and_then(|(sensor, refs)| Agreement::between(sensor, &stations, refs));
        Ok(VerifyReport {
            triad,
            error_before: rms((0..3).flat_map(before)),
            error_after: rms((0..3).flat_map(after)),
            noise_floor: rms((0..3).flat_map(noise)),
            unit: unit(triad).to_string(),
            per_axis,
            stations,
            params_version,
            agreement,
            gravity_magnitude: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::vec;

    /// Two stations with hand-picked means; covariance diag(4, 9, 16)·1e-4 over 100
    /// samples: standard errors 2e-3, 3e-3, 4e-3.
    fn station(label: &str, truth: Vec3, mean: Vec3) -> Station {
        let cov = [[4e-4, 0.0, 0.0], [0.0, 9e-4, 0.0], [0.0, 0.0, 16e-4]];
        Station::from_summary(label, truth, mean, cov, 100)
    }

    fn raw() -> Vec<Station> {
        vec![
            station("a", [0.0, 0.0, 10.0], [0.3, 0.0, 10.4]),
            station("b", [10.0, 0.0, 0.0], [9.7, 0.4, 0.0]),
        ]
    }

    fn corrected() -> Vec<Station> {
        vec![
            station("a", [0.0, 0.0, 10.0], [0.01, 0.0, 10.0]),
            station("b", [10.0, 0.0, 0.0], [10.0, -0.02, 0.0]),
        ]
    }

    #[test]
    fn the_numbers_of_a_hand_computed_case() {
        let r = VerifyReport::from_stations(Triad::Accel, &raw(), &corrected(), 7, None).unwrap();
        // Raw errors: a (0.3, 0, 0.4), b (−0.3, 0.4, 0): squares sum 0.09+0.16+0.09+0.16 =
        // 0.5 over 6 components.
        assert!((r.error_before - (0.5f64 / 6.0).sqrt()).abs() < 1e-12);
        // Corrected: a (0.01, 0, 0), b (0, −0.02, 0): 5e-4 over 6.
        assert!((r.error_after - (5e-4f64 / 6.0).sqrt()).abs() < 1e-12);
        // Noise: (4 + 9 + 16)·1e-6 per station, two stations, 6 components.
        assert!((r.noise_floor - (58e-6f64 / 6.0).sqrt()).abs() < 1e-12);
        assert_eq!(r.unit, "m/s^2");
        assert_eq!(r.params_version, 7);
        assert_eq!(r.agreement, None);
        let x = &r.per_axis[0];
        assert_eq!(x.axis, "x");
        assert!((x.error_before - 0.3).abs() < 1e-12);
        assert!((x.error_after - (1e-4f64 / 2.0).sqrt()).abs() < 1e-12);
        assert!((x.noise_floor - 2e-3).abs() < 1e-12);
        let y = &r.per_axis[1];
        assert!((y.error_before - (0.16f64 / 2.0).sqrt()).abs() < 1e-12);
        assert!((r.per_axis[2].noise_floor - 4e-3).abs() < 1e-12);
        assert_eq!(r.stations[1].raw_mean, [9.7, 0.4, 0.0]);
        assert_eq!(r.stations[1].corrected_std_error, [2e-3, 3e-3, 4e-3]);
        assert_eq!(
            VerifyReport::from_stations(Triad::Gyro, &raw(), &corrected(), 7, None)
                .unwrap()
                .unit,
            "deg/s"
        );
    }

    #[test]
    fn agreement_with_a_reference_matches_label_and_truth() {
        let first = VerifyReport::from_stations(Triad::Accel, &raw(), &corrected(), 3, None)
            .unwrap()
            .stations;
        let mut second = corrected();
        // b is off by (0.03, 0.04, 0) from the first sensor; a agrees.
        second[1].mean = [10.03, 0.02, 0.0];
        second.push(station("c", [0.0, 10.0, 0.0], [0.0, 10.0, 0.0]));
        let mut raw2 = raw();
        raw2.push(station("c", [0.0, 10.0, 0.0], [0.0, 10.1, 0.0]));
        let r = VerifyReport::from_stations(Triad::Accel, &raw2, &second, 4, Some((0, &first)))
            .unwrap();
        let a = r.agreement.unwrap();
        assert_eq!((a.reference_sensor, a.stations), (0, 2));
        // Differences: a (0.01−0.01, 0, 0), b (0.03, 0.04, 0): 0.0025 over 6.
        assert!((a.rms_difference - (0.0025f64 / 6.0).sqrt()).abs() < 1e-12);
        // Another truth under the same label does not match.
        let mut moved = first.clone();
        for s in &mut moved {
            s.truth[2] += 1e-3;
        }
        moved[1].truth = [10.0, 0.0, 0.0];
        let r =
            VerifyReport::from_stations(Triad::Accel, &raw(), &corrected(), 4, Some((0, &moved)))
                .unwrap();
        assert_eq!(r.agreement.unwrap().stations, 1);
        moved[1].label = "other".into();
        let r =
            VerifyReport::from_stations(Triad::Accel, &raw(), &corrected(), 4, Some((0, &moved)))
                .unwrap();
        assert_eq!(r.agreement, None);
    }

    #[test]
    fn inconsistent_stations_are_refused() {
        let t = Triad::Accel;
        assert_eq!(
            VerifyReport::from_stations(t, &[], &[], 1, None),
            Err(VerifyError::Empty)
        );
        assert!(matches!(
            VerifyReport::from_stations(t, &raw(), &corrected()[..1], 1, None),
            Err(VerifyError::Count {
                raw: 2,
                corrected: 1
            })
        ));
        let mut c = corrected();
        c.swap(0, 1);
        assert!(matches!(
            VerifyReport::from_stations(t, &raw(), &c, 1, None),
            Err(VerifyError::Mismatch { index: 0, .. })
        ));
        let mut c = corrected();
        c[0].cov = None;
        assert!(matches!(
            VerifyReport::from_stations(t, &raw(), &c, 1, None),
            Err(VerifyError::Station { .. })
        ));
        let mut c = corrected();
        c[1].mean[0] = f64::NAN;
        assert!(VerifyReport::from_stations(t, &raw(), &c, 1, None).is_err());
    }
}
