//! `borelink keygen`, `gateway`, `status` and `push` as processes: key files and overwrite
//! refusal, config errors, a gateway on loopback stopped by SIGTERM (exit 0, store flushed),
//! status table/JSON, and push's exit codes for unreachable / refused / timeout / failed.

use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use borelink_gateway::store::{unix_ms, Store, StoreMsg, StoreReader, WriterConfig};
use borelink_proto::{NodeStatus, SensorStatus};
use serde_json::Value;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-cli-gw-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn borelink(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run borelink");
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("borelink {args:?} did not finish");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn free_tcp() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The API URL a starting gateway reports on stderr ("HTTP API on http://ADDR, ..."),
/// waited for (bounded); stderr goes on being drained so the daemon never blocks on it.
fn api_url_from_stderr(child: &mut Child) -> String {
    use std::io::BufRead;
    let stderr = child.stderr.take().expect("piped stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(rest) = line.split("HTTP API on ").nth(1) {
                let url = rest.split(',').next().unwrap_or("").trim().to_string();
                let _ = tx.send(url);
            }
        }
    });
    match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(url) => url,
        Err(_) => {
            let _ = child.kill();
            panic!("the gateway did not report its API address within 20 s");
        }
    }
}

/// Kills the daemon if a test fails before stopping it.
struct Daemon(Option<Child>);

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Daemon {
    fn terminate(mut self) -> std::process::ExitStatus {
        let mut c = self.0.take().unwrap();
        // No external `kill` tool: the signal is sent in-process.
        let pid = i32::try_from(c.id()).expect("a pid fits in pid_t");
        // SAFETY: plain syscall on our own unreaped child's pid.
        let r = unsafe { libc::kill(pid, libc::SIGTERM) };
        assert_eq!(r, 0, "kill: {}", std::io::Error::last_os_error());
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(st) = c.try_wait().unwrap() {
                return st;
            }
            if Instant::now() > deadline {
                let _ = c.kill();
                panic!("gateway did not stop after SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

#[test]
fn keygen_writes_a_pair_and_refuses_to_overwrite() {
    let dir = temp_dir("keygen");
    let out = borelink(&["keygen", "--out", dir.join("keys").to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let secret = dir.join("keys/gateway.key");
    let public = dir.join("keys/gateway.pub");
    let key = borelink_keys::read_signing_key(&secret).unwrap();
    assert_eq!(
        borelink_keys::read_verifying_key(&public).unwrap(),
        key.verifying_key()
    );
    let id = borelink_keys::hex(&borelink_keys::key_id(&key.verifying_key()));
    assert!(String::from_utf8_lossy(&out.stdout).contains(&id));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(
            std::fs::metadata(&secret).unwrap().permissions().mode() & 0o777,
            0o600
        );
    }

    let again = borelink(&["keygen", "--out", dir.join("keys").to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(1));
    assert!(
        stderr(&again).contains("already exists"),
        "{}",
        stderr(&again)
    );
    assert_eq!(
        borelink_keys::read_signing_key(&secret).unwrap(),
        key,
        "key untouched"
    );

    let forced = borelink(&[
        "keygen",
        "--out",
        dir.join("keys").to_str().unwrap(),
        "--force",
    ]);
    assert!(forced.status.success());
    assert_ne!(
        borelink_keys::read_signing_key(&secret).unwrap(),
        key,
        "--force replaced it"
    );

    // Explicit paths; refusing when only the public file exists leaves no new secret.
    let (s2, p2) = (dir.join("a.key"), dir.join("a.pub"));
    std::fs::write(&p2, "placeholder").unwrap();
    let out = borelink(&[
        "keygen",
        "--secret",
        s2.to_str().unwrap(),
        "--public",
        p2.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(!s2.exists());
    std::fs::remove_file(&p2).unwrap();
    let out = borelink(&[
        "keygen",
        "--secret",
        s2.to_str().unwrap(),
        "--public",
        p2.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        borelink_keys::read_signing_key(&s2).is_ok()
            && borelink_keys::read_verifying_key(&p2).is_ok()
    );
    // --secret without --public is a usage error.
    assert_eq!(
        borelink(&["keygen", "--secret", s2.to_str().unwrap()])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn keygen_writes_an_auth_master_and_derives_node_keys_from_it() {
    let dir = temp_dir("keygen-auth");
    let keys = dir.join("keys");
    let out = borelink(&["keygen", "--auth-master", "--out", keys.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let master_path = keys.join("auth-master.key");
    let master = borelink_keys::read_auth_master(&master_path).unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains(&borelink_keys::hex(&master.id())));
    let again = borelink(&["keygen", "--auth-master", "--out", keys.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(1));
    assert!(
        stderr(&again).contains("already exists"),
        "{}",
        stderr(&again)
    );
    assert_eq!(
        borelink_keys::read_auth_master(&master_path).unwrap(),
        master
    );
    let node3 = dir.join("node-3.key");
    let out = borelink(&[
        "keygen",
        "--node-key",
        "3",
        "--master",
        master_path.to_str().unwrap(),
        "--out",
        node3.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        borelink_keys::read_node_keys(&node3).unwrap(),
        master.node_keys(3)
    );
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        for p in [&master_path, &node3] {
            assert_eq!(
                std::fs::metadata(p).unwrap().permissions().mode() & 0o777,
                0o600
            );
        }
    }
    // A node key given as the master is refused by name; --node-key needs --master.
    let out = borelink(&[
        "keygen",
        "--node-key",
        "4",
        "--master",
        node3.to_str().unwrap(),
        "--out",
        dir.join("node-4.key").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("is a frame-auth node key, not a frame-auth master key"),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        borelink(&["keygen", "--node-key", "4", "--out", "x"])
            .status
            .code(),
        Some(2)
    );
    // Today's pair still works beside them.
    assert!(borelink(&["keygen", "--out", keys.to_str().unwrap()])
        .status
        .success());
    assert!(borelink_keys::read_signing_key(&keys.join("gateway.key")).is_ok());
}

#[test]
fn gateway_config_errors_are_clear() {
    let dir = temp_dir("badconfig");
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "db = \"x.db\"\nsigning_key = \"k\"\nsurprise = 1\n[link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\n").unwrap();
    let out = borelink(&["gateway", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let e = stderr(&out);
    assert!(e.contains("gw.toml") && e.contains("surprise"), "{e}");
    // A valid file naming a missing key.
    std::fs::write(&cfg, format!("db = {:?}\nsigning_key = \"nope.key\"\n[link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\n", dir.join("x.db"))).unwrap();
    let out = borelink(&["gateway", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("nope.key"), "{}", stderr(&out));
    assert_eq!(
        borelink(&[
            "gateway",
            "--config",
            dir.join("absent.toml").to_str().unwrap()
        ])
        .status
        .code(),
        Some(1)
    );
}

fn status(node: u16) -> NodeStatus {
    NodeStatus {
        node,
        boot_epoch: 1,
        uptime_s: 1,
        parent: Some(node - 1),
        rank: 16 * node,
        hops: node as u8,
        parent_link_quality: 255,
        queue_bytes: 0,
        frames_dropped: 0,
        max_condition_number: 1e3,
        sensors: vec![SensorStatus {
            sensor: 0,
            next_seq: 0,
            oldest_retained_seq: 0,
            accel_params_version: 4,
            gyro_params_version: 0,
            corrected: None,
        }],
    }
}

fn write_param_file(path: &Path, triad: &str) {
    std::fs::write(
        path,
        format!(
            "format = \"borelink-params/1\"\ntriad = \"{triad}\"\nm = [[1.01, 0.0, 0.0], [0.0, 0.99, 0.0], [0.0, 0.0, 1.0]]\nb = [0.1, -0.1, 0.05]\n"
        ),
    )
    .unwrap();
}

#[test]
fn gateway_serves_status_and_push_exit_codes_then_stops_on_sigterm() {
    let dir = temp_dir("daemon");
    let keys = dir.join("keys");
    assert!(borelink(&["keygen", "--out", keys.to_str().unwrap()])
        .status
        .success());
    // Nodes 2 and 1 known from an earlier run (no node is running now: pushes cannot finish).
    let db = dir.join("data/gateway.db");
    {
        let store = Store::open(&db, WriterConfig::default()).unwrap();
        let h = store.handle();
        for n in [2, 1] {
            h.blocking_send(StoreMsg::Status {
                status: status(n),
                received_ms: unix_ms(),
            })
            .unwrap();
        }
        drop(h);
        store.close().unwrap();
    }
    // The gateway binds port 0 for its API and link and says where on stderr; the listed
    // peer is a socket held here, so no port is found free and then handed over.
    let peer_sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let cfg = dir.join("gateway.toml");
    std::fs::write(
        &cfg,
        format!(
            "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n[link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\npeers = [\"{peer}\"]\n[protocol]\npush_deadline_s = 2\npush_retry_interval_s = 0.5\nbeacon_interval_s = 0.5\n",
            db = db.display().to_string(),
            key = keys.join("gateway.key").display().to_string(),
            peer = peer_sock.local_addr().unwrap(),
        ),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(["gateway", "--config", cfg.to_str().unwrap()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let url = api_url_from_stderr(&mut child);
    let daemon = Daemon(Some(child));
    // Bounded wait for the API.
    let deadline = Instant::now() + Duration::from_secs(20);
    let table = loop {
        let out = borelink(&["status", "--gateway", &url]);
        if out.status.success() {
            break String::from_utf8(out.stdout).unwrap();
        }
        assert_eq!(
            out.status.code(),
            Some(6),
            "unreachable until up: {}",
            stderr(&out)
        );
        assert!(Instant::now() < deadline, "gateway API never came up");
        std::thread::sleep(Duration::from_millis(100));
    };
    let lines: Vec<&str> = table.lines().collect();
    assert!(
        lines[0].starts_with("NODE") && lines[0].contains("PARAMS"),
        "{table}"
    );
    assert!(
        lines[1].starts_with("1 ") && lines[2].starts_with("2 "),
        "depth order:\n{table}"
    );
    assert!(lines[1].contains("s0 accel v4"), "{table}");

    let out = borelink(&["status", "--gateway", &url, "--json"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let nodes = v["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 2);
    for key in [
        "id",
        "parent",
        "hops",
        "last_seen_s",
        "samples_stored",
        "params",
    ] {
        assert!(nodes[0].get(key).is_some(), "missing {key}");
    }
    assert_eq!(nodes[0]["params"][0]["version"], 4);

    let file = dir.join("accel.toml");
    write_param_file(&file, "accel");
    let f = file.to_str().unwrap();
    // Unknown node: refused (7). Triad mismatch with the file: 1. Unreachable gateway: 6.
    let out = borelink(&[
        "push",
        "--gateway",
        &url,
        "--node",
        "9",
        "--sensor",
        "0",
        "--triad",
        "accel",
        f,
    ]);
    assert_eq!(out.status.code(), Some(7), "{}", stderr(&out));
    assert!(stderr(&out).contains("unknown node 9"));
    let out = borelink(&[
        "push",
        "--gateway",
        &url,
        "--node",
        "1",
        "--sensor",
        "0",
        "--triad",
        "gyro",
        f,
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("accel parameter set"),
        "{}",
        stderr(&out)
    );
    let dead = format!("http://127.0.0.1:{}", free_tcp());
    let out = borelink(&[
        "push",
        "--gateway",
        &dead,
        "--node",
        "1",
        "--sensor",
        "0",
        "--triad",
        "accel",
        f,
    ]);
    assert_eq!(out.status.code(), Some(6));

    // No node answers: --wait with a short timeout gives 5; waiting past the 2 s deadline gives 4.
    let out = borelink(&[
        "push",
        "--gateway",
        &url,
        "--node",
        "1",
        "--sensor",
        "0",
        "--triad",
        "accel",
        "--wait",
        "--timeout",
        "0.5",
        f,
    ]);
    assert_eq!(out.status.code(), Some(5), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        stdout.contains("version 5"),
        "versions continue above the active 4: {stdout}"
    );
    let out = borelink(&[
        "push",
        "--gateway",
        &url,
        "--node",
        "2",
        "--sensor",
        "0",
        "--triad",
        "accel",
        "--wait",
        "--timeout",
        "30",
        f,
    ]);
    assert_eq!(
        out.status.code(),
        Some(4),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        stderr(&out)
    );
    // Without --wait: accepted is success.
    let out = borelink(&[
        "push",
        "--gateway",
        &url,
        "--node",
        "2",
        "--sensor",
        "0",
        "--triad",
        "accel",
        f,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));

    let st = daemon.terminate();
    assert_eq!(st.code(), Some(0), "SIGTERM is a clean exit");
    // The store was flushed: pushes are recorded; the one still pending at shutdown stays
    // pending until the next start marks it failed.
    let r = StoreReader::open(&db).unwrap();
    let states: Vec<String> = (1..=3)
        .map(|id| r.push(id).unwrap().unwrap().state)
        .collect();
    assert_eq!(states[1], "failed");
    assert_eq!(r.totals().unwrap().pushes_by_state.values().sum::<u64>(), 3);
}
