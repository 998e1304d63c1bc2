//! Test-only synthetic stream: a still (or moving) sensor at 100 Hz with seeded Gaussian
//! noise, and a driver that feeds a capture the way a runtime would.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use borelink_calib::Triad;

use crate::spec::StationSpec;
use crate::station::CaptureSample;
use crate::time::{Duration, Instant};

/// Sample period, µs (100 Hz).
pub(crate) const DT_US: u64 = 10_000;

#[derive(Clone)]
pub(crate) struct Stream {
    rng: ChaCha8Rng,
    pub(crate) epoch: u32,
    pub(crate) seq: u32,
    pub(crate) t: Instant,
    pub(crate) accel: [f64; 3],
    pub(crate) gyro: [f64; 3],
    pub(crate) accel_noise: f64,
    pub(crate) gyro_noise: f64,
    /// Added to accel x, y, z: a sinusoid of this amplitude (m/s²), i.e. the rig moving.
    pub(crate) shake: f64,
}

impl Stream {
    pub(crate) fn new(seed: u64) -> Self {
        Stream {
            rng: ChaCha8Rng::seed_from_u64(seed),
            epoch: 1,
            seq: 0,
            t: Instant::ZERO,
            accel: [0.3, -0.2, 9.79],
            gyro: [0.1, -0.05, 0.02],
            accel_noise: 1e-3,
            gyro_noise: 0.01,
            shake: 0.0,
        }
    }

    fn gauss(&mut self) -> f64 {
        // Box-Muller; 1 - u keeps the log argument in (0, 1].
        let u: f64 = 1.0 - self.rng.gen::<f64>();
        let v: f64 = self.rng.gen::<f64>();
        libm::sqrt(-2.0 * libm::log(u)) * libm::cos(2.0 * core::f64::consts::PI * v)
    }

    /// The next sample, 10 ms after the previous one.
    pub(crate) fn next_sample(&mut self) -> CaptureSample {
        self.t = self.t + Duration::from_micros(DT_US);
        self.seq += 1;
        let phase = self.seq as f64 * 0.7;
        let mut accel = self.accel;
        let mut gyro = self.gyro;
        for k in 0..3 {
            accel[k] += self.accel_noise * self.gauss() + self.shake * libm::sin(phase + k as f64);
            gyro[k] += self.gyro_noise * self.gauss();
        }
        CaptureSample {
            boot_epoch: self.epoch,
            seq: self.seq,
            accel,
            gyro,
            temp_c: 25.0 + 0.01 * self.gauss(),
        }
    }
}

/// A small accelerometer station: N = 200, settle 1 s, window 50, limits 5× the noise,
/// timeout 30 s, silence 0.5 s, 3 re-captures.
pub(crate) fn spec() -> StationSpec {
    let mut s = StationSpec::new("pos_1", Triad::Accel, [0.3, -0.2, 9.79]);
    s.samples = 200;
    s.settle = Duration::from_secs(1);
    s.window = 50;
    s.accel_std_max = Some(5e-3);
    s.gyro_std_max = Some(0.05);
    s.timeout = Duration::from_secs(30);
    s.silence_timeout = Duration::from_millis(500);
    s
}
