//! The publisher's side of the store: the samples stored after the cursor, in id order, and
//! the cursor itself (`mqtt_cursors`: one row per Sparkplug group and edge node, the highest
//! `samples.id` the broker acknowledged with everything before it, and running totals).
//! Its own read-write connection: the table is the publisher's alone, written a few times a
//! second at most; the busy timeout waits out the writer thread's commits (WAL).

use std::path::Path;

use rusqlite::{params, Connection, OptionalExtension};

use super::plan::SampleRow;
use crate::store::{schema, unix_ms, StoreError};

/// The store as the publisher sees it.
pub struct Source {
    conn: Connection,
    group_id: String,
    edge_node_id: String,
    /// Rows that could not be read as samples (out of range values), skipped and counted.
    pub refused_rows: u64,
}

impl Source {
    /// Opens the gateway database (it must exist: the store created it).
    pub fn open(path: &Path, group_id: &str, edge_node_id: &str) -> Result<Source, StoreError> {
        let conn = Connection::open(path).map_err(|source| StoreError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        schema::configure_reader(&conn)?;
        Ok(Source {
            conn,
            group_id: group_id.to_string(),
            edge_node_id: edge_node_id.to_string(),
            refused_rows: 0,
        })
    }

    /// The recorded cursor (0 if this edge node never published from this database).
    pub fn cursor(&self) -> Result<i64, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT acked_sample_id FROM mqtt_cursors WHERE group_id = ?1 AND edge_node_id = ?2",
                params![self.group_id, self.edge_node_id],
                |r| r.get(0),
            )
            .optional()?
            .unwrap_or(0))
    }

    /// Records the cursor and the samples acknowledged so far (added to the stored total).
    pub fn record(&self, cursor: i64, samples_acked: u64) -> Result<(), StoreError> {
        let acked = i64::try_from(samples_acked).unwrap_or(i64::MAX);
        self.conn.execute(
            "INSERT INTO mqtt_cursors (group_id, edge_node_id, acked_sample_id, samples_acked, updated_ms) \
             VALUES (?1, ?2, ?3, ?4, ?5) \
             ON CONFLICT (group_id, edge_node_id) DO UPDATE SET acked_sample_id = excluded.acked_sample_id, \
             samples_acked = samples_acked + excluded.samples_acked, updated_ms = excluded.updated_ms",
            params![self.group_id, self.edge_node_id, cursor, acked, unix_ms()],
        )?;
        Ok(())
    }

    /// Up to `limit` samples with an id above `after`, in id order, and the highest id stored.
    pub fn read(&mut self, after: i64, limit: usize) -> Result<(Vec<SampleRow>, i64), StoreError> {
        let max_id: i64 =
            self.conn
                .query_row("SELECT COALESCE(MAX(id), 0) FROM samples", [], |r| r.get(0))?;
        let mut stmt = self.conn.prepare_cached(
            "SELECT id, origin, sensor, boot_epoch, seq, node_time_ms, kind, ax, ay, az, gx, gy, gz, temp_c \
             FROM samples WHERE id > ?1 ORDER BY id LIMIT ?2",
        )?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let mut rows = stmt.query(params![after, limit])?;
        let mut out = Vec::new();
        let mut refused = 0u64;
        while let Some(r) = rows.next()? {
            let id: i64 = r.get(0)?;
            let ints = (
                u16::try_from(r.get::<_, i64>(1)?),
                u8::try_from(r.get::<_, i64>(2)?),
                u32::try_from(r.get::<_, i64>(3)?),
                u64::try_from(r.get::<_, i64>(4)?),
            );
            let (Ok(origin), Ok(sensor), Ok(boot_epoch), Ok(seq)) = ints else {
                tracing::error!(id, "samples row with an out-of-range key: not published");
                refused += 1;
                continue;
            };
            out.push(SampleRow {
                id,
                origin,
                sensor,
                boot_epoch,
                seq,
                node_time_ms: r.get(5)?,
                kind: r.get(6)?,
                accel: [r.get(7)?, r.get(8)?, r.get(9)?],
                gyro: [r.get(10)?, r.get(11)?, r.get(12)?],
                temp_c: r.get(13)?,
            });
        }
        self.refused_rows = self.refused_rows.saturating_add(refused);
        Ok((out, max_id))
    }
}
