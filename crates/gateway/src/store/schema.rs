//! The gateway database schema (SQLite) and the connection settings every connection uses.
//!
//! Tables (see `docs/operations.md`, "Gateway database"):
//! - `samples`: one row per delivered IMU sample, physical units, `UNIQUE(origin, sensor,
//!   boot_epoch, seq)`; inserted with `INSERT OR IGNORE`, so a resent sample is counted as a
//!   duplicate and never stored twice.
//! - `nodes`: one row per node ever heard: latest status fields and running counters.
//! - `status_snapshots`: every status report as received.
//! - `losses`: samples declared lost for good, by reason (the gaps).
//! - `param_sets`: every parameter set the gateway signed, with its signature.
//! - `pushes`: one row per push of a parameter set and where it stands, who made it
//!   (`pushed_by`) and, for a rollback, the earlier version it re-signed (`rollback_of`);
//!   both columns are schema version 2, added to an older database by [`migrate`].
//! - `param_acks`: every acknowledgement a node sent.
//! - `active_params` / `param_activations`: the version active per (node, sensor, triad) now,
//!   and the history of which version became active when.
//! - `node_limits`: the limits each node's latest status reported (its condition-number limit
//!   for pushed sets; `NULL` = none stated). Added without a schema version change: `CREATE
//!   TABLE IF NOT EXISTS` adds it to an older database, and older gateways ignore it.
//! - `command_seqs`: the last node-command seq allocated per node (issue 10; added like
//!   `node_limits`, without a schema version change).
//! - `mqtt_cursors`: the MQTT publisher's cursor per Sparkplug group and edge node (issue 13):
//!   the highest `samples.id` the broker acknowledged with every sample before it, and the
//!   samples acknowledged in total. Added like `node_limits`, without a schema version change.
//!   `acked_status_id`: the same for `status_snapshots.id` (appended to `ADDED_COLUMNS`);
//!   `mqtt_published`: the last state of each push and calibration session the broker
//!   acknowledged (both added without a schema version change).
//! - `meta`: the gateway's boot epoch (incremented at every start).
//! - `calibrations` / `calibration_stations`: the calibration service's sessions (request,
//!   state, warnings, log, failure, solver report and parameters, push, verification report)
//!   and their captured stations (truth, mean, covariance, count, temperature, sample range,
//!   re-captures), see `store::calibrations`. Added like `node_limits`, without a schema
//!   version change: an older database gains them at open, older gateways ignore them.
//!   `calibration_stations.kind` (issue 12 item 4: `'unknown'` for a fixture-free pose
//!   without a truth, else `NULL`) is added to an older table by [`migrate`], likewise
//!   without a version change.
//!   `calibration_stations.turn_json` (issue 12 item 3): a known-angle turn's integration
//!   (`borelink_calib::known_angle::TurnRecord` as JSON: planned rotation vector, sample
//!   count, integrated span, integral, `Σw²`, mean, covariance), added as an
//!   `ADDED_COLUMNS` step, NULL for every other station.

use rusqlite::Connection;

/// Schema version stored in `PRAGMA user_version`. 2: `pushes.pushed_by`,
/// `pushes.rollback_of` (issue 11).
pub const SCHEMA_VERSION: i64 = 2;

