//! Shared loopback harness of the `relay_bench` and `hop_latency` examples: a realistic
//! still-sensor batch generator, real `borelink_net::{Node, Gateway}` machines driven on
//! non-blocking loopback UDP sockets in bench threads (the origin and the gateway; each
//! wake-up handles every datagram waiting, up to [`RX_BURST`], before transmitting), `borelink
//! node` daemon processes (config rendering, spawning, a Drop guard that stops them, CPU
//! accounting from `/proc`), and percentile statistics.
#![allow(dead_code)]

pub mod lean;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use borelink_link::DEFAULT_PACK_BYTES;
use borelink_link::{split_datagram, Packer};
use borelink_net::{Gateway, GatewayConfig, GatewayEvent, GatewayStats, Node, NodeConfig};
use borelink_net::{NeighborInfo, NodeStats, Transmit};
use borelink_proto::{Message, NodeId, QuantSample, SampleBatch, SampleKind, Samples};

/// Samples per batch: the real frame size the issue asks for (a 10-sample batch).
pub const SAMPLES_PER_BATCH: usize = 10;
/// Link bit rate given to every machine and daemon: 1 Gbit/s, so that no bit-rate-derived
/// timer or queue bound (ack delay, RTO floor, queue air-time cap) is the limit.
pub const FAST_BPS: u32 = 1_000_000_000;

/// Deterministic still sensor in wire counts: gravity on z, 1 mg rms accel noise
/// (19.6 counts), 0.03 deg/s rms gyro noise (6 counts), 41.37 °C (the proto bench's "still").
/// The noise is drawn once into a table of [`NOISE_TABLE`] samples that batches cycle
/// through: the frames code exactly as freshly drawn noise would (same distribution, same
/// sizes), but a saturating origin does not spend its CPU (which it shares with the relay
/// under test) on `ln`/`cos` for every value.
pub struct StillSensor {
    table: Vec<QuantSample>,
    cursor: usize,
    pub next_seq: u32,
    origin: NodeId,
}

/// Samples in a [`StillSensor`]'s noise table (a prime, so batches of 10 do not repeat
/// in step with it).
pub const NOISE_TABLE: usize = 4099;

/// xorshift64* uniform in (0, 1].
fn uniform(state: &mut u64) -> f64 {
    *state ^= *state >> 12;
    *state ^= *state << 25;
    *state ^= *state >> 27;
    let x = state.wrapping_mul(0x2545_F491_4F6C_DD1D);
    ((x >> 11) as f64 + 1.0) / (1u64 << 53) as f64
}

