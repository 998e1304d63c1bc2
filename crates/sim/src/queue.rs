//! The event queue: a binary min-heap keyed by (virtual time, insertion sequence), packed in
//! one `u128` so each sift step is a single integer comparison; events at the same instant
//! run in the order they were scheduled, deterministically.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

struct Entry<E> {
    /// `time << 64 | sequence`: one integer comparison orders by time, then sequence.
    key: u128,
    ev: E,
}

impl<E> PartialEq for Entry<E> {
    fn eq(&self, o: &Self) -> bool {
        self.key == o.key
    }
}
impl<E> Eq for Entry<E> {}
impl<E> PartialOrd for Entry<E> {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl<E> Ord for Entry<E> {
    fn cmp(&self, o: &Self) -> Ordering {
        // Reversed: BinaryHeap is a max-heap, we want the earliest first.
        o.key.cmp(&self.key)
    }
}

/// Deterministic discrete-event queue over virtual microseconds.
pub struct EventQueue<E> {
    heap: BinaryHeap<Entry<E>>,
    seq: u64,
}

impl<E> Default for EventQueue<E> {
    fn default() -> Self {
        Self::new()
    }
}

impl<E> EventQueue<E> {
    pub fn new() -> Self {
        EventQueue {
            heap: BinaryHeap::with_capacity(1024),
            seq: 0,
        }
    }

    pub fn push(&mut self, at: u64, ev: E) {
        self.seq += 1;
        self.heap.push(Entry {
            key: (u128::from(at) << 64) | u128::from(self.seq),
            ev,
        });
    }

    /// The earliest event and its time.
    pub fn pop(&mut self) -> Option<(u64, E)> {
        self.heap.pop().map(|e| ((e.key >> 64) as u64, e.ev))
    }

    pub fn peek_time(&self) -> Option<u64> {
        self.heap.peek().map(|e| (e.key >> 64) as u64)
    }

    pub fn len(&self) -> usize {
        self.heap.len()
    }

    pub fn is_empty(&self) -> bool {
        self.heap.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn earliest_first_and_fifo_at_ties() {
        let mut q = EventQueue::new();
        q.push(5, "c");
        q.push(1, "a");
        q.push(5, "d");
        q.push(3, "b");
        q.push(5, "e");
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).map(|(_, e)| e).collect();
        assert_eq!(order, ["a", "b", "c", "d", "e"]);
        assert!(q.is_empty());
    }

    #[test]
    fn order_matches_a_sorted_list() {
        let mut q = EventQueue::new();
        let mut want = Vec::new();
        let mut x: u64 = 3;
        let mut seq = 0u64;
        for round in 0..50u64 {
            for _ in 0..20 {
                x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                let at = round * 10 + (x >> 60);
                seq += 1;
                q.push(at, seq);
                want.push((at, seq));
            }
            want.sort();
            for _ in 0..15 {
                let (at, s) = want.remove(0);
                assert_eq!(q.pop(), Some((at, s)));
            }
        }
        assert_eq!(q.len(), want.len());
        for (at, s) in want {
            assert_eq!(q.peek_time(), Some(at));
            assert_eq!(q.pop(), Some((at, s)));
        }
        assert!(q.is_empty());
    }
}
