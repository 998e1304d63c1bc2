//! The shared medium (`[link] medium = "shared"`): one radio channel along the string.
//! [`Air`] keeps, per receiver, the receptions in progress (each frame heard by every
//! station in radio range, from its first to its last bit) and decides each one's fate when
//! the frame arrives: two receptions that overlap at a receiver collide (hidden terminals
//! included: the two senders need not hear each other), a station does not receive while it
//! transmits (half duplex), and with `[link] capture_db` the stronger frame survives if its
//! power beats the sum of the others it overlapped by that many dB (path loss ∝ distance^n,
//! `[link] path_loss_exponent`, default 3). It also answers carrier sense for the stations'
//! MACs (`borelink_net::Mac`) and builds them. The engine calls it from `start_tx` and
//! `arrive` only; the collision-free default never creates it. `docs/simulation.md` "Shared
//! medium".

use crate::engine::Sim;
use borelink_net::{Mac, MacConfig, MacKind};
use std::collections::BTreeMap;

/// Default path-loss exponent (received power ∝ distance^-n).
pub const DEFAULT_PATH_LOSS_EXPONENT: f64 = 3.0;

/// What became of one frame at one receiver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    /// Nothing overlapped it.
    Clean,
    /// Overlapped, but strong enough to be captured.
    Captured,
    /// Overlapped by another frame at this receiver: lost.
    Collided,
    /// The receiver transmitted during it: lost.
    HalfDuplex,
}

impl Fate {
    /// Whether the receiver gets the frame.
    pub fn received(self) -> bool {
        matches!(self, Fate::Clean | Fate::Captured)
    }
}

/// One frame on the air at one receiver.
#[derive(Clone, Copy, Debug)]
struct Rx {
    sender: u32,
    start: u64,
    end: u64,
    /// Relative received power (hops^-n).
    power: f64,
    /// Sum of the powers of the other frames that overlapped it.
    interference: f64,
    overlapped: bool,
    deaf: bool,
}

/// The per-receiver state of the shared channel and its counters.
#[derive(Debug)]
pub struct Air {
    /// By station index: frames heard, from their start until their arrival is handled
    /// (then removed: the lists hold only frames still on the air or in flight).
    rx: Vec<Vec<Rx>>,
    /// By station index: the end of its own transmission in progress (0: none yet).
    tx_until: Vec<u64>,
    /// (sender, end of transmission) → the receivers it was registered at.
    txs: BTreeMap<(u32, u64), Vec<u32>>,
    capture_ratio: Option<f64>,
    exponent: f64,
    /// Receptions lost to overlap, half duplex, and captured despite overlap.
    pub collisions: u64,
    pub half_duplex: u64,
    pub captured: u64,
    /// Receptions lost to overlap by receiver slot (0 = gateway).
    pub collisions_by_slot: Vec<u64>,
}

impl Air {
    /// A channel with an optional capture threshold (dB) and a path-loss exponent.
    pub fn new(capture_db: Option<f64>, exponent: f64) -> Air {
        Air {
            rx: Vec::new(),
            tx_until: Vec::new(),
            txs: BTreeMap::new(),
            capture_ratio: capture_db.map(|db| 10f64.powf(db / 10.0)),
            exponent,
            collisions: 0,
            half_duplex: 0,
            captured: 0,
            collisions_by_slot: Vec::new(),
        }
    }

    /// The channel of a scenario's `[link]` (`None` unless `medium = "shared"`).
    pub fn for_link(l: &crate::scenario::LinkSpec) -> Option<Air> {
        (l.medium == crate::scenario::MediumKind::Shared).then(|| {
            Air::new(
                l.capture_db,
                l.path_loss_exponent.unwrap_or(DEFAULT_PATH_LOSS_EXPONENT),
            )
        })
    }

    fn grow(&mut self, i: usize) {
        if self.rx.len() <= i {
            self.rx.resize_with(i + 1, Vec::new);
            self.tx_until.resize(i + 1, 0);
        }
    }

