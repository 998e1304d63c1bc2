//! The accounting checker, in the style of a Jepsen set: every sample the sensors generated
//! (origin, boot epoch, sensor, seq) must end as exactly one of delivered, lost with a
//! reason, or still in flight at its origin. Duplicates, phantoms (delivered but never
//! generated), corrupted payloads and unaccounted samples fail the run.
//!
//! Bookkeeping is per stream in [`RangeSet`]s, so a day of 50 nodes at 20 Hz is a few
//! ranges per stream, not 86 million entries.

use crate::ranges::RangeSet;
use borelink_net::{LossReason, LostSamples};
use borelink_proto::NodeId;
use serde::Serialize;
use std::collections::BTreeMap;

/// One sample stream: one sensor of one origin during one boot epoch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct StreamKey {
    pub origin: NodeId,
    pub epoch: u32,
    pub sensor: u8,
}

#[derive(Debug, Default)]
struct Stream {
    /// Samples `[0, generated)` were submitted to the origin's machine.
    generated: u64,
    delivered: RangeSet,
    /// Losses the origin reported (its ring evicted them), by reason.
    origin_lost: BTreeMap<&'static str, RangeSet>,
    /// Losses the gateway declared, by reason.
    gateway_lost: BTreeMap<&'static str, RangeSet>,
    /// The origin crashed during this epoch (its RAM is gone).
    crashed: bool,
}

/// The checker's running state.
#[derive(Debug, Default)]
pub struct Checker {
    streams: BTreeMap<StreamKey, Stream>,
    duplicates: u64,
    phantoms: u64,
    corrupted_payload: u64,
    phantom_loss_reports: u64,
    non_contiguous_generation: u64,
}

/// The verdict.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Accounting {
    pub samples_generated: u64,
    pub samples_delivered: u64,
    /// Reason → count. Every reason that occurred, nothing else.
    pub samples_lost: BTreeMap<String, u64>,
    pub samples_in_flight: u64,
    /// Of `samples_in_flight`: held out of order at the gateway (received, acknowledged,
    /// waiting for an earlier gap to fill).
    pub samples_held_at_gateway: u64,
    pub samples_unaccounted: u64,
    pub duplicates_delivered: u64,
    /// Delivered samples that were never generated.
    pub phantoms_delivered: u64,
    /// Delivered samples whose values differ from what the sensor produced.
    pub corrupted_payload_delivered: u64,
    /// Samples reported lost (by origin or gateway) that were delivered anyway.
    pub loss_reports_contradicted: u64,
    /// Samples of crashed epochs that the gateway itself declared lost (`OriginRestarted`
    /// or otherwise): the cross-check of `samples_lost.origin_restarted`.
    pub crash_losses_reported_by_gateway: u64,
    /// Loss reports naming samples never generated.
    pub phantom_loss_reports: u64,
    pub passed: bool,
    pub failures: Vec<String>,
}

