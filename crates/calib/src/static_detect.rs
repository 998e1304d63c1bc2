//! Static-interval detection in a raw time series, as imu_tk does (Tedaldi, Pretto and
//! Menegatti, ICRA 2014): the stretches where the accelerometer is still.
//!
//! For every sample `k` the statistic is the magnitude of the accelerometer's per-axis
//! variance over a window of [`DetectOptions::window_s`] centred on `k`,
//! `ς(k) = √(var_x² + var_y² + var_z²)` (clipped at the record's ends). The threshold is
//! [`DetectOptions::threshold_multiple`] × the same statistic over the record's first
//! [`DetectOptions::init_s`] seconds, `T_init`, which the sensor must spend still (the
//! quietest stretch of a calibration record by construction). Runs of samples with
//! `ς(k) < threshold`, not broken by a time gap (an interval over 5 median periods), that
//! last at least [`DetectOptions::min_interval_s`] are the static intervals.
//!
//! One pass with prefix sums (of the values less the first sample, so a large constant
//! offset costs no precision): O(N) for any window. Bad input (non-finite values, times
//! not strictly increasing, a record shorter than `T_init`) is a [`DetectError`], never a
//! panic.

use alloc::vec;
use alloc::vec::Vec;

use crate::linalg::Vec3;

/// Detection settings. `Default` gives the documented values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// `T_init`: the initial still period, seconds, whose variance sets the threshold
    /// (default 10).
    pub init_s: f64,
    /// Length of the sliding variance window, seconds (default 1).
    pub window_s: f64,
    /// Threshold as a multiple of the initial period's statistic (default 4).
    pub threshold_multiple: f64,
    /// Shortest static interval kept, seconds (default 1).
    pub min_interval_s: f64,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            init_s: 10.0,
            window_s: 1.0,
            threshold_multiple: 4.0,
            min_interval_s: 1.0,
        }
    }
}

/// Why a record cannot be searched.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// An option is out of range.
    #[error("{what}")]
    InvalidOption {
        /// What is wrong.
        what: &'static str,
    },
    /// Times and samples differ in number.
    #[error("{times} times for {samples} samples")]
    LengthMismatch {
        /// Times given.
        times: usize,
        /// Samples given.
        samples: usize,
    },
    /// A time or a value is NaN or infinite.
    #[error("sample {index}: non-finite {what}")]
    NonFinite {
        /// 0-based sample index.
        index: usize,
        /// `time` or `accelerometer value`.
        what: &'static str,
    },
    /// Times must increase strictly.
    #[error("sample {index}: time {t} s is not after the previous {prev} s")]
    NotIncreasing {
        /// 0-based sample index.
        index: usize,
        /// Its time.
        t: f64,
        /// The previous time.
        prev: f64,
    },
    /// The record is shorter than `T_init` plus a window, or the window holds < 3 samples.
    #[error(
        "record too short: {samples} samples over {span_s:.3} s; the detection needs the \
         initial still period ({init_s} s) with at least 3 samples in a window"
    )]
    TooShort {
        /// Samples.
        samples: usize,
        /// Time span, seconds.
        span_s: f64,
        /// `T_init`, seconds.
        init_s: f64,
    },
    /// The initial period has zero variance (a constant or clipped signal): no threshold.
    #[error("the initial still period has zero variance (a constant or clipped signal)")]
    ZeroInitialVariance,
}

/// One static interval: samples `start..end` (end exclusive).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StaticInterval {
    /// First sample index.
    pub start: usize,
    /// One past the last sample index.
    pub end: usize,
    /// Time of the first sample, seconds.
    pub t_start: f64,
    /// Time of the last sample, seconds.
    pub t_end: f64,
}

impl StaticInterval {
    /// Samples in the interval.
    pub fn len(&self) -> usize {
        self.end - self.start
    }

    /// True for an interval without samples (never returned by [`detect`]).
    pub fn is_empty(&self) -> bool {
        self.end <= self.start
    }
}

/// What [`detect`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The static intervals in time order.
    pub intervals: Vec<StaticInterval>,
    /// The statistic over the initial still period.
    pub init_statistic: f64,
    /// The threshold applied (`threshold_multiple · init_statistic`).
    pub threshold: f64,
    /// Samples per window.
    pub window_samples: usize,
    /// The median sample period, seconds.
    pub period_s: f64,
}

fn check_options(o: &DetectOptions) -> Result<(), DetectError> {
    let pos = |v: f64| v.is_finite() && v > 0.0;
    if !pos(o.init_s) {
        return Err(DetectError::InvalidOption {
            what: "the initial still period must be a positive number of seconds",
        });
    }
    if !pos(o.window_s) {
        return Err(DetectError::InvalidOption {
            what: "the variance window must be a positive number of seconds",
        });
    }
    if !(pos(o.threshold_multiple) && o.threshold_multiple >= 1.0) {
        return Err(DetectError::InvalidOption {
            what: "the threshold multiple must be a number ≥ 1",
        });
    }
    if !(o.min_interval_s.is_finite() && o.min_interval_s >= 0.0) {
        return Err(DetectError::InvalidOption {
            what: "the minimum interval length must be a number of seconds ≥ 0",
        });
    }
    Ok(())
}

