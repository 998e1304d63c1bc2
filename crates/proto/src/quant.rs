//! Quantisation of IMU samples: physical units <-> integer counts on the wire.
//!
//! | field       | unit  | quantum (resolution)      | saturating range                   |
//! |-------------|-------|---------------------------|------------------------------------|
//! | accel x,y,z | m/s²  | 0.0005 (≈ 51 µg)          | ±320 m/s² (≈ ±32.6 g), ±640 000 counts |
//! | gyro x,y,z  | deg/s | 0.005                     | ±4000 deg/s, ±800 000 counts       |
//! | temperature | °C    | 0.01                      | −100 … +300 °C, −10 000 … 30 000 counts |
//!
//! The quanta are finer than an MPU-9255 LSB at its finest ranges (accel 61 µg at ±2 g,
//! gyro 0.0076 deg/s at ±250 deg/s) and the ranges are twice the widest full scales
//! (±16 g, ±2000 deg/s), so quantisation adds no visible error. Conversion rounds to the
//! nearest count (round-trip error ≤ half a quantum inside the range); values outside the
//! range saturate at its end (so do ±∞); NaN is an error, never a panic and never a count.
//! On the wire any `i32` count is legal and decodes with [`Quantum::to_physical`].

use crate::message::QuantSample;

/// One quantised field: its quantum and saturating range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quantum {
    /// Physical value of one count.
    pub quantum: f64,
    /// Smallest count [`Quantum::to_counts`] returns.
    pub min_counts: i32,
    /// Largest count [`Quantum::to_counts`] returns.
    pub max_counts: i32,
}

/// Accelerometer: 0.0005 m/s² per count, ±320 m/s².
pub const ACCEL: Quantum = Quantum {
    quantum: 0.0005,
    min_counts: -640_000,
    max_counts: 640_000,
};

/// Gyroscope: 0.005 deg/s per count, ±4000 deg/s.
pub const GYRO: Quantum = Quantum {
    quantum: 0.005,
    min_counts: -800_000,
    max_counts: 800_000,
};

/// Temperature: 0.01 °C per count, −100 … +300 °C.
pub const TEMP: Quantum = Quantum {
    quantum: 0.01,
    min_counts: -10_000,
    max_counts: 30_000,
};

/// Why a physical value could not be quantised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum QuantError {
    #[error("value is NaN")]
    NaN,
}

/// Result of quantising one value: the count and whether it saturated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Counts {
    pub counts: i32,
    pub saturated: bool,
}

impl Quantum {
    /// Nearest count to `value`, saturating at the range; NaN is an error.
    pub fn quantise(&self, value: f64) -> Result<Counts, QuantError> {
        if value.is_nan() {
            return Err(QuantError::NaN);
        }
        let scaled = libm::round(value / self.quantum);
        if scaled > f64::from(self.max_counts) {
            Ok(Counts {
                counts: self.max_counts,
                saturated: true,
            })
        } else if scaled < f64::from(self.min_counts) {
            Ok(Counts {
                counts: self.min_counts,
                saturated: true,
            })
        } else {
            Ok(Counts {
                counts: scaled as i32,
                saturated: false,
            })
        }
    }

    /// Nearest count to `value`, saturating at the range; NaN is an error.
    pub fn to_counts(&self, value: f64) -> Result<i32, QuantError> {
        self.quantise(value).map(|c| c.counts)
    }

    /// Physical value of `counts` (exact for every `i32`, no range check).
    pub fn to_physical(&self, counts: i32) -> f64 {
        f64::from(counts) * self.quantum
    }

    /// Largest value that quantises without saturating.
    pub fn max_value(&self) -> f64 {
        self.to_physical(self.max_counts)
    }

    /// Smallest value that quantises without saturating.
    pub fn min_value(&self) -> f64 {
        self.to_physical(self.min_counts)
    }
}

/// A sample in physical units: accel m/s², gyro deg/s, temperature °C.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhysicalSample {
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
    pub temp_c: f64,
}

impl QuantSample {
    /// Quantises a physical sample; returns the sample and whether any field saturated.
    pub fn from_physical(p: &PhysicalSample) -> Result<(QuantSample, bool), QuantError> {
        let mut saturated = false;
        let mut q = |quantum: &Quantum, v: f64| -> Result<i32, QuantError> {
            let c = quantum.quantise(v)?;
            saturated |= c.saturated;
            Ok(c.counts)
        };
        let s = QuantSample {
            accel: [
                q(&ACCEL, p.accel[0])?,
                q(&ACCEL, p.accel[1])?,
                q(&ACCEL, p.accel[2])?,
            ],
            gyro: [
                q(&GYRO, p.gyro[0])?,
                q(&GYRO, p.gyro[1])?,
                q(&GYRO, p.gyro[2])?,
            ],
            temp: q(&TEMP, p.temp_c)?,
        };
        Ok((s, saturated))
    }

