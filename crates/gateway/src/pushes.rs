//! The runtime's table of pushes in flight: which protocol-machine push (`PushId`, new every
//! run) carries which stored push (the id `GET /api/v1/pushes/{id}` answers for), and the
//! resumption of pushes a previous run left pending.
//!
//! After a restart the protocol machine knows nothing of earlier pushes. Each push still
//! `pending` in the database is either resumed (its stored signed set handed to the machine
//! again under the same stored id; the deadline counts from the push's creation, so it only
//! gets what is left of it) or, if its deadline passed while the gateway was down, failed with
//! that reason. The machine always gives a push its full configured deadline, so for resumed
//! pushes this table enforces the remaining one itself ([`PushTable::expire`]).

use std::collections::HashMap;
use std::time::Duration;

use borelink_net::{PushId, PushState};
use borelink_proto::{ParamAck, ParamOutcome, ParamSet};
use tokio::time::Instant;

use crate::store::{PendingPush, PushRecordState};

/// Reason stored for a push whose deadline passed while the gateway was not running.
pub const DEADLINE_PASSED_WHILE_DOWN: &str =
    "deadline passed while the gateway was down (not resumed after the restart)";

/// What to do with the pushes a previous run left pending.
#[derive(Debug, Default, PartialEq)]
pub struct ResumePlan {
    /// To hand to the protocol machine again.
    pub resume: Vec<Resume>,
    /// To mark failed now: (store push id, attempts so far, reason).
    pub fail: Vec<(i64, u32, String)>,
}

/// One push to resume.
#[derive(Debug, PartialEq)]
pub struct Resume {
    pub push_id: i64,
    pub set: ParamSet,
    pub attempts: u32,
    /// What is left of its deadline.
    pub remaining: Duration,
}

/// Sorts the pending pushes at `now_ms` (Unix ms) for a configured `deadline`.
pub fn plan_resume(pending: Vec<PendingPush>, now_ms: i64, deadline: Duration) -> ResumePlan {
    let mut plan = ResumePlan::default();
    let deadline_ms = i64::try_from(deadline.as_millis()).unwrap_or(i64::MAX);
    for p in pending {
        let set = match p.set {
            Ok(set) => set,
            Err(e) => {
                let reason = format!("the stored parameter set cannot be resent: {e}");
                plan.fail.push((p.push_id, p.attempts, reason));
                continue;
            }
        };
        let due_ms = p.created_ms.saturating_add(deadline_ms);
        if due_ms <= now_ms {
            plan.fail
                .push((p.push_id, p.attempts, DEADLINE_PASSED_WHILE_DOWN.into()));
            continue;
        }
        // A clock that went backwards cannot extend a push beyond its configured deadline.
        let left = Duration::from_millis((due_ms - now_ms) as u64).min(deadline);
        plan.resume.push(Resume {
            push_id: p.push_id,
            set,
            attempts: p.attempts,
            remaining: left,
        });
    }
    plan
}

#[derive(Clone, Debug)]
struct Tracked {
    push_id: i64,
    /// Attempts recorded by earlier runs (added to the machine's count).
    attempts_base: u32,
    /// Latest attempt count seen (base included).
    attempts: u32,
    /// The gateway-enforced deadline of a resumed push.
    deadline: Option<Instant>,
    /// Failed here at its deadline; the machine may still report on it.
    expired: bool,
}

/// What a machine push update means for the store.
#[derive(Clone, Debug, PartialEq)]
pub enum Update {
    /// Record this state for the stored push (and the ack, if any, first).
    Record {
        push_id: i64,
        state: PushRecordState,
        attempts: u32,
        ack: Option<ParamAck>,
    },
    /// The push already failed at its deadline here, but the node answered after all: store
    /// the ack (what the node did), leave the push failed.
    LateAck(ParamAck),
    /// Nothing to record.
    Ignore,
    /// Not a push this run started.
    Unknown,
}

/// Machine push id -> stored push.
#[derive(Debug, Default)]
pub struct PushTable {
    pushes: HashMap<PushId, Tracked>,
}

impl PushTable {
    /// A push started by this run through the API.
    pub fn started(&mut self, id: PushId, push_id: i64) {
        self.insert(id, push_id, 0, None);
    }

    /// A push resumed from a previous run, due to fail at `deadline`.
    pub fn resumed(&mut self, id: PushId, push_id: i64, attempts: u32, deadline: Instant) {
        self.insert(id, push_id, attempts, Some(deadline));
    }

    fn insert(&mut self, id: PushId, push_id: i64, base: u32, deadline: Option<Instant>) {
        self.pushes.insert(
            id,
            Tracked {
                push_id,
                attempts_base: base,
                attempts: base,
                deadline,
                expired: false,
            },
        );
    }

    /// Pushes tracked (live or expired here and still known to the machine).
    pub fn len(&self) -> usize {
        self.pushes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pushes.is_empty()
    }

