//! Sensor configuration as the node daemon's TOML embeds it (`[[sensor]]` tables): a tagged
//! [`SensorConfig`] (`kind = "simulated"` or `kind = "vectornav"`), the simulated sensor's
//! error model per triad with MPU-9255-class defaults for every omitted key, the temperature
//! profile, and validation. Every key is documented in `docs/media.md`.

use borelink_config::check;
use serde::{Deserialize, Serialize};

use crate::rig::{Pose, Rotation};
use crate::STANDARD_GRAVITY;

/// A 3×3 matrix, row-major: `m[i][j]` multiplies `true[j]` into `measured[i]`.
pub type Mat3 = [[f64; 3]; 3];

/// Highest simulated sample rate accepted, Hz.
pub const MAX_RATE_HZ: f64 = 10_000.0;

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The named key holds a value outside its domain.
    #[error("sensor config `{key}`: {reason}")]
    Invalid {
        /// Dotted key name, e.g. `accel.noise_density`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

impl From<borelink_config::Invalid> for ConfigError {
    fn from(e: borelink_config::Invalid) -> Self {
        invalid(e.key, e.reason)
    }
}

/// One `[[sensor]]` entry. Its position in the node's sensor list is its sensor index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
// Parsed once at start-up; boxing would only complicate matching for the daemons.
#[allow(clippy::large_enum_variant)]
pub enum SensorConfig {
    /// The synthetic IMU on a simulated rig.
    Simulated(SimulatedConfig),
    /// A VectorNav VN-100 streaming `$VNIMU` over a serial port.
    Vectornav(VectornavConfig),
}

impl SensorConfig {
    /// Check every value; the daemon calls this once at start.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            SensorConfig::Simulated(c) => c.validate(),
            SensorConfig::Vectornav(c) => c.validate(),
        }
    }
}

/// A VN-100 on a serial port.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VectornavConfig {
    /// Serial device path, e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// Baud rate (the VN-100 factory default is 115200).
    #[serde(default = "default_vn_baud")]
    pub baud: u32,
}

fn default_vn_baud() -> u32 {
    115_200
}

impl VectornavConfig {
    /// Check the values.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.port.is_empty() {
            return Err(invalid("port", "empty path"));
        }
        if self.baud == 0 {
            return Err(invalid("baud", "must be > 0"));
        }
        Ok(())
    }
}

/// The simulated sensor: forward model `measured = M(T)·true + b(T) + bias walk + noise`
/// with `M(T) = m + (T − t0_c)·mt` and `b(T) = b + (T − t0_c)·bt`, per triad.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatedConfig {
    /// Output sample rate in Hz.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Seed of the ChaCha8 noise generator; the same seed gives the same samples.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Local gravity in m/s².
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// Reference temperature `T0` of the temperature model, °C.
    #[serde(default = "default_t0")]
    pub t0_c: f64,
    /// RMS noise of the temperature reading, °C.
    #[serde(default = "default_temp_noise")]
    pub temp_noise_c: f64,
    /// Accelerometer error model (units m/s²).
    #[serde(default)]
    pub accel: TriadConfig,
    /// Gyroscope error model (units deg/s).
    #[serde(default)]
    pub gyro: TriadConfig,
    /// Temperature of the sensor over time.
    #[serde(default)]
    pub temperature: TemperatureProfile,
    /// Initial rig pose.
    #[serde(default)]
    pub pose: Pose,
    /// Initial turntable rotation (none: the rig is still).
    #[serde(default)]
    pub rotation: Option<Rotation>,
}

fn default_rate() -> f64 {
    20.0
}
fn default_seed() -> u64 {
    1
}
fn default_gravity() -> f64 {
    STANDARD_GRAVITY
}
fn default_t0() -> f64 {
    25.0
}
fn default_temp_noise() -> f64 {
    0.01
}

impl Default for SimulatedConfig {
    fn default() -> Self {
        SimulatedConfig {
            rate_hz: default_rate(),
            seed: default_seed(),
            gravity: default_gravity(),
            t0_c: default_t0(),
            temp_noise_c: default_temp_noise(),
            accel: TriadConfig::default(),
            gyro: TriadConfig::default(),
            temperature: TemperatureProfile::default(),
            pose: Pose::default(),
            rotation: None,
        }
    }
}

