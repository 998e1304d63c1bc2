//! The calibration service's records (tables `calibrations` and `calibration_stations`, see
//! [`super::schema`]): a session as created (node, sensor, triad, the plan's text, rig,
//! options, what the session was told at creation), its progress as a whole (state, warnings,
//! the recent log, failure, the solver's report and parameters, the push, the verification
//! report), and every captured station (truth, mean, covariance, count, temperature, the
//! sample range it came from, its re-captures). Writes run on the writer thread
//! ([`CalibrationWrite`], inside its transactions); reads on any [`StoreReader`].
//!
//! The session's progress is written whole at each change (it is small and changes a few
//! times per station); stations are written once, when captured. Complex values are JSON of
//! their own serde types (the report, parameters, verification report, re-captures), so a
//! resumed session gets back exactly what it had.

use borelink_api::{CalibrationFailure, CalibrationLogLine};
use borelink_calib::{SolveReport, Station, TriadParams};
use borelink_capture::{CapturedStation, Recapture, SampleRange, VerifyReport, VerifyStation};
use borelink_proto::{NodeId, SampleKind, Triad};
use rusqlite::{params, Connection, OptionalExtension, Row};

use super::{StoreError, StoreReader};

/// A session as created: what it was asked and what it was told.
#[derive(Clone, Debug, PartialEq)]
pub struct NewSession {
    pub node: NodeId,
    pub sensor: u8,
    pub triad: Triad,
    /// The plan's name in messages (its file name).
    pub plan_name: String,
    /// The plan file's text, as posted (parsed again on resume).
    pub plan_text: String,
    /// The rig as given (`prompt` or `tcp://HOST:PORT`).
    pub rig: String,
    pub push: bool,
    pub verify: bool,
    pub samples: Option<u32>,
    pub settle_s: Option<f64>,
    /// The node's sample rate at creation, Hz.
    pub rate_hz: f64,
    /// The output kind to restore after verification.
    pub restore_output: SampleKind,
    /// Another sensor's corrected verification stations (for the agreement figure).
    pub reference: Option<(u8, Vec<VerifyStation>)>,
    pub created_ms: i64,
}

/// The push step as stored: the push's id and version, and its outcome once known
/// (`outcome`: `applied`, `rejected`, `failed`, or `refused` when the gateway refused the
/// set before signing; `reason` for all but `applied`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredPush {
    pub id: Option<i64>,
    pub version: Option<u64>,
    pub outcome: Option<String>,
    pub reason: Option<String>,
}

/// The part of a session that changes, written whole.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionProgress {
    /// `borelink_api::calibration::state` name.
    pub state: String,
    pub stations_done: usize,
    pub stations_total: usize,
    pub warnings: Vec<String>,
    /// The most recent log lines, oldest first (bounded by the service).
    pub log: Vec<CalibrationLogLine>,
    pub failure: Option<CalibrationFailure>,
    pub report: Option<SolveReport>,
    pub params: Option<TriadParams>,
    pub push: Option<StoredPush>,
    pub verify: Option<VerifyReport>,
    pub updated_ms: i64,
}

/// A session read back.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionRow {
    pub id: i64,
    pub session: NewSession,
    pub progress: SessionProgress,
}

/// A captured station of a session, in its stage at its index.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredStation {
    /// `borelink_api::calibration::stage` name.
    pub stage: String,
    pub index: usize,
    pub station: CapturedStation,
    /// A fixture-free plan's pose: the truth is not known (stored as zeros with the
    /// column `kind = 'unknown'`).
    pub truth_unknown: bool,
}

/// `calibration_stations.kind` of a fixture-free pose (no truth).
pub const STATION_KIND_UNKNOWN: &str = "unknown";