/// Standard normal (Box-Muller).
fn gauss(state: &mut u64) -> f64 {
    let (u1, u2) = (uniform(state), uniform(state));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl StillSensor {
    pub fn new(origin: NodeId, seed: u64) -> Self {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let table = (0..NOISE_TABLE)
            .map(|_| {
                let mut n = |rms: f64| (rms * gauss(&mut state)).round() as i32;
                QuantSample {
                    accel: [n(19.6), n(19.6), 19_613 + n(19.6)],
                    gyro: [n(6.0), n(6.0), n(6.0)],
                    temp: 4137,
                }
            })
            .collect();
        StillSensor {
            table,
            cursor: 0,
            next_seq: 0,
            origin,
        }
    }

    /// The next 10-sample batch (boot epoch 1, sample rate 1 kHz nominal).
    pub fn batch(&mut self, timestamp_ms: u64) -> SampleBatch {
        let samples = (0..SAMPLES_PER_BATCH)
            .map(|_| {
                let s = self.table[self.cursor];
                self.cursor = (self.cursor + 1) % self.table.len();
                s
            })
            .collect();
        let b = SampleBatch {
            origin: self.origin,
            sensor: 0,
            boot_epoch: 1,
            first_seq: self.next_seq,
            timestamp_ms,
            rate_hz: 1000,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(samples),
        };
        self.next_seq = self.next_seq.wrapping_add(SAMPLES_PER_BATCH as u32);
        b
    }
}

/// The datagram a relay would receive for `batch` (unicast from `sender` to `receiver`).
pub fn frame_bytes(batch: SampleBatch, sender: NodeId, receiver: NodeId, seq: u16) -> Vec<u8> {
    let f =
        borelink_net::internals::wire::frame(sender, Some(receiver), seq, Message::Samples(batch));
    borelink_net::internals::wire::encode(&f).expect("a 10-sample batch always encodes")
}

/// `q`-quantile (0..=1) of `xs` by nearest rank; `None` when empty.
pub fn quantile(xs: &[Duration], q: f64) -> Option<Duration> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_unstable();
    let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

pub fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// State shared between the bench's machine threads and its main thread.
#[derive(Default)]
pub struct Shared {
    pub stop: AtomicBool,
    /// Samples of the tracked origin delivered by the gateway (deduplicated, in order).
    pub delivered: AtomicU64,
    /// Samples of every other origin (the relays' own minimal sensors).
    pub delivered_other: AtomicU64,
    /// Samples the origin has submitted to its machine so far.
    pub submitted: AtomicU64,
    /// The origin's end-to-end congestion window (batches), as last seen.
    pub cwnd: AtomicU64,
    /// Datagrams the gateway received from its peers, and the frames they carried.
    pub datagrams_in: AtomicU64,
    pub frames_in: AtomicU64,
    pub latency: Mutex<LatencyBook>,
}

/// Batch completion instants at the origin, matched with delivery at the gateway.
#[derive(Default)]
pub struct LatencyBook {
    pub recording: bool,
    pending: BTreeMap<u32, Instant>,
    pub samples: Vec<Duration>,
}

impl LatencyBook {
    fn submitted(&mut self, first_seq: u32, at: Instant) {
        if self.recording {
            self.pending.insert(first_seq, at);
        }
    }

    fn delivered(&mut self, first_seq: u32, n: u32, at: Instant) {
        let end = first_seq.saturating_add(n);
        let keys: Vec<u32> = self
            .pending
            .range(first_seq..end)
            .map(|(k, _)| *k)
            .collect();
        for k in keys {
            if let Some(t) = self.pending.remove(&k) {
                self.samples.push(at.saturating_duration_since(t));
            }
        }
    }

    /// Batches submitted while recording and never delivered.
    pub fn undelivered(&self) -> usize {
        self.pending.len()
    }
}

/// How the bench origin offers load.
#[derive(Clone, Copy, Debug)]
pub enum Load {
    /// Keep this many own samples unacknowledged in the origin's ring (far more than the
    /// congestion window lets into the network): the protocol decides the rate.
    Saturate { backlog_samples: u64 },
    /// One batch every `interval`, each timed from completion to delivery.
    Periodic { interval: Duration },
}

fn machine_now(t0: Instant) -> borelink_net::Instant {
    borelink_net::Instant::from_micros(t0.elapsed().as_micros() as u64)
}

/// Transmits everything `poll` yields as the daemons' UDP link does: frames ready together
/// packed into datagrams of at most `pack_bytes` (0 = one frame per datagram), each sent to
/// every peer.
fn transmit_all(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    pack_bytes: usize,
    mut poll: impl FnMut() -> Option<Transmit>,
) {
    let mut packer = Packer::new(pack_bytes);
    while let Some(t) = poll() {
        if let Some(batch) = packer.push(t.bytes) {
            send_datagram(sock, peers, &batch);
        }
    }
    if let Some(batch) = packer.take() {
        send_datagram(sock, peers, &batch);
    }
}

fn send_datagram(sock: &UdpSocket, peers: &[SocketAddr], frames: &[Vec<u8>]) {
    let joined;
    let bytes = match frames {
        [one] => one.as_slice(),
        many => {
            joined = many.concat();
            joined.as_slice()
        }
    };
    for p in peers {
        // Refusals (a peer not up yet) are the medium's business, like a lost frame.
        let _ = sock.send_to(bytes, p);
    }
}

/// Hands every frame of one datagram to `handle` (empty frames skipped).
fn each_frame(datagram: &[u8], mut handle: impl FnMut(&[u8])) {
    for f in split_datagram(datagram) {
        if f != [0] {
            handle(f);
        }
    }
}

/// Most datagrams handled per wake-up before the machine transmits (like the daemon's
/// `RX_BURST`): a burst is acknowledged with one link ack instead of one ack per frame.
pub const RX_BURST: usize = 64;

/// One datagram from a listed peer if one is waiting (the socket is non-blocking).
fn try_recv_listed(sock: &UdpSocket, peers: &[SocketAddr], buf: &mut [u8]) -> Option<usize> {
    // Bounded: unlisted senders are skipped, at most a burst of them.
    for _ in 0..RX_BURST {
        match sock.recv_from(buf) {
            Ok((n, from)) if peers.contains(&from) => return Some(n),
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return None,
            // ICMP-reported refusals (a peer not up yet) and the like: skip.
            Err(_) => continue,
        }
    }
    None
}

/// Waits up to `timeout` for a datagram from a listed peer, then hands it and every other
/// one already waiting (up to [`RX_BURST`]) to `handle`: a wake-up handles the whole burst
/// before the caller transmits.
fn recv_burst(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    buf: &mut [u8],
    timeout: Duration,
    mut handle: impl FnMut(&[u8]),
) {
    let Some(n) = recv_listed(sock, peers, buf, timeout) else {
        return;
    };
    handle(&buf[..n]);
    for _ in 0..RX_BURST {
        let Some(n) = try_recv_listed(sock, peers, buf) else {
            break;
        };
        handle(&buf[..n]);
    }
}

/// Waits for one datagram from a listed peer until `timeout` (µs resolution, `ppoll`);
/// `None` on timeout. The socket must be non-blocking.
fn recv_listed(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    buf: &mut [u8],
    timeout: Duration,
) -> Option<usize> {
    if let Some(n) = try_recv_listed(sock, peers, buf) {
        return Some(n);
    }
    use std::os::fd::AsRawFd;
    let mut pfd = libc::pollfd {
        fd: sock.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let t = timeout.max(Duration::from_micros(20));
    let ts = libc::timespec {
        tv_sec: t.as_secs() as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd for the call's duration, a valid timespec, no signal mask.
    let ready = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if ready > 0 {
        try_recv_listed(sock, peers, buf)
    } else {
        None
    }
}

fn wait_for(deadline: Option<borelink_net::Instant>, now: borelink_net::Instant) -> Duration {
    let cap = Duration::from_millis(5);
    match deadline {
        Some(d) => Duration::from_micros(d.as_micros().saturating_sub(now.as_micros())).min(cap),
        None => cap,
    }
}

/// Runs a string-node machine (the bench's origin) on `sock` until `shared.stop`.
pub fn spawn_origin(
    sock: UdpSocket,
    peers: Vec<SocketAddr>,
    pack_bytes: usize,
    cfg: NodeConfig,
    load: Load,
    shared: Arc<Shared>,
) -> JoinHandle<OriginReport> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut sensor = StillSensor::new(cfg.id, u64::from(cfg.id));
        let mut node = Node::new(cfg, 1, machine_now(t0));
        // Waits are `ppoll`s; reads never block (a burst is drained per wake-up).
        let _ = sock.set_nonblocking(true);
        let mut next_submit = Instant::now();
        let mut buf = vec![0u8; 65_536];
        while !shared.stop.load(Ordering::Relaxed) {
            let joined = node.parent().is_some();
            match load {
                Load::Saturate { backlog_samples } if joined => {
                    while node.unacked_samples() + SAMPLES_PER_BATCH as u64 <= backlog_samples {
                        let now = machine_now(t0);
                        node.submit_samples(now, sensor.batch(now.as_micros() / 1000));
                        shared
                            .submitted
                            .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                    }
                }
                Load::Periodic { interval } if joined && Instant::now() >= next_submit => {
                    let now = machine_now(t0);
                    let b = sensor.batch(now.as_micros() / 1000);
                    if let Ok(mut book) = shared.latency.lock() {
                        book.submitted(b.first_seq, Instant::now());
                    }
                    node.submit_samples(now, b);
                    shared
                        .submitted
                        .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                    next_submit += interval;
                    if next_submit < Instant::now() {
                        next_submit = Instant::now() + interval;
                    }
                }
                _ => {}
            }
            let now = machine_now(t0);
            transmit_all(&sock, &peers, pack_bytes, || node.poll_transmit(now));
            while node.poll_event().is_some() {}
            shared
                .cwnd
                .store(node.e2e_window().0 as u64, Ordering::Relaxed);
            let mut wait = wait_for(node.poll_timeout(), machine_now(t0));
            if let Load::Periodic { .. } = load {
                wait = wait.min(next_submit.saturating_duration_since(Instant::now()));
            }
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                each_frame(d, |f| node.handle_frame(machine_now(t0), f));
            });
            let now = machine_now(t0);
            if node.poll_timeout().is_some_and(|t| t <= now) {
                node.handle_timeout(now);
            }
        }
        OriginReport {
            stats: node.stats(),
            neighbors: node.neighbors(),
            cwnd: node.e2e_window(),
        }
    })
}

