//! Hop-by-hop ARQ: the per-neighbour transmit window (RFC 6298 retransmission timer with
//! binary backoff, Karn's rule, selective-ack fast retransmit, ETX learned from
//! acknowledgements) and the receive side's duplicate filter and `LinkAck` (cumulative +
//! 32-bit selective bitmap) generation.
//!
//! Sequence arithmetic is modulo 2¹⁶. The sender never has more than [`LINK_WINDOW`]
//! consecutive sequence numbers outstanding, so a receiver that sees `s` knows every
//! number `≤ s − LINK_WINDOW` is finished from the sender's side (acknowledged or given up)
//! and slides its cumulative point forward: a sender that gives up a frame never stalls
//! the receiver. A frame `LINK_WINDOW` or more behind the cumulative point cannot be a
//! retransmission, so it means the sender restarted and the receiver resynchronises.

use crate::{Duration, Instant};
use borelink_proto::LinkAck;
use std::cell::Cell;
use std::collections::VecDeque;

/// Most frames outstanding per link: 32, the selective bitmap width (the most a receiver can
/// report without a wire change; a frame `LINK_WINDOW` numbers after the cumulative point is
/// bit 31).
pub const LINK_WINDOW: u16 = 32;
/// A frame is retransmitted before its timer when this many frames sent after it were
/// acknowledged (selective-ack fast retransmit, the hole is a loss rather than a delay).
pub const FAST_RETRANSMIT_AFTER: u8 = 3;
/// A receiver acknowledges at the latest after this many new frames.
pub const ACK_EVERY: u16 = 4;
/// ETX is kept in 1/16 transmissions (rank units); a perfect link costs this much.
pub const ETX_UNIT: u32 = 16;

/// `a − b` as a signed distance modulo 2¹⁶.
pub fn seq_diff(a: u16, b: u16) -> i32 {
    i32::from(a.wrapping_sub(b) as i16)
}

/// Whether `ack` acknowledges `seq` (cumulatively or by its selective bit).
fn covers(ack: LinkAck, seq: u16) -> bool {
    let d = seq_diff(seq, ack.cumulative);
    d <= 0 || (d <= 32 && ack.selective & (1u32 << (d - 1)) != 0)
}

/// RFC 6298 round-trip estimator with binary exponential backoff.
#[derive(Clone, Debug)]
pub struct RttEstimator {
    srtt: Option<Duration>,
    rttvar: Duration,
    rto: Duration,
    min_rto: Duration,
    max_rto: Duration,
}

impl RttEstimator {
    /// `initial` is used until the first measurement; every RTO is clamped to `[min, max]`.
    pub fn new(initial: Duration, min_rto: Duration, max_rto: Duration) -> Self {
        RttEstimator {
            srtt: None,
            rttvar: Duration::ZERO,
            rto: initial.clamp(min_rto, max_rto),
            min_rto,
            max_rto,
        }
    }

    /// A round-trip measurement of a frame sent exactly once (Karn's rule is the caller's).
    pub fn sample(&mut self, r: Duration) {
        match self.srtt {
            None => {
                self.srtt = Some(r);
                self.rttvar = r / 2;
            }
            Some(srtt) => {
                let diff = srtt.abs_diff(r);
                self.rttvar = (self.rttvar * 3 + diff) / 4;
                self.srtt = Some((srtt * 7 + r) / 8);
            }
        }
        let srtt = self.srtt.unwrap_or(r);
        let g = Duration::from_millis(1);
        self.rto = (srtt + (self.rttvar * 4).max(g)).clamp(self.min_rto, self.max_rto);
    }

    /// A retransmission timer expired: double the timeout (capped).
    pub fn backoff(&mut self) {
        self.rto = (self.rto * 2).min(self.max_rto);
    }

    pub fn rto(&self) -> Duration {
        self.rto
    }

    pub fn srtt(&self) -> Option<Duration> {
        self.srtt
    }
}

