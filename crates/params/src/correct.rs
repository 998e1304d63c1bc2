//! The correction stage: applies the active parameter set of each sensor and triad to every
//! reading, `true ≈ M(T)⁻¹ · (measured − b(T))` with `M(T) = M0 + (T − T0)·Mt`,
//! `b(T) = b0 + (T − T0)·bt` (the model of `borelink_calib::model`).
//!
//! A triad with no parameter set passes through unchanged (version 0). If `M(T)` is singular
//! at the reading's temperature (temperature terms that extrapolate badly, outside the span
//! the rule book checks), that reading is corrected with the reference-temperature
//! parameters `M0`, `b0` instead (which passed validation, so they always invert) and the
//! fallback is counted. `T` is taken at the wire's temperature quantum ([`TEMP_STEP_C`]);
//! `M(T)⁻¹` is computed once per step and cached.

use alloc::vec;
use alloc::vec::Vec;

use borelink_calib::model::{Corrector, TriadParams};
use borelink_proto::{CorrectedReading, ParamBody, Triad};

use crate::rules::triad_params;

/// Temperature resolution of the correction: `T` is rounded to this step (the wire's
/// temperature quantum, so the gateway can reproduce a corrected value from the raw one)
/// and `M(T)⁻¹` is computed once per step, not per reading.
pub const TEMP_STEP_C: f64 = 0.01;

#[derive(Clone, Debug)]
struct Active {
    version: u64,
    params: TriadParams,
    reference: Corrector,
    /// `M(T)⁻¹`, `b(T)` for the last temperature step seen (see [`TEMP_STEP_C`]).
    cached: Option<(i64, Result<Corrector, ()>)>,
}

impl Active {
    fn correct(&mut self, measured: [f64; 3], temp_c: f64) -> Option<[f64; 3]> {
        if !temp_c.is_finite() {
            return None;
        }
        // Saturating float-to-int cast: any finite temperature gives some key.
        let key = libm::round(temp_c / TEMP_STEP_C) as i64;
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

/// One reading of one sensor in physical units (m/s², deg/s, °C), before or after the stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Specific force x, y, z, m/s².
    pub accel: [f64; 3],
    /// Angular rate x, y, z, deg/s.
    pub gyro: [f64; 3],
    /// Temperature, °C (never changed by the stage).
    pub temp_c: f64,
}

impl Reading {
    /// The reading as carried in `NodeStatus` (f32).
    pub fn to_wire(&self) -> CorrectedReading {
        CorrectedReading {
            accel: self.accel.map(|v| v as f32),
            gyro: self.gyro.map(|v| v as f32),
            temp_c: self.temp_c as f32,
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

/// Why a set could not be installed in the stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StageError {
    /// No such sensor on this node.
    #[error("sensor {0} does not exist on this node")]
    UnknownSensor(u8),
    /// `M0` does not invert.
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
            slot: body.triad.index(),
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
            .and_then(|s| s[triad.index()].as_ref())
            .map_or(0, |a| a.version)
    }

    /// Active versions of a sensor's (accelerometer, gyroscope); 0 when uncorrected.
    pub fn versions(&self, sensor: u8) -> (u64, u64) {
        (
            self.version(sensor, Triad::Accel),
            self.version(sensor, Triad::Gyro),
        )
    }

    /// Readings corrected with reference-temperature parameters because `M(T)` was singular.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// Applies the stage to one reading of `sensor` (an unknown sensor passes through).
    pub fn correct(&mut self, sensor: u8, reading: &Reading) -> Reading {
        let mut out = *reading;
        let Some(entry) = self.sensors.get_mut(usize::from(sensor)) else {
            return out;
        };
        let mut fallbacks = 0;
        for (triad, active) in Triad::ALL.into_iter().zip(entry.iter_mut()) {
            let Some(active) = active else { continue };
            let target = match triad {
                Triad::Accel => &mut out.accel,
                Triad::Gyro => &mut out.gyro,
            };
            let measured = *target;
            match active.correct(measured, reading.temp_c) {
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
mod tests;