/// One triad's error model as written in the config; every key is optional and falls back
/// to the triad's MPU-9255-class default ([`TriadModel::default_accel`] /
/// [`TriadModel::default_gyro`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TriadConfig {
    /// Scale / cross-axis / misalignment matrix M0 (row-major).
    pub m: Option<Mat3>,
    /// Bias b0 (m/s² or deg/s).
    pub b: Option<[f64; 3]>,
    /// Temperature slope of M, per °C.
    pub mt: Option<Mat3>,
    /// Temperature slope of b, units per °C.
    pub bt: Option<[f64; 3]>,
    /// White noise density: m/s²/√Hz (accel) or deg/s/√Hz (gyro).
    pub noise_density: Option<f64>,
    /// Bias random walk: units/√s (standard deviation of the bias change after 1 s).
    pub bias_walk: Option<f64>,
}

/// One triad's fully resolved error model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriadModel {
    /// M0.
    pub m: Mat3,
    /// b0.
    pub b: [f64; 3],
    /// dM/dT per °C.
    pub mt: Mat3,
    /// db/dT per °C.
    pub bt: [f64; 3],
    /// Noise density per √Hz.
    pub noise_density: f64,
    /// Bias random walk per √s.
    pub bias_walk: f64,
}

fn diag(d: f64) -> Mat3 {
    [[d, 0.0, 0.0], [0.0, d, 0.0], [0.0, 0.0, d]]
}

impl TriadModel {
    /// MPU-9255-class accelerometer: scale ±2 %, cross-axis ≈ 1 %, bias 30–50 mg,
    /// bias tempco 0.4–0.7 mg/°C, scale tempco 0.02 %/°C, 300 µg/√Hz.
    pub fn default_accel() -> Self {
        let mg = STANDARD_GRAVITY * 1e-3;
        TriadModel {
            m: [
                [1.021, 0.012, -0.008],
                [-0.010, 0.987, 0.015],
                [0.006, -0.011, 1.013],
            ],
            b: [40.0 * mg, -30.0 * mg, 50.0 * mg],
            mt: diag(2e-4),
            bt: [0.5 * mg, -0.4 * mg, 0.7 * mg],
            noise_density: 300e-6 * STANDARD_GRAVITY,
            bias_walk: 2e-5,
        }
    }

    /// MPU-9255-class gyroscope: scale ±2.5 %, cross-axis ≈ 1 %, bias ≈ 1 deg/s,
    /// bias tempco 0.01–0.02 deg/s/°C, 0.01 deg/s/√Hz.
    pub fn default_gyro() -> Self {
        TriadModel {
            m: [
                [1.015, -0.009, 0.011],
                [0.007, 0.982, -0.013],
                [-0.012, 0.010, 1.024],
            ],
            b: [0.8, -1.5, 0.6],
            mt: diag(3e-4),
            bt: [0.01, -0.015, 0.02],
            noise_density: 0.01,
            bias_walk: 5e-4,
        }
    }

    /// Fill the keys `cfg` omits from `self`.
    pub fn overlay(self, cfg: &TriadConfig) -> Self {
        TriadModel {
            m: cfg.m.unwrap_or(self.m),
            b: cfg.b.unwrap_or(self.b),
            mt: cfg.mt.unwrap_or(self.mt),
            bt: cfg.bt.unwrap_or(self.bt),
            noise_density: cfg.noise_density.unwrap_or(self.noise_density),
            bias_walk: cfg.bias_walk.unwrap_or(self.bias_walk),
        }
    }

    fn validate(&self, triad: &str) -> Result<(), ConfigError> {
        let all_finite = self
            .m
            .iter()
            .chain(self.mt.iter())
            .flatten()
            .chain(self.b.iter())
            .chain(self.bt.iter())
            .all(|v| v.is_finite());
        if !all_finite {
            return Err(invalid(triad, "m, b, mt and bt must be finite numbers"));
        }
        check::non_negative(&format!("{triad}.noise_density"), self.noise_density)?;
        check::non_negative(&format!("{triad}.bias_walk"), self.bias_walk)?;
        Ok(())
    }
}

impl SimulatedConfig {
    /// The accelerometer model with defaults filled in.
    pub fn accel_model(&self) -> TriadModel {
        TriadModel::default_accel().overlay(&self.accel)
    }

    /// The gyroscope model with defaults filled in.
    pub fn gyro_model(&self) -> TriadModel {
        TriadModel::default_gyro().overlay(&self.gyro)
    }

