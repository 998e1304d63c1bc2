//! The local control socket of a running node: rig pose / rotation / temperature changes
//! show up in the readings, bad commands get `err` replies, status is JSON.

use std::time::Duration;

use borelink_node::{NodeConfig, NodeRuntime};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

struct Client {
    rd: BufReader<tokio::net::tcp::OwnedReadHalf>,
    wr: tokio::net::tcp::OwnedWriteHalf,
}

impl Client {
    async fn cmd(&mut self, line: &str) -> String {
        self.wr.write_all(line.as_bytes()).await.unwrap();
        self.wr.write_all(b"\n").await.unwrap();
        let mut reply = String::new();
        tokio::time::timeout(Duration::from_secs(5), self.rd.read_line(&mut reply))
            .await
            .expect("no reply")
            .unwrap();
        reply.trim_end().to_string()
    }

    async fn json(&mut self, line: &str) -> serde_json::Value {
        let r = self.cmd(line).await;
        let body = r
            .strip_prefix("ok ")
            .unwrap_or_else(|| panic!("{line}: {r}"));
        serde_json::from_str(body).unwrap()
    }

    /// Reads sensor 0 until `pred` holds on the raw accel/gyro/temp (bounded).
    async fn read_until(&mut self, pred: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
        for _ in 0..100 {
            let r = self.cmd("read 0").await;
            if let Some(body) = r.strip_prefix("ok ") {
                let v: serde_json::Value = serde_json::from_str(body).unwrap();
                if pred(&v) {
                    return v;
                }
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        panic!("condition not reached");
    }
}

fn f(v: &serde_json::Value, path: &[&str], i: usize) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x[i].as_f64().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rig_control_and_readout() {
    let dir = std::env::temp_dir().join(format!("borelink-node-ctl-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = borelink_keys::SigningKey::from_bytes(&[8; 32]);
    borelink_keys::write_verifying_key(&dir.join("gw.pub"), &key.verifying_key(), true).unwrap();
    let cfg = NodeConfig::parse(&format!(
        r#"
id = 7
data_dir = "{}"
gateway_public_key = "{}"
control = "127.0.0.1:0"
[link]
kind = "udp"
bind = "127.0.0.1:0"
[[sensor]]
kind = "simulated"
rate_hz = 100

[[sensor]]
kind = "vectornav"
port = "/dev/nonexistent-borelink-vn100"
"#,
        dir.join("data").display(),
        dir.join("gw.pub").display()
    ))
    .unwrap();
    let node = NodeRuntime::start(cfg).await.unwrap();
    let addr = node.control_addr().unwrap();
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(node.run(async move {
        let _ = rx.await;
    }));
    let (rd, wr) = TcpStream::connect(addr).await.unwrap().into_split();
    let mut c = Client {
        rd: BufReader::new(rd),
        wr,
    };

    // Level and still: gravity on z.
    let v = c.read_until(|v| f(v, &["raw", "accel"], 2) > 9.0).await;
    assert!(f(&v, &["raw", "accel"], 0).abs() < 1.0, "{v}");
    assert_eq!(v["accel_params_version"], 0);
    // No parameter set: corrected equals raw (to f32 precision).
    assert!((f(&v, &["corrected", "accel"], 2) - f(&v, &["raw", "accel"], 2)).abs() < 1e-4);

    // Pitch 90°: gravity on x.
    assert_eq!(c.cmd("pose 0 90 0").await, "ok");
    c.read_until(|v| f(v, &["raw", "accel"], 0) > 9.0 && f(v, &["raw", "accel"], 2).abs() < 1.0)
        .await;
    // Turntable about z at 30 deg/s, then stop.
    assert_eq!(c.cmd("rotate 0 0 0 1 30").await, "ok");
    c.read_until(|v| f(v, &["raw", "gyro"], 2) > 25.0).await;
    assert_eq!(c.cmd("still 0").await, "ok");
    c.read_until(|v| f(v, &["raw", "gyro"], 2) < 5.0).await;
    // A turn through a known angle (−360° about z at 240 deg/s, 1.5 s) stops by itself.
    assert_eq!(c.cmd("turn 0 0 0 1 -360 240").await, "ok");
    c.read_until(|v| f(v, &["raw", "gyro"], 2) < -100.0).await;
    c.read_until(|v| f(v, &["raw", "gyro"], 2).abs() < 5.0)
        .await;
    // Temperature override and release.
    assert_eq!(c.cmd("temp 0 60").await, "ok");
    c.read_until(|v| (v["raw"]["temp_c"].as_f64().unwrap() - 60.0).abs() < 0.5)
        .await;
    assert_eq!(c.cmd("temp 0 auto").await, "ok");
    c.read_until(|v| (v["raw"]["temp_c"].as_f64().unwrap() - 25.0).abs() < 0.5)
        .await;

    // Errors.
    for bad in [
        "pose 0 abc 0",
        "pose 3 0 0",
        "pose 0 1",
        "rotate 0 0 0 0 10",
        "turn 0 1 0 0 90 0",
        "turn 0 1 0 0 0 90",
        "turn 0 1 0 0 90",
        "read",
        "status now",
        "fly 0",
        "temp 0 nan",
    ] {
        let r = c.cmd(bad).await;
        assert!(r.starts_with("err "), "{bad}: {r}");
    }
    // A VN-100 whose port does not exist: the node keeps running (it retries the port), the
    // sensor has no reading and no rig.
    let r = c.cmd("read 1").await;
    assert!(r.contains("no sample yet"), "{r}");
    let r = c.cmd("pose 1 0 0").await;
    assert!(r.contains("not simulated"), "{r}");
    let long = "x".repeat(1000);
    assert!(c.cmd(&long).await.starts_with("err line longer"));
    assert!(c.cmd("help").await.starts_with("ok "));

    let s = c.json("status").await;
    assert_eq!(s["node"], 7);
    assert_eq!(s["boot_epoch"], 1);
    assert!(s["uptime_s"].as_f64().unwrap() > 0.0);

    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
