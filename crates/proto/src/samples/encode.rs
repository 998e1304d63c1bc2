//! The sample encoder: [`encode_samples`], [`encoded_samples_len`] and the `Serialize` of
//! [`Samples`](crate::Samples).
//!
//! A batch's channels are transposed into columns padded to whole steps of [`LANES`] values,
//! or to [`SMALL`] for small batches (the padding repeats the column's first value, whose
//! share is subtracted again), so every candidate's cost sum runs a fixed-width step at a
//! time, which the compiler turns into vector code. All seven choices are made before any bit is written; their sizes give the
//! stream's exact length, so it is written into a buffer of that size (on the stack for the
//! frames' usual batches) by a writer that flushes after several Rice codes at once, as many
//! as the channel's longest code allows (short codes computed a column at a time in lanes). The choice rule is the one of
//! [`choose_from`](super::choose_from) and the format the one `samples.rs` documents: the
//! output is bit for bit what the plain, one-bit-at-a-time encoder of
//! `tests/samples_reference.rs` writes.

use alloc::vec;
use alloc::vec::Vec;

use serde::Serializer;

use super::{
    base_bits, bit_len, choose_from, shift_for, shifted_sums, zigzag, CandidateSums, Choice, Mode,
    SampleCodecError, CHANNELS, COUNT_BITS, DEFAULT_K, FAST_BITS, MAX_SAMPLES_PER_BATCH,
};
use crate::bits::{BitWriter, PUT_BITS, SLACK};
use crate::message::QuantSample;

/// Values summed together per step: one 128-bit vector of `i32`.
const LANES: usize = 4;

/// The smallest tier's columns: batches of up to 16 samples (the frames' usual 10 among
/// them) are padded to all 16, so their sums run a fixed number of steps.
const SMALL: usize = 16;

/// Longest stream the `Serialize` path writes on the stack (with the writer's slack); longer
/// ones go to the heap.
const STACK_BYTES: usize = 512;

/// One channel's column: its `n` values, then copies of the first up to a whole step (up to
/// all 16 values in the small tier).
struct Column<'a> {
    v: &'a [i32],
    n: usize,
    min: i64,
    max: i64,
}

impl CandidateSums for Column<'_> {
    #[inline]
    fn sums<const C: usize>(&self, bases: [i64; C], ks: [u32; C]) -> [u64; C] {
        // Every value within 2^22 of the base: max - 2^22 < base < min + 2^22.
        let lim = 1i64 << FAST_BITS;
        let (above, below) = (self.max - lim, self.min + lim);
        if !bases.iter().all(|&b| b > above && b < below) {
            return shifted_sums(&self.v[..self.n], self.min, self.max, bases, ks);
        }
        // Every base is within 2^22 of every value (the padding repeats one of them), so it
        // fits an i32, each difference is exact and each zigzag value is below 2^23: the at
        // most 256 of them (padding included: no tier is longer) sum below 2^31. A shift
        // above 22 gives 0 there, as the clamp to 31 does.
        let pad = (self.v.len() - self.n) as u32;
        let mut out = [0u64; C];
        // One candidate at a time: each is one plain loop of 4-lane steps (fully unrolled for
        // the small tier's fixed 16 values).
        let small = <&[i32; SMALL]>::try_from(self.v);
        for j in 0..C {
            let b = bases[j] as i32;
            let k = ks[j].min(31);
            let sum = match small {
                Ok(v) => lane_sum(v, b, k),
                Err(_) => lane_sum(self.v, b, k),
            };
            let d = self.v[0].wrapping_sub(b);
            let padding = pad * ((((d << 1) ^ (d >> 31)) as u32) >> k);
            out[j] = u64::from(sum - padding);
        }
        out
    }
}

/// `Σ zigzag(v - b) >> k` over `v` (a whole number of steps), in 32-bit lanes: exact when
/// every `|v - b| < 2^22` and there are at most 256 values.
#[inline(always)]
fn lane_sum(v: &[i32], b: i32, k: u32) -> u32 {
    let mut acc = [0u32; LANES];
    for step in v.chunks_exact(LANES) {
        for l in 0..LANES {
            let d = step[l].wrapping_sub(b);
            acc[l] += (((d << 1) ^ (d >> 31)) as u32) >> k;
        }
    }
    acc.iter().sum()
}

/// Every channel's coding of one batch of `n >= 1` samples, and the stream's size.
struct Plan<'a> {
    n: usize,
    cols: [&'a [i32]; CHANNELS],
    extremes: [(i64, i64); CHANNELS],
    choices: [Choice; CHANNELS],
    bits: u64,
}

