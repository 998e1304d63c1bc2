//! Compact coding of [`Samples`]: per-channel base + Rice-coded residuals.
//!
//! On the wire `Samples` is one postcard byte string (varint length + bytes) holding a bit
//! stream, MSB-first (full layout in `docs/protocol.md`, "Sample coding"):
//!
//! ```text
//! empty byte string                      -> zero samples
//! n-1                  8 bits            -> n in 1..=MAX_SAMPLES_PER_BATCH
//! for each channel (ax, ay, az, gx, gy, gz, temp):
//!     mode             (omitted when n = 1: always Const)
//!         "0"          Rice(k = previous k)          (previous k starts at DEFAULT_K)
//!         "10" s       Rice(previous k + 1 | - 1)    s = 0: +1, s = 1: -1
//!         "110"        Const: every sample equals the base
//!         "111" k:6    Rice(k), k in 0..=MAX_K
//!     base             zigzag(base >> shift) as Elias-gamma(bit length + 1), then the bits
//!                      below the leading one; shift = k - r(n) for Rice (saturating), 0 for Const
//!     residuals        Rice: n codes of zigzag(value - base): unary(z >> k), then z's low k bits
//! zero padding to a byte boundary (checked on decode)
//! ```
//!
//! Residuals are taken against a per-batch base near the channel mean (not against the
//! previous sample: delta coding of white noise doubles its variance). The base is sent at a
//! precision just finer than the noise (its low `shift` bits are zero), which saves bits without
//! measurably widening the residuals. The encoder tries the Rice parameters around the one
//! suggested by the mean residual and keeps the cheapest. Any `i32` value round-trips.
//!
//! This module owns the format, the one choice rule (`choose_from`) and the decoder; the
//! encoder that feeds the rule and writes the stream is `encode` (`samples/encode.rs`).
//!
//! The decoder checks every field, never reads past its input, allocates at most
//! [`MAX_SAMPLES_PER_BATCH`] samples and never panics.

use alloc::vec::Vec;
use core::fmt;

use serde::de::{self, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::bits::BitReader;
use crate::message::{QuantSample, Samples};

mod encode;

pub use encode::{encode_samples, encoded_samples_len};

/// Most samples in one [`SampleBatch`](crate::SampleBatch).
pub const MAX_SAMPLES_PER_BATCH: usize = 256;

/// Bits of the `n - 1` field that opens a non-empty sample block.
const COUNT_BITS: u32 = 8;

/// Channels per sample: accel x, y, z, gyro x, y, z, temperature.
pub const CHANNELS: usize = 7;

/// Largest Rice parameter. Residuals are `i32 - i32`, so `zigzag(residual) < 2^33`.
pub const MAX_K: u32 = 33;

/// Rice parameter assumed "previous" for the first channel (typical of accel noise at 1 mg).
pub const DEFAULT_K: u32 = 4;

/// Largest encoded `Samples` byte string: every channel at `k = MAX_K` with a full base.
pub const MAX_SAMPLES_ENCODED_LEN: usize = {
    let per_channel_bits = 9 + 11 + 32 + MAX_SAMPLES_PER_BATCH * (1 + MAX_K as usize);
    (COUNT_BITS as usize + CHANNELS * per_channel_bits).div_ceil(8)
};

/// Why a `Samples` byte string was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SampleCodecError {
    #[error("too many samples: {0} > {max}", max = MAX_SAMPLES_PER_BATCH)]
    TooManySamples(usize),
    #[error("encoded samples too long: {0} bytes")]
    TooLong(usize),
    #[error("sample bit stream ended early")]
    Truncated,
    #[error("invalid channel mode")]
    BadMode,
    #[error("sample value out of i32 range")]
    OutOfRange,
    #[error("non-zero padding or trailing bytes after the samples")]
    Trailing,
}