/// What the origin machine reports when it stops.
pub struct OriginReport {
    pub stats: NodeStats,
    pub neighbors: Vec<NeighborInfo>,
    /// End-to-end congestion window (batches) and batches in the network.
    pub cwnd: (f64, usize),
}

/// Runs the gateway machine on `sock` until `shared.stop`, counting the samples of `track`.
pub fn spawn_gateway(
    sock: UdpSocket,
    peers: Vec<SocketAddr>,
    pack_bytes: usize,
    cfg: GatewayConfig,
    track: NodeId,
    shared: Arc<Shared>,
) -> JoinHandle<GatewayStats> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut gw = Gateway::new(cfg, machine_now(t0));
        let _ = sock.set_nonblocking(true);
        let mut buf = vec![0u8; 65_536];
        while !shared.stop.load(Ordering::Relaxed) {
            let now = machine_now(t0);
            transmit_all(&sock, &peers, pack_bytes, || gw.poll_transmit(now));
            let wait = wait_for(gw.poll_timeout(), machine_now(t0));
            let mut heard = false;
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                heard = true;
                shared.datagrams_in.fetch_add(1, Ordering::Relaxed);
                each_frame(d, |f| {
                    shared.frames_in.fetch_add(1, Ordering::Relaxed);
                    gw.handle_frame(machine_now(t0), f);
                });
            });
            if heard {
                gateway_events(&mut gw, track, &shared);
            }
            let now = machine_now(t0);
            if gw.poll_timeout().is_some_and(|t| t <= now) {
                gw.handle_timeout(now);
                gateway_events(&mut gw, track, &shared);
            }
        }
        gw.stats()
    })
}

