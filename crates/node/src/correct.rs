//! The correction stage: applies the active parameter set of each sensor and triad to every
//! sample, `true ≈ M(T)⁻¹ · (measured − b(T))` with `M(T) = M0 + (T − T0)·Mt`,
//! `b(T) = b0 + (T − T0)·bt` (via `borelink_calib`).
//!
//! A triad with no parameter set passes through unchanged (version 0). If `M(T)` is singular
//! at the sample's temperature (temperature terms that extrapolate badly), that sample is
//! corrected with the reference-temperature parameters `M0`, `b0` instead (which passed
//! validation, so they always invert) and the fallback is counted. `T` is taken at the wire's
//! temperature quantum ([`TEMP_STEP_C`]); `M(T)⁻¹` is computed once per step and cached.

use borelink_calib::model::{Corrector, TriadParams};
use borelink_imu::Sample;
use borelink_proto::{CorrectedReading, ParamBody, Triad};

use crate::validate::triad_params;

#[derive(Clone, Debug)]
struct Active {
    version: u64,
    params: TriadParams,
    reference: Corrector,
    /// `M(T)⁻¹`, `b(T)` for the last temperature step seen (see [`TEMP_STEP_C`]).
    cached: Option<(i64, Result<Corrector, ()>)>,
}

/// Temperature resolution of the correction: `T` is rounded to this step (the wire's
/// temperature quantum, so the gateway can reproduce a corrected value from the raw one)
/// and `M(T)⁻¹` is computed once per step, not per sample.
pub const TEMP_STEP_C: f64 = 0.01;

impl Active {
    fn correct(&mut self, measured: [f64; 3], temp_c: f64) -> Option<[f64; 3]> {
        if !temp_c.is_finite() {
            return None;
        }
        let key = (temp_c / TEMP_STEP_C).round() as i64;
        let corrector = match &self.cached {
            Some((k, c)) if *k == key => c,
            _ => {
                let (m, b) = self.params.at_temperature(key as f64 * TEMP_STEP_C);
                let c = Corrector::new(m, b).map_err(|_| ());
                &self.cached.insert((key, c)).1
            }
        };
        corrector.as_ref().ok()?.apply(measured).ok()
    }
}

/// One sample after the correction stage, in physical units (f64).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corrected {
    pub t: f64,
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
    pub temp_c: f64,
}

impl Corrected {
    /// The sample as carried in `NodeStatus`.
    pub fn reading(&self) -> CorrectedReading {
        CorrectedReading {
            accel: self.accel.map(|v| v as f32),
            gyro: self.gyro.map(|v| v as f32),
            temp_c: self.temp_c as f32,
        }
    }

    /// As an IMU sample (for quantisation).
    pub fn as_sample(&self) -> Sample {
        Sample {
            t: self.t,
            accel: self.accel,
            gyro: self.gyro,
            temp_c: self.temp_c,
        }
    }
}

/// A parameter set checked and precomputed by [`CorrectionStage::prepare`].
#[derive(Clone, Debug)]
pub struct Prepared {
    sensor: usize,
    slot: usize,
    active: Active,
}

/// The active correction of every sensor of the node.
#[derive(Clone, Debug)]
pub struct CorrectionStage {
    sensors: Vec<[Option<Active>; 2]>,
    fallbacks: u64,
}

fn slot(triad: Triad) -> usize {
    match triad {
        Triad::Accel => 0,
        Triad::Gyro => 1,
    }
}

/// Why a set could not be installed in the stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StageError {
    #[error("sensor {0} does not exist on this node")]
    UnknownSensor(u8),
    #[error("reference-temperature matrix cannot be inverted")]
    Singular,
}

impl CorrectionStage {
    /// A stage for `sensor_count` sensors, all uncorrected.
    pub fn new(sensor_count: usize) -> Self {
        CorrectionStage {
            sensors: vec![[None, None]; sensor_count],
            fallbacks: 0,
        }
    }

    /// Installs a (validated) parameter set for its sensor and triad.
    pub fn install(&mut self, body: &ParamBody) -> Result<(), StageError> {
        let prepared = self.prepare(body)?;
        self.commit(prepared);
        Ok(())
    }

    /// Checks that `body` can be installed and precomputes it, changing nothing; the
    /// runtime prepares before persisting and commits after, so a set is either on disk and
    /// active or neither.
    pub fn prepare(&self, body: &ParamBody) -> Result<Prepared, StageError> {
        if usize::from(body.sensor) >= self.sensors.len() {
            return Err(StageError::UnknownSensor(body.sensor));
        }
        let params = triad_params(body);
        let reference = Corrector::from_params(&params).map_err(|_| StageError::Singular)?;
        Ok(Prepared {
            sensor: usize::from(body.sensor),
            slot: slot(body.triad),
            active: Active {
                version: body.version,
                params,
                reference,
                cached: None,
            },
        })
    }

    /// Makes a prepared set active.
    pub fn commit(&mut self, prepared: Prepared) {
        if let Some(entry) = self.sensors.get_mut(prepared.sensor) {
            entry[prepared.slot] = Some(prepared.active);
        }
    }

    /// Version of the active set of a sensor's triad; 0 when uncorrected.
    pub fn version(&self, sensor: u8, triad: Triad) -> u64 {
        self.sensors
            .get(usize::from(sensor))
            .and_then(|s| s[slot(triad)].as_ref())
            .map_or(0, |a| a.version)
    }

