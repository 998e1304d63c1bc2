//! Store unit tests: insert, dedupe, batching, history, reopen.

use super::*;
use borelink_net::{LossReason, LostSamples};
use borelink_proto::Triad;
use borelink_proto::{
    NodeStatus, ParamAck, ParamBody, ParamOutcome, QuantSample, SampleBatch, SampleKind, Samples,
    SensorStatus, Signature,
};
use std::time::Duration;

pub(crate) fn temp_db(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-gw-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("gateway.db")
}

pub(crate) fn batch(origin: u16, sensor: u8, epoch: u32, first_seq: u32, n: usize) -> SampleBatch {
    SampleBatch {
        origin,
        sensor,
        boot_epoch: epoch,
        first_seq,
        timestamp_ms: 1000 + u64::from(first_seq) * 10,
        rate_hz: 100,
        kind: SampleKind::Raw,
        accel_params_version: 0,
        gyro_params_version: 0,
        retained_span: None,
        samples: Samples(
            (0..n)
                .map(|i| QuantSample {
                    accel: [i as i32, -(i as i32), 98_066],
                    gyro: [1, 2, 3],
                    temp: 2500,
                })
                .collect(),
        ),
    }
}

fn status(node: u16, hops: u8, parent: Option<u16>) -> NodeStatus {
    NodeStatus {
        node,
        boot_epoch: 1,
        uptime_s: 60,
        parent,
        rank: 16 * u16::from(hops),
        hops,
        parent_link_quality: 255,
        queue_bytes: 10,
        frames_dropped: 0,
        max_condition_number: 1e3,
        sensors: vec![SensorStatus {
            sensor: 0,
            next_seq: 10,
            oldest_retained_seq: 0,
            accel_params_version: 3,
            gyro_params_version: 0,
            corrected: None,
        }],
    }
}

fn param_set(target: u16, version: u64) -> ParamSet {
    ParamSet {
        body: ParamBody {
            target,
            sensor: 0,
            triad: Triad::Accel,
            version,
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.1, 0.2, 0.3],
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 25.0,
            key_id: [7; 8],
        },
        signature: Signature([1; 32], [2; 32]),
    }
}

fn send_samples(h: &StoreHandle, b: SampleBatch) {
    h.blocking_send(StoreMsg::Samples {
        batch: b,
        received_ms: unix_ms(),
    })
    .unwrap();
}

#[test]
fn inserts_and_counts_duplicates() {
    let path = temp_db("dedupe");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    send_samples(&h, batch(1, 0, 1, 0, 10));
    // Overlapping resend: 5 old + 5 new.
    send_samples(&h, batch(1, 0, 1, 5, 10));
    // Same seqs in another boot epoch are distinct samples.
    send_samples(&h, batch(1, 0, 2, 0, 4));
    h.blocking_flush().unwrap();
    assert_eq!(StoreCounters::get(&store.counters().samples_stored), 19);
    assert_eq!(StoreCounters::get(&store.counters().duplicates), 5);
    let r = store.reader().unwrap();
    assert_eq!(r.sample_count(Some(1)).unwrap(), 19);
    let nodes = r.nodes(unix_ms()).unwrap();
    assert_eq!(nodes.len(), 1);
    assert_eq!(nodes[0].samples_stored, 19);
    assert_eq!(nodes[0].duplicates, 5);
    assert_eq!(nodes[0].rate_hz, Some(100));
    let t = r.totals().unwrap();
    assert_eq!((t.samples_stored, t.duplicates), (19, 5));
    drop(h);
    store.close().unwrap();
}

