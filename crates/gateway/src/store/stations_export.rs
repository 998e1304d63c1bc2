//! `borelink export --stations`: every captured calibration station with the samples it was
//! computed from, as CSV — labelled data (truth, temperature, raw samples) for re-solving
//! with other tools or training learned models (the seed paper's outlook). Read-only, on a
//! [`StoreReader`].
//!
//! One row per sample of each station's accepted capture range (origin = the session's
//! node and sensor, the station's boot epoch, `first_seq..=last_seq`), with the station's
//! truth. The columns include `borelink solve`'s (`station,truth_x..meas_z,temp_c`), so an
//! export of one session's stage can be solved again as it is (`station` is a unique label
//! `session/stage/index`; the plan's label is `label`).

use std::io::Write;

use borelink_proto::NodeId;
use rusqlite::params;

use super::{StoreError, StoreReader};

/// Which stations to export.
#[derive(Clone, Debug, Default)]
pub struct StationExportFilter {
    /// Only sessions of this node.
    pub node: Option<NodeId>,
    /// Only this calibration session.
    pub session: Option<i64>,
}

/// The header row (units: accelerometer m/s², gyroscope deg/s, °C, ms).
pub const STATIONS_EXPORT_HEADER: &str = "session,node,sensor,triad,stage,station,label,ignored,\
truth_x,truth_y,truth_z,boot_epoch,seq,node_time_ms,kind,meas_x,meas_y,meas_z,temp_c";