/// Calibration writes (`StoreMsg::Calibration`).
#[derive(Debug)]
pub enum CalibrationWrite {
    /// The session's progress changed.
    Progress {
        id: i64,
        progress: Box<SessionProgress>,
    },
    /// A session that cannot be run (not even read back) is failed: only its state and
    /// failure are written.
    Fail {
        id: i64,
        /// `borelink_api::calibration::failure` name.
        kind: String,
        message: String,
        at_ms: i64,
    },
    /// A station was captured (a re-written station replaces the stored one).
    Station {
        session: i64,
        station: Box<StoredStation>,
        at_ms: i64,
    },
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Encode(e.to_string()))
}

fn opt_json<T: serde::Serialize>(v: &Option<T>) -> Result<Option<String>, StoreError> {
    v.as_ref().map(json).transpose()
}

fn from_json<T: serde::de::DeserializeOwned>(what: &str, s: &str) -> Result<T, StoreError> {
    serde_json::from_str(s).map_err(|e| StoreError::Encode(format!("stored {what}: {e}")))
}

fn opt_from_json<T: serde::de::DeserializeOwned>(
    what: &str,
    s: Option<String>,
) -> Result<Option<T>, StoreError> {
    s.map(|s| from_json(what, &s)).transpose()
}

fn u64_col(v: Option<u64>) -> Option<i64> {
    v.map(|v| i64::try_from(v).unwrap_or(i64::MAX))
}

/// Inserts a new session with its first progress; its id (writer side).
pub(super) fn insert_session(
    conn: &Connection,
    s: &NewSession,
    p: &SessionProgress,
) -> Result<i64, StoreError> {
    conn.prepare_cached(
        "INSERT INTO calibrations (node, sensor, triad, plan_name, plan_text, rig, push, verify, \
         samples, settle_s, rate_hz, restore_output, reference_json, state, created_ms, updated_ms) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?15)",
    )?
    .execute(params![
        s.node,
        s.sensor,
        s.triad.as_str(),
        s.plan_name,
        s.plan_text,
        s.rig,
        s.push,
        s.verify,
        s.samples,
        s.settle_s,
        s.rate_hz,
        s.restore_output.as_str(),
        opt_json(&s.reference)?,
        p.state,
        s.created_ms,
    ])?;
    let id = conn.last_insert_rowid();
    update_progress(conn, id, p)?;
    Ok(id)
}

/// Writes a session's progress (writer side).
pub(super) fn update_progress(
    conn: &Connection,
    id: i64,
    p: &SessionProgress,
) -> Result<(), StoreError> {
    let push = p.push.clone().unwrap_or(StoredPush {
        id: None,
        version: None,
        outcome: None,
        reason: None,
    });
    conn.prepare_cached(
        "UPDATE calibrations SET state = ?2, stations_done = ?3, stations_total = ?4, \
         warnings_json = ?5, log_json = ?6, failure_kind = ?7, failure_message = ?8, \
         report_json = ?9, params_json = ?10, push_id = ?11, push_version = ?12, \
         push_outcome = ?13, push_reason = ?14, verify_json = ?15, updated_ms = ?16 WHERE id = ?1",
    )?
    .execute(params![
        id,
        p.state,
        p.stations_done as i64,
        p.stations_total as i64,
        json(&p.warnings)?,
        json(&p.log)?,
        p.failure.as_ref().map(|f| f.kind.clone()),
        p.failure.as_ref().map(|f| f.message.clone()),
        opt_json(&p.report)?,
        opt_json(&p.params)?,
        push.id,
        u64_col(push.version),
        push.outcome,
        push.reason,
        opt_json(&p.verify)?,
        p.updated_ms,
    ])?;
    Ok(())
}

