//! The gateway's parameter pushes: each is resent (doubling interval, capped at four times
//! `push_retry_interval`) until the target's `ParamAck` arrives or the push deadline
//! passes, then it fails explicitly. A push to a node without a known route waits (it is
//! retried as soon as the node is heard). Bounded: at most `capacity` pushes are tracked;
//! finished ones are forgotten oldest first.

use crate::{Duration, Instant, PushId, PushState};
use borelink_proto::{NodeId, ParamAck, ParamSet};
use std::collections::BTreeMap;

#[derive(Clone, Debug)]
pub struct Push {
    pub set: ParamSet,
    pub state: PushState,
    pub attempts: u32,
    pub deadline: Instant,
    pub next_attempt: Instant,
}

#[derive(Debug)]
pub struct Pushes {
    capacity: usize,
    retry: Duration,
    next_id: u64,
    pushes: BTreeMap<PushId, Push>,
}

impl Pushes {
    pub fn new(capacity: usize, retry: Duration) -> Self {
        Pushes {
            capacity: capacity.max(1),
            retry,
            next_id: 1,
            pushes: BTreeMap::new(),
        }
    }

    /// Register a push; `Err(id)` if the table is full of pending pushes (the caller fails it).
    pub fn start(
        &mut self,
        now: Instant,
        set: ParamSet,
        deadline: Duration,
    ) -> Result<PushId, PushId> {
        let id = PushId(self.next_id);
        self.next_id += 1;
        if self.pushes.len() >= self.capacity {
            let finished = self
                .pushes
                .iter()
                .find(|(_, p)| !matches!(p.state, PushState::Pending { .. }))
                .map(|(id, _)| *id);
            match finished {
                Some(old) => {
                    self.pushes.remove(&old);
                }
                None => return Err(id),
            }
        }
        self.pushes.insert(
            id,
            Push {
                set,
                state: PushState::Pending { attempts: 0 },
                attempts: 0,
                deadline: now + deadline,
                next_attempt: now,
            },
        );
        Ok(id)
    }

    pub fn state(&self, id: PushId) -> Option<PushState> {
        self.pushes.get(&id).map(|p| p.state.clone())
    }

    pub fn iter(&self) -> impl Iterator<Item = (PushId, &Push)> {
        self.pushes.iter().map(|(id, p)| (*id, p))
    }

    /// Pushes due for a transmission at `now` (pending, attempt time reached).
    pub fn due(&self, now: Instant) -> Vec<PushId> {
        self.pushes
            .iter()
            .filter(|(_, p)| matches!(p.state, PushState::Pending { .. }) && p.next_attempt <= now)
            .map(|(id, _)| *id)
            .collect()
    }

    pub fn get(&self, id: PushId) -> Option<&Push> {
        self.pushes.get(&id)
    }

    /// A copy was sent: count it and schedule the next try.
    pub fn sent(&mut self, id: PushId, now: Instant) -> Option<PushState> {
        let retry = self.retry;
        let p = self.pushes.get_mut(&id)?;
        p.attempts += 1;
        let factor = 1u32 << (p.attempts - 1).min(2);
        p.next_attempt = now + retry * factor;
        p.state = PushState::Pending {
            attempts: p.attempts,
        };
        Some(p.state.clone())
    }

    /// No route to the target right now: look again later (or when it is heard).
    pub fn defer(&mut self, id: PushId, now: Instant) {
        if let Some(p) = self.pushes.get_mut(&id) {
            p.next_attempt = now + self.retry;
        }
    }

    /// `node` was heard: pushes waiting for a route to it are retried now.
    pub fn node_heard(&mut self, node: NodeId, now: Instant) {
        for p in self.pushes.values_mut() {
            if p.set.body.target == node && p.attempts == 0 && p.next_attempt > now {
                if let PushState::Pending { .. } = p.state {
                    p.next_attempt = now;
                }
            }
        }
    }

    /// A `ParamAck` arrived: the matching pending push (newest first) is acknowledged.
    pub fn on_ack(&mut self, ack: &ParamAck) -> Option<(PushId, PushState)> {
        let (id, p) = self.pushes.iter_mut().rev().find(|(_, p)| {
            matches!(p.state, PushState::Pending { .. })
                && p.set.body.target == ack.node
                && p.set.body.sensor == ack.sensor
                && p.set.body.triad == ack.triad
                && p.set.body.version == ack.version
        })?;
        p.state = PushState::Acknowledged(ack.clone());
        Some((*id, p.state.clone()))
    }

    /// Deadlines passed: those pushes fail.
    pub fn expire(&mut self, now: Instant) -> Vec<(PushId, PushState)> {
        let mut out = Vec::new();
        for (id, p) in self.pushes.iter_mut() {
            if matches!(p.state, PushState::Pending { .. }) && p.deadline <= now {
                p.state = PushState::Failed {
                    attempts: p.attempts,
                };
                out.push((*id, p.state.clone()));
            }
        }
        out
    }

    /// Next attempt or deadline of any pending push.
    pub fn next_timeout(&self) -> Option<Instant> {
        self.pushes
            .values()
            .filter(|p| matches!(p.state, PushState::Pending { .. }))
            .map(|p| p.next_attempt.min(p.deadline))
            .min()
    }
}
