//! Gateway restarts with parameter pushes still pending (real runtime, loopback UDP, in-test
//! node): a push the node had not acknowledged yet is resumed under the same push id and
//! completes once the node is back; a push whose deadline passed while the gateway was down
//! fails with that reason; a resumed push gets only what is left of its deadline. Loss figures
//! agree with the database after a restart even though the restarted protocol machine
//! declares everything below the node's oldest retained sample gone.

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use borelink_gateway::pushes::DEADLINE_PASSED_WHILE_DOWN;
use borelink_gateway::RunningGateway;
use borelink_net::LostSamples;
use common::{gateway_config, http, run_node, temp_dir, wait_json};
use serde_json::Value;
use tokio::net::UdpSocket;
use tokio::sync::watch;

const BODY: &str = r#"{"sensor":0,"triad":"accel","m":[[1.002,0,0],[0,0.998,0],[0,0,1.001]],"b":[0.01,-0.02,0.03]}"#;

/// A node on `sock` until the returned sender says stop.
fn spawn_node(
    sock: &Arc<UdpSocket>,
    gw: &RunningGateway,
    key: &borelink_keys::SigningKey,
    epoch: u32,
    seqs: std::ops::Range<u32>,
) -> (watch::Sender<bool>, tokio::task::JoinHandle<u32>) {
    let (stop, rx) = watch::channel(false);
    let task = tokio::spawn(run_node(
        sock.clone(),
        gw.link_addr().unwrap(),
        key.verifying_key(),
        epoch,
        seqs,
        rx,
    ));
    (stop, task)
}

async fn wait_heard(addr: SocketAddr) {
    wait_json(addr, "/api/v1/nodes/1", "node 1 heard with a route", |v| {
        v["hops"] == 1 && v["samples_stored"].as_u64().is_some_and(|n| n > 0)
    })
    .await;
}

async fn post_push(addr: SocketAddr) -> i64 {
    let (code, answer) = http(addr, "POST", "/api/v1/nodes/1/params", Some(BODY)).await;
    assert_eq!(code, 202, "{answer}");
    let v: Value = serde_json::from_str(&answer).unwrap();
    v["push_id"].as_i64().unwrap()
}

