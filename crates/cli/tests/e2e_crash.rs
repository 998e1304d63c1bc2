//! End to end: kill -9 a middle node of a five-node string and restart it. With radio range
//! ±2 the node that relayed through it reroutes around the hole; the restarted node comes back with a new
//! boot epoch and the parameter version it had persisted; the gateway database never holds a
//! sample twice and every missing sequence number is accounted for as lost, with a reason.

mod common;

use std::time::Duration;

use common::{
    accel_version, check_accounting, get_json, node, push_wait, run_cli, samples_stored, status,
    wait_all_seen, wait_for, Daemons, World,
};

#[test]
fn middle_node_crash_reroutes_and_keeps_its_parameters() {
    let world = World::setup(
        "crash",
        5,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    // Node 5 hears 3 and 4, which are equally good (both two hops up). Start it before node
    // 4 so that it attaches to 3; hysteresis keeps it there once 4 appears. Node 4 hears 2
    // and 3 and always prefers 2 (one hop fewer).
    for name in ["node-1", "node-2", "node-3", "node-5"] {
        d.start(name);
    }
    wait_for(
        "node 5 attached to node 3",
        Duration::from_secs(40),
        &mut d,
        || {
            let n5 = node(&get_json(world.http, "/api/v1/nodes")?, 5)?;
            (n5["parent"] == 3).then_some(())
        },
    );
    d.start("node-4");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));

    // Give node 3 a parameter set first.
    let params = world.dir.join("p.toml");
    std::fs::write(
        &params,
        "format = \"borelink-params/1\"\nm = [[1.02, 0.01, 0.0], [0.0, 0.98, 0.0], [0.0, 0.0, 1.01]]\nb = [0.3, -0.2, 0.4]\n",
    )
    .unwrap();
    let out = push_wait(&world, "3", &params);
    assert!(
        out.status.success(),
        "push: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        d.logs()
    );
    let before = node(&status(&world), 3).unwrap();
    let epoch_before = before["boot_epoch"].as_u64().unwrap();
    assert_eq!(accel_version(&before), Some(1));

    let v = get_json(world.http, "/api/v1/nodes").unwrap();
    assert_eq!(
        node(&v, 5).unwrap()["parent"],
        3,
        "node 5 relays through node 3"
    );

    d.kill9("node-3");
    let stored_at_crash = samples_stored(&world);
    // The string reroutes around the hole where radio range allows: node 5 goes to 4 (which
    // is in range), node 4 stays on (or moves to) 2.
    wait_for(
        "node 5 rerouted to node 4, node 4 on node 2",
        Duration::from_secs(40),
        &mut d,
        || {
            let v = get_json(world.http, "/api/v1/nodes")?;
            let (n4, n5) = (node(&v, 4)?, node(&v, 5)?);
            (n4["parent"] == 2 && n5["parent"] == 4 && n5["last_seen_s"].as_f64()? < 3.0)
                .then_some(())
        },
    );
    // Nodes 4 and 5 deliver through the hole.
    let deep = |world: &World| -> u64 {
        let v = get_json(world.http, "/api/v1/nodes").unwrap_or_default();
        [4u64, 5]
            .iter()
            .filter_map(|&i| node(&v, i)?["samples_stored"].as_u64())
            .sum()
    };
    let deep_at_reroute = deep(&world);
    wait_for(
        "nodes 4 and 5 delivering after the reroute",
        Duration::from_secs(30),
        &mut d,
        || (deep(&world) > deep_at_reroute + 40).then_some(()),
    );
    assert!(samples_stored(&world) > stored_at_crash);

    // Restart node 3 with the same config and data dir.
    d.start("node-3");
    let n3 = wait_for(
        "node 3 back with a new boot epoch",
        Duration::from_secs(40),
        &mut d,
        || {
            let n3 = node(&get_json(world.http, "/api/v1/nodes")?, 3)?;
            (n3["boot_epoch"].as_u64()? > epoch_before && n3["last_seen_s"].as_f64()? < 3.0)
                .then_some(n3)
        },
    );
    // Its parameters survived the crash (persisted before the ack; reported in its status).
    wait_for(
        "node 3 reports version 1 after restart",
        Duration::from_secs(30),
        &mut d,
        || {
            let n3 = node(&status(&world), 3)?;
            (accel_version(&n3) == Some(1) && n3["boot_epoch"].as_u64()? > epoch_before)
                .then_some(())
        },
    );
    let _ = n3;
    // Samples of the new epoch arrive.
    let new_epoch = wait_for(
        "node 3 storing samples again",
        Duration::from_secs(30),
        &mut d,
        || {
            let seqs = common::stored_seqs(&world.db());
            seqs.iter()
                .find(|((o, _, e), s)| *o == 3 && *e as u64 > epoch_before && s.len() > 20)
                .map(|((_, _, e), _)| *e)
        },
    );
    d.assert_running();

    // Stop cleanly and check the database.
    for i in 1..=5 {
        assert_eq!(d.terminate(&format!("node-{i}")), Some(0));
    }
    assert_eq!(d.terminate("gateway"), Some(0));
    let lost = check_accounting(&world.db());
    let streams: Vec<_> = lost.keys().filter(|(o, _, _)| *o == 3).collect();
    assert!(
        streams.len() >= 2,
        "node 3 has an old and a new epoch: {streams:?}"
    );
    assert!(lost.contains_key(&(3, 0, new_epoch)));
    // Relayed traffic is resent end to end after the reroute: deep nodes lose nothing.
    for ((o, s, e), n) in &lost {
        if *o != 3 {
            assert_eq!(*n, 0, "stream ({o}, {s}, {e}) lost {n} samples");
        }
    }
    // The export shows the same rows, none twice.
    let csv = world.dir.join("export.csv");
    let db = world.db();
    let out = run_cli(
        &[
            "export",
            "--db",
            db.to_str().unwrap(),
            "--csv",
            "--output",
            csv.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "export: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    let total: usize = common::stored_seqs(&world.db())
        .values()
        .map(Vec::len)
        .sum();
    assert_eq!(rows.len(), total);
    let uniq: std::collections::BTreeSet<&&str> = rows.iter().collect();
    assert_eq!(uniq.len(), rows.len(), "no duplicate row in the export");
}
