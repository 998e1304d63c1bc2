//! The bench's load: a deterministic still sensor in wire counts (real 10-sample batches
//! from a noise table) and the frame a relay would receive for a batch.

use borelink_proto::{Message, NodeId, QuantSample, SampleBatch, SampleKind, Samples};

/// Samples per batch: the real frame size the issue asks for (a 10-sample batch).
pub const SAMPLES_PER_BATCH: usize = 10;

/// Deterministic still sensor in wire counts: gravity on z, 1 mg rms accel noise
/// (19.6 counts), 0.03 deg/s rms gyro noise (6 counts), 41.37 °C (the proto bench's "still").
/// The noise is drawn once into a table of [`NOISE_TABLE`] samples that batches cycle
/// through: the frames code exactly as freshly drawn noise would (same distribution, same
/// sizes), but a saturating origin does not spend its CPU (which it shares with the relay
/// under test) on `ln`/`cos` for every value.
pub struct StillSensor {
    table: Vec<QuantSample>,
    cursor: usize,
    pub next_seq: u32,
    origin: NodeId,
}

/// Samples in a [`StillSensor`]'s noise table (a prime, so batches of 10 do not repeat
/// in step with it).
pub const NOISE_TABLE: usize = 4099;

/// xorshift64* uniform in (0, 1].
fn uniform(state: &mut u64) -> f64 {
    *state ^= *state >> 12;
    *state ^= *state << 25;
    *state ^= *state >> 27;
    let x = state.wrapping_mul(0x2545_F491_4F6C_DD1D);
    ((x >> 11) as f64 + 1.0) / (1u64 << 53) as f64
}

/// Standard normal (Box-Muller).
fn gauss(state: &mut u64) -> f64 {
    let (u1, u2) = (uniform(state), uniform(state));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl StillSensor {
    pub fn new(origin: NodeId, seed: u64) -> Self {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let table = (0..NOISE_TABLE)
            .map(|_| {
                let mut n = |rms: f64| (rms * gauss(&mut state)).round() as i32;
                QuantSample {
                    accel: [n(19.6), n(19.6), 19_613 + n(19.6)],
                    gyro: [n(6.0), n(6.0), n(6.0)],
                    temp: 4137,
                }
            })
            .collect();
        StillSensor {
            table,
            cursor: 0,
            next_seq: 0,
            origin,
        }
    }

    /// The next 10-sample batch (boot epoch 1, sample rate 1 kHz nominal).
    pub fn batch(&mut self, timestamp_ms: u64) -> SampleBatch {
        let samples = (0..SAMPLES_PER_BATCH)
            .map(|_| {
                let s = self.table[self.cursor];
                self.cursor = (self.cursor + 1) % self.table.len();
                s
            })
            .collect();
        let b = SampleBatch {
            origin: self.origin,
            sensor: 0,
            boot_epoch: 1,
            first_seq: self.next_seq,
            timestamp_ms,
            rate_hz: 1000,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(samples),
        };
        self.next_seq = self.next_seq.wrapping_add(SAMPLES_PER_BATCH as u32);
        b
    }
}

/// The datagram a relay would receive for `batch` (unicast from `sender` to `receiver`).
pub fn frame_bytes(batch: SampleBatch, sender: NodeId, receiver: NodeId, seq: u16) -> Vec<u8> {
    let f = borelink_net::internals::wire::frame(
        sender,
        Some(receiver),
        seq,
        Message::Samples(borelink_proto::CompactBatch::standalone(&batch)),
    );
    borelink_net::internals::wire::encode(&f).expect("a 10-sample batch always encodes")
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::Message;

    #[test]
    fn still_batches_are_real_ten_sample_frames() {
        let mut s = StillSensor::new(2, 2);
        let b = s.batch(0);
        assert_eq!(b.samples.0.len(), SAMPLES_PER_BATCH);
        assert_eq!(s.next_seq, 10);
        let bytes = frame_bytes(b.clone(), 2, 1, 7);
        // A still 10-sample frame is ≈ 78 B (docs/PERFORMANCE.md, borelink-proto).
        assert!((60..100).contains(&bytes.len()), "{} B", bytes.len());
        let f = borelink_net::internals::wire::decode(&bytes).unwrap();
        let Message::Samples(c) = f.message else {
            panic!("not a batch")
        };
        assert_eq!(c.resolve(None), Ok(b));
    }
}