/// Counts delivered samples and times the tracked origin's batches (delivery instant: now,
/// right after the machine call that produced the events).
fn gateway_events(gw: &mut Gateway, track: NodeId, shared: &Shared) {
    let at = Instant::now();
    while let Some(ev) = gw.poll_event() {
        let GatewayEvent::Delivered(b) = ev else {
            continue;
        };
        let n = b.samples.0.len() as u32;
        if b.origin != track {
            shared
                .delivered_other
                .fetch_add(u64::from(n), Ordering::Relaxed);
            continue;
        }
        shared.delivered.fetch_add(u64::from(n), Ordering::Relaxed);
        if let Ok(mut book) = shared.latency.lock() {
            book.delivered(b.first_seq, n, at);
        }
    }
}

/// Machine config of the bench origin: fast link, every frame one 10-sample batch.
pub fn origin_config(id: NodeId) -> NodeConfig {
    let mut c = NodeConfig::new(id);
    c.link_bit_rate_bps = FAST_BPS;
    c.beacon_interval = borelink_net::Duration::from_secs(1);
    c.max_batch_samples = SAMPLES_PER_BATCH;
    c
}

/// Machine config of the bench gateway: fast link, 1 s beacons, `ack_interval` end-to-end
/// ack period (an ack goes out after an eighth of it once 256 new samples arrived).
pub fn gateway_config(ack_interval: Duration) -> GatewayConfig {
    GatewayConfig {
        link_bit_rate_bps: FAST_BPS,
        beacon_interval: borelink_net::Duration::from_secs(1),
        e2e_ack_interval: borelink_net::Duration::from_micros(ack_interval.as_micros() as u64),
        ..GatewayConfig::default()
    }
}