/// A CSV cell: quoted (with `"` doubled) when it holds a comma, a quote or a line break.
fn cell(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

struct StationRow {
    session: i64,
    node: i64,
    sensor: i64,
    triad: String,
    stage: String,
    idx: i64,
    label: String,
    ignored: bool,
    /// `None`: a fixture-free pose, no truth (empty cells).
    truth: Option<[f64; 3]>,
    boot_epoch: i64,
    first_seq: i64,
    last_seq: i64,
}

impl StoreReader {
    /// Write the stations matching `filter` with their samples; returns the sample rows
    /// written.
    pub fn export_stations_csv(
        &self,
        filter: &StationExportFilter,
        out: &mut dyn Write,
    ) -> Result<u64, StoreError> {
        writeln!(out, "{STATIONS_EXPORT_HEADER}")?;
        let mut stmt = self.conn.prepare(
            "SELECT c.id, c.node, c.sensor, c.triad, s.stage, s.idx, s.label, s.ignored, \
             s.truth_x, s.truth_y, s.truth_z, s.boot_epoch, s.first_seq, s.last_seq, s.kind \
             FROM calibration_stations s JOIN calibrations c ON s.session = c.id \
             WHERE (?1 IS NULL OR c.node = ?1) AND (?2 IS NULL OR c.id = ?2) \
             ORDER BY c.id, s.stage, s.idx",
        )?;
        let stations: Vec<StationRow> = stmt
            .query_map(params![filter.node, filter.session], |r| {
                Ok(StationRow {
                    session: r.get(0)?,
                    node: r.get(1)?,
                    sensor: r.get(2)?,
                    triad: r.get(3)?,
                    stage: r.get(4)?,
                    idx: r.get(5)?,
                    label: r.get(6)?,
                    ignored: r.get::<_, i64>(7)? != 0,
                    truth: (r.get::<_, Option<String>>(14)?.as_deref()
                        != Some(super::calibrations::STATION_KIND_UNKNOWN))
                    .then_some([r.get(8)?, r.get(9)?, r.get(10)?]),
                    boot_epoch: r.get(11)?,
                    first_seq: r.get(12)?,
                    last_seq: r.get(13)?,
                })
            })?
            .collect::<Result<_, _>>()?;
        let mut samples = self.conn.prepare(
            "SELECT seq, node_time_ms, kind, ax, ay, az, gx, gy, gz, temp_c FROM samples \
             WHERE origin = ?1 AND sensor = ?2 AND boot_epoch = ?3 AND seq BETWEEN ?4 AND ?5 \
             ORDER BY seq",
        )?;
        let mut n = 0u64;
        for s in &stations {
            let gyro = s.triad == "gyro";
            let truth = s
                .truth
                .map(|t| t.map(|v| v.to_string()))
                .unwrap_or_default();
            let prefix = format!(
                "{},{},{},{},{},{},{},{},{},{},{},{}",
                s.session,
                s.node,
                s.sensor,
                cell(&s.triad),
                cell(&s.stage),
                cell(&format!("{}/{}/{}", s.session, s.stage, s.idx)),
                cell(&s.label),
                u8::from(s.ignored),
                truth[0],
                truth[1],
                truth[2],
                s.boot_epoch,
            );
            let mut rows = samples.query(params![
                s.node,
                s.sensor,
                s.boot_epoch,
                s.first_seq,
                s.last_seq
            ])?;
            while let Some(r) = rows.next()? {
                let base = if gyro { 6 } else { 3 };
                writeln!(
                    out,
                    "{prefix},{},{},{},{},{},{},{}",
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, f64>(base)?,
                    r.get::<_, f64>(base + 1)?,
                    r.get::<_, f64>(base + 2)?,
                    r.get::<_, f64>(9)?,
                )?;
                n += 1;
            }
        }
        out.flush()?;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::calibrations::tests::{captured, session};
    use crate::store::calibrations::{CalibrationWrite, SessionProgress, StoredStation};
    use crate::store::tests::{batch, temp_db};
    use crate::store::{Store, StoreMsg, WriterConfig};

    #[tokio::test]
    async fn stations_come_out_with_their_samples_and_solve_columns() {
        let path = temp_db("stations-export");
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        let id = h
            .new_calibration(session(), SessionProgress::default())
            .await
            .unwrap();
        // Node 3 sensor 1, epoch 2: seqs 0..250 stored; stations on 0..=99 and 100..=199.
        h.send(StoreMsg::Samples {
            batch: batch(3, 1, 2, 0, 250),
            received_ms: 1,
        })
        .await
        .unwrap();
        // Another node's samples in the same range must not leak in.
        h.send(StoreMsg::Samples {
            batch: batch(4, 1, 2, 0, 250),
            received_ms: 1,
        })
        .await
        .unwrap();
        for (idx, (label, seq)) in [("+x, up", 0u32), ("-x up", 100)].into_iter().enumerate() {
            h.send(StoreMsg::Calibration(Box::new(CalibrationWrite::Station {
                session: id,
                station: Box::new(StoredStation {
                    stage: "calibrate".into(),
                    index: idx,
                    station: captured(label, seq),
                    truth_unknown: false,
                }),
                at_ms: 2,
            })))
            .await
            .unwrap();
        }
        h.flush().await.unwrap();
        let r = store.reader().unwrap();
        let mut out = Vec::new();
        let n = r
            .export_stations_csv(&StationExportFilter::default(), &mut out)
            .unwrap();
        assert_eq!(n, 200);
        let text = String::from_utf8(out).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(STATIONS_EXPORT_HEADER));
        let first: Vec<&str> = lines.next().unwrap().splitn(8, ',').collect();
        assert_eq!(
            first[..5],
            [&id.to_string()[..], "3", "1", "accel", "calibrate"]
        );
        assert_eq!(first[5], format!("{id}/calibrate/0"));
        // The label with a comma is quoted.
        assert!(first[6].starts_with("\"+x"), "{first:?}");
        assert_eq!(
            text.lines().filter(|l| l.contains("/calibrate/1,")).count(),
            100
        );
        // Sample seqs of station 1 are 100..=199, in order.
        let seqs: Vec<u32> = text
            .lines()
            .filter(|l| l.contains("/calibrate/1,"))
            .map(|l| l.split(',').nth(12).unwrap().parse().unwrap())
            .collect();
        assert_eq!(seqs, (100..200).collect::<Vec<_>>());

        let mut out = Vec::new();
        let none = StationExportFilter {
            node: Some(4),
            session: None,
        };
        assert_eq!(r.export_stations_csv(&none, &mut out).unwrap(), 0);
        let other = StationExportFilter {
            node: None,
            session: Some(id + 1),
        };
        assert_eq!(r.export_stations_csv(&other, &mut out).unwrap(), 0);
        drop(r);
        tokio::task::spawn_blocking(move || store.close())
            .await
            .unwrap()
            .unwrap();
    }

    #[test]
    fn cells_are_quoted_only_when_needed() {
        assert_eq!(cell("+x up"), "+x up");
        assert_eq!(cell("a,b"), "\"a,b\"");
        assert_eq!(cell("say \"hi\""), "\"say \"\"hi\"\"\"");
    }
}
