//! Ingest of delivered samples and of declared losses: samples go into the open batch
//! transaction (duplicates ignored, per-node totals kept), and a loss records only the runs
//! of sequence numbers that are neither stored nor already recorded lost.

use std::ops::Range;
use std::sync::atomic::Ordering;

use borelink_net::LossReason;
use borelink_proto::{NodeId, SampleBatch, Triad};
use rusqlite::params;

use super::nodes::UPSERT_NODE_SEEN;
use super::Writer;
use crate::store::{sql_int, StoreError};

const INSERT_SAMPLE: &str = "INSERT OR IGNORE INTO samples (origin, sensor, boot_epoch, seq, \
    node_time_ms, gateway_time_ms, kind, ax, ay, az, gx, gy, gz, temp_c, \
    accel_params_version, gyro_params_version) \
    VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)";

impl Writer {
    pub(super) fn insert_samples(
        &mut self,
        batch: &SampleBatch,
        received_ms: i64,
    ) -> Result<(), StoreError> {
        let kind = batch.kind.as_str();
        let n = batch.samples.0.len();
        let mut stored = 0u64;
        let accel_version = sql_int("accel parameter version", batch.accel_params_version)?;
        let gyro_version = sql_int("gyro parameter version", batch.gyro_params_version)?;
        let timestamp = sql_int("sample timestamp", batch.timestamp_ms)?;
        {
            let mut stmt = self.conn.prepare_cached(INSERT_SAMPLE)?;
            for (i, q) in batch.samples.0.iter().enumerate() {
                let p = crate::units::dequantise(q);
                let seq = u64::from(batch.first_seq) + i as u64;
                let t = timestamp
                    .checked_add(crate::units::sample_offset_ms(i, batch.rate_hz))
                    .ok_or(StoreError::OutOfRange {
                        what: "sample timestamp",
                        value: batch.timestamp_ms,
                    })?;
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
                    accel_version,
                    gyro_version,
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
        self.conn
            .prepare_cached(
                "INSERT INTO sensor_streams (origin, sensor, rate_hz, kind, last_seen_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5) ON CONFLICT (origin, sensor) DO UPDATE SET \
                 rate_hz = excluded.rate_hz, kind = excluded.kind, last_seen_ms = excluded.last_seen_ms",
            )?
            .execute(params![batch.origin, batch.sensor, batch.rate_hz, kind, received_ms])?;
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
            Triad::Accel,
            batch.accel_params_version,
            received_ms,
            "samples",
            epoch,
        )?;
        self.activate(
            o,
            s,
            Triad::Gyro,
            batch.gyro_params_version,
            received_ms,
            "samples",
            epoch,
        )?;
        Ok(())
    }

    /// Records the samples `seqs` of the stream (origin, sensor, boot_epoch) as lost for
    /// `reason`, except those stored or recorded lost before.
    pub(super) fn record_loss(
        &mut self,
        origin: NodeId,
        sensor: u8,
        boot_epoch: u32,
        seqs: Range<u64>,
        reason: LossReason,
        at_ms: i64,
    ) -> Result<(), StoreError> {
        self.conn
            .prepare_cached(UPSERT_NODE_SEEN)?
            .execute(params![origin, boot_epoch, at_ms])?;
        // A restarted gateway's protocol machine starts without stream state, so it can
        // declare "gone" samples that an earlier run stored, or gaps an earlier run
        // already recorded: record only the runs of sequence numbers that are neither
        // in `samples` nor in `losses` (so every loss is counted once, all time).
        let (first_seq, end) = (seqs.start, seqs.end);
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
        let runs = uncovered_runs(first_seq, end, covered);
        for (first, n) in runs {
            self.conn
                .prepare_cached(
                    "INSERT INTO losses (origin, sensor, boot_epoch, first_seq, count, reason, recorded_ms) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )?
                .execute(params![origin, sensor, boot_epoch, first, n, reason.as_str(), at_ms])?;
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
