//! The publisher's decisions, sans-IO: which stored samples go into the next `DDATA`, when a
//! node or device is born or dies, what a broker acknowledgement advances, and the bounded
//! backlog. It is fed the connection's ups and downs, rows read from the store, the client's
//! packet ids and acknowledgements, and `now`; it returns messages to publish and the cursor
//! to record. The MQTT client and SQLite are at the edge (`mqtt::client`).
//!
//! The cursor is a `samples.id`: every sample with an id at or below it was carried by a
//! message the broker acknowledged (or skipped by the backlog bound). Restarting from the
//! cursor therefore loses nothing; it may resend samples the broker already has, which a
//! consumer drops by their key (`origin`, `sensor`, `boot_epoch`, seq).
//!
//! Records (`mqtt::records`: status reports, pushes, finished calibrations) go the same way,
//! one per `DDATA` of the node's device, ahead of sample batches: status reports by a second
//! prefix cursor over `status_snapshots.id` ([`Planner::take_status_cursor`]), pushes and
//! calibrations by the (id, state) the broker acknowledged ([`Planner::take_marks`]), which
//! the store then stops offering.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use super::records::{self, Record, RecordKind};
use super::sparkplug::{self as sp, MessageType, Metric, Payload};

/// Records buffered (read, not yet published) at most.
const RECORDS_BUFFERED: usize = 64;

/// The key an acknowledgement of a record marks done: (kind, store id, state).
pub type RecordKey = (RecordKind, i64, String);

/// One stored sample, as read for publication.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleRow {
    /// `samples.id` (insertion order).
    pub id: i64,
    pub origin: u16,
    pub sensor: u8,
    pub boot_epoch: u32,
    pub seq: u64,
    pub node_time_ms: i64,
    /// `"raw"` or `"corrected"`.
    pub kind: String,
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
    pub temp_c: f64,
}

impl SampleRow {
    fn stream(&self) -> (u16, u8, u32) {
        (self.origin, self.sensor, self.boot_epoch)
    }
}

/// The planner's bounds.
#[derive(Clone, Debug)]
pub struct PlanConfig {
    pub group_id: String,
    pub edge_node_id: String,
    /// Most samples in one `DDATA`.
    pub max_batch_samples: usize,
    /// Messages published and not yet acknowledged at most.
    pub max_inflight: usize,
    /// Samples waiting for publication at most (stored after the cursor); beyond it the
    /// oldest are skipped (they stay in SQLite) and counted.
    pub max_backlog_samples: u64,
    /// A device (node) with no new sample for this long gets a `DDEATH`.
    pub node_lost_ms: u64,
    /// The Sparkplug birth-death sequence number of this run (the will's `bdSeq`).
    pub bd_seq: u64,
}

/// A message to publish (QoS 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Outgoing {
    pub topic: String,
    pub payload: Vec<u8>,
}

/// Counters of the planner (since start), for `/metrics`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanStats {
    pub connected: bool,
    pub messages_published: u64,
    pub messages_acked: u64,
    pub samples_published: u64,
    pub samples_acked: u64,
    /// Samples skipped by the backlog bound (never published; still in SQLite).
    pub samples_skipped: u64,
    /// Samples stored after the cursor at the last read (the backlog).
    pub backlog_samples: u64,
    pub connections: u64,
    /// Messages that were in flight when a connection was lost (republished from the cursor).
    pub messages_rewound: u64,
    pub cursor: i64,
    /// Records published / acknowledged, per kind (resends included).
    pub status_published: u64,
    pub status_acked: u64,
    pub pushes_published: u64,
    pub pushes_acked: u64,
    pub calibrations_published: u64,
    pub calibrations_acked: u64,
    /// The status cursor (`status_snapshots.id`).
    pub status_cursor: i64,
}

/// A message handed to the client and not acknowledged yet.
#[derive(Debug)]
struct Inflight {
    /// The client's packet id, once it reported it.
    pkid: Option<u16>,
    /// The samples it carries.
    ids: Vec<i64>,
    /// The record it carries.
    record: Option<RecordKey>,
}

/// A message waiting for the client.
#[derive(Debug)]
struct Queued {
    msg: Outgoing,
    ids: Vec<i64>,
    record: Option<RecordKey>,
}

