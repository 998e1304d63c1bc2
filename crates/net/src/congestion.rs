//! End-to-end congestion control of an origin's own batches (AIMD over end-to-end acks, like
//! TCP Reno): at most `cwnd` own batches are in the network (sent, not yet acknowledged) at
//! once; the window grows by one batch per window of acknowledged batches (doubling below
//! `ssthresh`) and halves when a loss is detected (a hole below a SACKed batch, or a timer),
//! at most once per round trip. Excess offered load therefore waits in the resend ring
//! (`ring.rs`, where overflow is honest accounting) instead of filling relay queues with
//! frames that would arrive stale.

use crate::{Duration, Instant};

/// Congestion window bounds, in batches.
pub const INITIAL_CWND: f64 = 8.0;
pub const MIN_CWND: f64 = 2.0;
pub const MAX_CWND: f64 = 1024.0;

/// The congestion window and its loss memory.
#[derive(Clone, Debug)]
pub struct Congestion {
    cwnd: f64,
    ssthresh: f64,
    last_cut: Option<Instant>,
}

impl Default for Congestion {
    fn default() -> Self {
        Congestion {
            cwnd: INITIAL_CWND,
            ssthresh: MAX_CWND,
            last_cut: None,
        }
    }
}

impl Congestion {
    /// Congestion window in batches.
    pub fn cwnd(&self) -> f64 {
        self.cwnd
    }

    /// Whether `in_network` batches fill the window (no new batch may be sent).
    pub fn window_full(&self, in_network: usize) -> bool {
        in_network as f64 >= self.cwnd.floor()
    }

    /// `batches` batches were acknowledged: additive increase (+1 per batch below
    /// `ssthresh`, +1/cwnd above), bounded by [`MAX_CWND`].
    pub fn on_acked(&mut self, batches: u32) {
        for _ in 0..batches {
            self.cwnd += if self.cwnd < self.ssthresh {
                1.0
            } else {
                1.0 / self.cwnd
            };
        }
        self.cwnd = self.cwnd.min(MAX_CWND);
    }

    /// A loss was detected at `now` (`rtt`: the current round-trip estimate): halve the
    /// window, at most once per round trip.
    pub fn on_loss(&mut self, now: Instant, rtt: Duration) {
        if self
            .last_cut
            .is_some_and(|t| now.saturating_duration_since(t) < rtt)
        {
            return;
        }
        self.last_cut = Some(now);
        self.ssthresh = (self.cwnd / 2.0).max(MIN_CWND);
        // Multiplicative decrease only: the path's delay varies with relay queues, so a
        // timer is not proof of collapse (no reset to the minimum as in TCP).
        self.cwnd = self.ssthresh;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_grows_per_ack_and_halves_once_per_round_trip() {
        let mut c = Congestion::default();
        assert!(c.window_full(INITIAL_CWND as usize));
        assert!(!c.window_full(INITIAL_CWND as usize - 1));
        c.on_acked(4);
        assert_eq!(c.cwnd(), INITIAL_CWND + 4.0);
        let rtt = Duration::from_secs(1);
        c.on_loss(Instant::ZERO + rtt, rtt);
        assert_eq!(c.cwnd(), (INITIAL_CWND + 4.0) / 2.0);
        // A second loss within the round trip does not cut again.
        c.on_loss(Instant::ZERO + rtt + Duration::from_millis(500), rtt);
        assert_eq!(c.cwnd(), (INITIAL_CWND + 4.0) / 2.0);
        // Above ssthresh the window grows by 1/cwnd per batch.
        let w = c.cwnd();
        c.on_acked(1);
        assert_eq!(c.cwnd(), w + 1.0 / w);
        for i in 2..20 {
            c.on_loss(Instant::ZERO + rtt * i, rtt);
        }
        assert_eq!(c.cwnd(), MIN_CWND);
    }
}
