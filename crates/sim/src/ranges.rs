//! Compact sets of sequence numbers as disjoint half-open ranges, for the accounting
//! checker: a stream delivered in order is one range however many samples it holds.

use std::collections::BTreeMap;

/// Disjoint, non-adjacent half-open ranges `[start, end)`, keyed by start.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RangeSet {
    ranges: BTreeMap<u64, u64>,
    len: u64,
}

impl RangeSet {
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of values in the set.
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Number of stored ranges (memory use).
    pub fn range_count(&self) -> usize {
        self.ranges.len()
    }

    pub fn iter(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.ranges.iter().map(|(&s, &e)| (s, e))
    }

    /// Insert `[start, end)`; returns how many of those values were already present.
    pub fn insert(&mut self, start: u64, end: u64) -> u64 {
        if start >= end {
            return 0;
        }
        let mut new_start = start;
        let mut new_end = end;
        let mut overlap = 0;
        // The range starting at or before `start` may overlap or touch.
        if let Some((&s, &e)) = self.ranges.range(..=start).next_back() {
            if e >= start {
                overlap += e.min(end).saturating_sub(start);
                new_start = s;
                new_end = new_end.max(e);
                self.ranges.remove(&s);
                self.len -= e - s;
            }
        }
        // Ranges starting inside (start, end] overlap or touch.
        let inside: Vec<(u64, u64)> = self
            .ranges
            .range(start..=end)
            .map(|(&s, &e)| (s, e))
            .collect();
        for (s, e) in inside {
            overlap += e.min(end).saturating_sub(s);
            new_end = new_end.max(e);
            self.ranges.remove(&s);
            self.len -= e - s;
        }
        self.ranges.insert(new_start, new_end);
        self.len += new_end - new_start;
        overlap
    }

    /// Whether `v` is in the set.
    pub fn contains(&self, v: u64) -> bool {
        matches!(self.ranges.range(..=v).next_back(), Some((_, &e)) if e > v)
    }

    /// Size of the intersection with `other`.
    pub fn intersect_len(&self, other: &RangeSet) -> u64 {
        let mut a = self.iter().peekable();
        let mut b = other.iter().peekable();
        let mut total = 0;
        while let (Some(&(s1, e1)), Some(&(s2, e2))) = (a.peek(), b.peek()) {
            let lo = s1.max(s2);
            let hi = e1.min(e2);
            if hi > lo {
                total += hi - lo;
            }
            if e1 <= e2 {
                a.next();
            } else {
                b.next();
            }
        }
        total
    }

    /// Union with `other`.
    pub fn union(&self, other: &RangeSet) -> RangeSet {
        let mut out = self.clone();
        for (s, e) in other.iter() {
            out.insert(s, e);
        }
        out
    }

    /// Values of the set below `limit`.
    pub fn len_below(&self, limit: u64) -> u64 {
        let mut n = 0;
        for (s, e) in self.iter() {
            if s >= limit {
                break;
            }
            n += e.min(limit) - s;
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn insert_merges_and_counts_overlap() {
        let mut r = RangeSet::new();
        assert_eq!(r.insert(0, 10), 0);
        assert_eq!(r.insert(10, 20), 0);
        assert_eq!(r.range_count(), 1);
        assert_eq!(r.insert(5, 15), 10);
        assert_eq!(r.len(), 20);
        assert_eq!(r.insert(30, 40), 0);
        assert_eq!(r.range_count(), 2);
        assert_eq!(r.insert(15, 35), 10);
        assert_eq!(r.range_count(), 1);
        assert_eq!(r.len(), 40);
        assert!(r.contains(39) && !r.contains(40));
        assert_eq!(r.insert(3, 3), 0);
    }

    #[test]
    fn intersections_and_unions() {
        let mut a = RangeSet::new();
        a.insert(0, 10);
        a.insert(20, 30);
        let mut b = RangeSet::new();
        b.insert(5, 25);
        assert_eq!(a.intersect_len(&b), 10);
        assert_eq!(a.union(&b).len(), 30);
        assert_eq!(a.len_below(25), 15);
    }

    #[test]
    fn matches_a_naive_set() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut r = RangeSet::new();
        let mut naive = std::collections::BTreeSet::new();
        for _ in 0..2000 {
            let s = rng.gen_range(0..500u64);
            let e = s + rng.gen_range(0..20u64);
            let dup = (s..e).filter(|v| naive.contains(v)).count() as u64;
            assert_eq!(r.insert(s, e), dup);
            naive.extend(s..e);
            assert_eq!(r.len(), naive.len() as u64);
        }
    }
}