    /// The earliest gateway-enforced deadline still to come.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.pushes
            .values()
            .filter(|t| !t.expired)
            .filter_map(|t| t.deadline)
            .min()
    }

    /// Resumed pushes whose deadline is reached at `now` fail: (store id, attempts).
    pub fn expire(&mut self, now: Instant) -> Vec<(i64, u32)> {
        let mut out = Vec::new();
        for t in self.pushes.values_mut() {
            if !t.expired && t.deadline.is_some_and(|d| d <= now) {
                t.expired = true;
                out.push((t.push_id, t.attempts));
            }
        }
        out.sort_unstable();
        out
    }

    /// The machine reported `state` for push `id`.
    pub fn update(&mut self, id: PushId, state: &PushState) -> Update {
        let Some(t) = self.pushes.get_mut(&id) else {
            return Update::Unknown;
        };
        let push_id = t.push_id;
        match state {
            PushState::Pending { attempts } => {
                t.attempts = t.attempts_base.saturating_add(*attempts);
                if t.expired {
                    return Update::Ignore;
                }
                Update::Record {
                    push_id,
                    state: PushRecordState::Pending,
                    attempts: t.attempts,
                    ack: None,
                }
            }
            PushState::Failed { attempts } => {
                let (expired, total) = (t.expired, t.attempts_base.saturating_add(*attempts));
                self.pushes.remove(&id);
                if expired {
                    return Update::Ignore;
                }
                Update::Record {
                    push_id,
                    state: PushRecordState::Failed,
                    attempts: total,
                    ack: None,
                }
            }
            PushState::Acknowledged(ack) => {
                let (expired, attempts) = (t.expired, t.attempts);
                self.pushes.remove(&id);
                if expired {
                    return Update::LateAck(ack.clone());
                }
                let state = match ack.outcome {
                    ParamOutcome::Applied => PushRecordState::Applied,
                    ParamOutcome::Rejected(r) => PushRecordState::Rejected(r),
                };
                Update::Record {
                    push_id,
                    state,
                    attempts,
                    ack: Some(ack.clone()),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{ParamBody, Signature, Triad};

    fn set(version: u64) -> ParamSet {
        ParamSet {
            body: ParamBody {
                target: 3,
                sensor: 0,
                triad: Triad::Accel,
                version,
                m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                b: [0.0; 3],
                m_per_c: [[0.0; 3]; 3],
                b_per_c: [0.0; 3],
                ref_temp_c: 25.0,
                key_id: [1; 8],
            },
            signature: Signature([2; 32], [3; 32]),
        }
    }

    fn pending(push_id: i64, created_ms: i64, set: Result<ParamSet, String>) -> PendingPush {
        PendingPush {
            push_id,
            created_ms,
            attempts: 2,
            set,
        }
    }

    fn ack(version: u64) -> ParamAck {
        ParamAck {
            node: 3,
            sensor: 0,
            triad: Triad::Accel,
            version,
            digest: [0; 16],
            outcome: ParamOutcome::Applied,
        }
    }

    #[test]
    fn plan_resumes_with_the_remaining_deadline_and_fails_the_expired() {
        let d = Duration::from_secs(60);
        let now = 1_000_000;
        let plan = plan_resume(
            vec![
                pending(1, now - 10_000, Ok(set(1))),
                pending(2, now - 60_000, Ok(set(2))),
                pending(3, now - 5_000, Err("bad triad".into())),
                pending(4, now + 3_600_000, Ok(set(4))),
            ],
            now,
            d,
        );
        assert_eq!(
            plan.resume,
            vec![
                Resume {
                    push_id: 1,
                    set: set(1),
                    attempts: 2,
                    remaining: Duration::from_secs(50),
                },
                // Created "in the future" (clock stepped back): never more than the deadline.
                Resume {
                    push_id: 4,
                    set: set(4),
                    attempts: 2,
                    remaining: d,
                },
            ]
        );
        assert_eq!(plan.fail.len(), 2);
        assert_eq!(plan.fail[0], (2, 2, DEADLINE_PASSED_WHILE_DOWN.to_string()));
        assert_eq!(plan.fail[1].0, 3);
        assert!(plan.fail[1].2.contains("bad triad"), "{:?}", plan.fail[1]);
    }

    #[test]
    fn resumed_push_keeps_its_id_adds_attempts_and_completes() {
        let mut t = PushTable::default();
        let at = Instant::now() + Duration::from_secs(50);
        t.resumed(PushId(1), 42, 2, at);
        assert_eq!(t.next_deadline(), Some(at));
        assert_eq!(
            t.update(PushId(1), &PushState::Pending { attempts: 1 }),
            Update::Record {
                push_id: 42,
                state: PushRecordState::Pending,
                attempts: 3,
                ack: None
            }
        );
        assert_eq!(
            t.update(PushId(1), &PushState::Acknowledged(ack(1))),
            Update::Record {
                push_id: 42,
                state: PushRecordState::Applied,
                attempts: 3,
                ack: Some(ack(1))
            }
        );
        assert!(t.is_empty());
        assert_eq!(
            t.update(PushId(1), &PushState::Pending { attempts: 2 }),
            Update::Unknown
        );
    }

    #[test]
    fn resumed_push_fails_at_its_own_deadline_and_later_reports_are_quiet() {
        let mut t = PushTable::default();
        let start = Instant::now();
        t.resumed(PushId(7), 9, 0, start + Duration::from_secs(5));
        t.started(PushId(8), 10);
        assert!(t.expire(start + Duration::from_secs(4)).is_empty());
        t.update(PushId(7), &PushState::Pending { attempts: 4 });
        assert_eq!(t.expire(start + Duration::from_secs(5)), vec![(9, 4)]);
        assert!(t.expire(start + Duration::from_secs(6)).is_empty(), "once");
        assert_eq!(
            t.next_deadline(),
            None,
            "API pushes have the machine's deadline"
        );
        assert_eq!(
            t.update(PushId(7), &PushState::Pending { attempts: 5 }),
            Update::Ignore
        );
        assert_eq!(
            t.update(PushId(7), &PushState::Acknowledged(ack(1))),
            Update::LateAck(ack(1))
        );
        // The machine's own failure of an API push is recorded.
        assert_eq!(
            t.update(PushId(8), &PushState::Failed { attempts: 3 }),
            Update::Record {
                push_id: 10,
                state: PushRecordState::Failed,
                attempts: 3,
                ack: None
            }
        );
        assert!(t.is_empty());
    }
}
