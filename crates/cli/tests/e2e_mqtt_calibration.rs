//! End to end: a calibration through the real gateway's service (`borelink calibrate
//! --push --verify`, the node's control socket as the `tcp://` rig) with `[mqtt]` on a real
//! mosquitto: the finished session arrives as one `calibration/` record of the node's device
//! (state `done`, the solution's and the verification's figures, the version pushed) and
//! its push as `push/` records ending `applied`, made by `calibration:<session id>`.

mod common;

use std::time::Duration;

use borelink_gateway::mqtt::sparkplug::{Metric, MetricValue, Payload};
use common::mosquitto::{record_kind, record_str, record_u64, Broker, Subscriber};
use common::{fast_plan, run_cli, wait_all_seen, wait_for, Daemons, World};

const EDGE: &str = "well-cal";

fn double(p: &Payload, name: &str) -> Option<f64> {
    match p.metric(name).and_then(|m: &Metric| m.value.as_ref()) {
        Some(MetricValue::DoubleValue(v)) => Some(*v),
        _ => None,
    }
}

#[test]
fn a_finished_calibration_and_its_push_are_published() {
    let world = World::setup(
        "mqtt-cal",
        1,
        &[
            "--rate-hz",
            "200",
            "--loss",
            "0",
            "--jitter-ms",
            "0",
            "--delay-ms",
            "0",
        ],
    );
    let broker = Broker::start(&world.dir);
    let url = broker.url();
    world.edit_config("gateway.toml", |t| {
        let mut m = toml::Table::new();
        m.insert("url".into(), url.into());
        m.insert("edge_node_id".into(), EDGE.into());
        t.insert("mqtt".into(), m.into());
    });
    let sub = Subscriber::start(broker.port, "e2e-cal-subscriber");
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));

    // The shipped six-position plan with a shorter stillness window.
    let plan = fast_plan(&world, "six-position.toml");
    let rig = format!("tcp://{}", world.control_addr("node-1.toml"));
    let url = world.gateway_url();
    let out = run_cli(
        &[
            "calibrate",
            "--gateway",
            &url,
            "--node",
            "1",
            "--sensor",
            "0",
            "--triad",
            "accel",
            "--plan",
            plan.to_str().unwrap(),
            "--rig",
            &rig,
            "--push",
            "--verify",
            "--json",
            "--samples",
            "100",
            "--settle",
            "0.2",
            "--timeout",
            "100",
        ],
        &world.dir,
        Duration::from_secs(110),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let session = r["session"].as_u64().expect("session id");
    let version = r["push"]["version"].as_u64().expect("push version");

    let cal = wait_for(
        "the calibration record",
        Duration::from_secs(30),
        &mut d,
        || {
            let s = sub.seen.lock().unwrap();
            s.records
                .iter()
                .find(|(_, p)| record_kind(p) == Some("calibration"))
                .cloned()
        },
    );
    let (topic, p) = cal;
    assert_eq!(topic, format!("spBv1.0/borelink/DDATA/{EDGE}/node-1"));
    assert_eq!(record_u64(&p, "calibration/id"), Some(session));
    assert_eq!(record_str(&p, "calibration/state").as_deref(), Some("done"));
    assert_eq!(
        record_str(&p, "calibration/triad").as_deref(),
        Some("accel")
    );
    assert_eq!(record_u64(&p, "calibration/push_version"), Some(version));
    assert_eq!(record_u64(&p, "calibration/n_params"), Some(12));
    assert_eq!(
        p.metric("calibration/failure_kind").unwrap().is_null,
        Some(true)
    );
    let (before, after) = (
        double(&p, "calibration/verify_error_before").expect("verify_error_before"),
        double(&p, "calibration/verify_error_after").expect("verify_error_after"),
    );
    assert!(after < before, "verification: {before} -> {after}");
    assert!(double(&p, "calibration/condition_number").is_some());
    let by = format!("calibration:{session}");
    wait_for(
        "the calibration's push applied",
        Duration::from_secs(30),
        &mut d,
        || {
            let s = sub.seen.lock().unwrap();
            s.records
                .iter()
                .any(|(_, p)| {
                    record_kind(p) == Some("push")
                        && record_u64(p, "push/version") == Some(version)
                        && record_str(p, "push/state").as_deref() == Some("applied")
                        && record_str(p, "push/pushed_by").as_deref() == Some(by.as_str())
                })
                .then_some(())
        },
    );
    let s = sub.seen.lock().unwrap();
    let calibrations = s
        .records
        .iter()
        .filter(|(_, p)| record_kind(p) == Some("calibration"))
        .count();
    assert_eq!(calibrations, 1, "one session, published once");
    assert!(s.undeclared.is_empty(), "{:?}", s.undeclared);
    assert_eq!(s.bad_payloads, 0);
}
