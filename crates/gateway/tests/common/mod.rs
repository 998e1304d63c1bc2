//! Helpers shared by the gateway's integration tests: a temporary directory, a minimal HTTP
//! client, an in-test `borelink_net::Node` driven over its own loopback UDP socket (it
//! verifies parameter sets with the gateway's key and acknowledges them), a bounded JSON
//! poll, and a gateway config writer.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use borelink_gateway::GatewayFileConfig;
use borelink_net::{Instant, Node, NodeConfig, NodeEvent};
use borelink_proto::{
    ParamAck, ParamOutcome, QuantSample, SampleBatch, SampleKind, Samples, SensorStatus,
};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::watch;

pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-gw-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Minimal HTTP/1.1 client (one request per connection): (status, body).
pub async fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&str>) -> (u16, String) {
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

pub fn batch(first_seq: u32, n: usize, accel_version: u64) -> SampleBatch {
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
        retained_span: None,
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

/// Drives a node machine (boot epoch `boot_epoch`, submitting samples `seqs` of sensor 0 in
/// batches of 20, 10 per second) on `sock` until `stop` says so; returns
/// the number of acks it sent. Parameter sets are verified with
/// the gateway's public key and acknowledged as applied.
pub async fn run_node(
    sock: Arc<UdpSocket>,
    gateway: SocketAddr,
    key: borelink_keys::VerifyingKey,
    boot_epoch: u32,
    seqs: std::ops::Range<u32>,
    mut stop: watch::Receiver<bool>,
) -> u32 {
    let origin = tokio::time::Instant::now();
    let now = || Instant::from_micros(origin.elapsed().as_micros() as u64);
    let mut cfg = NodeConfig::new(1);
    cfg.beacon_interval = Duration::from_millis(200);
    cfg.status_interval = Duration::from_millis(300);
    cfg.parent_timeout = Duration::from_secs(5);
    let mut node = Node::new(cfg, boot_epoch, now());
    let mut buf = vec![0u8; 4096];
    let mut next_seq = seqs.start;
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
                        // The gateway's link packs frames ready together into one datagram.
                        for f in borelink_link::split_datagram(&buf[..n]) {
                            node.handle_frame(now(), f);
                        }
                    }
                }
            }
            _ = tokio::time::sleep_until(until) => {
                if tokio::time::Instant::now() >= submit_at && next_seq < seqs.end {
                    node.submit_samples(now(), batch(next_seq, 20, applied));
                    next_seq += 20;
                    submit_at += Duration::from_millis(100);
                } else if next_seq >= seqs.end {
                    // Done submitting: only the protocol timer wakes us from now on.
                    submit_at = origin + Duration::from_secs(3600);
                }
                node.handle_timeout(now());
            }
        }
    }
}

pub async fn wait_json(
    addr: SocketAddr,
    path: &str,
    what: &str,
    ok: impl Fn(&Value) -> bool,
) -> Value {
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

/// Writes a signing key and a gateway config into `dir` (UDP link on a free loopback port,
/// `node` as its peer, fast protocol timers plus `protocol` lines) and parses it.
pub fn gateway_config(
    dir: &Path,
    node: SocketAddr,
    protocol: &str,
) -> (GatewayFileConfig, borelink_keys::SigningKey) {
    let key_path = dir.join("gateway.key");
    let key = if key_path.exists() {
        borelink_keys::read_signing_key(&key_path).unwrap()
    } else {
        let key = borelink_keys::generate();
        borelink_keys::write_signing_key(&key_path, &key, false).unwrap();
        key
    };
    let text = format!(
        "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n\
         [link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\npeers = [\"{node}\"]\n\
         [protocol]\nbeacon_interval_s = 0.2\ne2e_ack_interval_s = 0.2\npush_retry_interval_s = 0.5\n{protocol}\n\
         [store]\nbatch_interval_s = 0.05\n",
        db = dir.join("data/gateway.db").display().to_string(),
        key = key_path.display().to_string(),
    );
    let config = GatewayFileConfig::parse(&text, &dir.join("gateway.toml")).unwrap();
    (config, key)
}