/// A loopback UDP port free right now (bound, then released for a daemon to bind).
pub fn free_port() -> std::io::Result<SocketAddr> {
    UdpSocket::bind("127.0.0.1:0")?.local_addr()
}

/// A loopback TCP port free right now (for a daemon's control socket).
pub fn free_tcp_port() -> std::io::Result<SocketAddr> {
    std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()
}

pub fn bind_loopback() -> std::io::Result<UdpSocket> {
    UdpSocket::bind("127.0.0.1:0")
}

/// One relay daemon's place in the chain.
#[derive(Clone, Debug)]
pub struct RelaySpec {
    pub id: NodeId,
    pub bind: SocketAddr,
    pub peers: Vec<SocketAddr>,
    pub control: SocketAddr,
    /// The link's `pack_bytes` (0 = one frame per datagram).
    pub pack_bytes: usize,
}

/// The TOML config of a relay daemon: fast link, 1 s beacons, one minimal simulated
/// sensor (1 Hz, so one 10-sample batch every 10 s; the config requires a sensor).
pub fn relay_config_toml(spec: &RelaySpec, data_dir: &Path) -> String {
    let key = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/examples/keys/gateway.pub");
    let peers: Vec<String> = spec.peers.iter().map(|p| format!("\"{p}\"")).collect();
    format!(
        "id = {id}\ndata_dir = \"{data}\"\ngateway_public_key = \"{key}\"\n\
         samples_per_frame = 10\nstatus_interval_s = 10\ncontrol = \"{control}\"\n\n\
         [link]\nkind = \"udp\"\nbind = \"{bind}\"\npeers = [{peers}]\npack_bytes = {pack}\n\n\
         [protocol]\nlink_bit_rate_bps = {bps}\nbeacon_interval_s = 1\n\n\
         [[sensor]]\nkind = \"simulated\"\nrate_hz = 1\nseed = {id}\n",
        id = spec.id,
        data = data_dir.display(),
        key = key.display(),
        control = spec.control,
        bind = spec.bind,
        peers = peers.join(", "),
        pack = spec.pack_bytes,
        bps = FAST_BPS,
    )
}

/// The `borelink` binary: `--bin PATH`, else `borelink` beside the directory of this
/// example (`target/release/examples/X` → `target/release/borelink`).
pub fn borelink_bin(arg: Option<PathBuf>) -> Result<PathBuf, String> {
    let p = match arg {
        Some(p) => p,
        None => std::env::current_exe()
            .map_err(|e| format!("current_exe: {e}"))?
            .parent()
            .and_then(Path::parent)
            .map(|d| d.join("borelink"))
            .ok_or("cannot locate the target directory")?,
    };
    if p.is_file() {
        Ok(p)
    } else {
        Err(format!(
            "{} not found: build it first (cargo build --release -p borelink) or pass --bin PATH",
            p.display()
        ))
    }
}

/// Child processes of the bench and their scratch directory. Dropping it sends SIGTERM to
/// every child, waits up to 3 s, kills what is left and removes the directory.
pub struct Children {
    pub dir: PathBuf,
    procs: Vec<(String, Child)>,
}

impl Children {
    pub fn new(tag: &str) -> std::io::Result<Self> {
        let dir = std::env::temp_dir().join(format!("{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(Children {
            dir,
            procs: Vec::new(),
        })
    }

    /// Starts `cmd` with stdout/stderr in `<dir>/<name>.log`; returns its pid.
    pub fn spawn(&mut self, name: &str, mut cmd: Command) -> std::io::Result<u32> {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log")))?;
        cmd.stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        let child = cmd.spawn()?;
        let pid = child.id();
        self.procs.push((name.to_string(), child));
        Ok(pid)
    }