/// One frame sent and not yet acknowledged.
#[derive(Clone, Debug)]
pub struct InFlight<T> {
    pub seq: u16,
    pub item: T,
    /// Encoded datagram (header includes `seq`), reused for retransmissions.
    pub bytes: Vec<u8>,
    pub sent_at: Instant,
    /// Time of the first transmission.
    pub first_sent: Instant,
    pub transmissions: u8,
    pub deadline: Instant,
    pub retransmit_due: bool,
    /// Frames sent after this one and acknowledged while it was not (first send only).
    pub later_acked: u8,
}

/// Transmit side of one link (this node → one neighbour).
#[derive(Clone, Debug)]
pub struct TxLink<T> {
    next_seq: u16,
    in_flight: VecDeque<InFlight<T>>,
    pub rtt: RttEstimator,
    /// Smoothed expected transmissions per delivered frame, × [`ETX_UNIT`].
    etx: u32,
    /// Number of acknowledged-frame samples behind `etx`.
    etx_samples: u32,
    /// Data transmissions (first sends and retransmissions) and how many were acknowledged.
    pub transmissions: u64,
    pub acked: u64,
    /// Frames given up in a row without any acknowledgement in between.
    pub consecutive_failures: u32,
    /// Cached `next_deadline` (cleared by every change of the window).
    deadline_cache: Cell<Option<Option<Instant>>>,
}

impl<T> TxLink<T> {
    pub fn new(first_seq: u16, rtt: RttEstimator) -> Self {
        TxLink {
            next_seq: first_seq,
            in_flight: VecDeque::new(),
            rtt,
            etx: ETX_UNIT * 3 / 2,
            etx_samples: 0,
            transmissions: 0,
            acked: 0,
            consecutive_failures: 0,
            deadline_cache: Cell::new(None),
        }
    }

    /// Whether a new frame may enter the window.
    pub fn can_send_new(&self) -> bool {
        match self.in_flight.front() {
            None => true,
            Some(oldest) => {
                self.in_flight.len() < usize::from(LINK_WINDOW)
                    && seq_diff(self.next_seq, oldest.seq) < i32::from(LINK_WINDOW)
            }
        }
    }

    /// The sequence number the next new frame will carry.
    pub fn peek_seq(&self) -> u16 {
        self.next_seq
    }

    /// Record a first transmission of `bytes` (built with `peek_seq()`).
    pub fn sent_new(&mut self, now: Instant, item: T, bytes: Vec<u8>) {
        self.deadline_cache.set(None);
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        self.transmissions += 1;
        self.in_flight.push_back(InFlight {
            seq,
            item,
            bytes,
            sent_at: now,
            first_sent: now,
            transmissions: 1,
            deadline: now + self.rtt.rto(),
            retransmit_due: false,
            later_acked: 0,
        });
    }

    pub fn in_flight(&self) -> impl Iterator<Item = &InFlight<T>> {
        self.in_flight.iter()
    }

    pub fn in_flight_len(&self) -> usize {
        self.in_flight.len()
    }

    /// Apply a `LinkAck`; returns the acknowledged items. A frame sent once and still
    /// unacknowledged after [`FAST_RETRANSMIT_AFTER`] later frames were acknowledged is
    /// marked for retransmission at once (its timer would fire only after a whole RTO);
    /// later retransmissions of it wait for the timer, so this adds at most one send.
    pub fn on_ack(&mut self, now: Instant, ack: LinkAck) -> Vec<T> {
        self.deadline_cache.set(None);
        // Newest first, counting acknowledged frames: a hole learns how many later ones
        // arrived. Numbers are sent in order, so a later number was first sent after it.
        let mut later = 0u8;
        for f in self.in_flight.iter_mut().rev() {
            if covers(ack, f.seq) {
                later = later.saturating_add(1);
            } else if later > 0 && !f.retransmit_due && f.transmissions == 1 {
                f.later_acked = f.later_acked.saturating_add(later);
                if f.later_acked >= FAST_RETRANSMIT_AFTER {
                    f.retransmit_due = true;
                }
            }
        }
        let mut done = Vec::new();
        if later == 0 {
            return done;
        }
        // Remove the acknowledged frames in place, keeping the others in order.
        for _ in 0..self.in_flight.len() {
            let Some(f) = self.in_flight.pop_front() else {
                break;
            };
            if !covers(ack, f.seq) {
                self.in_flight.push_back(f);
                continue;
            }
            if f.transmissions == 1 {
                self.rtt.sample(now.saturating_duration_since(f.sent_at));
            }
            self.acked += 1;
            self.consecutive_failures = 0;
            self.etx_sample(u32::from(f.transmissions) * ETX_UNIT);
            done.push(f.item);
        }
        done
    }