/// Shift reduction: how many bits finer than `2^k` the base is sent, by batch size.
fn base_precision_bonus(n: usize) -> u32 {
    match n {
        0..=15 => 0,
        16..=47 => 1,
        _ => 2,
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    Const,
    Rice(u32),
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(z: u64) -> i64 {
    ((z >> 1) as i64) ^ -((z & 1) as i64)
}

fn channel_mut(s: &mut QuantSample, c: usize) -> &mut i32 {
    match c {
        0..=2 => &mut s.accel[c],
        3..=5 => &mut s.gyro[c - 3],
        _ => &mut s.temp,
    }
}

fn bit_len(z: u64) -> u32 {
    64 - z.leading_zeros()
}

/// Bits of the Elias-gamma code of `x >= 1`.
fn gamma_bits(x: u64) -> u64 {
    u64::from(2 * (bit_len(x) - 1) + 1)
}

fn base_bits(base_q: i64) -> u64 {
    let z = zigzag(base_q);
    let len = bit_len(z);
    gamma_bits(u64::from(len) + 1) + u64::from(len.saturating_sub(1))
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
    match mode {
        Mode::Const => 0,
        Mode::Rice(k) => k.saturating_sub(base_precision_bonus(n)),
    }
}

/// Base nearest `mean` whose low `shift` bits are zero, inside the `i32` range.
fn base_near(mean: i64, shift: u32, step_offset: i64) -> i64 {
    let step = 1i64 << shift;
    // Floor division by a power of two is an arithmetic shift.
    let q = ((mean + step / 2) >> shift) + step_offset;
    let mut base = q * step;
    while base > i64::from(i32::MAX) {
        base -= step;
    }
    while base < i64::from(i32::MIN) {
        base += step;
    }
    base
}

/// Residual magnitude below which [`shifted_sum`] runs in 32-bit lanes: `|v - base| < 2^22`
/// gives `zigzag < 2^23`, and 256 of those sum below `2^31`.
const FAST_BITS: u32 = 22;

/// `Σ zigzag(v - base) >> k` over `values`, whose extremes are `min` and `max`. Exact: the
/// 32-bit path (which the compiler vectorises) is taken only when it cannot overflow.
fn shifted_sum(values: &[i32], min: i64, max: i64, base: i64, k: u32) -> u64 {
    let lim = 1i64 << FAST_BITS;
    if values.len() <= MAX_SAMPLES_PER_BATCH && min - base > -lim && max - base < lim {
        if k > FAST_BITS {
            return 0;
        }
        // |v - base| < 2^22, so the i32 difference is exact.
        let b = base as i32;
        let s: u32 = values
            .iter()
            .map(|&v| {
                let d = v.wrapping_sub(b);
                (((d << 1) ^ (d >> 31)) as u32) >> k
            })
            .sum();
        return u64::from(s);
    }
    values
        .iter()
        .map(|&v| zigzag(i64::from(v) - base) >> k)
        .sum()
}

/// `[Σ zigzag(v - bases[j]) >> ks[j] for each j]` over `values` (extremes `min`, `max`) in one
/// pass: the candidates of one choice are summed together, each value loaded once. Exact, as
/// [`shifted_sum`] per candidate: the 32-bit lanes are used only when no candidate can
/// overflow them, and a shift above [`FAST_BITS`] gives 0 there (the zigzag values are
/// below `2^23`), as a shift by 31 does.
fn shifted_sums<const C: usize>(
    values: &[i32],
    min: i64,
    max: i64,
    bases: [i64; C],
    ks: [u32; C],
) -> [u64; C] {
    let lim = 1i64 << FAST_BITS;
    let fast = values.len() <= MAX_SAMPLES_PER_BATCH
        && bases.iter().all(|&b| min - b > -lim && max - b < lim);
    let mut out = [0u64; C];
    if !fast {
        for j in 0..C {
            out[j] = shifted_sum(values, min, max, bases[j], ks[j]);
        }
        return out;
    }
    // Every base is within 2^22 of every value, so it fits an i32 and each difference is exact.
    let b: [i32; C] = core::array::from_fn(|j| bases[j] as i32);
    let k: [u32; C] = core::array::from_fn(|j| ks[j].min(31));
    let mut acc = [0u32; C];
    for &v in values {
        for j in 0..C {
            let d = v.wrapping_sub(b[j]);
            acc[j] += (((d << 1) ^ (d >> 31)) as u32) >> k[j];
        }
    }
    for j in 0..C {
        out[j] = u64::from(acc[j]);
    }
    out
}

/// `x / d` by one multiplication with the rounded-up reciprocal, for `x < 2^50` and
/// `2 <= d <= 2 · MAX_SAMPLES_PER_BATCH`. Exact: the reciprocal's rounding adds less than
/// `x / 2^64 < 2^-14` to the quotient, and a quotient that is not whole is at least
/// `1 / d >= 2^-9` below the next whole number.
#[inline]
fn div_small(x: u64, d: usize) -> u64 {
    debug_assert!(x < 1 << 50 && (2..RECIPROCALS.len()).contains(&d));
    ((u128::from(x) * u128::from(RECIPROCALS[d])) >> 64) as u64
}

/// `ceil(2^64 / d)` for `d` in `2..=2 · MAX_SAMPLES_PER_BATCH` (0 below).
static RECIPROCALS: [u64; 2 * MAX_SAMPLES_PER_BATCH + 1] = {
    let mut t = [0u64; 2 * MAX_SAMPLES_PER_BATCH + 1];
    let mut d = 2;
    while d < t.len() {
        t[d] = u64::MAX / d as u64 + 1;
        d += 1;
    }
    t
};

#[derive(Clone, Copy)]
struct Choice {
    mode: Mode,
    base: i64,
    bits: u64,
}

impl Choice {
    /// The Rice choice `k` with `base`, given `Σ zigzag(v - base) >> k` over the `n` values.
    fn rice(k: u32, base: i64, shift: u32, sum: u64, n: usize, prev_k: u32) -> Choice {
        let mode = Mode::Rice(k);
        let bits = mode_bits(mode, prev_k)
            + base_bits(base >> shift)
            + sum
            + n as u64 * (1 + u64::from(k));
        Choice { mode, base, bits }
    }
}

/// `[Σ zigzag(v - bases[j]) >> ks[j] for each j]` over one channel's values: the cost
/// sums of a choice's candidates. The encoder's columns (`encode.rs`) sum four values a
/// step; the tests' plain slices sum one at a time. Both are exact, so the choice is one
/// rule.
trait CandidateSums {
    fn sums<const C: usize>(&self, bases: [i64; C], ks: [u32; C]) -> [u64; C];
}

/// A channel's values as a plain slice, with their extremes.
#[cfg(test)]
struct Plain<'a> {
    values: &'a [i32],
    min: i64,
    max: i64,
}

#[cfg(test)]
impl CandidateSums for Plain<'_> {
    fn sums<const C: usize>(&self, bases: [i64; C], ks: [u32; C]) -> [u64; C] {
        shifted_sums(self.values, self.min, self.max, bases, ks)
    }
}

