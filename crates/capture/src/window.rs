//! The stillness window: the last `capacity` consecutive samples (accelerometer and
//! gyroscope, six channels) in a ring, and their per-channel standard deviations computed
//! two-pass (mean first, then squared deviations from it), so a 1e-3 std on values near 9.8
//! loses no digits to cancellation. Memory: `capacity` × 6 `f64`, allocated once.

use alloc::vec::Vec;

/// Ring of the most recent samples, six channels each (accel x y z, gyro x y z).
#[derive(Debug, Clone)]
pub(crate) struct Window {
    buf: Vec<[f64; 6]>,
    capacity: usize,
    /// Next slot to overwrite once full.
    head: usize,
}

impl Window {
    pub(crate) fn new(capacity: usize) -> Self {
        Window {
            buf: Vec::with_capacity(capacity),
            capacity,
            head: 0,
        }
    }

    pub(crate) fn clear(&mut self) {
        self.buf.clear();
        self.head = 0;
    }

    pub(crate) fn len(&self) -> usize {
        self.buf.len()
    }

    pub(crate) fn is_full(&self) -> bool {
        self.buf.len() == self.capacity
    }

    pub(crate) fn push(&mut self, v: [f64; 6]) {
        if self.buf.len() < self.capacity {
            self.buf.push(v);
        } else if let Some(slot) = self.buf.get_mut(self.head) {
            *slot = v;
            self.head = (self.head + 1) % self.capacity;
        }
    }

    /// Sample standard deviation (divisor n − 1) of each channel; zeros with fewer than two
    /// samples.
    pub(crate) fn std(&self) -> [f64; 6] {
        let n = self.buf.len();
        let mut out = [0.0; 6];
        if n < 2 {
            return out;
        }
        let mut mean = [0.0; 6];
        for v in &self.buf {
            for c in 0..6 {
                mean[c] += v[c];
            }
        }
        for c in 0..6 {
            mean[c] /= n as f64;
        }
        let mut ss = [0.0; 6];
        for v in &self.buf {
            for c in 0..6 {
                let d = v[c] - mean[c];
                ss[c] += d * d;
            }
        }
        for c in 0..6 {
            out[c] = libm::sqrt(ss[c] / (n - 1) as f64);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_only_the_last_samples() {
        let mut w = Window::new(3);
        for i in 0..5 {
            w.push([i as f64; 6]);
        }
        assert!(w.is_full());
        assert_eq!(w.len(), 3);
        // Samples 2, 3, 4: std 1.
        assert!((w.std()[0] - 1.0).abs() < 1e-15);
        w.clear();
        assert_eq!(w.len(), 0);
        assert_eq!(w.std(), [0.0; 6]);
    }

    #[test]
    fn no_cancellation_near_gravity() {
        // ±1e-3 about 9.80665: a naive sum-of-squares formula loses about 8 of 16 digits.
        let mut w = Window::new(4);
        for d in [1e-3, -1e-3, 1e-3, -1e-3] {
            w.push([9.80665 + d; 6]);
        }
        let expected = libm::sqrt(4.0e-6 / 3.0);
        assert!((w.std()[2] / expected - 1.0).abs() < 1e-12);
    }
}
