//! A node runtime against an in-test gateway (`borelink_net::Gateway` driven over loopback
//! UDP): samples are delivered, a signed push is applied and persisted, bad pushes are
//! rejected with the old set kept, and after a restart the set is still active and the boot
//! epoch has advanced. The node's UDP link packs frames that are ready together (after the
//! gateway stalls) into shared datagrams, which the gateway splits back into frames.
//! Signed commands switch a sensor's output kind; replays and strangers are refused.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use borelink_keys::SigningKey;
use borelink_net::{
    CommandId, CommandState, Gateway, GatewayConfig, GatewayEvent, Instant, PushId, PushState,
};
use borelink_node::{NodeConfig, NodeHandle, NodeRuntime};
use borelink_proto::{
    CommandBody, CommandOutcome, NodeCommand, ParamBody, ParamOutcome, ParamSet, RejectReason,
    SampleKind, SignedCommand, Triad,
};
use tokio::net::UdpSocket;
use tokio::sync::oneshot;

struct TestGateway {
    gw: Gateway,
    sock: UdpSocket,
    node_addr: SocketAddr,
    origin: tokio::time::Instant,
    events: Vec<GatewayEvent>,
    /// Datagrams received, the frames they carried, and the most frames in one.
    datagrams: u64,
    frames: u64,
    most_frames: u64,
}

impl TestGateway {
    fn new(gw: Gateway, sock: UdpSocket, node_addr: SocketAddr) -> Self {
        TestGateway {
            gw,
            sock,
            node_addr,
            origin: tokio::time::Instant::now(),
            events: Vec::new(),
            datagrams: 0,
            frames: 0,
            most_frames: 0,
        }
    }

    /// One datagram: each of its frames goes to the machine.
    fn take(&mut self, datagram: &[u8]) {
        let now = self.now();
        let mut n = 0;
        for f in borelink_link::split_datagram(datagram) {
            self.gw.handle_frame(now, f);
            n += 1;
        }
        self.datagrams += 1;
        self.frames += n;
        self.most_frames = self.most_frames.max(n);
    }

    fn now(&self) -> Instant {
        Instant::from_micros(self.origin.elapsed().as_micros() as u64)
    }

    /// Drives the gateway machine until `done` holds for an event seen so far, or `limit`.
    async fn drive_until(
        &mut self,
        limit: Duration,
        mut done: impl FnMut(&[GatewayEvent]) -> bool,
    ) -> bool {
        let end = tokio::time::Instant::now() + limit;
        let mut buf = vec![0u8; 65_536];
        loop {
            let now = self.now();
            while let Some(t) = self.gw.poll_transmit(now) {
                self.sock.send_to(&t.bytes, self.node_addr).await.unwrap();
            }
            while let Some(ev) = self.gw.poll_event() {
                self.events.push(ev);
            }
            if done(&self.events) {
                return true;
            }
            if tokio::time::Instant::now() >= end {
                return false;
            }
            let wake = self
                .gw
                .poll_timeout()
                .map(|t| self.origin + Duration::from_micros(t.as_micros()))
                .unwrap_or(end)
                .min(end);
            tokio::select! {
                r = self.sock.recv_from(&mut buf) => {
                    let (n, _) = r.unwrap();
                    self.take(&buf[..n]);
                    // The rest of a burst before transmitting, as the daemons do (one
                    // link ack then covers it).
                    for _ in 0..64 {
                        let Ok((n, _)) = self.sock.try_recv_from(&mut buf) else {
                            break;
                        };
                        self.take(&buf[..n]);
                    }
                }
                _ = tokio::time::sleep_until(wake) => {
                    let now = self.now();
                    if self.gw.poll_timeout().is_some_and(|t| t <= now) {
                        self.gw.handle_timeout(now);
                    }
                }
            }
        }
    }

    /// Drives until the node's (id 4) first samples are delivered.
    async fn until_samples(&mut self) {
        let delivered = self
            .drive_until(Duration::from_secs(20), |evs| {
                evs.iter()
                    .any(|e| matches!(e, GatewayEvent::Delivered(b) if b.origin == 4))
            })
            .await;
        assert!(delivered, "no samples delivered: {:?}", self.events);
    }

