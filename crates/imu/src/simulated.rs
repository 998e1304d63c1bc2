//! The synthetic IMU: a seeded (ChaCha8), deterministic source of accelerometer, gyroscope and
//! temperature samples from a [`Rig`] through the forward error model
//! `measured = M(T)·true + b(T) + w_bias(t) + n`, per triad, with
//! `M(T) = m + (T − T0)·mt`, `b(T) = b + (T − T0)·bt`, a bias random walk `w_bias`
//! (standard deviation `bias_walk·√t`) and white noise `n` whose per-sample RMS is
//! `noise_density · √(rate_hz / 2)` (the density integrated over the Nyquist band).
//!
//! The rig pose, turntable and temperature can be changed between samples, so a calibration
//! run can be scripted: set a pose, capture samples, compare the fit with the configured truth.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{ConfigError, Mat3, SimulatedConfig, TriadModel};
use crate::rig::{Pose, Rig, Rotation};
use crate::Sample;

/// The true physical quantities at the sensor, before the error model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    /// True specific force, m/s².
    pub accel: [f64; 3],
    /// True angular rate, deg/s.
    pub gyro: [f64; 3],
    /// True temperature, °C.
    pub temp_c: f64,
}

/// The simulated sensor.
#[derive(Clone, Debug)]
pub struct SimulatedImu {
    rate_hz: f64,
    t0_c: f64,
    temp_noise_c: f64,
    temperature: crate::config::TemperatureProfile,
    accel: TriadModel,
    gyro: TriadModel,
    rig: Rig,
    rng: ChaCha8Rng,
    spare_normal: Option<f64>,
    n: u64,
    accel_walk: [f64; 3],
    gyro_walk: [f64; 3],
    temp_override: Option<f64>,
}

fn mat_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// The noise-free forward model of one triad at temperature `temp_c`.
pub fn forward(model: &TriadModel, t0_c: f64, truth: [f64; 3], temp_c: f64) -> [f64; 3] {
    let dt = temp_c - t0_c;
    let mut m = model.m;
    for (row, trow) in m.iter_mut().zip(model.mt.iter()) {
        for (x, t) in row.iter_mut().zip(trow.iter()) {
            *x += dt * t;
        }
    }
    let mv = mat_vec(&m, truth);
    [0, 1, 2].map(|i| mv[i] + model.b[i] + dt * model.bt[i])
}

impl SimulatedImu {
    /// Build the sensor from a validated configuration.
    pub fn new(cfg: &SimulatedConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let mut rig = Rig::new(cfg.gravity, cfg.pose);
        rig.set_rotation(cfg.rotation)?;
        Ok(SimulatedImu {
            rate_hz: cfg.rate_hz,
            t0_c: cfg.t0_c,
            temp_noise_c: cfg.temp_noise_c,
            temperature: cfg.temperature,
            accel: cfg.accel_model(),
            gyro: cfg.gyro_model(),
            rig,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            spare_normal: None,
            n: 0,
            accel_walk: [0.0; 3],
            gyro_walk: [0.0; 3],
            temp_override: None,
        })
    }

    /// Sample rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Reference temperature T0 of the model, °C.
    pub fn t0_c(&self) -> f64 {
        self.t0_c
    }

    /// The accelerometer's true error model (what a calibration should recover).
    pub fn accel_model(&self) -> &TriadModel {
        &self.accel
    }

    /// The gyroscope's true error model.
    pub fn gyro_model(&self) -> &TriadModel {
        &self.gyro
    }

    /// Per-sample RMS white noise of (accel m/s², gyro deg/s).
    pub fn noise_rms(&self) -> (f64, f64) {
        let k = (self.rate_hz / 2.0).sqrt();
        (self.accel.noise_density * k, self.gyro.noise_density * k)
    }

    /// The rig, to read its state.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// Move the rig to a new pose (a non-finite pose is ignored; see [`Self::try_set_pose`]).
    pub fn set_pose(&mut self, pose: Pose) {
        self.rig.set_pose(pose);
    }

    /// Move the rig to a new pose, refusing non-finite angles.
    pub fn try_set_pose(&mut self, pose: Pose) -> Result<(), ConfigError> {
        self.rig.try_set_pose(pose)
    }

    /// Start or stop the turntable.
    pub fn set_rotation(&mut self, rotation: Option<Rotation>) -> Result<(), ConfigError> {
        self.rig.set_rotation(rotation)
    }