impl Checker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Samples `[first_seq, first_seq + count)` were submitted at their origin.
    pub fn generated(&mut self, key: StreamKey, first_seq: u32, count: u32) {
        let s = self.streams.entry(key).or_default();
        if u64::from(first_seq) != s.generated {
            self.non_contiguous_generation += 1;
        }
        s.generated = s.generated.max(u64::from(first_seq) + u64::from(count));
    }

    /// The gateway delivered `[first_seq, first_seq + count)`.
    pub fn delivered(&mut self, key: StreamKey, first_seq: u32, count: u32) {
        let start = u64::from(first_seq);
        let end = start + u64::from(count);
        let Some(s) = self.streams.get_mut(&key) else {
            self.phantoms += u64::from(count);
            return;
        };
        let end_ok = end.min(s.generated).max(start);
        self.phantoms += end - end_ok;
        self.duplicates += s.delivered.insert(start, end_ok);
    }

    /// Delivered samples whose values were wrong (checked by the caller).
    pub fn corrupted_payload(&mut self, n: u64) {
        self.corrupted_payload += n;
    }

    /// A machine's loss report; `by_origin` = the origin's machine reported it, else the
    /// gateway.
    pub fn lost_samples(&mut self, l: &LostSamples, by_origin: bool) {
        let key = StreamKey {
            origin: l.origin,
            epoch: l.boot_epoch,
            sensor: l.sensor,
        };
        self.lost(key, l.first_seq, l.count, l.reason, by_origin);
    }

    /// A loss report of `count` samples from `first_seq` of stream `key`.
    pub fn lost(
        &mut self,
        key: StreamKey,
        first_seq: u32,
        count: u32,
        reason: LossReason,
        by_origin: bool,
    ) {
        let start = u64::from(first_seq);
        let end = start + u64::from(count);
        let Some(s) = self.streams.get_mut(&key) else {
            self.phantom_loss_reports += u64::from(count);
            return;
        };
        let end_ok = end.min(s.generated).max(start);
        self.phantom_loss_reports += end - end_ok;
        let map = if by_origin {
            &mut s.origin_lost
        } else {
            &mut s.gateway_lost
        };
        map.entry(reason.as_str())
            .or_default()
            .insert(start, end_ok);
    }

    /// The origin crashed: every stream of its current epoch loses what it held in RAM.
    pub fn origin_crashed(&mut self, origin: NodeId, epoch: u32) {
        for (k, s) in self.streams.range_mut(
            StreamKey {
                origin,
                epoch,
                sensor: 0,
            }..=StreamKey {
                origin,
                epoch,
                sensor: u8::MAX,
            },
        ) {
            debug_assert_eq!(k.epoch, epoch);
            s.crashed = true;
        }
    }

    /// Ranges stored in total (memory use).
    pub fn range_count(&self) -> usize {
        self.streams
            .values()
            .map(|s| {
                s.delivered.range_count()
                    + s.origin_lost
                        .values()
                        .map(RangeSet::range_count)
                        .sum::<usize>()
                    + s.gateway_lost
                        .values()
                        .map(RangeSet::range_count)
                        .sum::<usize>()
            })
            .sum()
    }

    /// Classify every sample. `held(origin)` = the samples the live origin's machine still
    /// holds for resend (`Node::unacked_samples`), `None` when the origin is down.
    pub fn finish(&self, held: impl Fn(NodeId) -> Option<u64>) -> Accounting {
        self.finish_with(held, &BTreeMap::new())
    }

    /// [`Checker::finish`], with the samples the gateway holds out of order per stream
    /// (`StreamInfo::held`: received and acknowledged, waiting for an earlier gap to fill):
    /// they are in flight at the gateway (the origin may have released them), not lost.
    pub fn finish_with(
        &self,
        held: impl Fn(NodeId) -> Option<u64>,
        gateway_held: &BTreeMap<StreamKey, RangeSet>,
    ) -> Accounting {
        let mut a = Accounting::default();
        // Remaining (unclassified) samples of live streams, per origin, to compare with
        // what the origin holds.
        let mut live_remaining: BTreeMap<NodeId, u64> = BTreeMap::new();
        for (k, s) in &self.streams {
            a.samples_generated += s.generated;
            a.samples_delivered += s.delivered.len();
            let mut covered = s.delivered.clone();
            for sources in [&s.origin_lost, &s.gateway_lost] {
                for (reason, set) in sources {
                    let contradicted = set.intersect_len(&s.delivered);
                    a.loss_reports_contradicted += contradicted;
                    let new = set.len() - set.intersect_len(&covered);
                    if new > 0 {
                        *a.samples_lost.entry((*reason).to_string()).or_default() += new;
                    }
                    covered = covered.union(set);
                }
            }
            if s.crashed {
                for set in s.gateway_lost.values() {
                    a.crash_losses_reported_by_gateway +=
                        set.len() - set.intersect_len(&s.delivered);
                }
            }
            if let Some(set) = gateway_held.get(k) {
                let new = set
                    .len_below(s.generated)
                    .saturating_sub(set.intersect_len(&covered));
                a.samples_held_at_gateway += new;
                a.samples_in_flight += new;
                covered = covered.union(set);
            }
            let remaining = s.generated - covered.len_below(s.generated);
            if remaining == 0 {
                continue;
            }
            if s.crashed {
                *a.samples_lost
                    .entry(LossReason::OriginRestarted.as_str().to_string())
                    .or_default() += remaining;
            } else {
                *live_remaining.entry(k.origin).or_default() += remaining;
            }
        }
        for (origin, remaining) in live_remaining {
            let in_ring = held(origin).unwrap_or(0);
            let in_flight = remaining.min(in_ring);
            a.samples_in_flight += in_flight;
            a.samples_unaccounted += remaining - in_flight;
            if remaining > in_flight {
                a.failures.push(format!(
                    "origin {origin}: {} samples neither delivered, reported lost nor held for resend",
                    remaining - in_flight
                ));
            }
        }
        a.duplicates_delivered = self.duplicates;
        a.phantoms_delivered = self.phantoms;
        a.corrupted_payload_delivered = self.corrupted_payload;
        a.phantom_loss_reports = self.phantom_loss_reports;
        if self.duplicates > 0 {
            a.failures.push(format!(
                "{} samples delivered more than once",
                self.duplicates
            ));
        }
        if self.phantoms > 0 {
            a.failures.push(format!(
                "{} samples delivered that were never generated",
                self.phantoms
            ));
        }
        if self.corrupted_payload > 0 {
            a.failures.push(format!(
                "{} delivered samples had corrupted values",
                self.corrupted_payload
            ));
        }
        if self.non_contiguous_generation > 0 {
            a.failures
                .push("simulator bug: non-contiguous sample generation".to_string());
        }
        a.passed = a.failures.is_empty();
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(origin: NodeId, epoch: u32) -> StreamKey {
        StreamKey {
            origin,
            epoch,
            sensor: 0,
        }
    }

    #[test]
    fn clean_run_passes() {
        let mut c = Checker::new();
        for b in 0..10 {
            c.generated(key(1, 1), b * 10, 10);
        }
        c.delivered(key(1, 1), 0, 50);
        c.lost(key(1, 1), 50, 20, LossReason::RingOverflow, true);
        let a = c.finish(|_| Some(30));
        assert!(a.passed, "{:?}", a.failures);
        assert_eq!(a.samples_generated, 100);
        assert_eq!(a.samples_delivered, 50);
        assert_eq!(a.samples_lost["ring_overflow"], 20);
        assert_eq!(a.samples_in_flight, 30);
        assert_eq!(a.samples_unaccounted, 0);
    }

    #[test]
    fn a_fake_duplicate_fails() {
        let mut c = Checker::new();
        c.generated(key(1, 1), 0, 10);
        c.delivered(key(1, 1), 0, 10);
        c.delivered(key(1, 1), 5, 1);
        let a = c.finish(|_| Some(0));
        assert!(!a.passed);
        assert_eq!(a.duplicates_delivered, 1);
    }

    #[test]
    fn a_fake_unaccounted_sample_fails() {
        let mut c = Checker::new();
        c.generated(key(2, 1), 0, 10);
        c.delivered(key(2, 1), 0, 9);
        // The origin says it holds nothing: seq 9 vanished.
        let a = c.finish(|_| Some(0));
        assert!(!a.passed);
        assert_eq!(a.samples_unaccounted, 1);
        assert!(a.failures[0].contains("origin 2"), "{:?}", a.failures);
    }

    #[test]
    fn samples_held_out_of_order_at_the_gateway_are_in_flight() {
        let mut c = Checker::new();
        c.generated(key(3, 1), 0, 40);
        c.delivered(key(3, 1), 0, 10);
        // 10..20 is a gap the origin still holds; the gateway acknowledged and holds
        // 20..30 out of order (the origin released them); 30..40 are gone.
        let mut held = BTreeMap::new();
        let mut r = RangeSet::new();
        r.insert(20, 30);
        held.insert(key(3, 1), r);
        let a = c.finish_with(|_| Some(10), &held);
        assert_eq!(a.samples_held_at_gateway, 10);
        assert_eq!(a.samples_in_flight, 20);
        assert_eq!(a.samples_unaccounted, 10, "{a:?}");
        assert!(!a.passed);
        // Without the gateway's view the held samples would be unaccounted.
        assert_eq!(c.finish(|_| Some(10)).samples_unaccounted, 20);
    }

    #[test]
    fn phantoms_and_corruption_fail() {
        let mut c = Checker::new();
        c.generated(key(1, 1), 0, 10);
        c.delivered(key(1, 1), 5, 10);
        c.delivered(key(9, 1), 0, 3);
        let a = c.finish(|_| Some(10));
        assert_eq!(a.phantoms_delivered, 8);
        assert!(!a.passed);
        let mut c = Checker::new();
        c.generated(key(1, 1), 0, 10);
        c.delivered(key(1, 1), 0, 10);
        c.corrupted_payload(1);
        assert!(!c.finish(|_| Some(0)).passed);
    }

    #[test]
    fn crashed_epochs_are_origin_restarted_losses() {
        let mut c = Checker::new();
        c.generated(key(3, 1), 0, 100);
        c.delivered(key(3, 1), 0, 60);
        c.lost(key(3, 1), 60, 10, LossReason::RingOverflow, true);
        c.origin_crashed(3, 1);
        c.lost(key(3, 1), 70, 30, LossReason::OriginRestarted, false);
        c.generated(key(3, 2), 0, 20);
        c.delivered(key(3, 2), 0, 20);
        let a = c.finish(|_| Some(0));
        assert!(a.passed, "{:?}", a.failures);
        assert_eq!(a.samples_lost["ring_overflow"], 10);
        assert_eq!(a.samples_lost["origin_restarted"], 30);
        assert_eq!(a.crash_losses_reported_by_gateway, 30);
        // Each sample exactly once.
        let lost: u64 = a.samples_lost.values().sum();
        assert_eq!(
            a.samples_delivered + lost + a.samples_in_flight,
            a.samples_generated
        );
    }

    #[test]
    fn contradicted_reports_count_once_as_delivered() {
        let mut c = Checker::new();
        c.generated(key(1, 1), 0, 10);
        c.lost(key(1, 1), 0, 10, LossReason::RingOverflow, true);
        c.delivered(key(1, 1), 0, 4);
        let a = c.finish(|_| Some(0));
        assert!(a.passed);
        assert_eq!(a.samples_delivered, 4);
        assert_eq!(a.samples_lost["ring_overflow"], 6);
        assert_eq!(a.loss_reports_contradicted, 4);
    }
}
