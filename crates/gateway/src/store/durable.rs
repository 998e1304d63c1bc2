//! What the store has kept, reported back to the protocol loop, so that an end-to-end ack
//! covers only samples committed to SQLite (issue 11, "a full disk loses nothing"), and the
//! store's write health for `/metrics` and status.
//!
//! The writer tracks, per sample stream (origin, sensor, boot epoch), the end of what it has
//! written in the open transaction and the end of what is committed. Samples and losses of
//! a stream arrive in sequence order (the protocol machine delivers in order), so each
//! stream's committed end is a contiguous point: everything below it is stored or recorded
//! lost. An item that cannot be written (the disk is full, or the writer is holding back
//! while it waits to retry) is not written, and nothing after it in that stream is written
//! either until the machine delivers it again: the writer reports a *rewind* to its written
//! end, and the machine takes those sequence numbers again when the node resends them (it
//! still holds them, none was acknowledged). Reports are coalesced per stream (the highest
//! stored point, the lowest rewind), so the memory is bounded by the number of streams.

use std::collections::{HashMap, HashSet};
use std::sync::Mutex;

use borelink_proto::NodeId;
use tokio::sync::Notify;

/// A sample stream: (origin, sensor, boot epoch).
pub type StreamKey = (NodeId, u8, u32);

/// What the writer reports for one stream since the last [`Durable::take`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamProgress {
    /// Every sample and loss below this is committed.
    pub stored: Option<u32>,
    /// What was delivered from here on was not kept: deliver it again when resent.
    pub rewind_from: Option<u32>,
}

/// The writer's reports, taken by the protocol loop.
#[derive(Debug, Default)]
pub struct Durable {
    map: Mutex<HashMap<StreamKey, StreamProgress>>,
    notify: Notify,
}

impl Durable {
    fn update(&self, key: StreamKey, f: impl FnOnce(&mut StreamProgress)) {
        let mut m = self.map.lock().unwrap_or_else(|p| p.into_inner());
        f(m.entry(key).or_default());
        drop(m);
        self.notify.notify_one();
    }

    fn stored(&self, key: StreamKey, up_to: u32) {
        self.update(key, |p| {
            p.stored = Some(p.stored.map_or(up_to, |s| s.max(up_to)))
        });
    }

    fn rewind(&self, key: StreamKey, from: u32) {
        self.update(key, |p| {
            p.rewind_from = Some(p.rewind_from.map_or(from, |r| r.min(from)))
        });
    }

    /// Everything reported since the last call.
    pub fn take(&self) -> Vec<(StreamKey, StreamProgress)> {
        let mut m = self.map.lock().unwrap_or_else(|p| p.into_inner());
        m.drain().collect()
    }

    /// Resolves when something was reported (at once if reported since the last wait).
    pub async fn changed(&self) {
        self.notify.notified().await
    }
}

impl Track {
    fn at(start: u32) -> Track {
        Track {
            committed: start,
            written: start,
            rewind_pending: false,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Track {
    committed: u32,
    written: u32,
    /// A rewind to `written` was asked for and nothing of the stream has arrived at or
    /// below `written` since: items above it are the machine's earlier delivery, already
    /// covered by that rewind (asking again would undo the re-delivery).
    rewind_pending: bool,
}

/// The writer's per-stream bookkeeping (see the module doc).
#[derive(Debug, Default)]
pub(super) struct Tracker {
    streams: HashMap<StreamKey, Track>,
    touched: HashSet<StreamKey>,
}

impl Tracker {
    /// Whether an item of `key` starting at `start` may be written: unless an item before it
    /// was left out (a rewind is pending), when only the re-delivery (at or below the
    /// written end) is. The machine delivers a stream's items contiguously.
    pub(super) fn admits(&self, key: StreamKey, start: u32) -> bool {
        !matches!(self.streams.get(&key), Some(t) if t.rewind_pending && start > t.written)
    }

    /// The item `[start, end)` of `key` is written in the open transaction (or accounted:
    /// refused by content, it would never be written).
    pub(super) fn written(&mut self, key: StreamKey, start: u32, end: u32) {
        let t = self.streams.entry(key).or_insert(Track::at(start));
        t.written = t.written.max(end);
        t.rewind_pending = false;
        self.touched.insert(key);
    }

    /// The item of `key` starting at `start` was not written: ask for it again (once for
    /// the machine's earlier delivery, see [`Track::rewind_pending`]).
    pub(super) fn skipped(&mut self, key: StreamKey, start: u32, durable: &Durable) {
        let t = self.streams.entry(key).or_insert(Track::at(start));
        if start <= t.written || !t.rewind_pending {
            t.rewind_pending = true;
            durable.rewind(key, t.written);
        }
    }

    /// The open transaction committed: what it wrote is stored.
    pub(super) fn committed(&mut self, durable: &Durable) -> bool {
        let any = !self.touched.is_empty();
        for key in self.touched.drain() {
            if let Some(t) = self.streams.get_mut(&key) {
                t.committed = t.written;
                durable.stored(key, t.committed);
            }
        }
        any
    }

    /// The open transaction is gone: what it wrote is not stored, ask for it again.
    pub(super) fn rolled_back(&mut self, durable: &Durable) {
        for key in self.touched.drain() {
            if let Some(t) = self.streams.get_mut(&key) {
                t.written = t.committed;
                t.rewind_pending = true;
                durable.rewind(key, t.committed);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_points_follow_commits_and_a_hole_asks_for_a_rewind() {
        let d = Durable::default();
        let mut t = Tracker::default();
        let k = (3, 0, 1);
        assert!(t.admits(k, 0));
        t.written(k, 0, 20);
        assert!(t.admits(k, 20));
        assert!(t.committed(&d));
        assert_eq!(
            d.take(),
            vec![(
                k,
                StreamProgress {
                    stored: Some(20),
                    rewind_from: None
                }
            )]
        );
        // 20..40 written, then the commit fails: rewind to 20, nothing stored.
        t.written(k, 20, 40);
        t.rolled_back(&d);
        assert_eq!(
            d.take(),
            vec![(
                k,
                StreamProgress {
                    stored: None,
                    rewind_from: Some(20)
                }
            )]
        );
        // Items after the hole are the machine's earlier delivery: the rewind already asked
        // covers them, none is asked again (that would undo the re-delivery).
        assert!(!t.admits(k, 40));
        t.skipped(k, 40, &d);
        t.skipped(k, 60, &d);
        assert!(d.take().is_empty());
        // An item at the written end that cannot be written (holding back) asks again.
        t.skipped(k, 20, &d);
        assert_eq!(d.take()[0].1.rewind_from, Some(20));
        // The resend from 20 is admitted and, committed, moves the point.
        assert!(t.admits(k, 20));
        t.written(k, 20, 60);
        t.committed(&d);
        assert_eq!(d.take()[0].1.stored, Some(60));
        assert!(d.take().is_empty());
        assert!(!t.committed(&d), "nothing touched");
    }
}