    /// `sender` transmits during `[start, end)`, heard by `receivers` (station index, hops
    /// away). Marks every overlap at each receiver and the sender's own receptions cut by
    /// its transmission (half duplex).
    pub fn transmit(&mut self, sender: usize, start: u64, end: u64, receivers: &[(usize, u32)]) {
        self.grow(sender);
        for e in &mut self.rx[sender] {
            if e.end > start {
                e.deaf = true;
            }
        }
        self.tx_until[sender] = end;
        let mut at = Vec::with_capacity(receivers.len());
        for &(r, hops) in receivers {
            self.grow(r);
            let power = f64::from(hops.max(1)).powf(-self.exponent);
            let mut new = Rx {
                sender: sender as u32,
                start,
                end,
                power,
                interference: 0.0,
                overlapped: false,
                deaf: self.tx_until[r] > start,
            };
            for e in &mut self.rx[r] {
                if e.end > start && e.start < end {
                    e.interference += power;
                    e.overlapped = true;
                    new.interference += e.power;
                    new.overlapped = true;
                }
            }
            self.rx[r].push(new);
            at.push(r as u32);
        }
        self.txs.insert((sender as u32, end), at);
    }

    /// The frame `sender` finished at `end` has arrived: its fate at every receiver it was
    /// registered at (removed from their lists).
    pub fn finish(&mut self, sender: usize, end: u64) -> Vec<(usize, Fate)> {
        let Some(at) = self.txs.remove(&(sender as u32, end)) else {
            return Vec::new();
        };
        let mut out = Vec::with_capacity(at.len());
        for r in at {
            let list = &mut self.rx[r as usize];
            let Some(k) = list
                .iter()
                .position(|e| e.sender == sender as u32 && e.end == end)
            else {
                continue;
            };
            let e = list.swap_remove(k);
            let fate = if e.deaf {
                Fate::HalfDuplex
            } else if !e.overlapped {
                Fate::Clean
            } else if self
                .capture_ratio
                .is_some_and(|th| e.power >= th * e.interference)
            {
                Fate::Captured
            } else {
                Fate::Collided
            };
            out.push((r as usize, fate));
        }
        out
    }

    /// Carrier sense: whether station `i` hears a frame on the air at `now`.
    pub fn busy(&self, i: usize, now: u64) -> bool {
        self.rx
            .get(i)
            .is_some_and(|l| l.iter().any(|e| e.start <= now && now < e.end))
    }

    /// Count a fate at a receiver's slot.
    pub fn count(&mut self, fate: Fate, slot: usize) {
        match fate {
            Fate::Clean => {}
            Fate::Captured => self.captured += 1,
            Fate::HalfDuplex => self.half_duplex += 1,
            Fate::Collided => {
                self.collisions += 1;
                if self.collisions_by_slot.len() <= slot {
                    self.collisions_by_slot.resize(slot + 1, 0);
                }
                self.collisions_by_slot[slot] += 1;
            }
        }
    }
}

/// The engine's hooks.
impl Sim {
    /// `start_tx`: station `i` puts `dur` µs on the shared air from now (no-op on the
    /// collision-free medium); slots 2..=reach+2 add to the top air's busy time. Receivers are the stations in radio range that the frame can
    /// reach (not behind a partition, neither side in an outage).
    pub(crate) fn air_start(&mut self, i: usize, dur: u64) {
        if self.air.is_none() {
            return;
        }
        let s_slot = self.st[i].slot;
        let reach = self.medium.reach_slots;
        if (2..=reach + 2).contains(&s_slot) {
            // The top clique's air (slots 1..=reach+2 conflict pairwise): the shared
            // medium's saturation is of that air, not of slot 1's transmitter alone.
            crate::engine::add_busy(&mut self.top_busy, self.now, dur);
        }
        let lo = s_slot.saturating_sub(reach);
        let hi = (s_slot + reach).min(self.by_slot.len() - 1);
        let s_depth = self.medium.depth_m(s_slot);
        let sender_out = self.st[i].outages > 0;
        let mut rcv = Vec::with_capacity(2 * reach);
        for slot in lo..=hi {
            let r = self.by_slot[slot];
            if slot == s_slot || r == usize::MAX || sender_out || self.st[r].outages > 0 {
                continue;
            }
            let r_depth = self.medium.depth_m(slot);
            if self
                .partitions
                .iter()
                .any(|&(_, cut)| (s_depth < cut) != (r_depth < cut))
            {
                continue;
            }
            rcv.push((r, slot.abs_diff(s_slot) as u32));
        }
        let now = self.now;
        if let Some(air) = &mut self.air {
            air.transmit(i, now, now + dur, &rcv);
        }
    }