async fn get_push(addr: SocketAddr, id: i64) -> Value {
    let (code, body) = http(addr, "GET", &format!("/api/v1/pushes/{id}"), None).await;
    assert_eq!(code, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pending_push_is_resumed_under_its_id_and_applied() {
    let dir = temp_dir("restart-resume");
    let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let (config, key) = gateway_config(&dir, sock.local_addr().unwrap(), "push_deadline_s = 60");
    let gw = borelink_gateway::start(&config).await.unwrap();
    let (stop, node) = spawn_node(&sock, &gw, &key, 1, 0..200);
    wait_heard(gw.http_addr()).await;
    // The node goes quiet: the push is sent but never acknowledged in this run.
    let _ = stop.send(true);
    node.await.unwrap();
    let id = post_push(gw.http_addr()).await;
    let before = wait_json(
        gw.http_addr(),
        &format!("/api/v1/pushes/{id}"),
        "a transmission of the push",
        |p| p["attempts"].as_u64().is_some_and(|a| a >= 1),
    )
    .await;
    assert_eq!(before["state"], "pending");
    gw.shutdown().await.unwrap();

    let gw = borelink_gateway::start(&config).await.unwrap();
    let addr = gw.http_addr();
    let p = get_push(addr, id).await;
    assert_eq!(p["state"], "pending", "resumed, not failed: {p}");
    // The node is back (a new boot epoch): the resumed push reaches it and is applied.
    let (stop, node) = spawn_node(&sock, &gw, &key, 2, 0..200);
    let done = wait_json(addr, &format!("/api/v1/pushes/{id}"), "push applied", |p| {
        p["state"] != "pending"
    })
    .await;
    assert_eq!(done["state"], "applied", "{done}");
    assert_eq!(done["version"], 1);
    assert_eq!(done["created_ms"], before["created_ms"], "the same push");
    assert!(
        done["attempts"].as_u64().unwrap() > before["attempts"].as_u64().unwrap(),
        "attempts continue from the stored count: {done}"
    );
    wait_json(addr, "/api/v1/nodes/1", "active accel version 1", |v| {
        v["params"]
            .as_array()
            .is_some_and(|l| l.iter().any(|p| p["triad"] == "accel" && p["version"] == 1))
    })
    .await;
    let _ = stop.send(true);
    assert!(node.await.unwrap() >= 1);
    gw.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deadlines_count_from_creation_across_a_restart() {
    let dir = temp_dir("restart-deadline");
    let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let (config, key) = gateway_config(&dir, sock.local_addr().unwrap(), "push_deadline_s = 4");
    let gw = borelink_gateway::start(&config).await.unwrap();
    let (stop, node) = spawn_node(&sock, &gw, &key, 1, 0..200);
    wait_heard(gw.http_addr()).await;
    let _ = stop.send(true);
    node.await.unwrap();
    // A is created 2.5 s before B; the gateway is down when A's deadline passes.
    let a = post_push(gw.http_addr()).await;
    let a_created = get_push(gw.http_addr(), a).await["created_ms"]
        .as_i64()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let b = post_push(gw.http_addr()).await;
    let b_created = get_push(gw.http_addr(), b).await["created_ms"]
        .as_i64()
        .unwrap();
    gw.shutdown().await.unwrap();
    let wait_ms = (a_created + 4300 - borelink_gateway::store::unix_ms()).max(0) as u64;
    tokio::time::sleep(Duration::from_millis(wait_ms)).await;

    let gw = borelink_gateway::start(&config).await.unwrap();
    let addr = gw.http_addr();
    let pa = get_push(addr, a).await;
    assert_eq!(pa["state"], "failed", "{pa}");
    assert_eq!(pa["reason"], DEADLINE_PASSED_WHILE_DOWN);
    // B was resumed with what was left of its deadline (about 2 s), not a fresh 4 s.
    let pb = get_push(addr, b).await;
    assert_eq!(pb["state"], "pending", "{pb}");
    let pb = wait_json(addr, &format!("/api/v1/pushes/{b}"), "B failed", |p| {
        p["state"] != "pending"
    })
    .await;
    assert_eq!(pb["state"], "failed", "{pb}");
    assert_eq!(pb["reason"], "deadline passed without an acknowledgement");
    let took = pb["finished_ms"].as_i64().unwrap() - b_created;
    assert!(
        (3950..5500).contains(&took),
        "B failed {took} ms after its creation (deadline 4000 ms; a fresh deadline from the restart would be > 5500)"
    );
    let (_, metrics) = http(addr, "GET", "/metrics", None).await;
    assert!(
        metrics
            .lines()
            .any(|l| l == "borelink_pushes{state=\"failed\"} 2"),
        "{metrics}"
    );
    gw.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loss_figures_after_a_restart_count_each_lost_sample_once() {
    use borelink_gateway::store::{Store, StoreMsg, WriterConfig};
    let dir = temp_dir("restart-losses");
    let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let (config, key) = gateway_config(&dir, sock.local_addr().unwrap(), "");
    // An earlier run stored 0..40 and 60..100 of node 1 and recorded 40..60 lost.
    {
        let store = Store::open(&config.db, WriterConfig::default()).unwrap();
        let h = store.handle();
        for (first, n) in [(0, 40), (60, 40)] {
            let batch = common::batch(first, n, 0);
            h.send(StoreMsg::Samples {
                batch,
                received_ms: 1,
            })
            .await
            .unwrap();
        }
        h.send(StoreMsg::Loss {
            lost: LostSamples {
                origin: 1,
                sensor: 0,
                boot_epoch: 1,
                first_seq: 40,
                count: 20,
                reason: borelink_net::LossReason::RingOverflow,
            },
            at_ms: 1,
        })
        .await
        .unwrap();
        drop(h);
        tokio::task::spawn_blocking(move || store.close())
            .await
            .unwrap()
            .unwrap();
    }
    // The restarted gateway hears the node from seq 100 on (everything older was
    // acknowledged by the earlier run and left its ring): its stream starts at 0, so it
    // declares 0..100 gone before it can deliver 100.. (all 100 new samples stored implies
    // that declaration happened).
    let gw = borelink_gateway::start(&config).await.unwrap();
    let addr = gw.http_addr();
    let (stop, node) = spawn_node(&sock, &gw, &key, 1, 100..200);
    let n = wait_json(addr, "/api/v1/nodes/1", "samples 100..200 stored", |v| {
        v["samples_stored"] == 180
    })
    .await;
    let _ = stop.send(true);
    node.await.unwrap();
    assert_eq!(
        (n["gaps"].as_u64(), n["samples_lost"].as_u64()),
        (Some(1), Some(20)),
        "{n}"
    );
    let (_, metrics) = http(addr, "GET", "/metrics", None).await;
    for line in [
        "borelink_samples_lost_total{reason=\"ring_overflow\"} 20",
        "borelink_node_samples_lost_total{node=\"1\"} 20",
    ] {
        assert!(metrics.lines().any(|l| l == line), "{line}\n{metrics}");
    }
    gw.shutdown().await.unwrap();
    // The database holds the one original loss record, nothing declared again.
    let conn = rusqlite::Connection::open(&config.db).unwrap();
    let (rows, lost): (i64, i64) = conn
        .query_row("SELECT COUNT(*), SUM(count) FROM losses", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!((rows, lost), (1, 20));
}
