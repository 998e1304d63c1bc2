//! MQTT publication figures (docs/PERFORMANCE.md, "MQTT publication"): the gateway's
//! publisher (`borelink_gateway::mqtt`, the same code as the daemon's) against a mosquitto
//! broker on loopback.
//!
//! 1. live: samples are written to the store at a fixed pace while the broker is up; the
//!    figure is the samples per second acknowledged by the broker (and the lag at the end).
//! 2. drain: a backlog of stored samples with the broker down (a second edge node, so its
//!    cursor starts at 0 and the whole database is its backlog); the broker starts and the
//!    figure is the samples per second until the cursor reaches the last one.
//!
//! `cargo run --release -p borelink-gateway --example mqtt_bench -- [SAMPLES]`
//! Needs `mosquitto` (Debian package). The broker's port comes from binding port 0 and
//! releasing it (the broker is an external daemon).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use borelink_gateway::mqtt::{self, MqttConfig, MqttCounters};
use borelink_gateway::store::{Store, WriterConfig};

fn mosquitto(port: u16, dir: &Path) -> Child {
    let conf = dir.join("mosquitto.conf");
    // SAFETY: plain syscall without arguments.
    let user = if unsafe { libc_geteuid() } == 0 {
        "user root\n"
    } else {
        ""
    };
    std::fs::write(
        &conf,
        format!("{user}listener {port} 127.0.0.1\nallow_anonymous true\nmax_queued_messages 0\n"),
    )
    .unwrap();
    let bin = ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .unwrap_or("mosquitto");
    let mut c = Command::new(bin)
        .arg("-c")
        .arg(&conf)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("mosquitto (apt-get install -y mosquitto)");
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    for _ in 0..400 {
        if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok() {
            return c;
        }
        std::thread::sleep(Duration::from_millis(25));
    }
    let _ = c.kill();
    let _ = c.wait();
    panic!("mosquitto did not listen on {port}");
}

extern "C" {
    #[link_name = "geteuid"]
    fn libc_geteuid() -> u32;
}

/// Inserts `n` samples (two streams) after the existing ones.
fn insert(db: &Path, from_seq: u64, n: u64) {
    let mut c = rusqlite::Connection::open(db).unwrap();
    c.busy_timeout(Duration::from_secs(5)).unwrap();
    let tx = c.transaction().unwrap();
    {
        let mut st = tx
            .prepare_cached(
                "INSERT INTO samples (origin, sensor, boot_epoch, seq, node_time_ms, gateway_time_ms, kind, \
                 ax, ay, az, gx, gy, gz, temp_c, accel_params_version, gyro_params_version) \
                 VALUES (?1, 0, 1, ?2, ?3, 0, 'raw', 0.01, -0.02, 9.81, 0.001, 0.002, -0.001, 25.5, 0, 0)",
            )
            .unwrap();
        for i in 0..n {
            let seq = from_seq + i / 2;
            let origin = 1 + (i % 2) as i64;
            st.execute(rusqlite::params![origin, seq as i64, (seq * 5) as i64])
                .unwrap();
        }
    }
    tx.commit().unwrap();
}

fn max_id(db: &Path) -> i64 {
    let c = rusqlite::Connection::open(db).unwrap();
    c.query_row("SELECT COALESCE(MAX(id), 0) FROM samples", [], |r| r.get(0))
        .unwrap()
}

fn config(port: u16, edge: &str) -> MqttConfig {
    let text = format!("url = \"mqtt://127.0.0.1:{port}\"\nedge_node_id = \"{edge}\"\n");
    let c: MqttConfig = toml::from_str(&text).unwrap();
    c.validate().unwrap();
    c
}

async fn wait_cursor(counters: &MqttCounters, target: i64, limit: Duration) -> Duration {
    let t0 = Instant::now();
    while (counters.cursor.load(Ordering::Relaxed) as i64) < target {
        assert!(
            t0.elapsed() < limit,
            "publisher did not catch up within {limit:?}"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    t0.elapsed()
}

fn main() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("borelink-mqtt-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The gateway's schema, made by the store itself (outside the async runtime: it blocks).
    Store::open(&dir.join("gateway.db"), WriterConfig::default())
        .unwrap()
        .close()
        .unwrap();
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(bench(dir));
}

async fn bench(dir: PathBuf) {
    let samples: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("SAMPLES: a number"))
        .unwrap_or(200_000);
    let db = dir.join("gateway.db");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();

    // 1. live: the broker up, samples arriving in chunks of 1000 at 20 000 samples/s offered.
    let mut broker = mosquitto(port, &dir);
    let counters = Arc::new(MqttCounters::default());
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let task = mqtt::start(&config(port, "live"), &db, 1, counters.clone(), stop_rx).unwrap();
    let chunk = 1000u64;
    let t0 = Instant::now();
    let mut seq = 0u64;
    while seq * 2 < samples {
        insert(&db, seq, chunk);
        seq += chunk / 2;
        let due = Duration::from_secs_f64((seq * 2) as f64 / 20_000.0);
        if let Some(w) = due.checked_sub(t0.elapsed()) {
            tokio::time::sleep(w).await;
        }
    }
    let target = max_id(&db);
    let lag = wait_cursor(&counters, target, Duration::from_secs(300)).await;
    let live = t0.elapsed();
    println!(
        "live: {} samples offered at 20000/s, all acknowledged after {:.2} s: {:.0} samples/s; lag behind the last write {:.0} ms; {} messages",
        target,
        live.as_secs_f64(),
        target as f64 / live.as_secs_f64(),
        lag.as_secs_f64() * 1000.0,
        counters.messages_acked.load(Ordering::Relaxed)
    );
    let _ = stop.send(true);
    task.await.unwrap().unwrap();

    // 2. drain: broker down, a backlog stored, then the broker comes back.
    let _ = broker.kill();
    let _ = broker.wait();
    let before = max_id(&db);
    let counters = Arc::new(MqttCounters::default());
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let task = mqtt::start(&config(port, "drain"), &db, 2, counters.clone(), stop_rx).unwrap();
    insert(&db, seq, samples);
    let target = max_id(&db);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t0 = Instant::now();
    let mut broker = mosquitto(port, &dir);
    let took = wait_cursor(&counters, target, Duration::from_secs(300)).await;
    println!(
        "drain: backlog of {} samples (a new edge node: the whole database, {} of them stored while the broker was down), drained in {:.2} s after the broker listened: {:.0} samples/s ({} messages; {:.2} s with the broker's start)",
        target,
        target - before,
        took.as_secs_f64(),
        target as f64 / took.as_secs_f64(),
        counters.messages_acked.load(Ordering::Relaxed),
        t0.elapsed().as_secs_f64()
    );
    let _ = stop.send(true);
    task.await.unwrap().unwrap();
    let _ = broker.kill();
    let _ = broker.wait();
    let _ = std::fs::remove_dir_all(&dir);
}
