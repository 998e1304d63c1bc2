//! A log-linear histogram (HDR style, < 0.4 % relative error) for latencies in µs: constant
//! memory however many values, exact maximum, deterministic percentiles.

const LINEAR: u64 = 256;
const SUB: u64 = 128;

#[derive(Clone, Debug)]
pub struct Histogram {
    counts: Vec<u64>,
    total: u64,
    max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

fn index(v: u64) -> usize {
    if v < LINEAR {
        return v as usize;
    }
    let e = 63 - u64::from(v.leading_zeros()); // >= 8
    let shift = e - 7;
    (LINEAR + (e - 8) * SUB + ((v >> shift) - SUB)) as usize
}

fn value(i: usize) -> u64 {
    let i = i as u64;
    if i < LINEAR {
        return i;
    }
    let e = (i - LINEAR) / SUB + 8;
    let m = (i - LINEAR) % SUB + SUB;
    let shift = e - 7;
    // Midpoint of the bucket.
    (m << shift) + (1u64 << shift) / 2
}

impl Histogram {
    pub fn new() -> Self {
        Histogram {
            counts: vec![0; index(u64::MAX) + 1],
            total: 0,
            max: 0,
        }
    }

    pub fn record(&mut self, v: u64) {
        self.counts[index(v)] += 1;
        self.total += 1;
        self.max = self.max.max(v);
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value at quantile `q` in [0, 1] (None when empty).
    pub fn quantile(&self, q: f64) -> Option<u64> {
        if self.total == 0 {
            return None;
        }
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        if rank == self.total {
            return Some(self.max);
        }
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(value(i).min(self.max));
            }
        }
        Some(self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_within_half_percent() {
        let mut h = Histogram::new();
        for v in 1..=100_000u64 {
            h.record(v * 7);
        }
        let p50 = h.quantile(0.5).unwrap() as f64;
        assert!((p50 / 350_000.0 - 1.0).abs() < 0.005, "{p50}");
        let p99 = h.quantile(0.99).unwrap() as f64;
        assert!((p99 / 693_000.0 - 1.0).abs() < 0.005, "{p99}");
        assert_eq!(h.max(), 700_000);
        assert_eq!(h.quantile(1.0), Some(700_000));
        assert!(Histogram::new().quantile(0.5).is_none());
        for v in [0u64, 1, 255, 256, 257, 1 << 20, u64::MAX] {
            let i = index(v);
            assert!(value(i).abs_diff(v) <= v / 100 + 1 || v == u64::MAX, "{v}");
        }
    }
}
