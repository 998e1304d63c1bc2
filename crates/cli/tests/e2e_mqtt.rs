//! End to end: the real `borelink gateway` publishing a two-node string's samples to a real
//! mosquitto broker (Sparkplug B over MQTT, QoS 1), with a subscriber decoding the payloads.
//! The broker is stopped in the middle of the run and started again, then stopped again and
//! the gateway restarted while it is down: at the end every stored sample has arrived, none
//! twice once deduplicated by its key, and each stream's samples arrived in order.

mod common;

use std::time::Duration;

use common::mosquitto::{Broker, Subscriber};
use common::{samples_stored, stored_seqs, wait_all_seen, wait_for, Daemons, World};

const EDGE: &str = "well-a";

#[test]
fn mqtt_store_and_forward_survives_broker_outages_and_a_gateway_restart() {
    let world = World::setup(
        "mqtt",
        2,
        &[
            "--loss",
            "0",
            "--jitter-ms",
            "0",
            "--delay-ms",
            "0",
            "--rate-hz",
            "25",
        ],
    );
    let mut broker = Broker::start(&world.dir);
    let url = broker.url();
    world.edit_config("gateway.toml", |t| {
        let mut m = toml::Table::new();
        m.insert("url".into(), url.clone().into());
        m.insert("group_id".into(), "rig-7".into());
        m.insert("edge_node_id".into(), EDGE.into());
        m.insert("max_batch_samples".into(), 50.into());
        t.insert("mqtt".into(), m.into());
    });
    let sub = Subscriber::start(broker.port, "e2e-subscriber");
    wait_until(
        "the subscriber is connected",
        Duration::from_secs(20),
        || sub.seen.lock().unwrap().connects >= 1,
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start_all_nodes(2);
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    wait_for("samples published", Duration::from_secs(30), &mut d, || {
        (sub.received(EDGE) > 200).then_some(())
    });

    // Outage 1: the broker goes away while the string keeps delivering.
    broker.stop();
    let at_stop = samples_stored(&world);
    wait_for(
        "samples stored while the broker is down",
        Duration::from_secs(30),
        &mut d,
        || (samples_stored(&world) > at_stop + 150).then_some(()),
    );
    broker.restart();
    let got = sub.received(EDGE);
    wait_for(
        "publication resumed",
        Duration::from_secs(30),
        &mut d,
        || (sub.received(EDGE) > got + 150).then_some(()),
    );

    // Outage 2: the broker is down and the gateway restarts meanwhile.
    broker.stop();
    assert_eq!(d.terminate("gateway"), Some(0), "{}", d.logs());
    d.start("gateway");
    let at_restart = samples_stored(&world);
    wait_for(
        "storage resumed after the gateway restart",
        Duration::from_secs(45),
        &mut d,
        || (samples_stored(&world) > at_restart + 150).then_some(()),
    );
    broker.restart();

    // The string stops; everything stored must reach the subscriber.
    for i in 1..=2 {
        d.terminate(&format!("node-{i}"));
    }
    let db = world.db();
    let stored = wait_for(
        "every stored sample published",
        Duration::from_secs(60),
        &mut d,
        || {
            let stored = stored_seqs(&db);
            let total: usize = stored.values().map(Vec::len).sum();
            let got: usize = sub.streams(EDGE).values().map(Vec::len).sum();
            (got >= total && total > 0).then_some(stored)
        },
    );
    let got = sub.streams(EDGE);
    let mut total = 0usize;
    for ((origin, sensor, epoch), seqs) in &stored {
        let key = (*origin as u64, *sensor as u64, *epoch as u64);
        let received = got
            .get(&key)
            .unwrap_or_else(|| panic!("stream {key:?} never published"));
        let want: Vec<u64> = seqs.iter().map(|&s| s as u64).collect();
        let mut sorted = received.clone();
        sorted.sort_unstable();
        assert_eq!(
            sorted, want,
            "stream {key:?}: the samples received (deduplicated) are the stored ones"
        );
        assert!(
            received.windows(2).all(|w| w[0] < w[1]),
            "stream {key:?}: new samples arrived in seq order"
        );
        total += want.len();
    }
    assert_eq!(got.len(), stored.len(), "no stream the store does not have");
    let dups = sub.received(EDGE) - total as u64;
    let seen = sub.seen.lock().unwrap();
    assert_eq!(seen.bad_payloads, 0);
    // Every batch says what it carries.
    for b in &seen.batches {
        assert_eq!(b.count as usize, b.seqs.len());
        assert_eq!(b.seqs.first().copied(), Some(b.first_seq));
        assert_eq!(
            b.topic,
            format!("spBv1.0/rig-7/DDATA/{EDGE}/node-{}", b.origin)
        );
        assert!(b.count <= 50);
    }
    let births = seen
        .topics
        .iter()
        .filter(|t| *t == &format!("spBv1.0/rig-7/NBIRTH/{EDGE}"))
        .count();
    assert!(births >= 3, "a birth per connection: {births}");
    assert!(seen
        .topics
        .iter()
        .any(|t| t.starts_with("spBv1.0/rig-7/DBIRTH/well-a/node-")));
    assert!(
        seen.topics
            .iter()
            .any(|t| t == &format!("spBv1.0/rig-7/NDEATH/{EDGE}")),
        "an NDEATH was seen (the will of a lost connection, or a clean stop)"
    );
    eprintln!(
        "mqtt e2e: {total} samples in {} streams, {} messages, {dups} duplicate samples dropped by the consumer",
        stored.len(),
        seen.batches.len()
    );
    drop(seen);
    // The subscriber can hold every sample before the gateway has its last acknowledgements:
    // samples delivered just before the second outage are republished from the cursor after
    // it (the duplicates above). Wait until the broker has acknowledged everything to the
    // gateway and the gateway has recorded it, then stop it cleanly.
    let read_cursor = || -> Option<(i64, i64, i64)> {
        let conn =
            rusqlite::Connection::open_with_flags(&db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .ok()?;
        conn.busy_timeout(Duration::from_secs(5)).ok()?;
        let (cursor, acked): (i64, i64) = conn
            .query_row(
                "SELECT acked_sample_id, samples_acked FROM mqtt_cursors WHERE group_id = 'rig-7' AND edge_node_id = ?1",
                [EDGE],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .ok()?;
        let max_id: i64 = conn
            .query_row("SELECT MAX(id) FROM samples", [], |r| r.get(0))
            .ok()?;
        Some((cursor, acked, max_id))
    };
    wait_until(
        "the gateway's recorded cursor to reach the last stored sample",
        Duration::from_secs(30),
        || read_cursor().is_some_and(|(cursor, _, max_id)| cursor == max_id),
    );
    assert_eq!(d.terminate("gateway"), Some(0));
    let (cursor, acked, max_id) = read_cursor().expect("the cursor row");
    assert_eq!(
        cursor, max_id,
        "everything acknowledged, and still so after the clean stop"
    );
    assert!(acked as usize >= total);
}

/// Polls `f` every 50 ms until true, or panics after `timeout`.
fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + timeout;
    while !f() {
        assert!(
            std::time::Instant::now() < deadline,
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
