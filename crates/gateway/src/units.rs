//! Conversion of wire samples to what the store keeps: physical units (m/s², deg/s, °C) via
//! the protocol's quantisation (`borelink_proto::quant`: accel 0.0005 m/s², gyro
//! 0.005 deg/s, temperature 0.01 °C per count), and per-sample node timestamps from a
//! batch's start time and nominal rate.

use borelink_proto::QuantSample;

pub use borelink_proto::PhysicalSample as Physical;

/// Dequantises one sample with the protocol's quanta.
pub fn dequantise(q: &QuantSample) -> Physical {
    q.to_physical()
}

/// Milliseconds from a batch's first sample to its sample `i` at `rate_hz` (0 = unknown
/// rate: every sample gets the batch time).
pub fn sample_offset_ms(i: usize, rate_hz: u16) -> i64 {
    if rate_hz == 0 {
        return 0;
    }
    (i as i64 * 1000) / i64::from(rate_hz)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dequantises_with_the_protocol_quanta() {
        let q = QuantSample {
            accel: [19_613, 0, -2],
            gyro: [200, -1, 0],
            temp: 2_512,
        };
        let p = dequantise(&q);
        assert!((p.accel[0] - 9.8065).abs() < 1e-9);
        assert!((p.accel[2] + 0.001).abs() < 1e-12);
        assert!((p.gyro[0] - 1.0).abs() < 1e-12);
        assert!((p.temp_c - 25.12).abs() < 1e-9);
    }

    #[test]
    fn sample_times_follow_the_rate() {
        assert_eq!(sample_offset_ms(0, 100), 0);
        assert_eq!(sample_offset_ms(3, 100), 30);
        assert_eq!(sample_offset_ms(1, 3), 333);
        assert_eq!(sample_offset_ms(5, 0), 0);
    }
}