/// Check times and samples (finite, same length, strictly increasing times).
pub(crate) fn check_record(t: &[f64], acc: &[Vec3]) -> Result<(), DetectError> {
    if t.len() != acc.len() {
        return Err(DetectError::LengthMismatch {
            times: t.len(),
            samples: acc.len(),
        });
    }
    for (i, (ti, a)) in t.iter().zip(acc).enumerate() {
        if !ti.is_finite() {
            return Err(DetectError::NonFinite {
                index: i,
                what: "time",
            });
        }
        if !a.iter().all(|v| v.is_finite()) {
            return Err(DetectError::NonFinite {
                index: i,
                what: "accelerometer value",
            });
        }
        if i > 0 && *ti <= t[i - 1] {
            return Err(DetectError::NotIncreasing {
                index: i,
                t: *ti,
                prev: t[i - 1],
            });
        }
    }
    Ok(())
}

/// Median of the sample intervals (`t` has ≥ 2 entries).
pub(crate) fn median_period(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    d.sort_by(|a, b| a.total_cmp(b));
    d[d.len() / 2]
}

/// Prefix sums of the values and their squares (less an offset), per axis.
struct Prefix {
    s: Vec<Vec3>,
    q: Vec<Vec3>,
}

impl Prefix {
    fn new(acc: &[Vec3]) -> Prefix {
        let off = acc[0];
        let mut s = vec![[0.0; 3]; acc.len() + 1];
        let mut q = vec![[0.0; 3]; acc.len() + 1];
        for (i, a) in acc.iter().enumerate() {
            for k in 0..3 {
                let v = a[k] - off[k];
                s[i + 1][k] = s[i][k] + v;
                q[i + 1][k] = q[i][k] + v * v;
            }
        }
        Prefix { s, q }
    }

    /// `√(Σ var_k²)` of samples `lo..hi` (population variance; ≥ 2 samples).
    fn statistic(&self, lo: usize, hi: usize) -> f64 {
        let n = (hi - lo) as f64;
        let mut acc = 0.0;
        for k in 0..3 {
            let m = (self.s[hi][k] - self.s[lo][k]) / n;
            let var = ((self.q[hi][k] - self.q[lo][k]) / n - m * m).max(0.0);
            acc += var * var;
        }
        libm::sqrt(acc)
    }
}