    fn etx_sample(&mut self, sample: u32) {
        self.etx_samples = self.etx_samples.saturating_add(1);
        // Faster adaptation while the estimate is young, then weight 1/8.
        let w = self.etx_samples.min(8);
        self.etx = (self.etx * (w - 1) + sample) / w;
    }

    /// Expected transmissions × 16 learned from acknowledgements, if any were measured.
    pub fn etx(&self) -> Option<u32> {
        (self.etx_samples > 0).then_some(self.etx.max(ETX_UNIT))
    }

    /// Share of transmissions acknowledged, 0..=255.
    pub fn quality(&self) -> u8 {
        match self.etx() {
            None => 0,
            Some(etx) => ((ETX_UNIT * 255) / etx.max(ETX_UNIT)).min(255) as u8,
        }
    }

    /// Earliest retransmission deadline not yet expired.
    pub fn next_deadline(&self) -> Option<Instant> {
        if let Some(cached) = self.deadline_cache.get() {
            return cached;
        }
        let d = self
            .in_flight
            .iter()
            .filter(|f| !f.retransmit_due)
            .map(|f| f.deadline)
            .min();
        self.deadline_cache.set(Some(d));
        d
    }

    /// Whether some frame waits for retransmission.
    pub fn has_retransmit(&self) -> bool {
        self.in_flight.iter().any(|f| f.retransmit_due)
    }

    /// Expire deadlines: frames sent `max_retries + 1` times are given up (returned);
    /// the others are marked for retransmission (their next timeout doubles).
    pub fn on_timeout(&mut self, now: Instant, max_retries: u8) -> Vec<T> {
        self.deadline_cache.set(None);
        let mut given_up = Vec::new();
        // In place, keeping the order (no allocation unless a frame is given up).
        for _ in 0..self.in_flight.len() {
            let Some(mut f) = self.in_flight.pop_front() else {
                break;
            };
            if !f.retransmit_due && f.deadline <= now {
                if f.transmissions > max_retries {
                    self.consecutive_failures += 1;
                    self.etx_sample((u32::from(max_retries) + 1) * 2 * ETX_UNIT);
                    given_up.push(f.item);
                    continue;
                }
                f.retransmit_due = true;
            }
            self.in_flight.push_back(f);
        }
        given_up
    }

    /// The next retransmission, if one is due: its bytes (the frame is re-armed).
    pub fn take_retransmit(&mut self, now: Instant) -> Option<Vec<u8>> {
        self.deadline_cache.set(None);
        let f = self.in_flight.iter_mut().find(|f| f.retransmit_due)?;
        f.retransmit_due = false;
        f.transmissions = f.transmissions.saturating_add(1);
        // Binary backoff: the k-th transmission waits RTO × 2^(k−1), capped.
        let mut backed = self.rtt.clone();
        for _ in 1..f.transmissions.min(12) {
            backed.backoff();
        }
        f.deadline = now + backed.rto();
        f.sent_at = now;
        self.transmissions += 1;
        Some(f.bytes.clone())
    }

    /// Take every outstanding frame back (route change): they will be resent elsewhere.
    pub fn drain(&mut self) -> Vec<T> {
        self.deadline_cache.set(None);
        self.in_flight.drain(..).map(|f| f.item).collect()
    }
}

/// Receive side of one link (one neighbour → this node).
#[derive(Clone, Debug, Default)]
pub struct RxLink {
    synced: bool,
    cum: u16,
    bits: u32,
    pending: u16,
    first_pending_at: Option<Instant>,
    ack_now: bool,
}

impl RxLink {
    /// Forget everything (the sender restarted).
    pub fn reset(&mut self) {
        *self = RxLink::default();
    }