    async fn push(&mut self, set: ParamSet) -> PushState {
        let now = self.now();
        let id = self.gw.push_params(now, set);
        let ok = self
            .drive_until(Duration::from_secs(20), |evs| acked(evs, id).is_some())
            .await;
        assert!(ok, "push {id:?} not acknowledged in time");
        acked(&self.events, id).unwrap()
    }
}

impl TestGateway {
    async fn command(&mut self, cmd: SignedCommand) -> CommandOutcome {
        let now = self.now();
        let id = self.gw.send_command(now, cmd);
        let ok = self
            .drive_until(Duration::from_secs(20), |evs| {
                command_acked(evs, id).is_some()
            })
            .await;
        assert!(ok, "command {id:?} not acknowledged in time");
        match command_acked(&self.events, id) {
            Some(CommandState::Acknowledged(ack)) => ack.outcome,
            other => panic!("{other:?}"),
        }
    }

    /// Drives until a batch of node 4 of `kind` starting at or after `from_seq` arrives;
    /// returns its first seq.
    async fn until_kind(&mut self, kind: SampleKind, epoch: u32) -> u32 {
        let start = self.events.len();
        let ok = self
            .drive_until(Duration::from_secs(20), |evs| {
                evs[start..].iter().any(|e| {
                    matches!(e, GatewayEvent::Delivered(b)
                        if b.origin == 4 && b.boot_epoch == epoch && b.kind == kind)
                })
            })
            .await;
        assert!(ok, "no {kind:?} batch");
        self.events[start..]
            .iter()
            .find_map(|e| match e {
                GatewayEvent::Delivered(b)
                    if b.origin == 4 && b.boot_epoch == epoch && b.kind == kind =>
                {
                    Some(b.first_seq)
                }
                _ => None,
            })
            .unwrap()
    }
}

fn command_acked(evs: &[GatewayEvent], id: CommandId) -> Option<CommandState> {
    evs.iter().rev().find_map(|e| match e {
        GatewayEvent::CommandUpdate { id: i, state } if *i == id && !state.is_pending() => {
            Some(state.clone())
        }
        _ => None,
    })
}

fn set_output(seq: u64, sensor: u8, kind: SampleKind) -> CommandBody {
    CommandBody {
        target: 4,
        seq,
        command: NodeCommand::SetOutput { sensor, kind },
        key_id: [0; 8],
    }
}

fn acked(evs: &[GatewayEvent], id: PushId) -> Option<PushState> {
    evs.iter().rev().find_map(|e| match e {
        GatewayEvent::PushUpdate { id: i, state } if *i == id => match state {
            PushState::Pending { .. } => None,
            s => Some(s.clone()),
        },
        _ => None,
    })
}

fn outcome(state: &PushState) -> ParamOutcome {
    match state {
        PushState::Acknowledged(ack) => ack.outcome,
        other => panic!("push not acknowledged: {other:?}"),
    }
}

fn body(version: u64) -> ParamBody {
    ParamBody {
        target: 4,
        sensor: 0,
        triad: Triad::Accel,
        version,
        m: [[1.02, 0.01, 0.0], [0.0, 0.98, 0.0], [0.0, 0.0, 1.01]],
        b: [0.3, -0.2, 0.4],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.004, 0.0, 0.0],
        ref_temp_c: 25.0,
        key_id: [0; 8],
    }
}

/// The node's link binds port 0; the test gateway learns the bound address from the
/// runtime (`Running::link`), so no port is picked before it is bound.
fn any_port() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn node_config(dir: &Path, node_addr: SocketAddr, gw_addr: SocketAddr) -> NodeConfig {
    node_config_at(dir, node_addr, gw_addr, 50, "")
}

fn node_config_at(
    dir: &Path,
    node_addr: SocketAddr,
    gw_addr: SocketAddr,
    rate_hz: u32,
    protocol_extra: &str,
) -> NodeConfig {
    let text = format!(
        r#"
id = 4
data_dir = "{data}"
gateway_public_key = "{key}"
samples_per_frame = 5
status_interval_s = 1

[link]
kind = "udp"
bind = "{node_addr}"
peers = ["{gw_addr}"]

[protocol]
beacon_interval_s = 0.5
parent_timeout_s = 5
{protocol_extra}

[[sensor]]
kind = "simulated"
send = "corrected"
rate_hz = {rate_hz}
seed = 11
temperature = {{ kind = "constant", celsius = 30.0 }}
"#,
        data = dir.join("data").display(),
        key = dir.join("gateway.pub").display(),
    );
    NodeConfig::parse(&text).unwrap()
}

