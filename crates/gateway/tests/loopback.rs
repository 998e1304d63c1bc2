//! End to end over loopback UDP: the real gateway runtime (store, API, link, protocol
//! machine) against an in-test `borelink_net::Node` driven on its own socket. Samples must be
//! stored exactly once, a parameter push must be acknowledged and visible through the API,
//! and a clean shutdown must leave everything in the database.

mod common;

use std::sync::Arc;

use borelink_gateway::store::StoreReader;
use borelink_gateway::GatewayFileConfig;
use common::{http, run_node, temp_dir, wait_json};
use serde_json::Value;
use tokio::net::UdpSocket;
use tokio::sync::watch;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_stored_and_push_acknowledged_over_loopback_udp() {
    let dir = temp_dir("loopback");
    let key = borelink_keys::generate();
    borelink_keys::write_signing_key(&dir.join("gateway.key"), &key, false).unwrap();
    let node_sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let node_addr = node_sock.local_addr().unwrap();
    let db = dir.join("data/gateway.db");
    let text = format!(
        "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n\
         [link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\npeers = [\"{node_addr}\"]\n\
         [protocol]\nbeacon_interval_s = 0.2\ne2e_ack_interval_s = 0.2\npush_retry_interval_s = 0.5\npush_deadline_s = 30\n\
         [store]\nbatch_interval_s = 0.05\n[expect]\nsample_rate_hz = 20\n",
        db = db.display().to_string(),
        key = dir.join("gateway.key").display().to_string(),
    );
    let config = GatewayFileConfig::parse(&text, &dir.join("gateway.toml")).unwrap();
    let gw = borelink_gateway::start(&config).await.unwrap();
    let http_addr = gw.http_addr();
    let gw_link = gw.link_addr().unwrap();
    let (stop_node, stop_rx) = watch::channel(false);
    let node = tokio::spawn(run_node(
        Arc::new(node_sock),
        gw_link,
        key.verifying_key(),
        1,
        0..200,
        stop_rx,
    ));

    // All 200 samples arrive and are stored once.
    let nodes = wait_json(http_addr, "/api/v1/nodes", "200 samples stored", |v| {
        v["nodes"]
            .as_array()
            .and_then(|a| a.first())
            .is_some_and(|n| n["samples_stored"] == 200)
    })
    .await;
    let n = &nodes["nodes"][0];
    assert_eq!(n["id"], 1);
    assert_eq!(n["rate_hz"], 20);
    assert_eq!(n["rate_mismatch"], false);
    assert_eq!(n["duplicates"], 0);

    // Status reports arrive (hops/parent known).
    wait_json(http_addr, "/api/v1/nodes/1", "a status report", |v| {
        v["hops"] == 1 && v["parent"] == 0
    })
    .await;

    // A push is signed, carried down, acknowledged and recorded.
    let body = r#"{"sensor":0,"triad":"accel","m":[[1.002,0,0],[0,0.998,0],[0,0,1.001]],"b":[0.01,-0.02,0.03]}"#;
    let (code, answer) = http(http_addr, "POST", "/api/v1/nodes/1/params", Some(body)).await;
    assert_eq!(code, 202, "{answer}");
    let answer: Value = serde_json::from_str(&answer).unwrap();
    let push_id = answer["push_id"].as_i64().unwrap();
    assert_eq!(answer["version"], 1);
    let push = wait_json(
        http_addr,
        &format!("/api/v1/pushes/{push_id}"),
        "push applied",
        |p| p["state"] != "pending",
    )
    .await;
    assert_eq!(push["state"], "applied", "{push}");
    assert!(push["finished_ms"].as_i64().is_some());
    let node_view = wait_json(
        http_addr,
        "/api/v1/nodes/1",
        "active accel version 1",
        |v| {
            v["params"]
                .as_array()
                .is_some_and(|l| l.iter().any(|p| p["triad"] == "accel" && p["version"] == 1))
        },
    )
    .await;
    assert!(node_view["last_seen_s"].as_f64().unwrap() < 10.0);

    // A set the node refuses: the push ends rejected with the node's reason.
    let bad = body.replace("[0.01,", "[5.0,");
    let (code, answer) = http(http_addr, "POST", "/api/v1/nodes/1/params", Some(&bad)).await;
    assert_eq!(code, 202, "{answer}");
    let answer: Value = serde_json::from_str(&answer).unwrap();
    assert_eq!(answer["version"], 2);
    let rejected_id = answer["push_id"].as_i64().unwrap();
    let push = wait_json(
        http_addr,
        &format!("/api/v1/pushes/{rejected_id}"),
        "push rejected",
        |p| p["state"] != "pending",
    )
    .await;
    assert_eq!(push["state"], "rejected", "{push}");
    assert_eq!(push["reason"], "ill_conditioned");
    let (_, node_now) = http(http_addr, "GET", "/api/v1/nodes/1", None).await;
    let node_now: Value = serde_json::from_str(&node_now).unwrap();
    assert!(
        node_now["params"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["triad"] == "accel" && p["version"] == 1),
        "a rejected set does not become active: {node_now}"
    );

    let (code, metrics) = http(http_addr, "GET", "/metrics", None).await;
    assert_eq!(code, 200);
    assert!(
        metrics
            .lines()
            .any(|l| l == "borelink_samples_stored_total 200"),
        "{metrics}"
    );
    assert!(
        metrics
            .lines()
            .any(|l| l == "borelink_pushes{state=\"applied\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics
            .lines()
            .any(|l| l == "borelink_pushes{state=\"rejected\"} 1"),
        "{metrics}"
    );

    let _ = stop_node.send(true);
    let acks = node.await.unwrap();
    assert!(acks >= 2);
    let summary = gw.shutdown().await.unwrap();
    assert_eq!(summary.samples_stored, 200);
    assert!(summary.frames_received > 0 && summary.frames_transmitted > 0);

    // Everything is in the database after shutdown.
    let r = StoreReader::open(&db).unwrap();
    assert_eq!(r.sample_count(Some(1)).unwrap(), 200);
    assert_eq!(r.push(push_id).unwrap().unwrap().state, "applied");
    let mut csv = Vec::new();
    assert_eq!(r.export_csv(&Default::default(), &mut csv).unwrap(), 200);
}