/// Records a captured station (writer side).
pub(super) fn insert_station(
    conn: &Connection,
    session: i64,
    s: &StoredStation,
    at_ms: i64,
) -> Result<(), StoreError> {
    let st = &s.station.station;
    conn.prepare_cached(
        "INSERT OR REPLACE INTO calibration_stations (session, stage, idx, label, \
         truth_x, truth_y, truth_z, mean_x, mean_y, mean_z, cov_json, n, temp_c, \
         boot_epoch, first_seq, last_seq, recaptures, recaptures_json, ignored, captured_ms, \
         kind, turn_json) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21, ?22)",
    )?
    .execute(params![
        session,
        s.stage,
        s.index as i64,
        st.label,
        st.truth[0],
        st.truth[1],
        st.truth[2],
        st.mean[0],
        st.mean[1],
        st.mean[2],
        opt_json(&st.cov)?,
        st.n as i64,
        st.temp_c,
        s.station.range.boot_epoch,
        s.station.range.first_seq,
        s.station.range.last_seq,
        s.station.recaptures.len() as i64,
        json(&s.station.recaptures)?,
        u64_col(Some(s.station.ignored)),
        at_ms,
        s.truth_unknown.then_some(STATION_KIND_UNKNOWN),
        opt_json(&s.station.turn)?,
    ])?;
    Ok(())
}

/// Applies one write (writer side).
pub(super) fn write(conn: &Connection, w: &CalibrationWrite) -> Result<(), StoreError> {
    match w {
        CalibrationWrite::Progress { id, progress } => update_progress(conn, *id, progress),
        CalibrationWrite::Station {
            session,
            station,
            at_ms,
        } => insert_station(conn, *session, station, *at_ms),
        CalibrationWrite::Fail {
            id,
            kind,
            message,
            at_ms,
        } => {
            conn.prepare_cached(
                "UPDATE calibrations SET state = ?2, failure_kind = ?3, failure_message = ?4, \
                 updated_ms = ?5 WHERE id = ?1",
            )?
            .execute(params![
                id,
                borelink_api::calibration::state::FAILED,
                kind,
                message,
                at_ms
            ])?;
            Ok(())
        }
    }
}

const SESSION_COLUMNS: &str = "SELECT id, node, sensor, triad, plan_name, plan_text, rig, push, \
    verify, samples, settle_s, rate_hz, restore_output, reference_json, state, stations_done, \
    stations_total, warnings_json, log_json, failure_kind, failure_message, report_json, \
    params_json, push_id, push_version, push_outcome, push_reason, verify_json, created_ms, \
    updated_ms FROM calibrations";

/// Columns of a session row as read (decoded after the query, so a damaged row names what is
/// wrong instead of failing the whole list).
struct RawSession {
    id: i64,
    node: i64,
    sensor: i64,
    triad: String,
    plan_name: String,
    plan_text: String,
    rig: String,
    push: bool,
    verify: bool,
    samples: Option<i64>,
    settle_s: Option<f64>,
    rate_hz: f64,
    restore_output: String,
    reference_json: Option<String>,
    state: String,
    stations_done: i64,
    stations_total: i64,
    warnings_json: String,
    log_json: String,
    failure_kind: Option<String>,
    failure_message: Option<String>,
    report_json: Option<String>,
    params_json: Option<String>,
    push_id: Option<i64>,
    push_version: Option<i64>,
    push_outcome: Option<String>,
    push_reason: Option<String>,
    verify_json: Option<String>,
    created_ms: i64,
    updated_ms: i64,
}

fn raw_session(r: &Row<'_>) -> rusqlite::Result<RawSession> {
    Ok(RawSession {
        id: r.get(0)?,
        node: r.get(1)?,
        sensor: r.get(2)?,
        triad: r.get(3)?,
        plan_name: r.get(4)?,
        plan_text: r.get(5)?,
        rig: r.get(6)?,
        push: r.get(7)?,
        verify: r.get(8)?,
        samples: r.get(9)?,
        settle_s: r.get(10)?,
        rate_hz: r.get(11)?,
        restore_output: r.get(12)?,
        reference_json: r.get(13)?,
        state: r.get(14)?,
        stations_done: r.get(15)?,
        stations_total: r.get(16)?,
        warnings_json: r.get(17)?,
        log_json: r.get(18)?,
        failure_kind: r.get(19)?,
        failure_message: r.get(20)?,
        report_json: r.get(21)?,
        params_json: r.get(22)?,
        push_id: r.get(23)?,
        push_version: r.get(24)?,
        push_outcome: r.get(25)?,
        push_reason: r.get(26)?,
        verify_json: r.get(27)?,
        created_ms: r.get(28)?,
        updated_ms: r.get(29)?,
    })
}

