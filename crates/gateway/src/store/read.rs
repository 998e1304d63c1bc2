//! Read-only queries on the gateway database: the node list, pushes, metric totals and the
//! CSV export. Opens its own connection with `SQLITE_OPEN_READ_ONLY`, so it works while the
//! gateway writes (WAL) and never changes the file.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use borelink_proto::NodeId;
use rusqlite::{params, Connection, OpenFlags, OptionalExtension};

use super::{schema, StoreError};

// What the store reads is what the HTTP API serves: the rows are the contract's types.
pub use borelink_api::ActiveParam;

/// A node as the gateway sees it (`rate_check` is the API's to fill in; `None` here).
pub type NodeRow = borelink_api::NodeInfo;

/// A push as stored.
pub type PushRow = borelink_api::PushInfo;

/// Totals for `/metrics`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Totals {
    pub samples_stored: u64,
    pub duplicates: u64,
    pub losses_by_reason: BTreeMap<String, u64>,
    pub pushes_by_state: BTreeMap<String, u64>,
}

/// Which samples to export.
#[derive(Clone, Debug, Default)]
pub struct ExportFilter {
    pub node: Option<NodeId>,
}

/// A read-only connection.
pub struct StoreReader {
    pub(super) conn: Connection,
}

const NODE_COLUMNS: &str = "SELECT n.id, n.boot_epoch, n.parent, n.hops, n.rank, n.link_quality, \
    n.first_seen_ms, n.last_seen_ms, n.uptime_s, n.queue_bytes, n.frames_dropped, n.rate_hz, \
    n.samples_stored, n.duplicates FROM nodes n";

impl StoreReader {
    /// Opens `path` read-only. Fails if the file does not exist (never creates it).
    pub fn open(path: &Path) -> Result<StoreReader, StoreError> {
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY
                | OpenFlags::SQLITE_OPEN_NO_MUTEX
                | OpenFlags::SQLITE_OPEN_URI,
        )
        .map_err(|source| StoreError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        schema::configure_reader(&conn)?;
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(|source| StoreError::Open {
                path: path.to_path_buf(),
                source,
            })?;
        if version == 0 {
            return Err(StoreError::NotAGatewayDb {
                path: path.to_path_buf(),
            });
        }
        if version > schema::SCHEMA_VERSION {
            return Err(StoreError::SchemaTooNew {
                path: path.to_path_buf(),
                found: version,
                supported: schema::SCHEMA_VERSION,
            });
        }
        Ok(StoreReader { conn })
    }

    /// Every node, in depth order (hops, unknown hops last, then id).
    pub fn nodes(&self, now_ms: i64) -> Result<Vec<NodeRow>, StoreError> {
        let sql = format!("{NODE_COLUMNS} ORDER BY n.hops IS NULL, n.hops, n.id");
        let mut stmt = self.conn.prepare_cached(&sql)?;
        let mut rows: Vec<NodeRow> = stmt
            .query_map([], |r| node_row(r, now_ms))?
            .collect::<Result<_, _>>()?;
        let mut all = self.active_params(None)?;
        let losses = self.loss_tally(None)?;
        for row in &mut rows {
            row.params = all.remove(&row.id).unwrap_or_default();
            (row.gaps, row.samples_lost) = losses.by_origin.get(&row.id).copied().unwrap_or((0, 0));
        }
        Ok(rows)
    }

    pub fn node(&self, id: NodeId, now_ms: i64) -> Result<Option<NodeRow>, StoreError> {
        let sql = format!("{NODE_COLUMNS} WHERE n.id = ?1");
        let mut stmt = self.conn.prepare_cached(&sql)?;
        let Some(mut row) = stmt.query_row([id], |r| node_row(r, now_ms)).optional()? else {
            return Ok(None);
        };
        row.params = self
            .active_params(Some(id))?
            .remove(&id)
            .unwrap_or_default();
        (row.gaps, row.samples_lost) = self
            .loss_tally(Some(id))?
            .by_origin
            .get(&id)
            .copied()
            .unwrap_or((0, 0));
        Ok(Some(row))
    }

