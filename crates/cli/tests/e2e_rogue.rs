//! End to end with rogue devices in radio range (issue 11 item 2): a real gateway and two
//! real nodes with `[auth]` (the demo's world, UDP on loopback) beside three rogues that
//! send to and hear the real stations' sockets, each listed by the real stations as a peer
//! so its frames reach the authentication layer instead of being dropped as unlisted:
//!
//! - `rogue-a`: a real `borelink node` process claiming node 2's id, without `[auth]`;
//! - the **insider**: this test binary re-executed as a child (`BORELINK_ROGUE_ROLE=insider`),
//!   holding node 2's key file (so the string's link key) and claiming node 1's id with a
//!   far newer boot epoch; a `borelink_net::Node` machine sends its beacons, sample batches,
//!   statuses, `ParamAck`s (the pending push's digest, read from the gateway's store as an
//!   eavesdropper would overhear it) and `CommandAck`s: link-authentic frames, every one
//!   built by the library;
//! - a **rogue gateway** (`BORELINK_ROGUE_ROLE=gateway`): two `borelink_net::Gateway`
//!   machines (sender 0) without the string's master key, one keyed by a master of its own,
//!   one without `[auth]` (which `rogue-a` joins), sending beacons, `Params` and `Command`s
//!   signed by a key of their own for nodes 1 and 2, and `EndToEndAck`s (for `rogue-a` and
//!   for an in-process shadow node 1).
//!
//! Shown: nothing of theirs is stored or acknowledged, a forged `applied` ack leaves the push
//! pending, the rogue gateway's sets and commands are never applied, and the real nodes'
//! streams are whole (no gap, nothing declared lost, at their rate) with a real push applied
//! and verified; the drops are counted by reason: `missing_tag` and `bad_e2e_tag` at the
//! gateway (which takes frames under its own id, the rogue gateways', as its own echo),
//! `missing_tag` and `bad_link_tag` at the nodes.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{
    accel_version, check_accounting, control, frames_dropped, get_json, hand_params, losses,
    metrics, node, node_dropped, push_wait, run_cli, status, stored_seqs, wait_all_seen, wait_for,
    Daemons, World,
};
use serde_json::Value;

const ROLE_ENV: &str = "BORELINK_ROGUE_ROLE";
const DIR_ENV: &str = "BORELINK_ROGUE_DIR";
const TARGETS_ENV: &str = "BORELINK_ROGUE_TARGETS";
const SECS_ENV: &str = "BORELINK_ROGUE_SECS";
/// The insider's claimed boot epoch for node 1 (the real node 1 is at 1 or 2).
const INSIDER_EPOCH: u32 = 1_000_000;
/// The rogue node's boot epoch (pre-seeded in its state file): its stream, if ever stored,
/// would be told apart from the real node 2's.
const ROGUE_NODE_EPOCH: u32 = 700;
/// File (in the world directory) the test writes the pending push's version and digest to.
const ACK_FILE: &str = "rogue-ack.txt";
/// File the insider writes the number of forged `ParamAck`s it submitted to.
const ACKS_SENT_FILE: &str = "rogue-acks-sent.txt";

/// The rogue roles' entry: a no-op unless this binary was started as a rogue child.
#[test]
fn rogue_child() {
    if let Ok(role) = std::env::var(ROLE_ENV) {
        rogue::run(&role);
    }
}

/// A rogue child process (this test binary, one role), killed on drop.
struct Rogue {
    child: Child,
    addr: SocketAddr,
}

