//! Percentile statistics of the benches and the latency book that matches each batch's
//! completion at the origin with its delivery at the gateway.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// `q`-quantile (0..=1) of `xs` by nearest rank; `None` when empty.
pub fn quantile(xs: &[Duration], q: f64) -> Option<Duration> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_unstable();
    let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

pub fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// Batch completion instants at the origin, matched with delivery at the gateway.
#[derive(Default)]
pub struct LatencyBook {
    pub recording: bool,
    pending: BTreeMap<u32, Instant>,
    pub samples: Vec<Duration>,
}

impl LatencyBook {
    pub(super) fn submitted(&mut self, first_seq: u32, at: Instant) {
        if self.recording {
            self.pending.insert(first_seq, at);
        }
    }

    pub(super) fn delivered(&mut self, first_seq: u32, n: u32, at: Instant) {
        let end = first_seq.saturating_add(n);
        let keys: Vec<u32> = self
            .pending
            .range(first_seq..end)
            .map(|(k, _)| *k)
            .collect();
        for k in keys {
            if let Some(t) = self.pending.remove(&k) {
                self.samples.push(at.saturating_duration_since(t));
            }
        }
    }

    /// Batches submitted while recording and never delivered.
    pub fn undelivered(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_is_nearest_rank() {
        let xs: Vec<Duration> = (1..=100).map(Duration::from_micros).collect();
        assert_eq!(quantile(&xs, 0.5), Some(Duration::from_micros(50)));
        assert_eq!(quantile(&xs, 0.99), Some(Duration::from_micros(99)));
        assert_eq!(quantile(&xs, 1.0), Some(Duration::from_micros(100)));
        assert_eq!(quantile(&xs, 0.0), Some(Duration::from_micros(1)));
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn latency_book_matches_delivery_to_completion() {
        let mut book = LatencyBook::default();
        let t = Instant::now();
        book.submitted(0, t);
        book.recording = true;
        book.submitted(10, t);
        book.submitted(20, t);
        book.delivered(0, 20, t + Duration::from_micros(300));
        assert_eq!(book.samples, vec![Duration::from_micros(300)]);
        assert_eq!(book.undelivered(), 1);
    }
}
