//! The sensor traffic model: a still IMU with seeded noise. Values are a pure function of
//! (seed, origin, boot epoch, sensor, seq), so the checker can verify every delivered sample
//! without storing what was sent.

use borelink_proto::QuantSample;

/// SplitMix64 finaliser: a fast, well-mixed hash of a 64-bit value.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Small symmetric noise in `[-amp, amp]`, triangular (sum of two uniforms).
fn noise(h: u64, shift: u32, amp: i32) -> i32 {
    let span = (2 * amp + 1) as u64;
    let a = ((h >> shift) & 0xFF) % span;
    let b = ((h >> (shift + 8)) & 0xFF) % span;
    ((a + b) as i32 - 2 * amp) / 2
}

/// Nominal still-sensor output in counts: gravity on z (1 count = 1 mg), no rotation,
/// temperature 25.00 °C in 0.01 °C counts.
pub const STILL_ACCEL: [i32; 3] = [0, 0, 1000];
pub const STILL_TEMP: i32 = 2500;

/// The sample a sensor produces.
pub fn sample(seed: u64, origin: u16, epoch: u32, sensor: u8, seq: u32) -> QuantSample {
    let h1 = mix64(
        seed ^ mix64((u64::from(origin) << 40) ^ (u64::from(sensor) << 32) ^ u64::from(epoch))
            ^ u64::from(seq),
    );
    let h2 = mix64(h1);
    QuantSample {
        accel: [
            STILL_ACCEL[0] + noise(h1, 0, 4),
            STILL_ACCEL[1] + noise(h1, 16, 4),
            STILL_ACCEL[2] + noise(h1, 32, 4),
        ],
        gyro: [noise(h2, 0, 3), noise(h2, 16, 3), noise(h2, 32, 3)],
        temp: STILL_TEMP + noise(h1, 48, 1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_noisy() {
        let a = sample(7, 3, 1, 0, 100);
        assert_eq!(a, sample(7, 3, 1, 0, 100));
        assert_ne!(sample(7, 3, 1, 0, 100), sample(8, 3, 1, 0, 100));
        let mut distinct = std::collections::BTreeSet::new();
        for s in 0..200 {
            let q = sample(7, 3, 1, 0, s);
            assert!((q.accel[2] - 1000).abs() <= 4 && q.gyro.iter().all(|g| g.abs() <= 3));
            distinct.insert(q.accel[2]);
        }
        assert!(distinct.len() > 4);
    }
}
