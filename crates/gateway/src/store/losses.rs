//! Loss figures read from the `losses` table (per node `gaps`/`samples_lost`, per reason
//! totals for `/metrics`), counting every lost sequence number once per stream. The writer
//! never records a sequence number twice, but a database written by an older gateway may hold
//! overlapping records (a restarted gateway re-declared gaps an earlier run had recorded):
//! a later record only counts for what it adds, and a record that adds nothing is no gap.

use std::collections::BTreeMap;

use borelink_proto::NodeId;

use super::{StoreError, StoreReader};

/// Disjoint half-open intervals `start -> end`.
#[derive(Debug, Default)]
struct IntervalSet(BTreeMap<u64, u64>);

impl IntervalSet {
    /// Adds `[a, b)`; returns how many of its values were not in the set yet.
    fn insert(&mut self, a: u64, b: u64) -> u64 {
        if a >= b {
            return 0;
        }
        // Intervals overlapping or touching [a, b]: disjoint and sorted, so walking back from
        // the last one starting at or before `b`, they touch while their end reaches `a`.
        let touching: Vec<(u64, u64)> = self
            .0
            .range(..=b)
            .rev()
            .take_while(|(_, e)| **e >= a)
            .map(|(s, e)| (*s, *e))
            .collect();
        let (mut lo, mut hi, mut overlap) = (a, b, 0);
        for (s, e) in touching {
            overlap += e.min(b).saturating_sub(s.max(a));
            lo = lo.min(s);
            hi = hi.max(e);
            self.0.remove(&s);
        }
        self.0.insert(lo, hi);
        (b - a) - overlap
    }
}

/// Loss figures over the whole database (or one node).
#[derive(Debug, Default, PartialEq, Eq)]
pub(super) struct LossTally {
    /// Per origin: (loss records that added lost samples, distinct samples lost).
    pub by_origin: BTreeMap<NodeId, (u64, u64)>,
    /// Distinct samples lost per reason (a sample in records of two reasons: the first).
    pub by_reason: BTreeMap<String, u64>,
}

impl StoreReader {
    pub(super) fn loss_tally(&self, origin: Option<NodeId>) -> Result<LossTally, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT origin, sensor, boot_epoch, first_seq, count, reason FROM losses \
             WHERE ?1 IS NULL OR origin = ?1 ORDER BY origin, sensor, boot_epoch, id",
        )?;
        let rows = stmt.query_map([origin], |r| {
            Ok((
                (
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                ),
                r.get::<_, i64>(3)?.max(0) as u64,
                r.get::<_, i64>(4)?.max(0) as u64,
                r.get::<_, String>(5)?,
            ))
        })?;
        let mut tally = LossTally::default();
        let mut stream = None;
        let mut set = IntervalSet::default();
        for row in rows {
            let (key, first, count, reason) = row?;
            if stream != Some(key) {
                stream = Some(key);
                set = IntervalSet::default();
            }
            let added = set.insert(first, first.saturating_add(count));
            let Ok(node) = NodeId::try_from(key.0) else {
                continue;
            };
            let entry = tally.by_origin.entry(node).or_default();
            if added > 0 {
                entry.0 += 1;
                entry.1 += added;
                *tally.by_reason.entry(reason).or_default() += added;
            }
        }
        Ok(tally)
    }
}

#[cfg(test)]
mod tests {
    use super::IntervalSet;

    #[test]
    fn interval_set_counts_only_new_values() {
        let mut s = IntervalSet::default();
        assert_eq!(s.insert(10, 15), 5);
        assert_eq!(s.insert(10, 15), 0, "the same again");
        assert_eq!(s.insert(0, 25), 20, "around it");
        assert_eq!(s.insert(30, 40), 10);
        assert_eq!(s.insert(35, 50), 10, "overlapping the end");
        assert_eq!(s.insert(20, 32), 5, "bridging two");
        assert_eq!(s.insert(0, 50), 0);
        assert_eq!(s.0.len(), 1);
        assert_eq!(s.insert(50, 51), 1, "adjacent");
        assert_eq!(s.insert(7, 7), 0, "empty");
    }
}