    fn active_params(
        &self,
        node: Option<NodeId>,
    ) -> Result<BTreeMap<NodeId, Vec<ActiveParam>>, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT node, sensor, triad, version, since_ms, source FROM active_params \
             WHERE ?1 IS NULL OR node = ?1 ORDER BY node, sensor, triad",
        )?;
        let mut out: BTreeMap<NodeId, Vec<ActiveParam>> = BTreeMap::new();
        let rows = stmt.query_map([node], |r| {
            Ok((
                r.get::<_, NodeId>(0)?,
                ActiveParam {
                    sensor: r.get(1)?,
                    triad: r.get(2)?,
                    version: r.get::<_, u64>(3)?,
                    since_ms: r.get(4)?,
                    source: r.get(5)?,
                },
            ))
        })?;
        for row in rows {
            let (n, p) = row?;
            out.entry(n).or_default().push(p);
        }
        Ok(out)
    }

    /// Sensors the node's latest status report lists (`None` if it never sent one).
    pub fn reported_sensors(&self, node: NodeId) -> Result<Option<Vec<u8>>, StoreError> {
        let json: Option<String> = self
            .conn
            .prepare_cached("SELECT sensors_json FROM status_snapshots WHERE node = ?1 ORDER BY id DESC LIMIT 1")?
            .query_row([node], |r| r.get(0))
            .optional()?;
        let Some(json) = json else { return Ok(None) };
        let v: serde_json::Value =
            serde_json::from_str(&json).map_err(|e| StoreError::Encode(e.to_string()))?;
        let sensors = v
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|s| s.get("sensor").and_then(|x| x.as_u64()))
                    .map(|x| x as u8)
                    .collect()
            })
            .unwrap_or_default();
        Ok(Some(sensors))
    }

    /// The limits to check a push to `node` against: what its latest status reported, the
    /// defaults for a node never heard (or one that stated no usable limit).
    pub fn node_limits(&self, node: NodeId) -> Result<borelink_params::NodeLimits, StoreError> {
        let reported = super::limits::reported_max_condition(&self.conn, node)?;
        Ok(borelink_params::NodeLimits::reported(reported))
    }

    /// Highest version known for (node, sensor, triad): signed here or reported active.
    pub fn max_param_version(
        &self,
        node: NodeId,
        sensor: u8,
        triad: &str,
    ) -> Result<u64, StoreError> {
        let v: i64 = self.conn.prepare_cached(
            "SELECT MAX(COALESCE((SELECT MAX(version) FROM param_sets WHERE target = ?1 AND sensor = ?2 AND triad = ?3), 0), \
                        COALESCE((SELECT MAX(version) FROM param_activations WHERE node = ?1 AND sensor = ?2 AND triad = ?3), 0))",
        )?
        .query_row(params![node, sensor, triad], |r| r.get(0))?;
        Ok(v.max(0) as u64)
    }

    pub fn push(&self, id: i64) -> Result<Option<PushRow>, StoreError> {
        let row = self
            .conn
            .prepare_cached(
                "SELECT id, target, sensor, triad, version, state, reason, attempts, created_ms, updated_ms, finished_ms, \
                 pushed_by, rollback_of FROM pushes WHERE id = ?1",
            )?
            .query_row([id], |r| {
                Ok(PushRow {
                    id: r.get(0)?,
                    node: r.get(1)?,
                    sensor: r.get(2)?,
                    triad: r.get(3)?,
                    version: r.get::<_, u64>(4)?,
                    state: r.get(5)?,
                    reason: r.get(6)?,
                    attempts: r.get(7)?,
                    created_ms: r.get(8)?,
                    updated_ms: r.get(9)?,
                    finished_ms: r.get(10)?,
                    pushed_by: r.get(11)?,
                    rollback_of: r.get::<_, Option<u64>>(12)?,
                })
            })
            .optional()?;
        Ok(row)
    }

    /// Ids of pushes still pending (to resume after a restart or report).
    pub fn pending_pushes(&self) -> Result<Vec<i64>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT id FROM pushes WHERE state = 'pending' ORDER BY id")?;
        let ids = stmt
            .query_map([], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        Ok(ids)
    }

    /// Totals over the whole database.
    pub fn totals(&self) -> Result<Totals, StoreError> {
        let (samples_stored, duplicates): (i64, i64) = self.conn.query_row(
            "SELECT COALESCE(SUM(samples_stored), 0), COALESCE(SUM(duplicates), 0) FROM nodes",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )?;
        let mut t = Totals {
            samples_stored: samples_stored as u64,
            duplicates: duplicates as u64,
            ..Totals::default()
        };
        t.losses_by_reason = self.loss_tally(None)?.by_reason;
        let mut stmt = self
            .conn
            .prepare_cached("SELECT state, COUNT(*) FROM pushes GROUP BY state")?;
        for row in stmt.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))? {
            let (k, v) = row?;
            t.pushes_by_state.insert(k, v as u64);
        }
        Ok(t)
    }

    /// Number of sample rows (optionally of one node).
    pub fn sample_count(&self, node: Option<NodeId>) -> Result<u64, StoreError> {
        let n: i64 = self
            .conn
            .prepare_cached("SELECT COUNT(*) FROM samples WHERE ?1 IS NULL OR origin = ?1")?
            .query_row([node], |r| r.get(0))?;
        Ok(n as u64)
    }

    /// Writes samples as CSV: a header row, then one sample per row in (origin, sensor,
    /// boot epoch, seq) order. Returns the number of rows written.
    pub fn export_csv(
        &self,
        filter: &ExportFilter,
        out: &mut dyn Write,
    ) -> Result<u64, StoreError> {
        writeln!(out, "{EXPORT_HEADER}")?;
        let mut stmt = self.conn.prepare(
            "SELECT origin, sensor, boot_epoch, seq, node_time_ms, gateway_time_ms, kind, \
             ax, ay, az, gx, gy, gz, temp_c, accel_params_version, gyro_params_version \
             FROM samples WHERE ?1 IS NULL OR origin = ?1 ORDER BY origin, sensor, boot_epoch, seq",
        )?;
        let mut rows = stmt.query([filter.node])?;
        let mut n = 0u64;
        while let Some(r) = rows.next()? {
            let kind: String = r.get(6)?;
            writeln!(
                out,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, i64>(4)?,
                r.get::<_, i64>(5)?,
                kind,
                r.get::<_, f64>(7)?,
                r.get::<_, f64>(8)?,
                r.get::<_, f64>(9)?,
                r.get::<_, f64>(10)?,
                r.get::<_, f64>(11)?,
                r.get::<_, f64>(12)?,
                r.get::<_, f64>(13)?,
                r.get::<_, i64>(14)?,
                r.get::<_, i64>(15)?,
            )?;
            n += 1;
        }
        out.flush()?;
        Ok(n)
    }
}