    /// Samples corrected with reference-temperature parameters because `M(T)` was singular.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// Applies the stage to one sample of `sensor` (an unknown sensor passes through).
    pub fn correct(&mut self, sensor: u8, sample: &Sample) -> Corrected {
        let mut out = Corrected {
            t: sample.t,
            accel: sample.accel,
            gyro: sample.gyro,
            temp_c: sample.temp_c,
        };
        let Some(entry) = self.sensors.get_mut(usize::from(sensor)) else {
            return out;
        };
        let mut fallbacks = 0;
        for (i, active) in entry.iter_mut().enumerate() {
            let Some(active) = active else { continue };
            let target = if i == 0 {
                &mut out.accel
            } else {
                &mut out.gyro
            };
            let measured = *target;
            match active.correct(measured, sample.temp_c) {
                Some(v) => *target = v,
                None => {
                    fallbacks += 1;
                    if let Ok(v) = active.reference.apply(measured) {
                        *target = v;
                    }
                }
            }
        }
        self.fallbacks += fallbacks;
        out
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::testutil::body;

    fn temp_body() -> ParamBody {
        let mut b = body(1, 0, Triad::Accel, 3);
        b.m = [
            [1.02, 0.01, -0.005],
            [-0.01, 0.98, 0.012],
            [0.004, -0.008, 1.01],
        ];
        b.b = [0.4, -0.3, 0.5];
        b.m_per_c = [[2e-4, 0.0, 0.0], [0.0, -1e-4, 0.0], [0.0, 0.0, 3e-4]];
        b.b_per_c = [0.005, -0.004, 0.007];
        b.ref_temp_c = 25.0;
        b
    }

    /// measured = M(T)·truth + b(T), computed independently of calib.
    fn forward(b: &ParamBody, truth: [f64; 3], t: f64) -> [f64; 3] {
        let dt = t - f64::from(b.ref_temp_c);
        let mut out = [0.0; 3];
        for i in 0..3 {
            out[i] = f64::from(b.b[i]) + dt * f64::from(b.b_per_c[i]);
            for j in 0..3 {
                out[i] += (f64::from(b.m[i][j]) + dt * f64::from(b.m_per_c[i][j])) * truth[j];
            }
        }
        out
    }

    #[test]
    fn corrects_with_temperature_terms() {
        let b = temp_body();
        let mut stage = CorrectionStage::new(1);
        stage.install(&b).unwrap();
        assert_eq!(stage.version(0, Triad::Accel), 3);
        assert_eq!(stage.version(0, Triad::Gyro), 0);
        let truth = [0.5, -1.0, 9.7];
        for &t in &[-20.0, 25.0, 80.0, 150.0] {
            let raw = Sample {
                t: 1.0,
                accel: forward(&b, truth, t),
                gyro: [1.0, 2.0, 3.0],
                temp_c: t,
            };
            let c = stage.correct(0, &raw);
            for k in 0..3 {
                assert!(
                    (c.accel[k] - truth[k]).abs() < 1e-9,
                    "T={t} k={k}: {:?}",
                    c.accel
                );
            }
            // Gyro has no set: passes through.
            assert_eq!(c.gyro, [1.0, 2.0, 3.0]);
            assert_eq!(c.temp_c, t);
        }
        // Ignoring the temperature terms would be visibly wrong at 80 °C.
        let raw = forward(&b, truth, 80.0);
        let no_t = Corrector::from_params(&triad_params(&b))
            .unwrap()
            .apply(raw)
            .unwrap();
        assert!((no_t[0] - truth[0]).abs() > 0.1);
        assert_eq!(stage.fallbacks(), 0);
    }

    #[test]
    fn temperature_is_taken_at_the_wire_quantum() {
        let b = temp_body();
        let params = triad_params(&b);
        let mut stage = CorrectionStage::new(1);
        stage.install(&b).unwrap();
        let raw = [0.7, -0.4, 9.9];
        for &t in &[30.004, 30.006, 29.996, 30.0149, -5.333] {
            let s = Sample {
                t: 0.0,
                accel: raw,
                gyro: [0.0; 3],
                temp_c: t,
            };
            let got = stage.correct(0, &s).accel;
            let rounded = (t / TEMP_STEP_C).round() * TEMP_STEP_C;
            let want = params.correct(raw, rounded).unwrap();
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1e-12, "T={t}");
            }
            // The temperature reported is the measured one, not the rounded one.
            assert_eq!(stage.correct(0, &s).temp_c, t);
        }
        // Non-finite temperature: reference parameters, counted.
        let s = Sample {
            t: 0.0,
            accel: raw,
            gyro: [0.0; 3],
            temp_c: f64::NAN,
        };
        let before = stage.fallbacks();
        let got = stage.correct(0, &s).accel;
        assert_eq!(stage.fallbacks(), before + 1);
        let want = params.correct(raw, params.ref_temp_c).unwrap();
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn singular_at_temperature_falls_back_to_reference() {
        let mut b = body(1, 0, Triad::Gyro, 1);
        b.m_per_c[2][2] = -0.0078125; // M(T)[2][2] = 0 exactly at 25 + 128 = 153 °C
        let mut stage = CorrectionStage::new(2);
        stage.install(&b).unwrap();
        let raw = Sample {
            t: 0.0,
            accel: [0.0; 3],
            gyro: [1.0, 2.0, 3.0],
            temp_c: 153.0,
        };
        let c = stage.correct(0, &raw);
        assert_eq!(stage.fallbacks(), 1);
        assert!(c.gyro.iter().all(|v| v.is_finite()));
        // Unknown sensor index passes through.
        assert_eq!(stage.correct(9, &raw).gyro, raw.gyro);
        assert_eq!(
            stage.install(&body(1, 7, Triad::Accel, 1)),
            Err(StageError::UnknownSensor(7))
        );
    }
}
