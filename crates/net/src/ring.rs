//! The origin's end-to-end resend ring: every batch of this node's own sensors stays here
//! until the gateway's cumulative `EndToEndAck` (or a SACK range) covers it. A batch is
//! resent when its end-to-end timer expires (RFC 6298 estimator over ack latency, binary
//! backoff) or right away after a route repair. Each sensor's ring is bounded in samples;
//! overflow evicts the oldest batch and reports it lost (`RingOverflow`).
//! At most a congestion window of own batches is in the network at once ([`Congestion`],
//! `congestion.rs`); excess offered load waits here.
//! Unsent contiguous batches are merged (up to `max_batch_samples`, and up to the per-sensor
//! cap the node derives from the frame size its samples actually encode to) so a busy uplink
//! carries few large frames while an idle one sends each batch at once.
//! The ring also owns each stream's header compression state (`docs/protocol.md`, "Stream
//! context"): the context in force (kind, rate, versions, timestamp anchor, generation), the
//! re-anchoring when a batch's time strays from the derived one, and which generation the
//! gateway is known to hold (a batch carrying it was acknowledged), so a batch carries its
//! context only until then, and on every resend.

use crate::arq::RttEstimator;
use crate::congestion::{Congestion, MAX_CWND};
use crate::{Duration, Instant, LossReason, LostSamples, NodeEvent};
use borelink_proto::{CompactBatch, EndToEndAck, SampleBatch, StreamContext, MAX_SENSORS_PER_NODE};
use std::cell::Cell;
use std::collections::{BTreeMap, VecDeque};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Waiting to be handed to the uplink queue.
    Unsent,
    /// Handed to the uplink; resend at `deadline` unless acknowledged.
    Sent { at: Instant, deadline: Instant },
}

#[derive(Clone, Debug)]
struct Entry {
    batch: SampleBatch,
    state: State,
    sends: u32,
    /// The stream context the batch was taken under, and its generation.
    ctx: StreamContext,
    gen: u8,
    /// Sent at least once carrying `ctx`: acknowledged, the gateway holds it.
    carried: bool,
}

impl Entry {
    fn end(&self) -> u32 {
        self.batch
            .first_seq
            .wrapping_add(self.batch.samples.0.len() as u32)
    }
}

/// A batch evicted while in the network: it may still arrive, so it keeps occupying the
/// congestion window (and holds `oldest_retained_seq` back) until acknowledged or its
/// timer expires. It is never resent.
#[derive(Clone, Copy, Debug)]
struct Ghost {
    first_seq: u32,
    end: u32,
    /// When it was last sent: a newer acknowledged batch proves it lost.
    at: Instant,
    deadline: Instant,
}

/// Bound on ghosts per sensor.
const MAX_GHOSTS: usize = MAX_CWND as usize;

impl SensorRing {
    /// Recompute the state counters from the entries (after an O(n) pass over them).
    fn recount(&mut self) {
        self.sent = self
            .entries
            .iter()
            .filter(|e| matches!(e.state, State::Sent { .. }))
            .count();
        self.unsent = self.entries.len() - self.sent;
        self.unsent_from = self
            .entries
            .iter()
            .position(|e| e.state == State::Unsent)
            .unwrap_or(self.entries.len());
    }

    /// Nothing below this is held (nor possibly still in the network as a ghost).
    fn oldest_retained(&self) -> u32 {
        self.ghosts
            .front()
            .map(|g| g.first_seq)
            .or_else(|| self.entries.front().map(|e| e.batch.first_seq))
            .unwrap_or(self.next_seq)
    }
}

#[derive(Debug)]
struct SensorRing {
    boot_epoch: u32,
    ghosts: VecDeque<Ghost>,
    entries: VecDeque<Entry>,
    /// Entries in state `Sent` and `Unsent` (kept so the per-frame questions "anything to
    /// send?" and "how many in the network?" do not scan a ring of hundreds of batches).
    sent: usize,
    unsent: usize,
    /// No entry before this index is `Unsent` (where `take_next` starts looking).
    unsent_from: usize,
    samples: usize,
    /// End of the newest batch submitted.
    next_seq: u32,
    /// Most samples merged into one batch (from the encoded size of recent frames).
    merge_cap: usize,
    /// Highest cumulative point the gateway acknowledged (this epoch): while the oldest
    /// sample held is no higher, the gateway has no gap the origin gave up on, and batches
    /// need not say what is retained.
    acked_cum: u32,
    /// The stream's context in force and its generation (wrapping; `CONTEXT_GEN_MOD` of it
    /// on the wire).
    ctx: Option<StreamContext>,
    gen: u8,
    /// Newest generation the gateway is known to hold (a batch carrying it was acked).
    known_gen: Option<u8>,
    /// First seq and (own) time of the batch submitted last.
    last_time: Option<(u32, u64)>,
}

