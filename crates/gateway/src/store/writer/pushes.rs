//! Parameter sets and their pushes as the writer records them: a signed set and its pending
//! push (`param_sets`, `pushes`), push state changes, and the acknowledgements nodes send
//! (`param_acks`; an applied one also moves the active version).

use borelink_proto::{ParamAck, ParamOutcome, ParamSet};
use rusqlite::{params, OptionalExtension};

use super::Writer;
use crate::store::{sql_int, PushOrigin, PushRecordState, StoreError};
use borelink_net::PushState;

impl Writer {
    pub(super) fn insert_push(
        &mut self,
        set: &ParamSet,
        origin: &PushOrigin,
        at_ms: i64,
    ) -> Result<i64, StoreError> {
        let b = &set.body;
        let triad = b.triad.as_str();
        let params_json = serde_json::json!({
            "m": b.m, "b": b.b, "m_per_c": b.m_per_c, "b_per_c": b.b_per_c, "ref_temp_c": b.ref_temp_c,
        })
        .to_string();
        let mut sig = Vec::with_capacity(64);
        sig.extend_from_slice(&set.signature.0);
        sig.extend_from_slice(&set.signature.1);
        let digest = borelink_keys::digest(b);
        let version = sql_int("parameter set version", b.version)?;
        let rollback_of = origin
            .rollback_of
            .map(|v| sql_int("rolled back version", v))
            .transpose()?;
        let existing: Option<i64> = self
            .conn
            .prepare_cached("SELECT id FROM param_sets WHERE target = ?1 AND sensor = ?2 AND triad = ?3 AND version = ?4")?
            .query_row(params![b.target, b.sensor, triad, version], |r| r.get(0))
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
                version,
                params_json,
                borelink_keys::hex(&b.key_id),
                sig,
                digest.to_vec(),
                at_ms
            ])?;
        let set_id = self.conn.last_insert_rowid();
        self.conn
            .prepare_cached(
                "INSERT INTO pushes (param_set_id, target, sensor, triad, version, state, attempts, created_ms, updated_ms, pushed_by, rollback_of) \
                 VALUES (?1, ?2, ?3, ?4, ?5, 'pending', 0, ?6, ?6, ?7, ?8)",
            )?
            .execute(params![
                set_id,
                b.target,
                b.sensor,
                triad,
                version,
                at_ms,
                origin.pushed_by,
                rollback_of
            ])?;
        Ok(self.conn.last_insert_rowid())
    }

    /// A push changed state; a final state is never left again (only `pending` rows move).
    pub(super) fn update_push(
        &mut self,
        push_id: i64,
        state: &PushRecordState,
        attempts: u32,
        at_ms: i64,
    ) -> Result<(), StoreError> {
        let (name, reason) = state.parts();
        let finished = if state.is_final() { Some(at_ms) } else { None };
        self.conn
            .prepare_cached(
                "UPDATE pushes SET state = ?2, reason = ?3, attempts = MAX(attempts, ?4), updated_ms = ?5, \
                 finished_ms = COALESCE(finished_ms, ?6) WHERE id = ?1 AND state = 'pending'",
            )?
            .execute(params![push_id, name, reason, attempts, at_ms, finished])?;
        Ok(())
    }

    pub(super) fn insert_ack(&mut self, ack: &ParamAck, at_ms: i64) -> Result<(), StoreError> {
        let triad = ack.triad.as_str();
        let version = sql_int("acknowledged version", ack.version)?;
        let (outcome, reason) = match ack.outcome {
            ParamOutcome::Applied => (PushState::APPLIED, None),
            ParamOutcome::Rejected(r) => (PushState::REJECTED, Some(r.as_str())),
        };
        self.conn
            .prepare_cached(
                "INSERT INTO param_acks (node, sensor, triad, version, digest, outcome, reason, received_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )?
            .execute(params![ack.node, ack.sensor, triad, version, ack.digest.to_vec(), outcome, reason, at_ms])?;
        if ack.outcome == ParamOutcome::Applied {
            let epoch = self.node_epoch.get(&ack.node).copied();
            self.activate(
                ack.node,
                ack.sensor,
                ack.triad,
                ack.version,
                at_ms,
                "ack",
                epoch,
            )?;
        }
        Ok(())
    }
}