#[test]
fn stores_physical_units_and_timestamps() {
    let path = temp_db("units");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    send_samples(&h, batch(2, 1, 1, 0, 3));
    h.blocking_flush().unwrap();
    let mut out = Vec::new();
    let n = store
        .reader()
        .unwrap()
        .export_csv(&ExportFilter::default(), &mut out)
        .unwrap();
    assert_eq!(n, 3);
    let text = String::from_utf8(out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], read::EXPORT_HEADER);
    let f: Vec<&str> = lines[3].split(',').collect();
    assert_eq!(&f[..4], &["2", "1", "1", "2"]);
    // Sample 2 at 100 Hz: 20 ms after the batch start.
    assert_eq!(f[4], "1020");
    assert_eq!(f[6], "raw");
    let expect = crate::units::dequantise(&batch(2, 1, 1, 0, 3).samples.0[2]);
    assert_eq!(f[7].parse::<f64>().unwrap(), expect.accel[0]);
    assert_eq!(f[9].parse::<f64>().unwrap(), expect.accel[2]);
    assert_eq!(f[13].parse::<f64>().unwrap(), expect.temp_c);
    drop(h);
    store.close().unwrap();
}

/// Overwrites the middle third of `path`'s pages (page 1, the header and schema root, stays
/// intact) with garbage, after folding the WAL into the main file.
fn corrupt_middle_pages(path: &std::path::Path) {
    let conn = Connection::open(path).unwrap();
    conn.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))
        .unwrap();
    let mode: String = conn
        .query_row("PRAGMA journal_mode=DELETE", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "delete");
    drop(conn);
    let mut bytes = std::fs::read(path).unwrap();
    let page = match u16::from_be_bytes([bytes[16], bytes[17]]) {
        1 => 65_536,
        n => usize::from(n),
    };
    let pages = bytes.len() / page;
    assert!(pages >= 6, "only {pages} pages");
    for p in pages / 3..2 * pages / 3 {
        for (i, b) in bytes[p * page..(p + 1) * page].iter_mut().enumerate() {
            *b = (i as u8).wrapping_mul(37) ^ 0xa5;
        }
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn a_database_with_garbage_pages_is_refused_at_open_naming_the_file_and_the_check() {
    use crate::store::IntegrityCheck;
    let path = temp_db("corrupt");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    for i in 0..20 {
        send_samples(&h, batch(1, 0, 1, i * 200, 200));
    }
    drop(h);
    store.close().unwrap();
    // A healthy file passes both checks.
    for check in [IntegrityCheck::Quick, IntegrityCheck::Full] {
        let config = WriterConfig {
            integrity_check: check,
            ..WriterConfig::default()
        };
        Store::open(&path, config).unwrap().close().unwrap();
    }
    corrupt_middle_pages(&path);
    for check in [IntegrityCheck::Quick, IntegrityCheck::Full] {
        let config = WriterConfig {
            integrity_check: check,
            ..WriterConfig::default()
        };
        let e = match Store::open(&path, config) {
            Err(e) => e,
            Ok(_) => panic!("{check:?}: a corrupt database was opened"),
        };
        let StoreError::Integrity { output, .. } = &e else {
            panic!("{check:?}: expected an integrity error, got {e}");
        };
        assert!(!output.is_empty() && output != "ok", "{output}");
        let text = e.to_string();
        assert!(text.contains(&path.display().to_string()), "{text}");
        assert!(
            text.contains(&format!("PRAGMA {}", check.pragma())),
            "{text}"
        );
        assert!(text.contains(output.as_str()), "{text}");
        assert!(text.contains(".recover"), "{text}");
    }
}

#[test]
fn batches_commit_by_count_and_by_time() {
    let path = temp_db("batching");
    let config = WriterConfig {
        batch_samples: 20,
        batch_interval: Duration::from_millis(600),
        ..WriterConfig::default()
    };
    let store = Store::open(&path, config).unwrap();
    let h = store.handle();
    let reader = store.reader().unwrap();
    // 10 samples: below the count threshold, so nothing is visible until the interval passes.
    send_samples(&h, batch(1, 0, 1, 0, 10));
    std::thread::sleep(Duration::from_millis(30));
    assert_eq!(
        reader.sample_count(None).unwrap(),
        0,
        "committed before the batch filled"
    );
    // Time-based commit: bounded wait for the interval to pass.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while reader.sample_count(None).unwrap() < 10 {
        assert!(
            std::time::Instant::now() < deadline,
            "interval commit never happened"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Count-based commit: 25 samples cross the 20-sample threshold at once.
    send_samples(&h, batch(1, 0, 1, 10, 25));
    // Visible well before the 600 ms interval could have passed.
    let deadline = std::time::Instant::now() + Duration::from_millis(400);
    while reader.sample_count(None).unwrap() < 35 {
        assert!(
            std::time::Instant::now() < deadline,
            "count commit did not happen promptly"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    drop(h);
    store.close().unwrap();
}

#[test]
fn reopening_keeps_data_and_dedupes_across_restarts() {
    let path = temp_db("reopen");
    {
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        send_samples(&h, batch(3, 0, 1, 0, 8));
        h.blocking_send(StoreMsg::Status {
            status: status(3, 1, Some(0)),
            received_ms: unix_ms(),
        })
        .unwrap();
        drop(h);
        store.close().unwrap();
    }
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    // The gateway restarted and the node resends everything: all duplicates.
    send_samples(&h, batch(3, 0, 1, 0, 8));
    h.blocking_flush().unwrap();
    let r = store.reader().unwrap();
    assert_eq!(r.sample_count(None).unwrap(), 8);
    let node = r.node(3, unix_ms()).unwrap().unwrap();
    assert_eq!(node.samples_stored, 8);
    assert_eq!(node.duplicates, 8);
    assert_eq!(node.hops, Some(1));
    assert_eq!(
        node.params,
        vec![ActiveParam {
            sensor: 0,
            triad: "accel".into(),
            version: 3,
            since_ms: node.params[0].since_ms,
            source: "status".into(),
        }]
    );
    drop(h);
    store.close().unwrap();
}

#[test]
fn nodes_in_depth_order_with_losses() {
    let path = temp_db("depth");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    let now = unix_ms();
    for (node, hops, parent) in [(3, 3, Some(2)), (1, 1, Some(0)), (2, 2, Some(1))] {
        h.blocking_send(StoreMsg::Status {
            status: status(node, hops, parent),
            received_ms: now,
        })
        .unwrap();
    }
    h.blocking_send(StoreMsg::NodeSeen {
        node: 9,
        boot_epoch: 1,
        at_ms: now,
    })
    .unwrap();
    for (first_seq, count, reason) in [
        (100, 5, LossReason::RingOverflow),
        (200, 2, LossReason::OriginRestarted),
    ] {
        h.blocking_send(StoreMsg::Loss {
            lost: LostSamples {
                origin: 3,
                sensor: 0,
                boot_epoch: 1,
                first_seq,
                count,
                reason,
            },
            at_ms: now,
        })
        .unwrap();
    }
    h.blocking_flush().unwrap();
    let r = store.reader().unwrap();
    let nodes = r.nodes(now + 1500).unwrap();
    let ids: Vec<u16> = nodes.iter().map(|n| n.id).collect();
    assert_eq!(
        ids,
        vec![1, 2, 3, 9],
        "depth order, never-reported hops last"
    );
    assert_eq!(nodes[2].gaps, 2);
    assert_eq!(nodes[2].samples_lost, 7);
    assert_eq!(nodes[2].parent, Some(2));
    assert_eq!(nodes[0].link_quality_pct, Some(100.0));
    assert!((nodes[0].last_seen_s - 1.5).abs() < 1e-9);
    let t = r.totals().unwrap();
    assert_eq!(t.losses_by_reason.get("ring_overflow"), Some(&5));
    assert_eq!(t.losses_by_reason.get("origin_restarted"), Some(&2));
    assert_eq!(r.reported_sensors(1).unwrap(), Some(vec![0]));
    assert_eq!(r.reported_sensors(9).unwrap(), None);
    drop(h);
    store.close().unwrap();
}

#[test]
fn loss_over_stored_samples_records_only_the_missing_runs() {
    // A restarted gateway may declare "gone" samples an earlier run stored.
    let path = temp_db("loss-clip");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    send_samples(&h, batch(4, 0, 1, 0, 10));
    send_samples(&h, batch(4, 0, 1, 15, 5));
    h.blocking_send(StoreMsg::Loss {
        lost: LostSamples {
            origin: 4,
            sensor: 0,
            boot_epoch: 1,
            first_seq: 0,
            count: 25,
            reason: LossReason::RingOverflow,
        },
        at_ms: unix_ms(),
    })
    .unwrap();
    h.blocking_flush().unwrap();
    let r = store.reader().unwrap();
    let n = &r.nodes(unix_ms()).unwrap()[0];
    // Stored 0..10 and 15..20: lost are 10..15 and 20..25.
    assert_eq!((n.gaps, n.samples_lost), (2, 10));
    assert_eq!(StoreCounters::get(&store.counters().samples_lost), 10);
    drop(h);
    store.close().unwrap();
}

#[test]
fn a_restarted_gateway_does_not_count_a_recorded_gap_twice() {
    // Run 1 stores 0..10 and 15..20 and records the gap 10..15. After a restart the protocol
    // machine's stream starts at 0 again, so it declares everything below the origin's
    // oldest retained sample (25) gone: only 20..25 is news. Totals, per-node figures and the
    // writer's counter must agree with the distinct lost sequence numbers (10).
    let path = temp_db("loss-restart");
    let loss = |first_seq, count| StoreMsg::Loss {
        lost: LostSamples {
            origin: 4,
            sensor: 0,
            boot_epoch: 1,
            first_seq,
            count,
            reason: LossReason::RingOverflow,
        },
        at_ms: unix_ms(),
    };
    {
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        send_samples(&h, batch(4, 0, 1, 0, 10));
        h.blocking_send(loss(10, 5)).unwrap();
        send_samples(&h, batch(4, 0, 1, 15, 5));
        drop(h);
        store.close().unwrap();
    }
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    h.blocking_send(loss(0, 25)).unwrap();
    // The same declaration again (e.g. a second status report): nothing new.
    h.blocking_send(loss(0, 25)).unwrap();
    h.blocking_flush().unwrap();
    let r = store.reader().unwrap();
    let n = &r.nodes(unix_ms()).unwrap()[0];
    assert_eq!((n.gaps, n.samples_lost), (2, 10), "{n:?}");
    assert_eq!(
        r.totals().unwrap().losses_by_reason.get("ring_overflow"),
        Some(&10)
    );
    assert_eq!(StoreCounters::get(&store.counters().samples_lost), 5);
    drop(h);
    store.close().unwrap();
}

#[test]
fn overlapping_loss_records_of_an_older_gateway_count_once() {
    // Rows an older gateway wrote after a restart: 10..15 recorded twice, 12..20 overlapping.
    let path = temp_db("loss-overlap");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    send_samples(&store.handle(), batch(6, 0, 1, 0, 10));
    store.close().unwrap();
    let conn = Connection::open(&path).unwrap();
    for (sensor, first, count, reason) in [
        (0, 10, 5, "ring_overflow"),
        (0, 10, 5, "ring_overflow"),
        (0, 12, 8, "reorder_overflow"),
        (1, 10, 5, "ring_overflow"),
    ] {
        conn.execute(
            "INSERT INTO losses (origin, sensor, boot_epoch, first_seq, count, reason, recorded_ms) \
             VALUES (6, ?1, 1, ?2, ?3, ?4, 0)",
            rusqlite::params![sensor, first, count, reason],
        )
        .unwrap();
    }
    drop(conn);
    let r = StoreReader::open(&path).unwrap();
    let n = r.node(6, unix_ms()).unwrap().unwrap();
    // Sensor 0: 10..20 (two records add samples); sensor 1: 10..15.
    assert_eq!((n.gaps, n.samples_lost), (3, 15), "{n:?}");
    assert_eq!(r.nodes(unix_ms()).unwrap()[0].samples_lost, 15);
    let t = r.totals().unwrap();
    assert_eq!(t.losses_by_reason.get("ring_overflow"), Some(&10));
    assert_eq!(t.losses_by_reason.get("reorder_overflow"), Some(&5));
}

#[test]
fn pushes_acks_and_parameter_history() {
    let path = temp_db("history");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let id = rt
        .block_on(h.new_push(param_set(1, 1), PushOrigin::by("test")))
        .unwrap();
    let r = store.reader().unwrap();
    // The push is committed before new_push returns.
    let p = r.push(id).unwrap().unwrap();
    assert_eq!((p.state.as_str(), p.version, p.attempts), ("pending", 1, 0));
    assert_eq!(r.max_param_version(1, 0, "accel").unwrap(), 1);
    assert_eq!(r.max_param_version(1, 0, "gyro").unwrap(), 0);
    // The same version again is refused.
    assert!(matches!(
        rt.block_on(h.new_push(param_set(1, 1), PushOrigin::by("test"))),
        Err(StoreError::VersionExists { version: 1 })
    ));

    h.blocking_send(StoreMsg::PushUpdate {
        push_id: id,
        state: PushRecordState::Pending,
        attempts: 2,
        at_ms: 10,
    })
    .unwrap();
    let ack = ParamAck {
        node: 1,
        sensor: 0,
        triad: Triad::Accel,
        version: 1,
        digest: [0; 16],
        outcome: ParamOutcome::Applied,
    };
    h.blocking_send(StoreMsg::Ack { ack, at_ms: 20 }).unwrap();
    h.blocking_send(StoreMsg::PushUpdate {
        push_id: id,
        state: PushRecordState::Applied,
        attempts: 2,
        at_ms: 20,
    })
    .unwrap();
    // A late update after the final state does not change it.
    h.blocking_send(StoreMsg::PushUpdate {
        push_id: id,
        state: PushRecordState::Failed,
        attempts: 3,
        at_ms: 30,
    })
    .unwrap();
    // Version 2 is pushed and rejected.
    let id2 = rt
        .block_on(h.new_push(param_set(1, 2), PushOrigin::by("test")))
        .unwrap();
    let rej = PushRecordState::Rejected(RejectReason::IllConditioned);
    h.blocking_send(StoreMsg::PushUpdate {
        push_id: id2,
        state: rej,
        attempts: 1,
        at_ms: 40,
    })
    .unwrap();
    h.blocking_flush().unwrap();

    let p = r.push(id).unwrap().unwrap();
    assert_eq!(
        (p.state.as_str(), p.attempts, p.finished_ms),
        ("applied", 2, Some(20))
    );
    let p2 = r.push(id2).unwrap().unwrap();
    assert_eq!(p2.state, "rejected");
    assert_eq!(p2.reason.as_deref(), Some("ill_conditioned"));
    assert!(r.push(999).unwrap().is_none());
    // Version 1 active since the ack.
    let conn = Connection::open(&path).unwrap();
    let hist: Vec<(i64, String)> = conn
        .prepare("SELECT version, source FROM param_activations WHERE node = 1 ORDER BY id")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(hist, vec![(1, "ack".to_string())]);
    let acks: i64 = conn
        .query_row("SELECT COUNT(*) FROM param_acks", [], |r| r.get(0))
        .unwrap();
    assert_eq!(acks, 1);
    let t = r.totals().unwrap();
    assert_eq!(t.pushes_by_state.get("applied"), Some(&1));
    assert_eq!(t.pushes_by_state.get("rejected"), Some(&1));
    assert_eq!(r.max_param_version(1, 0, "accel").unwrap(), 2);
    drop(h);
    store.close().unwrap();
}

#[test]
fn versions_up_to_the_bound_round_trip_and_above_it_are_refused() {
    use borelink_params::MAX_VERSION;
    let path = temp_db("big-versions");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let big = MAX_VERSION - 1;
    let id = rt
        .block_on(h.new_push(param_set(1, big), PushOrigin::by("test")))
        .unwrap();
    let ack = |version| ParamAck {
        node: 1,
        sensor: 0,
        triad: Triad::Accel,
        version,
        digest: [0; 16],
        outcome: ParamOutcome::Applied,
    };
    h.blocking_send(StoreMsg::Ack {
        ack: ack(big),
        at_ms: 5,
    })
    .unwrap();
    // From outside (a node's ack): above the bound, refused by the writer, never stored.
    h.blocking_send(StoreMsg::Ack {
        ack: ack(u64::MAX),
        at_ms: 6,
    })
    .unwrap();
    h.blocking_flush().unwrap();
    let r = store.reader().unwrap();
    assert_eq!(r.push(id).unwrap().unwrap().version, big);
    assert_eq!(r.max_param_version(1, 0, "accel").unwrap(), big);
    match rt.block_on(h.new_push(param_set(1, MAX_VERSION + 1), PushOrigin::by("test"))) {
        Err(StoreError::OutOfRange { what, value }) => {
            assert_eq!((what, value), ("parameter set version", MAX_VERSION + 1))
        }
        other => panic!("expected OutOfRange, got {other:?}"),
    }
    let conn = Connection::open(&path).unwrap();
    let negative: i64 = conn
        .query_row(
            "SELECT (SELECT COUNT(*) FROM param_sets WHERE version < 0) + \
             (SELECT COUNT(*) FROM param_acks WHERE version < 0) + \
             (SELECT COUNT(*) FROM param_activations WHERE version < 0)",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(negative, 0);
    let acks: i64 = conn
        .query_row("SELECT COUNT(*) FROM param_acks", [], |r| r.get(0))
        .unwrap();
    assert_eq!(acks, 1);
    let active: u64 = conn
        .query_row(
            "SELECT version FROM active_params WHERE node = 1",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(active, big);
    drop(h);
    store.close().unwrap();
}

#[test]
fn restart_bumps_boot_epoch_and_keeps_pending_pushes_resumable() {
    let path = temp_db("restart");
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let mut set = param_set(4, 1);
    // Values that are not exact in decimal: the rebuilt set must be bit-identical.
    set.body.m[0][0] = 1.01;
    set.body.b = [0.1, -0.2, 1.0e-7];
    set.body.ref_temp_c = 21.3;
    let (id, done) = {
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        assert_eq!(store.boot_epoch(), 1);
        let h = store.handle();
        let id = rt
            .block_on(h.new_push(set.clone(), PushOrigin::by("test")))
            .unwrap();
        let done = rt
            .block_on(h.new_push(param_set(5, 1), PushOrigin::by("test")))
            .unwrap();
        h.blocking_send(StoreMsg::PushUpdate {
            push_id: id,
            state: PushRecordState::Pending,
            attempts: 3,
            at_ms: unix_ms(),
        })
        .unwrap();
        h.blocking_send(StoreMsg::PushUpdate {
            push_id: done,
            state: PushRecordState::Applied,
            attempts: 1,
            at_ms: unix_ms(),
        })
        .unwrap();
        drop(h);
        store.close().unwrap();
        (id, done)
    };
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    assert_eq!(store.boot_epoch(), 2);
    let r = store.reader().unwrap();
    let p = r.push(id).unwrap().unwrap();
    assert_eq!(
        p.state, "pending",
        "a restart leaves pending pushes pending"
    );
    let pending = r.pending_pushes_with_sets().unwrap();
    assert_eq!(pending.len(), 1, "{pending:?}");
    assert_eq!(pending[0].push_id, id);
    assert_eq!(pending[0].attempts, 3);
    assert_eq!(pending[0].created_ms, p.created_ms);
    assert_eq!(pending[0].set.as_ref().unwrap(), &set);
    assert_eq!(r.push(done).unwrap().unwrap().state, "applied");
    // Failing it with a reason of its own.
    store
        .handle()
        .blocking_send(StoreMsg::PushUpdate {
            push_id: id,
            state: PushRecordState::FailedWith("deadline passed while the gateway was down".into()),
            attempts: 3,
            at_ms: unix_ms(),
        })
        .unwrap();
    store.handle().blocking_flush().unwrap();
    let p = r.push(id).unwrap().unwrap();
    assert_eq!(
        (p.state.as_str(), p.reason.as_deref()),
        ("failed", Some("deadline passed while the gateway was down"))
    );
    assert!(p.finished_ms.is_some());
    assert!(r.pending_pushes_with_sets().unwrap().is_empty());
    drop(r);
    store.close().unwrap();
}

#[test]
fn a_damaged_stored_set_is_reported_not_resent() {
    let path = temp_db("damaged-set");
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let id = rt
        .block_on(
            store
                .handle()
                .new_push(param_set(4, 1), PushOrigin::by("test")),
        )
        .unwrap();
    store.close().unwrap();
    let conn = Connection::open(&path).unwrap();
    conn.execute(
        "UPDATE param_sets SET params_json = replace(params_json, '0.1', '0.2')",
        [],
    )
    .unwrap();
    drop(conn);
    let r = StoreReader::open(&path).unwrap();
    let pending = r.pending_pushes_with_sets().unwrap();
    assert_eq!(pending.len(), 1);
    assert_eq!(pending[0].push_id, id);
    let err = pending[0].set.as_ref().unwrap_err();
    assert!(err.contains("digest"), "{err}");
}

#[test]
fn reader_refuses_missing_or_foreign_files() {
    let path = temp_db("foreign");
    assert!(
        StoreReader::open(&path).is_err(),
        "a missing file is not created"
    );
    assert!(!path.exists());
    Connection::open(&path)
        .unwrap()
        .execute_batch("CREATE TABLE x (y)")
        .unwrap();
    assert!(matches!(
        StoreReader::open(&path),
        Err(StoreError::NotAGatewayDb { .. })
    ));
}

#[test]
fn a_status_built_before_an_applied_ack_does_not_roll_the_version_back() {
    let path = temp_db("stale-status");
    let report = |epoch: u32, version: u64| {
        let mut st = status(7, 1, Some(0));
        st.boot_epoch = epoch;
        st.sensors[0].accel_params_version = version;
        StoreMsg::Status {
            status: st,
            received_ms: unix_ms(),
        }
    };
    let active = |store: &Store| {
        let n = store.reader().unwrap().node(7, unix_ms()).unwrap().unwrap();
        n.params
            .iter()
            .find(|p| p.triad == "accel")
            .map(|p| (p.version, p.source.clone()))
    };
    let ack = |version: u64| StoreMsg::Ack {
        ack: ParamAck {
            node: 7,
            sensor: 0,
            triad: Triad::Accel,
            version,
            digest: [0; 16],
            outcome: ParamOutcome::Applied,
        },
        at_ms: unix_ms(),
    };
    {
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        h.blocking_send(report(1, 2)).unwrap();
        h.blocking_send(ack(3)).unwrap();
        // A report the node built before applying 3, arriving after the ack: stale.
        h.blocking_send(report(1, 2)).unwrap();
        h.blocking_flush().unwrap();
        assert_eq!(active(&store), Some((3, "ack".into())));
        drop(h);
        store.close().unwrap();
    }
    // After a gateway restart the node's boot epoch is known from the database: the same
    // holds for an ack and a late report of this run.
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    h.blocking_send(ack(4)).unwrap();
    h.blocking_send(report(1, 3)).unwrap();
    h.blocking_flush().unwrap();
    assert_eq!(active(&store), Some((4, "ack".into())));
    // A newer boot that reports a lower version (its store was reset) is the node's word.
    h.blocking_send(report(2, 1)).unwrap();
    h.blocking_flush().unwrap();
    assert_eq!(active(&store), Some((1, "status".into())));
    drop(h);
    store.close().unwrap();
}

#[test]
fn the_latest_reported_limit_is_kept_per_node() {
    let path = temp_db("limits");
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    let report = |node: u16, limit: f32| {
        let mut st = status(node, 1, Some(0));
        st.max_condition_number = limit;
        h.blocking_send(StoreMsg::Status {
            status: st,
            received_ms: unix_ms(),
        })
        .unwrap();
    };
    report(1, 50.0);
    report(1, 20.0);
    report(2, 7.5);
    // Not a usable limit (the machine's own status without an owner says 0): the default.
    report(3, 0.0);
    report(4, f32::NAN);
    store.close().unwrap();
    let r = StoreReader::open(&path).unwrap();
    let limit = |node| r.node_limits(node).unwrap().max_condition_number;
    assert_eq!(limit(1), 20.0);
    assert_eq!(limit(2), 7.5);
    let default = borelink_params::DEFAULT_MAX_CONDITION_NUMBER;
    assert_eq!(limit(3), default);
    assert_eq!(limit(4), default);
    assert_eq!(limit(9), default, "never heard");
}

/// Schema version 2 (issue 11): a database of version 1, whose `pushes` has no `pushed_by`
/// nor `rollback_of`, gains both at open; its old pushes read as `null`, new ones record who.
#[test]
fn a_version_1_database_gains_pushed_by_and_rollback_of() {
    let path = temp_db("schema-v1");
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let old = rt
        .block_on(
            store
                .handle()
                .new_push(param_set(1, 1), PushOrigin::by("x")),
        )
        .unwrap();
    store.close().unwrap();
    // Make it what a version-1 gateway left.
    let conn = Connection::open(&path).unwrap();
    conn.execute_batch(
        "ALTER TABLE pushes DROP COLUMN pushed_by; ALTER TABLE pushes DROP COLUMN rollback_of; \
         PRAGMA user_version = 1;",
    )
    .unwrap();
    drop(conn);
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let version: i64 = Connection::open(&path)
        .unwrap()
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(version, schema::SCHEMA_VERSION);
    let origin = PushOrigin {
        pushed_by: "alice".into(),
        rollback_of: Some(1),
    };
    let new = rt
        .block_on(store.handle().new_push(param_set(1, 2), origin))
        .unwrap();
    let r = store.reader().unwrap();
    let p = r.push(old).unwrap().unwrap();
    assert_eq!((p.pushed_by, p.rollback_of), (None, None));
    let p = r.push(new).unwrap().unwrap();
    assert_eq!(
        (p.pushed_by.as_deref(), p.rollback_of),
        (Some("alice"), Some(1))
    );
    // The stored set of version 1 is still read back for a rollback; no version 3 exists.
    let set = r
        .signed_set(1, 0, Triad::Accel, 1)
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(set, param_set(1, 1));
    assert!(r.signed_set(1, 0, Triad::Accel, 3).unwrap().is_none());
    assert!(r.signed_set(1, 0, Triad::Gyro, 1).unwrap().is_none());
    drop(r);
    store.close().unwrap();
    // A newer database than this gateway's is refused and left as it is.
    Connection::open(&path)
        .unwrap()
        .execute_batch("PRAGMA user_version = 99")
        .unwrap();
    assert!(matches!(
        Store::open(&path, WriterConfig::default()),
        Err(StoreError::SchemaTooNew { found: 99, .. })
    ));
    let version: i64 = Connection::open(&path)
        .unwrap()
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(version, 99, "not overwritten by the refused open");
}
