//! The gateway's downlink deliveries, one tracker for both kinds ([`Downlink`]: parameter
//! pushes and node commands): each is resent (doubling interval, capped at four times
//! `push_retry_interval`) until the target's answer (`ParamAck` / `CommandAck`) arrives or
//! the deadline passes, then it fails explicitly. A delivery to a node without a known route
//! waits (it is retried as soon as the node is heard). Bounded: at most `capacity` are
//! tracked per kind; finished ones are forgotten oldest first.

use crate::{CommandId, DownlinkState, Duration, Instant, PushId};
use borelink_proto::{CommandAck, Message, NodeId, ParamAck, ParamSet, SignedCommand};
use std::collections::BTreeMap;

/// What can be delivered down with retries: its target, the message carrying it and which
/// answer acknowledges it.
pub trait Downlink: Clone + core::fmt::Debug {
    /// The target's answer.
    type Ack: Clone + core::fmt::Debug;
    /// The id the machine hands out for one delivery.
    type Id: Copy + Ord + core::fmt::Debug;
    fn id(n: u64) -> Self::Id;
    fn target(&self) -> NodeId;
    fn message(&self) -> Message;
    /// Does `ack` answer this delivery (names the same target and item)?
    fn answered_by(&self, ack: &Self::Ack) -> bool;
    /// Does `ack`, which answers this delivery, also say it is about exactly this item
    /// (a parameter ack's digest is that of the signed body)? An answer that does not is
    /// refused: the delivery stays pending.
    fn confirmed_by(&self, _ack: &Self::Ack) -> bool {
        true
    }
}

impl Downlink for ParamSet {
    type Ack = ParamAck;
    type Id = PushId;
    fn id(n: u64) -> PushId {
        PushId(n)
    }
    fn target(&self) -> NodeId {
        self.body.target
    }
    fn message(&self) -> Message {
        Message::Params(self.clone())
    }
    fn answered_by(&self, ack: &ParamAck) -> bool {
        self.body.target == ack.node
            && self.body.sensor == ack.sensor
            && self.body.triad == ack.triad
            && self.body.version == ack.version
    }
    fn confirmed_by(&self, ack: &ParamAck) -> bool {
        borelink_params::digest(&self.body) == ack.digest
    }
}

impl Downlink for SignedCommand {
    type Ack = CommandAck;
    type Id = CommandId;
    fn id(n: u64) -> CommandId {
        CommandId(n)
    }
    fn target(&self) -> NodeId {
        self.body.target
    }
    fn message(&self) -> Message {
        Message::Command(self.clone())
    }
    fn answered_by(&self, ack: &CommandAck) -> bool {
        self.body.target == ack.node && self.body.seq == ack.seq
    }
}

#[derive(Clone, Debug)]
pub struct Push<T: Downlink> {
    pub item: T,
    pub state: DownlinkState<T::Ack>,
    pub attempts: u32,
    pub deadline: Instant,
    pub next_attempt: Instant,
}

#[derive(Debug)]
pub struct Pushes<T: Downlink> {
    capacity: usize,
    retry: Duration,
    next_id: u64,
    pushes: BTreeMap<T::Id, Push<T>>,
}

impl<T: Downlink> Pushes<T> {
    pub fn new(capacity: usize, retry: Duration) -> Self {
        Pushes {
            capacity: capacity.max(1),
            retry,
            next_id: 1,
            pushes: BTreeMap::new(),
        }
    }