    /// Turn through a known angle, then stop ([`Rig::start_turn`]).
    pub fn start_turn(&mut self, turn: crate::rig::Turn) -> Result<(), ConfigError> {
        self.rig.start_turn(turn)
    }

    /// Force the sensor temperature (Some) or return to the configured profile (None).
    pub fn set_temperature(&mut self, celsius: Option<f64>) {
        self.temp_override = celsius.filter(|c| c.is_finite());
    }

    /// Time of the next sample, s.
    pub fn next_time(&self) -> f64 {
        self.n as f64 / self.rate_hz
    }

    /// The truth the next sample will be produced from (the rate is the mean over the
    /// sample period, [`Rig::mean_gyro`]: a turn ending within it counts only its share).
    pub fn truth(&self) -> Truth {
        let t = self.next_time();
        Truth {
            accel: self.rig.true_accel(),
            gyro: self.rig.mean_gyro(1.0 / self.rate_hz),
            temp_c: self.temp_override.unwrap_or_else(|| self.temperature.at(t)),
        }
    }

    /// The noise-free, walk-free measurement of `truth` (the mean a long capture converges to
    /// while the bias walk is small).
    pub fn expected(&self, truth: &Truth) -> ([f64; 3], [f64; 3]) {
        (
            forward(&self.accel, self.t0_c, truth.accel, truth.temp_c),
            forward(&self.gyro, self.t0_c, truth.gyro, truth.temp_c),
        )
    }

    fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        // Box–Muller; u1 in (0, 1] so ln never sees 0.
        let u1: f64 = 1.0 - self.rng.gen::<f64>();
        let u2: f64 = self.rng.gen::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * core::f64::consts::PI * u2).sin_cos();
        self.spare_normal = Some(r * s);
        r * c
    }

    fn normal3(&mut self, sigma: f64) -> [f64; 3] {
        [
            self.normal() * sigma,
            self.normal() * sigma,
            self.normal() * sigma,
        ]
    }

    /// Produce the next sample and advance time by one period.
    pub fn next_sample(&mut self) -> Sample {
        let dt = 1.0 / self.rate_hz;
        let truth = self.truth();
        let t = self.next_time();
        let (ea, eg) = self.expected(&truth);
        let (sa, sg) = self.noise_rms();
        let na = self.normal3(sa);
        let ng = self.normal3(sg);
        let nt = self.normal() * self.temp_noise_c;
        let accel = [0, 1, 2].map(|i| ea[i] + self.accel_walk[i] + na[i]);
        let gyro = [0, 1, 2].map(|i| eg[i] + self.gyro_walk[i] + ng[i]);
        // The bias walks between samples.
        let wa = self.normal3(self.accel.bias_walk * dt.sqrt());
        let wg = self.normal3(self.gyro.bias_walk * dt.sqrt());
        for i in 0..3 {
            self.accel_walk[i] += wa[i];
            self.gyro_walk[i] += wg[i];
        }
        self.rig.step(dt);
        self.n += 1;
        Sample {
            t,
            accel,
            gyro,
            temp_c: truth.temp_c + nt,
        }
    }

    /// Produce `n` consecutive samples.
    pub fn samples(&mut self, n: usize) -> Vec<Sample> {
        (0..n).map(|_| self.next_sample()).collect()
    }
}

impl Iterator for SimulatedImu {
    type Item = Sample;
    fn next(&mut self) -> Option<Sample> {
        Some(self.next_sample())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_model_applies_m_b_and_temperature_terms() {
        let model = TriadModel {
            m: [[1.0, 0.1, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]],
            b: [1.0, 2.0, 3.0],
            mt: [[0.01, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
            bt: [0.0, 0.0, 0.5],
            noise_density: 0.0,
            bias_walk: 0.0,
        };
        // At T0 only m and b act; row-major m[i][j]·true[j].
        assert_eq!(
            forward(&model, 20.0, [1.0, 1.0, 1.0], 20.0),
            [2.1, 4.0, 4.0]
        );
        // 10 °C above T0: m00 grows by 0.1, b_z by 5.
        let out = forward(&model, 20.0, [1.0, 1.0, 1.0], 30.0);
        assert!((out[0] - 2.2).abs() < 1e-12 && (out[2] - 9.0).abs() < 1e-12);
    }

    #[test]
    fn normal_draws_have_unit_variance() {
        let mut imu = SimulatedImu::new(&SimulatedConfig::default()).unwrap();
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| imu.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.04,
            "{mean} {var}"
        );
    }
}
