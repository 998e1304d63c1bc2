//! End to end: two gateways (two wells, each with its own node) publish to one mosquitto
//! broker under distinct Sparkplug edge node ids; a subscriber sees each gateway's streams
//! whole and under its own edge node only. `examples/consumer.py` compiles, and its
//! Sparkplug decoder (plain Python, no packages) reads the gateways' real payloads the same
//! way the Rust decoder does.

mod common;

use std::process::Command;
use std::time::Duration;

use common::mosquitto::{decode_batch, Broker, Subscriber};
use common::{stored_seqs, wait_all_seen, wait_for, Daemons, World};

fn with_mqtt(world: &World, url: &str, edge: &str) {
    world.edit_config("gateway.toml", |t| {
        let mut m = toml::Table::new();
        m.insert("url".into(), url.into());
        m.insert("edge_node_id".into(), edge.into());
        t.insert("mqtt".into(), m.into());
    });
}

fn consumer_py() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/consumer.py")
}

#[test]
fn two_gateways_share_one_broker_without_clashing() {
    let flags = [
        "--loss",
        "0",
        "--jitter-ms",
        "0",
        "--delay-ms",
        "0",
        "--rate-hz",
        "20",
    ];
    let a = World::setup("mqtt2a", 1, &flags);
    let b = World::setup("mqtt2b", 1, &flags);
    let broker = Broker::start(&a.dir);
    with_mqtt(&a, &broker.url(), "well-a");
    with_mqtt(&b, &broker.url(), "well-b");
    let sub = Subscriber::start(broker.port, "two-subscriber");
    let mut da = Daemons::new(&a);
    let mut db = Daemons::new(&b);
    for d in [&mut da, &mut db] {
        d.start("gateway");
        d.start_all_nodes(1);
    }
    wait_all_seen(&a, &mut da, Duration::from_secs(45));
    wait_all_seen(&b, &mut db, Duration::from_secs(45));
    wait_for(
        "both wells published",
        Duration::from_secs(30),
        &mut da,
        || (sub.received("well-a") > 100 && sub.received("well-b") > 100).then_some(()),
    );
    da.terminate("node-1");
    db.terminate("node-1");
    for (world, d, edge) in [(&a, &mut da, "well-a"), (&b, &mut db, "well-b")] {
        let stored = wait_for(
            "everything stored published",
            Duration::from_secs(30),
            d,
            || {
                let s = stored_seqs(&world.db());
                let n: usize = s.values().map(Vec::len).sum();
                let got: usize = sub.streams(edge).values().map(Vec::len).sum();
                (got >= n && n > 0).then_some(s)
            },
        );
        let got = sub.streams(edge);
        assert_eq!(got.len(), stored.len(), "{edge}: its own streams only");
        for ((o, s, e), seqs) in stored {
            let key = (o as u64, s as u64, e as u64);
            let want: Vec<u64> = seqs.iter().map(|&q| q as u64).collect();
            assert_eq!(got[&key], want, "{edge} {key:?}: whole and in order");
        }
        assert_eq!(d.terminate("gateway"), Some(0));
    }
    let seen = sub.seen.lock().unwrap();
    for edge in ["well-a", "well-b"] {
        for ty in ["NBIRTH", "NDEATH"] {
            let t = format!("spBv1.0/borelink/{ty}/{edge}");
            assert!(seen.topics.contains(&t), "{t} missing");
        }
    }

    // The Python consumer: it compiles, and its decoder agrees with the Rust one.
    let py = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    // The bytecode goes to the test's directory, not the source tree.
    let st = Command::new(&py)
        .env("PYTHONPYCACHEPREFIX", a.dir.join("pycache"))
        .args(["-m", "py_compile"])
        .arg(consumer_py())
        .status();
    assert!(
        st.as_ref().is_ok_and(|s| s.success()),
        "python3 -m py_compile examples/consumer.py: {st:?} (.ci/run installs python3)"
    );
    let dir = a.dir.join("payloads");
    std::fs::create_dir_all(&dir).unwrap();
    let mut want = String::new();
    for (i, (topic, bytes)) in seen.raw.iter().enumerate() {
        std::fs::write(dir.join(format!("{i:02}.bin")), bytes).unwrap();
        let b = decode_batch(topic, bytes).expect("decodes");
        want.push_str(&format!(
            "{} {} {} {} {} {:?}\n",
            b.origin, b.sensor, b.boot_epoch, b.first_seq, b.count, b.seqs
        ));
    }
    assert!(!seen.raw.is_empty());
    let script = format!(
        "import sys, glob, importlib.util\n\
         spec = importlib.util.spec_from_file_location('consumer', {:?})\n\
         c = importlib.util.module_from_spec(spec); spec.loader.exec_module(c)\n\
         for f in sorted(glob.glob({:?} + '/*.bin')):\n\
         \x20   _, m = c.decode_payload(open(f, 'rb').read())\n\
         \x20   cols, rows = m['samples']\n\
         \x20   assert cols[0] == 'seq' and len(cols) == 9, cols\n\
         \x20   print(m['origin'], m['sensor'], m['boot_epoch'], m['first_seq'], m['count'], '[' + ', '.join(str(r[0]) for r in rows) + ']')\n",
        consumer_py().display().to_string(),
        dir.display().to_string()
    );
    let out = Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .args(["-c", &script])
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout), want);
}
