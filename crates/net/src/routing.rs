//! Parent selection and route repair of the string node (RPL-like, rank = path ETX × 16).
//!
//! - rank(node) = rank(parent) + cost(link to parent), cost = ETX × 16 learned from hop
//!   acks (from beacon reception before any data went over the link); the gateway is 0.
//! - A neighbour is a candidate only if it is fresh (heard within `parent_timeout`), has a
//!   finite rank, does not name us as its parent, is not in ARQ hold-down, and its hop count
//!   is below [`MAX_HOPS`]. The chosen parent therefore always has a lower rank than ours.
//! - Hysteresis: switch only for an improvement of more than [`SWITCH_HYSTERESIS`].
//! - The backup parent is the best other candidate with a rank below ours.
//! - Repair (parent silent for `parent_timeout`, ARQ retries exhausted, parent poisoned,
//!   or our parent sent us upward traffic = loop): switch to the best remaining candidate;
//!   during a hold-down of one beacon interval only candidates with rank below our old rank
//!   (or whose parent is the gateway) qualify, so we never attach to our own subtree. With
//!   none, the node advertises an infinite rank once (poison) so its subtree repairs too.

use crate::links::INFINITE_RANK;
use crate::node::{jitter, Node};
use crate::{Instant, NodeEvent};
use borelink_proto::{Beacon, NodeId, GATEWAY_ID};

/// Routes longer than this many hops are treated as no route (bounds count-to-infinity).
pub const MAX_HOPS: u8 = 200;
/// A better parent must improve the path cost by more than this (ETX × 16 units).
pub const SWITCH_HYSTERESIS: u32 = 12;
/// A better candidate must stay better (by more than the threshold) for this many beacon
/// intervals before the node switches to it: an estimate's spike does not move a route.
pub const SWITCH_DWELL_BEACONS: u32 = 3;

/// How far behind a stale number a candidate's number may be and still count as the same
/// (lagging) numbering; a number further behind is a new numbering (the gateway restarted).
const ROUTE_SEQ_WINDOW: i16 = 256;

/// Whether a candidate advertising route number `seq` has heard the gateway since our
/// route went stale at `stale`: newer (wrapping), or so far off that the gateway has
/// restarted its numbering.
fn route_seq_fresher(seq: u16, stale: u16) -> bool {
    let d = seq.wrapping_sub(stale) as i16;
    !(-ROUTE_SEQ_WINDOW..=0).contains(&d)
}

/// The gateway's route number for its beacon `beacon_seq`: its beacon counter, offset by a
/// value drawn from its boot epoch, so a restarted gateway's numbers are unlikely to fall
/// just behind the ones the string still holds.
pub(crate) fn gateway_route_seq(boot_epoch: u32, beacon_seq: u16) -> u16 {
    let offset = (boot_epoch.wrapping_mul(0x9E37_79B9) >> 16) as u16;
    offset.wrapping_add(beacon_seq)
}

/// The improvement a candidate must offer over the current parent's path cost `cost`.
fn switch_threshold(cost: u32) -> u32 {
    SWITCH_HYSTERESIS + cost / 16
}

/// A rank change this large triggers an immediate beacon.
const TRIGGER_RANK_DELTA: u16 = 16;

#[derive(Clone, Copy, Debug)]
struct Candidate {
    cost: u32,
    rank: u16,
    hops: u8,
    id: NodeId,
}

impl Node {
    pub(crate) fn on_beacon(&mut self, now: Instant, from: NodeId, b: &Beacon) {
        let restarted = self.links.on_beacon(now, from, b);
        let me = self.config.id;
        if Some(from) == self.parent {
            self.learn_route_seq(now, b.route_seq);
            if restarted {
                // Whatever the parent had accepted from us died with it.
                self.ring.resend_all();
                self.stats.e2e_resends += 1;
            }
            if b.rank == INFINITE_RANK || b.parent == Some(me) {
                if b.rank == INFINITE_RANK {
                    // The parent's route died at this number: a candidate that has not
                    // heard the gateway since may be on the same dead route.
                    self.raise_stale_route_seq(b.route_seq);
                }
                self.parent_lost(now, from);
                return;
            }
        }
        self.reselect(now);
    }

