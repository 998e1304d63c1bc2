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
            if restarted {
                // Whatever the parent had accepted from us died with it.
                self.ring.resend_all();
                self.stats.e2e_resends += 1;
            }
            if b.rank == INFINITE_RANK || b.parent == Some(me) {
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
        let chosen = match current {
            Some(cur) if cur.cost <= best.cost + SWITCH_HYSTERESIS => cur,
            _ => best,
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
