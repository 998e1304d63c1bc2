//! The store's writer thread: the only connection that writes. Fed by a bounded channel,
//! it groups samples into transactions committed every `batch_samples` samples or every
//! `batch_interval`, whichever comes first; every other record (status, losses, pushes,
//! acks) is committed before its reply is sent, or within `batch_interval` at the latest.
//!
//! This module owns the channel protocol ([`StoreMsg`]), the thread loop and the transaction
//! and savepoint discipline; what each record writes is in `ingest` (samples, losses),
//! `nodes` (node status, boot epochs, active parameter versions) and `pushes` (parameter
//! sets, pushes, acknowledgements).
//!
//! What is committed is reported per sample stream ([`super::durable`]), so that end-to-end
//! acks cover only stored samples. A write the disk refuses (`SQLITE_FULL`, an I/O error)
//! puts the writer in the *failing* state (logged once, `borelink_store_write_failing 1`):
//! samples and losses are then not written (they are asked for again, the nodes keep them)
//! except one probe after a backoff (0.1 s doubling to 5 s), committed at once; the first
//! probe that commits ends the state (logged once).

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use borelink_net::LostSamples;
use borelink_proto::{NodeId, NodeStatus, ParamAck, ParamSet, SampleBatch, Triad};
use rusqlite::Connection;
use tokio::sync::{mpsc, oneshot};

use super::calibrations::{CalibrationWrite, NewSession, SessionProgress};
use super::durable::{Durable, StreamKey, Tracker};
use super::{PushRecordState, StoreCounters, StoreError};

mod ingest;
mod nodes;
mod pushes;

use nodes::{load_active, load_node_epochs, ActiveMap};

/// One request to the writer thread.
#[derive(Debug)]
pub enum StoreMsg {
    /// Delivered samples; `received_ms` is the gateway's wall-clock receive time (Unix ms).
    Samples {
        batch: SampleBatch,
        received_ms: i64,
    },
    /// Samples declared lost for good.
    Loss { lost: LostSamples, at_ms: i64 },
    Status {
        status: NodeStatus,
        received_ms: i64,
    },
    /// A node heard for the first time, or with a new boot epoch.
    NodeSeen {
        node: NodeId,
        boot_epoch: u32,
        at_ms: i64,
    },
    /// Record a signed parameter set and a pending push of it; replies with the push id.
    NewPush {
        set: ParamSet,
        origin: super::PushOrigin,
        at_ms: i64,
        reply: oneshot::Sender<Result<i64, StoreError>>,
    },
    /// A push changed state.
    PushUpdate {
        push_id: i64,
        state: PushRecordState,
        attempts: u32,
        at_ms: i64,
    },
    /// An acknowledgement a node sent (applied or rejected).
    Ack { ack: ParamAck, at_ms: i64 },
    /// Calibration service: record a new session; replies with its id (committed first).
    NewCalibration {
        session: Box<NewSession>,
        progress: Box<SessionProgress>,
        reply: oneshot::Sender<Result<i64, StoreError>>,
    },
    /// Calibration service: a session's progress or a captured station.
    Calibration(Box<CalibrationWrite>),
    /// The last command seq allocated for `node`; committed before the reply.
    CommandSeq {
        node: NodeId,
        seq: u64,
        reply: oneshot::Sender<Result<(), StoreError>>,
    },
    /// Commit everything received so far, then reply.
    Flush {
        reply: oneshot::Sender<Result<(), StoreError>>,
    },
    /// Commit and stop the writer, even if other handles still exist (their later sends
    /// fail with `StoreError::Closed`).
    Close,
}

/// Writer tuning.
#[derive(Clone, Debug)]
pub struct WriterConfig {
    /// Commit after this many samples in the open transaction.
    pub batch_samples: usize,
    /// Commit an open transaction at the latest this long after it began.
    pub batch_interval: Duration,
    /// The check [`Store::open`](super::Store::open) runs before using the file.
    pub integrity_check: super::IntegrityCheck,
}

impl Default for WriterConfig {
    fn default() -> Self {
        WriterConfig {
            batch_samples: 10_000,
            batch_interval: Duration::from_millis(200),
            integrity_check: super::IntegrityCheck::default(),
        }
    }
}