/// Every own sensor's resend ring.
#[derive(Debug)]
pub struct Ring {
    cap_samples: usize,
    max_batch_samples: usize,
    sensors: BTreeMap<u8, SensorRing>,
    rtt: RttEstimator,
    last_served: u8,
    /// Latest send time of any batch acknowledged so far: an unacknowledged batch sent
    /// before it was lost on the way (fast resend, no timer wait).
    acked_sent_hw: Option<Instant>,
    /// Batches resent because a later batch was acknowledged first.
    pub fast_resends: u64,
    /// Evicted batches proven lost by a newer acknowledged batch (the gateway should
    /// hear the new `oldest_retained_seq` soon).
    pub ghosts_proven_lost: u64,
    congestion: Congestion,
    pub evicted_samples: u64,
    pub rejected_batches: u64,
    /// Cached `next_deadline` (cleared by every mutation): relays poll timers far more
    /// often than their own ring changes.
    deadline_cache: Cell<Option<Option<Instant>>>,
    /// A batch whose time is within this of the context's derived time goes without a
    /// timestamp (and is stamped with the derived time); beyond it the stream re-anchors.
    timestamp_tolerance_ms: u64,
    /// Contexts started (re-anchorings included), for the tests and the stats.
    pub contexts_started: u64,
}

impl Ring {
    pub fn new(cap_samples: usize, max_batch_samples: usize, e2e_timeout: Duration) -> Self {
        Ring {
            cap_samples: cap_samples.max(1),
            max_batch_samples: max_batch_samples.max(1),
            sensors: BTreeMap::new(),
            rtt: RttEstimator::new(e2e_timeout, e2e_timeout, Duration::from_secs(300)),
            last_served: u8::MAX,
            acked_sent_hw: None,
            fast_resends: 0,
            ghosts_proven_lost: 0,
            congestion: Congestion::default(),
            evicted_samples: 0,
            rejected_batches: 0,
            deadline_cache: Cell::new(None),
            timestamp_tolerance_ms: 0,
            contexts_started: 0,
        }
    }

    /// See `NodeConfig::timestamp_tolerance_ms`.
    pub fn set_timestamp_tolerance(&mut self, ms: u64) {
        self.timestamp_tolerance_ms = ms;
    }

    /// Samples held (not yet acknowledged end to end).
    pub fn unacked(&self) -> u64 {
        self.sensors.values().map(|s| s.samples as u64).sum()
    }