/// The publisher's state machine.
#[derive(Debug)]
pub struct Planner {
    cfg: PlanConfig,
    /// Every sample id at or below it is done (acknowledged or skipped).
    cursor: i64,
    /// The cursor last handed out by [`Planner::take_cursor`].
    recorded: i64,
    /// Highest id read from the store.
    read_up_to: i64,
    /// Rows read, not yet in a message.
    buffer: VecDeque<SampleRow>,
    /// Ids read and not yet acknowledged (buffered or in flight).
    outstanding: BTreeSet<i64>,
    inflight: VecDeque<Inflight>,
    /// Messages waiting for the client (births first).
    queue: VecDeque<Queued>,
    /// Every status snapshot id at or below it was acknowledged.
    status_cursor: i64,
    status_recorded: i64,
    status_read_up_to: i64,
    /// Status ids read and not yet acknowledged.
    status_outstanding: BTreeSet<i64>,
    /// Records read, not yet in a message.
    records: VecDeque<Record>,
    /// Keys of push and calibration records read and not yet acknowledged.
    records_outstanding: BTreeSet<RecordKey>,
    /// Push and calibration records acknowledged, not yet handed out.
    marks: Vec<RecordKey>,
    connected: bool,
    /// Sparkplug's per-edge-node message sequence, 0..=255.
    seq: u8,
    /// Devices born on this connection, with the time of their last sample.
    devices: BTreeMap<u16, u64>,
    stats: PlanStats,
}

impl Planner {
    /// A planner resuming from `cursor` (0 on a new database).
    pub fn new(cfg: PlanConfig, cursor: i64) -> Planner {
        Planner {
            cfg,
            cursor,
            recorded: cursor,
            read_up_to: cursor,
            buffer: VecDeque::new(),
            outstanding: BTreeSet::new(),
            inflight: VecDeque::new(),
            queue: VecDeque::new(),
            status_cursor: 0,
            status_recorded: 0,
            status_read_up_to: 0,
            status_outstanding: BTreeSet::new(),
            records: VecDeque::new(),
            records_outstanding: BTreeSet::new(),
            marks: Vec::new(),
            connected: false,
            seq: 0,
            devices: BTreeMap::new(),
            stats: PlanStats {
                cursor,
                ..PlanStats::default()
            },
        }
    }

    /// Resumes the status reports from `cursor` (the recorded `status_snapshots.id`).
    pub fn with_status_cursor(mut self, cursor: i64) -> Planner {
        self.status_cursor = cursor;
        self.status_recorded = cursor;
        self.status_read_up_to = cursor;
        self.stats.status_cursor = cursor;
        self
    }

    pub fn stats(&self) -> PlanStats {
        self.stats
    }

    pub fn cursor(&self) -> i64 {
        self.cursor
    }