/// The CSV export's header row (units: m/s², deg/s, °C; times in ms).
pub const EXPORT_HEADER: &str = "origin,sensor,boot_epoch,seq,node_time_ms,gateway_time_ms,kind,\
ax_mps2,ay_mps2,az_mps2,gx_dps,gy_dps,gz_dps,temp_c,accel_params_version,gyro_params_version";

fn node_row(r: &rusqlite::Row<'_>, now_ms: i64) -> rusqlite::Result<NodeRow> {
    let last_seen_ms: i64 = r.get(7)?;
    let quality: Option<i64> = r.get(5)?;
    Ok(NodeRow {
        id: r.get(0)?,
        boot_epoch: r.get(1)?,
        parent: r.get(2)?,
        hops: r.get(3)?,
        rank: r.get(4)?,
        link_quality_pct: quality.map(|q| (q as f64 * 100.0 / 255.0 * 10.0).round() / 10.0),
        first_seen_ms: r.get(6)?,
        last_seen_ms,
        last_seen_s: ((now_ms - last_seen_ms).max(0) as f64) / 1000.0,
        uptime_s: r.get(8)?,
        queue_bytes: r.get(9)?,
        frames_dropped: r.get(10)?,
        rate_hz: r.get(11)?,
        samples_stored: r.get::<_, i64>(12)? as u64,
        duplicates: r.get::<_, i64>(13)? as u64,
        // Filled in from the loss tally (each lost sample counted once).
        gaps: 0,
        samples_lost: 0,
        params: Vec::new(),
        rate_check: None,
    })
}