    /// A unicast frame with `seq` arrived: `true` if new, `false` if a duplicate.
    pub fn on_frame(&mut self, now: Instant, seq: u16) -> bool {
        let w = LINK_WINDOW;
        if !self.synced {
            self.synced = true;
            self.cum = seq.wrapping_sub(w);
            self.bits = 0;
        }
        let d = seq_diff(seq, self.cum);
        if d <= 0 {
            if d > -i32::from(w) {
                self.ack_now = true;
                return false;
            }
            // Not a retransmission: the sender restarted its numbering.
            self.cum = seq.wrapping_sub(w);
            self.bits = 0;
        }
        let floor = seq.wrapping_sub(w);
        let slide = seq_diff(floor, self.cum);
        if slide > 0 {
            self.bits = if slide >= 32 { 0 } else { self.bits >> slide };
            self.cum = floor;
        }
        let bit = (seq_diff(seq, self.cum) - 1) as u32;
        if self.bits & (1 << bit) != 0 {
            self.ack_now = true;
            return false;
        }
        self.bits |= 1 << bit;
        while self.bits & 1 != 0 {
            self.bits >>= 1;
            self.cum = self.cum.wrapping_add(1);
        }
        self.pending += 1;
        if self.first_pending_at.is_none() {
            self.first_pending_at = Some(now);
        }
        if self.pending >= ACK_EVERY {
            self.ack_now = true;
        }
        true
    }

    /// Whether an acknowledgement is owed at all.
    pub fn owes_ack(&self) -> bool {
        self.ack_now || self.pending > 0
    }

    /// Whether the acknowledgement must go out now (count reached, duplicate, or delay over).
    pub fn ack_due(&self, now: Instant, delay: Duration) -> bool {
        self.ack_now || self.first_pending_at.is_some_and(|t| now >= t + delay)
    }

    /// When the delayed acknowledgement becomes due.
    pub fn ack_deadline(&self, delay: Duration) -> Option<Instant> {
        if self.ack_now {
            return None;
        }
        self.first_pending_at.map(|t| t + delay)
    }

    /// Mark the ack as due now (used by the timer).
    pub fn force_due(&mut self) {
        if self.owes_ack() {
            self.ack_now = true;
        }
    }

