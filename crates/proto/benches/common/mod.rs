//! Shared workload for the codec benchmark and the `wire_size` example: realistic frames for
//! a still sensor, a vibrating drill head and uniformly random full-scale values.
#![allow(dead_code)]

use borelink_proto::{
    CompactBatch, Frame, Message, PhysicalSample, QuantSample, SampleBatch, SampleKind, Samples,
    StreamContext, PROTOCOL_VERSION,
};
pub mod versus;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const G: f64 = 9.80665;
/// Accel white noise, m/s² rms (1 mg).
pub const STILL_ACCEL_NOISE: f64 = 0.0098;
/// Gyro white noise, deg/s rms.
pub const STILL_GYRO_NOISE: f64 = 0.03;
pub const RATE_HZ: u16 = 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scenario {
    Still,
    Drilling,
    Random,
}

impl Scenario {
    pub const ALL: [Scenario; 3] = [Scenario::Still, Scenario::Drilling, Scenario::Random];

    pub fn name(self) -> &'static str {
        match self {
            Scenario::Still => "still",
            Scenario::Drilling => "drilling",
            Scenario::Random => "random",
        }
    }
}

/// Standard normal deviate (Box-Muller).
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// `n` physical samples of the scenario starting at sample index `start`.
pub fn physical(scenario: Scenario, n: usize, start: u64, seed: u64) -> Vec<PhysicalSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dt = 1.0 / f64::from(RATE_HZ);
    (0..n as u64)
        .map(|i| {
            let t = (start + i) as f64 * dt;
            match scenario {
                Scenario::Still => PhysicalSample {
                    accel: [
                        STILL_ACCEL_NOISE * gauss(&mut rng),
                        STILL_ACCEL_NOISE * gauss(&mut rng),
                        G + STILL_ACCEL_NOISE * gauss(&mut rng),
                    ],
                    gyro: [
                        STILL_GYRO_NOISE * gauss(&mut rng),
                        STILL_GYRO_NOISE * gauss(&mut rng),
                        STILL_GYRO_NOISE * gauss(&mut rng),
                    ],
                    temp_c: 41.37,
                },
                Scenario::Drilling => {
                    use std::f64::consts::TAU;
                    // 90 rpm about the string axis (z), lateral shocks of 3 g and 2 g at
                    // 17 Hz and 31 Hz, 1.5 g axial at 7 Hz, 20 deg/s of whirl at 5 Hz.
                    let rpm = 90.0 + 10.0 * (TAU * 0.05 * t).sin();
                    PhysicalSample {
                        accel: [
                            3.0 * G * (TAU * 17.0 * t).sin() + 0.05 * gauss(&mut rng),
                            2.0 * G * (TAU * 31.0 * t + 1.0).sin() + 0.05 * gauss(&mut rng),
                            G + 1.5 * G * (TAU * 7.0 * t).sin() + 0.05 * gauss(&mut rng),
                        ],
                        gyro: [
                            20.0 * (TAU * 5.0 * t).sin() + 0.3 * gauss(&mut rng),
                            20.0 * (TAU * 5.0 * t).cos() + 0.3 * gauss(&mut rng),
                            rpm * 6.0 + 0.3 * gauss(&mut rng),
                        ],
                        temp_c: 85.0 + 0.02 * gauss(&mut rng),
                    }
                }
                Scenario::Random => PhysicalSample {
                    accel: [(); 3].map(|_| rng.gen_range(-16.0 * G..=16.0 * G)),
                    gyro: [(); 3].map(|_| rng.gen_range(-2000.0..=2000.0)),
                    temp_c: rng.gen_range(-40.0..=125.0),
                },
            }
        })
        .collect()
}

/// Quantised samples of the scenario.
pub fn quantised(scenario: Scenario, n: usize, seed: u64) -> Vec<QuantSample> {
    physical(scenario, n, 0, seed)
        .iter()
        .map(|p| QuantSample::from_physical(p).expect("finite workload").0)
        .collect()
}

/// A full frame with a realistic header: relay 7 to its parent 6, link_seq 1234, origin 9,
/// boot epoch 3, first_seq 100 000, timestamp one hour in ms, 20 Hz. In steady state: the
/// gateway holds the stream's context (anchored at seq 64 000, half an hour in; the first sample one hour
/// in is its derived time), so the batch carries neither context nor timestamp.
pub fn frame(samples: Vec<QuantSample>) -> Frame {
    let batch = batch(samples);
    let anchor = StreamContext {
        anchor_seq: 64_000,
        anchor_ms: 1_800_000,
        ..StreamContext::of(&batch)
    };
    assert_eq!(anchor.derive(batch.first_seq), Ok(batch.timestamp_ms));
    Frame {
        version: PROTOCOL_VERSION,
        sender: 7,
        receiver: Some(6),
        link_seq: 1234,
        message: Message::Samples(CompactBatch::compress(&batch, &anchor, 1, false)),
    }
}

/// The full batch of [`frame`].
pub fn batch(samples: Vec<QuantSample>) -> SampleBatch {
    SampleBatch {
        origin: 9,
        sensor: 0,
        boot_epoch: 3,
        first_seq: 100_000,
        timestamp_ms: 3_600_000,
        rate_hz: RATE_HZ,
        kind: SampleKind::Raw,
        accel_params_version: 2,
        gyro_params_version: 2,
        retained_span: None,
        samples: Samples(samples),
    }
}
