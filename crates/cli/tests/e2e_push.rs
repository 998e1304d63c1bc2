//! End to end: a gateway and five node agents as processes on loopback UDP. A parameter set
//! solved by `borelink solve` is pushed with `borelink push --wait` to a node three hops down
//! and acknowledged; `borelink status --json` shows the new version; a bad file and an
//! unknown node fail with clear messages; a set the node would refuse by content is refused
//! by the gateway before signing (exit 8, the reason named); `push --rollback-to 1` re-signs
//! version 1 as version 3 and the node applies it.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::{
    accel_version, hand_params, node, push_wait, run_cli, status, wait_all_seen, wait_for, Daemons,
    World,
};

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/examples")
        .join(name)
}

#[test]
fn push_acknowledged_and_errors_are_clear() {
    let world = World::setup(
        "push",
        5,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start_all_nodes(5);
    wait_all_seen(&world, &mut d, Duration::from_secs(45));

    // A parameter file from the solver, on a shipped example capture.
    let params = world.dir.join("accel-params.toml");
    let out = run_cli(
        &[
            "solve",
            "--input",
            example("table2-vn100-accel.csv").to_str().unwrap(),
            "--triad",
            "accel",
            "--output",
            params.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "solve: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let push = |node: &str, file: &str| push_wait(&world, node, Path::new(file));
    let out = push("3", params.to_str().unwrap());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "push: exit {:?}\n{stdout}\n{stderr}\n{}",
        out.status,
        d.logs()
    );

    // The status shows the version active at node 3 (learned from the node's ack).
    let v = status(&world);
    let n3 = node(&v, 3).expect("node 3 listed");
    assert_eq!(accel_version(&n3), Some(1), "{n3}");

    // A second push (hand-written file in the documented format) raises the version.
    let hand = hand_params(&world, "hand.toml");
    let out = push("3", hand.to_str().unwrap());
    assert!(
        out.status.success(),
        "second push: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    wait_for(
        "node 3 at version 2",
        Duration::from_secs(20),
        &mut d,
        || (accel_version(&node(&status(&world), 3)?) == Some(2)).then_some(()),
    );

    // A bad file fails before anything is sent, naming the problem.
    let bad = world.dir.join("bad.toml");
    std::fs::write(
        &bad,
        "format = \"borelink-params/1\"\nm = [[1.0, 0.0]]\nb = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let out = push("3", bad.to_str().unwrap());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml"), "message names the file: {err}");
    let out = push("3", world.dir.join("missing.toml").to_str().unwrap());
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.toml"));

    // An unknown node is refused by the gateway.
    let out = push("42", params.to_str().unwrap());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown node 42"), "{err}");

    // A set the node would refuse by content is refused by the gateway before signing:
    // exit 8 with the node's reason name, and nothing is pushed (the version stays 2).
    let vanishing = world.dir.join("vanishing.toml");
    std::fs::write(
        &vanishing,
        "format = \"borelink-params/1\"\ntriad = \"accel\"\n\
         m = [[1e-30, 0.0, 0.0], [0.0, 1e-30, 0.0], [0.0, 0.0, 1e-30]]\nb = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let out = push("3", vanishing.to_str().unwrap());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(8), "refused by content: {err}");
    assert!(err.contains("implausible"), "names the reason: {err}");
    let skewed = world.dir.join("skewed.toml");
    std::fs::write(
        &skewed,
        "format = \"borelink-params/1\"\ntriad = \"accel\"\n\
         m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-4]]\nb = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let out = push("3", skewed.to_str().unwrap());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(8), "refused by content: {err}");
    assert!(err.contains("ill_conditioned"), "names the reason: {err}");

    // Nothing crashed along the way, and the version is still 2.
    d.assert_running();
    assert_eq!(accel_version(&node(&status(&world), 3).unwrap()), Some(2));

    // Rollback: version 1 (the solver's set) re-signed as version 3, pushed and applied,
    // recorded as pushed by `anonymous` (this gateway runs without tokens).
    let url = world.gateway_url();
    let rollback = |to: &str, extra: &[&str]| {
        let mut args = vec![
            "push",
            "--gateway",
            &url,
            "--node",
            "3",
            "--sensor",
            "0",
            "--triad",
            "accel",
            "--rollback-to",
            to,
            "--wait",
            "--timeout",
            "45",
        ];
        args.extend_from_slice(extra);
        run_cli(&args, &world.dir, Duration::from_secs(60))
    };
    let out = rollback("1", &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "rollback: exit {:?}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("version 3 (rollback to version 1)")
            && stdout.contains("pushed by anonymous"),
        "{stdout}"
    );
    assert!(stdout.contains("applied"), "{stdout}");
    assert_eq!(accel_version(&node(&status(&world), 3).unwrap()), Some(3));
    // A version never signed for this triad: refused by the gateway, exit 7.
    let out = rollback("9", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(7), "{err}");
    assert!(err.contains("no version 9"), "{err}");
    // A file and --rollback-to together: a usage error.
    let out = rollback("1", &[params.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    d.assert_running();
    assert_eq!(accel_version(&node(&status(&world), 3).unwrap()), Some(3));
}