impl Rogue {
    fn spawn(role: &str, dir: &Path, targets: &[SocketAddr], secs: u64) -> Rogue {
        let targets: Vec<String> = targets.iter().map(|a| a.to_string()).collect();
        let log = std::fs::File::create(dir.join(format!("rogue-{role}.log"))).unwrap();
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "rogue_child", "--nocapture", "--test-threads=1"])
            .env(ROLE_ENV, role)
            .env(DIR_ENV, dir)
            .env(TARGETS_ENV, targets.join(","))
            .env(SECS_ENV, secs.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap();
        // The child binds 127.0.0.1:0 and prints the address first (bounded: the line comes
        // at once or the child died, which ends the stream).
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let addr = loop {
            match lines.next() {
                Some(Ok(l)) => {
                    // The harness may have printed "test rogue_child ... " before it.
                    if let Some(a) = l.split("ROGUE_ADDR ").nth(1) {
                        break a.trim().parse().unwrap();
                    }
                }
                _ => panic!("rogue {role} exited before reporting its address"),
            }
        };
        // Keep draining its stdout so it never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Rogue { child, addr }
    }
}

impl Drop for Rogue {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn udp_addr(world: &World, file: &str) -> SocketAddr {
    let t: toml::Table =
        toml::from_str(&std::fs::read_to_string(world.dir.join(file)).unwrap()).unwrap();
    t["link"]["bind"].as_str().unwrap().parse().unwrap()
}

fn add_peers(world: &World, file: &str, extra: &[SocketAddr]) {
    world.edit_config(file, |t| {
        let peers = t["link"]["peers"].as_array_mut().unwrap();
        for a in extra {
            peers.push(toml::Value::String(a.to_string()));
        }
    });
}

/// The link address the rogue node logged ("node running link=Some(ADDR)").
fn logged_link_addr(log: &Path) -> Option<SocketAddr> {
    let raw = std::fs::read_to_string(log).ok()?;
    // Without the terminal colour sequences (ESC [ ... m).
    let mut text = String::with_capacity(raw.len());
    let mut in_escape = false;
    for c in raw.chars() {
        match (in_escape, c) {
            (false, '\u{1b}') => in_escape = true,
            (true, 'm') => in_escape = false,
            (true, _) => {}
            (false, c) => text.push(c),
        }
    }
    let line = text.lines().find(|l| l.contains("node running"))?;
    let rest = line.split("link=Some(").nth(1)?;
    rest.split(')').next()?.parse().ok()
}

fn db_query_one(db: &Path, sql: &str) -> Option<(i64, Vec<u8>)> {
    let conn =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .ok()?;
    conn.busy_timeout(Duration::from_secs(5)).ok()?;
    conn.query_row(sql, [], |r| Ok((r.get(0)?, r.get(1)?))).ok()
}

fn push_state(world: &World, id: i64) -> Option<String> {
    get_json(world.http, &format!("/api/v1/pushes/{id}"))?["state"]
        .as_str()
        .map(str::to_string)
}

/// The (version, key id) of every set node `id` holds, from its state file.
fn node_sets(world: &World, id: u16) -> Vec<(u64, Value)> {
    let dir = world.dir.join(format!("data/node-{id}"));
    let Some(file) = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
    else {
        return Vec::new();
    };
    let v: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    v["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["set"]["body"]["version"].as_u64().unwrap(),
                p["set"]["body"]["key_id"].clone(),
            )
        })
        .collect()
}

