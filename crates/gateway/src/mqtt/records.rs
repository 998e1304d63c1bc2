//! The gateway's non-sample records on MQTT (issue 13): node status reports, pushes of
//! parameter sets as their state changes, and finished calibration sessions, each as a
//! `DDATA` of the node's device with its own metric folder (`status/`, `push/`,
//! `calibration/`). Owns their metric names and Sparkplug data types ([`DECLARED`], which
//! every `DBIRTH` declares, so a later `DDATA` carries only born metrics) and the conversion
//! of the store's rows into metrics. Pure: the rows come from `mqtt::source`, the planner
//! (`mqtt::plan`) queues and acknowledges them.

use borelink_api::PushInfo;
use borelink_proto::SensorStatus;

use super::sparkplug::{datatype as dt, DataSet, DataSetValue, DataSetValueKind, Metric, Row};
use crate::store::calibrations::SessionRow;

/// Which kind of record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RecordKind {
    Status,
    Push,
    Calibration,
}

impl RecordKind {
    /// The name in `mqtt_published.record` and in the metric folder.
    pub fn as_str(self) -> &'static str {
        match self {
            RecordKind::Status => "status",
            RecordKind::Push => "push",
            RecordKind::Calibration => "calibration",
        }
    }
}

/// One record ready for publication: the device it belongs to, its key (kind, store id,
/// state: what the consumer deduplicates by and what an acknowledgement marks done) and its
/// metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub kind: RecordKind,
    /// The node (device `node-<origin>`).
    pub origin: u16,
    /// `status_snapshots.id`, `pushes.id` or `calibrations.id`.
    pub id: i64,
    /// The push's or session's state (empty for a status report: a snapshot never changes).
    pub state: String,
    pub metrics: Vec<Metric>,
}

impl Record {
    /// The key an acknowledgement marks done.
    pub fn key(&self) -> (RecordKind, i64, String) {
        (self.kind, self.id, self.state.clone())
    }
}

/// A node's status report as stored (`status_snapshots`).
#[derive(Clone, Debug, PartialEq)]
pub struct StatusRow {
    pub id: i64,
    pub node: u16,
    pub received_ms: u64,
    pub boot_epoch: u32,
    pub uptime_s: u64,
    pub parent: Option<u16>,
    pub rank: u32,
    pub hops: u32,
    pub link_quality: u32,
    pub queue_bytes: u64,
    pub frames_dropped: u64,
    pub sensors: Vec<SensorStatus>,
}

/// Metric names (the folders are a contract: `docs/integration.md`).
pub mod names {
    pub const STATUS_ID: &str = "status/id";
    pub const STATUS_RECEIVED_MS: &str = "status/received_ms";
    pub const STATUS_BOOT_EPOCH: &str = "status/boot_epoch";
    pub const STATUS_UPTIME_S: &str = "status/uptime_s";
    pub const STATUS_PARENT: &str = "status/parent";
    pub const STATUS_RANK: &str = "status/rank";
    pub const STATUS_HOPS: &str = "status/hops";
    pub const STATUS_LINK_QUALITY: &str = "status/link_quality";
    pub const STATUS_QUEUE_BYTES: &str = "status/queue_bytes";
    pub const STATUS_FRAMES_DROPPED: &str = "status/frames_dropped";
    pub const STATUS_SENSORS: &str = "status/sensors";

    pub const PUSH_ID: &str = "push/id";
    pub const PUSH_SENSOR: &str = "push/sensor";
    pub const PUSH_TRIAD: &str = "push/triad";
    pub const PUSH_VERSION: &str = "push/version";
    pub const PUSH_STATE: &str = "push/state";
    pub const PUSH_REASON: &str = "push/reason";
    pub const PUSH_ATTEMPTS: &str = "push/attempts";
    pub const PUSH_CREATED_MS: &str = "push/created_ms";
    pub const PUSH_UPDATED_MS: &str = "push/updated_ms";
    pub const PUSH_FINISHED_MS: &str = "push/finished_ms";
    pub const PUSH_PUSHED_BY: &str = "push/pushed_by";
    pub const PUSH_ROLLBACK_OF: &str = "push/rollback_of";

