//! Conversion of wire samples to what the store keeps: physical units (m/s², deg/s, °C) via
//! the protocol's quantisation, and per-sample node timestamps from a batch's start and rate.

use borelink_proto::QuantSample;

/// One sample in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Physical {
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
    pub temp_c: f64,
}

// PROVISIONAL until borelink-proto's quantisation module lands (then these come from it).
const ACCEL_QUANTUM: f64 = 1e-4;
const GYRO_QUANTUM: f64 = 1e-3;
const TEMP_QUANTUM: f64 = 1e-2;

/// Dequantises one sample with the protocol's quanta.
pub fn dequantise(q: &QuantSample) -> Physical {
    Physical {
        accel: q.accel.map(|c| f64::from(c) * ACCEL_QUANTUM),
        gyro: q.gyro.map(|c| f64::from(c) * GYRO_QUANTUM),
        temp_c: f64::from(q.temp) * TEMP_QUANTUM,
    }
}

/// Milliseconds from a batch's first sample to its sample `i` at `rate_hz` (0 = unknown
/// rate: every sample gets the batch time).
pub fn sample_offset_ms(i: usize, rate_hz: u16) -> i64 {
    if rate_hz == 0 {
        return 0;
    }
    (i as i64 * 1000) / i64::from(rate_hz)
}
