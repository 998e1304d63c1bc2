//! End to end: restart the gateway under a running five-node string. Every sample stored
//! (and so acknowledged) before the restart is still in the database afterwards, storage
//! resumes, nothing is stored twice, and every stream stays fully accounted for: the nodes
//! kept what was unacknowledged and resent it.

mod common;

use std::time::Duration;

use common::{
    check_accounting, samples_stored, stored_seqs, wait_all_seen, wait_for, Daemons, World,
};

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

    assert_eq!(
        d.terminate("gateway"),
        Some(0),
        "gateway stops cleanly on SIGTERM"
    );
    let before = stored_seqs(&world.db());
    let count_before: usize = before.values().map(Vec::len).sum();
    assert!(count_before > 200);
    // The string keeps sampling while the gateway is away.
    std::thread::sleep(Duration::from_secs(3));

    d.start("gateway");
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
