//! End to end: the real `borelink gateway` publishes a node's status reports and its pushes'
//! outcomes to a real mosquitto as Sparkplug `DDATA` records of the node's device, declared
//! by its `DBIRTH`. The broker is killed with SIGKILL in the middle of the run (no clean
//! shutdown) and the gateway restarted while it is down; a push is made meanwhile. At the
//! end every status report stored has arrived (deduplicated by `status/id`), every push in
//! its final state (by `push/id`, `push/state`), and every stored sample.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use common::mosquitto::{record_kind, record_str, record_u64, Broker, Subscriber};
use common::{hand_params, push_wait, stored_seqs, wait_all_seen, wait_for, Daemons, World};

const EDGE: &str = "well-r";

fn db_status_ids(db: &std::path::Path) -> BTreeSet<u64> {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    conn.busy_timeout(Duration::from_secs(5)).unwrap();
    let mut stmt = conn.prepare("SELECT id FROM status_snapshots").unwrap();
    let ids = stmt
        .query_map([], |r| r.get::<_, i64>(0))
        .unwrap()
        .map(|r| r.unwrap() as u64)
        .collect();
    ids
}

fn db_pushes(db: &std::path::Path) -> BTreeMap<u64, String> {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    conn.busy_timeout(Duration::from_secs(5)).unwrap();
    let mut stmt = conn.prepare("SELECT id, state FROM pushes").unwrap();
    let rows = stmt
        .query_map([], |r| {
            Ok((r.get::<_, i64>(0)? as u64, r.get::<_, String>(1)?))
        })
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    rows
}

/// (status ids, push (id, state) pairs) the subscriber received for `EDGE`.
fn received(sub: &Subscriber) -> (BTreeSet<u64>, BTreeSet<(u64, String)>) {
    let s = sub.seen.lock().unwrap();
    let mut status = BTreeSet::new();
    let mut pushes = BTreeSet::new();
    for (topic, p) in &s.records {
        if !topic.contains(&format!("/DDATA/{EDGE}/")) {
            continue;
        }
        match record_kind(p) {
            Some("status") => {
                status.insert(record_u64(p, "status/id").expect("status/id"));
            }
            Some("push") => {
                pushes.insert((
                    record_u64(p, "push/id").expect("push/id"),
                    record_str(p, "push/state").expect("push/state"),
                ));
            }
            _ => {}
        }
    }
    (status, pushes)
}