    /// `(sensor, next_seq, oldest_retained_seq)` of every sensor seen.
    pub fn sensor_states(&self) -> impl Iterator<Item = (u8, u32, u32)> + '_ {
        self.sensors
            .iter()
            .map(|(id, s)| (*id, s.next_seq, s.oldest_retained()))
    }

    pub fn e2e_rto(&self) -> Duration {
        self.rtt.rto()
    }

    /// Add a batch; evictions are appended to `events`. Returns whether a batch that was
    /// never delivered left the ring (the gateway should hear `oldest_retained_seq` soon).
    pub fn submit(&mut self, mut batch: SampleBatch, events: &mut VecDeque<NodeEvent>) -> bool {
        self.deadline_cache.set(None);
        if batch.samples.0.is_empty() {
            return false;
        }
        if !self.sensors.contains_key(&batch.sensor) && self.sensors.len() >= MAX_SENSORS_PER_NODE {
            self.rejected_batches += 1;
            return false;
        }
        let mut evicted = false;
        let ring = self
            .sensors
            .entry(batch.sensor)
            .or_insert_with(|| SensorRing {
                boot_epoch: batch.boot_epoch,
                ghosts: VecDeque::new(),
                entries: VecDeque::new(),
                sent: 0,
                unsent: 0,
                unsent_from: 0,
                samples: 0,
                next_seq: batch.first_seq,
                merge_cap: usize::MAX,
                acked_cum: 0,
                ctx: None,
                gen: 0,
                known_gen: None,
                last_time: None,
            });
        if ring.boot_epoch != batch.boot_epoch {
            // A new stream: the gateway holds nothing of it.
            ring.acked_cum = 0;
            ring.ctx = None;
            ring.known_gen = None;
        }
        let (ctx, reanchor) = context_for(
            ring.ctx,
            ring.last_time,
            &mut batch,
            self.timestamp_tolerance_ms,
        );
        ring.last_time = Some((batch.first_seq, batch.timestamp_ms));
        if reanchor {
            if ring.ctx.is_some() {
                ring.gen = ring.gen.wrapping_add(1);
            }
            ring.ctx = Some(ctx);
            self.contexts_started += 1;
        }
        let gen = ring.gen;
        ring.boot_epoch = batch.boot_epoch;
        let n = batch.samples.0.len();
        let end = batch.first_seq.wrapping_add(n as u32);
        ring.next_seq = end;
        ring.samples += n;
        let merged = match ring.entries.back_mut() {
            Some(last)
                if last.state == State::Unsent
                    && last.end() == batch.first_seq
                    && last.gen == gen
                    && last.batch.boot_epoch == batch.boot_epoch
                    && last.batch.rate_hz == batch.rate_hz
                    && last.batch.kind == batch.kind
                    && last.batch.accel_params_version == batch.accel_params_version
                    && last.batch.gyro_params_version == batch.gyro_params_version
                    && last.batch.samples.0.len() + n
                        <= self.max_batch_samples.min(ring.merge_cap) =>
            {
                last.batch.samples.0.extend_from_slice(&batch.samples.0);
                true
            }
            _ => false,
        };
        if !merged {
            ring.entries.push_back(Entry {
                batch,
                state: State::Unsent,
                sends: 0,
                ctx,
                gen,
                carried: false,
            });
            ring.unsent += 1;
        }
        while ring.samples > self.cap_samples {
            let Some(old) = ring.entries.pop_front() else {
                break;
            };
            match old.state {
                State::Sent { .. } => ring.sent -= 1,
                State::Unsent => ring.unsent -= 1,
            }
            ring.unsent_from = ring.unsent_from.saturating_sub(1);
            let count = old.batch.samples.0.len();
            ring.samples -= count;
            evicted = true;
            if let State::Sent { at, deadline } = old.state {
                if ring.ghosts.len() >= MAX_GHOSTS {
                    ring.ghosts.pop_front();
                }
                ring.ghosts.push_back(Ghost {
                    first_seq: old.batch.first_seq,
                    end: old.end(),
                    at,
                    deadline,
                });
            }
            self.evicted_samples += count as u64;
            events.push_back(NodeEvent::SamplesLost(LostSamples {
                origin: old.batch.origin,
                sensor: old.batch.sensor,
                boot_epoch: old.batch.boot_epoch,
                first_seq: old.batch.first_seq,
                count: count as u32,
                reason: LossReason::RingOverflow,
            }));
        }
        evicted
    }

    /// Merge at most `cap` samples into one batch of `sensor` (at least one).
    pub fn set_merge_cap(&mut self, sensor: u8, cap: usize) {
        if let Some(ring) = self.sensors.get_mut(&sensor) {
            ring.merge_cap = cap.max(1);
        }
    }

    /// Whether some batch waits to be sent.
    pub fn has_unsent(&self) -> bool {
        self.sensors.values().any(|s| s.unsent > 0)
    }

    /// The next batch to hand to the uplink (oldest unsent of the next sensor in turn);
    /// marks it sent at `now`.
    pub fn take_next(&mut self, now: Instant) -> Option<CompactBatch> {
        self.deadline_cache.set(None);
        if self.congestion.window_full(self.in_network()) {
            return None;
        }
        // Round robin: the first sensor after the last one served that has something unsent.
        use std::ops::Bound::{Excluded, Unbounded};
        let next = self
            .sensors
            .range((Excluded(self.last_served), Unbounded))
            .chain(self.sensors.range(..=self.last_served))
            .find(|(_, r)| r.unsent > 0)
            .map(|(id, _)| *id);
        if let Some(id) = next {
            let ring = self.sensors.get_mut(&id)?;
            let oldest = ring.oldest_retained();
            let from = ring.unsent_from;
            if let Some((i, e)) = ring
                .entries
                .iter_mut()
                .enumerate()
                .skip(from)
                .find(|(_, e)| e.state == State::Unsent)
            {
                ring.sent += 1;
                ring.unsent -= 1;
                ring.unsent_from = i + 1;
                e.sends += 1;
                let mut backed = self.rtt.clone();
                for _ in 1..e.sends.min(8) {
                    backed.backoff();
                }
                e.state = State::Sent {
                    at: now,
                    deadline: now + backed.rto(),
                };
                self.last_served = id;
                let mut out = e.batch.clone();
                // Only news costs bytes: the span is stated while the origin holds nothing
                // from somewhere above the gateway's acknowledged point.
                out.retained_span =
                    (oldest > ring.acked_cum).then(|| out.first_seq.wrapping_sub(oldest));
                // The context goes until the gateway is known to hold it, and on every
                // resend (a gateway that lost it recovers at the first).
                let carry = e.sends > 1 || ring.known_gen != Some(e.gen);
                e.carried |= carry;
                return Some(CompactBatch::compress(&out, &e.ctx, e.gen, carry));
            }
        }
        None
    }

    /// A batch handed out was dropped before leaving this node: send it again.
    pub fn unsend(&mut self, sensor: u8, first_seq: u32) {
        self.deadline_cache.set(None);
        if let Some(ring) = self.sensors.get_mut(&sensor) {
            if let Some((i, e)) = ring
                .entries
                .iter_mut()
                .enumerate()
                .find(|(_, e)| e.batch.first_seq == first_seq)
            {
                if e.state != State::Unsent {
                    e.state = State::Unsent;
                    ring.sent -= 1;
                    ring.unsent += 1;
                    ring.unsent_from = ring.unsent_from.min(i);
                }
                e.sends = e.sends.saturating_sub(1);
            }
        }
    }

    /// Route repaired: everything sent and unacknowledged goes again.
    pub fn resend_all(&mut self) {
        self.deadline_cache.set(None);
        for ring in self.sensors.values_mut() {
            for e in ring.entries.iter_mut() {
                e.state = State::Unsent;
            }
            ring.recount();
        }
    }

    /// Earliest end-to-end resend deadline.
    pub fn next_deadline(&self) -> Option<Instant> {
        if let Some(cached) = self.deadline_cache.get() {
            return cached;
        }
        let d = self.compute_next_deadline();
        self.deadline_cache.set(Some(d));
        d
    }

    fn compute_next_deadline(&self) -> Option<Instant> {
        let ghosts = self
            .sensors
            .values()
            .flat_map(|s| s.ghosts.iter().map(|g| g.deadline));
        self.sensors
            .values()
            .flat_map(|s| s.entries.iter())
            .filter_map(|e| match e.state {
                State::Sent { deadline, .. } => Some(deadline),
                State::Unsent => None,
            })
            .chain(ghosts)
            .min()
    }

    /// Whether own batches wait because the congestion window is full: the path to the
    /// gateway is carrying all it can.
    pub fn window_limited(&self) -> bool {
        self.has_unsent() && self.congestion.window_full(self.in_network())
    }

    /// Own batches sent and not yet acknowledged or timed out.
    pub fn in_network(&self) -> usize {
        self.sensors.values().map(|s| s.ghosts.len() + s.sent).sum()
    }

    /// Congestion window in batches.
    pub fn cwnd(&self) -> f64 {
        self.congestion.cwnd()
    }

    /// A loss was detected (a hole below an acknowledged batch, or a timer).
    fn loss_signal(&mut self, now: Instant) {
        let rtt = self.rtt.srtt().unwrap_or(self.rtt.rto());
        self.congestion.on_loss(now, rtt);
    }

    /// Expire end-to-end timers: those batches become unsent again (returns how many);
    /// expired ghosts are forgotten.
    pub fn on_timeout(&mut self, now: Instant) -> usize {
        let n = self.expire(now);
        if n > 0 {
            self.loss_signal(now);
        }
        n
    }

    fn expire(&mut self, now: Instant) -> usize {
        self.deadline_cache.set(None);
        let mut n = 0;
        let mut backed = self.rtt.clone();
        backed.backoff();
        let retry = now + backed.rto();
        for ring in self.sensors.values_mut() {
            ring.ghosts.retain(|g| g.deadline > now);
            // Like TCP's retransmission timer: only the oldest expired batch goes again;
            // the rest wait one backed-off timeout more (an ack, or a hole behind a newer
            // acknowledged batch, settles them without a burst of spurious resends).
            let mut first = true;
            for e in ring.entries.iter_mut() {
                if let State::Sent { at, deadline } = e.state {
                    if deadline <= now {
                        if first {
                            e.state = State::Unsent;
                            n += 1;
                            first = false;
                        } else {
                            e.state = State::Sent {
                                at,
                                deadline: retry,
                            };
                        }
                    }
                }
            }
            ring.recount();
        }
        n
    }

    /// Apply the gateway's end-to-end ack; returns the samples released.
    pub fn on_ack(&mut self, now: Instant, ack: &EndToEndAck) -> u64 {
        self.deadline_cache.set(None);
        let Some(ring) = self.sensors.get_mut(&ack.sensor) else {
            return 0;
        };
        if ring.boot_epoch != ack.boot_epoch {
            return 0;
        }
        ring.acked_cum = ring.acked_cum.max(ack.cumulative);
        let covered = |start: u32, end: u32| {
            end.wrapping_sub(ack.cumulative) as i32 <= 0
                || ack.sack.iter().any(|r| {
                    start.wrapping_sub(r.start) as i32 >= 0 && end.wrapping_sub(r.end) as i32 <= 0
                })
        };
        ring.ghosts.retain(|g| !covered(g.first_seq, g.end));
        let mut released = 0u64;
        let mut released_batches = 0u32;
        let mut keep = VecDeque::with_capacity(ring.entries.len());
        for mut e in ring.entries.drain(..) {
            let (start, end) = (e.batch.first_seq, e.end());
            if covered(start, end) {
                // Acknowledged after carrying its context: the gateway holds it (the
                // newest such generation; an old one's resend moves nothing back).
                let newer = ring
                    .known_gen
                    .is_none_or(|k| (e.gen.wrapping_sub(k) as i8) > 0);
                if e.carried && newer {
                    ring.known_gen = Some(e.gen);
                }
                if let State::Sent { at, .. } = e.state {
                    if e.sends == 1 {
                        self.rtt.sample(now.saturating_duration_since(at));
                    }
                    self.acked_sent_hw = Some(self.acked_sent_hw.map_or(at, |h| h.max(at)));
                    released_batches += 1;
                }
                released += (end.wrapping_sub(start)) as u64;
                continue;
            }
            // Partly below the cumulative point: trim the acknowledged prefix.
            let k = ack.cumulative.wrapping_sub(start) as i32;
            if k > 0 {
                let k = k as usize;
                e.batch.samples.0.drain(..k);
                e.batch.first_seq = ack.cumulative;
                e.batch.timestamp_ms = crate::stream::advance_timestamp(
                    e.batch.timestamp_ms,
                    u32::try_from(k).unwrap_or(u32::MAX),
                    e.batch.rate_hz,
                );
                released += k as u64;
            }
            keep.push_back(e);
        }
        let mut holes = 0;
        if let Some(hw) = self.acked_sent_hw {
            // An evicted batch sent before one now acknowledged will not arrive: stop
            // waiting for it, so `oldest_retained_seq` moves on and the gateway closes
            // the gap at the next status instead of holding later samples back.
            let before = ring.ghosts.len();
            ring.ghosts.retain(|g| g.at >= hw);
            self.ghosts_proven_lost += (before - ring.ghosts.len()) as u64;
            for e in keep.iter_mut() {
                if let State::Sent { at, .. } = e.state {
                    if at < hw {
                        e.state = State::Unsent;
                        holes += 1;
                    }
                }
            }
        }
        if released_batches > 0 {
            // RFC 6298 (5.3): an ack for new data restarts the timer. The path delivers;
            // what is still outstanding is queued behind, not lost (a real loss shows as a
            // hole below a newer acknowledged batch, handled above).
            let restart = now + self.rtt.rto();
            for e in keep.iter_mut() {
                if let State::Sent { at, deadline } = e.state {
                    if deadline < restart {
                        e.state = State::Sent {
                            at,
                            deadline: restart,
                        };
                    }
                }
            }
        }
        ring.entries = keep;
        ring.recount();
        ring.samples -= released as usize;
        self.fast_resends += holes;
        self.congestion.on_acked(released_batches);
        if holes > 0 {
            self.loss_signal(now);
        }
        released
    }
}