/// First wait before retrying after a write the disk refused.
const FIRST_BACKOFF: Duration = Duration::from_millis(100);
/// Longest wait between retries while the disk refuses writes.
const MAX_BACKOFF: Duration = Duration::from_secs(5);

/// The failing state: since when, and when to try again.
#[derive(Debug)]
struct Failing {
    retry_at: Instant,
    backoff: Duration,
}

/// Whether `e` says the disk refused the write (full, I/O error, read-only), as opposed to a
/// record refused by content (which would never be written, however often retried).
fn is_storage_error(e: &StoreError) -> bool {
    use rusqlite::ErrorCode as C;
    match e {
        StoreError::Sql(rusqlite::Error::SqliteFailure(f, _)) => matches!(
            f.code,
            C::DiskFull | C::SystemIoFailure | C::ReadOnly | C::CannotOpen
        ),
        StoreError::Io(_) => true,
        _ => false,
    }
}

pub(super) struct Writer {
    conn: Connection,
    /// What each stream has committed (reported to the protocol loop).
    tracker: Tracker,
    durable: Arc<Durable>,
    failing: Option<Failing>,
    config: WriterConfig,
    counters: Arc<StoreCounters>,
    /// Samples in the open transaction (0 = no transaction open).
    in_tx: usize,
    tx_records: usize,
    tx_started: Option<Instant>,
    /// Active version per (node, sensor, triad), mirrored from `active_params`.
    active: ActiveMap,
    /// The node's boot epoch when each active version was recorded (this run only).
    active_epoch: HashMap<(NodeId, u8, Triad), u32>,
    /// Latest boot epoch seen per node (samples and status reports carry it).
    node_epoch: HashMap<NodeId, u32>,
}

impl Writer {
    pub(super) fn new(
        conn: Connection,
        config: WriterConfig,
        counters: Arc<StoreCounters>,
        durable: Arc<Durable>,
    ) -> Result<Self, StoreError> {
        let active = load_active(&conn)?;
        let node_epoch = load_node_epochs(&conn)?;
        Ok(Writer {
            conn,
            tracker: Tracker::default(),
            durable,
            failing: None,
            config,
            counters,
            in_tx: 0,
            tx_records: 0,
            tx_started: None,
            active,
            active_epoch: HashMap::new(),
            node_epoch,
        })
    }

