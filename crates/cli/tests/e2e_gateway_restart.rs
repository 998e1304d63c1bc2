//! End to end: restart the gateway under a running five-node string. Every sample stored
//! (and so acknowledged) before the restart is still in the database afterwards, storage
//! resumes, nothing is stored twice, and every stream stays fully accounted for: the nodes
//! kept what was unacknowledged and resent it. A parameter push still pending when the
//! gateway stops (its target paused, so it never answered) is resumed by the restarted gateway
//! under the same push id and applied once the node is back.

mod common;

use std::time::Duration;

use common::{
    accel_version, check_accounting, get_json, hand_params, node, run_cli, samples_stored, status,
    stored_seqs, wait_all_seen, wait_for, Daemons, World,
};

/// Sends `sig` to a daemon's process.
fn signal(pid: u32, sig: i32) {
    // SAFETY: plain syscall on the pid of a child the test owns (not yet reaped).
    let r = unsafe { libc::kill(pid as i32, sig) };
    assert_eq!(r, 0, "kill({pid}, {sig})");
}

/// `state` and `attempts` of push `id` as stored (read-only).
fn stored_push(db: &std::path::Path, id: i64) -> (String, i64, i64) {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("open gateway.db");
    conn.busy_timeout(Duration::from_secs(5)).unwrap();
    conn.query_row(
        "SELECT state, attempts, created_ms FROM pushes WHERE id = ?1",
        [id],
        |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
    )
    .expect("push row")
}

#[test]
fn gateway_restart_loses_no_acknowledged_sample() {
    let world = World::setup(
        "gwrestart",
        5,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start_all_nodes(5);
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    wait_for(
        "some samples stored",
        Duration::from_secs(30),
        &mut d,
        || (samples_stored(&world) > 200).then_some(()),
    );

    // Node 5 (deepest) pauses: a push to it is carried down but not answered.
    let node5 = d.pid("node-5");
    signal(node5, libc::SIGSTOP);
    let params = hand_params(&world, "hand.toml");
    let url = world.gateway_url();
    let out = run_cli(
        &[
            "push",
            "--gateway",
            &url,
            "--node",
            "5",
            "--sensor",
            "0",
            "--triad",
            "accel",
            params.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(30),
    );
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "push: {stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let push_id: i64 = stdout
        .strip_prefix("push ")
        .and_then(|s| s.split(':').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no push id in {stdout:?}"));
    let path = format!("/api/v1/pushes/{push_id}");
    wait_for(
        "the push transmitted at least once",
        Duration::from_secs(15),
        &mut d,
        || {
            let p = get_json(world.http, &path)?;
            (p["attempts"].as_u64()? >= 1).then_some(())
        },
    );

    assert_eq!(
        d.terminate("gateway"),
        Some(0),
        "gateway stops cleanly on SIGTERM"
    );
    let before = stored_seqs(&world.db());
    let count_before: usize = before.values().map(Vec::len).sum();
    assert!(count_before > 200);
    let (state, attempts_before, created_ms) = stored_push(&world.db(), push_id);
    assert_eq!(
        state, "pending",
        "the push is still pending when the gateway stops"
    );
    // The string keeps sampling while the gateway is away.
    std::thread::sleep(Duration::from_secs(3));

    d.start("gateway");
    wait_for(
        "the restarted gateway answering for the pending push",
        Duration::from_secs(20),
        &mut d,
        || {
            let p = get_json(world.http, &path)?;
            assert_ne!(
                p["state"], "failed",
                "the pending push was failed, not resumed: {p}"
            );
            Some(())
        },
    );
    signal(node5, libc::SIGCONT);
    // What `borelink push --wait` does: poll the same id until it is final.
    let done = wait_for(
        "the resumed push final",
        Duration::from_secs(45),
        &mut d,
        || get_json(world.http, &path).filter(|p| p["state"] != "pending"),
    );
    assert_eq!(done["state"], "applied", "{done}");
    assert_eq!(
        done["created_ms"].as_i64(),
        Some(created_ms),
        "the same push"
    );
    // The count continues from the stored one (it may not grow: node 5 can answer the copy
    // that reached its socket before it paused, before the resumed push is resent).
    assert!(
        done["attempts"].as_i64().unwrap() >= attempts_before,
        "{done}"
    );
    assert_eq!(accel_version(&node(&status(&world), 5).unwrap()), Some(1));
    wait_for(
        "storage resumed after the restart",
        Duration::from_secs(45),
        &mut d,
        || (samples_stored(&world) as usize > count_before + 300).then_some(()),
    );
    // Every node resumed, not just the shallow ones.
    wait_for(
        "every node storing after the restart",
        Duration::from_secs(30),
        &mut d,
        || {
            let now = stored_seqs(&world.db());
            before
                .iter()
                .all(|(k, seqs)| now.get(k).is_some_and(|s| s.len() > seqs.len()))
                .then_some(())
        },
    );
    d.assert_running();
    for i in 1..=5 {
        assert_eq!(d.terminate(&format!("node-{i}")), Some(0));
    }
    assert_eq!(d.terminate("gateway"), Some(0));

    let after = stored_seqs(&world.db());
    for (k, seqs) in &before {
        let now: std::collections::BTreeSet<i64> = after[k].iter().copied().collect();
        let missing: Vec<&i64> = seqs.iter().filter(|s| !now.contains(s)).take(5).collect();
        assert!(
            missing.is_empty(),
            "stream {k:?}: stored before the restart, gone after: {missing:?}"
        );
    }
    // No gap at all: what the gateway missed while down was resent by the origins.
    let lost = check_accounting(&world.db());
    for (k, n) in &lost {
        assert_eq!(
            *n, 0,
            "stream {k:?} lost {n} samples across a clean gateway restart"
        );
    }
}