    /// Check every value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= MAX_RATE_HZ) {
            return Err(invalid("rate_hz", format!("must be in (0, {MAX_RATE_HZ}]")));
        }
        check::positive("gravity", self.gravity)?;
        if !self.t0_c.is_finite() {
            return Err(invalid("t0_c", "must be finite"));
        }
        check::non_negative("temp_noise_c", self.temp_noise_c)?;
        self.accel_model().validate("accel")?;
        self.gyro_model().validate("gyro")?;
        self.temperature.validate()?;
        self.pose.validate()?;
        if let Some(r) = &self.rotation {
            r.validate()?;
        }
        Ok(())
    }
}

/// Sensor temperature as a function of time since start.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TemperatureProfile {
    /// A fixed temperature.
    Constant {
        /// °C.
        celsius: f64,
    },
    /// Linear from `start_c` at `rate_c_per_min`, holding at `end_c` once reached.
    Ramp {
        /// Temperature at t = 0, °C.
        start_c: f64,
        /// Slope, °C per minute (sign is taken from `end_c − start_c`).
        rate_c_per_min: f64,
        /// Final temperature, °C.
        end_c: f64,
    },
    /// `mean_c + amplitude_c · sin(2π t / period_s)`.
    Sine {
        /// Mean, °C.
        mean_c: f64,
        /// Amplitude, °C.
        amplitude_c: f64,
        /// Period, s.
        period_s: f64,
    },
}

impl Default for TemperatureProfile {
    fn default() -> Self {
        TemperatureProfile::Constant { celsius: 25.0 }
    }
}

impl TemperatureProfile {
    /// Temperature at `t` seconds since start, °C.
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            TemperatureProfile::Constant { celsius } => celsius,
            TemperatureProfile::Ramp {
                start_c,
                rate_c_per_min,
                end_c,
            } => {
                let span = end_c - start_c;
                let moved = rate_c_per_min.abs() / 60.0 * t.max(0.0);
                if moved >= span.abs() {
                    end_c
                } else {
                    start_c + moved * span.signum()
                }
            }
            TemperatureProfile::Sine {
                mean_c,
                amplitude_c,
                period_s,
            } => mean_c + amplitude_c * (2.0 * core::f64::consts::PI * t / period_s).sin(),
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let ok = match *self {
            TemperatureProfile::Constant { celsius } => celsius.is_finite(),
            TemperatureProfile::Ramp {
                start_c,
                rate_c_per_min,
                end_c,
            } => start_c.is_finite() && rate_c_per_min.is_finite() && end_c.is_finite(),
            TemperatureProfile::Sine {
                mean_c,
                amplitude_c,
                period_s,
            } => {
                check::positive("temperature.period_s", period_s)?;
                mean_c.is_finite() && amplitude_c.is_finite()
            }
        };
        if ok {
            Ok(())
        } else {
            Err(invalid("temperature", "values must be finite"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn omitted_keys_take_defaults_per_triad() {
        let cfg: SimulatedConfig = toml::from_str("[accel]\nb = [0.1, 0.2, 0.3]\n").unwrap();
        let a = cfg.accel_model();
        assert_eq!(a.b, [0.1, 0.2, 0.3]);
        assert_eq!(a.m, TriadModel::default_accel().m);
        assert_eq!(cfg.gyro_model(), TriadModel::default_gyro());
        assert_eq!(cfg.rate_hz, 20.0);
        cfg.validate().unwrap();
    }

    #[test]
    fn ramp_and_sine_profiles() {
        let r = TemperatureProfile::Ramp {
            start_c: 20.0,
            rate_c_per_min: 6.0,
            end_c: 10.0,
        };
        assert_eq!(r.at(0.0), 20.0);
        assert!((r.at(30.0) - 17.0).abs() < 1e-12);
        assert_eq!(r.at(1e6), 10.0);
        let s = TemperatureProfile::Sine {
            mean_c: 30.0,
            amplitude_c: 5.0,
            period_s: 40.0,
        };
        assert!((s.at(10.0) - 35.0).abs() < 1e-12);
    }

    #[test]
    fn invalid_values_name_their_key() {
        let mut cfg = SimulatedConfig {
            rate_hz: 0.0,
            ..Default::default()
        };
        assert!(
            matches!(cfg.validate(), Err(ConfigError::Invalid { key, .. }) if key == "rate_hz")
        );
        cfg.rate_hz = 10.0;
        cfg.gyro.noise_density = Some(-1.0);
        assert!(
            matches!(cfg.validate(), Err(ConfigError::Invalid { key, .. }) if key == "gyro.noise_density")
        );
        cfg.gyro.noise_density = None;
        cfg.accel.b = Some([f64::NAN, 0.0, 0.0]);
        assert!(cfg.validate().is_err());
    }
}
