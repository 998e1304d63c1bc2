//! The publisher's side of the store: the samples stored after the cursor, in id order, and
//! the cursor itself (`mqtt_cursors`: one row per Sparkplug group and edge node, the highest
//! `samples.id` the broker acknowledged with everything before it, and running totals).
//! Its own read-write connection: the table is the publisher's alone, written a few times a
//! second at most; the busy timeout waits out the writer thread's commits (WAL).
//!
//! Records (`mqtt::records`): status reports after the status cursor
//! (`mqtt_cursors.acked_status_id`), pushes whose state and finished calibration sessions
//! not yet acknowledged in that state (`mqtt_published`), decoded by the store's own
//! readers (`StoreReader::push`, `StoreReader::calibration`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use rusqlite::{params, Connection, OptionalExtension};

use super::plan::{RecordKey, SampleRow};
use super::records::{self, Record, RecordKind, StatusRow};
use crate::store::{schema, unix_ms, StoreError, StoreReader};

/// The store as the publisher sees it.
pub struct Source {
    conn: Connection,
    path: PathBuf,
    /// The store's decoding readers (pushes, calibration sessions), opened when first needed.
    reader: Option<StoreReader>,
    /// Pushes and sessions that could not be decoded: not offered again (logged once).
    undecodable: BTreeSet<(RecordKind, i64)>,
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
            path: path.to_path_buf(),
            reader: None,
            undecodable: BTreeSet::new(),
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

