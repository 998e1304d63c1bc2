//! The event queue: a binary min-heap keyed by (virtual time, insertion sequence), packed in
//! one `u128` so each sift step is a single integer comparison; events at the same instant
//! run in the order they were scheduled, deterministically. The heap holds only the key and
//! the index of the event's slot (32 bytes an entry), the events themselves wait in a slab
//! of reused slots: a sift moves half the bytes it would move with the events inline.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

struct Entry {
    /// `time << 64 | sequence`: one integer comparison orders by time, then sequence.
    key: u128,
    /// The event's slot in [`EventQueue::slab`].
    slot: usize,
}

impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        self.key == o.key
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        // Reversed: BinaryHeap is a max-heap, we want the earliest first.
        o.key.cmp(&self.key)
    }
}

/// Deterministic discrete-event queue over virtual microseconds.
pub struct EventQueue<E> {
    heap: BinaryHeap<Entry>,
    /// Every queued event in its slot (`None`: free, listed in `free`).
    slab: Vec<Option<E>>,
    free: Vec<usize>,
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
            slab: Vec::with_capacity(1024),
            free: Vec::new(),
            seq: 0,
        }
    }

    pub fn push(&mut self, at: u64, ev: E) {
        self.seq += 1;
        let slot = match self.free.pop() {
            Some(slot) => {
                self.slab[slot] = Some(ev);
                slot
            }
            None => {
                self.slab.push(Some(ev));
                self.slab.len() - 1
            }
        };
        self.heap.push(Entry {
            key: (u128::from(at) << 64) | u128::from(self.seq),
            slot,
        });
    }

    /// The earliest event and its time.
    pub fn pop(&mut self) -> Option<(u64, E)> {
        // Bounded: every entry's slot holds its event (filled at push, emptied only here),
        // so the first iteration returns; an empty slot is skipped rather than trusted.
        while let Some(e) = self.heap.pop() {
            let ev = self.slab.get_mut(e.slot).and_then(Option::take);
            self.free.push(e.slot);
            if let Some(ev) = ev {
                return Some(((e.key >> 64) as u64, ev));
            }
        }
        None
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

    #[test]
    fn slots_are_reused() {
        let mut q = EventQueue::new();
        for round in 0..100u64 {
            q.push(round, round);
            q.push(round, round + 1000);
            assert_eq!(q.pop(), Some((round, round)));
            assert_eq!(q.pop(), Some((round, round + 1000)));
        }
        assert!(q.slab.len() <= 2, "{}", q.slab.len());
        assert_eq!(q.pop(), None);
    }
}