    /// `arrive`: the fates of the frame `sender` finished at `tx_end` (`None` on the
    /// collision-free medium).
    pub(crate) fn air_finish(&mut self, sender: usize, tx_end: u64) -> Option<Vec<(usize, Fate)>> {
        self.air.as_mut().map(|a| a.finish(sender, tx_end))
    }

    /// `arrive`: whether receiver `r` (at `slot`) lost the frame on the air (counted). A
    /// receiver the frame was not registered at (it came into range since, e.g. by an
    /// insert shifting the slots) hears it clean.
    pub(crate) fn air_lost(
        &mut self,
        fates: Option<&[(usize, Fate)]>,
        r: usize,
        slot: usize,
    ) -> bool {
        let (Some(fates), Some(air)) = (fates, self.air.as_mut()) else {
            return false;
        };
        let fate = fates
            .iter()
            .find(|(i, _)| *i == r)
            .map_or(Fate::Clean, |&(_, f)| f);
        air.count(fate, slot);
        !fate.received()
    }

    /// Carrier sense of station `i` (idle on the collision-free medium).
    pub(crate) fn carrier_busy(&self, i: usize) -> bool {
        self.air.as_ref().is_some_and(|a| a.busy(i, self.now))
    }

    /// A fresh MAC for station `i`'s (re)boot (`[net] mac`), seeded by the scenario seed,
    /// the station's id and its incarnation. The replaced MAC's counters are kept.
    pub(crate) fn station_mac(&mut self, i: usize) -> Option<Mac> {
        if let Some(old) = self.st[i].mac.take() {
            self.mac_deferrals += old.deferrals();
            self.mac_forced += old.forced();
        }
        if self.mac_kind == MacKind::None {
            return None;
        }
        let s = &self.st[i];
        let seed =
            crate::traffic::mix64(self.seed ^ (u64::from(s.id) << 32) ^ u64::from(s.inc) ^ 0x3AC);
        let n = &self.sc.net;
        let mut c = MacConfig::new(self.mac_kind, self.sc.link.bit_rate_bps);
        // Reuse every radio range + 2 hops (any closer pair conflicts at some receiver).
        c.period = n
            .mac_period
            .unwrap_or_else(|| u8::try_from(self.medium.reach_slots + 2).unwrap_or(u8::MAX));
        if let Some(ms) = n.mac_phase_ms {
            c.phase = std::time::Duration::from_micros(crate::scenario::us(ms / 1000.0));
        }
        Some(Mac::new(c, seed))
    }