    /// The recorded status cursor (0 if none).
    pub fn status_cursor(&self) -> Result<i64, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT acked_status_id FROM mqtt_cursors WHERE group_id = ?1 AND edge_node_id = ?2",
                params![self.group_id, self.edge_node_id],
                |r| r.get(0),
            )
            .optional()?
            .unwrap_or(0))
    }

    /// Records the status cursor.
    pub fn record_status(&self, cursor: i64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO mqtt_cursors (group_id, edge_node_id, acked_sample_id, acked_status_id, updated_ms) \
             VALUES (?1, ?2, 0, ?3, ?4) \
             ON CONFLICT (group_id, edge_node_id) DO UPDATE SET acked_status_id = excluded.acked_status_id, \
             updated_ms = excluded.updated_ms",
            params![self.group_id, self.edge_node_id, cursor, unix_ms()],
        )?;
        Ok(())
    }

    /// Records pushes and calibration sessions acknowledged in a state (one transaction).
    pub fn record_marks(&mut self, marks: &[RecordKey]) -> Result<(), StoreError> {
        if marks.is_empty() {
            return Ok(());
        }
        let tx = self.conn.transaction()?;
        {
            let mut stmt = tx.prepare_cached(
                "INSERT INTO mqtt_published (group_id, edge_node_id, record, key_id, state, acked_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6) ON CONFLICT (group_id, edge_node_id, record, key_id) \
                 DO UPDATE SET state = excluded.state, acked_ms = excluded.acked_ms",
            )?;
            for (kind, id, state) in marks {
                stmt.execute(params![
                    self.group_id,
                    self.edge_node_id,
                    kind.as_str(),
                    id,
                    state,
                    unix_ms()
                ])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    /// Records to publish: up to `limit` status reports after `status_after` (id order), and
    /// up to `limit` each of the pushes in a state and the finished calibration sessions the
    /// broker has not acknowledged (id order). A row that cannot be read is logged, counted
    /// in `refused_rows` and skipped (a status report) or left for the next read.
    pub fn read_records(
        &mut self,
        status_after: i64,
        limit: usize,
    ) -> Result<Vec<Record>, StoreError> {
        let lim = i64::try_from(limit).unwrap_or(i64::MAX);
        let mut out = Vec::new();
        {
            let mut stmt = self.conn.prepare_cached(
                "SELECT id, node, received_ms, boot_epoch, uptime_s, parent, rank, hops, link_quality, \
                 queue_bytes, frames_dropped, sensors_json FROM status_snapshots WHERE id > ?1 ORDER BY id LIMIT ?2",
            )?;
            let mut rows = stmt.query(params![status_after, lim])?;
            while let Some(r) = rows.next()? {
                let id: i64 = r.get(0)?;
                match status_row(r) {
                    Ok(s) => out.push(records::status(&s)),
                    Err(what) => {
                        tracing::error!(id, what, "status_snapshots row not published");
                        self.refused_rows = self.refused_rows.saturating_add(1);
                    }
                }
            }
        }
        let pushes: Vec<i64> = self
            .conn
            .prepare_cached(
                "SELECT p.id FROM pushes p LEFT JOIN mqtt_published m ON m.group_id = ?1 \
                 AND m.edge_node_id = ?2 AND m.record = 'push' AND m.key_id = p.id \
                 WHERE m.state IS NULL OR m.state != p.state ORDER BY p.id LIMIT ?3",
            )?
            .query_map(params![self.group_id, self.edge_node_id, lim], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        let finished = borelink_api::calibration::state::FINISHED;
        let sessions: Vec<i64> = self
            .conn
            .prepare_cached(
                "SELECT c.id FROM calibrations c LEFT JOIN mqtt_published m ON m.group_id = ?1 \
                 AND m.edge_node_id = ?2 AND m.record = 'calibration' AND m.key_id = c.id \
                 WHERE c.state IN (?3, ?4, ?5) AND (m.state IS NULL OR m.state != c.state) \
                 ORDER BY c.id LIMIT ?6",
            )?
            .query_map(
                params![
                    self.group_id,
                    self.edge_node_id,
                    finished[0],
                    finished[1],
                    finished[2],
                    lim
                ],
                |r| r.get(0),
            )?
            .collect::<Result<_, _>>()?;
        if pushes.is_empty() && sessions.is_empty() {
            return Ok(out);
        }
        if self.reader.is_none() {
            self.reader = Some(StoreReader::open(&self.path)?);
        }
        let Some(reader) = self.reader.as_ref() else {
            return Ok(out);
        };
        let mut refused = Vec::new();
        for id in pushes {
            if self.undecodable.contains(&(RecordKind::Push, id)) {
                continue;
            }
            match reader.push(id) {
                Ok(Some(p)) => out.push(records::push(&p)),
                Ok(None) => {}
                Err(e) => {
                    tracing::error!(id, error = %e, "pushes row not published");
                    refused.push((RecordKind::Push, id));
                }
            }
        }
        for id in sessions {
            if self.undecodable.contains(&(RecordKind::Calibration, id)) {
                continue;
            }
            match reader.calibration(id) {
                Ok(Some(s)) => out.push(records::calibration(&s)),
                Ok(None) => {}
                Err(e) => {
                    tracing::error!(id, error = %e, "calibrations row not published");
                    refused.push((RecordKind::Calibration, id));
                }
            }
        }
        self.refused_rows = self.refused_rows.saturating_add(refused.len() as u64);
        self.undecodable.extend(refused);
        Ok(out)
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

/// A `status_snapshots` row, its integers checked (the column that is out of range, else).
fn status_row(r: &rusqlite::Row<'_>) -> Result<StatusRow, &'static str> {
    fn int<T: TryFrom<i64>>(
        r: &rusqlite::Row<'_>,
        i: usize,
        what: &'static str,
    ) -> Result<T, &'static str> {
        let v: i64 = r.get(i).map_err(|_| what)?;
        T::try_from(v).map_err(|_| what)
    }
    let parent: Option<i64> = r.get(5).map_err(|_| "parent")?;
    let sensors: String = r.get(11).map_err(|_| "sensors_json")?;
    Ok(StatusRow {
        id: r.get(0).map_err(|_| "id")?,
        node: int(r, 1, "node")?,
        received_ms: int(r, 2, "received_ms")?,
        boot_epoch: int(r, 3, "boot_epoch")?,
        uptime_s: int(r, 4, "uptime_s")?,
        parent: parent
            .map(|p| u16::try_from(p).map_err(|_| "parent"))
            .transpose()?,
        rank: int(r, 6, "rank")?,
        hops: int(r, 7, "hops")?,
        link_quality: int(r, 8, "link_quality")?,
        queue_bytes: int(r, 9, "queue_bytes")?,
        frames_dropped: int(r, 10, "frames_dropped")?,
        sensors: serde_json::from_str(&sensors).map_err(|_| "sensors_json")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::tests::temp_db;

    fn db(name: &str) -> (PathBuf, Connection) {
        let path = temp_db(name);
        let conn = Connection::open(&path).unwrap();
        schema::migrate(&conn).unwrap();
        (path, conn)
    }

    fn kinds(r: &[Record]) -> Vec<(RecordKind, i64, String)> {
        r.iter().map(Record::key).collect()
    }

    #[test]
    fn records_are_offered_until_acknowledged_in_their_state_and_survive_a_reopen() {
        let (path, w) = db("mqtt-records");
        w.execute_batch(
            "INSERT INTO status_snapshots (id, node, received_ms, boot_epoch, uptime_s, parent, rank, hops, \
               link_quality, queue_bytes, frames_dropped, sensors_json) VALUES \
               (1, 1, 1000, 2, 5, 0, 1, 1, 250, 0, 0, '[{\"sensor\":0,\"next_seq\":9,\"oldest_retained_seq\":0,\"accel_params_version\":3,\"gyro_params_version\":0,\"corrected\":null}]'), \
               (2, 1, 2000, 2, 6, NULL, 1, 1, 250, 0, 0, 'not json'), \
               (3, 2, 3000, 2, 6, 1, 2, 2, 200, 10, 4, '[]');
             INSERT INTO param_sets (id, target, sensor, triad, version, params_json, key_id, signature, digest, created_ms) \
               VALUES (1, 1, 0, 'accel', 3, '{}', 'k', x'00', x'00', 1);
             INSERT INTO pushes (id, param_set_id, target, sensor, triad, version, state, attempts, created_ms, updated_ms) \
               VALUES (1, 1, 1, 0, 'accel', 3, 'pending', 1, 1, 1);
             INSERT INTO calibrations (id, node, sensor, triad, plan_name, plan_text, rig, push, verify, rate_hz, \
               restore_output, state, failure_kind, failure_message, created_ms, updated_ms) VALUES \
               (1, 1, 0, 'accel', 'six', '', 'prompt', 1, 1, 100, 'raw', 'capturing', NULL, NULL, 1, 1), \
               (2, 2, 0, 'gyro', 'turns', '', 'prompt', 1, 1, 100, 'raw', 'failed', 'capture_failed', 'no stillness', 1, 5);",
        )
        .unwrap();
        let mut s = Source::open(&path, "g", "e").unwrap();
        assert_eq!(s.status_cursor().unwrap(), 0);
        let r = s.read_records(0, 10).unwrap();
        assert_eq!(
            kinds(&r),
            vec![
                (RecordKind::Status, 1, String::new()),
                (RecordKind::Status, 3, String::new()),
                (RecordKind::Push, 1, "pending".into()),
                (RecordKind::Calibration, 2, "failed".into()),
            ],
            "the unreadable snapshot skipped, the unfinished session not offered"
        );
        assert_eq!(s.refused_rows, 1);
        let cal = r.last().unwrap();
        let m = |n: &str| {
            cal.metrics
                .iter()
                .find(|m| m.name.as_deref() == Some(n))
                .unwrap()
        };
        assert_eq!(cal.origin, 2);
        assert_eq!(
            m("calibration/failure_kind").value,
            Some(super::super::sparkplug::MetricValue::StringValue(
                "capture_failed".into()
            ))
        );
        assert_eq!(m("calibration/verify_error_after").is_null, Some(true));
        // Status after its cursor only; acknowledged records not offered again.
        assert_eq!(kinds(&s.read_records(1, 10).unwrap())[0].1, 3);
        s.record_status(3).unwrap();
        s.record_marks(&[
            (RecordKind::Push, 1, "pending".into()),
            (RecordKind::Calibration, 2, "failed".into()),
        ])
        .unwrap();
        assert!(s.read_records(3, 10).unwrap().is_empty());
        // The push moves on and the session finishes: offered again, in their new state.
        w.execute_batch(
            "UPDATE pushes SET state = 'applied', finished_ms = 9 WHERE id = 1; \
             UPDATE calibrations SET state = 'done' WHERE id = 1;",
        )
        .unwrap();
        // A reopened source (a gateway restart) resumes from what was recorded.
        drop(s);
        let mut s = Source::open(&path, "g", "e").unwrap();
        assert_eq!(s.status_cursor().unwrap(), 3);
        assert_eq!(s.cursor().unwrap(), 0, "the samples cursor untouched");
        let r = s.read_records(3, 10).unwrap();
        assert_eq!(
            kinds(&r),
            vec![
                (RecordKind::Push, 1, "applied".into()),
                (RecordKind::Calibration, 1, "done".into()),
            ]
        );
        // Another edge node on the same database has its own marks and cursor.
        let mut other = Source::open(&path, "g", "other").unwrap();
        assert_eq!(other.read_records(0, 10).unwrap().len(), 5);
    }
}