#[test]
fn status_and_push_records_survive_a_broker_sigkill_and_a_gateway_restart() {
    let world = World::setup(
        "mqtt-records",
        1,
        &[
            "--loss",
            "0",
            "--jitter-ms",
            "0",
            "--delay-ms",
            "0",
            "--rate-hz",
            "20",
        ],
    );
    let mut broker = Broker::start(&world.dir);
    let url = broker.url();
    world.edit_config("gateway.toml", |t| {
        let mut m = toml::Table::new();
        m.insert("url".into(), url.clone().into());
        m.insert("group_id".into(), "rig-9".into());
        m.insert("edge_node_id".into(), EDGE.into());
        t.insert("mqtt".into(), m.into());
    });
    let sub = Subscriber::start(broker.port, "e2e-records-subscriber");
    wait_for_sub(&sub);
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    let db = world.db();
    wait_for("a status record", Duration::from_secs(30), &mut d, || {
        (!received(&sub).0.is_empty()).then_some(())
    });

    // A push while the broker is up: pending, then applied.
    let params = hand_params(&world, "accel.toml");
    let out = push_wait(&world, "1", &params);
    assert!(out.status.success(), "push: {out:?}\n{}", d.logs());
    wait_for(
        "push 1 applied published",
        Duration::from_secs(30),
        &mut d,
        || {
            received(&sub)
                .1
                .contains(&(1, "applied".into()))
                .then_some(())
        },
    );

    // The broker is killed (no shutdown); a push is made and the gateway restarted while it
    // is down.
    broker.kill9();
    let out = push_wait(&world, "1", &params);
    assert!(
        out.status.success(),
        "push while the broker is down: {out:?}"
    );
    assert_eq!(d.terminate("gateway"), Some(0), "{}", d.logs());
    d.start("gateway");
    let at_restart = db_status_ids(&db).len();
    wait_for(
        "status stored after the gateway restart",
        Duration::from_secs(45),
        &mut d,
        || (db_status_ids(&db).len() > at_restart + 1).then_some(()),
    );
    broker.restart();
    d.terminate("node-1");

    // Everything stored reaches the subscriber.
    let (status, pushes) = wait_for(
        "every status report and push state published",
        Duration::from_secs(60),
        &mut d,
        || {
            let want_status = db_status_ids(&db);
            let want_push: BTreeSet<(u64, String)> = db_pushes(&db).into_iter().collect();
            let (status, pushes) = received(&sub);
            (want_status.is_subset(&status) && want_push.is_subset(&pushes))
                .then_some((want_status, want_push))
        },
    );
    assert_eq!(pushes.len(), 2, "two pushes: {pushes:?}");
    assert!(pushes.iter().all(|(_, s)| s == "applied"), "{pushes:?}");
    let got = received(&sub);
    assert!(
        got.0.is_subset(&status),
        "no status report the store does not have"
    );
    let stored = stored_seqs(&db);
    wait_for(
        "every stored sample",
        Duration::from_secs(60),
        &mut d,
        || {
            let got: usize = sub.streams(EDGE).values().map(Vec::len).sum();
            let total: usize = stored.values().map(Vec::len).sum();
            (got >= total).then_some(())
        },
    );
    let seen = sub.seen.lock().unwrap();
    assert_eq!(seen.bad_payloads, 0);
    assert!(
        seen.undeclared.is_empty(),
        "DDATA metrics not in the device's DBIRTH: {:?}",
        seen.undeclared
    );
    eprintln!(
        "mqtt records e2e: {} status reports, {} push states, {} record messages",
        status.len(),
        pushes.len(),
        seen.records.len()
    );
    let raw = seen.raw_records.clone();
    drop(seen);
    consumer_reads_the_records(&world, &raw);
    let metrics = common::metrics(world.http).unwrap_or_default();
    let value = |name: &str| -> u64 {
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
            .unwrap_or_else(|| panic!("{name} not in /metrics: {metrics}"))
    };
    assert!(value("borelink_mqtt_pushes_acked_total ") >= 1);
    assert!(value("borelink_mqtt_status_acked_total ") >= 1);
}

fn wait_for_sub(sub: &Subscriber) {
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while sub.seen.lock().unwrap().connects < 1 {
        assert!(
            std::time::Instant::now() < deadline,
            "the subscriber did not connect"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `examples/consumer.py` decodes the gateway's real record payloads and prints each once:
/// its `Records.add` reports each new key, the same keys as the Rust decoder.
fn consumer_reads_the_records(world: &World, raw: &[(String, Vec<u8>)]) {
    use borelink_gateway::mqtt::sparkplug::Payload;
    assert!(!raw.is_empty());
    let dir = world.dir.join("record-payloads");
    std::fs::create_dir_all(&dir).unwrap();
    let mut want = String::new();
    let mut keys = BTreeSet::new();
    for (i, (_, bytes)) in raw.iter().enumerate() {
        std::fs::write(dir.join(format!("{i:02}.bin")), bytes).unwrap();
        let p = Payload::from_bytes(bytes).unwrap();
        let kind = record_kind(&p).unwrap();
        let key = match kind {
            "status" => format!("status {}", record_u64(&p, "status/id").unwrap()),
            "push" => format!(
                "push {} {}",
                record_u64(&p, "push/id").unwrap(),
                record_str(&p, "push/state").unwrap()
            ),
            other => panic!("unexpected record {other}"),
        };
        want.push_str(&format!("{key} {}\n", keys.insert(key.clone())));
    }
    let consumer =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/consumer.py");
    let script = format!(
        "import sys, io, glob, importlib.util\n\
         spec = importlib.util.spec_from_file_location('consumer', {:?})\n\
         c = importlib.util.module_from_spec(spec); spec.loader.exec_module(c)\n\
         r = c.Records()\n\
         for f in sorted(glob.glob({:?} + '/*.bin')):\n\
         \x20   _, m = c.decode_payload(open(f, 'rb').read())\n\
         \x20   kind = c.record_kind(m)\n\
         \x20   key = ' '.join(str(m[k]) for k in c.RECORD_KEYS[kind])\n\
         \x20   print(kind, key, r.add('e', m, out=io.StringIO()))\n",
        consumer.display().to_string(),
        dir.display().to_string()
    );
    let py = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let out = std::process::Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .args(["-c", &script])
        .output()
        .expect("python3 (.ci/run installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        want.replace("true", "True").replace("false", "False")
    );
}