    /// The parent failed (ARQ exhausted, or a loop): hold it down and repair.
    pub(crate) fn parent_failed(&mut self, now: Instant, peer: NodeId) {
        if let Some(p) = self.links.get_mut(peer) {
            p.failed_until = Some(now + self.config.parent_timeout);
        }
        self.parent_lost(now, peer);
    }

    pub(crate) fn parent_lost(&mut self, now: Instant, peer: NodeId) {
        if self.parent != Some(peer) {
            return;
        }
        self.stats.repairs += 1;
        tracing::debug!(
            node = self.config.id,
            lost = peer,
            rank = self.rank,
            "parent lost, repairing"
        );
        self.rank_before_loss = self.rank;
        self.hold_down_until = Some(now + self.config.beacon_interval);

        self.parent = None;
        for item in self.links.drain(peer) {
            self.requeue(item);
        }
        self.ring.resend_all();
        self.stats.e2e_resends += 1;
        self.reselect(now);
        if self.parent.is_none() {
            // Poison: tell the subtree once that we have no route.
            tracing::info!(
                node = self.config.id,
                "no route to the gateway: orphaned (poison)"
            );
            if let Some((seq, _)) = self.route_seq {
                self.raise_stale_route_seq(seq);
            }
            self.rank = INFINITE_RANK;
            self.hops = u8::MAX;
            self.backup = None;
            self.beacon_pending = true;
            self.stats.parent_changes += 1;
            self.push_event(NodeEvent::ParentChanged { parent: None });
        }
    }

    fn candidates(&self, now: Instant) -> Vec<Candidate> {
        let me = self.config.id;
        let timeout = self.config.parent_timeout;
        let in_hold_down = self.hold_down_until.is_some_and(|t| now < t);
        let mut out: Vec<Candidate> = self
            .links
            .iter()
            .filter_map(|p| {
                let a = p.advert.as_ref()?;
                let fresh = now.saturating_duration_since(p.last_heard) <= timeout
                    && now.saturating_duration_since(a.at) <= timeout * 3;
                if !fresh
                    || a.rank == INFINITE_RANK
                    || a.hops >= MAX_HOPS
                    || a.parent == Some(me)
                    || p.failed_until.is_some_and(|t| now < t)
                {
                    return None;
                }
                if let Some(stale) = self.stale_route_seq {
                    if p.id != GATEWAY_ID && !route_seq_fresher(a.route_seq, stale) {
                        return None;
                    }
                }
                let safe = p.id == GATEWAY_ID || a.parent == Some(GATEWAY_ID);
                if in_hold_down && !safe && a.rank >= self.rank_before_loss {
                    return None;
                }
                let cost = u32::from(a.rank) + p.link_cost();
                (cost < u32::from(INFINITE_RANK)).then_some(Candidate {
                    cost,
                    rank: a.rank,
                    hops: a.hops,
                    id: p.id,
                })
            })
            .collect();
        out.sort_by_key(|c| (c.cost, c.rank, c.id));
        out
    }