/// The choice of [`choose_from`] over a plain slice: the reference the encoder's columns
/// (summed four values a step) must choose exactly as.
#[cfg(test)]
fn choose(values: &[i32], prev_k: u32) -> Choice {
    let (mut min, mut max, mut sum) = (i32::MAX, i32::MIN, 0i64);
    for &v in values {
        min = min.min(v);
        max = max.max(v);
        sum += i64::from(v);
    }
    let plain = Plain {
        values,
        min: i64::from(min),
        max: i64::from(max),
    };
    choose_from(values.len(), min, max, sum, &plain, prev_k)
}

/// The cheapest coding of one channel's `n >= 2` values, given their extremes, their sum
/// and their candidate cost sums (the one choice rule of the encoder).
fn choose_from(
    n: usize,
    min: i32,
    max: i32,
    sum: i64,
    values: &impl CandidateSums,
    prev_k: u32,
) -> Choice {
    if min == max {
        let base = i64::from(min);
        return Choice {
            mode: Mode::Const,
            base,
            bits: mode_bits(Mode::Const, prev_k) + base_bits(base),
        };
    }
    // mean = floor((2 sum + n) / 2n), the numerator lifted by 2n · 2^40 (|2 sum| <= 2^40)
    // to be non-negative and below 2^50.
    let lift = 1i64 << 40;
    let lifted = 2 * sum + n as i64 + 2 * n as i64 * lift;
    let mean = div_small(lifted as u64, 2 * n) as i64 - lift;
    let mean_z: u64 = div_small(values.sums([mean], [0])[0], n);
    // Rice optimum is near log2(mean zigzag value · ln 2).
    let guess = bit_len(mean_z * 7 / 10).min(MAX_K);
    // The best k around the guess with the base nearest the mean (the guess, then k - 1 and
    // k + 1, each kept only if strictly cheaper) ... A missing neighbour (k - 1 below 0,
    // k + 1 above MAX_K) is the guess again, which is never strictly cheaper.
    let ks = [
        guess,
        guess.checked_sub(1).unwrap_or(guess),
        if guess < MAX_K { guess + 1 } else { guess },
    ];
    let shifts = ks.map(|k| shift_for(Mode::Rice(k), n));
    let bases: [i64; 3] = core::array::from_fn(|j| base_near(mean, shifts[j], 0));
    let sums = values.sums(bases, ks);
    let mut best = Choice::rice(ks[0], bases[0], shifts[0], sums[0], n, prev_k);
    let mut best_j = 0;
    for j in 1..3 {
        let c = Choice::rice(ks[j], bases[j], shifts[j], sums[j], n, prev_k);
        if c.bits < best.bits {
            best = c;
            best_j = j;
        }
    }
    // ... then the neighbouring bases for that k.
    let (k, shift) = (ks[best_j], shifts[best_j]);
    let nb = [base_near(mean, shift, -1), base_near(mean, shift, 1)];
    let nsums = values.sums(nb, [k, k]);
    for j in 0..2 {
        let c = Choice::rice(k, nb[j], shift, nsums[j], n, prev_k);
        if c.bits < best.bits {
            best = c;
        }
    }
    // k = MAX_K never needs a unary bit; it bounds the size (MAX_SAMPLES_ENCODED_LEN). Its
    // mode and base add at least 2 bits to its residuals', so it cannot be cheaper when those
    // alone are not.
    let residual_bits = n as u64 * (1 + u64::from(MAX_K));
    if residual_bits >= best.bits {
        return best;
    }
    let shift = shift_for(Mode::Rice(MAX_K), n);
    let base = base_near(mean, shift, 0);
    let bits = mode_bits(Mode::Rice(MAX_K), prev_k)
        + base_bits(base >> shift)
        + n as u64 * (1 + u64::from(MAX_K));
    if bits < best.bits {
        best = Choice {
            mode: Mode::Rice(MAX_K),
            base,
            bits,
        };
    }
    best
}