    pub const CAL_ID: &str = "calibration/id";
    pub const CAL_SENSOR: &str = "calibration/sensor";
    pub const CAL_TRIAD: &str = "calibration/triad";
    pub const CAL_PLAN: &str = "calibration/plan";
    pub const CAL_STATE: &str = "calibration/state";
    pub const CAL_FAILURE_KIND: &str = "calibration/failure_kind";
    pub const CAL_FAILURE_MESSAGE: &str = "calibration/failure_message";
    pub const CAL_STATIONS: &str = "calibration/stations";
    pub const CAL_N_PARAMS: &str = "calibration/n_params";
    pub const CAL_CONDITION_NUMBER: &str = "calibration/condition_number";
    pub const CAL_RESIDUAL_RMS: &str = "calibration/residual_rms";
    pub const CAL_REDUCED_CHI2: &str = "calibration/reduced_chi2";
    pub const CAL_PUSH_VERSION: &str = "calibration/push_version";
    pub const CAL_PUSH_OUTCOME: &str = "calibration/push_outcome";
    pub const CAL_VERIFY_ERROR_BEFORE: &str = "calibration/verify_error_before";
    pub const CAL_VERIFY_ERROR_AFTER: &str = "calibration/verify_error_after";
    pub const CAL_VERIFY_NOISE_FLOOR: &str = "calibration/verify_noise_floor";
    pub const CAL_VERIFY_UNIT: &str = "calibration/verify_unit";
    pub const CAL_UPDATED_MS: &str = "calibration/updated_ms";
}

use names::*;

/// Every record metric with its data type: what a device's `DBIRTH` declares (as nulls)
/// beside the samples' metrics.
pub const DECLARED: &[(&str, u32)] = &[
    (STATUS_ID, dt::UINT64),
    (STATUS_RECEIVED_MS, dt::UINT64),
    (STATUS_BOOT_EPOCH, dt::UINT32),
    (STATUS_UPTIME_S, dt::UINT64),
    (STATUS_PARENT, dt::UINT16),
    (STATUS_RANK, dt::UINT32),
    (STATUS_HOPS, dt::UINT32),
    (STATUS_LINK_QUALITY, dt::UINT32),
    (STATUS_QUEUE_BYTES, dt::UINT64),
    (STATUS_FRAMES_DROPPED, dt::UINT64),
    (STATUS_SENSORS, dt::DATASET),
    (PUSH_ID, dt::UINT64),
    (PUSH_SENSOR, dt::UINT32),
    (PUSH_TRIAD, dt::STRING),
    (PUSH_VERSION, dt::UINT64),
    (PUSH_STATE, dt::STRING),
    (PUSH_REASON, dt::STRING),
    (PUSH_ATTEMPTS, dt::UINT32),
    (PUSH_CREATED_MS, dt::UINT64),
    (PUSH_UPDATED_MS, dt::UINT64),
    (PUSH_FINISHED_MS, dt::UINT64),
    (PUSH_PUSHED_BY, dt::STRING),
    (PUSH_ROLLBACK_OF, dt::UINT64),
    (CAL_ID, dt::UINT64),
    (CAL_SENSOR, dt::UINT32),
    (CAL_TRIAD, dt::STRING),
    (CAL_PLAN, dt::STRING),
    (CAL_STATE, dt::STRING),
    (CAL_FAILURE_KIND, dt::STRING),
    (CAL_FAILURE_MESSAGE, dt::STRING),
    (CAL_STATIONS, dt::UINT32),
    (CAL_N_PARAMS, dt::UINT32),
    (CAL_CONDITION_NUMBER, dt::DOUBLE),
    (CAL_RESIDUAL_RMS, dt::DOUBLE),
    (CAL_REDUCED_CHI2, dt::DOUBLE),
    (CAL_PUSH_VERSION, dt::UINT64),
    (CAL_PUSH_OUTCOME, dt::STRING),
    (CAL_VERIFY_ERROR_BEFORE, dt::DOUBLE),
    (CAL_VERIFY_ERROR_AFTER, dt::DOUBLE),
    (CAL_VERIFY_NOISE_FLOOR, dt::DOUBLE),
    (CAL_VERIFY_UNIT, dt::STRING),
    (CAL_UPDATED_MS, dt::UINT64),
];

/// Columns of the `status/sensors` data set (one row per sensor of the report).
pub const SENSOR_COLUMNS: [&str; 5] = [
    "sensor",
    "next_seq",
    "oldest_retained_seq",
    "accel_params_version",
    "gyro_params_version",
];

const SENSOR_TYPES: [u32; 5] = [dt::UINT32, dt::UINT32, dt::UINT32, dt::UINT64, dt::UINT64];

/// The `status/sensors` data set of `rows` (empty: the `DBIRTH` template).
pub fn sensors_dataset(sensors: &[SensorStatus]) -> DataSet {
    let v = |k| DataSetValue { value: Some(k) };
    DataSet {
        num_of_columns: Some(SENSOR_COLUMNS.len() as u64),
        columns: SENSOR_COLUMNS.iter().map(|c| c.to_string()).collect(),
        types: SENSOR_TYPES.to_vec(),
        rows: sensors
            .iter()
            .map(|s| Row {
                elements: vec![
                    v(DataSetValueKind::IntValue(u32::from(s.sensor))),
                    v(DataSetValueKind::IntValue(s.next_seq)),
                    v(DataSetValueKind::IntValue(s.oldest_retained_seq)),
                    v(DataSetValueKind::LongValue(s.accel_params_version)),
                    v(DataSetValueKind::LongValue(s.gyro_params_version)),
                ],
            })
            .collect(),
    }
}

