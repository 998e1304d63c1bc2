//! The store's writer thread: the only connection that writes. Fed by a bounded channel,
//! it groups samples into transactions committed every `batch_samples` samples or every
//! `batch_interval`, whichever comes first; every other record (status, losses, pushes,
//! acks) is committed before its reply is sent, or within `batch_interval` at the latest.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use borelink_net::LossReason;
use borelink_proto::{
    NodeId, NodeStatus, ParamAck, ParamOutcome, ParamSet, SampleBatch, SampleKind,
};
use rusqlite::{params, Connection, OptionalExtension};
use tokio::sync::{mpsc, oneshot};

use super::{
    loss_reason_name, reject_reason_name, triad_name, PushRecordState, StoreCounters, StoreError,
};

/// One request to the writer thread.
#[derive(Debug)]
pub enum StoreMsg {
    /// Delivered samples; `received_ms` is the gateway's wall-clock receive time (Unix ms).
    Samples {
        batch: SampleBatch,
        received_ms: i64,
    },
    /// Samples declared lost for good.
    Loss {
        origin: NodeId,
        sensor: u8,
        boot_epoch: u32,
        first_seq: u32,
        count: u32,
        reason: LossReason,
        at_ms: i64,
    },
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
}

impl Default for WriterConfig {
    fn default() -> Self {
        WriterConfig {
            batch_samples: 10_000,
            batch_interval: Duration::from_millis(200),
        }
    }
}

const INSERT_SAMPLE: &str = "INSERT OR IGNORE INTO samples (origin, sensor, boot_epoch, seq, \
    node_time_ms, gateway_time_ms, kind, ax, ay, az, gx, gy, gz, temp_c, \
    accel_params_version, gyro_params_version) \
    VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)";

const UPSERT_NODE_SEEN: &str = "INSERT INTO nodes (id, boot_epoch, first_seen_ms, last_seen_ms) \
    VALUES (?1, ?2, ?3, ?3) ON CONFLICT (id) DO UPDATE SET \
    boot_epoch = excluded.boot_epoch, last_seen_ms = MAX(last_seen_ms, excluded.last_seen_ms)";

type ActiveMap = HashMap<(NodeId, u8, &'static str), u64>;

fn load_active(conn: &Connection) -> Result<ActiveMap, StoreError> {
    let mut active = HashMap::new();
    let mut stmt = conn.prepare("SELECT node, sensor, triad, version FROM active_params")?;
    let rows = stmt.query_map([], |r| {
        Ok((
            r.get::<_, i64>(0)?,
            r.get::<_, i64>(1)?,
            r.get::<_, String>(2)?,
            r.get::<_, i64>(3)?,
        ))
    })?;
    for row in rows {
        let (node, sensor, triad, version) = row?;
        let triad = if triad == "gyro" { "gyro" } else { "accel" };
        active.insert((node as NodeId, sensor as u8, triad), version as u64);
    }
    Ok(active)
}

/// Each node's boot epoch as last stored (`nodes.boot_epoch`).
fn load_node_epochs(conn: &Connection) -> Result<HashMap<NodeId, u32>, StoreError> {
    let mut stmt = conn.prepare("SELECT id, boot_epoch FROM nodes WHERE boot_epoch IS NOT NULL")?;
    let rows = stmt.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))?;
    let mut out = HashMap::new();
    for row in rows {
        let (id, epoch) = row?;
        out.insert(id as NodeId, epoch as u32);
    }
    Ok(out)
}