#[test]
fn rogue_devices_in_range_change_nothing_and_are_counted() {
    if std::env::var(ROLE_ENV).is_ok() {
        return;
    }
    let world = World::setup(
        "rogue",
        2,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let gw = udp_addr(&world, "gateway.toml");
    let n1 = udp_addr(&world, "node-1.toml");
    let n2 = udp_addr(&world, "node-2.toml");
    let real = [gw, n1, n2];

    // The rogues first: each binds port 0 and the real stations list what it bound. The
    // rogue node hears anyone (`accept_unlisted`: the rogue gateways' ports are not known
    // before it starts) and joins the rogue gateway without `[auth]`.
    let peers: Vec<String> = real.iter().map(|a| a.to_string()).collect();
    let node2 = std::fs::read_to_string(world.dir.join("node-2.toml")).unwrap();
    let mut t: toml::Table = toml::from_str(&node2).unwrap();
    t.remove("auth");
    t.insert("data_dir".into(), "data/rogue-a".into());
    t.insert("control".into(), "127.0.0.1:0".into());
    let link = t["link"].as_table_mut().unwrap();
    link.insert("bind".into(), "127.0.0.1:0".into());
    link.insert("peers".into(), toml::Value::try_from(&peers).unwrap());
    link.insert("accept_unlisted".into(), true.into());
    std::fs::write(world.dir.join("rogue-a.toml"), toml::to_string(&t).unwrap()).unwrap();
    seed_boot_epoch(&world, "data/rogue-a", 2, ROGUE_NODE_EPOCH - 1);
    let mut d = Daemons::new(&world);
    // Started here rather than by `Daemons` so its log says where it bound (`info`).
    let rogue_a_proc = Killed(
        Command::new(common::bin())
            .args(["node", "--config", "rogue-a.toml"])
            .current_dir(&world.dir)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(world.dir.join("rogue-a.log")).unwrap())
            .spawn()
            .unwrap(),
    );
    let rogue_a = wait_for(
        "the rogue node's link address in its log",
        Duration::from_secs(20),
        &mut d,
        || logged_link_addr(&world.dir.join("rogue-a.log")),
    );
    let in_range = [gw, n1, n2, rogue_a];
    let insider = Rogue::spawn("insider", &world.dir, &in_range, 240);
    let rogue_gw = Rogue::spawn("gateway", &world.dir, &in_range, 240);
    let rogues = [rogue_a, insider.addr, rogue_gw.addr];
    for f in ["gateway.toml", "node-1.toml", "node-2.toml"] {
        add_peers(&world, f, &rogues);
    }

    d.start("gateway");
    d.start_all_nodes(2);
    let started = std::time::Instant::now();
    wait_all_seen(&world, &mut d, Duration::from_secs(60));

    // Every rogue is heard and refused by reason, at the gateway and at the nodes.
    let c1 = world.control_addr("node-1.toml");
    let c2 = world.control_addr("node-2.toml");
    wait_for(
        "drops by reason at the gateway and both nodes",
        Duration::from_secs(60),
        &mut d,
        || {
            let m = metrics(world.http)?;
            let s1 = control(c1, "status")?;
            let s2 = control(c2, "status")?;
            // The gateway takes frames under its own id (the rogue gateways') as its own
            // echo, uncounted; the nodes count them.
            let ok = ["missing_tag", "bad_e2e_tag"]
                .iter()
                .all(|r| frames_dropped(&m, r) > 0)
                && ["missing_tag", "bad_link_tag"]
                    .iter()
                    .all(|r| node_dropped(&s1, r) > 0 && node_dropped(&s2, r) > 0);
            ok.then_some(())
        },
    );

    // A real push to node 2, applied and verified while the rogues keep sending.
    let params = hand_params(&world, "accel.toml");
    let out = push_wait(&world, "2", &params);
    assert!(
        out.status.success(),
        "push to node 2: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        d.logs()
    );
    assert_eq!(accel_version(&node(&status(&world), 2).unwrap()), Some(1));
    let s2 = control(c2, "status").unwrap();
    assert_eq!(s2["params_versions"][0]["accel"], 1, "{s2}");

    // A push to node 1 while node 1 is down: the insider, claiming node 1, acknowledges it
    // `applied` with the digest of the very set signed; the push must stay pending.
    d.terminate("node-1");
    let out = run_cli(
        &[
            "push",
            "--gateway",
            &world.gateway_url(),
            "--node",
            "1",
            "--sensor",
            "0",
            "--triad",
            "accel",
            params.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "push to node 1: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (version, digest) = wait_for(
        "the set signed for node 1 in the store",
        Duration::from_secs(10),
        &mut d,
        || {
            db_query_one(
                &world.db(),
                "SELECT version, digest FROM param_sets WHERE target = 1 ORDER BY version DESC LIMIT 1",
            )
        },
    );
    let (push_id, _) = db_query_one(
        &world.db(),
        "SELECT id, x'' FROM pushes WHERE target = 1 ORDER BY id DESC LIMIT 1",
    )
    .unwrap();
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    let tmp = world.dir.join("rogue-ack.tmp");
    std::fs::write(&tmp, format!("{version} {hex}\n")).unwrap();
    std::fs::rename(&tmp, world.dir.join(ACK_FILE)).unwrap();
    let e2e_before = frames_dropped(&metrics(world.http).unwrap(), "bad_e2e_tag");
    wait_for(
        "the insider's forged acks sent and refused",
        Duration::from_secs(30),
        &mut d,
        || {
            let sent: u64 = std::fs::read_to_string(world.dir.join(ACKS_SENT_FILE))
                .ok()?
                .trim()
                .parse()
                .ok()?;
            let m = metrics(world.http)?;
            (sent >= 10 && frames_dropped(&m, "bad_e2e_tag") > e2e_before).then_some(())
        },
    );
    assert_eq!(
        push_state(&world, push_id).as_deref(),
        Some("pending"),
        "a forged ack must not complete the push"
    );
    let acks = db_query_one(
        &world.db(),
        "SELECT COUNT(*), x'' FROM param_acks WHERE node = 1",
    );
    assert_eq!(acks.map(|a| a.0), Some(0), "no ack of node 1 recorded");

    // Node 1 back: the genuine ack completes the push; node 1 holds only the gateway's sets.
    d.start("node-1");
    wait_for(
        "the push to node 1 applied",
        Duration::from_secs(60),
        &mut d,
        || (push_state(&world, push_id).as_deref() == Some("applied")).then_some(()),
    );
    let s1 = wait_for(
        "node 1's status after its restart",
        Duration::from_secs(20),
        &mut d,
        || control(c1, "status"),
    );
    assert_eq!(s1["params_versions"][0]["accel"], 1, "{s1}");
    assert_eq!(s1["commands_applied"], 0, "no rogue command applied: {s1}");
    // Let the string run a while longer with every rogue sending.
    let more = std::time::Instant::now() + Duration::from_secs(8);
    wait_for(
        "more data under the rogues",
        Duration::from_secs(20),
        &mut d,
        || (std::time::Instant::now() > more).then_some(()),
    );
    let s1 = control(c1, "status").unwrap();
    assert_eq!(s1["commands_applied"], 0, "{s1}");
    let s2 = control(c2, "status").unwrap();
    assert_eq!(s2["commands_applied"], 0, "{s2}");
    let gw_key: Value = {
        let sets = node_sets(&world, 2);
        assert_eq!(sets.len(), 1, "node 2 holds one set: {sets:?}");
        sets[0].1.clone()
    };
    for id in [1, 2] {
        let sets = node_sets(&world, id);
        assert_eq!(
            sets,
            vec![(1, gw_key.clone())],
            "node {id} holds only the gateway's version 1"
        );
    }
    let m = metrics(world.http).unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    d.terminate("gateway");

    // The store: nothing of the rogues', the real streams whole and at their rate.
    let stored = stored_seqs(&world.db());
    let lost = losses(&world.db());
    check_accounting(&world.db());
    for ((origin, _, epoch), seqs) in &stored {
        assert!(
            *origin == 1 || *origin == 2,
            "a stream of node {origin} stored"
        );
        assert!(
            *epoch < i64::from(ROGUE_NODE_EPOCH),
            "a rogue's stream ({origin}, epoch {epoch}) stored: {} samples",
            seqs.len()
        );
    }
    assert!(lost.is_empty(), "samples declared lost: {lost:?}");
    let n2_streams: Vec<_> = stored.iter().filter(|(k, _)| k.0 == 2).collect();
    assert_eq!(n2_streams.len(), 1, "node 2 ran one boot: {n2_streams:?}");
    let n2 = n2_streams[0].1.len() as f64;
    // 10 Hz since it started (less its start-up and what was in flight at the end).
    assert!(
        n2 >= 10.0 * (elapsed - 4.0),
        "node 2: {n2} samples in {elapsed:.0} s\n{m}"
    );
    assert_eq!(
        stored.keys().filter(|k| k.0 == 1).count(),
        2,
        "node 1: one stream per real boot"
    );
    eprintln!(
        "rogue test: missing_tag {} bad_link_tag {} bad_e2e_tag {} replay {} unknown_sender {}; node 2 {n2} samples in {elapsed:.0} s",
        frames_dropped(&m, "missing_tag"),
        frames_dropped(&m, "bad_link_tag"),
        frames_dropped(&m, "bad_e2e_tag"),
        frames_dropped(&m, "replay"),
        frames_dropped(&m, "unknown_sender"),
    );
    drop(insider);
    drop(rogue_gw);
    drop(rogue_a_proc);
}

/// A child process killed (and reaped) on drop.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Pre-seeds a node data directory's boot epoch (the next start runs at `epoch + 1`).
fn seed_boot_epoch(world: &World, data_dir: &str, id: u16, epoch: u32) {
    let dir = world.dir.join(data_dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = borelink_keys::read_verifying_key(&world.dir.join("keys/gateway.pub")).unwrap();
    let mut store = borelink_node::store::ParamStore::open(&dir, id, &key).unwrap();
    store.begin_boot().unwrap();
    let path: PathBuf = store.path();
    drop(store);
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["boot_epoch"] = epoch.into();
    std::fs::write(&path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// The rogue roles, run in a child process. Every frame comes from the library's machines
/// and constructors; nothing here writes wire bytes by hand.
mod rogue {
    use super::*;
    use borelink_net::{GatewayAuth, GatewayConfig, Instant, Machine, Node, NodeAuth, NodeConfig};
    use borelink_proto::{
        CommandAck, CommandBody, CommandOutcome, NodeCommand, ParamAck, ParamBody, ParamOutcome,
        SampleKind, Triad,
    };

    struct Radio {
        sock: UdpSocket,
        targets: Vec<SocketAddr>,
        start: std::time::Instant,
        deadline: std::time::Instant,
        buf: Vec<u8>,
    }

    impl Radio {
        fn now(&self) -> Instant {
            Instant::from_micros(self.start.elapsed().as_micros() as u64)
        }

        fn running(&self) -> bool {
            std::time::Instant::now() < self.deadline
        }

        fn send(&self, bytes: &[u8]) {
            for a in &self.targets {
                let _ = self.sock.send_to(bytes, a);
            }
        }

        /// Frames heard (each datagram split at its frame delimiters), waiting at most the
        /// socket's read timeout.
        fn hear(&mut self) -> Vec<Vec<u8>> {
            match self.sock.recv_from(&mut self.buf) {
                Ok((n, _)) => self.buf[..n]
                    .split_inclusive(|&b| b == borelink_proto::FRAME_DELIMITER)
                    .map(<[u8]>::to_vec)
                    .collect(),
                Err(_) => Vec::new(),
            }
        }
    }

    /// Timers, transmits (to the medium and to `also`), events discarded.
    fn step<M: Machine>(m: &mut M, radio: &Radio, now: Instant, mut also: impl FnMut(&[u8])) {
        if m.poll_timeout().is_some_and(|t| t <= now) {
            m.handle_timeout(now);
        }
        for _ in 0..64 {
            let Some(t) = m.poll_transmit(now) else { break };
            radio.send(&t.bytes);
            also(&t.bytes);
        }
        for _ in 0..1024 {
            if m.poll_event().is_none() {
                break;
            }
        }
    }

    fn still_sample(t: f64) -> borelink_imu::Sample {
        borelink_imu::Sample {
            t,
            accel: [0.0, 0.0, 9.81],
            gyro: [0.0; 3],
            temp_c: 25.0,
        }
    }

    /// 10 Hz of still samples into `batcher`, the batches to `submit`.
    fn samples(
        batcher: &mut borelink_node::batch::Batcher,
        next: &mut u64,
        elapsed_ms: u64,
        mut submit: impl FnMut(borelink_proto::SampleBatch),
    ) {
        let mut out = Vec::new();
        while *next <= elapsed_ms {
            batcher.push(
                &still_sample(*next as f64 / 1000.0),
                *next,
                (0, 0),
                &mut out,
            );
            *next += 100;
        }
        for b in out {
            submit(b);
        }
    }

    pub fn run(role: &str) {
        let dir = PathBuf::from(std::env::var(DIR_ENV).unwrap());
        let targets = std::env::var(TARGETS_ENV)
            .unwrap()
            .split(',')
            .map(|a| a.parse().unwrap())
            .collect();
        let secs: u64 = std::env::var(SECS_ENV).unwrap().parse().unwrap();
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        // Straight to the file descriptor (the test harness captures `println!`).
        let mut out = std::io::stdout().lock();
        writeln!(out, "ROGUE_ADDR {}", sock.local_addr().unwrap()).unwrap();
        out.flush().unwrap();
        drop(out);
        let start = std::time::Instant::now();
        let mut radio = Radio {
            sock,
            targets,
            start,
            deadline: start + Duration::from_secs(secs),
            buf: vec![0u8; 65_536],
        };
        match role {
            "insider" => insider(&dir, &mut radio),
            "gateway" => gateway(&mut radio),
            other => panic!("unknown rogue role {other:?}"),
        }
    }

    /// Node 2's keys (the string's link key, node 2's end-to-end key), claiming node 1 with
    /// a newer boot epoch.
    fn insider(dir: &Path, radio: &mut Radio) {
        let keys = borelink_keys::read_node_keys(&dir.join("keys/node-2.key")).unwrap();
        let mut cfg = NodeConfig::new(1);
        cfg.beacon_interval = Duration::from_millis(500);
        cfg.status_interval = Duration::from_secs(1);
        cfg.auth = Some(NodeAuth {
            keys,
            also_accept: None,
        });
        let mut node = Node::new(cfg, INSIDER_EPOCH, radio.now());
        let mut batcher =
            borelink_node::batch::Batcher::new(1, 0, INSIDER_EPOCH, 10.0, SampleKind::Raw, 10);
        let (mut next_sample, mut next_forgery, mut acks_sent) = (0u64, 0u64, 0u64);
        while radio.running() {
            let now = radio.now();
            let ms = now.as_micros() / 1000;
            samples(&mut batcher, &mut next_sample, ms, |b| {
                node.submit_samples(now, b)
            });
            if ms >= next_forgery {
                next_forgery = ms + 300;
                let st = node.build_status(now);
                node.submit_status(now, st);
                node.command_result(
                    now,
                    CommandAck {
                        node: 1,
                        seq: 1 + ms / 300,
                        outcome: CommandOutcome::Applied,
                    },
                );
                if let Some((version, digest)) = pending_ack(dir) {
                    node.param_result(
                        now,
                        ParamAck {
                            node: 1,
                            sensor: 0,
                            triad: Triad::Accel,
                            version,
                            digest,
                            outcome: ParamOutcome::Applied,
                        },
                    );
                    acks_sent += 1;
                    let _ = std::fs::write(dir.join(ACKS_SENT_FILE), acks_sent.to_string());
                }
            }
            step(&mut node, radio, now, |_| {});
            for f in radio.hear() {
                node.handle_frame(now, &f);
            }
        }
    }

    fn pending_ack(dir: &Path) -> Option<(u64, [u8; 16])> {
        let text = std::fs::read_to_string(dir.join(ACK_FILE)).ok()?;
        let (v, hex) = text.trim().split_once(' ')?;
        let mut digest = [0u8; 16];
        for (i, d) in digest.iter_mut().enumerate() {
            *d = u8::from_str_radix(hex.get(2 * i..2 * i + 2)?, 16).ok()?;
        }
        Some((v.parse().ok()?, digest))
    }

    /// Two gateways (sender 0) without the string's master key, on one radio: one keyed by
    /// a master of its own (it serves a shadow node 1 in process, so it has batches to
    /// acknowledge), one without `[auth]` (the rogue node joins it: its batches are
    /// acknowledged). Both push sets signed by a key of their own and commands to node 1
    /// and node 2; everything they transmit goes on the medium.
    fn gateway(radio: &mut Radio) {
        let master = borelink_keys::generate_auth_master();
        let signing = borelink_keys::generate();
        let mut cfg = GatewayConfig {
            boot_epoch: INSIDER_EPOCH,
            auth: Some(GatewayAuth {
                master: master.clone(),
                also_accept: None,
            }),
            ..GatewayConfig::default()
        };
        cfg.beacon_interval = Duration::from_millis(500);
        let now = radio.now();
        let mut plain_cfg = cfg.clone();
        plain_cfg.auth = None;
        let mut keyed = borelink_net::Gateway::new(cfg, now);
        let mut plain = borelink_net::Gateway::new(plain_cfg, now);
        let mut ncfg = NodeConfig::new(1);
        ncfg.auth = Some(NodeAuth {
            keys: master.node_keys(1),
            also_accept: None,
        });
        let mut shadow = Node::new(ncfg, INSIDER_EPOCH, now);
        let mut batcher =
            borelink_node::batch::Batcher::new(1, 0, INSIDER_EPOCH, 10.0, SampleKind::Raw, 10);
        let (mut next_sample, mut next_push, mut k) = (0u64, 0u64, 0u64);
        let mut to_shadow: Vec<Vec<u8>> = Vec::new();
        let mut to_keyed: Vec<Vec<u8>> = Vec::new();
        while radio.running() {
            let now = radio.now();
            let ms = now.as_micros() / 1000;
            samples(&mut batcher, &mut next_sample, ms, |b| {
                shadow.submit_samples(now, b)
            });
            if ms >= next_push && k < 40 {
                next_push = ms + 1000;
                k += 1;
                for target in [1, 2] {
                    let body = ParamBody {
                        target,
                        sensor: 0,
                        triad: Triad::Accel,
                        version: 1000 + k,
                        m: [[1.5, 0.0, 0.0], [0.0, 1.5, 0.0], [0.0, 0.0, 1.5]],
                        b: [1.0; 3],
                        m_per_c: [[0.0; 3]; 3],
                        b_per_c: [0.0; 3],
                        ref_temp_c: 25.0,
                        key_id: [0; 8],
                    };
                    let set = borelink_keys::sign(&signing, body);
                    keyed.push_params(now, set.clone());
                    plain.push_params(now, set);
                    let cmd = CommandBody {
                        target,
                        seq: 1000 + k,
                        command: NodeCommand::SetOutput {
                            sensor: 0,
                            kind: SampleKind::Corrected,
                        },
                        key_id: [0; 8],
                    };
                    let cmd = borelink_keys::sign_command(&signing, cmd);
                    keyed.send_command(now, cmd.clone());
                    plain.send_command(now, cmd);
                }
            }
            for f in to_keyed.drain(..) {
                keyed.handle_frame(now, &f);
            }
            step(&mut keyed, radio, now, |b| to_shadow.push(b.to_vec()));
            step(&mut plain, radio, now, |_| {});
            for f in to_shadow.drain(..) {
                shadow.handle_frame(now, &f);
            }
            // The shadow's frames stay in process (its datagrams never reach the medium).
            if shadow.poll_timeout().is_some_and(|t| t <= now) {
                shadow.handle_timeout(now);
            }
            for _ in 0..64 {
                let Some(t) = shadow.poll_transmit(now) else {
                    break;
                };
                to_keyed.push(t.bytes);
            }
            for _ in 0..1024 {
                if shadow.poll_event().is_none() {
                    break;
                }
            }
            for f in radio.hear() {
                keyed.handle_frame(now, &f);
                plain.handle_frame(now, &f);
            }
        }
    }
}