/// The `DBIRTH` declarations of every record metric (null values; the data set with its
/// columns).
pub fn birth_metrics() -> Vec<Metric> {
    DECLARED
        .iter()
        .map(|&(name, ty)| {
            if ty == dt::DATASET {
                Metric::dataset(name, sensors_dataset(&[]))
            } else {
                Metric::null(name, ty)
            }
        })
        .collect()
}

fn opt_u64(name: &str, v: Option<u64>) -> Metric {
    v.map_or_else(|| Metric::null(name, dt::UINT64), |v| Metric::u64(name, v))
}

fn opt_str(name: &str, v: Option<&str>) -> Metric {
    v.map_or_else(
        || Metric::null(name, dt::STRING),
        |v| Metric::string(name, v),
    )
}

fn opt_f64(name: &str, v: Option<f64>) -> Metric {
    v.filter(|x| x.is_finite()).map_or_else(
        || Metric::null(name, dt::DOUBLE),
        |v| Metric::double(name, v),
    )
}

/// A store id as a metric value (ids are positive: `INTEGER PRIMARY KEY`).
fn id_u64(id: i64) -> u64 {
    u64::try_from(id).unwrap_or(0)
}

/// A time in unix ms as a metric value (`None` before 1970, which the store never writes).
fn ms(v: i64) -> Option<u64> {
    u64::try_from(v).ok()
}

/// A node's status report.
pub fn status(s: &StatusRow) -> Record {
    let metrics = vec![
        Metric::u64(STATUS_ID, id_u64(s.id)),
        Metric::u64(STATUS_RECEIVED_MS, s.received_ms),
        Metric::u32(STATUS_BOOT_EPOCH, s.boot_epoch),
        Metric::u64(STATUS_UPTIME_S, s.uptime_s),
        s.parent.map_or_else(
            || Metric::null(STATUS_PARENT, dt::UINT16),
            |p| Metric::u16(STATUS_PARENT, p),
        ),
        Metric::u32(STATUS_RANK, s.rank),
        Metric::u32(STATUS_HOPS, s.hops),
        Metric::u32(STATUS_LINK_QUALITY, s.link_quality),
        Metric::u64(STATUS_QUEUE_BYTES, s.queue_bytes),
        Metric::u64(STATUS_FRAMES_DROPPED, s.frames_dropped),
        Metric::dataset(STATUS_SENSORS, sensors_dataset(&s.sensors)),
    ];
    Record {
        kind: RecordKind::Status,
        origin: s.node,
        id: s.id,
        state: String::new(),
        metrics,
    }
}

/// A push in its current state.
pub fn push(p: &PushInfo) -> Record {
    let metrics = vec![
        Metric::u64(PUSH_ID, id_u64(p.id)),
        Metric::u32(PUSH_SENSOR, u32::from(p.sensor)),
        Metric::string(PUSH_TRIAD, &p.triad),
        Metric::u64(PUSH_VERSION, p.version),
        Metric::string(PUSH_STATE, &p.state),
        opt_str(PUSH_REASON, p.reason.as_deref()),
        Metric::u32(PUSH_ATTEMPTS, p.attempts),
        opt_u64(PUSH_CREATED_MS, ms(p.created_ms)),
        opt_u64(PUSH_UPDATED_MS, ms(p.updated_ms)),
        opt_u64(PUSH_FINISHED_MS, p.finished_ms.and_then(ms)),
        opt_str(PUSH_PUSHED_BY, p.pushed_by.as_deref()),
        opt_u64(PUSH_ROLLBACK_OF, p.rollback_of),
    ];
    Record {
        kind: RecordKind::Push,
        origin: p.node,
        id: p.id,
        state: p.state.clone(),
        metrics,
    }
}