/// Chooses every channel's coding of `samples` (`1..=MAX_SAMPLES_PER_BATCH` of them) and
/// hands the plan to `f`. The columns live on the stack, sized to the batch's tier.
fn with_plan<R>(samples: &[QuantSample], f: impl FnOnce(&Plan<'_>) -> R) -> R {
    match samples.len() {
        0..=SMALL => plan_in::<SMALL, R>(samples, f),
        17..=64 => plan_in::<64, R>(samples, f),
        _ => plan_in::<MAX_SAMPLES_PER_BATCH, R>(samples, f),
    }
}

fn plan_in<const CAP: usize, R>(samples: &[QuantSample], f: impl FnOnce(&Plan<'_>) -> R) -> R {
    let n = samples.len();
    // CAP is a multiple of LANES and at least n (with_plan's tiers).
    let padded = if CAP == SMALL {
        SMALL
    } else {
        n.next_multiple_of(LANES)
    };
    let mut v = [[0i32; CAP]; CHANNELS];
    // Each channel's extremes and sum, gathered while transposing.
    let mut min = [i32::MAX; CHANNELS];
    let mut max = [i32::MIN; CHANNELS];
    let mut sum = [0i64; CHANNELS];
    for (i, s) in samples.iter().enumerate() {
        let [a0, a1, a2] = s.accel;
        let [g0, g1, g2] = s.gyro;
        let x = [a0, a1, a2, g0, g1, g2, s.temp];
        for c in 0..CHANNELS {
            v[c][i] = x[c];
            min[c] = min[c].min(x[c]);
            max[c] = max[c].max(x[c]);
            sum[c] += i64::from(x[c]);
        }
    }
    for col in v.iter_mut() {
        let first = col[0];
        col[n..padded].fill(first);
    }
    let cols: [&[i32]; CHANNELS] = core::array::from_fn(|c| &v[c][..padded]);
    let mut extremes = [(0i64, 0i64); CHANNELS];
    let mut choices = [Choice {
        mode: Mode::Const,
        base: 0,
        bits: 0,
    }; CHANNELS];
    let mut bits = u64::from(COUNT_BITS);
    let mut prev_k = DEFAULT_K;
    for c in 0..CHANNELS {
        let col = cols[c];
        let choice = if n == 1 {
            // Const without a mode field.
            let base = i64::from(col[0]);
            Choice {
                mode: Mode::Const,
                base,
                bits: base_bits(base),
            }
        } else {
            extremes[c] = (i64::from(min[c]), i64::from(max[c]));
            let column = Column {
                v: col,
                n,
                min: i64::from(min[c]),
                max: i64::from(max[c]),
            };
            choose_from(n, min[c], max[c], sum[c], &column, prev_k)
        };
        if let Mode::Rice(k) = choice.mode {
            prev_k = k;
        }
        bits += choice.bits;
        choices[c] = choice;
    }
    f(&Plan {
        n,
        cols,
        extremes,
        choices,
        bits,
    })
}

impl Plan<'_> {
    /// The stream's length in bytes.
    fn len(&self) -> usize {
        self.bits.div_ceil(8) as usize
    }

    /// Writes the stream into `buf` (at least [`len`](Self::len) + [`SLACK`] bytes) and
    /// returns its length.
    fn write(&self, buf: &mut [u8]) -> usize {
        let n = self.n;
        let mut w = BitWriter::new(buf);
        w.write((n - 1) as u64, COUNT_BITS);
        let mut prev_k = DEFAULT_K;
        for c in 0..CHANNELS {
            let choice = self.choices[c];
            if n > 1 {
                write_mode(&mut w, choice.mode, prev_k);
            }
            write_base(&mut w, choice.base >> shift_for(choice.mode, n));
            if let Mode::Rice(k) = choice.mode {
                write_residuals(&mut w, self.cols[c], n, choice.base, k, self.extremes[c]);
                prev_k = k;
            }
        }
        debug_assert_eq!(w.bits() as u64, self.bits);
        w.finish()
    }
}

fn write_mode(w: &mut BitWriter<'_>, mode: Mode, prev_k: u32) {
    match mode {
        Mode::Const => w.write(0b110, 3),
        Mode::Rice(k) if k == prev_k => w.write(0, 1),
        Mode::Rice(k) if k == prev_k + 1 => w.write(0b100, 3),
        Mode::Rice(k) if k + 1 == prev_k => w.write(0b101, 3),
        Mode::Rice(k) => w.write((0b111 << 6) | u64::from(k), 9),
    }
}

/// Elias-gamma(bit length + 1) then the bits below the leading one, as one write: the
/// gamma code's leading zeros are the write's leading bits (at most 5 + 6 + 31 = 42 bits).
fn write_base(w: &mut BitWriter<'_>, base_q: i64) {
    let z = zigzag(base_q);
    let len = bit_len(z);
    let g = u64::from(len) + 1;
    let glen = bit_len(g);
    let low_len = len.saturating_sub(1);
    let low = z & ((1u64 << low_len) - 1);
    w.write((g << low_len) | low, 2 * glen - 1 + low_len);
}

/// The Rice codes of `zigzag(v - base)` for a channel's `n` values (`col`, padded; extremes
/// `min`, `max`): as many codes between two flushes as the longest of them allows (it is the
/// code of one of the extremes, zigzag growing with the distance from the base). Codes of up
/// to 28 bits are computed a column at a time in 32-bit lanes, then concatenated.
fn write_residuals(
    w: &mut BitWriter<'_>,
    col: &[i32],
    n: usize,
    base: i64,
    k: u32,
    (min, max): (i64, i64),
) {
    let z_max = zigzag(min - base).max(zigzag(max - base));
    let longest = (z_max >> k) + 1 + u64::from(k);
    let put = u64::from(PUT_BITS);
    if longest <= put / 4 {
        write_short_codes::<4>(w, col, n, base, k);
    } else if longest <= put / 3 {
        write_short_codes::<3>(w, col, n, base, k);
    } else if longest <= put / 2 {
        write_short_codes::<2>(w, col, n, base, k);
    } else if longest <= put {
        w.write_rice_run::<1>(&col[..n], base, k);
    } else {
        for &v in &col[..n] {
            w.write_rice(zigzag(i64::from(v) - base), k);
        }
    }
}

/// Rice codes of at most 28 bits (`G >= 2` per flush): every `|v - base| < 2^27`, so the
/// differences, zigzag values and codes are exact in `u32` lanes.
#[inline(always)]
fn write_short_codes<const G: usize>(
    w: &mut BitWriter<'_>,
    col: &[i32],
    n: usize,
    base: i64,
    k: u32,
) {
    // base is a value's neighbour within 2^27, so inside the i32 range.
    let b = base as i32;
    let low_mask = (1u32 << k) - 1;
    let prepare = |vs: &[i32], codes: &mut [u32], lens: &mut [u32]| {
        for ((&v, c), l) in vs.iter().zip(codes.iter_mut()).zip(lens.iter_mut()) {
            let d = v.wrapping_sub(b);
            let z = ((d << 1) ^ (d >> 31)) as u32;
            let q = z >> k;
            *c = (((1u32 << q) - 1) << (k + 1)) | (z & low_mask);
            *l = q + 1 + k;
        }
    };
    let mut codes = [0u32; SMALL];
    let mut lens = [0u32; SMALL];
    if let Ok(col) = <&[i32; SMALL]>::try_from(col) {
        // The small tier: all 16 lanes (padding too) in one fixed pass, the first n written.
        prepare(col, &mut codes, &mut lens);
        w.write_codes::<G>(&codes[..n], &lens[..n]);
        return;
    }
    for vs in col[..n].chunks(SMALL) {
        prepare(vs, &mut codes, &mut lens);
        w.write_codes::<G>(&codes[..vs.len()], &lens[..vs.len()]);
    }
}

/// Encodes samples into the compact byte string (without the postcard length prefix).
pub fn encode_samples(samples: &[QuantSample]) -> Result<Vec<u8>, SampleCodecError> {
    let n = samples.len();
    if n > MAX_SAMPLES_PER_BATCH {
        return Err(SampleCodecError::TooManySamples(n));
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    Ok(with_plan(samples, |plan| {
        let mut out = vec![0u8; plan.len() + SLACK];
        let len = plan.write(&mut out);
        out.truncate(len);
        out
    }))
}

/// `encode_samples(samples)?.len()`, computed without writing the bit stream: the same
/// per-channel choices, summed as bits.
pub fn encoded_samples_len(samples: &[QuantSample]) -> Result<usize, SampleCodecError> {
    let n = samples.len();
    if n > MAX_SAMPLES_PER_BATCH {
        return Err(SampleCodecError::TooManySamples(n));
    }
    if n == 0 {
        return Ok(0);
    }
    Ok(with_plan(samples, |plan| plan.len()))
}

/// Serialises samples as the byte string [`encode_samples`] returns, written on the stack
/// when it is short.
pub(super) fn serialize_samples<S: Serializer>(
    samples: &[QuantSample],
    serializer: S,
) -> Result<S::Ok, S::Error> {
    let n = samples.len();
    if n > MAX_SAMPLES_PER_BATCH {
        return Err(serde::ser::Error::custom(SampleCodecError::TooManySamples(
            n,
        )));
    }
    if n == 0 {
        return serializer.serialize_bytes(&[]);
    }
    with_plan(samples, |plan| {
        if plan.len() + SLACK <= STACK_BYTES {
            let mut buf = [0u8; STACK_BYTES];
            let len = plan.write(&mut buf);
            serializer.serialize_bytes(&buf[..len])
        } else {
            let mut buf = vec![0u8; plan.len() + SLACK];
            let len = plan.write(&mut buf);
            serializer.serialize_bytes(&buf[..len])
        }
    })
}

/// One channel's choice through a padded column and through the plain slice (the tests'
/// reference), for `values.len() >= 2`.
#[cfg(test)]
pub(super) fn column_and_plain_choice(values: &[i32], prev_k: u32) -> (Choice, Choice) {
    let n = values.len();
    let mut col = values.to_vec();
    // Padded as plan_in pads: to the small tier's 16, else to a whole step.
    let padded = if n <= SMALL {
        SMALL
    } else {
        n.next_multiple_of(LANES)
    };
    col.resize(padded, values[0]);
    let min = *values.iter().min().unwrap_or(&0);
    let max = *values.iter().max().unwrap_or(&0);
    let sum = values.iter().map(|&v| i64::from(v)).sum();
    let column = Column {
        v: &col,
        n,
        min: i64::from(min),
        max: i64::from(max),
    };
    (
        choose_from(n, min, max, sum, &column, prev_k),
        super::choose(values, prev_k),
    )
}