fn bad(what: &str, id: i64, v: impl std::fmt::Display) -> StoreError {
    StoreError::Encode(format!("calibration {id}: bad {what} {v}"))
}

impl RawSession {
    fn decode(self) -> Result<SessionRow, StoreError> {
        let id = self.id;
        let triad: Triad = self
            .triad
            .parse()
            .map_err(|_| bad("triad", id, &self.triad))?;
        let restore_output = SampleKind::from_name(&self.restore_output)
            .ok_or_else(|| bad("restore_output", id, &self.restore_output))?;
        let failure = match (self.failure_kind, self.failure_message) {
            (Some(kind), message) => Some(CalibrationFailure {
                kind,
                message: message.unwrap_or_default(),
            }),
            (None, _) => None,
        };
        let push = (self.push_id.is_some() || self.push_outcome.is_some()).then(|| StoredPush {
            id: self.push_id,
            version: self.push_version.map(|v| v.max(0) as u64),
            outcome: self.push_outcome,
            reason: self.push_reason,
        });
        Ok(SessionRow {
            id,
            session: NewSession {
                node: NodeId::try_from(self.node).map_err(|_| bad("node", id, self.node))?,
                sensor: u8::try_from(self.sensor).map_err(|_| bad("sensor", id, self.sensor))?,
                triad,
                plan_name: self.plan_name,
                plan_text: self.plan_text,
                rig: self.rig,
                push: self.push,
                verify: self.verify,
                samples: self
                    .samples
                    .map(|n| u32::try_from(n).map_err(|_| bad("samples", id, n)))
                    .transpose()?,
                settle_s: self.settle_s,
                rate_hz: self.rate_hz,
                restore_output,
                reference: opt_from_json("reference", self.reference_json)?,
                created_ms: self.created_ms,
            },
            progress: SessionProgress {
                state: self.state,
                stations_done: self.stations_done.max(0) as usize,
                stations_total: self.stations_total.max(0) as usize,
                warnings: from_json("warnings", &self.warnings_json)?,
                log: from_json("log", &self.log_json)?,
                failure,
                report: opt_from_json("report", self.report_json)?,
                params: opt_from_json("params", self.params_json)?,
                push,
                verify: opt_from_json("verify report", self.verify_json)?,
                updated_ms: self.updated_ms,
            },
        })
    }
}

fn station_row(r: &Row<'_>) -> rusqlite::Result<(StoredStation, String, Option<String>)> {
    let station = StoredStation {
        stage: r.get(0)?,
        index: r.get::<_, i64>(1)?.max(0) as usize,
        station: CapturedStation {
            station: Station {
                label: r.get(2)?,
                truth: [r.get(3)?, r.get(4)?, r.get(5)?],
                mean: [r.get(6)?, r.get(7)?, r.get(8)?],
                cov: None,
                n: r.get::<_, i64>(10)?.max(0) as usize,
                temp_c: r.get(11)?,
            },
            range: SampleRange {
                boot_epoch: r.get(12)?,
                first_seq: r.get(13)?,
                last_seq: r.get(14)?,
            },
            recaptures: Vec::new(),
            ignored: r.get::<_, i64>(16)?.max(0) as u64,
            turn: None,
        },
        truth_unknown: r.get::<_, Option<String>>(17)?.as_deref() == Some(STATION_KIND_UNKNOWN),
    };
    Ok((station, r.get(15)?, r.get(9)?))
}

impl StoreReader {
    /// Every session, newest first (at most `limit`).
    pub fn calibrations(&self, limit: usize) -> Result<Vec<SessionRow>, StoreError> {
        let sql = format!("{SESSION_COLUMNS} ORDER BY id DESC LIMIT ?1");
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let raw: Vec<RawSession> = self
            .conn
            .prepare_cached(&sql)?
            .query_map([limit], raw_session)?
            .collect::<Result<_, _>>()?;
        raw.into_iter().map(RawSession::decode).collect()
    }

