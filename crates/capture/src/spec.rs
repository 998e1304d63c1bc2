//! What one station capture needs to know ([`StationSpec`]), built by the caller from a plan
//! station, its defaults, and the checks that make a capture from it well defined
//! ([`StationSpec::validate`], [`SpecError`]).

use alloc::string::String;

use borelink_calib::station::MIN_SAMPLES_FOR_COVARIANCE;
use borelink_calib::{Triad, Vec3};

use crate::time::Duration;

/// Default number of samples collected per station.
pub const DEFAULT_SAMPLES: usize = 1000;
/// Default settle time after the rig reports it is in place.
pub const DEFAULT_SETTLE: Duration = Duration::from_secs(2);
/// Default stillness window, samples.
pub const DEFAULT_WINDOW: usize = 100;
/// Default limit on the windowed accelerometer standard deviation, m/s².
pub const DEFAULT_ACCEL_STD_MAX: f64 = 0.05;
/// Default limit on the windowed gyroscope standard deviation, deg/s.
pub const DEFAULT_GYRO_STD_MAX: f64 = 0.5;
/// Default station timeout (per attempt).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(120);
/// Default silence timeout.
pub const DEFAULT_SILENCE: Duration = Duration::from_secs(2);
/// Default number of re-captures allowed before the station fails.
pub const DEFAULT_MAX_RECAPTURES: u32 = 3;
/// Largest stillness window accepted: bounds a capture's memory (six `f64` per sample,
/// 480 kB at this size).
pub const MAX_WINDOW: usize = 10_000;

/// One station to capture.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StationSpec {
    /// Label carried into the captured [`borelink_calib::Station`] and the diagnostics.
    pub label: String,
    /// Which triad the station measures: its mean and covariance are of this quantity.
    pub triad: Triad,
    /// The known input (gravity vector in m/s², or rate vector in deg/s).
    pub truth: Vec3,
    /// Samples to collect, N (at least 4, so that the sample covariance exists).
    pub samples: usize,
    /// Time after [`crate::StationCapture::start`] during which samples are not looked at
    /// (the rig and the sensor settle).
    pub settle: Duration,
    /// Stillness window, samples: the standard deviations are taken over the last `window`
    /// consecutive samples (2 ..= [`MAX_WINDOW`]).
    pub window: usize,
    /// Limit on each accelerometer axis' windowed standard deviation (m/s²); `None`: not
    /// checked (e.g. on a turntable, where the accelerometer sees the rotation).
    pub accel_std_max: Option<f64>,
    /// Limit on each gyroscope axis' windowed standard deviation about its window mean
    /// (deg/s); on a turntable this is the steadiness of the rate. `None`: not checked.
    pub gyro_std_max: Option<f64>,
    /// Longest an attempt may take (settling, waiting for stillness and collecting; the clock
    /// restarts at each re-capture) before the station fails.
    pub timeout: Duration,
    /// No new sample for this long during collection: the collected samples are dropped and
    /// the station is re-captured once samples resume.
    pub silence_timeout: Duration,
    /// Re-captures allowed; the next reason to re-capture fails the station.
    pub max_recaptures: u32,
    /// A known-angle turn ([`crate::TurnCapture`]) instead of a still or turntable station:
    /// `samples` is then only the expected count (progress), `settle` is not used, and the
    /// gyroscope limit is required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn: Option<TurnSpec>,
}

/// What a known-angle turn station turns through.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TurnSpec {
    /// Rotation vector, degrees (`axis/|axis| · angle`, clockwise positive).
    pub angle_deg: Vec3,
    /// The rig's rate, deg/s (> 0): the turn is expected to last `|angle|/rate`.
    pub rate_deg_s: f64,
}

impl TurnSpec {
    /// Norm of the rotation vector, degrees.
    pub fn angle_norm(&self) -> f64 {
        let a = self.angle_deg;
        libm::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    }

    /// The turn's expected duration, `|angle|/rate` (saturating at `Duration::MAX`).
    pub fn expected_duration(&self) -> Duration {
        Duration::try_from_secs_f64(self.angle_norm() / self.rate_deg_s).unwrap_or(Duration::MAX)
    }
}

/// Why a [`StationSpec`] cannot be captured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// Fewer samples than the covariance needs.
    #[error("station '{label}': {samples} sample(s) per station; at least {min} are needed")]
    TooFewSamples {
        /// Station label.
        label: String,
        /// Samples asked for.
        samples: usize,
        /// Fewest accepted.
        min: usize,
    },
    /// Window outside `2..=MAX_WINDOW`.
    #[error("station '{label}': stillness window of {window} samples; must be 2 to {max}")]
    Window {
        /// Station label.
        label: String,
        /// Window asked for.
        window: usize,
        /// Largest accepted.
        max: usize,
    },
    /// A threshold is not a finite positive number, or neither quantity is checked.
    #[error("station '{label}': {what}")]
    Threshold {
        /// Station label.
        label: String,
        /// What is wrong.
        what: &'static str,
    },
    /// The truth has a NaN or infinite component.
    #[error("station '{label}': non-finite truth")]
    Truth {
        /// Station label.
        label: String,
    },
    /// The timeouts cannot work (zero, or a station timeout not longer than the settle time).
    #[error("station '{label}': {what}")]
    Timeouts {
        /// Station label.
        label: String,
        /// What is wrong.
        what: &'static str,
    },
}