const SCHEMA: &str = r#"
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY,
    origin INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    boot_epoch INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    node_time_ms INTEGER NOT NULL,
    gateway_time_ms INTEGER NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('raw', 'corrected')),
    ax REAL NOT NULL, ay REAL NOT NULL, az REAL NOT NULL,
    gx REAL NOT NULL, gy REAL NOT NULL, gz REAL NOT NULL,
    temp_c REAL NOT NULL,
    accel_params_version INTEGER NOT NULL,
    gyro_params_version INTEGER NOT NULL,
    UNIQUE (origin, sensor, boot_epoch, seq)
);
CREATE TABLE IF NOT EXISTS nodes (
    id INTEGER PRIMARY KEY,
    boot_epoch INTEGER NOT NULL,
    first_seen_ms INTEGER NOT NULL,
    last_seen_ms INTEGER NOT NULL,
    parent INTEGER,
    rank INTEGER,
    hops INTEGER,
    link_quality INTEGER,
    uptime_s INTEGER,
    queue_bytes INTEGER,
    frames_dropped INTEGER,
    rate_hz INTEGER,
    samples_stored INTEGER NOT NULL DEFAULT 0,
    duplicates INTEGER NOT NULL DEFAULT 0
);
-- Each sensor's stream as last delivered: its rate and output kind (a node's sensors may run
-- at different rates; the calibration service needs the session's sensor's own).
CREATE TABLE IF NOT EXISTS sensor_streams (
    origin INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    rate_hz INTEGER NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('raw', 'corrected')),
    last_seen_ms INTEGER NOT NULL,
    PRIMARY KEY (origin, sensor)
);
CREATE TABLE IF NOT EXISTS status_snapshots (
    id INTEGER PRIMARY KEY,
    node INTEGER NOT NULL,
    received_ms INTEGER NOT NULL,
    boot_epoch INTEGER NOT NULL,
    uptime_s INTEGER NOT NULL,
    parent INTEGER,
    rank INTEGER NOT NULL,
    hops INTEGER NOT NULL,
    link_quality INTEGER NOT NULL,
    queue_bytes INTEGER NOT NULL,
    frames_dropped INTEGER NOT NULL,
    sensors_json TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS status_snapshots_node ON status_snapshots (node, received_ms);
CREATE TABLE IF NOT EXISTS losses (
    id INTEGER PRIMARY KEY,
    origin INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    boot_epoch INTEGER NOT NULL,
    first_seq INTEGER NOT NULL,
    count INTEGER NOT NULL,
    reason TEXT NOT NULL,
    recorded_ms INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS losses_origin ON losses (origin);
CREATE TABLE IF NOT EXISTS param_sets (
    id INTEGER PRIMARY KEY,
    target INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL CHECK (triad IN ('accel', 'gyro')),
    version INTEGER NOT NULL,
    params_json TEXT NOT NULL,
    key_id TEXT NOT NULL,
    signature BLOB NOT NULL,
    digest BLOB NOT NULL,
    created_ms INTEGER NOT NULL,
    UNIQUE (target, sensor, triad, version)
);
CREATE TABLE IF NOT EXISTS pushes (
    id INTEGER PRIMARY KEY,
    param_set_id INTEGER NOT NULL REFERENCES param_sets (id),
    target INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL,
    version INTEGER NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('pending', 'applied', 'rejected', 'failed')),
    reason TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    created_ms INTEGER NOT NULL,
    updated_ms INTEGER NOT NULL,
    finished_ms INTEGER,
    pushed_by TEXT,
    rollback_of INTEGER
);
CREATE TABLE IF NOT EXISTS param_acks (
    id INTEGER PRIMARY KEY,
    node INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL,
    version INTEGER NOT NULL,
    digest BLOB NOT NULL,
    outcome TEXT NOT NULL,
    reason TEXT,
    received_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS active_params (
    node INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL,
    version INTEGER NOT NULL,
    since_ms INTEGER NOT NULL,
    source TEXT NOT NULL,
    PRIMARY KEY (node, sensor, triad)
);
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS node_limits (
    node INTEGER PRIMARY KEY,
    max_condition_number REAL,
    reported_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS mqtt_cursors (
    group_id TEXT NOT NULL,
    edge_node_id TEXT NOT NULL,
    acked_sample_id INTEGER NOT NULL,
    samples_acked INTEGER NOT NULL DEFAULT 0,
    updated_ms INTEGER NOT NULL,
    PRIMARY KEY (group_id, edge_node_id)
);
CREATE TABLE IF NOT EXISTS command_seqs (
    node INTEGER PRIMARY KEY,
    seq INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS param_activations (
    id INTEGER PRIMARY KEY,
    node INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL,
    version INTEGER NOT NULL,
    since_ms INTEGER NOT NULL,
    source TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS calibrations (
    id INTEGER PRIMARY KEY,
    node INTEGER NOT NULL,
    sensor INTEGER NOT NULL,
    triad TEXT NOT NULL CHECK (triad IN ('accel', 'gyro')),
    plan_name TEXT NOT NULL,
    plan_text TEXT NOT NULL,
    rig TEXT NOT NULL,
    push INTEGER NOT NULL,
    verify INTEGER NOT NULL,
    samples INTEGER,
    settle_s REAL,
    rate_hz REAL NOT NULL,
    restore_output TEXT NOT NULL CHECK (restore_output IN ('raw', 'corrected')),
    reference_json TEXT,
    state TEXT NOT NULL,
    stations_done INTEGER NOT NULL DEFAULT 0,
    stations_total INTEGER NOT NULL DEFAULT 0,
    warnings_json TEXT NOT NULL DEFAULT '[]',
    log_json TEXT NOT NULL DEFAULT '[]',
    failure_kind TEXT,
    failure_message TEXT,
    report_json TEXT,
    params_json TEXT,
    push_id INTEGER,
    push_version INTEGER,
    push_outcome TEXT,
    push_reason TEXT,
    verify_json TEXT,
    created_ms INTEGER NOT NULL,
    updated_ms INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS calibrations_node ON calibrations (node, sensor, triad);
CREATE TABLE IF NOT EXISTS calibration_stations (
    id INTEGER PRIMARY KEY,
    session INTEGER NOT NULL REFERENCES calibrations (id),
    stage TEXT NOT NULL,
    idx INTEGER NOT NULL,
    label TEXT NOT NULL,
    truth_x REAL NOT NULL, truth_y REAL NOT NULL, truth_z REAL NOT NULL,
    mean_x REAL NOT NULL, mean_y REAL NOT NULL, mean_z REAL NOT NULL,
    cov_json TEXT,
    n INTEGER NOT NULL,
    temp_c REAL,
    boot_epoch INTEGER NOT NULL,
    first_seq INTEGER NOT NULL,
    last_seq INTEGER NOT NULL,
    recaptures INTEGER NOT NULL,
    recaptures_json TEXT NOT NULL,
    ignored INTEGER NOT NULL,
    captured_ms INTEGER NOT NULL,
    UNIQUE (session, stage, idx)
);
-- The MQTT publisher's acknowledged records (issue 13): per Sparkplug group and edge node,
-- the last state of each push / calibration session the broker acknowledged.
CREATE TABLE IF NOT EXISTS mqtt_published (
    group_id TEXT NOT NULL,
    edge_node_id TEXT NOT NULL,
    record TEXT NOT NULL CHECK (record IN ('push', 'calibration')),
    key_id INTEGER NOT NULL,
    state TEXT NOT NULL,
    acked_ms INTEGER NOT NULL,
    PRIMARY KEY (group_id, edge_node_id, record, key_id)
);
"#;

/// Settings for the writer connection: WAL journal (readers never block the writer and
/// `borelink export` works while the gateway runs), `synchronous=NORMAL` (durable at every
/// WAL checkpoint; a power cut loses at most the last commits, never corrupts), a busy timeout
/// so a concurrent backup does not fail a commit.
pub fn configure_writer(conn: &Connection) -> rusqlite::Result<()> {
    conn.busy_timeout(std::time::Duration::from_secs(5))?;
    let mode: String = conn.query_row("PRAGMA journal_mode=WAL", [], |r| r.get(0))?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(rusqlite::Error::InvalidQuery);
    }
    conn.execute_batch(
        "PRAGMA synchronous=NORMAL; PRAGMA foreign_keys=ON; PRAGMA cache_size=-16384;",
    )?;
    Ok(())
}

/// Settings for read-only connections.
pub fn configure_reader(conn: &Connection) -> rusqlite::Result<()> {
    conn.busy_timeout(std::time::Duration::from_secs(5))
}

/// Columns added after schema version 1, per table: (table, column, SQL type). A database of
/// an older version gains them (`ALTER TABLE ... ADD COLUMN`, `NULL` in existing rows).
const ADDED_COLUMNS: &[(&str, &str, &str)] = &[
    ("pushes", "pushed_by", "TEXT"),
    ("pushes", "rollback_of", "INTEGER"),
    // Issue 13: the MQTT publisher's status cursor (`status_snapshots.id`), without a
    // schema version change (older gateways ignore it).
    (
        "mqtt_cursors",
        "acked_status_id",
        "INTEGER NOT NULL DEFAULT 0",
    ),
    // Issue 12 item 4 (no schema version change, like the calibration tables: older
    // gateways ignore it): `'unknown'` for a fixture-free plan's station, whose truth
    // columns then hold zeros that mean "no truth"; `NULL` for a station of known truth.
    ("calibration_stations", "kind", "TEXT"),
    // Issue 12 item 3: a known-angle turn's integration (`TurnRecord` JSON; NULL for
    // other stations). Added without a schema version change, like the calibration tables.
    ("calibration_stations", "turn_json", "TEXT"),
];

/// Creates the tables if missing and brings an older database to [`SCHEMA_VERSION`] (in one
/// transaction). Returns the schema version found (0 for a new database); a newer one is
/// left untouched (the caller refuses it).
pub fn migrate(conn: &Connection) -> rusqlite::Result<i64> {
    let found: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if found > SCHEMA_VERSION {
        return Ok(found);
    }
    conn.execute_batch("BEGIN IMMEDIATE")?;
    let r = (|| {
        conn.execute_batch(SCHEMA)?;
        for (table, column, ty) in ADDED_COLUMNS {
            if !has_column(conn, table, column)? {
                conn.execute_batch(&format!("ALTER TABLE {table} ADD COLUMN {column} {ty}"))?;
            }
        }
        if found != SCHEMA_VERSION {
            conn.execute_batch(&format!("PRAGMA user_version = {SCHEMA_VERSION}"))?;
        }
        Ok(())
    })();
    match r {
        Ok(()) => conn.execute_batch("COMMIT")?,
        Err(e) => {
            let _ = conn.execute_batch("ROLLBACK");
            return Err(e);
        }
    }
    Ok(found)
}

/// Whether `table` has `column`.
fn has_column(conn: &Connection, table: &str, column: &str) -> rusqlite::Result<bool> {
    let mut stmt = conn.prepare(&format!("PRAGMA table_info({table})"))?;
    let names = stmt
        .query_map([], |r| r.get::<_, String>(1))?
        .collect::<Result<Vec<_>, _>>()?;
    Ok(names.iter().any(|n| n == column))
}

/// Increments and returns the gateway's boot epoch (1 on a new database).
pub fn next_boot_epoch(conn: &Connection) -> rusqlite::Result<u32> {
    conn.execute(
        "INSERT INTO meta (key, value) VALUES ('boot_epoch', 1) \
         ON CONFLICT (key) DO UPDATE SET value = value + 1",
        [],
    )?;
    let v: i64 = conn.query_row("SELECT value FROM meta WHERE key = 'boot_epoch'", [], |r| {
        r.get(0)
    })?;
    Ok(u32::try_from(v).unwrap_or(u32::MAX))
}
