//! End to end over loopback UDP: a real gateway (`borelink_gateway::start`, SQLite, HTTP API)
//! and a real node runtime configured to send raw output. `POST /api/v1/nodes/4/output
//! corrected` is signed, carried down and applied: the batches the gateway stores become
//! `corrected`; back to `raw` the same way. Seqs increase, and the calibration service's
//! handle (`RunningGateway::commands`) drives the same path.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use borelink_gateway::store::{ExportFilter, StoreReader};
use borelink_gateway::{CommandStatus, GatewayFileConfig};
use borelink_node::{NodeConfig, NodeRuntime};
use borelink_proto::SampleKind;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::oneshot;

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-node-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One HTTP/1.1 request on its own connection: (status, JSON body).
async fn http(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, Value) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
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
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    (status, serde_json::from_str(rest).unwrap_or(Value::Null))
}

/// Polls `f` every 50 ms for at most 20 s.
async fn eventually<T, F: std::future::Future<Output = Option<T>>>(
    what: &str,
    mut f: impl FnMut() -> F,
) -> T {
    let end = tokio::time::Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < end,
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The kind of the newest sample of node 4 the gateway stored, and how many it stored.
fn newest_kind(db: &Path) -> Option<(String, usize)> {
    let reader = StoreReader::open(db).ok()?;
    let mut csv = Vec::new();
    reader
        .export_csv(&ExportFilter { node: Some(4) }, &mut csv)
        .ok()?;
    let text = String::from_utf8(csv).ok()?;
    let rows: Vec<&str> = text.lines().skip(1).collect();
    let kind = rows.last()?.split(',').nth(6)?.to_string();
    Some((kind, rows.len()))
}

/// Waits until samples of `kind` stored after `after` rows are the newest.
async fn until_stored(db: &Path, kind: &str, after: usize) -> usize {
    eventually(&format!("{kind} samples stored"), async || {
        newest_kind(db)
            .filter(|(k, n)| k == kind && *n > after)
            .map(|(_, n)| n)
    })
    .await
}

/// POSTs the output command and waits until it is applied; its seq.
async fn set_output(http_addr: SocketAddr, kind: &str) -> u64 {
    let body = format!(r#"{{"sensor": 0, "kind": "{kind}"}}"#);
    let (code, answer) = http(http_addr, "POST", "/api/v1/nodes/4/output", &body).await;
    assert_eq!(code, 202, "{answer}");
    assert_eq!(answer["node"], 4);
    assert_eq!(answer["kind"], kind);
    assert_eq!(answer["state"], "pending");
    let id = answer["command_id"].as_u64().unwrap();
    let path = format!("/api/v1/commands/{id}");
    let done = eventually("the command applied", || async {
        let (code, v) = http(http_addr, "GET", &path, "").await;
        assert_eq!(code, 200, "{v}");
        (v["state"] != "pending").then_some(v)
    })
    .await;
    assert_eq!(done["state"], "applied", "{done}");
    done["seq"].as_u64().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn post_output_switches_the_stored_batches_between_raw_and_corrected() {
    let dir = tempdir("output");
    let key = borelink_keys::generate();
    let key_path = dir.join("gateway.key");
    borelink_keys::write_signing_key(&key_path, &key, false).unwrap();
    borelink_keys::write_verifying_key(&dir.join("gateway.pub"), &key.verifying_key(), false)
        .unwrap();
    let node_addr = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let db = dir.join("data/gateway.db");
    let text = format!(
        "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n\
         [link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\npeers = [\"{node_addr}\"]\n\
         [protocol]\nbeacon_interval_s = 0.2\ne2e_ack_interval_s = 0.2\npush_retry_interval_s = 0.5\npush_deadline_s = 30\n\
         [store]\nbatch_interval_s = 0.05\n",
        db = db.display().to_string(),
        key = key_path.display().to_string(),
    );
    let config = GatewayFileConfig::parse(&text, &dir.join("gateway.toml")).unwrap();
    let gw = borelink_gateway::start(&config).await.unwrap();
    let http_addr = gw.http_addr();
    let gw_link = gw.link_addr().unwrap();

    let node_text = format!(
        r#"
id = 4
data_dir = "{data}"
gateway_public_key = "{pubkey}"
samples_per_frame = 5
status_interval_s = 0.5

[link]
kind = "udp"
bind = "{node_addr}"
peers = ["{gw_link}"]

[protocol]
beacon_interval_s = 0.5
parent_timeout_s = 5

[[sensor]]
kind = "simulated"
send = "raw"
rate_hz = 50
seed = 3
temperature = {{ kind = "constant", celsius = 30.0 }}
"#,
        data = dir.join("node").display(),
        pubkey = dir.join("gateway.pub").display(),
    );
    let node = NodeRuntime::start(NodeConfig::parse(&node_text).unwrap())
        .await
        .unwrap();
    let handle = node.handle();
    let (stop, rx) = oneshot::channel::<()>();
    let task = tokio::spawn(node.run(async move {
        let _ = rx.await;
    }));

    // Raw samples arrive and the node's status (its sensors) is known.
    let n = until_stored(&db, "raw", 0).await;
    eventually("a status with sensor 0", || async {
        let (_, v) = http(http_addr, "GET", "/api/v1/nodes/4", "").await;
        (v["hops"] == 1).then_some(())
    })
    .await;

    // Bad requests are refused before anything is signed.
    let (code, _) = http(
        http_addr,
        "POST",
        "/api/v1/nodes/4/output",
        r#"{"sensor":0,"kind":"Raw"}"#,
    )
    .await;
    assert_eq!(code, 400);
    let (code, _) = http(
        http_addr,
        "POST",
        "/api/v1/nodes/9/output",
        r#"{"sensor":0,"kind":"raw"}"#,
    )
    .await;
    assert_eq!(code, 404);
    let (code, _) = http(http_addr, "GET", "/api/v1/commands/999", "").await;
    assert_eq!(code, 404);

    // Corrected: the stored batches become corrected.
    let seq1 = set_output(http_addr, "corrected").await;
    assert_eq!(handle.snapshot().outputs, vec![SampleKind::Corrected]);
    let n = until_stored(&db, "corrected", n).await;

    // Back to raw, with a higher seq.
    let seq2 = set_output(http_addr, "raw").await;
    assert!(seq2 > seq1, "{seq2} > {seq1}");
    let n = until_stored(&db, "raw", n).await;

    // The calibration service's handle: the same path, its ticket ends applied.
    let mut ticket = gw
        .commands()
        .set_output(4, 0, SampleKind::Corrected)
        .await
        .unwrap();
    assert!(ticket.seq > seq2);
    assert_eq!(
        tokio::time::timeout(Duration::from_secs(20), ticket.outcome())
            .await
            .unwrap(),
        CommandStatus::Applied
    );
    until_stored(&db, "corrected", n).await;

    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    gw.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
