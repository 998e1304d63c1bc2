//! One origin sensor stream at the gateway, for one boot epoch: deduplication by sequence
//! number, a bounded reorder buffer, in-order delivery, gap accounting and the state
//! behind its `EndToEndAck` (cumulative point + SACK ranges), and the stream contexts its
//! batches are resolved under (one per generation, `docs/protocol.md`, "Stream context").
//!
//! Sequence numbers are compared as plain `u32` inside an epoch (2³² samples at 1 kHz
//! is 49 days; a stream that would wrap must start a new boot epoch).

use crate::{Instant, LossReason};
use borelink_proto::{
    EndToEndAck, NodeId, SampleBatch, SeqRange, StreamContext, CONTEXT_GEN_MOD, MAX_SACK_RANGES,
};
use std::collections::BTreeMap;

/// What the stream hands to the gateway.
#[derive(Clone, Debug, PartialEq)]
pub enum StreamOut {
    Delivered(SampleBatch),
    Lost {
        first_seq: u32,
        count: u32,
        reason: LossReason,
    },
}

/// Read-only view of a stream (introspection).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamInfo {
    pub origin: NodeId,
    pub sensor: u8,
    pub boot_epoch: u32,
    /// Every sequence number below this is delivered or declared lost.
    pub next_expected: u32,
    pub delivered: u64,
    pub lost: u64,
    pub duplicates: u64,
    /// Samples held out of order, waiting for a gap to fill.
    pub buffered: usize,
    /// Open gaps: missing ranges between `next_expected` and the newest sample seen.
    pub gaps: Vec<SeqRange>,
    /// The samples held out of order (received, acknowledged to the origin, not yet
    /// delivered because an earlier gap is open), as ascending disjoint ranges: in flight at
    /// the gateway, not lost.
    pub held: Vec<SeqRange>,
}

#[derive(Clone, Debug)]
pub struct Stream {
    pub origin: NodeId,
    pub sensor: u8,
    pub boot_epoch: u32,
    cum: u32,
    buffered: BTreeMap<u32, SampleBatch>,
    buffered_samples: usize,
    pub delivered: u64,
    pub lost: u64,
    pub duplicates: u64,
    /// New information since the last ack (progress or duplicates).
    pub dirty: bool,
    /// The origin resent something already received: it missed our ack.
    pub dup_since_ack: bool,
    pub progress_since_ack: u64,
    pub last_ack_at: Option<Instant>,
    /// Every sample (and loss) below this is kept by the daemon's store
    /// (`Gateway::stored`); only used with `GatewayConfig::ack_stored_only`.
    stored: u32,
    /// The newest context heard of each generation (modulo `CONTEXT_GEN_MOD`).
    contexts: [Option<StreamContext>; CONTEXT_GEN_MOD as usize],
}

/// Identity of a stream (for events).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamMeta {
    pub origin: NodeId,
    pub sensor: u8,
    pub boot_epoch: u32,
}

fn batch_end(b: &SampleBatch) -> u32 {
    let n = u32::try_from(b.samples.0.len()).unwrap_or(u32::MAX);
    b.first_seq.saturating_add(n)
}

/// The timestamp of sample `k` of a batch stamped `timestamp_ms` at `rate_hz` (the batch's
/// time when the rate is 0); saturates at `u64::MAX`. The one rule for re-stamping a batch
/// whose front was cut off (here, in the resend ring and when a node splits a batch).
pub(crate) fn advance_timestamp(timestamp_ms: u64, k: u32, rate_hz: u16) -> u64 {
    if rate_hz == 0 {
        return timestamp_ms;
    }
    timestamp_ms.saturating_add(u64::from(k) * 1000 / u64::from(rate_hz))
}

/// The part `[from, to)` of `b` (clamped to the batch).
fn slice(b: &SampleBatch, from: u32, to: u32) -> SampleBatch {
    let lo = from.saturating_sub(b.first_seq) as usize;
    let hi = (to.saturating_sub(b.first_seq) as usize).min(b.samples.0.len());
    let mut out = b.clone();
    out.samples.0 = b.samples.0[lo.min(hi)..hi].to_vec();
    let lo_u32 = u32::try_from(lo).unwrap_or(u32::MAX);
    out.first_seq = b.first_seq.saturating_add(lo_u32);
    // Wire values: saturate, never wrap (a timestamp near u64::MAX stays there).
    out.timestamp_ms = advance_timestamp(b.timestamp_ms, lo_u32, b.rate_hz);
    out
}

