//! When a delivered sample was measured, on the capture's clock ([`MeasuredClock`]).
//!
//! A node stamps each batch with its own time (milliseconds since it booted; sample `i` of
//! a batch at `timestamp_ms + i·1000/rate`). The host sees `arrival = measured + delay`
//! with an unknown offset between the clocks and a delay of at least the link's transit.
//! The smallest `arrival − node_time` seen so far is the offset plus the smallest delay, so
//! `node_time + that minimum` is never earlier than the true measurement time by more than
//! the smallest delay seen, and is never later than the arrival. That is the estimate
//! [`crate::CaptureSample::measured_at`] needs: it errs late by the best-case link delay
//! (milliseconds on wired hops; the settle time must cover it on acoustic ones), never by
//! the queueing delay of a congested link. A new boot epoch restarts the estimate (the
//! node's clock restarted). Node clock drift against the host's (tens of ppm) accumulates
//! into the minimum only as it tightens; [`MeasuredClock::reset`] starts over (a session
//! does at its start).

use crate::time::{Duration, Instant};

/// Estimates measurement times of one node's samples (see the module doc).
#[derive(Debug, Clone, Default)]
pub struct MeasuredClock {
    /// (boot epoch, min of arrival − node time in µs, signed).
    state: Option<(u32, i128)>,
}

impl MeasuredClock {
    /// No observation yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forget what was learnt.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// A sample stamped `node_time` (since the node booted, epoch `boot_epoch`) arrived at
    /// `now`: returns its estimated measurement time (at most `now`).
    pub fn observe(&mut self, boot_epoch: u32, node_time: Duration, now: Instant) -> Instant {
        let node_us = i128::try_from(node_time.as_micros()).unwrap_or(i128::MAX);
        let offset = i128::from(now.as_micros()) - node_us;
        let min = match self.state {
            Some((epoch, min)) if epoch == boot_epoch => min.min(offset),
            _ => offset,
        };
        self.state = Some((boot_epoch, min));
        let est = node_us.saturating_add(min);
        let est = u64::try_from(est.max(0)).unwrap_or(u64::MAX);
        Instant::from_micros(est.min(now.as_micros()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_errs_late_only_by_the_smallest_delay() {
        let mut c = MeasuredClock::new();
        // Node clock = host clock − 5 s. Delays: 300 ms, then 20 ms, then a 2 s queue.
        let ms = Duration::from_millis;
        let host = |node_ms: u64, delay_ms: u64| Instant::from_millis(node_ms + 5000 + delay_ms);
        assert_eq!(c.observe(1, ms(1000), host(1000, 300)), host(1000, 300));
        assert_eq!(c.observe(1, ms(1100), host(1100, 20)), host(1100, 20));
        // Queued 2 s: estimated 20 ms after it was really measured, not 2 s.
        assert_eq!(c.observe(1, ms(1200), host(1200, 2000)), host(1200, 20));
        // A new boot epoch: the node's clock restarted.
        assert_eq!(c.observe(2, ms(10), host(9000, 50)), host(9000, 50));
        assert_eq!(c.observe(2, ms(110), host(9100, 500)), host(9100, 50));
        c.reset();
        assert_eq!(c.observe(2, ms(210), host(9200, 500)), host(9200, 500));
    }

    #[test]
    fn never_after_the_arrival_and_no_overflow() {
        let mut c = MeasuredClock::new();
        let now = Instant::from_millis(10);
        assert_eq!(c.observe(1, Duration::MAX, now), now);
        assert_eq!(c.observe(1, Duration::ZERO, Instant::ZERO), Instant::ZERO);
        assert!(c.observe(1, Duration::from_secs(1), now) <= now);
    }
}