    /// Runs until every sender is gone, then commits and returns.
    pub(super) fn run(mut self, mut rx: mpsc::Receiver<StoreMsg>) -> Result<(), StoreError> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .map_err(|e| StoreError::Thread(e.to_string()))?;
        loop {
            let msg = match self.tx_started {
                None => rx.blocking_recv(),
                Some(started) => {
                    let deadline = started + self.config.batch_interval;
                    let now = Instant::now();
                    if now >= deadline {
                        self.commit_logged();
                        continue;
                    }
                    match rt
                        .block_on(async { tokio::time::timeout(deadline - now, rx.recv()).await })
                    {
                        Ok(msg) => msg,
                        Err(_elapsed) => {
                            self.commit_logged();
                            continue;
                        }
                    }
                }
            };
            let Some(msg) = msg else { break };
            if matches!(msg, StoreMsg::Close) {
                break;
            }
            if let Err(e) = self.handle(msg) {
                // A commit failed: the open transaction is gone. Count it and keep serving.
                self.failed(&e);
                self.rollback();
            }
        }
        self.commit()
    }

    fn begin(&mut self) -> Result<(), StoreError> {
        if self.tx_started.is_none() {
            self.conn.execute_batch("BEGIN IMMEDIATE")?;
            self.tx_started = Some(Instant::now());
        }
        Ok(())
    }

    /// Commits the open transaction; on failure it is rolled back (and what it wrote asked
    /// for again) and the error returned.
    fn commit(&mut self) -> Result<(), StoreError> {
        if self.tx_started.is_some() {
            if let Err(e) = self.conn.execute_batch("COMMIT") {
                self.rollback();
                return Err(e.into());
            }
            self.tx_started = None;
            self.counters.commits.fetch_add(1, Ordering::Relaxed);
            if self.tracker.committed(&self.durable) {
                self.recovered();
            }
        }
        self.in_tx = 0;
        self.tx_records = 0;
        Ok(())
    }

    /// [`Writer::commit`], a failure counted and logged.
    fn commit_logged(&mut self) {
        if let Err(e) = self.commit() {
            self.failed(&e);
        }
    }

    fn rollback(&mut self) {
        if self.tx_started.take().is_some() {
            let _ = self.conn.execute_batch("ROLLBACK");
        }
        self.tracker.rolled_back(&self.durable);
        self.in_tx = 0;
        self.tx_records = 0;
    }

    /// A write failed: counted; a disk refusal enters (or prolongs) the failing state, logged
    /// once when it starts; any other error is logged.
    fn failed(&mut self, e: &StoreError) {
        self.counters.write_errors.fetch_add(1, Ordering::Relaxed);
        if !is_storage_error(e) {
            tracing::error!(error = %e, "store write failed");
            return;
        }
        self.counters
            .storage_failures
            .fetch_add(1, Ordering::Relaxed);
        let now = Instant::now();
        match &mut self.failing {
            Some(f) => {
                f.backoff = (f.backoff * 2).min(MAX_BACKOFF);
                f.retry_at = now + f.backoff;
            }
            None => {
                tracing::warn!(
                    error = %e,
                    "the store cannot write: nothing more is acknowledged to the nodes until it \
                     can (they keep their samples); retrying"
                );
                self.failing = Some(Failing {
                    retry_at: now + FIRST_BACKOFF,
                    backoff: FIRST_BACKOFF,
                });
                self.counters.set_failing(Some(e.to_string()));
            }
        }
    }

    /// A commit with samples or losses went through: the failing state, if any, is over.
    fn recovered(&mut self) {
        if self.failing.take().is_some() {
            tracing::info!("the store writes again; the nodes' resends fill in what was missed");
            self.counters.set_failing(None);
        }
    }

    /// Failing and not yet time to retry.
    fn holding_back(&self) -> bool {
        self.failing
            .as_ref()
            .is_some_and(|f| Instant::now() < f.retry_at)
    }

    /// Writes one item `[start, end)` of a sample stream (a batch or a loss) with `f`, unless
    /// an earlier item of the stream is missing or the writer is holding back: then it is
    /// left out and asked for again ([`super::durable`]).
    fn stream_item(
        &mut self,
        key: StreamKey,
        (start, end): (u32, u32),
        f: impl FnOnce(&mut Self) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        if self.holding_back() || !self.tracker.admits(key, start) {
            self.tracker.skipped(key, start, &self.durable);
            return Ok(());
        }
        let probing = self.failing.is_some();
        if let Err(e) = self.begin() {
            self.tracker.skipped(key, start, &self.durable);
            return Err(e);
        }
        self.conn.prepare_cached("SAVEPOINT msg")?.execute([])?;
        match f(self) {
            Ok(()) => {
                self.conn.prepare_cached("RELEASE msg")?.execute([])?;
                self.tracker.written(key, start, end);
            }
            Err(e) => {
                let storage = is_storage_error(&e);
                if storage {
                    self.tracker.skipped(key, start, &self.durable);
                } else {
                    // Refused by content: it would never be written; accounted as today.
                    tracing::error!(error = %e, "store write failed; record dropped");
                    self.tracker.written(key, start, end);
                }
                let undone = self.conn.execute_batch("ROLLBACK TO msg; RELEASE msg");
                self.active = load_active(&self.conn)?;
                self.active_epoch.clear();
                undone?;
                if storage {
                    self.failed(&e);
                    // Probe failed: give up this transaction now, not at its deadline.
                    self.rollback();
                    return Ok(());
                }
                self.counters.write_errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        if probing || self.in_tx >= self.config.batch_samples {
            self.commit()?;
        }
        Ok(())
    }

    /// Runs one message's statements inside a savepoint of the open transaction: if any of
    /// them fails, only that message is undone (and counted), never the rest of the batch.
    fn in_savepoint(
        &mut self,
        f: impl FnOnce(&mut Self) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        self.conn.prepare_cached("SAVEPOINT msg")?.execute([])?;
        match f(self) {
            Ok(()) => {
                self.conn.prepare_cached("RELEASE msg")?.execute([])?;
            }
            Err(e) => {
                self.failed(&e);
                self.conn.execute_batch("ROLLBACK TO msg; RELEASE msg")?;
                self.active = load_active(&self.conn)?;
                self.active_epoch.clear();
            }
        }
        Ok(())
    }

    /// Runs `f` in the open transaction and commits it before replying with its result; on
    /// failure the transaction is rolled back and the error is the reply.
    fn committed<T>(
        &mut self,
        reply: oneshot::Sender<Result<T, StoreError>>,
        f: impl FnOnce(&mut Self) -> Result<T, StoreError>,
    ) -> Result<(), StoreError> {
        self.begin()?;
        match f(self) {
            Ok(v) => {
                let _ = reply.send(self.commit().map(|()| v));
            }
            Err(e) => {
                self.rollback();
                let _ = reply.send(Err(e));
            }
        }
        Ok(())
    }

    fn handle(&mut self, msg: StoreMsg) -> Result<(), StoreError> {
        match msg {
            StoreMsg::Samples { batch, received_ms } => {
                let key = (batch.origin, batch.sensor, batch.boot_epoch);
                let n = u32::try_from(batch.samples.0.len()).unwrap_or(u32::MAX);
                let span = (batch.first_seq, batch.first_seq.saturating_add(n));
                self.stream_item(key, span, |w| w.insert_samples(&batch, received_ms))?;
            }
            StoreMsg::Loss { lost, at_ms } => {
                let key = (lost.origin, lost.sensor, lost.boot_epoch);
                let span = (lost.first_seq, lost.first_seq.saturating_add(lost.count));
                self.stream_item(key, span, |w| {
                    w.handle_record(StoreMsg::Loss { lost, at_ms })
                })?;
            }
            StoreMsg::Flush { reply } => {
                let r = self.commit();
                let failed = r.is_err();
                let _ = reply.send(r);
                if failed {
                    self.rollback();
                }
            }
            StoreMsg::NewPush {
                set,
                origin,
                at_ms,
                reply,
            } => {
                self.committed(reply, |w| w.insert_push(&set, &origin, at_ms))?;
            }
            StoreMsg::NewCalibration {
                session,
                progress,
                reply,
            } => {
                self.committed(reply, |w| {
                    super::calibrations::insert_session(&w.conn, &session, &progress)
                })?;
            }
            StoreMsg::CommandSeq { node, seq, reply } => {
                self.committed(reply, |w| super::commands::record(&w.conn, node, seq))?;
            }
            other => {
                self.begin()?;
                self.in_savepoint(|w| w.handle_record(other))?;
                // Records are rare; do not let one wait behind a large sample batch.
                self.tx_records += 1;
                if self.tx_records >= 64 {
                    self.commit()?;
                }
            }
        }
        Ok(())
    }

    fn handle_record(&mut self, msg: StoreMsg) -> Result<(), StoreError> {
        match msg {
            StoreMsg::Loss { lost, at_ms } => {
                let first = u64::from(lost.first_seq);
                let seqs = first..first + u64::from(lost.count);
                let LostSamples {
                    origin,
                    sensor,
                    boot_epoch,
                    reason,
                    ..
                } = lost;
                self.record_loss(origin, sensor, boot_epoch, seqs, reason, at_ms)?
            }
            StoreMsg::Status {
                status,
                received_ms,
            } => self.insert_status(&status, received_ms)?,
            StoreMsg::NodeSeen {
                node,
                boot_epoch,
                at_ms,
            } => self.node_seen(node, boot_epoch, at_ms)?,
            StoreMsg::PushUpdate {
                push_id,
                state,
                attempts,
                at_ms,
            } => self.update_push(push_id, &state, attempts, at_ms)?,
            StoreMsg::Ack { ack, at_ms } => self.insert_ack(&ack, at_ms)?,
            StoreMsg::Calibration(w) => super::calibrations::write(&self.conn, &w)?,
            StoreMsg::Samples { .. }
            | StoreMsg::Flush { .. }
            | StoreMsg::NewPush { .. }
            | StoreMsg::NewCalibration { .. }
            | StoreMsg::CommandSeq { .. }
            | StoreMsg::Close => {}
        }
        Ok(())
    }
}