    /// The sample in physical units.
    pub fn to_physical(&self) -> PhysicalSample {
        PhysicalSample {
            accel: self.accel.map(|c| ACCEL.to_physical(c)),
            gyro: self.gyro.map(|c| GYRO.to_physical(c)),
            temp_c: TEMP.to_physical(self.temp),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn check_round_trip(q: &Quantum, v: f64) {
        let c = q.quantise(v).unwrap();
        assert!(!c.saturated);
        let back = q.to_physical(c.counts);
        assert!(
            (back - v).abs() <= q.quantum * (0.5 + 1e-9),
            "{v} -> {} -> {back}",
            c.counts
        );
    }

    proptest! {
        #[test]
        fn accel_round_trip_within_half_quantum(v in -320.0f64..=320.0) {
            check_round_trip(&ACCEL, v);
        }

        #[test]
        fn gyro_round_trip_within_half_quantum(v in -4000.0f64..=4000.0) {
            check_round_trip(&GYRO, v);
        }

        #[test]
        fn temp_round_trip_within_half_quantum(v in -100.0f64..=300.0) {
            check_round_trip(&TEMP, v);
        }

        #[test]
        fn counts_round_trip_exactly(c in any::<i32>()) {
            let q = ACCEL;
            let v = q.to_physical(c);
            if (q.min_counts..=q.max_counts).contains(&c) {
                prop_assert_eq!(q.to_counts(v).unwrap(), c);
            }
        }
    }

    #[test]
    fn bounds_and_saturation() {
        for q in [ACCEL, GYRO, TEMP] {
            assert_eq!(q.to_counts(q.max_value()).unwrap(), q.max_counts);
            assert_eq!(q.to_counts(q.min_value()).unwrap(), q.min_counts);
            let hi = q.quantise(q.max_value() + q.quantum).unwrap();
            assert_eq!(
                hi,
                Counts {
                    counts: q.max_counts,
                    saturated: true
                }
            );
            let lo = q.quantise(q.min_value() - q.quantum).unwrap();
            assert_eq!(
                lo,
                Counts {
                    counts: q.min_counts,
                    saturated: true
                }
            );
            assert_eq!(q.to_counts(f64::INFINITY).unwrap(), q.max_counts);
            assert_eq!(q.to_counts(f64::NEG_INFINITY).unwrap(), q.min_counts);
            assert_eq!(q.to_counts(f64::NAN), Err(QuantError::NaN));
            // Half a quantum rounds away from zero, just below rounds down.
            assert_eq!(q.to_counts(q.quantum * 0.49).unwrap(), 0);
            assert_eq!(q.to_counts(-q.quantum * 0.51).unwrap(), -1);
        }
        // Full scale of the MPU-9255 fits without saturating.
        assert!(ACCEL.max_value() >= 16.0 * 9.80665 * 2.0);
        assert!(GYRO.max_value() >= 2000.0 * 2.0);
        assert_eq!(ACCEL.to_counts(9.80665).unwrap(), 19_613);
        assert_eq!(TEMP.to_counts(25.0).unwrap(), 2500);
    }

    #[test]
    fn physical_sample_round_trip_and_nan() {
        let p = PhysicalSample {
            accel: [0.1, -0.2, 9.80665],
            gyro: [1.0, -2.5, 100.0],
            temp_c: 42.42,
        };
        let (q, sat) = QuantSample::from_physical(&p).unwrap();
        assert!(!sat);
        let back = q.to_physical();
        for i in 0..3 {
            assert!((back.accel[i] - p.accel[i]).abs() <= ACCEL.quantum / 2.0 + 1e-12);
            assert!((back.gyro[i] - p.gyro[i]).abs() <= GYRO.quantum / 2.0 + 1e-12);
        }
        assert!((back.temp_c - p.temp_c).abs() <= TEMP.quantum / 2.0 + 1e-12);
        let bad = PhysicalSample {
            temp_c: f64::NAN,
            ..p
        };
        assert_eq!(QuantSample::from_physical(&bad), Err(QuantError::NaN));
        let big = PhysicalSample {
            accel: [1e9, 0.0, 0.0],
            ..p
        };
        assert!(QuantSample::from_physical(&big).unwrap().1);
    }
}