fn read_mode(r: &mut BitReader<'_>, prev_k: u32) -> Result<Mode, SampleCodecError> {
    let t = SampleCodecError::Truncated;
    if !r.bit().ok_or(t)? {
        return Ok(Mode::Rice(prev_k));
    }
    if !r.bit().ok_or(t)? {
        let k = if r.bit().ok_or(t)? {
            prev_k.checked_sub(1).ok_or(SampleCodecError::BadMode)?
        } else {
            prev_k + 1
        };
        return if k <= MAX_K {
            Ok(Mode::Rice(k))
        } else {
            Err(SampleCodecError::BadMode)
        };
    }
    if !r.bit().ok_or(t)? {
        return Ok(Mode::Const);
    }
    let k = r.read(6).ok_or(t)? as u32;
    if k <= MAX_K {
        Ok(Mode::Rice(k))
    } else {
        Err(SampleCodecError::BadMode)
    }
}

fn read_base(r: &mut BitReader<'_>, shift: u32) -> Result<i64, SampleCodecError> {
    let t = SampleCodecError::Truncated;
    // Elias gamma: leading zeros give the length of g.
    let zeros = r.read_unary_zeros(6).ok_or(t)?;
    let g = (1u64 << zeros) | r.read(zeros).ok_or(t)?;
    let len = g - 1; // bit length of zigzag(base_q)
    if len > 32 {
        return Err(SampleCodecError::OutOfRange);
    }
    let z = match len {
        0 => 0,
        _ => (1u64 << (len - 1)) | r.read(len as u32 - 1).ok_or(t)?,
    };
    let base = i128::from(unzigzag(z)) << shift;
    if base < i128::from(i32::MIN) || base > i128::from(i32::MAX) {
        return Err(SampleCodecError::OutOfRange);
    }
    Ok(base as i64)
}

