//! Pins the sample bit format and the encoder's choices: `encode_samples` must produce, byte
//! for byte, what a plain reference encoder (one bit at a time, every candidate costed the
//! slow way, as the encoder was first written) produces. The fast paths of the real encoder
//! (32-bit cost sums, run writes) must never change a single output bit.

use borelink_proto::samples::encoded_samples_len;
use borelink_proto::{encode_samples, QuantSample, MAX_SAMPLES_PER_BATCH};
use proptest::prelude::*;

const DEFAULT_K: u32 = 4;
const MAX_K: u32 = 33;

#[derive(Default)]
struct Bits(Vec<bool>);

impl Bits {
    fn write(&mut self, v: u64, n: u32) {
        for i in (0..n).rev() {
            self.0.push((v >> i) & 1 == 1);
        }
    }
    fn bytes(&self) -> Vec<u8> {
        self.0
            .chunks(8)
            .map(|c| {
                c.iter()
                    .enumerate()
                    .fold(0u8, |b, (i, &bit)| b | (u8::from(bit) << (7 - i)))
            })
            .collect()
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Const,
    Rice(u32),
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn bit_len(z: u64) -> u32 {
    64 - z.leading_zeros()
}

fn base_bits(base_q: i64) -> u64 {
    let len = bit_len(zigzag(base_q));
    u64::from(2 * (bit_len(u64::from(len) + 1) - 1) + 1) + u64::from(len.saturating_sub(1))
}

fn mode_bits(mode: Mode, prev_k: u32) -> u64 {
    match mode {
        Mode::Const => 3,
        Mode::Rice(k) if k == prev_k => 1,
        Mode::Rice(k) if k.abs_diff(prev_k) == 1 => 3,
        Mode::Rice(_) => 9,
    }
}

fn shift_for(mode: Mode, n: usize) -> u32 {
    let bonus = match n {
        0..=15 => 0,
        16..=47 => 1,
        _ => 2,
    };
    match mode {
        Mode::Const => 0,
        Mode::Rice(k) => k.saturating_sub(bonus),
    }
}

fn base_near(mean: i64, shift: u32, offset: i64) -> i64 {
    let step = 1i64 << shift;
    let mut base = ((mean + step / 2).div_euclid(step) + offset) * step;
    while base > i64::from(i32::MAX) {
        base -= step;
    }
    while base < i64::from(i32::MIN) {
        base += step;
    }
    base
}

fn choose(values: &[i32], prev_k: u32) -> (Mode, i64, u64) {
    let n = values.len();
    if values.iter().all(|&v| v == values[0]) {
        let base = i64::from(values[0]);
        return (
            Mode::Const,
            base,
            mode_bits(Mode::Const, prev_k) + base_bits(base),
        );
    }
    let sum: i64 = values.iter().map(|&v| i64::from(v)).sum();
    let mean = (2 * sum + n as i64).div_euclid(2 * n as i64);
    let mean_z = values
        .iter()
        .map(|&v| zigzag(i64::from(v) - mean))
        .sum::<u64>()
        / n as u64;
    let guess = bit_len(mean_z * 7 / 10).min(MAX_K);
    let cost = |k: u32, offset: i64| {
        let mode = Mode::Rice(k);
        let shift = shift_for(mode, n);
        let base = base_near(mean, shift, offset);
        let rice: u64 = values
            .iter()
            .map(|&v| (zigzag(i64::from(v) - base) >> k) + 1 + u64::from(k))
            .sum();
        (
            mode,
            base,
            mode_bits(mode, prev_k) + base_bits(base >> shift) + rice,
        )
    };
    let mut best = cost(guess, 0);
    for k in [guess.wrapping_sub(1), guess + 1] {
        if k <= MAX_K {
            let c = cost(k, 0);
            if c.2 < best.2 {
                best = c;
            }
        }
    }
    if let Mode::Rice(k) = best.0 {
        for offset in [-1, 1] {
            let c = cost(k, offset);
            if c.2 < best.2 {
                best = c;
            }
        }
    }
    let shift = shift_for(Mode::Rice(MAX_K), n);
    let base = base_near(mean, shift, 0);
    let bits = mode_bits(Mode::Rice(MAX_K), prev_k)
        + base_bits(base >> shift)
        + n as u64 * (1 + u64::from(MAX_K));
    if bits < best.2 {
        best = (Mode::Rice(MAX_K), base, bits);
    }
    best
}

fn reference_encode(samples: &[QuantSample]) -> Vec<u8> {
    let n = samples.len();
    if n == 0 {
        return Vec::new();
    }
    let mut w = Bits::default();
    w.write((n - 1) as u64, 8);
    let mut prev_k = DEFAULT_K;
    for c in 0..7 {
        let values: Vec<i32> = samples
            .iter()
            .map(|s| match c {
                0..=2 => s.accel[c],
                3..=5 => s.gyro[c - 3],
                _ => s.temp,
            })
            .collect();
        let (mode, base) = if n == 1 {
            (Mode::Const, i64::from(values[0]))
        } else {
            let (mode, base, _) = choose(&values, prev_k);
            match mode {
                Mode::Const => w.write(0b110, 3),
                Mode::Rice(k) if k == prev_k => w.write(0, 1),
                Mode::Rice(k) if k == prev_k + 1 => w.write(0b100, 3),
                Mode::Rice(k) if k + 1 == prev_k => w.write(0b101, 3),
                Mode::Rice(k) => w.write((0b111 << 6) | u64::from(k), 9),
            }
            (mode, base)
        };
        let z = zigzag(base >> shift_for(mode, n));
        let len = bit_len(z);
        let g = u64::from(len) + 1;
        w.write(0, bit_len(g) - 1);
        w.write(g, bit_len(g));
        if len > 1 {
            w.write(z, len - 1);
        }
        if let Mode::Rice(k) = mode {
            for &v in &values {
                let z = zigzag(i64::from(v) - base);
                for _ in 0..(z >> k) {
                    w.write(1, 1);
                }
                w.write(0, 1);
                w.write(z, k);
            }
            prev_k = k;
        }
    }
    w.bytes()
}

fn sample((accel, gyro, temp): ([i32; 3], [i32; 3], i32)) -> QuantSample {
    QuantSample { accel, gyro, temp }
}

#[test]
fn fixed_batches_match_the_reference() {
    let mut x: u64 = 7;
    let mut next = |spread: i64| {
        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        ((x >> 33) as i64 % (2 * spread + 1) - spread) as i32
    };
    for n in [1usize, 2, 3, 10, 15, 16, 20, 47, 48, 100, 255, 256] {
        for spread in [0i64, 1, 3, 20, 1_000, 1 << 21, 1 << 22, 1 << 23, 1 << 30] {
            let s: Vec<QuantSample> = (0..n)
                .map(|_| QuantSample {
                    accel: [next(spread), next(spread), 19_613 + next(spread)],
                    gyro: [next(spread / 3), next(spread), -5 + next(spread)],
                    temp: 2500 + next(spread / 100),
                })
                .collect();
            let want = reference_encode(&s);
            assert_eq!(encode_samples(&s).unwrap(), want, "n {n} spread {spread}");
            assert_eq!(encoded_samples_len(&s), Ok(want.len()));
        }
    }
}

fn channel_values() -> impl Strategy<Value = i32> {
    prop_oneof![
        any::<i32>(),
        -40i32..40,
        (-(1i32 << 22) - 8)..((1 << 22) + 8),
        Just(i32::MAX),
        Just(i32::MIN),
    ]
}

proptest! {
    #[test]
    fn arbitrary_batches_match_the_reference(s in proptest::collection::vec(
        (any::<[i32; 3]>(), any::<[i32; 3]>(), any::<i32>()).prop_map(sample),
        0..=MAX_SAMPLES_PER_BATCH,
    )) {
        let want = reference_encode(&s);
        prop_assert_eq!(encoded_samples_len(&s), Ok(want.len()));
        prop_assert_eq!(encode_samples(&s).unwrap(), want);
    }

    #[test]
    fn noisy_batches_match_the_reference(
        centre in channel_values(),
        s in proptest::collection::vec(
            (proptest::array::uniform3(channel_values()), proptest::array::uniform3(-300i32..300), -2i32..2),
            1..=MAX_SAMPLES_PER_BATCH,
        ),
    ) {
        let s: Vec<QuantSample> = s.into_iter().map(|(a, g, t)| QuantSample {
            accel: a.map(|v| v / 64),
            gyro: g.map(|v| centre.saturating_add(v)),
            temp: 2500 + t,
        }).collect();
        prop_assert_eq!(encode_samples(&s).unwrap(), reference_encode(&s));
    }
}