impl Stream {
    pub fn new(origin: NodeId, sensor: u8, boot_epoch: u32) -> Self {
        Stream {
            origin,
            sensor,
            boot_epoch,
            cum: 0,
            buffered: BTreeMap::new(),
            buffered_samples: 0,
            delivered: 0,
            lost: 0,
            duplicates: 0,
            dirty: false,
            dup_since_ack: false,
            progress_since_ack: 0,
            last_ack_at: None,
            stored: 0,
            contexts: [None; CONTEXT_GEN_MOD as usize],
        }
    }

    /// The context held for generation `gen` (modulo `CONTEXT_GEN_MOD`).
    pub fn context(&self, gen: u8) -> Option<StreamContext> {
        self.contexts[usize::from(gen % CONTEXT_GEN_MOD)]
    }

    /// A resolved batch carried `ctx` of generation `gen`: hold it, unless the slot holds a
    /// newer one (anchors only move forward in a stream: a resend of an old batch carries
    /// an old context, which must not replace the one newer batches rely on).
    pub fn learn_context(&mut self, gen: u8, ctx: StreamContext) {
        let slot = &mut self.contexts[usize::from(gen % CONTEXT_GEN_MOD)];
        if slot.is_none_or(|held| ctx.anchor_seq >= held.anchor_seq) {
            *slot = Some(ctx);
        }
    }

    pub fn clone_meta(&self) -> StreamMeta {
        StreamMeta {
            origin: self.origin,
            sensor: self.sensor,
            boot_epoch: self.boot_epoch,
        }
    }

    pub fn next_expected(&self) -> u32 {
        self.cum
    }

    #[cfg(test)]
    pub fn buffered_samples(&self) -> usize {
        self.buffered_samples
    }

    /// A received batch of this stream; `cap` bounds the reorder buffer in samples.
    pub fn on_batch(&mut self, b: &SampleBatch, cap: usize, out: &mut Vec<StreamOut>) {
        let n = b.samples.0.len() as u64;
        let start = b.first_seq.max(self.cum);
        let end = batch_end(b);
        let mut fresh = 0u64;
        if start < end {
            // Subtract the ranges already buffered.
            let mut pieces = Vec::new();
            let mut cursor = start;
            for (k, v) in self.buffered.range(..end) {
                let (ks, ke) = (*k, batch_end(v));
                if ke <= cursor {
                    continue;
                }
                if ks > cursor {
                    pieces.push((cursor, ks.min(end)));
                }
                cursor = cursor.max(ke);
                if cursor >= end {
                    break;
                }
            }
            if cursor < end {
                pieces.push((cursor, end));
            }
            for (s, e) in pieces {
                let part = slice(b, s, e);
                fresh += part.samples.0.len() as u64;
                self.buffered_samples += part.samples.0.len();
                self.buffered.insert(s, part);
            }
        }
        let dup = n - fresh;
        if dup > 0 {
            self.duplicates += dup;
            self.dup_since_ack = true;
        }
        self.dirty = true;
        self.progress_since_ack += fresh;
        self.flush(out);
        while self.buffered_samples > cap {
            let Some(first) = self.buffered.keys().next().copied() else {
                break;
            };
            self.lose_until(first, LossReason::ReorderOverflow, out);
            self.flush(out);
            if first == self.cum && self.buffered.is_empty() {
                break;
            }
        }
    }

    fn lose_until(&mut self, to: u32, reason: LossReason, out: &mut Vec<StreamOut>) {
        if to > self.cum {
            let count = to - self.cum;
            out.push(StreamOut::Lost {
                first_seq: self.cum,
                count,
                reason,
            });
            self.lost += u64::from(count);
            self.cum = to;
            self.dirty = true;
        }
    }

    fn flush(&mut self, out: &mut Vec<StreamOut>) {
        while let Some(entry) = self.buffered.first_entry() {
            if *entry.key() != self.cum {
                break;
            }
            let b = entry.remove();
            self.buffered_samples -= b.samples.0.len();
            self.cum = batch_end(&b);
            self.delivered += b.samples.0.len() as u64;
            out.push(StreamOut::Delivered(b));
        }
    }

    /// The origin no longer holds anything below `oldest_retained`: what is still missing
    /// there is lost (`reason`); what is buffered there is delivered.
    pub fn declare_gone(
        &mut self,
        oldest_retained: u32,
        reason: LossReason,
        out: &mut Vec<StreamOut>,
    ) {
        while let Some(first) = self.buffered.keys().next().copied() {
            if first >= oldest_retained {
                break;
            }
            self.lose_until(first, reason, out);
            self.flush(out);
        }
        self.lose_until(oldest_retained, reason, out);
        self.flush(out);
    }

