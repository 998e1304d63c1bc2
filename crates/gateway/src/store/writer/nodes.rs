//! What the writer knows of each node: first/last seen and boot epoch (`nodes`), status
//! snapshots, and the active parameter version per (node, sensor, triad) with its history
//! (`active_params`, `param_activations`), moved only by news from samples, status and acks.

use std::collections::HashMap;

use borelink_proto::{NodeId, NodeStatus, Triad};
use rusqlite::{params, Connection};

use super::Writer;
use crate::store::{sql_int, StoreError};

pub(super) const UPSERT_NODE_SEEN: &str =
    "INSERT INTO nodes (id, boot_epoch, first_seen_ms, last_seen_ms) \
    VALUES (?1, ?2, ?3, ?3) ON CONFLICT (id) DO UPDATE SET \
    boot_epoch = excluded.boot_epoch, last_seen_ms = MAX(last_seen_ms, excluded.last_seen_ms)";

pub(super) type ActiveMap = HashMap<(NodeId, u8, Triad), u64>;

pub(super) fn load_active(conn: &Connection) -> Result<ActiveMap, StoreError> {
    let mut active = HashMap::new();
    let mut stmt = conn.prepare("SELECT node, sensor, triad, version FROM active_params")?;
    let rows = stmt.query_map([], |r| {
        Ok((
            r.get::<_, i64>(0)?,
            r.get::<_, i64>(1)?,
            r.get::<_, String>(2)?,
            r.get::<_, u64>(3)?,
        ))
    })?;
    for row in rows {
        let (node, sensor, triad, version) = row?;
        let Ok(triad) = triad.parse::<Triad>() else {
            tracing::warn!(node, sensor, triad = %triad, "active_params row with an unknown triad ignored");
            continue;
        };
        active.insert((node as NodeId, sensor as u8, triad), version);
    }
    Ok(active)
}

/// Each node's boot epoch as last stored (`nodes.boot_epoch`).
pub(super) fn load_node_epochs(conn: &Connection) -> Result<HashMap<NodeId, u32>, StoreError> {
    let mut stmt = conn.prepare("SELECT id, boot_epoch FROM nodes WHERE boot_epoch IS NOT NULL")?;
    let rows = stmt.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))?;
    let mut out = HashMap::new();
    for row in rows {
        let (id, epoch) = row?;
        out.insert(id as NodeId, epoch as u32);
    }
    Ok(out)
}

impl Writer {
    /// A node heard for the first time, or with a new boot epoch.
    pub(super) fn node_seen(
        &mut self,
        node: NodeId,
        boot_epoch: u32,
        at_ms: i64,
    ) -> Result<(), StoreError> {
        self.node_epoch.insert(node, boot_epoch);
        self.conn
            .prepare_cached(UPSERT_NODE_SEEN)?
            .execute(params![node, boot_epoch, at_ms])?;
        Ok(())
    }

    /// Notes `node`'s boot epoch from a sample batch or status report and returns it.
    pub(super) fn seen_epoch(&mut self, node: NodeId, epoch: u32) -> Option<u32> {
        self.node_epoch.insert(node, epoch);
        Some(epoch)
    }

    /// Records that `version` is active at (node, sensor, triad) if that is news. `epoch`
    /// is the node's boot epoch the report belongs to (an ack: the latest one seen).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn activate(
        &mut self,
        node: NodeId,
        sensor: u8,
        triad: Triad,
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
        let sql_version = sql_int("active parameter version", version)?;
        self.conn
            .prepare_cached(
                "INSERT INTO active_params (node, sensor, triad, version, since_ms, source) VALUES (?1, ?2, ?3, ?4, ?5, ?6) \
                 ON CONFLICT (node, sensor, triad) DO UPDATE SET version = excluded.version, \
                 since_ms = excluded.since_ms, source = excluded.source",
            )?
            .execute(params![node, sensor, triad.as_str(), sql_version, at_ms, source])?;
        self.conn
            .prepare_cached(
                "INSERT INTO param_activations (node, sensor, triad, version, since_ms, source) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?
            .execute(params![node, sensor, triad.as_str(), sql_version, at_ms, source])?;
        self.active.insert(key, version);
        match epoch {
            Some(e) => self.active_epoch.insert(key, e),
            None => self.active_epoch.remove(&key),
        };
        Ok(())
    }

    pub(super) fn insert_status(&mut self, st: &NodeStatus, at_ms: i64) -> Result<(), StoreError> {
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
        crate::store::limits::record(&self.conn, st, at_ms)?;
        let epoch = self.seen_epoch(st.node, st.boot_epoch);
        for s in &st.sensors {
            self.activate(
                st.node,
                s.sensor,
                Triad::Accel,
                s.accel_params_version,
                at_ms,
                "status",
                epoch,
            )?;
            self.activate(
                st.node,
                s.sensor,
                Triad::Gyro,
                s.gyro_params_version,
                at_ms,
                "status",
                epoch,
            )?;
        }
        Ok(())
    }
}
