//! The channel model: a broadcast medium along the string. Station depth = slot × spacing
//! (the gateway is slot 0); a frame is heard by every station within radio range, each
//! drawing its own loss; delivered copies suffer bit errors at the bit-error rate. Each
//! station has its own transmitter at the link bit rate (serialisation delay =
//! bytes × 8 / bit rate) and frames arrive after a fixed propagation latency. The medium
//! is collision-free: a transmitter never destroys another's frame.

use rand::Rng;

/// Parameters of the medium.
#[derive(Clone, Debug)]
pub struct Medium {
    pub bit_rate_bps: u32,
    pub latency_us: u64,
    /// Per frame, per receiver.
    pub loss: f64,
    pub bit_error_rate: f64,
    pub spacing_m: f64,
    /// How many slots away a station hears (radio range / spacing, rounded down).
    pub reach_slots: usize,
    /// `exp(-bytes · 8 · BER)` (no bit flipped) by frame length, computed once: the same
    /// values [`Medium::draw_flips`] would compute on every reception.
    no_flip: Vec<f64>,
}

/// Frame lengths with a precomputed no-flip probability (longer ones compute it).
const NO_FLIP_TABLE: usize = borelink_proto::MAX_FRAME_LEN + 1;

impl Medium {
    pub fn new(
        bit_rate_bps: u32,
        latency_us: u64,
        loss: f64,
        ber: f64,
        spacing_m: f64,
        range_m: f64,
    ) -> Self {
        let reach_slots = ((range_m / spacing_m) + 1e-9).floor().max(1.0) as usize;
        let no_flip = if ber > 0.0 {
            (0..NO_FLIP_TABLE)
                .map(|bytes| (-(bytes as f64 * 8.0 * ber)).exp())
                .collect()
        } else {
            Vec::new()
        };
        Medium {
            no_flip,
            bit_rate_bps,
            latency_us,
            loss,
            bit_error_rate: ber,
            spacing_m,
            reach_slots,
        }
    }

    /// Time to put `bytes` on the wire, µs, rounded up.
    pub fn serialisation_us(&self, bytes: usize) -> u64 {
        let bits = bytes as u64 * 8;
        (bits * 1_000_000).div_ceil(u64::from(self.bit_rate_bps))
    }

    /// Depth of a slot, metres.
    pub fn depth_m(&self, slot: usize) -> f64 {
        slot as f64 * self.spacing_m
    }

    /// Whether this receiver loses this frame.
    pub fn draw_loss(&self, rng: &mut impl Rng) -> bool {
        self.loss > 0.0 && rng.gen::<f64>() < self.loss
    }

    /// How many bits of a `bytes`-long frame flip (Poisson with mean bits × BER).
    pub fn draw_flips(&self, rng: &mut impl Rng, bytes: usize) -> u32 {
        if self.bit_error_rate <= 0.0 {
            return 0;
        }
        let lambda = bytes as f64 * 8.0 * self.bit_error_rate;
        let u: f64 = rng.gen();
        let mut p = match self.no_flip.get(bytes) {
            Some(&p) => p,
            None => (-lambda).exp(),
        };
        let mut cdf = p;
        let mut k = 0u32;
        while u > cdf && k < 64 {
            k += 1;
            p *= lambda / f64::from(k);
            cdf += p;
        }
        k
    }
}

/// Flip `flips` distinct-or-not random bits of `bytes` (at least one bit changes when
/// `flips` >= 1: a pair of flips on the same bit is re-drawn).
pub fn flip_bits(rng: &mut impl Rng, bytes: &mut [u8], flips: u32) {
    if bytes.is_empty() {
        return;
    }
    let bits = bytes.len() * 8;
    let mut done: Vec<usize> = Vec::with_capacity(flips as usize);
    while done.len() < flips as usize && done.len() < bits {
        let b = rng.gen_range(0..bits);
        if done.contains(&b) {
            continue;
        }
        done.push(b);
        bytes[b / 8] ^= 1 << (b % 8);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn serialisation_and_reach() {
        let m = Medium::new(57_600, 5000, 0.0, 0.0, 30.0, 65.0);
        assert_eq!(m.reach_slots, 2);
        assert_eq!(m.serialisation_us(72), 10_000);
        assert_eq!(Medium::new(57_600, 0, 0.0, 0.0, 30.0, 30.0).reach_slots, 1);
    }

    #[test]
    fn loss_and_bit_errors_match_their_rates() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let m = Medium::new(57_600, 0, 0.05, 1e-4, 30.0, 65.0);
        let n = 100_000;
        let lost = (0..n).filter(|_| m.draw_loss(&mut rng)).count() as f64 / n as f64;
        assert!((lost - 0.05).abs() < 0.005, "{lost}");
        // 100-byte frames at BER 1e-4: mean 0.08 flips per frame.
        let flips: u32 = (0..n).map(|_| m.draw_flips(&mut rng, 100)).sum();
        let mean = f64::from(flips) / n as f64;
        assert!((mean - 0.08).abs() < 0.005, "{mean}");
        // The table holds exactly what the direct computation gives.
        for bytes in [0usize, 1, 99, 100, 4000] {
            assert_eq!(m.no_flip[bytes], (-(bytes as f64 * 8.0 * 1e-4)).exp());
        }
        let mut frame = vec![0u8; 50];
        flip_bits(&mut rng, &mut frame, 3);
        assert_eq!(frame.iter().map(|b| b.count_ones()).sum::<u32>(), 3);
    }
}