    /// One session.
    pub fn calibration(&self, id: i64) -> Result<Option<SessionRow>, StoreError> {
        let sql = format!("{SESSION_COLUMNS} WHERE id = ?1");
        let raw = self
            .conn
            .prepare_cached(&sql)?
            .query_row([id], raw_session)
            .optional()?;
        raw.map(RawSession::decode).transpose()
    }

    /// Ids of the sessions not finished (`state` not in `finished`), oldest first.
    pub fn unfinished_calibrations(&self, finished: &[&str]) -> Result<Vec<i64>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT id, state FROM calibrations ORDER BY id")?;
        let rows = stmt.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)))?;
        let mut out = Vec::new();
        for row in rows {
            let (id, state) = row?;
            if !finished.contains(&state.as_str()) {
                out.push(id);
            }
        }
        Ok(out)
    }

    /// A session's captured stations, by stage then index.
    pub fn calibration_stations(&self, session: i64) -> Result<Vec<StoredStation>, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT stage, idx, label, truth_x, truth_y, truth_z, mean_x, mean_y, mean_z, \
             cov_json, n, temp_c, boot_epoch, first_seq, last_seq, recaptures_json, ignored, \
             kind, turn_json \
             FROM calibration_stations WHERE session = ?1 ORDER BY stage, idx",
        )?;
        let rows: Vec<_> = stmt
            .query_map([session], |r| {
                let (s, recaptures, cov) = station_row(r)?;
                Ok((s, recaptures, cov, r.get::<_, Option<String>>(18)?))
            })?
            .collect::<Result<_, _>>()?;
        let mut out = Vec::with_capacity(rows.len());
        for (mut s, recaptures, cov, turn) in rows {
            s.station.recaptures = from_json::<Vec<Recapture>>("re-captures", &recaptures)?;
            s.station.station.cov = opt_from_json("covariance", cov)?;
            s.station.turn = opt_from_json("turn", turn)?;
            out.push(s);
        }
        Ok(out)
    }

    /// The corrected verification stations of the latest session of `node` and `triad` on
    /// another sensor than `sensor` that finished `done` with a verification report:
    /// (that sensor, its stations).
    pub fn calibration_reference(
        &self,
        node: NodeId,
        sensor: u8,
        triad: Triad,
        done: &str,
    ) -> Result<Option<(u8, Vec<VerifyStation>)>, StoreError> {
        let row: Option<(i64, String)> = self
            .conn
            .prepare_cached(
                "SELECT sensor, verify_json FROM calibrations WHERE node = ?1 AND sensor != ?2 \
                 AND triad = ?3 AND state = ?4 AND verify_json IS NOT NULL ORDER BY id DESC LIMIT 1",
            )?
            .query_row(params![node, sensor, triad.as_str(), done], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })
            .optional()?;
        let Some((other, verify)) = row else {
            return Ok(None);
        };
        let report: VerifyReport = from_json("verify report", &verify)?;
        let other = u8::try_from(other).map_err(|_| bad("sensor", 0, other))?;
        Ok(Some((other, report.stations)))
    }

    /// The rate (Hz) and output kind of (`node`, `sensor`)'s stream as last delivered, if it
    /// has delivered anything.
    pub fn sensor_stream(
        &self,
        node: NodeId,
        sensor: u8,
    ) -> Result<Option<(u16, SampleKind)>, StoreError> {
        let row: Option<(i64, String)> = self
            .conn
            .prepare_cached(
                "SELECT rate_hz, kind FROM sensor_streams WHERE origin = ?1 AND sensor = ?2",
            )?
            .query_row(params![node, sensor], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let Some((rate, kind)) = row else {
            return Ok(None);
        };
        let rate = u16::try_from(rate).map_err(|_| {
            StoreError::Encode(format!("sensor stream {node}/{sensor}: bad rate_hz {rate}"))
        })?;
        Ok(SampleKind::from_name(&kind).map(|k| (rate, k)))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::store::{Store, StoreMsg, WriterConfig};

    pub(crate) fn session() -> NewSession {
        NewSession {
            node: 3,
            sensor: 1,
            triad: Triad::Accel,
            plan_name: "six-position.toml".into(),
            plan_text: "name = \"x\"".into(),
            rig: "tcp://127.0.0.1:7901".into(),
            push: true,
            verify: true,
            samples: Some(200),
            settle_s: Some(0.5),
            rate_hz: 100.0,
            restore_output: SampleKind::Raw,
            reference: Some((
                0,
                vec![VerifyStation {
                    label: "v0".into(),
                    truth: [0.0, 0.0, 9.8],
                    raw_mean: [0.1, 0.0, 9.9],
                    corrected_mean: [0.0, 0.0, 9.8],
                    corrected_std_error: [1e-4; 3],
                }],
            )),
            created_ms: 1_000,
        }
    }

    pub(crate) fn captured(label: &str, seq: u32) -> CapturedStation {
        CapturedStation {
            station: Station {
                label: label.into(),
                truth: [0.0, 0.0, 9.80665],
                mean: [0.1 + f64::EPSILON, -0.2, 9.9],
                cov: Some([[1e-4, 1e-6, 0.0], [1e-6, 2e-4, 0.0], [0.0, 0.0, 3e-4]]),
                n: 100,
                temp_c: Some(25.125),
            },
            range: SampleRange {
                boot_epoch: 2,
                first_seq: seq,
                last_seq: seq + 99,
            },
            recaptures: vec![Recapture::Gap {
                boot_epoch: 2,
                expected: 7,
                got: 9,
            }],
            ignored: 4,
            turn: None,
        }
    }

    #[tokio::test]
    async fn sessions_and_stations_round_trip() {
        let path = crate::store::tests::temp_db("calibrations");
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        let mut progress = SessionProgress {
            state: "awaiting_rig".into(),
            stations_total: 14,
            updated_ms: 1_000,
            ..SessionProgress::default()
        };
        let id = h
            .new_calibration(session(), progress.clone())
            .await
            .unwrap();
        let stations = [
            StoredStation {
                stage: "calibrate".into(),
                index: 1,
                // A known-angle turn: its integration comes back exactly.
                station: CapturedStation {
                    turn: Some(Box::new(borelink_calib::TurnRecord {
                        label: "b".into(),
                        angle_deg: [360.0, 0.0, 0.0],
                        n: 351,
                        duration_s: 3.5 + f64::EPSILON,
                        integral: [363.1, -0.7, 1.25],
                        sum_w2: 0.0349,
                        mean: [103.7, -0.2, 0.35],
                        cov: None,
                    })),
                    ..captured("b", 200)
                },
                truth_unknown: false,
            },
            StoredStation {
                stage: "calibrate".into(),
                index: 0,
                station: captured("a", 0),
                truth_unknown: false,
            },
            StoredStation {
                stage: "verify_raw".into(),
                index: 0,
                station: captured("v", 400),
                // A fixture-free pose: the kind column round-trips.
                truth_unknown: true,
            },
        ];
        for s in &stations {
            h.send(StoreMsg::Calibration(Box::new(CalibrationWrite::Station {
                session: id,
                station: Box::new(s.clone()),
                at_ms: 2_000,
            })))
            .await
            .unwrap();
        }
        progress.state = "pushing".into();
        progress.stations_done = 3;
        progress.warnings = vec!["w".into()];
        progress.log = vec![CalibrationLogLine {
            at_ms: 5,
            message: "station 0 done".into(),
        }];
        progress.failure = Some(CalibrationFailure {
            kind: "push_failed".into(),
            message: "m".into(),
        });
        progress.params = Some(TriadParams::IDENTITY);
        progress.push = Some(StoredPush {
            id: Some(9),
            version: Some(4),
            outcome: None,
            reason: None,
        });
        progress.updated_ms = 3_000;
        h.send(StoreMsg::Calibration(Box::new(
            CalibrationWrite::Progress {
                id,
                progress: Box::new(progress.clone()),
            },
        )))
        .await
        .unwrap();
        h.flush().await.unwrap();

        let r = store.reader().unwrap();
        let row = r.calibration(id).unwrap().unwrap();
        assert_eq!(row.session, session());
        assert_eq!(row.progress, progress);
        assert_eq!(r.calibrations(10).unwrap(), vec![row]);
        assert_eq!(r.calibration(id + 1).unwrap(), None);
        let back = r.calibration_stations(id).unwrap();
        assert_eq!(
            back,
            vec![
                stations[1].clone(),
                stations[0].clone(),
                stations[2].clone()
            ]
        );
        assert_eq!(r.unfinished_calibrations(&["done"]).unwrap(), vec![id]);
        assert!(r.unfinished_calibrations(&["pushing"]).unwrap().is_empty());
        // No finished verified session of another sensor yet.
        assert_eq!(
            r.calibration_reference(3, 0, Triad::Accel, "done").unwrap(),
            None
        );
        drop(r);
        tokio::task::spawn_blocking(move || store.close())
            .await
            .unwrap()
            .unwrap();
    }

    #[tokio::test]
    async fn reference_is_the_latest_done_verified_session_of_another_sensor() {
        let path = crate::store::tests::temp_db("calibration-reference");
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        let report = |label: &str| VerifyReport {
            triad: Triad::Accel,
            error_before: 0.1,
            error_after: 0.001,
            noise_floor: 0.001,
            unit: "m/s^2".into(),
            per_axis: Vec::new(),
            stations: vec![VerifyStation {
                label: label.into(),
                truth: [0.0, 0.0, 9.8],
                raw_mean: [0.0; 3],
                corrected_mean: [0.0; 3],
                corrected_std_error: [0.0; 3],
            }],
            params_version: 1,
            agreement: None,
            gravity_magnitude: None,
        };
        // Sensor 0: an older and a newer done+verified session, and a failed one.
        for (label, state) in [("old", "done"), ("new", "done"), ("failed", "failed")] {
            let mut s = session();
            s.sensor = 0;
            let progress = SessionProgress {
                state: state.into(),
                verify: Some(report(label)),
                ..SessionProgress::default()
            };
            h.new_calibration(s, progress).await.unwrap();
        }
        h.send(StoreMsg::Samples {
            batch: crate::store::tests::batch(3, 1, 1, 0, 2),
            received_ms: 1,
        })
        .await
        .unwrap();
        // Sensor 2 of the same node at its own rate, corrected, delivered last.
        let mut other = crate::store::tests::batch(3, 2, 1, 0, 2);
        other.rate_hz = 20;
        other.kind = SampleKind::Corrected;
        h.send(StoreMsg::Samples {
            batch: other,
            received_ms: 2,
        })
        .await
        .unwrap();
        h.flush().await.unwrap();
        let r = store.reader().unwrap();
        let (sensor, stations) = r
            .calibration_reference(3, 1, Triad::Accel, "done")
            .unwrap()
            .unwrap();
        assert_eq!((sensor, stations[0].label.as_str()), (0, "new"));
        // Not its own sensor, not another triad.
        assert_eq!(
            r.calibration_reference(3, 0, Triad::Accel, "done").unwrap(),
            None
        );
        assert_eq!(
            r.calibration_reference(3, 1, Triad::Gyro, "done").unwrap(),
            None
        );
        // Each sensor's own stream, whatever the node's other sensors send.
        assert_eq!(r.sensor_stream(3, 1).unwrap(), Some((100, SampleKind::Raw)));
        assert_eq!(
            r.sensor_stream(3, 2).unwrap(),
            Some((20, SampleKind::Corrected))
        );
        assert_eq!(r.sensor_stream(3, 0).unwrap(), None);
        drop(r);
        tokio::task::spawn_blocking(move || store.close())
            .await
            .unwrap()
            .unwrap();
    }
}