/// Decodes the compact byte string produced by [`encode_samples`].
pub fn decode_samples(bytes: &[u8]) -> Result<Vec<QuantSample>, SampleCodecError> {
    if bytes.is_empty() {
        return Ok(Vec::new());
    }
    if bytes.len() > MAX_SAMPLES_ENCODED_LEN {
        return Err(SampleCodecError::TooLong(bytes.len()));
    }
    let t = SampleCodecError::Truncated;
    let mut r = BitReader::new(bytes);
    let n = r.read(COUNT_BITS).ok_or(t)? as usize + 1;
    let mut out = Vec::with_capacity(n);
    out.resize(n, QuantSample::default());
    let mut prev_k = DEFAULT_K;
    for c in 0..CHANNELS {
        let mode = if n == 1 {
            Mode::Const
        } else {
            read_mode(&mut r, prev_k)?
        };
        let base = read_base(&mut r, shift_for(mode, n))?;
        match mode {
            Mode::Const => {
                for s in out.iter_mut() {
                    *channel_mut(s, c) = base as i32;
                }
            }
            Mode::Rice(k) => {
                let max_q = ((1u64 << MAX_K) - 1) >> k;
                for s in out.iter_mut() {
                    let z = r.read_rice(k, max_q).ok_or(t)?;
                    let v = base + unzigzag(z);
                    *channel_mut(s, c) =
                        i32::try_from(v).map_err(|_| SampleCodecError::OutOfRange)?;
                }
                prev_k = k;
            }
        }
    }
    if !r.at_clean_end() {
        return Err(SampleCodecError::Trailing);
    }
    Ok(out)
}

impl Serialize for Samples {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        if serializer.is_human_readable() {
            return self.0.serialize(serializer);
        }
        encode::serialize_samples(&self.0, serializer)
    }
}

struct SamplesVisitor;

impl<'de> Visitor<'de> for SamplesVisitor {
    type Value = Samples;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "compact sample bytes or a sequence of at most {MAX_SAMPLES_PER_BATCH} samples"
        )
    }

    fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Samples, E> {
        decode_samples(v).map(Samples).map_err(E::custom)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Samples, A::Error> {
        let mut out = Vec::new();
        while let Some(s) = seq.next_element::<QuantSample>()? {
            if out.len() == MAX_SAMPLES_PER_BATCH {
                return Err(de::Error::custom(SampleCodecError::TooManySamples(
                    MAX_SAMPLES_PER_BATCH + 1,
                )));
            }
            out.push(s);
        }
        Ok(Samples(out))
    }
}