impl StationSpec {
    /// A spec with the documented defaults: [`DEFAULT_SAMPLES`], [`DEFAULT_SETTLE`],
    /// [`DEFAULT_WINDOW`], both thresholds ([`DEFAULT_ACCEL_STD_MAX`],
    /// [`DEFAULT_GYRO_STD_MAX`]), [`DEFAULT_TIMEOUT`], [`DEFAULT_SILENCE`],
    /// [`DEFAULT_MAX_RECAPTURES`].
    pub fn new(label: impl Into<String>, triad: Triad, truth: Vec3) -> Self {
        StationSpec {
            label: label.into(),
            triad,
            truth,
            samples: DEFAULT_SAMPLES,
            settle: DEFAULT_SETTLE,
            window: DEFAULT_WINDOW,
            accel_std_max: Some(DEFAULT_ACCEL_STD_MAX),
            gyro_std_max: Some(DEFAULT_GYRO_STD_MAX),
            timeout: DEFAULT_TIMEOUT,
            silence_timeout: DEFAULT_SILENCE,
            max_recaptures: DEFAULT_MAX_RECAPTURES,
            turn: None,
        }
    }

    /// Check that a capture from this spec is well defined.
    pub fn validate(&self) -> Result<(), SpecError> {
        let label = || self.label.clone();
        if self.samples < MIN_SAMPLES_FOR_COVARIANCE {
            return Err(SpecError::TooFewSamples {
                label: label(),
                samples: self.samples,
                min: MIN_SAMPLES_FOR_COVARIANCE,
            });
        }
        if !(2..=MAX_WINDOW).contains(&self.window) {
            return Err(SpecError::Window {
                label: label(),
                window: self.window,
                max: MAX_WINDOW,
            });
        }
        let bad = |t: Option<f64>| t.is_some_and(|v| !(v.is_finite() && v > 0.0));
        if bad(self.accel_std_max) {
            return Err(SpecError::Threshold {
                label: label(),
                what: "accel std limit must be a finite positive number",
            });
        }
        if bad(self.gyro_std_max) {
            return Err(SpecError::Threshold {
                label: label(),
                what: "gyro std limit must be a finite positive number",
            });
        }
        if self.accel_std_max.is_none() && self.gyro_std_max.is_none() {
            return Err(SpecError::Threshold {
                label: label(),
                what: "no stillness threshold: give an accel or a gyro std limit",
            });
        }
        if !self.truth.iter().all(|v| v.is_finite()) {
            return Err(SpecError::Truth { label: label() });
        }
        if self.silence_timeout.is_zero() {
            return Err(SpecError::Timeouts {
                label: label(),
                what: "silence timeout must be positive",
            });
        }
        if let Some(t) = &self.turn {
            let a = t.angle_norm();
            if !(a.is_finite() && a > 0.0 && t.rate_deg_s.is_finite() && t.rate_deg_s > 0.0) {
                return Err(SpecError::Threshold {
                    label: label(),
                    what: "a turn needs a finite non-zero angle and a finite positive rate",
                });
            }
            if self.triad != Triad::Gyro || self.gyro_std_max.is_none() {
                return Err(SpecError::Threshold {
                    label: label(),
                    what: "a turn is a gyroscope station with a gyro std limit",
                });
            }
            if self.timeout <= t.expected_duration() {
                return Err(SpecError::Timeouts {
                    label: label(),
                    what: "station timeout must be longer than the turn",
                });
            }
        }
        if self.timeout <= self.settle {
            return Err(SpecError::Timeouts {
                label: label(),
                what: "station timeout must be longer than the settle time",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> StationSpec {
        StationSpec::new("s", Triad::Accel, [0.0, 0.0, 9.8])
    }

    #[test]
    fn defaults_are_valid() {
        assert_eq!(spec().validate(), Ok(()));
        assert_eq!(spec().samples, 1000);
    }

    #[test]
    fn each_bad_field_is_refused() {
        let cases: [fn(&mut StationSpec); 9] = [
            |s| s.samples = 3,
            |s| s.window = 1,
            |s| s.window = MAX_WINDOW + 1,
            |s| s.accel_std_max = Some(f64::NAN),
            |s| s.gyro_std_max = Some(0.0),
            |s| {
                s.accel_std_max = None;
                s.gyro_std_max = None
            },
            |s| s.truth[1] = f64::INFINITY,
            |s| s.silence_timeout = Duration::ZERO,
            |s| s.timeout = s.settle,
        ];
        for (i, f) in cases.iter().enumerate() {
            let mut s = spec();
            f(&mut s);
            assert!(s.validate().is_err(), "case {i} accepted");
        }
        let mut s = spec();
        s.accel_std_max = None;
        assert_eq!(s.validate(), Ok(()));
    }
}