    /// The epoch ended (the origin restarted): deliver what is buffered, declare the holes
    /// and everything up to `next_seq_hint` (the origin's last reported next sequence) lost.
    pub fn close(&mut self, next_seq_hint: u32, out: &mut Vec<StreamOut>) {
        let last = self
            .buffered
            .values()
            .next_back()
            .map_or(self.cum, batch_end)
            .max(next_seq_hint);
        self.declare_gone(last, LossReason::OriginRestarted, out);
    }

    /// The acknowledgement describing this stream now.
    pub fn ack(&self) -> EndToEndAck {
        let mut sack: Vec<SeqRange> = Vec::new();
        for (k, v) in &self.buffered {
            let e = batch_end(v);
            match sack.last_mut() {
                Some(last) if last.end == *k => last.end = e,
                _ => {
                    if sack.len() == MAX_SACK_RANGES {
                        break;
                    }
                    sack.push(SeqRange { start: *k, end: e });
                }
            }
        }
        EndToEndAck {
            origin: self.origin,
            sensor: self.sensor,
            boot_epoch: self.boot_epoch,
            cumulative: self.cum,
            sack,
        }
    }

    /// The acknowledgement to send: [`Stream::ack`], or with `stored_only` only what the
    /// daemon's store has kept: the stored point as the cumulative one and no SACK ranges
    /// (buffered samples are in memory only, and a SACK lets the origin drop them).
    pub fn ack_for(&self, stored_only: bool) -> EndToEndAck {
        let mut a = self.ack();
        if stored_only {
            a.cumulative = self.cum.min(self.stored);
            a.sack.clear();
        }
        a
    }

    /// The store kept everything below `up_to` (at most what was delivered); whether the
    /// stored point moved (an ack is then due).
    pub fn mark_stored(&mut self, up_to: u32) -> bool {
        let to = up_to.min(self.cum);
        if to <= self.stored {
            return false;
        }
        self.progress_since_ack += u64::from(to - self.stored);
        self.stored = to;
        self.dirty = true;
        true
    }

    /// The store could not keep what was delivered from `from` on: take those sequence
    /// numbers again when the origin resends them (never below the stored point).
    pub fn rewind(&mut self, from: u32) {
        let to = from.max(self.stored);
        if to < self.cum {
            self.cum = to;
            self.dirty = true;
        }
    }

    pub fn mark_acked(&mut self) {
        self.dirty = false;
        self.dup_since_ack = false;
        self.progress_since_ack = 0;
    }

    pub fn info(&self) -> StreamInfo {
        let mut gaps = Vec::new();
        let mut held: Vec<SeqRange> = Vec::new();
        let mut cursor = self.cum;
        for (k, v) in &self.buffered {
            if *k > cursor {
                gaps.push(SeqRange {
                    start: cursor,
                    end: *k,
                });
            }
            let (start, end) = ((*k).max(cursor), batch_end(v));
            if end > start {
                match held.last_mut() {
                    Some(last) if last.end >= start => last.end = last.end.max(end),
                    _ => held.push(SeqRange { start, end }),
                }
            }
            cursor = cursor.max(end);
        }
        StreamInfo {
            origin: self.origin,
            sensor: self.sensor,
            boot_epoch: self.boot_epoch,
            next_expected: self.cum,
            delivered: self.delivered,
            lost: self.lost,
            duplicates: self.duplicates,
            buffered: self.buffered_samples,
            gaps,
            held,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_stored_only_the_ack_covers_only_what_the_store_kept_and_a_rewind_takes_it_again() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        s.on_batch(&batch(0, 10), 1000, &mut out);
        s.on_batch(&batch(20, 10), 1000, &mut out);
        assert_eq!(delivered(&out).len(), 10);
        // Without the gate: delivered = acked, the buffered range is SACKed.
        let a = s.ack_for(false);
        assert_eq!((a.cumulative, a.sack.len()), (10, 1));
        // With it: nothing is stored yet, nothing acked, no SACK.
        let a = s.ack_for(true);
        assert_eq!((a.cumulative, a.sack.len()), (0, 0));
        assert!(s.mark_stored(6));
        assert_eq!(s.ack_for(true).cumulative, 6);
        assert!(!s.mark_stored(5), "never backwards");
        assert!(s.mark_stored(99), "capped at what was delivered");
        assert_eq!(s.ack_for(true).cumulative, 10);
        // The store lost [10, 20) after all? It cannot: 10 is stored. Rewind to 4 stays at 10.
        s.rewind(4);
        assert_eq!(s.next_expected(), 10);
        // Deliver 10..20 (fills the gap, delivers 20..30 too), store only to 15, rewind there.
        out.clear();
        s.on_batch(&batch(10, 10), 1000, &mut out);
        assert_eq!(s.next_expected(), 30);
        assert!(s.mark_stored(15));
        s.rewind(15);
        assert_eq!(s.next_expected(), 15);
        // The resend of 15..30 is delivered again (not a duplicate of the machine's).
        out.clear();
        s.on_batch(&batch(10, 20), 1000, &mut out);
        let again = delivered(&out);
        assert_eq!(again, (15..30).collect::<Vec<i32>>());
        assert_eq!(s.ack_for(true).cumulative, 15);
    }
    use borelink_proto::{QuantSample, SampleKind, Samples};

    fn batch(first_seq: u32, n: usize) -> SampleBatch {
        SampleBatch {
            origin: 4,
            sensor: 0,
            boot_epoch: 1,
            first_seq,
            timestamp_ms: u64::from(first_seq) * 10,
            rate_hz: 100,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(
                (0..n)
                    .map(|i| QuantSample {
                        temp: (first_seq as usize + i) as i32,
                        ..Default::default()
                    })
                    .collect(),
            ),
        }
    }

    fn delivered(out: &[StreamOut]) -> Vec<i32> {
        out.iter()
            .filter_map(|o| match o {
                StreamOut::Delivered(b) => {
                    Some(b.samples.0.iter().map(|s| s.temp).collect::<Vec<_>>())
                }
                _ => None,
            })
            .flatten()
            .collect()
    }

    #[test]
    fn reorders_dedupes_and_delivers_in_order() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        s.on_batch(&batch(10, 10), 1000, &mut out);
        assert!(out.is_empty());
        assert_eq!(s.ack().sack, vec![SeqRange { start: 10, end: 20 }]);
        s.on_batch(&batch(5, 10), 1000, &mut out); // overlaps 10..15
        s.on_batch(&batch(0, 5), 1000, &mut out);
        s.on_batch(&batch(0, 20), 1000, &mut out); // all duplicate
        assert_eq!(delivered(&out), (0..20).collect::<Vec<_>>());
        assert_eq!(s.delivered, 20);
        assert_eq!(s.duplicates, 5 + 20);
        assert_eq!(s.ack().cumulative, 20);
        assert!(s.ack().sack.is_empty());
    }

