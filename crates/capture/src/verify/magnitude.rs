//! Verification without a truth (fixture-free plans, issue 12 item 4): the gravity
//! magnitude of the raw and the corrected station means against the local gravity `g`,
//! at fresh still poses whose orientation is unknown.
//!
//! Definitions (keys of [`MagnitudeCheck`], a contract like the rest of the report):
//! `error_before` = RMS over stations of `|raw mean| − g`; `error_after` the same of
//! `|corrected mean| − g`; `noise_floor` = RMS over stations of the standard error of the
//! corrected magnitude, `√(ĉᵀ (S/n) ĉ)` with `ĉ` the corrected mean's direction and `S` its
//! sample covariance (the magnitude's noise from the mean's noise alone).

use alloc::string::String;
use alloc::vec::Vec;

use borelink_calib::{Station, Triad, Vec3};

use super::{rms, unit, VerifyError, VerifyReport};

/// The gravity-magnitude check of a fixture-free session (see the module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MagnitudeCheck {
    /// The local gravity the corrected magnitude must read, m/s² (the plan's `gravity`).
    pub gravity: f64,
    /// RMS over stations of `|raw mean| − g`.
    pub error_before: f64,
    /// RMS over stations of `|corrected mean| − g`.
    pub error_after: f64,
    /// RMS over stations of the corrected magnitude's standard error.
    pub noise_floor: f64,
    /// Per station.
    pub stations: Vec<MagnitudeStation>,
}

/// One station of a [`MagnitudeCheck`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MagnitudeStation {
    /// Label.
    pub label: String,
    /// Mean raw output.
    pub raw_mean: Vec3,
    /// Mean corrected output.
    pub corrected_mean: Vec3,
    /// `|raw mean|`.
    pub raw_magnitude: f64,
    /// `|corrected mean|`.
    pub corrected_magnitude: f64,
    /// Standard error of `|corrected mean|`.
    pub corrected_std_error: f64,
}

fn norm(v: &Vec3) -> f64 {
    libm::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}

impl VerifyReport {
    /// The report of a fixture-free session: the raw and corrected verification stations
    /// (same labels, in plan order; their truths are unknown and not looked at) checked by
    /// the gravity magnitude against `gravity`. `gravity_magnitude` holds the check; the
    /// top-level `error_before`, `error_after` and `noise_floor` are its figures (the
    /// magnitude is the only truth there is), `per_axis` and `stations` are empty (no
    /// per-axis truth) and there is no agreement (another sensor's poses are not these).
    pub fn from_magnitudes(
        raw: &[Station],
        corrected: &[Station],
        gravity: f64,
        params_version: u64,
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
            if r.label != c.label {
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
            let mag = norm(&c.mean);
            if !(mag.is_finite() && mag > 0.0) {
                return Err(bad("non-finite or zero corrected mean"));
            }
            let u = c.mean.map(|v| v / mag);
            let mut var = 0.0;
            for j in 0..3 {
                for k in 0..3 {
                    var += u[j] * cov[j][k] * u[k];
                }
            }
            let se = libm::sqrt(var.max(0.0) / n);
            let raw_mag = norm(&r.mean);
            if !(raw_mag.is_finite() && se.is_finite()) {
                return Err(bad("non-finite mean or standard error"));
            }
            stations.push(MagnitudeStation {
                label: c.label.clone(),
                raw_mean: r.mean,
                corrected_mean: c.mean,
                raw_magnitude: raw_mag,
                corrected_magnitude: mag,
                corrected_std_error: se,
            });
        }
        let check = MagnitudeCheck {
            gravity,
            error_before: rms(stations.iter().map(|s| s.raw_magnitude - gravity)),
            error_after: rms(stations.iter().map(|s| s.corrected_magnitude - gravity)),
            noise_floor: rms(stations.iter().map(|s| s.corrected_std_error)),
            stations,
        };
        Ok(VerifyReport {
            triad: Triad::Accel,
            error_before: check.error_before,
            error_after: check.error_after,
            noise_floor: check.noise_floor,
            unit: unit(Triad::Accel).into(),
            per_axis: Vec::new(),
            stations: Vec::new(),
            params_version,
            agreement: None,
            gravity_magnitude: Some(check),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::vec;

    fn station(label: &str, mean: Vec3, var: f64) -> Station {
        let cov = [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, var]];
        Station::from_summary(label, [0.0; 3], mean, cov, 100)
    }

    #[test]
    fn the_numbers_of_a_hand_computed_case() {
        let g = 9.8;
        let raw = vec![
            station("a", [0.0, 0.0, 10.0], 1e-4),
            station("b", [6.0, 8.0, 0.0], 1e-4),
        ];
        let corrected = vec![
            station("a", [0.0, 0.0, 9.81], 1e-4),
            // Anisotropic: only the variance along the mean's direction (3/5, 4/5, 0)
            // counts: 0.36·4e-4 + 0.64·9e-4 = 7.2e-4.
            Station::from_summary(
                "b",
                [0.0; 3],
                [5.88, 7.84, 0.0],
                [[4e-4, 0.0, 0.0], [0.0, 9e-4, 0.0], [0.0, 0.0, 1.0]],
                100,
            ),
        ];
        let r = VerifyReport::from_magnitudes(&raw, &corrected, g, 5).unwrap();
        let m = r.gravity_magnitude.as_ref().unwrap();
        // Raw: 10 − 9.8 = 0.2 both.
        assert!((m.error_before - 0.2).abs() < 1e-12);
        // Corrected: 0.01 and 0 (|(5.88, 7.84)| = 9.8).
        assert!((m.error_after - (1e-4f64 / 2.0).sqrt()).abs() < 1e-12);
        let se_a = (1e-4f64 / 100.0).sqrt();
        let se_b = (7.2e-4f64 / 100.0).sqrt();
        assert!((m.stations[1].corrected_std_error - se_b).abs() < 1e-12);
        assert!((m.noise_floor - ((se_a * se_a + se_b * se_b) / 2.0).sqrt()).abs() < 1e-12);
        assert_eq!(
            (r.error_before, r.error_after, r.noise_floor),
            (m.error_before, m.error_after, m.noise_floor)
        );
        assert!(r.per_axis.is_empty() && r.stations.is_empty() && r.agreement.is_none());
        assert_eq!((r.params_version, r.unit.as_str()), (5, "m/s^2"));
    }

    #[test]
    fn inconsistent_stations_are_refused() {
        let a = station("a", [0.0, 0.0, 9.8], 1e-4);
        let b = station("b", [0.0, 0.0, 9.8], 1e-4);
        assert_eq!(
            VerifyReport::from_magnitudes(&[], &[], 9.8, 1),
            Err(VerifyError::Empty)
        );
        assert!(matches!(
            VerifyReport::from_magnitudes(core::slice::from_ref(&a), &[b], 9.8, 1),
            Err(VerifyError::Mismatch { .. })
        ));
        let mut zero = a.clone();
        zero.mean = [0.0; 3];
        assert!(VerifyReport::from_magnitudes(core::slice::from_ref(&a), &[zero], 9.8, 1).is_err());
        let mut nocov = a.clone();
        nocov.cov = None;
        assert!(VerifyReport::from_magnitudes(&[a], &[nocov], 9.8, 1).is_err());
    }
}
