//! Shared helpers of the multi-process end-to-end tests (`tests/e2e_*.rs`): a world written by
//! `borelink demo --setup-only` (keys, gateway.toml, node-<i>.toml on free loopback ports),
//! a guard that owns the daemons (SIGTERM/SIGKILL, logs in the world's directory, killed on
//! drop so a failing test leaves no orphan), bounded waits, a tiny HTTP GET, `borelink
//! status --json`, and read-only queries on the gateway database.
#![allow(dead_code)]

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub mod mosquitto;
pub mod pty;

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_borelink"))
}

/// Runs `borelink args...` to completion (bounded by `timeout`).
pub fn run_cli(args: &[&str], cwd: &Path, timeout: Duration) -> Output {
    let mut child = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start borelink");
    let deadline = Instant::now() + timeout;
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "borelink {args:?} did not finish within {timeout:?}\nstdout: {}\nstderr: {}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A unique temporary directory, removed on drop unless the test is panicking (then its
/// path is printed so the logs can be read).
pub struct TempDir {
    pub path: PathBuf,
}

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let path =
            std::env::temp_dir().join(format!("borelink-e2e-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&path).unwrap();
        TempDir { path }
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("test failed; files kept in {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// A generated world (no daemon running yet).
pub struct World {
    pub tmp: TempDir,
    pub dir: PathBuf,
    pub nodes: usize,
    pub http: SocketAddr,
}

impl World {
    /// `borelink demo --setup-only` with `n` nodes and the given extra flags (10 Hz sensors
    /// unless `--rate-hz` is among them).
    pub fn setup(tag: &str, n: usize, extra: &[&str]) -> World {
        let tmp = TempDir::new(tag);
        let dir = tmp.path.join("world");
        let ns = n.to_string();
        let dir_s = dir.to_str().unwrap().to_string();
        let mut args = vec!["demo", "--setup-only", "--keep-dir", &dir_s, "--nodes", &ns];
        // The network tests keep the 10 Hz they were written for (the demo's default is the
        // calibration's 200 Hz).
        if !extra.contains(&"--rate-hz") {
            args.extend_from_slice(&["--rate-hz", "10"]);
        }
        args.extend_from_slice(extra);
        let out = run_cli(&args, &tmp.path, Duration::from_secs(30));
        assert!(
            out.status.success(),
            "demo --setup-only failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let gw: toml::Value =
            toml::from_str(&std::fs::read_to_string(dir.join("gateway.toml")).unwrap()).unwrap();
        let http: SocketAddr = gw["http_bind"].as_str().unwrap().parse().unwrap();
        World {
            tmp,
            dir,
            nodes: n,
            http,
        }
    }

    pub fn gateway_url(&self) -> String {
        format!("http://{}", self.http)
    }

    pub fn db(&self) -> PathBuf {
        self.dir.join("gateway.db")
    }

    /// Rewrites a config file through `edit` (parsed as TOML).
    pub fn edit_config(&self, file: &str, edit: impl FnOnce(&mut toml::Table)) {
        let path = self.dir.join(file);
        let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        edit(&mut t);
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
    }

    /// The control socket address in a node's config file (`node-<i>.toml`).
    pub fn control_addr(&self, file: &str) -> SocketAddr {
        let t: toml::Table =
            toml::from_str(&std::fs::read_to_string(self.dir.join(file)).unwrap()).unwrap();
        t["control"].as_str().unwrap().parse().unwrap()
    }
}

/// The daemons of a test, by name (`gateway`, `node-<i>`). Dropping it kills them all.
pub struct Daemons {
    dir: PathBuf,
    procs: BTreeMap<String, Child>,
}

impl Daemons {
    pub fn new(world: &World) -> Daemons {
        Daemons {
            dir: world.dir.clone(),
            procs: BTreeMap::new(),
        }
    }

    /// Starts `borelink gateway --config gateway.toml` (or `node --config node-<i>.toml`),
    /// appending to `<name>.log`.
    pub fn start(&mut self, name: &str) {
        assert!(!self.procs.contains_key(name), "{name} already running");
        let (sub, cfg) = if name == "gateway" {
            ("gateway", "gateway.toml".to_string())
        } else {
            ("node", format!("{name}.toml"))
        };
        let log = File::options()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("{name}.log")))
            .unwrap();
        let child = Command::new(bin())
            .args([sub, "--config", &cfg])
            .current_dir(&self.dir)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        self.procs.insert(name.to_string(), child);
    }

    pub fn start_all_nodes(&mut self, n: usize) {
        for i in 1..=n {
            self.start(&format!("node-{i}"));
        }
    }

    pub fn pid(&self, name: &str) -> u32 {
        self.procs[name].id()
    }

    /// SIGKILL, reaped.
    pub fn kill9(&mut self, name: &str) {
        let mut c = self.procs.remove(name).expect("running");
        c.kill().unwrap();
        c.wait().unwrap();
    }

    /// SIGTERM, wait (bounded) for a clean exit; returns the exit code.
    pub fn terminate(&mut self, name: &str) -> Option<i32> {
        let mut c = self.procs.remove(name).expect("running");
        // SAFETY: plain syscall on an unreaped child's pid.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            if let Some(st) = c.try_wait().unwrap() {
                return st.code();
            }
            if Instant::now() > deadline {
                let _ = c.kill();
                let _ = c.wait();
                panic!(
                    "{name} did not stop within 15 s of SIGTERM\n{}",
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Panics (with the logs) if any daemon exited.
    pub fn assert_running(&mut self) {
        let mut dead = Vec::new();
        for (name, c) in self.procs.iter_mut() {
            if let Some(st) = c.try_wait().unwrap() {
                dead.push(format!("{name}: {st}"));
            }
        }
        assert!(dead.is_empty(), "daemons exited: {dead:?}\n{}", self.logs());
    }

    /// The tail of every log.
    pub fn logs(&self) -> String {
        let mut out = String::new();
        let mut names: Vec<_> = std::fs::read_dir(&self.dir)
            .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
            .unwrap_or_else(|_| Vec::new());
        names.sort();
        for p in names
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "log"))
        {
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            out.push_str(&format!("==== {} ====\n", p.display()));
            out.push_str(&lines[lines.len().saturating_sub(15)..].join("\n"));
            out.push('\n');
        }
        out
    }
}

impl Drop for Daemons {
    fn drop(&mut self) {
        for c in self.procs.values_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if std::thread::panicking() {
            eprintln!("{}", self.logs());
        }
    }
}

/// Polls `f` every 250 ms until it returns `Some`, or panics after `timeout` naming `what`.
pub fn wait_for<T>(
    what: &str,
    timeout: Duration,
    daemons: &mut Daemons,
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        daemons.assert_running();
        if Instant::now() > deadline {
            panic!(
                "timed out after {timeout:?} waiting for {what}\n{}",
                daemons.logs()
            );
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// `GET path` on the gateway API; `None` if it does not answer 200 with JSON.
pub fn get_json(http: SocketAddr, path: &str) -> Option<Value> {
    let mut s = TcpStream::connect_timeout(&http, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {http}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8(raw).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    if !head.starts_with("HTTP/1.1 200") {
        return None;
    }
    serde_json::from_str(body).ok()
}

/// `GET /metrics` on the gateway: the Prometheus text (the body), `None` if it does not answer.
pub fn metrics(http: SocketAddr) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&http, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {http}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut raw = String::new();
    s.read_to_string(&mut raw).ok()?;
    Some(raw.split_once("\r\n\r\n")?.1.to_string())
}

/// The gateway's `borelink_frames_dropped_total{reason=...}` in a `/metrics` text (0 when
/// the reason has not occurred).
pub fn frames_dropped(metrics: &str, reason: &str) -> u64 {
    let prefix = format!("borelink_frames_dropped_total{{reason=\"{reason}\"}} ");
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(prefix.as_str()))
        .map_or(0, |v| v.trim().parse().unwrap())
}

/// One line on a node's control socket, the `ok` reply's JSON; `None` if it cannot be had.
pub fn control(addr: SocketAddr, line: &str) -> Option<Value> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    writeln!(s, "{line}").ok()?;
    let mut reply = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(s), &mut reply).ok()?;
    serde_json::from_str(reply.strip_prefix("ok ")?).ok()
}

/// A node's `frames_dropped_by_reason` count in its control `status` reply (0 if absent).
pub fn node_dropped(status: &Value, reason: &str) -> u64 {
    status["frames_dropped_by_reason"][reason]
        .as_u64()
        .unwrap_or(0)
}

/// `borelink status --gateway URL --json`, parsed; panics if it fails.
pub fn status(world: &World) -> Value {
    let url = world.gateway_url();
    let out = run_cli(
        &["status", "--gateway", &url, "--json"],
        &world.dir,
        Duration::from_secs(20),
    );
    assert!(
        out.status.success(),
        "status failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("status --json prints JSON")
}

/// The node with `id` in a status/API answer.
pub fn node(status: &Value, id: u64) -> Option<Value> {
    status["nodes"]
        .as_array()?
        .iter()
        .find(|n| n["id"].as_u64() == Some(id))
        .cloned()
}

/// Active version of (sensor 0, accel) at a node, as the gateway lists it.
pub fn accel_version(node: &Value) -> Option<u64> {
    node["params"]
        .as_array()?
        .iter()
        .find(|p| p["sensor"] == 0 && p["triad"] == "accel")
        .and_then(|p| p["version"].as_u64())
}

/// Waits until every node 1..=n is listed with a parent.
pub fn wait_all_seen(world: &World, daemons: &mut Daemons, timeout: Duration) -> Value {
    let n = world.nodes as u64;
    wait_for("every node seen by the gateway", timeout, daemons, || {
        let v = get_json(world.http, "/api/v1/nodes")?;
        (1..=n)
            .all(|i| node(&v, i).is_some_and(|x| !x["parent"].is_null()))
            .then_some(v)
    })
}

/// Total samples stored, from the API.
pub fn samples_stored(world: &World) -> u64 {
    get_json(world.http, "/api/v1/nodes")
        .and_then(|v| {
            Some(
                v["nodes"]
                    .as_array()?
                    .iter()
                    .filter_map(|n| n["samples_stored"].as_u64())
                    .sum(),
            )
        })
        .unwrap_or(0)
}

/// One stream key: (origin, sensor, boot epoch).
pub type Stream = (i64, i64, i64);

/// Stored sequence numbers per stream, read-only from the gateway database.
pub fn stored_seqs(db: &Path) -> BTreeMap<Stream, Vec<i64>> {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("open gateway.db");
    conn.busy_timeout(Duration::from_secs(5)).unwrap();
    let mut st = conn
        .prepare("SELECT origin, sensor, boot_epoch, seq FROM samples ORDER BY origin, sensor, boot_epoch, seq")
        .unwrap();
    let mut out: BTreeMap<Stream, Vec<i64>> = BTreeMap::new();
    let rows = st
        .query_map([], |r| {
            Ok(((r.get(0)?, r.get(1)?, r.get(2)?), r.get::<_, i64>(3)?))
        })
        .unwrap();
    for row in rows {
        let (k, seq) = row.unwrap();
        out.entry(k).or_default().push(seq);
    }
    out
}

/// Loss records per stream: (first_seq, count, reason).
pub fn losses(db: &Path) -> BTreeMap<Stream, Vec<(i64, i64, String)>> {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("open gateway.db");
    conn.busy_timeout(Duration::from_secs(5)).unwrap();
    let mut st = conn
        .prepare("SELECT origin, sensor, boot_epoch, first_seq, count, reason FROM losses")
        .unwrap();
    let mut out: BTreeMap<Stream, Vec<(i64, i64, String)>> = BTreeMap::new();
    let rows = st
        .query_map([], |r| {
            Ok((
                (r.get(0)?, r.get(1)?, r.get(2)?),
                (r.get(3)?, r.get(4)?, r.get(5)?),
            ))
        })
        .unwrap();
    for row in rows {
        let (k, l) = row.unwrap();
        out.entry(k).or_default().push(l);
    }
    out
}

/// Checks the accounting of every stream: no sequence number stored twice, none both stored
/// and declared lost, and every sequence number from 0 to the highest stored one either
/// stored or inside a loss record. Returns the samples declared lost per stream.
pub fn check_accounting(db: &Path) -> BTreeMap<Stream, i64> {
    let stored = stored_seqs(db);
    let lost = losses(db);
    let mut out = BTreeMap::new();
    for (k, seqs) in &stored {
        let set: BTreeSet<i64> = seqs.iter().copied().collect();
        assert_eq!(
            set.len(),
            seqs.len(),
            "stream {k:?}: a sequence number stored twice"
        );
        let mut lost_set = BTreeSet::new();
        for (first, count, reason) in lost.get(k).map(Vec::as_slice).unwrap_or(&[]) {
            assert!(!reason.is_empty());
            for s in *first..first + count {
                assert!(
                    !set.contains(&s),
                    "stream {k:?}: seq {s} stored and declared lost ({reason})"
                );
                lost_set.insert(s);
            }
        }
        let max = *set.iter().next_back().unwrap();
        let missing: Vec<i64> = (0..=max)
            .filter(|s| !set.contains(s) && !lost_set.contains(s))
            .take(10)
            .collect();
        assert!(
            missing.is_empty(),
            "stream {k:?}: seqs neither stored nor declared lost (first few): {missing:?}"
        );
        out.insert(*k, lost_set.len() as i64);
    }
    out
}

/// A small hand-written accelerometer parameter set (the documented `borelink-params/1`
/// format: scale errors of ±1 % and a bias) written as `name` in the world's directory.
pub fn hand_params(world: &World, name: &str) -> PathBuf {
    let path = world.dir.join(name);
    std::fs::write(
        &path,
        "format = \"borelink-params/1\"\ntriad = \"accel\"\n\
         m = [[1.01, 0.0, 0.0], [0.0, 0.99, 0.0], [0.0, 0.0, 1.0]]\nb = [0.1, -0.2, 0.05]\n",
    )
    .unwrap();
    path
}

/// `borelink push --wait` of accelerometer parameters for sensor 0 of `node` through the
/// world's gateway, bounded by a 45 s push timeout (60 s for the whole command).
pub fn push_wait(world: &World, node: &str, params: &Path) -> Output {
    let url = world.gateway_url();
    run_cli(
        &[
            "push",
            "--gateway",
            &url,
            "--node",
            node,
            "--sensor",
            "0",
            "--triad",
            "accel",
            "--wait",
            "--timeout",
            "45",
            params.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(60),
    )
}

/// A file of the repository (a shipped plan, config or example), from a test.
pub fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

/// A shipped plan (`config/plans/<shipped>`) with a 0.25 s stillness window instead of its
/// 1 s, written into the world: the same stations, captured faster.
pub fn fast_plan(world: &World, shipped: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo_file(&format!("config/plans/{shipped}"))).unwrap();
    assert!(text.contains("window_s = 1.0"), "{shipped} changed");
    let path = world.dir.join(format!("fast-{shipped}"));
    std::fs::write(&path, text.replace("window_s = 1.0", "window_s = 0.25")).unwrap();
    path
}

/// A triad's configured `M(T)` and `b(T)` in a world's node config (`file`, first sensor),
/// at the sensor's constant temperature: what a calibration of it must recover.
pub fn configured_triad(world: &World, file: &str, triad: &str) -> ([[f64; 3]; 3], [f64; 3]) {
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(world.dir.join(file)).unwrap()).unwrap();
    let s = &cfg["sensor"][0];
    let f = |v: &toml::Value| v.as_float().unwrap();
    let dt = f(&s["temperature"]["celsius"]) - f(&s["t0_c"]);
    let t = &s[triad];
    let m = [0, 1, 2].map(|i| [0, 1, 2].map(|j| f(&t["m"][i][j]) + dt * f(&t["mt"][i][j])));
    let b = [0, 1, 2].map(|i| f(&t["b"][i]) + dt * f(&t["bt"][i]));
    (m, b)
}

/// A `borelink` command in the background (a `calibrate` the test watches through the API
/// while it runs), stdout and stderr to files in the world; killed if the test ends first.
pub struct Background {
    pub child: Child,
    out: PathBuf,
    err: PathBuf,
}

impl Background {
    pub fn start<S: AsRef<std::ffi::OsStr>>(world: &World, name: &str, args: &[S]) -> Background {
        let out = world.dir.join(format!("{name}.out"));
        let err = world.dir.join(format!("{name}.err"));
        let child = Command::new(bin())
            .args(args)
            .current_dir(&world.dir)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out).unwrap())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap();
        Background { child, out, err }
    }

    /// Its stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }

    /// Waits (bounded) for the exit; (code, stdout, stderr).
    pub fn finish(mut self, timeout: Duration) -> (Option<i32>, String, String) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                let out = std::fs::read_to_string(&self.out).unwrap_or_default();
                return (st.code(), out, self.stderr());
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{:?} did not finish within {timeout:?}\nstderr: {}",
                    self.out,
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
