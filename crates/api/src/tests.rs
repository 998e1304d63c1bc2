//! JSON shape of every contract type, against the literal JSON the gateway answered before
//! the contract existed (same keys, same values).

use serde_json::{json, Value};

use super::*;

fn node() -> NodeInfo {
    NodeInfo {
        id: 3,
        boot_epoch: 2,
        parent: Some(2),
        hops: Some(3),
        rank: Some(768),
        link_quality_pct: Some(97.5),
        first_seen_ms: 1000,
        last_seen_ms: 5000,
        last_seen_s: 0.25,
        uptime_s: Some(40),
        queue_bytes: None,
        frames_dropped: Some(0),
        rate_hz: Some(50),
        samples_stored: 1200,
        duplicates: 4,
        gaps: 1,
        samples_lost: 10,
        params: vec![ActiveParam {
            sensor: 0,
            triad: "accel".into(),
            version: 2,
            since_ms: 4000,
            source: "ack".into(),
        }],
        rate_check: None,
    }
}

/// The node object as `serde_json::to_value(NodeRow)` wrote it.
fn node_json() -> Value {
    json!({
        "id": 3, "boot_epoch": 2, "parent": 2, "hops": 3, "rank": 768,
        "link_quality_pct": 97.5, "first_seen_ms": 1000, "last_seen_ms": 5000,
        "last_seen_s": 0.25, "uptime_s": 40, "queue_bytes": null, "frames_dropped": 0,
        "rate_hz": 50, "samples_stored": 1200, "duplicates": 4, "gaps": 1, "samples_lost": 10,
        "params": [{"sensor": 0, "triad": "accel", "version": 2, "since_ms": 4000, "source": "ack"}],
    })
}

fn round_trip<T>(v: &T, expected: Value)
where
    T: Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    assert_eq!(serde_json::to_value(v).unwrap(), expected);
    let back: T = serde_json::from_value(expected).unwrap();
    assert_eq!(&back, v);
}

#[test]
fn node_info_is_the_store_row_plus_the_rate_check_when_configured() {
    round_trip(&node(), node_json());
    let mut n = node();
    n.rate_check = Some(RateCheck {
        expected_rate_hz: 100,
        rate_mismatch: true,
    });
    let mut expected = node_json();
    expected["expected_rate_hz"] = json!(100);
    expected["rate_mismatch"] = json!(true);
    round_trip(&n, expected);
    assert_eq!(n.active_version(0, Triad::Accel), Some(2));
    assert_eq!(n.active_version(0, Triad::Gyro), None);
}

#[test]
fn node_list_has_nodes_and_now() {
    let list = NodeList {
        nodes: vec![node()],
        now_ms: 5250,
        store: None,
    };
    round_trip(&list, json!({"nodes": [node_json()], "now_ms": 5250}));
    let failing = NodeList {
        store: Some(StoreStatus {
            state: "failing".into(),
            failing_since_ms: Some(5000),
            error: Some("database or disk is full".into()),
            write_failures: 3,
        }),
        ..list
    };
    round_trip(
        &failing,
        json!({"nodes": [node_json()], "now_ms": 5250,
               "store": {"state": "failing", "failing_since_ms": 5000,
                         "error": "database or disk is full", "write_failures": 3}}),
    );
}

#[test]
fn push_accepted_and_push_info_keep_their_keys() {
    let accepted = PushAccepted {
        push_id: 7,
        node: 3,
        sensor: 0,
        triad: Triad::Gyro,
        version: 4,
        key_id: "0011223344556677".into(),
        state: "pending".into(),
        pushed_by: None,
        rollback_of: None,
    };
    round_trip(
        &accepted,
        json!({"push_id": 7, "node": 3, "sensor": 0, "triad": "gyro", "version": 4,
               "key_id": "0011223344556677", "state": "pending"}),
    );
    let rollback = PushAccepted {
        pushed_by: Some("alice".into()),
        rollback_of: Some(2),
        ..accepted
    };
    round_trip(
        &rollback,
        json!({"push_id": 7, "node": 3, "sensor": 0, "triad": "gyro", "version": 4,
               "key_id": "0011223344556677", "state": "pending",
               "pushed_by": "alice", "rollback_of": 2}),
    );
    let info = PushInfo {
        id: 7,
        node: 3,
        sensor: 0,
        triad: "accel".into(),
        version: 4,
        state: "rejected".into(),
        reason: Some("ill_conditioned".into()),
        attempts: 2,
        created_ms: 10,
        updated_ms: 20,
        finished_ms: Some(20),
        pushed_by: Some("anonymous".into()),
        rollback_of: None,
    };
    round_trip(
        &info,
        json!({"id": 7, "node": 3, "sensor": 0, "triad": "accel", "version": 4,
               "state": "rejected", "reason": "ill_conditioned", "attempts": 2,
               "created_ms": 10, "updated_ms": 20, "finished_ms": 20,
               "pushed_by": "anonymous", "rollback_of": null}),
    );
    // An older gateway's answer (no pushed_by, rollback_of) still reads.
    let old: PushInfo = serde_json::from_value(
        json!({"id": 7, "node": 3, "sensor": 0, "triad": "accel", "version": 4,
               "state": "pending", "reason": null, "attempts": 0,
               "created_ms": 10, "updated_ms": 20, "finished_ms": null}),
    )
    .unwrap();
    assert_eq!((old.pushed_by, old.rollback_of), (None, None));
}