    /// The broker accepted the connection: the node is born (`NBIRTH`, seq 0); devices are
    /// born again before their next data.
    pub fn connected(&mut self, now_ms: u64) {
        self.rewind();
        self.connected = true;
        self.stats.connected = true;
        self.stats.connections = self.stats.connections.saturating_add(1);
        self.seq = 0;
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics: vec![
                Metric::u64(sp::names::BD_SEQ, self.cfg.bd_seq),
                Metric::boolean(sp::names::REBIRTH, false),
            ],
            seq: Some(0),
        };
        self.seq = 1;
        self.push(MessageType::NBirth, None, payload, Vec::new());
    }

    /// The connection is gone: what was in flight or buffered is forgotten and read again
    /// from the cursor on the next connection.
    pub fn disconnected(&mut self) {
        self.connected = false;
        self.stats.connected = false;
        self.rewind();
    }

    fn rewind(&mut self) {
        let lost = self.inflight.len() as u64;
        self.stats.messages_rewound = self.stats.messages_rewound.saturating_add(lost);
        self.inflight.clear();
        self.queue.clear();
        self.buffer.clear();
        self.outstanding.clear();
        self.devices.clear();
        self.read_up_to = self.cursor;
        self.records.clear();
        self.records_outstanding.clear();
        self.status_outstanding.clear();
        self.status_read_up_to = self.status_cursor;
    }

    /// Records wanted from the store: the status id to read after, or `None` while enough
    /// are buffered or there is no connection. Pushes and calibrations are read whole each
    /// time (the store offers those whose state was not acknowledged; the ones already
    /// outstanding here are dropped by [`Planner::records`]).
    pub fn wants_records(&self) -> Option<(i64, usize)> {
        (self.connected && self.records.len() < RECORDS_BUFFERED).then(|| {
            (
                self.status_read_up_to,
                RECORDS_BUFFERED - self.records.len(),
            )
        })
    }

    /// Records read after [`Planner::wants_records`] (status reports in id order).
    pub fn records(&mut self, now_ms: u64, rows: Vec<Record>) {
        for r in rows {
            match r.kind {
                RecordKind::Status => {
                    if r.id <= self.status_read_up_to {
                        continue;
                    }
                    self.status_read_up_to = r.id;
                    self.status_outstanding.insert(r.id);
                }
                RecordKind::Push | RecordKind::Calibration => {
                    if !self.records_outstanding.insert(r.key()) {
                        continue;
                    }
                }
            }
            self.devices.entry(r.origin).and_modify(|t| *t = now_ms);
            self.records.push_back(r);
        }
    }

    /// Rows wanted from the store: `(after_id, limit)`, or `None` while enough are buffered
    /// or there is no connection.
    pub fn wants_rows(&self) -> Option<(i64, usize)> {
        let cap = self.cfg.max_batch_samples.saturating_mul(4).max(1);
        (self.connected && self.buffer.len() < cap)
            .then(|| (self.read_up_to, cap - self.buffer.len()))
    }

    /// Rows read after [`Planner::wants_rows`]'s `after_id` (in id order), with the store's
    /// highest sample id. Applies the backlog bound first.
    pub fn rows(&mut self, now_ms: u64, rows: Vec<SampleRow>, store_max_id: i64) {
        let floor = store_max_id
            .saturating_sub(i64::try_from(self.cfg.max_backlog_samples).unwrap_or(i64::MAX));
        if floor > self.read_up_to {
            let skipped = floor.saturating_sub(self.read_up_to);
            self.stats.samples_skipped = self
                .stats
                .samples_skipped
                .saturating_add(u64::try_from(skipped).unwrap_or(0));
            self.read_up_to = floor;
            if self.outstanding.is_empty() {
                self.cursor = self.cursor.max(floor);
            }
        }
        for r in rows {
            if r.id <= self.read_up_to {
                continue;
            }
            self.read_up_to = r.id;
            self.outstanding.insert(r.id);
            self.devices.entry(r.origin).and_modify(|t| *t = now_ms);
            self.buffer.push_back(r);
        }
        self.stats.backlog_samples =
            u64::try_from(store_max_id.saturating_sub(self.cursor)).unwrap_or(0);
        self.advance();
    }

    /// The next message to publish, if the connection is up and the window has room.
    pub fn poll_publish(&mut self, now_ms: u64) -> Option<Outgoing> {
        if !self.connected {
            return None;
        }
        self.expire_devices(now_ms);
        if self.queue.is_empty() {
            if let Some(r) = self.records.pop_front() {
                self.record_message(now_ms, r);
            } else {
                self.next_batch(now_ms);
            }
        }
        if self.inflight.len() >= self.cfg.max_inflight.max(1) {
            return None;
        }
        let Queued { msg, ids, record } = self.queue.pop_front()?;
        let n = ids.len() as u64;
        if let Some((kind, _, _)) = &record {
            let s = &mut self.stats;
            let c = match kind {
                RecordKind::Status => &mut s.status_published,
                RecordKind::Push => &mut s.pushes_published,
                RecordKind::Calibration => &mut s.calibrations_published,
            };
            *c = c.saturating_add(1);
        }
        self.inflight.push_back(Inflight {
            pkid: None,
            ids,
            record,
        });
        self.stats.messages_published = self.stats.messages_published.saturating_add(1);
        self.stats.samples_published = self.stats.samples_published.saturating_add(n);
        Some(msg)
    }

    /// The client put a publication on the wire with packet id `pkid` (in publication order).
    pub fn sent(&mut self, pkid: u16) {
        if let Some(m) = self.inflight.iter_mut().find(|m| m.pkid.is_none()) {
            m.pkid = Some(pkid);
        }
    }

    /// The broker acknowledged packet `pkid` (`PUBACK`). Unknown ids are ignored.
    pub fn acked(&mut self, pkid: u16) {
        let Some(i) = self.inflight.iter().position(|m| m.pkid == Some(pkid)) else {
            return;
        };
        let Some(m) = self.inflight.remove(i) else {
            return;
        };
        self.stats.messages_acked = self.stats.messages_acked.saturating_add(1);
        self.stats.samples_acked = self.stats.samples_acked.saturating_add(m.ids.len() as u64);
        for id in m.ids {
            self.outstanding.remove(&id);
        }
        if let Some(key) = m.record {
            let s = &mut self.stats;
            match key.0 {
                RecordKind::Status => {
                    s.status_acked = s.status_acked.saturating_add(1);
                    self.status_outstanding.remove(&key.1);
                }
                RecordKind::Push | RecordKind::Calibration => {
                    let c = if key.0 == RecordKind::Push {
                        &mut s.pushes_acked
                    } else {
                        &mut s.calibrations_acked
                    };
                    *c = c.saturating_add(1);
                    self.records_outstanding.remove(&key);
                    self.marks.push(key);
                }
            }
        }
        self.advance();
    }

    /// The status cursor to record, when it moved since the last call.
    pub fn take_status_cursor(&mut self) -> Option<i64> {
        (self.status_cursor != self.status_recorded).then(|| {
            self.status_recorded = self.status_cursor;
            self.status_cursor
        })
    }

    /// Push and calibration records the broker acknowledged since the last call: their
    /// (kind, id, state) to record, so the store stops offering them.
    pub fn take_marks(&mut self) -> Vec<RecordKey> {
        std::mem::take(&mut self.marks)
    }

    /// The cursor to record, when it moved since the last call.
    pub fn take_cursor(&mut self) -> Option<i64> {
        (self.cursor != self.recorded).then(|| {
            self.recorded = self.cursor;
            self.cursor
        })
    }

    /// Whether anything is buffered, queued or in flight.
    pub fn busy(&self) -> bool {
        !self.buffer.is_empty()
            || !self.records.is_empty()
            || !self.queue.is_empty()
            || !self.inflight.is_empty()
    }

    /// The `NDEATH` to publish before a clean disconnect (the will says the same if the
    /// gateway dies).
    pub fn death(&self, now_ms: u64) -> Outgoing {
        death(&self.cfg, now_ms)
    }

    fn advance(&mut self) {
        let done = match self.outstanding.first() {
            Some(&first) => first.saturating_sub(1),
            None => self.read_up_to,
        };
        if done > self.cursor {
            self.cursor = done;
            self.stats.cursor = done;
        }
        let done = match self.status_outstanding.first() {
            Some(&first) => first.saturating_sub(1),
            None => self.status_read_up_to,
        };
        if done > self.status_cursor {
            self.status_cursor = done;
            self.stats.status_cursor = done;
        }
    }

    fn next_seq(&mut self) -> u64 {
        let s = self.seq;
        self.seq = self.seq.wrapping_add(1);
        u64::from(s)
    }

    fn push(&mut self, ty: MessageType, device: Option<&str>, payload: Payload, ids: Vec<i64>) {
        self.push_record(ty, device, payload, ids, None);
    }

    fn push_record(
        &mut self,
        ty: MessageType,
        device: Option<&str>,
        payload: Payload,
        ids: Vec<i64>,
        record: Option<RecordKey>,
    ) {
        let topic = sp::topic(&self.cfg.group_id, ty, &self.cfg.edge_node_id, device);
        self.queue.push_back(Queued {
            msg: Outgoing {
                topic,
                payload: payload.to_bytes(),
            },
            ids,
            record,
        });
    }

    /// The device's `DBIRTH` unless it was born on this connection: every metric a later
    /// `DDATA` of it may carry (the samples' with the stream's values when a batch is first,
    /// nulls otherwise; every record metric as a null). The device is alive from `now_ms`.
    fn birth_device(&mut self, now_ms: u64, origin: u16, stream: Option<(u8, u32, &str)>) {
        if !self.devices.contains_key(&origin) {
            let mut metrics = vec![Metric::u16(sp::names::ORIGIN, origin)];
            match stream {
                Some((sensor, boot_epoch, _)) => metrics.extend([
                    Metric::u32(sp::names::SENSOR, u32::from(sensor)),
                    Metric::u32(sp::names::BOOT_EPOCH, boot_epoch),
                ]),
                None => metrics.extend([
                    Metric::null(sp::names::SENSOR, sp::datatype::UINT32),
                    Metric::null(sp::names::BOOT_EPOCH, sp::datatype::UINT32),
                ]),
            }
            metrics.extend([
                Metric::u64(sp::names::FIRST_SEQ, 0),
                Metric::u64(sp::names::COUNT, 0),
            ]);
            metrics.push(match stream {
                Some((_, _, kind)) => Metric::string(sp::names::KIND, kind),
                None => Metric::null(sp::names::KIND, sp::datatype::STRING),
            });
            metrics.push(Metric::dataset(
                sp::names::SAMPLES,
                sp::samples_dataset(Vec::new()),
            ));
            metrics.extend(records::birth_metrics());
            let payload = Payload {
                timestamp: Some(now_ms),
                metrics,
                seq: Some(self.next_seq()),
            };
            self.push(
                MessageType::DBirth,
                Some(&sp::device_id(origin)),
                payload,
                Vec::new(),
            );
        }
        self.devices.insert(origin, now_ms);
    }

    /// One record's `DDATA` (after the device's `DBIRTH` if it has none).
    fn record_message(&mut self, now_ms: u64, r: Record) {
        self.birth_device(now_ms, r.origin, None);
        let key = r.key();
        let mut metrics = vec![Metric::u16(sp::names::ORIGIN, r.origin)];
        metrics.extend(r.metrics);
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics,
            seq: Some(self.next_seq()),
        };
        self.push_record(
            MessageType::DData,
            Some(&sp::device_id(r.origin)),
            payload,
            Vec::new(),
            Some(key),
        );
    }

    /// `DDEATH` for devices silent longer than `node_lost_ms`.
    fn expire_devices(&mut self, now_ms: u64) {
        let lost: Vec<u16> = self
            .devices
            .iter()
            .filter(|(_, &t)| now_ms.saturating_sub(t) > self.cfg.node_lost_ms)
            .map(|(&d, _)| d)
            .collect();
        for d in lost {
            self.devices.remove(&d);
            let payload = Payload {
                timestamp: Some(now_ms),
                metrics: Vec::new(),
                seq: Some(self.next_seq()),
            };
            self.push(
                MessageType::DDeath,
                Some(&sp::device_id(d)),
                payload,
                Vec::new(),
            );
        }
    }

    /// Takes the first buffered row's stream: its rows in order with consecutive seqs, up to
    /// the batch bound, into one `DDATA` (after the device's `DBIRTH` if it has none).
    fn next_batch(&mut self, now_ms: u64) {
        let Some(first) = self.buffer.front() else {
            return;
        };
        let (stream, kind) = (first.stream(), first.kind.clone());
        let mut taken: Vec<SampleRow> = Vec::new();
        let mut i = 0;
        while i < self.buffer.len() && taken.len() < self.cfg.max_batch_samples.max(1) {
            let r = &self.buffer[i];
            if r.stream() == stream {
                let follows = taken
                    .last()
                    .is_none_or(|l| l.seq.checked_add(1) == Some(r.seq));
                if !follows || r.kind != kind {
                    break;
                }
                if let Some(r) = self.buffer.remove(i) {
                    taken.push(r);
                }
            } else {
                i += 1;
            }
        }
        let (origin, sensor, boot_epoch) = stream;
        let device = sp::device_id(origin);
        self.birth_device(now_ms, origin, Some((sensor, boot_epoch, &kind)));
        let first_seq = taken.first().map_or(0, |r| r.seq);
        let rows = taken.iter().map(dataset_row).collect();
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics: vec![
                Metric::u16(sp::names::ORIGIN, origin),
                Metric::u32(sp::names::SENSOR, u32::from(sensor)),
                Metric::u32(sp::names::BOOT_EPOCH, boot_epoch),
                Metric::u64(sp::names::FIRST_SEQ, first_seq),
                Metric::u64(sp::names::COUNT, taken.len() as u64),
                Metric::string(sp::names::KIND, &kind),
                Metric::dataset(sp::names::SAMPLES, sp::samples_dataset(rows)),
            ],
            seq: Some(self.next_seq()),
        };
        let ids = taken.iter().map(|r| r.id).collect();
        self.push(MessageType::DData, Some(&device), payload, ids);
    }
}