    /// Produce the acknowledgement and clear the owed state.
    pub fn take_ack(&mut self) -> LinkAck {
        self.pending = 0;
        self.first_pending_at = None;
        self.ack_now = false;
        LinkAck {
            cumulative: self.cum,
            selective: self.bits,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn rtt_estimator_follows_rfc6298() {
        let mut r = RttEstimator::new(ms(1000), ms(10), ms(60_000));
        assert_eq!(r.rto(), ms(1000));
        r.sample(ms(100));
        assert_eq!(r.srtt(), Some(ms(100)));
        // rto = srtt + 4 * rttvar = 100 + 4 * 50
        assert_eq!(r.rto(), ms(300));
        r.sample(ms(100));
        // rttvar = 3/4 * 50 + 0 = 37.5; srtt = 100
        assert_eq!(r.rto(), ms(100) + Duration::from_micros(37_500) * 4);
        for _ in 0..50 {
            r.sample(ms(100));
        }
        assert!(r.rto() < ms(110), "converges: {:?}", r.rto());
    }

    #[test]
    fn timeouts_double_and_cap() {
        let mut r = RttEstimator::new(ms(200), ms(10), ms(1000));
        r.backoff();
        assert_eq!(r.rto(), ms(400));
        r.backoff();
        assert_eq!(r.rto(), ms(800));
        r.backoff();
        assert_eq!(r.rto(), ms(1000));
    }

    #[test]
    fn retransmission_deadlines_double_until_given_up() {
        let mut tx: TxLink<u32> = TxLink::new(5, RttEstimator::new(ms(100), ms(10), ms(100_000)));
        let mut now = Instant::ZERO;
        tx.sent_new(now, 7, vec![1]);
        let mut gaps = Vec::new();
        for _ in 0..3 {
            let dl = tx.next_deadline().unwrap();
            gaps.push(dl.saturating_duration_since(now));
            now = dl;
            assert!(tx.on_timeout(now, 3).is_empty());
            assert!(tx.take_retransmit(now).is_some());
        }
        assert_eq!(gaps, vec![ms(100), ms(200), ms(400)]);
        let dl = tx.next_deadline().unwrap();
        assert_eq!(tx.on_timeout(dl, 3), vec![7]);
        assert_eq!(tx.in_flight_len(), 0);
        assert_eq!(tx.consecutive_failures, 1);
    }

    #[test]
    fn window_limits_outstanding_frames() {
        let mut tx: TxLink<u16> = TxLink::new(65530, RttEstimator::new(ms(100), ms(10), ms(1000)));
        let mut n = 0;
        while tx.can_send_new() {
            let s = tx.peek_seq();
            tx.sent_new(Instant::ZERO, s, vec![]);
            n += 1;
        }
        assert_eq!(n, LINK_WINDOW);
        assert_eq!(n, 32);
        // Selective ack of all but the first keeps the window blocked by the oldest.
        let ack = LinkAck {
            cumulative: 65529,
            selective: 0xFFFF_FFFE,
        };
        assert_eq!(tx.on_ack(Instant(1000), ack).len(), 31);
        assert!(!tx.can_send_new() && tx.in_flight_len() == 1);
        let ack = LinkAck {
            cumulative: 65530,
            selective: 0,
        };
        assert_eq!(tx.on_ack(Instant(2000), ack), vec![65530]);
        assert!(tx.can_send_new());
    }

    fn acks(ack: LinkAck, seq: u16) -> bool {
        covers(ack, seq)
    }

    /// A full window of 32 with its oldest frame lost: the receiver's bitmap reports all 31
    /// others (the newest is bit 31), the sender keeps exactly the hole, and across the
    /// 2¹⁶ wrap the receiver neither stalls nor takes the next window for duplicates.
    #[test]
    fn full_window_of_32_round_trips_through_the_receiver_bitmap() {
        let mut tx: TxLink<u16> = TxLink::new(65520, RttEstimator::new(ms(100), ms(10), ms(1000)));
        let mut rx = RxLink::default();
        let t = Instant::ZERO;
        for round in 0..3u16 {
            let mut seqs = Vec::new();
            while tx.can_send_new() {
                let s = tx.peek_seq();
                tx.sent_new(t, s, vec![]);
                seqs.push(s);
            }
            assert_eq!(seqs.len(), 32, "round {round}");
            let (lost, rest) = seqs.split_first().unwrap();
            for &s in rest {
                assert!(rx.on_frame(t, s), "{s} new");
            }
            let ack = rx.take_ack();
            assert!(!acks(ack, *lost) && rest.iter().all(|&s| acks(ack, s)));
            assert_eq!(ack.selective, 0xFFFF_FFFE, "round {round}");
            assert_eq!(tx.on_ack(Instant(1000), ack).len(), 31);
            assert_eq!(
                tx.in_flight().map(|f| f.seq).collect::<Vec<_>>(),
                vec![*lost]
            );
            // The hole is resent (fast retransmit) and now arrives.
            assert!(tx.take_retransmit(Instant(1000)).is_some());
            assert!(rx.on_frame(t, *lost));
            let ack = rx.take_ack();
            assert_eq!((ack.cumulative, ack.selective), (*rest.last().unwrap(), 0));
            assert_eq!(tx.on_ack(Instant(2000), ack), vec![*lost]);
            assert!(!rx.on_frame(t, *lost), "late copy is a duplicate");
        }
    }

    #[test]
    fn a_hole_is_resent_once_three_later_frames_are_acked() {
        let mut tx: TxLink<u16> = TxLink::new(10, RttEstimator::new(ms(100), ms(10), ms(1000)));
        for s in 10..20 {
            tx.sent_new(Instant::ZERO, s, vec![s as u8]);
        }
        // 10 lost; 11 and 12 acked: not yet (could be late).
        let sel = |bits: u32| LinkAck {
            cumulative: 9,
            selective: bits,
        };
        assert_eq!(tx.on_ack(Instant(500), sel(0b110)).len(), 2);
        assert!(!tx.has_retransmit());
        // A third later frame (13) in a later ack: 10 is due without waiting for its timer.
        assert_eq!(tx.on_ack(Instant(600), sel(0b1110)), vec![13]);
        assert!(tx.has_retransmit());
        assert_eq!(tx.take_retransmit(Instant(600)), Some(vec![10]));
        // Once resent, later acks leave it to the (backed-off) timer: one extra send at most.
        assert_eq!(tx.on_ack(Instant(700), sel(0b1111_1110)).len(), 4);
        assert!(!tx.has_retransmit());
        let f = tx.in_flight().next().unwrap();
        assert_eq!((f.seq, f.transmissions), (10, 2));
        // A delay rather than a loss (ack of 10 and everything after) completes normally.
        let all = LinkAck {
            cumulative: 19,
            selective: 0,
        };
        assert_eq!(tx.on_ack(Instant(800), all).len(), 3);
        assert_eq!(tx.in_flight_len(), 0);
    }

    #[test]
    fn receiver_dedupes_and_acks_selectively() {
        let mut rx = RxLink::default();
        let t = Instant::ZERO;
        assert!(rx.on_frame(t, 100));
        assert!(rx.on_frame(t, 102)); // 101 lost
        assert!(!rx.on_frame(t, 102));
        let ack = rx.take_ack();
        assert!(acks(ack, 100) && acks(ack, 102) && !acks(ack, 101));
        assert!(rx.on_frame(t, 101));
        let ack = rx.take_ack();
        assert!((100..=102).all(|s| acks(ack, s)) && !acks(ack, 103));
        assert!(!rx.on_frame(t, 100));
        // The cumulative point catches up as the sender moves on.
        for s in 103..=140 {
            assert!(rx.on_frame(t, s));
        }
        assert_eq!(rx.take_ack().cumulative, 140);
    }

    #[test]
    fn receiver_slides_past_abandoned_frames_and_resyncs_on_restart() {
        let mut rx = RxLink::default();
        let t = Instant::ZERO;
        for s in 1..=40 {
            if s != 30 {
                assert!(rx.on_frame(t, s));
            }
        }
        let ack = rx.take_ack();
        assert!(!acks(ack, 30) && acks(ack, 29) && acks(ack, 40));
        // 30 abandoned by the sender; 30 + LINK_WINDOW proves it.
        assert!(rx.on_frame(t, 30 + LINK_WINDOW + 1));
        assert!(rx.take_ack().cumulative >= 30);
        // Sender restarted at a far-away number: accepted, not a duplicate.
        assert!(rx.on_frame(t, 3));
        assert!(rx.on_frame(t, 4));
        let ack = rx.take_ack();
        assert!(acks(ack, 3) && acks(ack, 4));
    }

    #[test]
    fn delayed_ack_after_count_or_delay() {
        let mut rx = RxLink::default();
        let d = ms(50);
        rx.on_frame(Instant::ZERO, 1);
        assert!(!rx.ack_due(Instant::ZERO, d));
        assert_eq!(rx.ack_deadline(d), Some(Instant::ZERO + d));
        assert!(rx.ack_due(Instant::ZERO + d, d));
        for s in 2..=4 {
            rx.on_frame(Instant::ZERO, s);
        }
        assert!(rx.ack_due(Instant::ZERO, d));
        rx.take_ack();
        assert!(!rx.owes_ack());
    }

    #[test]
    fn etx_learns_from_ack_success() {
        let mut tx: TxLink<u16> = TxLink::new(0, RttEstimator::new(ms(100), ms(10), ms(1000)));
        assert_eq!(tx.etx(), None);
        for i in 0..20u16 {
            tx.sent_new(Instant::ZERO, i, vec![]);
            let ack = LinkAck {
                cumulative: i,
                selective: 0,
            };
            tx.on_ack(Instant(10), ack);
        }
        assert_eq!(tx.etx(), Some(ETX_UNIT));
        assert_eq!(tx.quality(), 255);
    }
}