    /// MAC deferrals and forced sends so far (replaced MACs and the live ones).
    pub(crate) fn mac_counts(&self) -> (u64, u64) {
        self.st
            .iter()
            .filter_map(|s| s.mac.as_ref())
            .fold((self.mac_deferrals, self.mac_forced), |(d, f), m| {
                (d + m.deferrals(), f + m.forced())
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chain 0 - 1 - 2 - 3 with one-hop range.
    fn nbrs(i: usize, n: usize) -> Vec<(usize, u32)> {
        let mut v = Vec::new();
        if i > 0 {
            v.push((i - 1, 1));
        }
        if i + 1 < n {
            v.push((i + 1, 1));
        }
        v
    }

    fn fate(f: &[(usize, Fate)], r: usize) -> Fate {
        f.iter().find(|(i, _)| *i == r).map(|&(_, f)| f).unwrap()
    }

    #[test]
    fn a_lone_frame_is_clean_and_pruned() {
        let mut a = Air::new(None, 3.0);
        a.transmit(1, 100, 200, &nbrs(1, 4));
        assert!(a.busy(0, 100) && a.busy(2, 199) && !a.busy(2, 200) && !a.busy(3, 150));
        let f = a.finish(1, 200);
        assert_eq!(f, vec![(0, Fate::Clean), (2, Fate::Clean)]);
        assert!(a.rx.iter().all(Vec::is_empty) && a.txs.is_empty(), "pruned");
        assert!(a.finish(1, 200).is_empty(), "finished once");
    }

    #[test]
    fn overlapping_frames_collide_where_both_are_heard() {
        let mut a = Air::new(None, 3.0);
        // Hidden terminal: 0 and 2 do not hear each other, 1 hears both.
        a.transmit(0, 0, 100, &nbrs(0, 4));
        a.transmit(2, 50, 150, &nbrs(2, 4));
        let f0 = a.finish(0, 100);
        let f2 = a.finish(2, 150);
        assert_eq!(fate(&f0, 1), Fate::Collided);
        assert_eq!(fate(&f2, 1), Fate::Collided);
        // 3 hears only 2: clean there.
        assert_eq!(fate(&f2, 3), Fate::Clean);
        // Back to back (end == start) is no overlap.
        a.transmit(0, 1000, 1100, &nbrs(0, 4));
        a.transmit(2, 1100, 1200, &nbrs(2, 4));
        assert_eq!(fate(&a.finish(0, 1100), 1), Fate::Clean);
        assert_eq!(fate(&a.finish(2, 1200), 1), Fate::Clean);
    }

    #[test]
    fn a_station_does_not_hear_while_it_transmits() {
        let mut a = Air::new(None, 3.0);
        // 1 starts transmitting during 0's frame: 0's frame is lost at 1 ...
        a.transmit(0, 0, 100, &nbrs(0, 4));
        a.transmit(1, 60, 160, &nbrs(1, 4));
        assert_eq!(fate(&a.finish(0, 100), 1), Fate::HalfDuplex);
        // ... and 1's frame collides at 0? No: 0 finished at 100 < 160, but 0 was
        // transmitting when it began (60 < 100): half duplex at 0 too.
        let f1 = a.finish(1, 160);
        assert_eq!(fate(&f1, 0), Fate::HalfDuplex);
        assert_eq!(fate(&f1, 2), Fate::Clean);
        // A frame starting while the receiver transmits is lost there.
        a.transmit(2, 1000, 1100, &nbrs(2, 4));
        a.transmit(3, 1050, 1080, &nbrs(3, 4));
        assert_eq!(fate(&a.finish(3, 1080), 2), Fate::HalfDuplex);
        assert_eq!(fate(&a.finish(2, 1100), 3), Fate::HalfDuplex);
    }

    #[test]
    fn capture_keeps_the_much_stronger_frame() {
        // Receiver 0 hears 1 (one hop) and 3 (three hops): power ratio 27 = 14.3 dB.
        for (db, near) in [(10.0, Fate::Captured), (20.0, Fate::Collided)] {
            let mut a = Air::new(Some(db), 3.0);
            a.transmit(1, 0, 100, &[(0, 1)]);
            a.transmit(3, 10, 110, &[(0, 3)]);
            assert_eq!(fate(&a.finish(1, 100), 0), near, "{db} dB");
            assert_eq!(fate(&a.finish(3, 110), 0), Fate::Collided, "{db} dB");
        }
        // The sum of the others counts: 1 against two frames from 2 hops (1/8 each, 1/4
        // together: 6.0 dB) survives 5 dB but not 7 dB (against one of them, 9 dB, it would).
        for (db, want) in [(5.0, Fate::Captured), (7.0, Fate::Collided)] {
            let mut a = Air::new(Some(db), 3.0);
            a.transmit(1, 0, 100, &[(0, 1)]);
            a.transmit(2, 10, 110, &[(0, 2)]);
            a.transmit(4, 20, 120, &[(0, 2)]);
            assert_eq!(fate(&a.finish(1, 100), 0), want, "{db} dB");
        }
        let mut a = Air::new(None, 3.0);
        a.count(Fate::Collided, 3);
        a.count(Fate::HalfDuplex, 1);
        a.count(Fate::Captured, 1);
        assert_eq!(
            (
                a.collisions,
                a.half_duplex,
                a.captured,
                a.collisions_by_slot
            ),
            (1, 1, 1, vec![0, 0, 0, 1])
        );
    }
}