struct Running {
    handle: NodeHandle,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), borelink_node::NodeError>>,
    boot_epoch: u32,
    /// The address the node's link bound.
    link: SocketAddr,
}

async fn start(cfg: NodeConfig) -> Running {
    let node = NodeRuntime::start(cfg).await.unwrap();
    let handle = node.handle();
    let boot_epoch = node.boot_epoch();
    let link = node.local_addr().expect("a UDP link");
    let (stop, rx) = oneshot::channel();
    let task = tokio::spawn(node.run(async move {
        let _ = rx.await;
    }));
    Running {
        handle,
        stop,
        task,
        boot_epoch,
        link,
    }
}

async fn stop(r: Running) {
    r.stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(10), r.task)
        .await
        .expect("node did not stop")
        .unwrap()
        .unwrap();
}

/// The gateway's key (public half written to `dir/gateway.pub`), the test gateway's bound
/// socket and address, and the node's link address to configure (port 0).
async fn world(dir: &Path) -> (SigningKey, UdpSocket, SocketAddr, SocketAddr) {
    let key = SigningKey::from_bytes(&[5; 32]);
    borelink_keys::write_verifying_key(&dir.join("gateway.pub"), &key.verifying_key(), true)
        .unwrap();
    let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let gw_addr = sock.local_addr().unwrap();
    (key, sock, gw_addr, any_port())
}

fn tempdir() -> PathBuf {
    tempdir_named("push")
}