/// The context `batch` goes under, and whether it is a new one (anchored at `batch`).
/// Under the current context `cur` (if its kind, rate and versions fit): a time within
/// `tolerance` ms of the derived one is replaced by it (no timestamp on the wire); one
/// that is not, but is the derived time from the previous batch (`last`: the clock moved
/// and runs steadily again, e.g. drift), re-anchors; anything else (a one-off, or a rate
/// the stamps do not follow) keeps the context and carries its own timestamp. Without a
/// fixed rate every batch carries its timestamp under one context.
fn context_for(
    cur: Option<StreamContext>,
    last: Option<(u32, u64)>,
    batch: &mut SampleBatch,
    tolerance: u64,
) -> (StreamContext, bool) {
    let Some(c) = cur.filter(|c| c.fits(batch)) else {
        return (StreamContext::of(batch), true);
    };
    if c.rate_mhz == 0 {
        return (c, false);
    }
    let near = |ctx: &StreamContext| {
        ctx.derive(batch.first_seq)
            .ok()
            .filter(|t| t.abs_diff(batch.timestamp_ms) <= tolerance)
    };
    if let Some(t) = near(&c) {
        batch.timestamp_ms = t;
        return (c, false);
    }
    let steady = last.is_some_and(|(seq, ms)| {
        near(&StreamContext {
            anchor_seq: seq,
            anchor_ms: ms,
            ..c
        })
        .is_some()
    });
    if steady {
        (StreamContext::of(batch), true)
    } else {
        (c, false)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::congestion::{INITIAL_CWND, MIN_CWND};
    use borelink_proto::{QuantSample, SampleKind, Samples, SeqRange};

    pub(crate) fn batch(sensor: u8, first_seq: u32, n: usize) -> SampleBatch {
        SampleBatch {
            origin: 3,
            sensor,
            boot_epoch: 1,
            first_seq,
            timestamp_ms: u64::from(first_seq) * 10,
            rate_hz: 100,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(vec![QuantSample::default(); n]),
        }
    }

    #[test]
    fn overflow_evicts_oldest_and_reports() {
        let mut r = Ring::new(100, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..12 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            let _ = r.take_next(Instant::ZERO); // prevent merging
        }
        assert_eq!(r.unacked(), 100);
        assert_eq!(ev.len(), 2);
        assert!(matches!(
            ev[0],
            NodeEvent::SamplesLost(LostSamples {
                first_seq: 0,
                count: 10,
                reason: LossReason::RingOverflow,
                ..
            })
        ));
        // The evicted batches were in the network: they may still arrive.
        let (_, next, oldest) = r.sensor_states().next().unwrap();
        assert_eq!((next, oldest), (120, 0));
        assert_eq!(r.in_network(), 8);
        r.on_timeout(Instant::ZERO + Duration::from_secs(6));
        // Ghosts expired; of the six sent batches only the oldest goes again, the other
        // five wait one backed-off timeout more.
        assert_eq!(r.in_network(), 5);
        let (_, _, oldest) = r.sensor_states().next().unwrap();
        assert_eq!(oldest, 20);
    }

    #[test]
    fn unsent_batches_merge_up_to_the_limit() {
        let mut r = Ring::new(1000, 25, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..5 {
            r.submit(batch(0, i * 10, 10), &mut ev);
        }
        let a = r.take_next(Instant::ZERO).unwrap();
        assert_eq!((a.first_seq, a.samples.0.len()), (0, 20));
        let b = r.take_next(Instant::ZERO).unwrap();
        assert_eq!((b.first_seq, b.samples.0.len()), (20, 20));
    }

    #[test]
    fn ack_releases_trims_and_sacks() {
        let mut r = Ring::new(1000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..5 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            r.take_next(Instant::ZERO).unwrap();
        }
        let ack = EndToEndAck {
            origin: 3,
            sensor: 0,
            boot_epoch: 1,
            cumulative: 15,
            sack: vec![SeqRange { start: 30, end: 40 }],
        };
        assert_eq!(r.on_ack(Instant(1_000_000), &ack), 25);
        assert_eq!(r.unacked(), 25);
        let (_, _, oldest) = r.sensor_states().next().unwrap();
        assert_eq!(oldest, 15);
        // Wrong epoch is ignored.
        let stale = EndToEndAck {
            boot_epoch: 0,
            cumulative: 50,
            ..ack
        };
        assert_eq!(r.on_ack(Instant(1), &stale), 0);
    }

    #[test]
    fn a_hole_below_a_sacked_batch_is_resent_at_once() {
        let mut r = Ring::new(1000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..3 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            r.take_next(Instant(u64::from(i) * 1000)).unwrap();
        }
        assert!(!r.has_unsent());
        // 10..20 was lost; 20..30 arrived and is SACKed.
        let ack = EndToEndAck {
            origin: 3,
            sensor: 0,
            boot_epoch: 1,
            cumulative: 10,
            sack: vec![SeqRange { start: 20, end: 30 }],
        };
        r.on_ack(Instant(5000), &ack);
        assert_eq!(r.fast_resends, 1);
        let again = r.take_next(Instant(6000)).unwrap();
        assert_eq!(again.first_seq, 10);
        // The same ack again does not trigger another resend of the fresh copy.
        r.on_ack(Instant(7000), &ack);
        assert!(!r.has_unsent());
    }

    #[test]
    fn congestion_window_limits_batches_in_the_network() {
        let mut r = Ring::new(10_000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..40 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            let _ = r.take_next(Instant(u64::from(i) * 1000));
        }
        assert_eq!(r.in_network(), INITIAL_CWND as usize);
        assert!(r.take_next(Instant(50_000)).is_none());
        // An ack of 4 batches opens the window (slow start: +1 per batch).
        let ack = EndToEndAck {
            origin: 3,
            sensor: 0,
            boot_epoch: 1,
            cumulative: 40,
            sack: vec![],
        };
        r.on_ack(Instant(1_000_000), &ack);
        assert_eq!(r.cwnd(), INITIAL_CWND + 4.0);
        // A hole halves it.
        let ack = EndToEndAck {
            origin: 3,
            sensor: 0,
            boot_epoch: 1,
            cumulative: 40,
            sack: vec![SeqRange { start: 50, end: 60 }],
        };
        r.on_ack(Instant(2_000_000), &ack);
        assert_eq!(r.cwnd(), (INITIAL_CWND + 5.0) / 2.0);
        // A timeout (later than one round trip) halves it again, down to the minimum.
        let t = r.next_deadline().unwrap();
        r.on_timeout(t + Duration::from_secs(10));
        assert_eq!(r.cwnd(), (INITIAL_CWND + 5.0) / 4.0);
        for i in 0..10 {
            r.resend_all();
            while r.take_next(Instant(0)).is_some() {}
            r.on_timeout(t + Duration::from_secs(100 * (i + 1)));
        }
        assert_eq!(r.cwnd(), MIN_CWND);
    }

    #[test]
    fn e2e_timeout_makes_batches_resend_with_backoff() {
        let mut r = Ring::new(1000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        r.submit(batch(0, 0, 10), &mut ev);
        r.take_next(Instant::ZERO).unwrap();
        assert!(!r.has_unsent());
        let d1 = r.next_deadline().unwrap();
        assert_eq!(d1, Instant::ZERO + Duration::from_secs(5));
        assert_eq!(r.on_timeout(d1), 1);
        r.take_next(d1).unwrap();
        let d2 = r.next_deadline().unwrap();
        assert_eq!(d2.saturating_duration_since(d1), Duration::from_secs(10));
    }

    /// The O(1) counters agree with a scan of the entries.
    fn assert_counters(r: &Ring, step: usize, seed: u64) {
        for (id, ring) in &r.sensors {
            let sent = ring
                .entries
                .iter()
                .filter(|e| matches!(e.state, State::Sent { .. }))
                .count();
            let ctx = format!("seed {seed} step {step} sensor {id}");
            assert_eq!(ring.sent, sent, "{ctx}");
            assert_eq!(ring.unsent, ring.entries.len() - sent, "{ctx}");
            assert!(
                ring.entries
                    .iter()
                    .take(ring.unsent_from)
                    .all(|e| e.state != State::Unsent),
                "{ctx}: an unsent entry before index {}",
                ring.unsent_from
            );
        }
    }

    #[test]
    fn state_counters_match_the_entries_through_random_operations() {
        for seed in 1..=20u64 {
            let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            let mut next = move |n: u64| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                rng % n
            };
            // Small cap so evictions of sent and unsent batches happen.
            let mut r = Ring::new(300, 30, Duration::from_millis(50));
            let mut ev = VecDeque::new();
            let mut seqs = [0u32; 2];
            let mut now = Instant(0);
            for step in 0..2000 {
                now = now + Duration::from_millis(next(20));
                let sensor = next(2) as u8;
                match next(8) {
                    0..=2 => {
                        let n = 1 + next(12) as usize;
                        r.submit(batch(sensor, seqs[sensor as usize], n), &mut ev);
                        seqs[sensor as usize] += n as u32;
                    }
                    3 | 4 => {
                        let _ = r.take_next(now);
                    }
                    5 => {
                        let cum = seqs[sensor as usize].saturating_sub(150 + next(300) as u32);
                        let mut ack = ack_upto(cum, vec![]);
                        ack.sensor = sensor;
                        if next(2) == 0 {
                            ack.sack.push(SeqRange {
                                start: cum + 10,
                                end: cum + 20,
                            });
                        }
                        r.on_ack(now, &ack);
                    }
                    6 => {
                        r.on_timeout(now);
                    }
                    _ => {
                        if next(10) == 0 {
                            r.resend_all();
                        } else {
                            let back = next(100) as u32;
                            r.unsend(sensor, seqs[sensor as usize].saturating_sub(back));
                        }
                    }
                }
                assert_counters(&r, step, seed);
            }
            assert!(r.evicted_samples > 0, "seed {seed}: no eviction exercised");
        }
    }

    fn ack_upto(cumulative: u32, sack: Vec<SeqRange>) -> EndToEndAck {
        EndToEndAck {
            origin: 3,
            sensor: 0,
            boot_epoch: 1,
            cumulative,
            sack,
        }
    }

    #[test]
    fn timeout_resends_only_the_oldest_expired_batch() {
        let mut r = Ring::new(1000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..3 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            r.take_next(Instant::ZERO).unwrap();
        }
        let d = r.next_deadline().unwrap();
        assert_eq!(r.on_timeout(d), 1);
        assert_eq!(r.take_next(d).unwrap().first_seq, 0);
        assert!(r.take_next(d).is_none(), "the younger two wait");
        // They go again only after one more backed-off timeout.
        let d2 = r.next_deadline().unwrap();
        assert!(d2 >= d + Duration::from_secs(10), "{d2:?}");
    }

    #[test]
    fn an_ack_for_new_data_restarts_the_timers_of_the_rest() {
        let mut r = Ring::new(1000, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        for i in 0..3 {
            r.submit(batch(0, i * 10, 10), &mut ev);
            r.take_next(Instant::ZERO).unwrap();
        }
        // At 4 s the first batch is acknowledged: the others are queued, not lost.
        let t = Instant::ZERO + Duration::from_secs(4);
        assert_eq!(r.on_ack(t, &ack_upto(10, vec![])), 10);
        let d = r.next_deadline().unwrap();
        assert!(d >= t + Duration::from_secs(5), "timer restarted: {d:?}");
        assert_eq!(r.on_timeout(Instant::ZERO + Duration::from_secs(6)), 0);
    }

    #[test]
    fn sent_batches_state_what_the_origin_still_holds_only_when_it_is_news() {
        let mut r = Ring::new(30, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        // Nothing given up: the gateway's gaps (none) will all be filled.
        r.submit(batch(0, 0, 10), &mut ev);
        assert_eq!(r.take_next(Instant::ZERO).unwrap().retained_span, None);
        r.submit(batch(0, 10, 10), &mut ev);
        assert_eq!(r.take_next(Instant::ZERO).unwrap().retained_span, None);
        r.on_ack(Instant(1_000), &ack_upto(10, vec![]));
        // The ring overflows: [10, 20) is evicted (a ghost until its timer), then
        // forgotten; batches now say the origin holds only from 30 on.
        r.submit(batch(0, 20, 10), &mut ev);
        r.submit(batch(0, 30, 10), &mut ev);
        r.submit(batch(0, 40, 10), &mut ev);
        r.on_timeout(Instant::ZERO + Duration::from_secs(60));
        let b = r
            .take_next(Instant::ZERO + Duration::from_secs(60))
            .unwrap();
        assert_eq!((b.first_seq, b.retained_span), (20, Some(0)), "{b:?}");
        // ... until the gateway's cumulative point passes the gap.
        r.on_ack(
            Instant::ZERO + Duration::from_secs(61),
            &ack_upto(30, vec![]),
        );
        let b = r
            .take_next(Instant::ZERO + Duration::from_secs(61))
            .unwrap();
        assert_eq!((b.first_seq, b.retained_span), (30, None), "{b:?}");
    }

    #[test]
    fn a_newer_acknowledged_batch_proves_an_evicted_one_lost() {
        let mut r = Ring::new(20, 10, Duration::from_secs(5));
        let mut ev = VecDeque::new();
        r.submit(batch(0, 0, 10), &mut ev);
        r.take_next(Instant(0)).unwrap();
        r.submit(batch(0, 10, 10), &mut ev);
        r.take_next(Instant(1)).unwrap();
        // A third batch evicts the first (sent: it becomes a ghost and holds oldest back).
        r.submit(batch(0, 20, 10), &mut ev);
        assert_eq!(r.sensor_states().next().unwrap().2, 0);
        // The gateway acknowledges [10, 20) but not [0, 10): the ghost will never come.
        r.on_ack(
            Instant(2),
            &ack_upto(0, vec![SeqRange { start: 10, end: 20 }]),
        );
        assert_eq!(r.ghosts_proven_lost, 1);
        assert_eq!(r.sensor_states().next().unwrap().2, 20);
    }
}