impl<'de> Deserialize<'de> for Samples {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Samples, D::Error> {
        if deserializer.is_human_readable() {
            deserializer.deserialize_seq(SamplesVisitor)
        } else {
            deserializer.deserialize_bytes(SamplesVisitor)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::vec;
    use proptest::prelude::*;

    fn sample(v: i32) -> QuantSample {
        QuantSample {
            accel: [v, v.wrapping_neg(), v / 2],
            gyro: [v / 3, 7, v.wrapping_mul(3)],
            temp: 2500,
        }
    }

    fn round_trip(s: &[QuantSample]) -> usize {
        let bytes = encode_samples(s).unwrap();
        assert_eq!(encoded_samples_len(s), Ok(bytes.len()));
        assert!(bytes.len() <= MAX_SAMPLES_ENCODED_LEN);
        assert_eq!(decode_samples(&bytes).unwrap(), s);
        bytes.len()
    }

    /// The reciprocal division equals the division on its whole domain's edges and on
    /// random numerators, for every divisor.
    #[test]
    fn reciprocal_division_is_exact() {
        let mut x: u64 = 1;
        for d in 2..=2 * MAX_SAMPLES_PER_BATCH {
            let d64 = d as u64;
            let top = (1u64 << 50) - 1;
            let mut probes = vec![
                0,
                1,
                d64 - 1,
                d64,
                d64 + 1,
                top,
                top - 1,
                top - top % d64,
                top - top % d64 - 1,
            ];
            for _ in 0..200 {
                x = x
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                let v = x >> 14;
                probes.extend([
                    v,
                    v - v % d64,
                    (v - v % d64).saturating_sub(1),
                    v % (d64 * 1000),
                ]);
            }
            for v in probes {
                assert_eq!(div_small(v, d), v / d64, "{v} / {d}");
            }
        }
    }

    #[test]
    fn empty_single_and_constant() {
        assert_eq!(round_trip(&[]), 0);
        round_trip(&[sample(19_613)]);
        let constant = vec![sample(123); 10];
        // 8 bits of n, then 7 channels of "110" + Elias-gamma base: 126 bits.
        assert_eq!(round_trip(&constant), 16);
    }

    #[test]
    fn extremes_round_trip_and_fit_the_bound() {
        let extremes = [i32::MIN, i32::MAX, 0, -1, 1, i32::MIN + 1, i32::MAX - 1];
        let s: Vec<QuantSample> = (0..MAX_SAMPLES_PER_BATCH)
            .map(|i| {
                let v = extremes[i % extremes.len()];
                let w = extremes[(i * 3 + 1) % extremes.len()];
                QuantSample {
                    accel: [v, w, v],
                    gyro: [w, v, w],
                    temp: if i % 2 == 0 { i32::MIN } else { i32::MAX },
                }
            })
            .collect();
        let len = round_trip(&s);
        assert!(len <= MAX_SAMPLES_ENCODED_LEN, "{len}");
    }

    #[test]
    fn rejects_too_many_and_bad_streams() {
        let s = vec![sample(1); MAX_SAMPLES_PER_BATCH + 1];
        assert_eq!(
            encode_samples(&s),
            Err(SampleCodecError::TooManySamples(MAX_SAMPLES_PER_BATCH + 1))
        );
        assert_eq!(
            encoded_samples_len(&s),
            Err(SampleCodecError::TooManySamples(MAX_SAMPLES_PER_BATCH + 1))
        );
        // n = 2 then mode "111" with k = 63 (> MAX_K).
        assert_eq!(
            decode_samples(&[0b0000_0111, 0b1111_1111, 0]),
            Err(SampleCodecError::BadMode)
        );
        // Truncated: n = 10, nothing else.
        assert_eq!(
            decode_samples(&[0b0010_0100]),
            Err(SampleCodecError::Truncated)
        );
        // Trailing byte after a valid stream.
        let mut bytes = encode_samples(&[sample(5), sample(9)]).unwrap();
        bytes.push(0);
        assert_eq!(decode_samples(&bytes), Err(SampleCodecError::Trailing));
        let long = vec![0xffu8; MAX_SAMPLES_ENCODED_LEN + 1];
        assert_eq!(
            decode_samples(&long),
            Err(SampleCodecError::TooLong(long.len()))
        );
    }

    #[test]
    fn still_sensor_batch_is_compact() {
        // Deterministic pseudo-noise of ~±20 counts around gravity on z.
        let mut x: u32 = 12345;
        let mut noise = || {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            ((x >> 16) % 41) as i32 - 20
        };
        let s: Vec<QuantSample> = (0..10)
            .map(|_| QuantSample {
                accel: [noise(), noise(), 19_613 + noise()],
                gyro: [noise() / 3, noise() / 3, noise() / 3],
                temp: 2500,
            })
            .collect();
        let len = round_trip(&s);
        // ≈ 6 bits/residual on accel, ≈ 4 on gyro, 0 on temperature, plus bases.
        assert!(len <= 46, "{len} bytes for 10 still samples");
    }

    /// The choice as it was made before the candidates were summed in one pass: each
    /// candidate's cost computed on its own (the reference the fused [`choose`] must equal).
    fn choose_one_by_one(values: &[i32], prev_k: u32) -> Choice {
        let n = values.len();
        let min = i64::from(*values.iter().min().unwrap());
        let max = i64::from(*values.iter().max().unwrap());
        if min == max {
            return Choice {
                mode: Mode::Const,
                base: min,
                bits: mode_bits(Mode::Const, prev_k) + base_bits(min),
            };
        }
        let sum: i64 = values.iter().map(|&v| i64::from(v)).sum();
        let mean = (2 * sum + n as i64).div_euclid(2 * n as i64);
        let mean_z: u64 = shifted_sum(values, min, max, mean, 0) / n as u64;
        let guess = bit_len(mean_z * 7 / 10).min(MAX_K);
        let cost = |k: u32, offset: i64| -> Choice {
            let shift = shift_for(Mode::Rice(k), n);
            let base = base_near(mean, shift, offset);
            let sum = shifted_sum(values, min, max, base, k);
            Choice::rice(k, base, shift, sum, n, prev_k)
        };
        let mut best = cost(guess, 0);
        for k in [guess.wrapping_sub(1), guess + 1] {
            if k <= MAX_K {
                let c = cost(k, 0);
                if c.bits < best.bits {
                    best = c;
                }
            }
        }
        if let Mode::Rice(k) = best.mode {
            for offset in [-1, 1] {
                let c = cost(k, offset);
                if c.bits < best.bits {
                    best = c;
                }
            }
        }
        let shift = shift_for(Mode::Rice(MAX_K), n);
        let base = base_near(mean, shift, 0);
        let bits = mode_bits(Mode::Rice(MAX_K), prev_k)
            + base_bits(base >> shift)
            + n as u64 * (1 + u64::from(MAX_K));
        if bits < best.bits {
            best = Choice {
                mode: Mode::Rice(MAX_K),
                base,
                bits,
            };
        }
        best
    }

    /// Values within ±2^width of `centre` (clamped to i32), one per `raw` draw.
    fn noise_around(centre: i32, width: u32, raw: &[i32]) -> Vec<i32> {
        let span = 1i64 << width;
        raw.iter()
            .map(|&r| {
                let v = i64::from(centre) + i64::from(r).rem_euclid(2 * span) - span;
                v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
            })
            .collect()
    }

    proptest! {
        #[test]
        fn any_samples_round_trip(s in proptest::collection::vec(
            (any::<[i32; 3]>(), any::<[i32; 3]>(), any::<i32>())
                .prop_map(|(accel, gyro, temp)| QuantSample { accel, gyro, temp }),
            0..=MAX_SAMPLES_PER_BATCH,
        )) {
            round_trip(&s);
        }

        #[test]
        fn small_noise_round_trips(base in -1_000_000i32..1_000_000, s in proptest::collection::vec(
            (any::<[i8; 3]>(), any::<[i8; 3]>(), any::<i8>()),
            1..=MAX_SAMPLES_PER_BATCH,
        )) {
            let s: Vec<QuantSample> = s.into_iter().map(|(a, g, t)| QuantSample {
                accel: a.map(|v| base + i32::from(v)),
                gyro: g.map(i32::from),
                temp: i32::from(t),
            }).collect();
            round_trip(&s);
        }

        /// The one-pass candidate sums choose exactly what summing each candidate alone did:
        /// same mode, base and size, on noise of any width (both the 32-bit and the wide path).
        #[test]
        fn fused_choice_is_the_per_candidate_choice(
            centre in any::<i32>(),
            width in 0u32..31,
            raw in proptest::collection::vec(any::<i32>(), 2..=MAX_SAMPLES_PER_BATCH),
            prev_k in 0u32..=MAX_K,
        ) {
            let values = noise_around(centre, width, &raw);
            let fused = choose(&values, prev_k);
            let reference = choose_one_by_one(&values, prev_k);
            prop_assert_eq!(fused.mode, reference.mode);
            prop_assert_eq!(fused.base, reference.base);
            prop_assert_eq!(fused.bits, reference.bits);
        }

        /// The encoder's 4-lane column sums (padding subtracted, wide fallback) are the plain
        /// slice's sums, so its choices are the reference choice: same mode, base and size.
        #[test]
        fn column_choice_is_the_plain_choice(
            centre in any::<i32>(),
            width in 0u32..31,
            raw in proptest::collection::vec(any::<i32>(), 2..=MAX_SAMPLES_PER_BATCH),
            prev_k in 0u32..=MAX_K,
        ) {
            let values = noise_around(centre, width, &raw);
            let (column, reference) = encode::column_and_plain_choice(&values, prev_k);
            prop_assert_eq!(column.mode, reference.mode);
            prop_assert_eq!(column.base, reference.base);
            prop_assert_eq!(column.bits, reference.bits);
        }

        /// The stack-buffer path of `Serialize` writes the bytes `encode_samples` returns.
        #[test]
        fn serialized_samples_are_the_encoded_bytes(s in proptest::collection::vec(
            (any::<[i16; 3]>(), any::<[i8; 3]>(), any::<i8>())
                .prop_map(|(a, g, t)| QuantSample {
                    accel: a.map(i32::from),
                    gyro: g.map(i32::from),
                    temp: i32::from(t),
                }),
            0..=MAX_SAMPLES_PER_BATCH,
        )) {
            let bytes = encode_samples(&s).unwrap();
            // postcard writes a u8 sequence as a byte string: varint length, then the bytes.
            let want = postcard::to_allocvec(&bytes.as_slice()).unwrap();
            let got = postcard::to_allocvec(&Samples(s.clone())).unwrap();
            prop_assert_eq!(&got, &want);
            prop_assert_eq!(decode_samples(&bytes).unwrap(), s);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            if let Ok(s) = decode_samples(&bytes) {
                prop_assert!(s.len() <= MAX_SAMPLES_PER_BATCH);
            }
        }
    }
}
