//! borelink sensor side: the synthetic IMU on a calibration rig ([`simulated`], [`rig`]),
//! the sensor configuration embedded in the node daemon's TOML ([`config`]) and device stream
//! parsers: the VectorNav VN-100 ASCII `$VNIMU` parser ([`vectornav`], sync, sans-IO) and,
//! with the default `serial` feature, an async [`source::VectornavSource`] reading a serial port.
//!
//! Everything here produces [`Sample`]s in physical units: acceleration in m/s², angular rate
//! in deg/s, temperature in °C, time in seconds. Quantisation into the wire format is done by
//! the node runtime, not here.
#![forbid(unsafe_code)]

pub mod config;
#[doc(hidden)]
pub mod fuzz_entry;
pub mod rig;
pub mod simulated;
#[cfg(feature = "serial")]
pub mod source;
pub mod vectornav;

pub use config::{ConfigError, SensorConfig, SimulatedConfig, TemperatureProfile, TriadConfig};
pub use rig::{Pose, Rig, Rotation, Turn};
pub use simulated::{SimulatedImu, Truth};
pub use vectornav::{VnError, VnImu, VnParser, VnStats};

use serde::{Deserialize, Serialize};

/// Standard gravity in m/s², the default local gravity.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// One IMU sample in physical units.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Sample time in seconds (simulator: since start; device: host receive time since the
    /// source was opened).
    pub t: f64,
    /// Specific force x, y, z in m/s² (at rest, level, z = +g).
    pub accel: [f64; 3],
    /// Angular rate x, y, z in deg/s.
    pub gyro: [f64; 3],
    /// Sensor temperature in °C.
    pub temp_c: f64,
}
