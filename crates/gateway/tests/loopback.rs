//! End to end over loopback UDP: the real gateway runtime (store, API, link, protocol
//! machine) against an in-test `borelink_net::Node` driven on its own socket. Samples must be
//! stored exactly once, a parameter push must be acknowledged and visible through the API,
//! and a clean shutdown must leave everything in the database.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use borelink_gateway::store::StoreReader;
use borelink_gateway::GatewayFileConfig;
use borelink_net::{Instant, Node, NodeConfig, NodeEvent};
use borelink_proto::{
    ParamAck, ParamOutcome, QuantSample, SampleBatch, SampleKind, Samples, SensorStatus,
};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::watch;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-gw-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Minimal HTTP/1.1 client (one request per connection): (status, body).
async fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let body = body.unwrap_or("");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out))
        .await
        .unwrap()
        .unwrap();
    let text = String::from_utf8(out).unwrap();
    let (head, rest) = text.split_once("\r\n\r\n").unwrap();
    let status: u16 = head.split(' ').nth(1).unwrap().parse().unwrap();
    // Bodies are small; axum sends them with Content-Length (no chunking) for JSON.
    (status, rest.to_string())
}

fn batch(first_seq: u32, n: usize, accel_version: u64) -> SampleBatch {
    SampleBatch {
        origin: 1,
        sensor: 0,
        boot_epoch: 1,
        first_seq,
        timestamp_ms: u64::from(first_seq) * 50,
        rate_hz: 20,
        kind: SampleKind::Raw,
        accel_params_version: accel_version,
        gyro_params_version: 0,
        samples: Samples(
            (0..n)
                .map(|i| QuantSample {
                    accel: [i as i32, 0, 19_613],
                    gyro: [0, 1, 0],
                    temp: 2_500,
                })
                .collect(),
        ),
    }
}

/// Drives a node machine on `sock` until `stop` says so. Parameter sets are verified with
/// the gateway's public key and acknowledged as applied.
async fn run_node(
    sock: UdpSocket,
    gateway: SocketAddr,
    key: borelink_keys::VerifyingKey,
    mut stop: watch::Receiver<bool>,
) -> u32 {
    let origin = tokio::time::Instant::now();
    let now = || Instant::from_micros(origin.elapsed().as_micros() as u64);
    let mut cfg = NodeConfig::new(1);
    cfg.beacon_interval = Duration::from_millis(200);
    cfg.status_interval = Duration::from_millis(300);
    cfg.parent_timeout = Duration::from_secs(5);
    let mut node = Node::new(cfg, 1, now());
    let mut buf = vec![0u8; 4096];
    let mut next_seq = 0u32;
    let mut submit_at = origin + Duration::from_millis(300);
    let mut applied = 0u64;
    let mut acks = 0u32;
    loop {
        while let Some(t) = node.poll_transmit(now()) {
            let _ = sock.send_to(&t.bytes, gateway).await;
        }
        while let Some(ev) = node.poll_event() {
            if let NodeEvent::ParamsReceived(set) = ev {
                // The test's stand-in for the node's checks: a bias over 1 m/s² is refused.
                let outcome = match borelink_keys::verify(&key, &set) {
                    Err(_) => ParamOutcome::Rejected(borelink_proto::RejectReason::BadSignature),
                    Ok(()) if set.body.b[0] > 1.0 => {
                        ParamOutcome::Rejected(borelink_proto::RejectReason::IllConditioned)
                    }
                    Ok(()) => ParamOutcome::Applied,
                };
                if outcome == ParamOutcome::Applied {
                    applied = set.body.version;
                }
                acks += 1;
                let ack = ParamAck {
                    node: 1,
                    sensor: set.body.sensor,
                    triad: set.body.triad,
                    version: set.body.version,
                    digest: borelink_keys::digest(&set.body),
                    outcome,
                };
                node.param_result(now(), ack);
                // Like the real node agent: status reports carry the active versions.
                let mut st = node.build_status(now());
                match st.sensors.iter_mut().find(|x| x.sensor == 0) {
                    Some(x) => x.accel_params_version = applied,
                    None => st.sensors.push(SensorStatus {
                        sensor: 0,
                        next_seq,
                        oldest_retained_seq: 0,
                        accel_params_version: applied,
                        gyro_params_version: 0,
                        corrected: None,
                    }),
                }
                node.submit_status(now(), st);
            }
        }
        let timer = node
            .poll_timeout()
            .map(|t| origin + Duration::from_micros(t.as_micros()));
        let until = timer.map_or(submit_at, |t| t.min(submit_at));
        tokio::select! {
            _ = stop.wait_for(|s| *s) => return acks,
            r = sock.recv_from(&mut buf) => {
                if let Ok((n, from)) = r {
                    if from == gateway {
                        node.handle_frame(now(), &buf[..n]);
                    }
                }
            }
            _ = tokio::time::sleep_until(until) => {
                if tokio::time::Instant::now() >= submit_at && next_seq < 200 {
                    node.submit_samples(now(), batch(next_seq, 20, applied));
                    next_seq += 20;
                    submit_at += Duration::from_millis(100);
                } else if next_seq >= 200 {
                    // Done submitting: only the protocol timer wakes us from now on.
                    submit_at = origin + Duration::from_secs(3600);
                }
                node.handle_timeout(now());
            }
        }
    }
}

async fn wait_json(addr: SocketAddr, path: &str, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    loop {
        let (code, body) = http(addr, "GET", path, None).await;
        if code == 200 {
            let v: Value = serde_json::from_str(&body).unwrap();
            if ok(&v) {
                return v;
            }
            if tokio::time::Instant::now() > deadline {
                panic!("timed out waiting for {what}; last {path}: {v}");
            }
        } else if tokio::time::Instant::now() > deadline {
            panic!("timed out waiting for {what}; last {path}: HTTP {code} {body}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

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
    let node = tokio::spawn(run_node(node_sock, gw_link, key.verifying_key(), stop_rx));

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