fn tempdir_named(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-node-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn push_applied_persisted_and_bad_pushes_rejected() {
    let dir = tempdir();
    let (key, sock, gw_addr, node_addr) = world(&dir).await;
    let mut cfg = node_config(&dir, node_addr, gw_addr);
    // A low condition-number limit: the node refuses above it and reports it in its status.
    cfg.max_condition_number = 1.5;
    let gw_cfg = GatewayConfig {
        beacon_interval: Duration::from_millis(500),
        ..GatewayConfig::default()
    };
    let node = start(cfg.clone()).await;
    let mut gw = TestGateway::new(Gateway::new(gw_cfg, Instant::ZERO), sock, node.link);
    assert_eq!(node.boot_epoch, 1);
    // The node joins and its samples arrive.
    gw.until_samples().await;

    // A good push is applied.
    let state = gw.push(borelink_keys::sign(&key, body(1))).await;
    assert_eq!(outcome(&state), ParamOutcome::Applied);
    assert_eq!(node.handle.snapshot().versions[0], (1, 0));

    // Bad pushes are rejected, the old set stays active.
    let mut singular = body(2);
    singular.m = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]];
    let state = gw.push(borelink_keys::sign(&key, singular)).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::Singular)
    );
    // Finite and perfectly conditioned, but no MEMS triad's calibration: the rule book's
    // plausibility bound.
    let mut tiny = body(2);
    tiny.m = [[1e-30, 0.0, 0.0], [0.0, 1e-30, 0.0], [0.0, 0.0, 1e-30]];
    let state = gw.push(borelink_keys::sign(&key, tiny)).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::Implausible)
    );
    // Condition number 1.9: plausible, but above this node's limit of 1.5.
    let mut steep = body(2);
    steep.m = [[1.9, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let state = gw.push(borelink_keys::sign(&key, steep)).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::IllConditioned)
    );
    let other = SigningKey::from_bytes(&[6; 32]);
    let state = gw.push(borelink_keys::sign(&other, body(3))).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::UnknownKey)
    );
    let mut tampered = borelink_keys::sign(&key, body(4));
    tampered.body.b[2] = 9.0;
    let state = gw.push(tampered).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::BadSignature)
    );
    // The store cannot be written (its temporary path is blocked): StorageFailed, old kept.
    let blocker = dir.join("data").join("node-state.json.tmp");
    std::fs::create_dir(&blocker).unwrap();
    let state = gw.push(borelink_keys::sign(&key, body(6))).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::StorageFailed)
    );
    std::fs::remove_dir(&blocker).unwrap();
    let state = gw.push(borelink_keys::sign(&key, body(1))).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Applied,
        "idempotent re-delivery"
    );
    let snap = node.handle.snapshot();
    assert_eq!(snap.versions[0], (1, 0));
    assert_eq!(snap.params_rejected, 6, "{snap:?}");

    // Corrected batches carry the active version once applied.
    let ok = gw
        .drive_until(Duration::from_secs(20), |evs| {
            evs.iter().any(|e| {
                matches!(e, GatewayEvent::Delivered(b)
                    if b.kind == SampleKind::Corrected && b.accel_params_version == 1)
            })
        })
        .await;
    assert!(ok, "no corrected batch with version 1");
    // Status reports carry the corrected reading, the active versions and the node's limit.
    let ok = gw
        .drive_until(Duration::from_secs(20), |evs| {
            evs.iter().any(|e| {
                matches!(e, GatewayEvent::Status(s)
                    if s.node == 4 && s.max_condition_number == 1.5
                        && s.sensors.first().is_some_and(|x|
                            x.accel_params_version == 1 && x.corrected.is_some()))
            })
        })
        .await;
    assert!(
        ok,
        "no status with a corrected reading and the node's limit"
    );
    stop(node).await;

    // Restart: still active, epoch incremented, new samples in the new epoch (on the
    // link's new port).
    let node = start(cfg).await;
    gw.node_addr = node.link;
    assert_eq!(node.boot_epoch, 2);
    assert_eq!(node.handle.snapshot().versions[0], (1, 0));
    let ok = gw
        .drive_until(Duration::from_secs(20), |evs| {
            evs.iter().any(|e| {
                matches!(e, GatewayEvent::Delivered(b)
                    if b.boot_epoch == 2 && b.accel_params_version == 1)
            })
        })
        .await;
    assert!(ok, "no samples from epoch 2");
    // Versions keep increasing across the restart: a newer set applies, an older one (not
    // seen before, so the machine asks the runtime) is stale.
    let state = gw.push(borelink_keys::sign(&key, body(5))).await;
    assert_eq!(outcome(&state), ParamOutcome::Applied);
    let mut older = body(3);
    older.b[0] = 0.0;
    let state = gw.push(borelink_keys::sign(&key, older)).await;
    assert_eq!(
        outcome(&state),
        ParamOutcome::Rejected(RejectReason::StaleVersion)
    );
    assert_eq!(node.handle.snapshot().versions[0], (5, 0));
    stop(node).await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_ready_together_share_a_datagram() {
    let dir = tempdir_named("pack");
    let (_key, sock, gw_addr, node_addr) = world(&dir).await;
    // 250 Hz in 5-sample frames that the resend ring may not merge: 50 frames/s.
    let cfg = node_config_at(&dir, node_addr, gw_addr, 250, "max_batch_samples = 5");
    let gw_cfg = GatewayConfig {
        beacon_interval: Duration::from_millis(500),
        e2e_ack_interval: Duration::from_millis(200),
        ..GatewayConfig::default()
    };
    let node = start(cfg).await;
    let mut gw = TestGateway::new(Gateway::new(gw_cfg, Instant::ZERO), sock, node.link);
    gw.until_samples().await;
    // The gateway stalls for a second: the node's end-to-end window fills and some 50
    // batches wait in its ring. The next end-to-end ack releases a window's worth at
    // once, and those frames leave together.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let before = gw.events.len();
    gw.drive_until(Duration::from_secs(2), |_| false).await;
    eprintln!(
        "{} frames in {} datagrams, at most {} in one",
        gw.frames, gw.datagrams, gw.most_frames
    );
    assert!(
        gw.most_frames >= 4,
        "no datagram carried several frames: {} frames in {} datagrams",
        gw.frames,
        gw.datagrams
    );
    assert!(gw.frames > gw.datagrams);
    // Every frame of a packed datagram decodes (none counted corrupt) and samples flow.
    assert_eq!(gw.gw.stats().dropped.corrupt, 0, "{:?}", gw.gw.stats());
    assert!(gw.events[before..]
        .iter()
        .any(|e| matches!(e, GatewayEvent::Delivered(b) if b.origin == 4)));
    stop(node).await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_switch_the_output_and_replays_and_strangers_are_refused() {
    let dir = tempdir_named("command");
    let (key, sock, gw_addr, node_addr) = world(&dir).await;
    let cfg = node_config(&dir, node_addr, gw_addr);
    let gw_cfg = GatewayConfig {
        beacon_interval: Duration::from_millis(500),
        ..GatewayConfig::default()
    };
    let node = start(cfg.clone()).await;
    let mut gw = TestGateway::new(Gateway::new(gw_cfg, Instant::ZERO), sock, node.link);
    gw.until_samples().await;
    assert_eq!(node.handle.snapshot().outputs, vec![SampleKind::Corrected]);

    // Switch to raw: applied, the batches become raw; no batch mixes kinds (each batch
    // carries one kind, and the stream stays gapless: checked by the gateway machine).
    let to_raw = borelink_keys::sign_command(&key, set_output(10, 0, SampleKind::Raw));
    assert_eq!(gw.command(to_raw.clone()).await, CommandOutcome::Applied);
    assert_eq!(node.handle.snapshot().outputs, vec![SampleKind::Raw]);
    let first_raw = gw.until_kind(SampleKind::Raw, 1).await;
    // Every corrected batch delivered ends before the first raw one starts.
    let last_corrected_end = gw
        .events
        .iter()
        .filter_map(|e| match e {
            GatewayEvent::Delivered(b) if b.kind == SampleKind::Corrected => {
                Some(b.first_seq + b.samples.0.len() as u32)
            }
            _ => None,
        })
        .max()
        .unwrap();
    assert!(
        last_corrected_end <= first_raw,
        "{last_corrected_end} > {first_raw}"
    );

    // A replay of an older seq (another body, so the machine hands it over): stale.
    let old = borelink_keys::sign_command(&key, set_output(9, 0, SampleKind::Corrected));
    assert_eq!(
        gw.command(old).await,
        CommandOutcome::Rejected(RejectReason::StaleVersion)
    );
    // A stranger's key, a tampered command, an unknown sensor: refused, nothing changes.
    let stranger = SigningKey::from_bytes(&[6; 32]);
    let foreign = borelink_keys::sign_command(&stranger, set_output(11, 0, SampleKind::Corrected));
    assert_eq!(
        gw.command(foreign).await,
        CommandOutcome::Rejected(RejectReason::UnknownKey)
    );
    let mut tampered = borelink_keys::sign_command(&key, set_output(12, 0, SampleKind::Raw));
    tampered.body.command = NodeCommand::SetOutput {
        sensor: 0,
        kind: SampleKind::Corrected,
    };
    assert_eq!(
        gw.command(tampered).await,
        CommandOutcome::Rejected(RejectReason::BadSignature)
    );
    let unknown = borelink_keys::sign_command(&key, set_output(13, 3, SampleKind::Corrected));
    assert_eq!(
        gw.command(unknown).await,
        CommandOutcome::Rejected(RejectReason::UnknownSensor)
    );
    let snap = node.handle.snapshot();
    assert_eq!(snap.outputs, vec![SampleKind::Raw]);
    assert_eq!((snap.commands_applied, snap.commands_rejected), (1, 4));

    // Back to corrected.
    let back = borelink_keys::sign_command(&key, set_output(14, 0, SampleKind::Corrected));
    assert_eq!(gw.command(back).await, CommandOutcome::Applied);
    gw.until_kind(SampleKind::Corrected, 1).await;
    stop(node).await;

    // After a restart: the configured mode again, and the last seq is still remembered, so
    // the captured command replayed (the machine's memory is gone) is stale.
    let node = start(cfg).await;
    gw.node_addr = node.link;
    assert_eq!(node.boot_epoch, 2);
    assert_eq!(node.handle.snapshot().outputs, vec![SampleKind::Corrected]);
    assert_eq!(
        gw.command(to_raw).await,
        CommandOutcome::Rejected(RejectReason::StaleVersion)
    );
    gw.until_kind(SampleKind::Corrected, 2).await;
    assert_eq!(node.handle.snapshot().outputs, vec![SampleKind::Corrected]);
    stop(node).await;
    let _ = std::fs::remove_dir_all(&dir);
}