pub(super) struct Writer {
    conn: Connection,
    config: WriterConfig,
    counters: Arc<StoreCounters>,
    /// Samples in the open transaction (0 = no transaction open).
    in_tx: usize,
    tx_records: usize,
    tx_started: Option<Instant>,
    /// Active version per (node, sensor, triad), mirrored from `active_params`.
    active: ActiveMap,
    /// The node's boot epoch when each active version was recorded (this run only).
    active_epoch: HashMap<(NodeId, u8, &'static str), u32>,
    /// Latest boot epoch seen per node (samples and status reports carry it).
    node_epoch: HashMap<NodeId, u32>,
}

impl Writer {
    pub(super) fn new(
        conn: Connection,
        config: WriterConfig,
        counters: Arc<StoreCounters>,
    ) -> Result<Self, StoreError> {
        let active = load_active(&conn)?;
        let node_epoch = load_node_epochs(&conn)?;
        Ok(Writer {
            conn,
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
                        self.commit()?;
                        continue;
                    }
                    match rt
                        .block_on(async { tokio::time::timeout(deadline - now, rx.recv()).await })
                    {
                        Ok(msg) => msg,
                        Err(_elapsed) => {
                            self.commit()?;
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
                tracing::error!(error = %e, "store commit failed");
                self.counters.write_errors.fetch_add(1, Ordering::Relaxed);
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

    fn commit(&mut self) -> Result<(), StoreError> {
        if self.tx_started.take().is_some() {
            self.conn.execute_batch("COMMIT")?;
            self.counters.commits.fetch_add(1, Ordering::Relaxed);
        }
        self.in_tx = 0;
        self.tx_records = 0;
        Ok(())
    }

    fn rollback(&mut self) {
        if self.tx_started.take().is_some() {
            let _ = self.conn.execute_batch("ROLLBACK");
        }
        self.in_tx = 0;
        self.tx_records = 0;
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
                tracing::error!(error = %e, "store write failed; record dropped");
                self.counters.write_errors.fetch_add(1, Ordering::Relaxed);
                self.conn.execute_batch("ROLLBACK TO msg; RELEASE msg")?;
                self.active = load_active(&self.conn)?;
                self.active_epoch.clear();
            }
        }
        Ok(())
    }

    fn handle(&mut self, msg: StoreMsg) -> Result<(), StoreError> {
        match msg {
            StoreMsg::Samples { batch, received_ms } => {
                self.begin()?;
                self.in_savepoint(|w| w.insert_samples(&batch, received_ms))?;
                if self.in_tx >= self.config.batch_samples {
                    self.commit()?;
                }
            }
            StoreMsg::Flush { reply } => {
                let r = self.commit();
                let failed = r.is_err();
                let _ = reply.send(r);
                if failed {
                    self.rollback();
                }
            }
            StoreMsg::NewPush { set, at_ms, reply } => {
                self.begin()?;
                match self.insert_push(&set, at_ms) {
                    Ok(id) => {
                        let r = self.commit().map(|()| id);
                        let _ = reply.send(r);
                    }
                    Err(e) => {
                        self.rollback();
                        let _ = reply.send(Err(e));
                    }
                }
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
            StoreMsg::Loss {
                origin,
                sensor,
                boot_epoch,
                first_seq,
                count,
                reason,
                at_ms,
            } => {
                self.conn
                    .prepare_cached(UPSERT_NODE_SEEN)?
                    .execute(params![origin, boot_epoch, at_ms])?;
                // A restarted gateway's protocol machine starts without stream state, so it can
                // declare "gone" samples that an earlier run stored, or gaps an earlier run
                // already recorded: record only the runs of sequence numbers that are neither
                // in `samples` nor in `losses` (so every loss is counted once, all time).
                let end = u64::from(first_seq) + u64::from(count);
                let mut covered: Vec<(u64, u64)> = self
                    .conn
                    .prepare_cached(
                        "SELECT first_seq, first_seq + count FROM losses WHERE origin = ?1 AND sensor = ?2 \
                         AND boot_epoch = ?3 AND first_seq < ?5 AND first_seq + count > ?4",
                    )?
                    .query_map(params![origin, sensor, boot_epoch, first_seq, end], |r| {
                        Ok((r.get::<_, i64>(0)?.max(0) as u64, r.get::<_, i64>(1)?.max(0) as u64))
                    })?
                    .collect::<Result<_, _>>()?;
                {
                    let mut stmt = self.conn.prepare_cached(
                        "SELECT seq FROM samples WHERE origin = ?1 AND sensor = ?2 AND boot_epoch = ?3 \
                         AND seq >= ?4 AND seq < ?5 ORDER BY seq",
                    )?;
                    let seqs = stmt
                        .query_map(params![origin, sensor, boot_epoch, first_seq, end], |r| {
                            r.get::<_, i64>(0)
                        })?;
                    // Consecutive stored seqs as one run each.
                    let mut run: Option<(u64, u64)> = None;
                    for seq in seqs {
                        let seq = seq?.max(0) as u64;
                        run = match run {
                            Some((a, b)) if seq == b => Some((a, b + 1)),
                            Some(r) => {
                                covered.push(r);
                                Some((seq, seq + 1))
                            }
                            None => Some((seq, seq + 1)),
                        };
                    }
                    covered.extend(run);
                }
                let runs = uncovered_runs(u64::from(first_seq), end, covered);
                for (first, n) in runs {
                    self.conn
                        .prepare_cached(
                            "INSERT INTO losses (origin, sensor, boot_epoch, first_seq, count, reason, recorded_ms) \
                             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                        )?
                        .execute(params![origin, sensor, boot_epoch, first, n, loss_reason_name(reason), at_ms])?;
                    self.counters.samples_lost.fetch_add(n, Ordering::Relaxed);
                    tracing::warn!(
                        origin,
                        sensor,
                        boot_epoch,
                        first_seq = first,
                        count = n,
                        ?reason,
                        "samples lost"
                    );
                }
            }
            StoreMsg::Status {
                status,
                received_ms,
            } => self.insert_status(&status, received_ms)?,
            StoreMsg::NodeSeen {
                node,
                boot_epoch,
                at_ms,
            } => {
                self.node_epoch.insert(node, boot_epoch);
                self.conn
                    .prepare_cached(UPSERT_NODE_SEEN)?
                    .execute(params![node, boot_epoch, at_ms])?;
            }
            StoreMsg::PushUpdate {
                push_id,
                state,
                attempts,
                at_ms,
            } => {
                let (name, reason) = state.parts();
                let finished = if state.is_final() { Some(at_ms) } else { None };
                self.conn
                    .prepare_cached(
                        "UPDATE pushes SET state = ?2, reason = ?3, attempts = MAX(attempts, ?4), updated_ms = ?5, \
                         finished_ms = COALESCE(finished_ms, ?6) WHERE id = ?1 AND state = 'pending'",
                    )?
                    .execute(params![push_id, name, reason, attempts, at_ms, finished])?;
            }
            StoreMsg::Ack { ack, at_ms } => self.insert_ack(&ack, at_ms)?,
            StoreMsg::Samples { .. }
            | StoreMsg::Flush { .. }
            | StoreMsg::NewPush { .. }
            | StoreMsg::Close => {}
        }
        Ok(())
    }

    fn insert_samples(&mut self, batch: &SampleBatch, received_ms: i64) -> Result<(), StoreError> {
        let kind = match batch.kind {
            SampleKind::Raw => "raw",
            SampleKind::Corrected => "corrected",
        };
        let n = batch.samples.0.len();
        let mut stored = 0u64;
        {
            let mut stmt = self.conn.prepare_cached(INSERT_SAMPLE)?;
            for (i, q) in batch.samples.0.iter().enumerate() {
                let p = crate::units::dequantise(q);
                let seq = u64::from(batch.first_seq) + i as u64;
                let t =
                    batch.timestamp_ms as i64 + crate::units::sample_offset_ms(i, batch.rate_hz);
                stored += stmt.execute(params![
                    batch.origin,
                    batch.sensor,
                    batch.boot_epoch,
                    seq as i64,
                    t,
                    received_ms,
                    kind,
                    p.accel[0],
                    p.accel[1],
                    p.accel[2],
                    p.gyro[0],
                    p.gyro[1],
                    p.gyro[2],
                    p.temp_c,
                    batch.accel_params_version as i64,
                    batch.gyro_params_version as i64,
                ])? as u64;
            }
        }
        let dup = n as u64 - stored;
        self.conn
            .prepare_cached(
                "INSERT INTO nodes (id, boot_epoch, first_seen_ms, last_seen_ms, rate_hz, samples_stored, duplicates) \
                 VALUES (?1, ?2, ?3, ?3, ?4, ?5, ?6) ON CONFLICT (id) DO UPDATE SET \
                 last_seen_ms = MAX(last_seen_ms, excluded.last_seen_ms), rate_hz = excluded.rate_hz, \
                 samples_stored = samples_stored + excluded.samples_stored, duplicates = duplicates + excluded.duplicates",
            )?
            .execute(params![batch.origin, batch.boot_epoch, received_ms, batch.rate_hz, stored as i64, dup as i64])?;
        self.in_tx += n;
        self.counters
            .samples_stored
            .fetch_add(stored, Ordering::Relaxed);
        self.counters.duplicates.fetch_add(dup, Ordering::Relaxed);
        let (o, s) = (batch.origin, batch.sensor);
        let epoch = self.seen_epoch(o, batch.boot_epoch);
        self.activate(
            o,
            s,
            "accel",
            batch.accel_params_version,
            received_ms,
            "samples",
            epoch,
        )?;
        self.activate(
            o,
            s,
            "gyro",
            batch.gyro_params_version,
            received_ms,
            "samples",
            epoch,
        )?;
        Ok(())
    }

    /// Notes `node`'s boot epoch from a sample batch or status report and returns it.
    fn seen_epoch(&mut self, node: NodeId, epoch: u32) -> Option<u32> {
        self.node_epoch.insert(node, epoch);
        Some(epoch)
    }

    /// Records that `version` is active at (node, sensor, triad) if that is news. `epoch`
    /// is the node's boot epoch the report belongs to (an ack: the latest one seen).
    #[allow(clippy::too_many_arguments)]
    fn activate(
        &mut self,
        node: NodeId,
        sensor: u8,
        triad: &'static str,
        version: u64,
        at_ms: i64,
        source: &str,
        epoch: Option<u32>,
    ) -> Result<(), StoreError> {
        let key = (node, sensor, triad);
        match self.active.get(&key) {
            Some(&v) if v == version => return Ok(()),
            // Samples may be old ones resent after a route repair: they only ever move the
            // active version forward.
            Some(&v) if source == "samples" && version < v => return Ok(()),
            // A node applies only versions above its active one and keeps them across
            // restarts, so within one boot its version never goes down: a status report
            // naming a lower version than one recorded in the same boot epoch was built
            // before that (it overtook nothing; an ack or newer report overtook it on the
            // way up). A lower version from another boot is the node's word (its store was
            // reset) and is recorded.
            Some(&v)
                if source == "status"
                    && version < v
                    && epoch.is_some()
                    && self.active_epoch.get(&key) == epoch.as_ref() =>
            {
                return Ok(())
            }
            None if version == 0 => return Ok(()),
            _ => {}
        }
        self.conn
            .prepare_cached(
                "INSERT INTO active_params (node, sensor, triad, version, since_ms, source) VALUES (?1, ?2, ?3, ?4, ?5, ?6) \
                 ON CONFLICT (node, sensor, triad) DO UPDATE SET version = excluded.version, \
                 since_ms = excluded.since_ms, source = excluded.source",
            )?
            .execute(params![node, sensor, triad, version as i64, at_ms, source])?;
        self.conn
            .prepare_cached(
                "INSERT INTO param_activations (node, sensor, triad, version, since_ms, source) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?
            .execute(params![node, sensor, triad, version as i64, at_ms, source])?;
        self.active.insert(key, version);
        match epoch {
            Some(e) => self.active_epoch.insert(key, e),
            None => self.active_epoch.remove(&key),
        };
        Ok(())
    }

    fn insert_status(&mut self, st: &NodeStatus, at_ms: i64) -> Result<(), StoreError> {
        let sensors =
            serde_json::to_string(&st.sensors).map_err(|e| StoreError::Encode(e.to_string()))?;
        self.conn
            .prepare_cached(
                "INSERT INTO status_snapshots (node, received_ms, boot_epoch, uptime_s, parent, rank, hops, \
                 link_quality, queue_bytes, frames_dropped, sensors_json) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
            )?
            .execute(params![
                st.node,
                at_ms,
                st.boot_epoch,
                st.uptime_s,
                st.parent,
                st.rank,
                st.hops,
                st.parent_link_quality,
                st.queue_bytes,
                st.frames_dropped,
                sensors
            ])?;
        self.conn
            .prepare_cached(
                "INSERT INTO nodes (id, boot_epoch, first_seen_ms, last_seen_ms, parent, rank, hops, link_quality, \
                 uptime_s, queue_bytes, frames_dropped) VALUES (?1, ?2, ?3, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10) \
                 ON CONFLICT (id) DO UPDATE SET boot_epoch = excluded.boot_epoch, \
                 last_seen_ms = MAX(last_seen_ms, excluded.last_seen_ms), parent = excluded.parent, \
                 rank = excluded.rank, hops = excluded.hops, link_quality = excluded.link_quality, \
                 uptime_s = excluded.uptime_s, queue_bytes = excluded.queue_bytes, frames_dropped = excluded.frames_dropped",
            )?
            .execute(params![
                st.node,
                st.boot_epoch,
                at_ms,
                st.parent,
                st.rank,
                st.hops,
                st.parent_link_quality,
                st.uptime_s,
                st.queue_bytes,
                st.frames_dropped
            ])?;
        super::limits::record(&self.conn, st, at_ms)?;
        let epoch = self.seen_epoch(st.node, st.boot_epoch);
        for s in &st.sensors {
            self.activate(
                st.node,
                s.sensor,
                "accel",
                s.accel_params_version,
                at_ms,
                "status",
                epoch,
            )?;
            self.activate(
                st.node,
                s.sensor,
                "gyro",
                s.gyro_params_version,
                at_ms,
                "status",
                epoch,
            )?;
        }
        Ok(())
    }

    fn insert_push(&mut self, set: &ParamSet, at_ms: i64) -> Result<i64, StoreError> {
        let b = &set.body;
        let triad = triad_name(b.triad);
        let params_json = serde_json::json!({
            "m": b.m, "b": b.b, "m_per_c": b.m_per_c, "b_per_c": b.b_per_c, "ref_temp_c": b.ref_temp_c,
        })
        .to_string();
        let mut sig = Vec::with_capacity(64);
        sig.extend_from_slice(&set.signature.0);
        sig.extend_from_slice(&set.signature.1);
        let digest = borelink_keys::digest(b);
        let existing: Option<i64> = self
            .conn
            .prepare_cached("SELECT id FROM param_sets WHERE target = ?1 AND sensor = ?2 AND triad = ?3 AND version = ?4")?
            .query_row(params![b.target, b.sensor, triad, b.version as i64], |r| r.get(0))
            .optional()?;
        if existing.is_some() {
            return Err(StoreError::VersionExists { version: b.version });
        }
        self.conn
            .prepare_cached(
                "INSERT INTO param_sets (target, sensor, triad, version, params_json, key_id, signature, digest, created_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            )?
            .execute(params![
                b.target,
                b.sensor,
                triad,
                b.version as i64,
                params_json,
                borelink_keys::hex(&b.key_id),
                sig,
                digest.to_vec(),
                at_ms
            ])?;
        let set_id = self.conn.last_insert_rowid();
        self.conn
            .prepare_cached(
                "INSERT INTO pushes (param_set_id, target, sensor, triad, version, state, attempts, created_ms, updated_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, 'pending', 0, ?6, ?6)",
            )?
            .execute(params![set_id, b.target, b.sensor, triad, b.version as i64, at_ms])?;
        Ok(self.conn.last_insert_rowid())
    }

    fn insert_ack(&mut self, ack: &ParamAck, at_ms: i64) -> Result<(), StoreError> {
        let triad = triad_name(ack.triad);
        let (outcome, reason) = match ack.outcome {
            ParamOutcome::Applied => ("applied", None),
            ParamOutcome::Rejected(r) => ("rejected", Some(reject_reason_name(r))),
        };
        self.conn
            .prepare_cached(
                "INSERT INTO param_acks (node, sensor, triad, version, digest, outcome, reason, received_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )?
            .execute(params![ack.node, ack.sensor, triad, ack.version as i64, ack.digest.to_vec(), outcome, reason, at_ms])?;
        if ack.outcome == ParamOutcome::Applied {
            let epoch = self.node_epoch.get(&ack.node).copied();
            self.activate(
                ack.node,
                ack.sensor,
                triad,
                ack.version,
                at_ms,
                "ack",
                epoch,
            )?;
        }
        Ok(())
    }
}

/// The runs `(first, count)` of `[from, to)` outside every interval of `covered`.
fn uncovered_runs(from: u64, to: u64, mut covered: Vec<(u64, u64)>) -> Vec<(u64, u64)> {
    covered.sort_unstable();
    let mut runs = Vec::new();
    let mut next = from;
    for (a, b) in covered {
        if a > next {
            runs.push((next, a.min(to) - next));
        }
        next = next.max(b);
        if next >= to {
            return runs;
        }
    }
    if to > next {
        runs.push((next, to - next));
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::uncovered_runs;

    #[test]
    fn uncovered_runs_skip_overlapping_and_nested_intervals() {
        assert_eq!(uncovered_runs(0, 10, vec![]), vec![(0, 10)]);
        assert_eq!(
            uncovered_runs(0, 25, vec![(15, 20), (0, 10), (3, 5)]),
            vec![(10, 5), (20, 5)]
        );
        assert_eq!(uncovered_runs(5, 10, vec![(0, 7), (6, 12)]), vec![]);
        assert_eq!(uncovered_runs(5, 10, vec![(8, 30)]), vec![(5, 3)]);
        assert_eq!(uncovered_runs(5, 10, vec![(12, 30)]), vec![(5, 5)]);
    }
}