    /// Re-evaluate parent and backup from the neighbour table.
    pub(crate) fn reselect(&mut self, now: Instant) {
        let cands = self.candidates(now);
        let Some(best) = cands.first().copied() else {
            if let Some(p) = self.parent {
                self.parent_lost(now, p);
            }
            return;
        };
        let current = self
            .parent
            .and_then(|p| cands.iter().find(|c| c.id == p).copied());
        let dwell = self.config.beacon_interval * SWITCH_DWELL_BEACONS;
        let chosen = match current {
            Some(cur) if cur.cost <= best.cost + switch_threshold(cur.cost) => {
                self.better_parent = None;
                cur
            }
            // The gateway in range: its rank carries no estimate from upstream to wait out.
            Some(_) if best.id == GATEWAY_ID => best,
            Some(cur) => match self.better_parent {
                Some((id, since))
                    if id == best.id && now.saturating_duration_since(since) >= dwell =>
                {
                    best
                }
                Some((id, _)) if id == best.id => cur,
                _ => {
                    self.better_parent = Some((best.id, now));
                    cur
                }
            },
            None => best,
        };
        let rank = chosen.cost as u16;
        self.backup = cands
            .iter()
            .find(|c| c.id != chosen.id && c.rank < rank)
            .map(|c| c.id);
        let changed = self.parent != Some(chosen.id);
        let old_rank = self.rank;
        self.parent = Some(chosen.id);
        self.rank = rank;
        self.hops = chosen.hops.saturating_add(1);
        if changed {
            tracing::debug!(
                node = self.config.id,
                parent = chosen.id,
                rank,
                hops = self.hops,
                "parent selected"
            );
            self.stats.parent_changes += 1;
            self.hold_down_until = None;
            self.better_parent = None;
            self.stale_route_seq = None;
            let advertised = self
                .links
                .get(chosen.id)
                .and_then(|p| p.advert.as_ref())
                .map(|a| a.route_seq);
            if let Some(seq) = advertised {
                self.learn_route_seq(now, seq);
            }
            self.beacon_pending = true;
            self.push_event(NodeEvent::ParentChanged {
                parent: Some(chosen.id),
            });
            if old_rank == INFINITE_RANK {
                // Just joined (or rejoined): beacon regularly from now on.
                self.next_beacon = now + jitter(self.config.beacon_interval, self.config.id, 0);
            }
        } else if self.last_beacon_rank.abs_diff(rank) >= TRIGGER_RANK_DELTA {
            self.beacon_pending = true;
        }
    }

    /// The parent advertised route number `seq`: a change is news from the gateway.
    fn learn_route_seq(&mut self, now: Instant, seq: u16) {
        if self.route_seq.is_none_or(|(old, _)| old != seq) {
            self.route_seq = Some((seq, now));
        }
    }

    /// Only candidates with a route number newer than `seq` qualify until a parent is found.
    fn raise_stale_route_seq(&mut self, seq: u16) {
        match self.stale_route_seq {
            Some(old) if !route_seq_fresher(seq, old) => {}
            _ => self.stale_route_seq = Some(seq),
        }
    }

    /// Periodic upkeep: parent liveness, table expiry, re-selection.
    pub(crate) fn maintain(&mut self, now: Instant) {
        let timeout = self.config.parent_timeout;
        if let Some(p) = self.parent {
            let silent = self
                .links
                .get(p)
                .is_none_or(|x| now.saturating_duration_since(x.last_heard) > timeout);
            if silent {
                self.parent_lost(now, p);
            }
        }
        let protect: Vec<NodeId> = self
            .parent
            .iter()
            .chain(self.backup.iter())
            .copied()
            .collect();
        if let Some(before) = now
            .as_micros()
            .checked_sub((timeout * 3).as_micros() as u64)
        {
            self.links.expire(Instant(before), &protect);
            self.routes.expire(Instant(before));
        }
        self.reselect(now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn route_numbers_compare_across_the_wrap_and_a_restarted_gateway() {
        assert!(route_seq_fresher(5, 4));
        assert!(route_seq_fresher(0, u16::MAX), "across the wrap");
        assert!(!route_seq_fresher(4, 4));
        assert!(!route_seq_fresher(4, 5), "lagging behind");
        assert!(!route_seq_fresher(4, 4 + 256), "256 behind: still lagging");
        assert!(
            route_seq_fresher(4, 4 + 257),
            "further behind: a new numbering"
        );
        // A gateway's numbers start from its boot epoch: a restarted gateway's first
        // number rarely falls just behind the ones the string holds from its last boot.
        let behind = (1..1000u32)
            .filter(|&e| !route_seq_fresher(gateway_route_seq(e + 1, 0), gateway_route_seq(e, 500)))
            .count();
        assert!(behind < 20, "{behind} of 999 restarts start just behind");
    }
}
