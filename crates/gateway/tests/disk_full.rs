//! A full disk loses nothing (issue 11): the gateway's database on a 16 MB tmpfs made for the
//! test, a real gateway runtime and an in-test node on loopback UDP. A filler file fills the
//! filesystem until the store's writes fail; `/metrics` and the status show it, and the node
//! is never acknowledged beyond what is stored (its acknowledged count never exceeds the
//! samples in the database). The filler is deleted: the store resumes by itself and every
//! sample of the node's stream arrives, exactly once, with no gap and no loss recorded.
//!
//! Needs root (mount). Without it: under `CI` the test fails, otherwise it says why and
//! returns.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use borelink_net::{Instant, Node, NodeConfig};
use common::{batch, gateway_config, http, temp_dir};
use serde_json::Value;
use tokio::net::UdpSocket;
use tokio::sync::watch;

/// Unmounts the tmpfs when dropped (also when the test panics).
struct Mount(PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Mounts a tmpfs of `size` at `dir`, or says why not.
fn mount_tmpfs(dir: &Path, size: &str) -> Result<Mount, String> {
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let out = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .output()
        .map_err(|e| format!("running mount: {e}"))?;
    if out.status.success() {
        Ok(Mount(dir.to_path_buf()))
    } else {
        Err(format!(
            "mount -t tmpfs failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Writes `path` until the filesystem is full; returns the bytes written.
fn fill(path: &Path) -> u64 {
    let mut f = std::fs::File::create(path).unwrap();
    let chunk = vec![0xa5u8; 16 * 1024];
    let mut n = 0u64;
    loop {
        match f.write(&chunk) {
            Ok(0) | Err(_) => break,
            Ok(k) => n += k as u64,
        }
    }
    // The last partial pages too.
    while f.write(&[0u8; 512]).is_ok_and(|k| k > 0) {
        n += 512;
    }
    let _ = f.sync_all();
    n
}

/// What the node has submitted and how much of it is still unacknowledged.
#[derive(Clone, Copy, Debug, Default)]
struct Progress {
    submitted: u64,
    unacked: u64,
}

impl Progress {
    fn acked(self) -> u64 {
        self.submitted - self.unacked.min(self.submitted)
    }
}

/// A node submitting samples `0..total` of sensor 0 (40 every 100 ms), publishing its
/// progress, until `stop`.
async fn run_node(
    sock: Arc<UdpSocket>,
    gateway: std::net::SocketAddr,
    total: u32,
    progress: Arc<Mutex<Progress>>,
    mut stop: watch::Receiver<bool>,
) {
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
    loop {
        while let Some(t) = node.poll_transmit(now()) {
            let _ = sock.send_to(&t.bytes, gateway).await;
        }
        while node.poll_event().is_some() {}
        *progress.lock().unwrap() = Progress {
            submitted: u64::from(next_seq),
            unacked: node.unacked_samples(),
        };
        let timer = node
            .poll_timeout()
            .map(|t| origin + Duration::from_micros(t.as_micros()));
        let until = timer.map_or(submit_at, |t| t.min(submit_at));
        tokio::select! {
            _ = stop.wait_for(|s| *s) => return,
            r = sock.recv_from(&mut buf) => {
                if let Ok((n, from)) = r {
                    if from == gateway {
                        for f in borelink_link::split_datagram(&buf[..n]) {
                            node.handle_frame(now(), f);
                        }
                    }
                }
            }
            _ = tokio::time::sleep_until(until) => {
                if tokio::time::Instant::now() >= submit_at && next_seq < total {
                    node.submit_samples(now(), batch(next_seq, 40, 0));
                    next_seq += 40;
                    submit_at += Duration::from_millis(100);
                } else if next_seq >= total {
                    submit_at = origin + Duration::from_secs(3600);
                }
                node.handle_timeout(now());
            }
        }
    }
}

async fn get_json(addr: std::net::SocketAddr, path: &str) -> Value {
    let (code, body) = http(addr, "GET", path, None).await;
    assert_eq!(code, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// The value of an unlabelled series in `/metrics`.
async fn metric(addr: std::net::SocketAddr, name: &str) -> f64 {
    let (code, body) = http(addr, "GET", "/metrics", None).await;
    assert_eq!(code, 200);
    body.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {name} in /metrics:\n{body}"))
}

/// Samples of node 1 in the database (committed rows, counted by the store).
async fn stored(addr: std::net::SocketAddr) -> u64 {
    let (code, body) = http(addr, "GET", "/api/v1/nodes/1", None).await;
    if code != 200 {
        return 0;
    }
    let v: Value = serde_json::from_str(&body).unwrap();
    v["samples_stored"].as_u64().unwrap_or(0)
}

/// Polls `f` every 50 ms until it gives a value, for at most `limit`.
async fn poll<T, F: std::future::Future<Output = Option<T>>>(
    what: &str,
    limit: Duration,
    mut f: impl FnMut() -> F,
) -> T {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out after {limit:?} waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_acknowledges_nothing_unstored_and_resumes_by_itself_losing_nothing() {
    let dir = temp_dir("disk-full");
    let data = dir.join("data");
    let _mount = match mount_tmpfs(&data, "16m") {
        Ok(m) => m,
        Err(why) if std::env::var_os("CI").is_some() => {
            panic!("CI is set but the test's tmpfs cannot be mounted: {why}")
        }
        Err(why) => {
            eprintln!("skipping the full-disk test: {why} (it needs root; under CI it fails)");
            return;
        }
    };
    let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let (config, _key) = gateway_config(&dir, sock.local_addr().unwrap(), "");
    let gw = borelink_gateway::start(&config).await.unwrap();
    let addr = gw.http_addr();
    const TOTAL: u32 = 8000;
    let progress = Arc::new(Mutex::new(Progress::default()));
    let (stop, stop_rx) = watch::channel(false);
    let node = tokio::spawn(run_node(
        sock.clone(),
        gw.link_addr().unwrap(),
        TOTAL,
        progress.clone(),
        stop_rx,
    ));
    let acked_within_stored = |p: Progress, stored: u64| {
        assert!(
            p.acked() <= stored,
            "the node was acknowledged {} samples, only {stored} are stored ({p:?})",
            p.acked()
        );
    };
    poll(
        "samples stored and acknowledged",
        Duration::from_secs(20),
        || async {
            let p = *progress.lock().unwrap();
            let s = stored(addr).await;
            acked_within_stored(p, s);
            (s >= 400 && p.acked() >= 400).then_some(())
        },
    )
    .await;
    assert_eq!(metric(addr, "borelink_store_write_failing").await, 0.0);

    // Fill the filesystem: the store's writes fail.
    let filler = data.join("filler");
    let filled = fill(&filler);
    assert!(filled > 0, "the filler wrote something");
    poll(
        "the store to report failing writes",
        Duration::from_secs(30),
        || async {
            // Top up: SQLite may have freed or reused space meanwhile.
            let _ = std::fs::OpenOptions::new()
                .append(true)
                .open(&filler)
                .map(|mut f| while f.write(&[0u8; 4096]).is_ok_and(|k| k > 0) {});
            (metric(addr, "borelink_store_write_failing").await == 1.0).then_some(())
        },
    )
    .await;
    assert!(metric(addr, "borelink_store_write_failures_total").await >= 1.0);
    let v = get_json(addr, "/api/v1/nodes").await;
    assert_eq!(v["store"]["state"], "failing", "{}", v["store"]);
    assert!(
        v["store"]["error"].as_str().is_some_and(|e| !e.is_empty()),
        "{}",
        v["store"]
    );
    // While it fails: nothing is acknowledged beyond what is stored, and the node keeps
    // submitting (its unacknowledged samples grow in its ring).
    let p0 = *progress.lock().unwrap();
    let (p_end, s_end) = poll(
        "the node submits while the store fails",
        Duration::from_secs(20),
        || async {
            let p = *progress.lock().unwrap();
            let s = stored(addr).await;
            acked_within_stored(p, s);
            (p.submitted >= p0.submitted + 800).then_some((p, s))
        },
    )
    .await;
    assert!(
        p_end.unacked >= 800,
        "unacknowledged samples stay in the node's ring: {p_end:?}"
    );
    assert!(s_end < u64::from(TOTAL));

    // Space returns: the store resumes by itself, the resends fill everything in.
    std::fs::remove_file(&filler).unwrap();
    poll(
        "the store to write again",
        Duration::from_secs(30),
        || async { (metric(addr, "borelink_store_write_failing").await == 0.0).then_some(()) },
    )
    .await;
    assert_eq!(
        get_json(addr, "/api/v1/nodes").await["store"]["state"],
        "ok"
    );
    poll(
        "every sample stored and acknowledged",
        Duration::from_secs(90),
        || async {
            let p = *progress.lock().unwrap();
            let s = stored(addr).await;
            acked_within_stored(p, s);
            (p.submitted == u64::from(TOTAL) && p.unacked == 0 && s >= u64::from(TOTAL))
                .then_some(())
        },
    )
    .await;
    let _ = stop.send(true);
    node.await.unwrap();
    let n = get_json(addr, "/api/v1/nodes/1").await;
    assert_eq!(n["samples_stored"], TOTAL, "exactly once: {n}");
    assert_eq!(
        (n["gaps"].as_u64(), n["samples_lost"].as_u64()),
        (Some(0), Some(0)),
        "{n}"
    );
    gw.shutdown().await.unwrap();

    // The database holds each sequence number 0..TOTAL once.
    let db = data.join("gateway.db");
    let export = borelink_gateway::store::StoreReader::open(&db).unwrap();
    let mut out = Vec::new();
    export
        .export_csv(&borelink_gateway::store::ExportFilter::default(), &mut out)
        .unwrap();
    let text = String::from_utf8(out).unwrap();
    let seqs: Vec<u32> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
        .collect();
    assert_eq!(
        seqs,
        (0..TOTAL).collect::<Vec<_>>(),
        "every sample once, no gap"
    );
}