/// Find the static intervals of the accelerometer record `acc` sampled at times `t`
/// (seconds).
pub fn detect(t: &[f64], acc: &[Vec3], opts: &DetectOptions) -> Result<Detection, DetectError> {
    check_options(opts)?;
    check_record(t, acc)?;
    let n = t.len();
    let too_short = || DetectError::TooShort {
        samples: n,
        span_s: if n > 0 { t[n - 1] - t[0] } else { 0.0 },
        init_s: opts.init_s,
    };
    if n < 3 {
        return Err(too_short());
    }
    let period_s = median_period(t);
    // Window in samples: odd, ≥ 3.
    let w_f = opts.window_s / period_s;
    if !(w_f.is_finite() && w_f >= 2.0) || w_f > n as f64 {
        return Err(too_short());
    }
    let half = (libm::round(w_f) as usize) / 2;
    let window_samples = 2 * half + 1;
    // The initial period: the samples with t − t0 ≤ T_init.
    let init_end = t.partition_point(|&ti| ti - t[0] <= opts.init_s);
    if init_end < window_samples || t[n - 1] - t[0] < opts.init_s {
        return Err(too_short());
    }
    let pre = Prefix::new(acc);
    let init_statistic = pre.statistic(0, init_end);
    if init_statistic.is_nan() || init_statistic <= 0.0 {
        return Err(DetectError::ZeroInitialVariance);
    }
    let threshold = opts.threshold_multiple * init_statistic;
    let gap = 5.0 * period_s;

    let mut intervals = Vec::new();
    let mut run: Option<usize> = None;
    let close = |start: usize, end: usize, out: &mut Vec<StaticInterval>| {
        if end > start + 1 && t[end - 1] - t[start] >= opts.min_interval_s {
            out.push(StaticInterval {
                start,
                end,
                t_start: t[start],
                t_end: t[end - 1],
            });
        }
    };
    for k in 0..n {
        let lo = k.saturating_sub(half);
        let hi = (k + half + 1).min(n);
        let still = pre.statistic(lo, hi) < threshold;
        let gapped = k > 0 && t[k] - t[k - 1] > gap;
        if let Some(start) = run {
            if !still || gapped {
                close(start, k, &mut intervals);
                run = None;
            }
        }
        if still && run.is_none() {
            run = Some(k);
        }
    }
    if let Some(start) = run {
        close(start, n, &mut intervals);
    }
    Ok(Detection {
        intervals,
        init_statistic,
        threshold,
        window_samples,
        period_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic noise in [−1, 1] (no rand in the library's unit tests).
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// 100 Hz: still 12 s, then (turn 3 s, still 6 s) × 4, with noise 0.01 m/s².
    fn record() -> (Vec<f64>, Vec<Vec3>, Vec<(f64, f64)>) {
        let mut st = 7u64;
        let mut t = Vec::new();
        let mut a = Vec::new();
        let mut truth_still = Vec::new();
        let mut time = 0.0;
        let mut angle: f64 = 0.0;
        let mut push = |time: f64, angle: f64, st: &mut u64| {
            t.push(time);
            a.push([
                9.8 * libm::sin(angle) + 0.01 * lcg(st),
                0.01 * lcg(st),
                9.8 * libm::cos(angle) + 0.01 * lcg(st),
            ]);
        };
        let dt = 0.01;
        let mut seg = |secs: f64, rate: f64, time: &mut f64, angle: &mut f64, st: &mut u64| {
            let start = *time;
            let steps = libm::round(secs / dt) as usize;
            for _ in 0..steps {
                push(*time, *angle, st);
                *time += dt;
                *angle += rate * dt;
            }
            start
        };
        let s = seg(12.0, 0.0, &mut time, &mut angle, &mut st);
        truth_still.push((s, time - dt));
        for _ in 0..4 {
            seg(3.0, 0.5, &mut time, &mut angle, &mut st);
            let s = seg(6.0, 0.0, &mut time, &mut angle, &mut st);
            truth_still.push((s, time - dt));
        }
        (t, a, truth_still)
    }

    #[test]
    fn finds_the_still_stretches_of_a_synthetic_record() {
        let (t, a, truth) = record();
        let d = detect(&t, &a, &DetectOptions::default()).unwrap();
        assert_eq!(d.window_samples, 101);
        assert!((d.period_s - 0.01).abs() < 1e-9);
        assert_eq!(d.intervals.len(), 5, "{:?}", d.intervals);
        for (iv, &(s, e)) in d.intervals.iter().zip(&truth) {
            // Within the still stretch, losing at most half a window at a turn.
            assert!(
                iv.t_start >= s - 1e-9 && iv.t_end <= e + 1e-9,
                "{iv:?} in {s}..{e}"
            );
            assert!(
                iv.t_start - s <= 0.51 && e - iv.t_end <= 0.51,
                "{iv:?} in {s}..{e}"
            );
            assert_eq!(iv.len(), iv.end - iv.start);
        }
        assert!(d.threshold > d.init_statistic);
        // A minimum length above the still stretches finds nothing but the first.
        let long = DetectOptions {
            min_interval_s: 8.0,
            ..DetectOptions::default()
        };
        assert_eq!(detect(&t, &a, &long).unwrap().intervals.len(), 1);
    }

    #[test]
    fn a_time_gap_splits_an_interval() {
        let (mut t, a, _) = record();
        for ti in t.iter_mut().skip(600) {
            *ti += 1.0;
        }
        let d = detect(&t, &a, &DetectOptions::default()).unwrap();
        assert_eq!(d.intervals.len(), 6, "{:?}", d.intervals);
        assert_eq!(d.intervals[0].end, 600);
    }

    #[test]
    fn bad_input_is_refused() {
        let (t, a, _) = record();
        let o = DetectOptions::default();
        assert!(matches!(
            detect(&t[..10], &a, &o),
            Err(DetectError::LengthMismatch { .. })
        ));
        let mut bad = a.clone();
        bad[5][1] = f64::NAN;
        assert!(matches!(
            detect(&t, &bad, &o),
            Err(DetectError::NonFinite { index: 5, .. })
        ));
        let mut tb = t.clone();
        tb[9] = tb[8];
        assert!(matches!(
            detect(&tb, &a, &o),
            Err(DetectError::NotIncreasing { index: 9, .. })
        ));
        assert!(matches!(
            detect(&t[..500], &a[..500], &o),
            Err(DetectError::TooShort { .. })
        ));
        let flat = vec![[0.0, 0.0, 9.8]; t.len()];
        assert_eq!(detect(&t, &flat, &o), Err(DetectError::ZeroInitialVariance));
        for bad in [
            DetectOptions { init_s: 0.0, ..o },
            DetectOptions {
                window_s: f64::NAN,
                ..o
            },
            DetectOptions {
                threshold_multiple: 0.5,
                ..o
            },
            DetectOptions {
                min_interval_s: -1.0,
                ..o
            },
        ] {
            assert!(matches!(
                detect(&t, &a, &bad),
                Err(DetectError::InvalidOption { .. })
            ));
        }
        assert!(detect(&[], &[], &o).is_err());
    }
}