/// The node's `NDEATH` (also the MQTT will).
pub fn death(cfg: &PlanConfig, now_ms: u64) -> Outgoing {
    let payload = Payload {
        timestamp: Some(now_ms),
        metrics: vec![Metric::u64(sp::names::BD_SEQ, cfg.bd_seq)],
        seq: None,
    };
    Outgoing {
        topic: sp::topic(&cfg.group_id, MessageType::NDeath, &cfg.edge_node_id, None),
        payload: payload.to_bytes(),
    }
}

fn dataset_row(r: &SampleRow) -> sp::Row {
    use sp::DataSetValueKind as V;
    let v = |k| sp::DataSetValue { value: Some(k) };
    let mut elements = vec![
        v(V::LongValue(r.seq)),
        // Sparkplug carries Int64 in the unsigned field as two's complement.
        v(V::LongValue(r.node_time_ms as u64)),
    ];
    elements.extend(
        r.accel
            .iter()
            .chain(r.gyro.iter())
            .chain(std::iter::once(&r.temp_c))
            .map(|&x| v(V::DoubleValue(x))),
    );
    sp::Row { elements }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> PlanConfig {
        PlanConfig {
            group_id: "g".into(),
            edge_node_id: "e".into(),
            max_batch_samples: 3,
            max_inflight: 2,
            max_backlog_samples: 1000,
            node_lost_ms: 10_000,
            bd_seq: 4,
        }
    }

    fn row(id: i64, origin: u16, seq: u64) -> SampleRow {
        SampleRow {
            id,
            origin,
            sensor: 0,
            boot_epoch: 1,
            seq,
            node_time_ms: 100 * seq as i64,
            kind: "raw".into(),
            accel: [0.0, 0.0, 9.8],
            gyro: [0.0; 3],
            temp_c: 25.0,
        }
    }

    fn decode(o: &Outgoing) -> Payload {
        Payload::from_bytes(&o.payload).unwrap()
    }

    fn key(p: &Payload) -> (u64, u64, u64) {
        let m = |n| p.metric(n).and_then(Metric::as_u64).unwrap();
        (m("origin"), m("first_seq"), m("count"))
    }

    /// Publishes everything possible, giving pkids from `next`.
    fn drain(p: &mut Planner, next: &mut u16) -> Vec<(u16, Outgoing)> {
        let mut out = Vec::new();
        while let Some(o) = p.poll_publish(0) {
            *next += 1;
            p.sent(*next);
            out.push((*next, o));
        }
        out
    }

    #[test]
    fn births_then_batches_per_stream_and_acks_advance_a_prefix_cursor() {
        let mut p = Planner::new(cfg(), 0);
        assert_eq!(p.wants_rows(), None, "no rows before a connection");
        p.connected(0);
        assert_eq!(p.wants_rows(), Some((0, 12)));
        // Two streams interleaved in the store.
        let rows = vec![
            row(1, 1, 10),
            row(2, 2, 50),
            row(3, 1, 11),
            row(4, 1, 12),
            row(5, 1, 13),
            row(6, 2, 51),
        ];
        p.rows(0, rows, 6);
        let mut pk = 0;
        let out = drain(&mut p, &mut pk);
        // NBIRTH and DBIRTH fill the window of 2.
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].1.topic, "spBv1.0/g/NBIRTH/e");
        assert_eq!(out[1].1.topic, "spBv1.0/g/DBIRTH/e/node-1");
        assert_eq!(decode(&out[0].1).seq, Some(0));
        assert_eq!(decode(&out[1].1).seq, Some(1));
        p.acked(1);
        p.acked(2);
        assert_eq!(p.take_cursor(), None, "births carry no sample");
        let out = drain(&mut p, &mut pk);
        assert_eq!(out[0].1.topic, "spBv1.0/g/DDATA/e/node-1");
        assert_eq!(key(&decode(&out[0].1)), (1, 10, 3));
        assert_eq!(out[1].1.topic, "spBv1.0/g/DBIRTH/e/node-2");
        // The second stream's batch is acked first: the cursor waits for id 1.
        p.acked(out[1].0);
        let out2 = drain(&mut p, &mut pk);
        assert_eq!(key(&decode(&out2[0].1)), (2, 50, 2));
        p.acked(out2[0].0);
        assert_eq!(p.take_cursor(), None);
        p.acked(out[0].0);
        // Ids 1-4 and 2, 6 acked; 5 (seq 13) still buffered.
        assert_eq!(p.take_cursor(), Some(4));
        let out3 = drain(&mut p, &mut pk);
        assert_eq!(key(&decode(&out3[0].1)), (1, 13, 1));
        p.acked(out3[0].0);
        assert_eq!(p.take_cursor(), Some(6));
        let s = p.stats();
        assert_eq!((s.samples_published, s.samples_acked), (6, 6));
        // Unknown and repeated acks change nothing.
        p.acked(999);
        p.acked(out3[0].0);
        assert_eq!(p.stats().messages_acked, s.messages_acked);
    }

    #[test]
    fn a_lost_connection_rewinds_to_the_cursor_and_republishes() {
        let mut p = Planner::new(cfg(), 0);
        p.connected(0);
        p.rows(0, (1..=6).map(|i| row(i, 1, i as u64)).collect(), 6);
        let mut pk = 0;
        for (id, _) in drain(&mut p, &mut pk) {
            p.acked(id);
        }
        let out = drain(&mut p, &mut pk);
        assert_eq!(key(&decode(&out[0].1)), (1, 1, 3));
        p.acked(out[0].0);
        assert_eq!(p.take_cursor(), Some(3));
        // seq 4-6 in flight, never acked: the broker went away.
        p.disconnected();
        assert_eq!(p.poll_publish(0), None);
        assert_eq!(p.stats().messages_rewound, 1);
        p.connected(0);
        assert_eq!(p.wants_rows(), Some((3, 12)), "read again after the cursor");
        p.rows(0, (4..=6).map(|i| row(i, 1, i as u64)).collect(), 6);
        let out = drain(&mut p, &mut pk);
        assert_eq!(out[0].1.topic, "spBv1.0/g/NBIRTH/e");
        assert_eq!(
            out[1].1.topic, "spBv1.0/g/DBIRTH/e/node-1",
            "devices reborn"
        );
        p.acked(out[0].0);
        p.acked(out[1].0);
        let out = drain(&mut p, &mut pk);
        assert_eq!(key(&decode(&out[0].1)), (1, 4, 3));
        p.acked(out[0].0);
        assert_eq!(p.take_cursor(), Some(6));
        // A restart resumes from the recorded cursor.
        let mut q = Planner::new(cfg(), 6);
        q.connected(0);
        assert_eq!(q.wants_rows(), Some((6, 12)));
    }

    #[test]
    fn a_gap_in_seq_or_a_new_kind_starts_a_new_message() {
        let mut p = Planner::new(
            PlanConfig {
                max_inflight: 10,
                ..cfg()
            },
            0,
        );
        p.connected(0);
        let mut corrected = row(3, 1, 9);
        corrected.kind = "corrected".into();
        p.rows(0, vec![row(1, 1, 1), row(2, 1, 5), corrected], 3);
        let mut pk = 0;
        let keys: Vec<_> = drain(&mut p, &mut pk)
            .iter()
            .filter(|(_, o)| o.topic.contains("DDATA"))
            .map(|(_, o)| key(&decode(o)))
            .collect();
        assert_eq!(keys, vec![(1, 1, 1), (1, 5, 1), (1, 9, 1)]);
    }

    #[test]
    fn the_backlog_bound_skips_the_oldest_and_counts_them() {
        let mut p = Planner::new(
            PlanConfig {
                max_backlog_samples: 10,
                ..cfg()
            },
            0,
        );
        p.connected(0);
        // 100 stored, at most 10 pending: ids 1-90 are skipped.
        p.rows(0, (1..=12).map(|i| row(i, 1, i as u64)).collect(), 100);
        assert_eq!(p.stats().samples_skipped, 90);
        assert_eq!(p.cursor(), 90);
        assert_eq!(p.wants_rows(), Some((90, 12)));
    }

    #[test]
    fn a_silent_device_dies_and_is_born_again_with_new_data() {
        let mut p = Planner::new(
            PlanConfig {
                max_inflight: 10,
                ..cfg()
            },
            0,
        );
        p.connected(0);
        p.rows(0, vec![row(1, 1, 1)], 1);
        let mut pk = 0;
        let n = drain(&mut p, &mut pk).len();
        assert_eq!(n, 3);
        assert!(p.poll_publish(5_000).is_none());
        let dd = p.poll_publish(20_000).unwrap();
        assert_eq!(dd.topic, "spBv1.0/g/DDEATH/e/node-1");
        assert_eq!(decode(&dd).seq, Some(3));
        p.rows(20_000, vec![row(2, 1, 2)], 2);
        assert_eq!(
            p.poll_publish(20_000).unwrap().topic,
            "spBv1.0/g/DBIRTH/e/node-1"
        );
        let d = death(&cfg(), 1);
        assert_eq!(d.topic, "spBv1.0/g/NDEATH/e");
        assert_eq!(decode(&d).metric("bdSeq").and_then(Metric::as_u64), Some(4));
    }

    fn status_record(id: i64, origin: u16) -> Record {
        records::status(&records::StatusRow {
            id,
            node: origin,
            received_ms: 1,
            boot_epoch: 1,
            uptime_s: 1,
            parent: Some(0),
            rank: 1,
            hops: 1,
            link_quality: 255,
            queue_bytes: 0,
            frames_dropped: 0,
            sensors: Vec::new(),
        })
    }

    fn push_record(id: i64, origin: u16, state: &str) -> Record {
        records::push(&borelink_api::PushInfo {
            id,
            node: origin,
            sensor: 0,
            triad: "accel".into(),
            version: 2,
            state: state.into(),
            reason: None,
            attempts: 1,
            created_ms: 1,
            updated_ms: 1,
            finished_ms: None,
            pushed_by: None,
            rollback_of: None,
        })
    }

    /// Every metric of a device's `DDATA` was declared, with its type, by the `DBIRTH` of
    /// that device before it on the connection.
    fn assert_born(out: &[(u16, Outgoing)]) {
        let mut born: BTreeMap<String, Vec<(String, u32)>> = BTreeMap::new();
        for (_, o) in out {
            let device = o.topic.rsplit('/').next().unwrap().to_string();
            let p = decode(o);
            let declared = || {
                p.metrics
                    .iter()
                    .map(|m| (m.name.clone().unwrap(), m.datatype.unwrap()))
                    .collect::<Vec<_>>()
            };
            if o.topic.contains("/DBIRTH/") {
                born.insert(device, declared());
            } else if o.topic.contains("/DDATA/") {
                let b = born
                    .get(&device)
                    .unwrap_or_else(|| panic!("DDATA of {device} before its DBIRTH"));
                for m in declared() {
                    assert!(b.contains(&m), "{m:?} not in the DBIRTH of {device}");
                }
            }
        }
    }

    #[test]
    fn records_go_first_one_per_message_and_acks_advance_the_status_cursor_and_marks() {
        let mut p = Planner::new(
            PlanConfig {
                max_inflight: 100,
                ..cfg()
            },
            0,
        )
        .with_status_cursor(10);
        assert_eq!(p.wants_records(), None, "nothing before a connection");
        p.connected(0);
        assert_eq!(p.wants_records(), Some((10, RECORDS_BUFFERED)));
        p.rows(0, vec![row(1, 1, 1)], 1);
        p.records(
            0,
            vec![
                status_record(9, 1), // at or below the cursor: done before
                status_record(11, 1),
                status_record(12, 2),
                push_record(5, 2, "pending"),
            ],
        );
        assert_eq!(p.wants_records(), Some((12, RECORDS_BUFFERED - 3)));
        // Read again while outstanding: nothing new is queued.
        p.records(0, vec![push_record(5, 2, "pending"), status_record(12, 2)]);
        let mut pk = 0;
        let out = drain(&mut p, &mut pk);
        assert_born(&out);
        let topics: Vec<&str> = out.iter().map(|(_, o)| o.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "spBv1.0/g/NBIRTH/e",
                "spBv1.0/g/DBIRTH/e/node-1",
                "spBv1.0/g/DDATA/e/node-1", // status 11
                "spBv1.0/g/DBIRTH/e/node-2",
                "spBv1.0/g/DDATA/e/node-2", // status 12
                "spBv1.0/g/DDATA/e/node-2", // push 5
                "spBv1.0/g/DDATA/e/node-1", // samples
            ]
        );
        let status = decode(&out[2].1);
        assert_eq!(
            status.metric("status/id").and_then(Metric::as_u64),
            Some(11)
        );
        assert_eq!(status.metric("origin").and_then(Metric::as_u64), Some(1));
        assert!(status.metric("samples").is_none());
        // The status of node 2 acked before node 1's: the cursor waits for 11.
        p.acked(out[4].0);
        assert_eq!(p.take_status_cursor(), None);
        p.acked(out[2].0);
        assert_eq!(p.take_status_cursor(), Some(12));
        assert_eq!(p.take_marks(), vec![]);
        p.acked(out[5].0);
        assert_eq!(
            p.take_marks(),
            vec![(RecordKind::Push, 5, "pending".to_string())]
        );
        assert_eq!(p.take_marks(), vec![]);
        let s = p.stats();
        assert_eq!((s.status_published, s.status_acked), (2, 2));
        assert_eq!((s.pushes_published, s.pushes_acked), (1, 1));
        assert_eq!(s.status_cursor, 12);
        // The push moved on: its new state is a new record.
        p.records(0, vec![push_record(5, 2, "applied")]);
        let out = drain(&mut p, &mut pk);
        assert_eq!(out.len(), 1);
        let m = decode(&out[0].1);
        assert_eq!(
            m.metric("push/state").and_then(|m| m.value.clone()),
            Some(sp::MetricValue::StringValue("applied".into()))
        );
    }

    #[test]
    fn records_in_flight_at_a_lost_connection_are_read_again() {
        let mut p = Planner::new(cfg(), 0);
        p.connected(0);
        p.records(0, vec![status_record(1, 1), push_record(3, 1, "failed")]);
        let mut pk = 0;
        let out = drain(&mut p, &mut pk);
        assert_eq!(out.len(), 2, "NBIRTH, DBIRTH fill the window");
        p.acked(out[0].0);
        p.acked(out[1].0);
        let out = drain(&mut p, &mut pk);
        assert_eq!(out.len(), 2, "status 1 and push 3 in flight");
        p.disconnected();
        assert_eq!(p.take_status_cursor(), None);
        assert!(p.take_marks().is_empty());
        p.connected(0);
        assert_eq!(p.wants_records(), Some((0, RECORDS_BUFFERED)));
        p.records(0, vec![status_record(1, 1), push_record(3, 1, "failed")]);
        let mut all = drain(&mut p, &mut pk);
        assert_eq!(all.len(), 2);
        for (id, _) in &all {
            p.acked(*id);
        }
        let out = drain(&mut p, &mut pk);
        for (id, _) in &out {
            p.acked(*id);
        }
        all.extend(out);
        assert_born(&all);
        assert_eq!(all.len(), 4, "births again, then both records");
        assert_eq!(p.take_status_cursor(), Some(1));
        assert_eq!(
            p.take_marks(),
            vec![(RecordKind::Push, 3, "failed".to_string())]
        );
        assert!(!p.busy());
    }
}