/// A finished calibration session: its outcome, the solution's summary and the verification
/// report's headline figures (the whole reports stay at `/api/v1/calibrations/{id}/result`).
pub fn calibration(s: &SessionRow) -> Record {
    let p = &s.progress;
    let report = p.report.as_ref();
    let verify = p.verify.as_ref();
    let push = p.push.as_ref();
    let metrics = vec![
        Metric::u64(CAL_ID, id_u64(s.id)),
        Metric::u32(CAL_SENSOR, u32::from(s.session.sensor)),
        Metric::string(CAL_TRIAD, s.session.triad.as_str()),
        Metric::string(CAL_PLAN, &s.session.plan_name),
        Metric::string(CAL_STATE, &p.state),
        opt_str(
            CAL_FAILURE_KIND,
            p.failure.as_ref().map(|f| f.kind.as_str()),
        ),
        opt_str(
            CAL_FAILURE_MESSAGE,
            p.failure.as_ref().map(|f| f.message.as_str()),
        ),
        Metric::u32(
            CAL_STATIONS,
            u32::try_from(p.stations_done).unwrap_or(u32::MAX),
        ),
        report.map_or_else(
            || Metric::null(CAL_N_PARAMS, dt::UINT32),
            |r| Metric::u32(CAL_N_PARAMS, u32::try_from(r.n_params).unwrap_or(u32::MAX)),
        ),
        opt_f64(
            CAL_CONDITION_NUMBER,
            report.and_then(|r| r.condition_number),
        ),
        opt_f64(CAL_RESIDUAL_RMS, report.and_then(|r| r.residual_rms)),
        opt_f64(CAL_REDUCED_CHI2, report.and_then(|r| r.reduced_chi2)),
        opt_u64(CAL_PUSH_VERSION, push.and_then(|p| p.version)),
        opt_str(CAL_PUSH_OUTCOME, push.and_then(|p| p.outcome.as_deref())),
        opt_f64(CAL_VERIFY_ERROR_BEFORE, verify.map(|v| v.error_before)),
        opt_f64(CAL_VERIFY_ERROR_AFTER, verify.map(|v| v.error_after)),
        opt_f64(CAL_VERIFY_NOISE_FLOOR, verify.map(|v| v.noise_floor)),
        opt_str(CAL_VERIFY_UNIT, verify.map(|v| v.unit.as_str())),
        opt_u64(CAL_UPDATED_MS, ms(p.updated_ms)),
    ];
    Record {
        kind: RecordKind::Calibration,
        origin: s.session.node,
        id: s.id,
        state: p.state.clone(),
        metrics,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every metric a record carries is declared with the same data type, so a `DBIRTH`
    /// built from [`birth_metrics`] covers it.
    pub(crate) fn assert_declared(r: &Record) {
        for m in &r.metrics {
            let name = m.name.as_deref().unwrap();
            let ty = DECLARED
                .iter()
                .find(|(n, _)| *n == name)
                .unwrap_or_else(|| panic!("{name} not declared"))
                .1;
            assert_eq!(m.datatype, Some(ty), "{name}");
            assert!(name.starts_with(r.kind.as_str()), "{name} in its folder");
        }
    }

    fn push_info(state: &str, reason: Option<&str>) -> PushInfo {
        PushInfo {
            id: 7,
            node: 3,
            sensor: 1,
            triad: "accel".into(),
            version: 12,
            state: state.into(),
            reason: reason.map(Into::into),
            attempts: 2,
            created_ms: 1000,
            updated_ms: 2000,
            finished_ms: None,
            pushed_by: Some("operator".into()),
            rollback_of: None,
        }
    }

    #[test]
    fn records_carry_declared_metrics_with_nulls_for_what_is_absent() {
        let r = push(&push_info("rejected", Some("conditioning")));
        assert_eq!((r.kind, r.origin, r.id), (RecordKind::Push, 3, 7));
        assert_eq!(r.state, "rejected");
        assert_declared(&r);
        let get = |n: &str| r.metrics.iter().find(|m| m.name.as_deref() == Some(n));
        assert_eq!(get(PUSH_VERSION).and_then(Metric::as_u64), Some(12));
        assert_eq!(get(PUSH_FINISHED_MS).unwrap().is_null, Some(true));
        assert_eq!(get(PUSH_ROLLBACK_OF).unwrap().is_null, Some(true));

        let s = status(&StatusRow {
            id: 5,
            node: 2,
            received_ms: 10,
            boot_epoch: 3,
            uptime_s: 4,
            parent: None,
            rank: 1,
            hops: 1,
            link_quality: 200,
            queue_bytes: 0,
            frames_dropped: 9,
            sensors: vec![SensorStatus {
                sensor: 0,
                next_seq: 100,
                oldest_retained_seq: 50,
                accel_params_version: 2,
                gyro_params_version: 0,
                corrected: None,
            }],
        });
        assert_declared(&s);
        assert_eq!((s.origin, s.id, s.state.as_str()), (2, 5, ""));
        let births = birth_metrics();
        assert_eq!(births.len(), DECLARED.len());
        assert!(births
            .iter()
            .all(|m| m.is_null == Some(true) || m.datatype == Some(dt::DATASET)));
    }
}