#[test]
fn error_body_has_a_reason_only_when_refused_by_content() {
    let plain = ErrorBody {
        error: "unknown node 42".into(),
        reason: None,
        details: Vec::new(),
    };
    round_trip(&plain, json!({"error": "unknown node 42"}));
    let refused = ErrorBody {
        error: "M is ill-conditioned".into(),
        reason: Some("ill_conditioned".into()),
        details: Vec::new(),
    };
    round_trip(
        &refused,
        json!({"error": "M is ill-conditioned", "reason": "ill_conditioned"}),
    );
}

#[test]
fn push_request_reads_the_documented_body_with_defaults_and_writes_it_back() {
    // The minimal body of docs/operations.md.
    let r: PushRequest = serde_json::from_value(json!({
        "sensor": 0, "triad": "accel",
        "m": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "b": [0.0, 0.0, 0.0],
    }))
    .unwrap();
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    assert_eq!(r, PushRequest::new(0, Triad::Accel, identity, [0.0; 3]));
    assert_eq!(r.triad(), Some(Triad::Accel));
    assert_eq!(r.ref_temp_c, DEFAULT_REF_TEMP_C);
    // What the CLI sends: every value, the version only when given.
    let mut r = r;
    r.version = Some(5);
    assert_eq!(
        serde_json::to_value(&r).unwrap(),
        json!({"sensor": 0, "triad": "accel", "version": 5, "m": identity,
               "b": [0.0, 0.0, 0.0], "m_per_c": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
               "b_per_c": [0.0, 0.0, 0.0],
               "ref_temp_c": 25.0})
    );
    // A parameter file converted to JSON is accepted; unknown keys are not.
    let file: PushRequest = serde_json::from_value(json!({
        "sensor": 1, "triad": "gyro", "format": PARAM_FILE_FORMAT,
        "provenance": {"source": "x.csv"}, "m": identity, "b": [0.1, 0.2, 0.3],
    }))
    .unwrap();
    assert_eq!(file.format.as_deref(), Some(PARAM_FILE_FORMAT));
    assert!(serde_json::from_value::<PushRequest>(json!({
        "sensor": 0, "triad": "accel", "m": identity, "b": [0.0, 0.0, 0.0], "bogus": 1,
    }))
    .is_err());
    let odd = PushRequest {
        triad: "Accel".into(),
        ..PushRequest::new(0, Triad::Accel, identity, [0.0; 3])
    };
    assert_eq!(odd.triad(), None);
}

#[test]
fn routes_build_the_paths_the_server_routes() {
    assert_eq!(route::node(3), route::NODE.replace("{id}", "3"));
    assert_eq!(
        route::node_params(3),
        route::NODE_PARAMS.replace("{id}", "3")
    );
    assert_eq!(route::push(7), route::PUSH.replace("{id}", "7"));
}

#[test]
fn output_request_and_command_info_keep_their_keys() {
    let req: OutputRequest =
        serde_json::from_value(json!({"sensor": 0, "kind": "corrected"})).unwrap();
    assert_eq!(req.kind, "corrected");
    assert!(
        serde_json::from_value::<OutputRequest>(json!({"sensor": 0, "kind": "raw", "x": 1}))
            .is_err()
    );
    let info = CommandInfo {
        command_id: 3,
        node: 4,
        sensor: 0,
        kind: "raw".into(),
        seq: 17,
        state: "pending".into(),
        reason: None,
    };
    round_trip(
        &info,
        json!({"command_id": 3, "node": 4, "sensor": 0, "kind": "raw", "seq": 17, "state": "pending"}),
    );
    let rejected = CommandInfo {
        state: "rejected".into(),
        reason: Some("stale_version".into()),
        ..info
    };
    assert_eq!(
        serde_json::to_value(&rejected).unwrap()["reason"],
        "stale_version"
    );
    assert_eq!(route::node_output(4), "/api/v1/nodes/4/output");
    assert_eq!(route::command(3), "/api/v1/commands/3");
}

#[test]
fn rollback_request_has_sensor_triad_and_to_version_and_refuses_other_keys() {
    let req = RollbackRequest {
        sensor: 1,
        triad: "gyro".into(),
        to_version: 3,
    };
    round_trip(&req, json!({"sensor": 1, "triad": "gyro", "to_version": 3}));
    assert!(serde_json::from_value::<RollbackRequest>(
        json!({"sensor": 1, "triad": "gyro", "to_version": 3, "version": 9})
    )
    .is_err());
    assert_eq!(
        route::node_params_rollback(4),
        "/api/v1/nodes/4/params/rollback"
    );
}