    /// Starts a relay daemon from `spec`; returns its pid.
    pub fn spawn_relay(&mut self, bin: &Path, spec: &RelaySpec) -> std::io::Result<u32> {
        let name = format!("node-{}", spec.id);
        let cfg = self.dir.join(format!("{name}.toml"));
        std::fs::write(&cfg, relay_config_toml(spec, &self.dir.join(&name)))?;
        let mut cmd = Command::new(bin);
        cmd.arg("node").arg("--config").arg(&cfg);
        cmd.env("RUST_LOG", "info");
        self.spawn(&name, cmd)
    }

    /// An error naming the first child that exited, with the tail of its log.
    pub fn check_alive(&mut self) -> Result<(), String> {
        for (name, c) in &mut self.procs {
            if let Ok(Some(status)) = c.try_wait() {
                let log = std::fs::read_to_string(self.dir.join(format!("{name}.log")))
                    .unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(10).collect();
                let tail: Vec<&str> = tail.into_iter().rev().collect();
                return Err(format!("{name} exited ({status}):\n{}", tail.join("\n")));
            }
        }
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.procs {
            if let Ok(None) = c.try_wait() {
                // SAFETY: plain kill(2) on the pid of a child we spawned and have not reaped.
                unsafe {
                    libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for (_, c) in &mut self.procs {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        if std::env::var_os("BENCH_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// CPU time (user + system) a process used so far, from `/proc/<pid>/stat` (10 ms ticks).
pub fn cpu_time(pid: u32) -> Option<Duration> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as u64 } else { 100 };
    Some(Duration::from_micros(ticks * 1_000_000 / hz))
}

/// One reply line of a node's control socket (`status`, `help`, ...).
pub fn control(addr: SocketAddr, cmd: &str) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(1)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(1))).ok()?;
    s.write_all(format!("{cmd}\n").as_bytes()).ok()?;
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).ok()?;
    Some(line.trim_end().to_string())
}

/// Waits until `f` holds, polling every 20 ms, at most `limit`.
pub fn wait_until(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// The 1-minute load average, for the record.
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_is_nearest_rank() {
        let xs: Vec<Duration> = (1..=100).map(Duration::from_micros).collect();
        assert_eq!(quantile(&xs, 0.5), Some(Duration::from_micros(50)));
        assert_eq!(quantile(&xs, 0.99), Some(Duration::from_micros(99)));
        assert_eq!(quantile(&xs, 1.0), Some(Duration::from_micros(100)));
        assert_eq!(quantile(&xs, 0.0), Some(Duration::from_micros(1)));
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn still_batches_are_real_ten_sample_frames() {
        let mut s = StillSensor::new(2, 2);
        let b = s.batch(0);
        assert_eq!(b.samples.0.len(), SAMPLES_PER_BATCH);
        assert_eq!(s.next_seq, 10);
        let bytes = frame_bytes(b.clone(), 2, 1, 7);
        // A still 10-sample frame is ≈ 78 B (docs/PERFORMANCE.md, borelink-proto).
        assert!((60..100).contains(&bytes.len()), "{} B", bytes.len());
        let f = borelink_net::internals::wire::decode(&bytes).unwrap();
        assert_eq!(f.message, Message::Samples(b));
    }

    #[test]
    fn relay_config_parses_with_the_fast_link() {
        let spec = RelaySpec {
            id: 3,
            bind: "127.0.0.1:17001".parse().unwrap(),
            peers: vec![
                "127.0.0.1:17000".parse().unwrap(),
                "127.0.0.1:17002".parse().unwrap(),
            ],
            control: "127.0.0.1:17003".parse().unwrap(),
            pack_bytes: 900,
        };
        let text = relay_config_toml(&spec, Path::new("/tmp/relaybench-test"));
        let cfg = borelink_node::NodeConfig::parse(&text).unwrap();
        cfg.validate().unwrap();
        let net = cfg.net_config().unwrap();
        assert_eq!(net.id, 3);
        assert_eq!(net.link_bit_rate_bps, FAST_BPS);
        assert_eq!(cfg.sensors.len(), 1);
        match &cfg.link {
            borelink_link::LinkConfig::Udp(u) => assert_eq!(u.pack_bytes, 900),
            other => panic!("not udp: {other:?}"),
        }
    }

    /// The machines' receive path: a wait returns the first datagram from a listed peer,
    /// the burst drain returns the others without blocking (skipping unlisted senders),
    /// then `None` at once; an empty wait ends at its timeout.
    #[test]
    fn burst_drain_returns_waiting_datagrams_then_none_without_blocking() {
        let rx = bind_loopback().unwrap();
        rx.set_nonblocking(true).unwrap();
        let (peer, stranger) = (bind_loopback().unwrap(), bind_loopback().unwrap());
        let peers = vec![peer.local_addr().unwrap()];
        let to = rx.local_addr().unwrap();
        let mut buf = [0u8; 64];
        let t = Instant::now();
        assert_eq!(
            recv_listed(&rx, &peers, &mut buf, Duration::from_millis(30)),
            None
        );
        assert!(
            t.elapsed() >= Duration::from_millis(25),
            "{:?}",
            t.elapsed()
        );
        peer.send_to(&[1], to).unwrap();
        stranger.send_to(&[99], to).unwrap();
        peer.send_to(&[2, 2], to).unwrap();
        peer.send_to(&[3, 3, 3], to).unwrap();
        assert_eq!(
            recv_listed(&rx, &peers, &mut buf, Duration::from_secs(2)),
            Some(1)
        );
        let mut got = Vec::new();
        for _ in 0..200 {
            match try_recv_listed(&rx, &peers, &mut buf) {
                Some(n) => got.push(buf[..n].to_vec()),
                None if got.len() == 2 => break,
                // Loopback delivery is synchronous, but do not depend on it.
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        assert_eq!(got, vec![vec![2u8, 2], vec![3u8, 3, 3]]);
        // Nothing more will come: a blocking read would hang here.
        assert_eq!(try_recv_listed(&rx, &peers, &mut buf), None);
    }

    #[test]
    fn latency_book_matches_delivery_to_completion() {
        let mut book = LatencyBook::default();
        let t = Instant::now();
        book.submitted(0, t);
        book.recording = true;
        book.submitted(10, t);
        book.submitted(20, t);
        book.delivered(0, 20, t + Duration::from_micros(300));
        assert_eq!(book.samples, vec![Duration::from_micros(300)]);
        assert_eq!(book.undelivered(), 1);
    }

    /// The origin and gateway machines on loopback, directly in range (no daemon): the
    /// origin joins, delivers in order and every timed batch is matched.
    #[test]
    fn origin_and_gateway_machines_deliver_on_loopback() {
        let shared = Arc::new(Shared::default());
        shared.latency.lock().unwrap().recording = true;
        let (gs, os) = (bind_loopback().unwrap(), bind_loopback().unwrap());
        let (ga, oa) = (gs.local_addr().unwrap(), os.local_addr().unwrap());
        let g = spawn_gateway(
            gs,
            vec![oa],
            DEFAULT_PACK_BYTES,
            gateway_config(Duration::from_millis(20)),
            1,
            shared.clone(),
        );
        let load = Load::Periodic {
            interval: Duration::from_millis(5),
        };
        let o = spawn_origin(
            os,
            vec![ga],
            DEFAULT_PACK_BYTES,
            origin_config(1),
            load,
            shared.clone(),
        );
        let ok = wait_until(Duration::from_secs(10), || {
            shared.delivered.load(Ordering::Relaxed) >= 100
        });
        shared.stop.store(true, Ordering::Relaxed);
        let (gstats, ostats) = (g.join().unwrap(), o.join().unwrap().stats);
        assert!(ok, "delivered {}", shared.delivered.load(Ordering::Relaxed));
        assert!(gstats.samples_delivered >= 100);
        assert!(ostats.frames_sent >= 10);
        let book = shared.latency.lock().unwrap();
        assert!(book.samples.len() >= 10, "{} timed", book.samples.len());
        assert!(quantile(&book.samples, 0.5).unwrap() < Duration::from_secs(1));
    }
}