    #[test]
    fn info_lists_the_held_ranges_and_the_gaps() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        s.on_batch(&batch(10, 10), 1000, &mut out);
        s.on_batch(&batch(20, 5), 1000, &mut out);
        s.on_batch(&batch(40, 10), 1000, &mut out);
        let i = s.info();
        let r = |start, end| SeqRange { start, end };
        assert_eq!(i.held, vec![r(10, 25), r(40, 50)]);
        assert_eq!(i.gaps, vec![r(0, 10), r(25, 40)]);
        assert_eq!(i.buffered, 25);
        s.on_batch(&batch(0, 12), 1000, &mut out); // delivers 0..25, overlaps the held 10..12
        let i = s.info();
        assert_eq!(i.held, vec![r(40, 50)]);
        assert_eq!(i.gaps, vec![r(25, 40)]);
    }

    #[test]
    fn reorder_overflow_declares_gap_lost() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        s.on_batch(&batch(10, 10), 15, &mut out);
        s.on_batch(&batch(30, 10), 15, &mut out);
        assert_eq!(
            out[0],
            StreamOut::Lost {
                first_seq: 0,
                count: 10,
                reason: LossReason::ReorderOverflow
            }
        );
        assert_eq!(s.next_expected(), 20);
        assert_eq!(s.info().gaps, vec![SeqRange { start: 20, end: 30 }]);
        assert_eq!(s.buffered_samples(), 10);
    }

    #[test]
    fn origin_declared_gone_and_restart_close_account_everything() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        s.on_batch(&batch(20, 10), 1000, &mut out);
        s.declare_gone(25, LossReason::RingOverflow, &mut out);
        assert_eq!(
            out[0],
            StreamOut::Lost {
                first_seq: 0,
                count: 20,
                reason: LossReason::RingOverflow
            }
        );
        assert_eq!(s.next_expected(), 30);
        s.on_batch(&batch(40, 5), 1000, &mut out);
        out.clear();
        s.close(60, &mut out);
        let lost: u32 = out
            .iter()
            .map(|o| match o {
                StreamOut::Lost {
                    count,
                    reason: LossReason::OriginRestarted,
                    ..
                } => *count,
                _ => 0,
            })
            .sum();
        assert_eq!(lost, 10 + 15);
        assert_eq!(s.delivered, 15);
        assert_eq!(s.lost, 20 + 25);
    }

    #[test]
    fn sack_ranges_are_bounded() {
        let mut s = Stream::new(4, 0, 1);
        let mut out = Vec::new();
        for i in 0..20 {
            s.on_batch(&batch(10 + i * 10, 5), 10_000, &mut out);
        }
        assert_eq!(s.ack().sack.len(), MAX_SACK_RANGES);
    }
}