    /// Register a delivery; `Err(id)` if the table is full of pending ones (the caller
    /// fails it).
    pub fn start(&mut self, now: Instant, item: T, deadline: Duration) -> Result<T::Id, T::Id> {
        let id = T::id(self.next_id);
        self.next_id += 1;
        if self.pushes.len() >= self.capacity {
            let finished = self
                .pushes
                .iter()
                .find(|(_, p)| !p.state.is_pending())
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
                item,
                state: DownlinkState::Pending { attempts: 0 },
                attempts: 0,
                deadline: now + deadline,
                next_attempt: now,
            },
        );
        Ok(id)
    }

    pub fn state(&self, id: T::Id) -> Option<DownlinkState<T::Ack>> {
        self.pushes.get(&id).map(|p| p.state.clone())
    }

    pub fn iter(&self) -> impl Iterator<Item = (T::Id, &Push<T>)> {
        self.pushes.iter().map(|(id, p)| (*id, p))
    }

    /// Deliveries due for a transmission at `now` (pending, attempt time reached).
    pub fn due(&self, now: Instant) -> Vec<T::Id> {
        self.pushes
            .iter()
            .filter(|(_, p)| p.state.is_pending() && p.next_attempt <= now)
            .map(|(id, _)| *id)
            .collect()
    }

    pub fn get(&self, id: T::Id) -> Option<&Push<T>> {
        self.pushes.get(&id)
    }

    /// A copy was sent: count it and schedule the next try.
    pub fn sent(&mut self, id: T::Id, now: Instant) -> Option<DownlinkState<T::Ack>> {
        let retry = self.retry;
        let p = self.pushes.get_mut(&id)?;
        p.attempts += 1;
        let factor = 1u32 << (p.attempts - 1).min(2);
        p.next_attempt = now + retry * factor;
        p.state = DownlinkState::Pending {
            attempts: p.attempts,
        };
        Some(p.state.clone())
    }

    /// No route to the target right now: look again later (or when it is heard).
    pub fn defer(&mut self, id: T::Id, now: Instant) {
        if let Some(p) = self.pushes.get_mut(&id) {
            p.next_attempt = now + self.retry;
        }
    }

    /// `node` was heard: deliveries waiting for a route to it are retried now.
    pub fn node_heard(&mut self, node: NodeId, now: Instant) {
        for p in self.pushes.values_mut() {
            if p.item.target() == node
                && p.attempts == 0
                && p.next_attempt > now
                && p.state.is_pending()
            {
                p.next_attempt = now;
            }
        }
    }

    /// An answer arrived: the matching pending delivery (newest first) is acknowledged,
    /// `Ok(None)` if none matches. `Err(id)`: the answer names pending delivery `id` but
    /// contradicts it ([`Downlink::confirmed_by`]: a parameter ack whose digest is not the
    /// signed body's); it is refused and `id` stays pending.
    #[allow(clippy::type_complexity)]
    pub fn on_ack(
        &mut self,
        ack: &T::Ack,
    ) -> Result<Option<(T::Id, DownlinkState<T::Ack>)>, T::Id> {
        let Some((id, p)) = self
            .pushes
            .iter_mut()
            .rev()
            .find(|(_, p)| p.state.is_pending() && p.item.answered_by(ack))
        else {
            return Ok(None);
        };
        if !p.item.confirmed_by(ack) {
            return Err(*id);
        }
        p.state = DownlinkState::Acknowledged(ack.clone());
        Ok(Some((*id, p.state.clone())))
    }

    /// Deadlines passed: those deliveries fail.
    pub fn expire(&mut self, now: Instant) -> Vec<(T::Id, DownlinkState<T::Ack>)> {
        let mut out = Vec::new();
        for (id, p) in self.pushes.iter_mut() {
            if p.state.is_pending() && p.deadline <= now {
                p.state = DownlinkState::Failed {
                    attempts: p.attempts,
                };
                out.push((*id, p.state.clone()));
            }
        }
        out
    }

    /// Next attempt or deadline of any pending delivery.
    pub fn next_timeout(&self) -> Option<Instant> {
        self.pushes
            .values()
            .filter(|p| p.state.is_pending())
            .map(|p| p.next_attempt.min(p.deadline))
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PushState;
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
            digest: borelink_params::digest(&set(node, version).body),
            outcome: ParamOutcome::Applied,
        }
    }

    #[test]
    fn lifecycle_retries_ack_and_deadline() {
        let s = Duration::from_secs(1);
        let mut p = Pushes::<ParamSet>::new(8, s * 10);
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
        assert_eq!(p.on_ack(&ack(4, 2)), Ok(None));
        let (id, st) = p.on_ack(&ack(4, 1)).unwrap().unwrap();
        assert_eq!(id, a);
        assert!(matches!(st, PushState::Acknowledged(_)));
        assert_eq!(p.on_ack(&ack(4, 1)), Ok(None), "duplicate ack ignored");
        // b fails at its deadline with its attempt count.
        let failed = p.expire(Instant::ZERO + s * 100);
        assert_eq!(failed, vec![(b, PushState::Failed { attempts: 1 })]);
        assert_eq!(p.next_timeout(), None);
    }

    /// Attack (a) of issue 11: an ack naming the pushed (node, sensor, triad, version) but
    /// carrying another body's digest (the node applied something else, or the ack is
    /// forged) is refused and the push stays pending; the right digest then acknowledges.
    #[test]
    fn a_param_ack_whose_digest_is_not_the_signed_sets_is_refused() {
        let s = Duration::from_secs(1);
        let mut p = Pushes::<ParamSet>::new(8, s);
        let a = p.start(Instant::ZERO, set(4, 1), s * 100).unwrap();
        p.sent(a, Instant::ZERO);
        let mut forged = ack(4, 1);
        forged.digest[0] ^= 1;
        assert_eq!(p.on_ack(&forged), Err(a));
        assert_eq!(p.state(a), Some(PushState::Pending { attempts: 1 }));
        assert_eq!(forged.outcome, ParamOutcome::Applied);
        let (id, st) = p.on_ack(&ack(4, 1)).unwrap().unwrap();
        assert_eq!((id, st.as_str()), (a, "applied"));
    }

    #[test]
    fn capacity_forgets_finished_first_and_refuses_when_all_pending() {
        let s = Duration::from_secs(1);
        let mut p = Pushes::<ParamSet>::new(2, s);
        let a = p.start(Instant::ZERO, set(4, 1), s * 100).unwrap();
        let _b = p.start(Instant::ZERO, set(5, 1), s * 100).unwrap();
        assert!(p.start(Instant::ZERO, set(6, 1), s * 100).is_err());
        p.on_ack(&ack(4, 1)).unwrap().unwrap();
        let c = p.start(Instant::ZERO, set(6, 1), s * 100).unwrap();
        assert!(p.state(a).is_none() && p.state(c).is_some());
    }

    #[test]
    fn commands_are_tracked_by_target_and_seq() {
        use crate::CommandState;
        use borelink_proto::{CommandBody, CommandOutcome, NodeCommand, SampleKind};
        let cmd = |target, seq| SignedCommand {
            body: CommandBody {
                target,
                seq,
                command: NodeCommand::SetOutput {
                    sensor: 0,
                    kind: SampleKind::Corrected,
                },
                key_id: [0; 8],
            },
            signature: Signature([0; 32], [0; 32]),
        };
        let s = Duration::from_secs(1);
        let mut p = Pushes::<SignedCommand>::new(4, s);
        let a = p.start(Instant::ZERO, cmd(3, 7), s * 10).unwrap();
        assert_eq!(a, CommandId(1));
        assert!(matches!(
            p.get(a).unwrap().item.message(),
            Message::Command(_)
        ));
        p.sent(a, Instant::ZERO);
        let ack = |node, seq| CommandAck {
            node,
            seq,
            outcome: CommandOutcome::Applied,
        };
        assert_eq!(p.on_ack(&ack(3, 6)), Ok(None));
        assert_eq!(p.on_ack(&ack(4, 7)), Ok(None));
        let (id, st) = p.on_ack(&ack(3, 7)).unwrap().unwrap();
        assert_eq!(id, a);
        assert_eq!(st.as_str(), "applied");
        let b = p.start(Instant::ZERO, cmd(3, 8), s * 10).unwrap();
        p.sent(b, Instant::ZERO);
        assert_eq!(
            p.expire(Instant::ZERO + s * 10),
            vec![(b, CommandState::Failed { attempts: 1 })]
        );
    }
}
