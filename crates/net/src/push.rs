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

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{ParamBody, ParamOutcome, Signature, Triad};

    fn set(target: NodeId, version: u64) -> ParamSet {
        ParamSet {
            body: ParamBody {
                target,
                sensor: 0,
                triad: Triad::Gyro,
                version,
                m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                b: [0.0; 3],
                m_per_c: [[0.0; 3]; 3],
                b_per_c: [0.0; 3],
                ref_temp_c: 20.0,
                key_id: [0; 8],
            },
            signature: Signature([0; 32], [0; 32]),
        }
    }

    fn ack(node: NodeId, version: u64) -> ParamAck {
        ParamAck {
            node,
            sensor: 0,
            triad: Triad::Gyro,
            version,
            digest: [0; 16],
            outcome: ParamOutcome::Applied,
        }
    }

    #[test]
    fn lifecycle_retries_ack_and_deadline() {
        let s = Duration::from_secs(1);
        let mut p = Pushes::new(8, s * 10);
        let a = p.start(Instant::ZERO, set(4, 1), s * 100).unwrap();
        let b = p.start(Instant::ZERO, set(5, 1), s * 100).unwrap();
        assert_eq!(p.due(Instant::ZERO), vec![a, b]);
        p.sent(a, Instant::ZERO);
        p.sent(b, Instant::ZERO);
        assert!(p.due(Instant::ZERO + s * 9).is_empty());
        assert_eq!(p.due(Instant::ZERO + s * 10), vec![a, b]);
        // Retry interval doubles: 10, 20, 40, 40 s.
        let t = Instant::ZERO + s * 10;
        p.sent(a, t);
        assert_eq!(p.get(a).unwrap().next_attempt, t + s * 20);
        // Wrong version does not match; the right one does.
        assert!(p.on_ack(&ack(4, 2)).is_none());
        let (id, st) = p.on_ack(&ack(4, 1)).unwrap();
        assert_eq!(id, a);
        assert!(matches!(st, PushState::Acknowledged(_)));
        assert!(p.on_ack(&ack(4, 1)).is_none(), "duplicate ack ignored");
        // b fails at its deadline with its attempt count.
        let failed = p.expire(Instant::ZERO + s * 100);
        assert_eq!(failed, vec![(b, PushState::Failed { attempts: 1 })]);
        assert_eq!(p.next_timeout(), None);
    }

    #[test]
    fn capacity_forgets_finished_first_and_refuses_when_all_pending() {
        let s = Duration::from_secs(1);
        let mut p = Pushes::new(2, s);
        let a = p.start(Instant::ZERO, set(4, 1), s * 100).unwrap();
        let _b = p.start(Instant::ZERO, set(5, 1), s * 100).unwrap();
        assert!(p.start(Instant::ZERO, set(6, 1), s * 100).is_err());
        p.on_ack(&ack(4, 1)).unwrap();
        let c = p.start(Instant::ZERO, set(6, 1), s * 100).unwrap();
        assert!(p.state(a).is_none() && p.state(c).is_some());
    }
}
