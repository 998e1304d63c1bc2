//! Frame authentication on a running gateway (`[auth] master_key`): a rogue UDP sender at
//! the listed peer's address sends plain (unauthenticated) frames, a batch under node 1's
//! id with `boot_epoch = u32::MAX` among them, then frames sealed under another string's
//! keys. `/metrics` counts them `missing_tag` and `bad_link_tag`; no sample is stored and
//! no node appears.

mod common;

use std::net::SocketAddr;
use std::time::Duration;

use borelink_net::{GatewayAuth, Instant, NodeAuth};
use borelink_proto::{
    encode_frame, Frame, Message, QuantSample, SampleBatch, SampleKind, Samples, PROTOCOL_VERSION,
};
use common::{gateway_config, http, temp_dir};
use tokio::net::UdpSocket;

fn dropped(metrics: &str, reason: &str) -> Option<u64> {
    let prefix = format!("borelink_frames_dropped_total{{reason=\"{reason}\"}} ");
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(prefix.as_str()))
        .map(|v| v.trim().parse().expect("a counter value"))
}

async fn metrics(addr: SocketAddr) -> String {
    let (code, body) = http(addr, "GET", "/metrics", None).await;
    assert_eq!(code, 200, "{body}");
    body
}

async fn wait_dropped(addr: SocketAddr, reason: &str, at_least: u64) -> String {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let m = metrics(addr).await;
        if dropped(&m, reason).is_some_and(|v| v >= at_least) {
            return m;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{reason} did not reach {at_least}:\n{m}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn forged_batch() -> Vec<u8> {
    encode_frame(&Frame {
        version: PROTOCOL_VERSION,
        sender: 1,
        receiver: Some(0),
        link_seq: 7,
        message: Message::Samples(borelink_proto::CompactBatch::standalone(&SampleBatch {
            origin: 1,
            sensor: 0,
            boot_epoch: u32::MAX,
            first_seq: 0,
            timestamp_ms: 0,
            rate_hz: 10,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(vec![QuantSample::default(); 20]),
        })),
    })
    .unwrap()
}

/// Frames of a node 1 keyed for another string (joined to that string's gateway machine).
fn foreign_frames() -> Vec<Vec<u8>> {
    let other = borelink_auth::MasterKey::from_bytes([0x77; 32]);
    let t = Instant::ZERO;
    let mut gw = borelink_net::Gateway::new(
        borelink_net::GatewayConfig {
            auth: Some(GatewayAuth {
                master: other.clone(),
                also_accept: None,
            }),
            ..borelink_net::GatewayConfig::default()
        },
        t,
    );
    let mut node = borelink_net::Node::new(
        borelink_net::NodeConfig {
            auth: Some(NodeAuth {
                keys: other.node_keys(1),
                also_accept: None,
            }),
            ..borelink_net::NodeConfig::new(1)
        },
        u32::MAX,
        t,
    );
    node.handle_frame(t, &gw.poll_transmit(t).unwrap().bytes);
    assert_eq!(node.parent(), Some(0));
    if let Message::Samples(b) = decode(&forged_batch()) {
        node.submit_samples(t, b.resolve(None).unwrap());
    }
    let mut out = Vec::new();
    for i in 1..=60u64 {
        let now = Instant(i * 100_000);
        node.handle_timeout(now);
        while let Some(tx) = node.poll_transmit(now) {
            out.push(tx.bytes);
        }
    }
    out
}

fn decode(bytes: &[u8]) -> Message {
    borelink_proto::decode_datagram(bytes).unwrap().message
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rogue_udp_sender_is_dropped_and_counted_by_reason() {
    let dir = temp_dir("auth-drops");
    let master = borelink_keys::generate_auth_master();
    let master_path = dir.join("auth-master.key");
    borelink_keys::write_auth_master(&master_path, &master, false).unwrap();
    let rogue = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let auth = format!(
        "[auth]\nmaster_key = {:?}\n",
        master_path.display().to_string()
    );
    let (config, _key) = gateway_config(&dir, rogue.local_addr().unwrap(), &auth);
    let gw = borelink_gateway::start(&config).await.unwrap();
    let (http_addr, link) = (gw.http_addr(), gw.link_addr().unwrap());
    let m = metrics(http_addr).await;
    for r in [
        "missing_tag",
        "bad_link_tag",
        "replay",
        "unknown_sender",
        "bad_e2e_tag",
    ] {
        assert_eq!(dropped(&m, r), Some(0), "{r} at start:\n{m}");
    }
    // Plain frames: a batch with boot_epoch u32::MAX under node 1's id, three times.
    for _ in 0..3 {
        rogue.send_to(&forged_batch(), link).await.unwrap();
    }
    wait_dropped(http_addr, "missing_tag", 3).await;
    // Frames sealed under another string's keys.
    let foreign = foreign_frames();
    assert!(!foreign.is_empty());
    for f in &foreign {
        rogue.send_to(f, link).await.unwrap();
    }
    let m = wait_dropped(http_addr, "bad_link_tag", 1).await;
    let refused = ["bad_link_tag", "unknown_sender"]
        .iter()
        .map(|r| dropped(&m, r).unwrap())
        .sum::<u64>();
    assert!(refused <= foreign.len() as u64, "{m}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let m = metrics(http_addr).await;
    assert!(
        m.lines().any(|l| l == "borelink_samples_stored_total 0"),
        "nothing stored:\n{m}"
    );
    let (code, nodes) = http(http_addr, "GET", "/api/v1/nodes", None).await;
    assert_eq!(code, 200, "{nodes}");
    let v: serde_json::Value = serde_json::from_str(&nodes).unwrap();
    let listed = v["nodes"].as_array().expect("a node list");
    assert!(
        listed.iter().all(|n| n["id"] != 1),
        "no node appeared: {nodes}"
    );
    gw.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
