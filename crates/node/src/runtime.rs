//! The node daemon loop (tokio): one task owns the `borelink_net::Node` machine, the
//! parameter store, the correction stage and the batchers; sensor tasks feed it samples, the
//! link feeds it frames, and it drives the machine per the contract in `borelink_net`
//! (`handle_frame` / `handle_timeout` at `poll_timeout` / `poll_transmit` until `None` /
//! `poll_event` until `None`).
//!
//! Start-up order: config → gateway key → store (refuse a corrupt one) → boot epoch
//! incremented and persisted → active sets installed in the correction stage → link opened →
//! sensors started → loop. Nothing is transmitted before the new epoch is on disk.
//! Shutdown (the future passed to [`NodeRuntime::run`] completes, e.g. SIGINT/SIGTERM):
//! partial batches are submitted, pending transmissions flushed, the store rewritten.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use borelink_imu::Sample;
use borelink_keys::VerifyingKey;
use borelink_link::Link;
use borelink_net::{Instant, NodeEvent};
use borelink_params::{CorrectionStage, NodeLimits, Reading, Validator, Verdict};
use borelink_proto::{
    CorrectedReading, NodeStatus, ParamAck, ParamOutcome, ParamSet, RejectReason, SampleBatch,
    SensorStatus, Triad,
};
use tokio::sync::mpsc;

use crate::batch::Batcher;
use crate::config::{ConfigError, NodeConfig};
use crate::sensors::{self, RigCommand, SensorSample};
use crate::store::{ParamStore, StoreError};

/// Errors that stop the daemon.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("gateway public key: {0}")]
    Key(#[from] borelink_keys::KeyError),
    #[error("parameter store: {0}")]
    Store(#[from] StoreError),
    #[error("link: {0}")]
    Link(#[from] borelink_link::LinkError),
    #[error(transparent)]
    Sensor(#[from] sensors::SensorError),
    #[error("control socket {addr}: {source}")]
    Control {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

/// The latest reading of one sensor, for status and the control socket.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorReading {
    pub raw: Sample,
    pub corrected: CorrectedReading,
    pub next_seq: u32,
    pub accel_params_version: u64,
    pub gyro_params_version: u64,
}

/// A view of the running node, shared with the control socket and tests.
#[derive(Clone, Debug, Default)]
pub struct Snapshot {
    pub node: u16,
    pub boot_epoch: u32,
    pub uptime_s: f64,
    pub sensors: Vec<Option<SensorReading>>,
    /// Active parameter version per sensor: (accel, gyro).
    pub versions: Vec<(u64, u64)>,
    pub parent: Option<u16>,
    pub params_applied: u64,
    pub params_rejected: u64,
    pub last_ack: Option<ParamAck>,
    pub samples_lost: u64,
    pub frames_dropped: u64,
    pub correction_fallbacks: u64,
}

/// Handle on a running node's state.
#[derive(Clone, Debug)]
pub struct NodeHandle {
    snapshot: Arc<Mutex<Snapshot>>,
    rigs: Arc<Vec<Option<mpsc::Sender<RigCommand>>>>,
}

impl NodeHandle {
    pub fn snapshot(&self) -> Snapshot {
        self.snapshot.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// The rig-command channel of a simulated sensor.
    pub fn rig(&self, sensor: usize) -> Option<&mpsc::Sender<RigCommand>> {
        self.rigs.get(sensor).and_then(|r| r.as_ref())
    }

    pub fn sensor_count(&self) -> usize {
        self.rigs.len()
    }
}

/// A started node: store opened, epoch persisted, link bound, sensors running.
pub struct NodeRuntime {
    cfg: NodeConfig,
    gateway_key: VerifyingKey,
    store: ParamStore,
    stage: CorrectionStage,
    batchers: Vec<Batcher>,
    net: borelink_net::Node,
    link: Link,
    tx: borelink_link::LinkSender,
    samples: mpsc::Receiver<SensorSample>,
    origin: tokio::time::Instant,
    handle: NodeHandle,
    control_addr: Option<SocketAddr>,
}

impl NodeRuntime {
    /// Starts a node from its config (see the module docs for the order of steps).
    pub async fn start(cfg: NodeConfig) -> Result<Self, NodeError> {
        cfg.validate()?;
        let gateway_key = borelink_keys::read_verifying_key(&cfg.gateway_public_key)?;
        let mut store = ParamStore::open(&cfg.data_dir, cfg.id)?;
        let boot_epoch = store.begin_boot()?;
        let mut stage = CorrectionStage::new(cfg.sensors.len());
        for set in store.all() {
            if let Err(e) = stage.install(&set.body) {
                // A stored set for a sensor the config no longer has, or one that no longer
                // inverts: keep it on disk, do not apply it.
                tracing::warn!(sensor = set.body.sensor, triad = ?set.body.triad, error = %e, "stored parameter set not applied");
            }
        }
        tracing::info!(node = cfg.id, boot_epoch, store = %store.path().display(), active_sets = store.all().count(), "node starting");
        let link = Link::open(&cfg.link).await?;
        let origin = tokio::time::Instant::now();
        let net = borelink_net::Node::new(cfg.net_config()?, boot_epoch, Instant::ZERO);
        let (tx, samples) = mpsc::channel(1024);
        let mut batchers = Vec::new();
        let mut rigs = Vec::new();
        for (i, s) in cfg.sensors.iter().enumerate() {
            let index = i as u8;
            batchers.push(Batcher::new(
                cfg.id,
                index,
                boot_epoch,
                sensors::nominal_rate_hz(&s.device),
                s.send.kind(),
                cfg.samples_per_frame,
            ));
            let schedule = crate::schedule::Schedule::new(s.schedule.clone(), s.repeat_s);
            rigs.push(sensors::spawn(index, &s.device, schedule, tx.clone())?);
        }
        let versions = (0..cfg.sensors.len())
            .map(|i| stage.versions(i as u8))
            .collect();
        let handle = NodeHandle {
            snapshot: Arc::new(Mutex::new(Snapshot {
                node: cfg.id,
                boot_epoch,
                sensors: vec![None; cfg.sensors.len()],
                versions,
                ..Snapshot::default()
            })),
            rigs: Arc::new(rigs),
        };
        let control_addr = match cfg.control {
            Some(addr) => Some(
                crate::control::spawn(addr, handle.clone())
                    .await
                    .map_err(|source| NodeError::Control { addr, source })?,
            ),
            None => None,
        };
        Ok(NodeRuntime {
            cfg,
            gateway_key,
            store,
            stage,
            batchers,
            net,
            tx: link.sender(),
            link,
            samples,
            origin,
            handle,
            control_addr,
        })
    }

    pub fn handle(&self) -> NodeHandle {
        self.handle.clone()
    }

    pub fn boot_epoch(&self) -> u32 {
        self.store.boot_epoch()
    }

    /// Address the link is bound to (UDP).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.link.local_addr()
    }

    /// Address the control socket is bound to, if configured.
    pub fn control_addr(&self) -> Option<SocketAddr> {
        self.control_addr
    }

    fn now(&self) -> Instant {
        Instant::from_micros(self.origin.elapsed().as_micros() as u64)
    }

    /// Runs the daemon loop until `shutdown` completes, then shuts down gracefully.
    pub async fn run(mut self, shutdown: impl Future<Output = ()>) -> Result<(), NodeError> {
        tokio::pin!(shutdown);
        let mut status_tick = tokio::time::interval(self.cfg.status_interval());
        status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            self.drive().await;
            let deadline = self
                .net
                .poll_timeout()
                .map(|t| self.origin + std::time::Duration::from_micros(t.as_micros()));
            tokio::select! {
                _ = &mut shutdown => break,
                r = self.link.recv() => match r {
                    Ok(bytes) => {
                        let now = self.now();
                        self.net.handle_frame(now, &bytes);
                        // Frames already waiting are handled before transmitting, so the
                        // machine acknowledges a burst with one link ack (ACK_EVERY) instead
                        // of one ack per frame; errors are left to the next `recv`.
                        for _ in 0..RX_BURST {
                            let Some(Ok(bytes)) = ready_now(self.link.recv()) else {
                                break;
                            };
                            let now = self.now();
                            self.net.handle_frame(now, &bytes);
                        }
                    }
                    Err(borelink_link::LinkError::Closed) => {
                        tracing::error!("link closed");
                        self.finish().await?;
                        return Err(NodeError::Link(borelink_link::LinkError::Closed));
                    }
                    Err(e) => tracing::warn!(error = %e, "link receive error"),
                },
                Some((sensor, sample)) = self.samples.recv() => self.on_sample(sensor, sample),
                _ = sleep_until_opt(deadline) => {
                    let now = self.now();
                    self.net.handle_timeout(now);
                }
                _ = status_tick.tick() => self.submit_status(),
            }
        }
        tracing::info!("shutting down");
        self.finish().await
    }

    async fn finish(&mut self) -> Result<(), NodeError> {
        let now = self.now();
        for b in &mut self.batchers {
            if let Some(batch) = b.flush() {
                self.net.submit_samples(now, batch);
            }
        }
        self.drive().await;
        self.store.flush()?;
        tracing::info!(
            boot_epoch = self.store.boot_epoch(),
            "state persisted; node stopped"
        );
        Ok(())
    }

    /// Transmits everything the machine has ready and handles its events.
    async fn drive(&mut self) {
        loop {
            let now = self.now();
            let mut progressed = false;
            // Frames ready together share datagrams on a packing UDP link; at most one
            // datagram's worth is held back while polling (a rate-limited link paces each).
            let mut packer = borelink_link::Packer::new(self.tx.pack_budget());
            while let Some(t) = self.net.poll_transmit(now) {
                progressed = true;
                if let Some(batch) = packer.push(t.bytes) {
                    send_logged(&self.tx, batch).await;
                }
            }
            if let Some(batch) = packer.take() {
                send_logged(&self.tx, batch).await;
            }
            while let Some(ev) = self.net.poll_event() {
                progressed = true;
                self.on_event(ev);
            }
            if !progressed {
                break;
            }
        }
    }

    fn on_event(&mut self, ev: NodeEvent) {
        match ev {
            NodeEvent::ParamsReceived(set) => {
                let ack = self.handle_params(set);
                let now = self.now();
                self.net.param_result(now, ack);
            }
            NodeEvent::SamplesLost {
                sensor,
                boot_epoch,
                first_seq,
                count,
                reason,
            } => {
                tracing::warn!(
                    sensor,
                    boot_epoch,
                    first_seq,
                    count,
                    ?reason,
                    "samples lost"
                );
                self.update(|s| s.samples_lost += u64::from(count));
            }
            NodeEvent::ParentChanged { parent } => {
                tracing::info!(?parent, "parent changed");
                self.update(|s| s.parent = parent);
            }
            NodeEvent::FrameDropped { reason } => {
                tracing::debug!(?reason, "frame dropped");
                self.update(|s| s.frames_dropped += 1);
            }
        }
    }

    fn update(&self, f: impl FnOnce(&mut Snapshot)) {
        if let Ok(mut s) = self.handle.snapshot.lock() {
            f(&mut s);
        }
    }

    /// This node's limits, as the rule book checks them and the status reports them. The
    /// status carries the limit as an f32, so the node checks against that same f32 value:
    /// the gateway's check before signing and the node's agree exactly.
    fn limits(&self) -> NodeLimits {
        NodeLimits {
            max_condition_number: f64::from(self.cfg.max_condition_number as f32),
        }
    }

    /// Validate (the `borelink-params` rule book) → persist → apply → ack. The old set stays active unless all succeed.
    pub fn handle_params(&mut self, set: ParamSet) -> ParamAck {
        let body = &set.body;
        let mut ack = ParamAck {
            node: self.cfg.id,
            sensor: body.sensor,
            triad: body.triad,
            version: body.version,
            digest: borelink_keys::digest(body),
            outcome: ParamOutcome::Applied,
        };
        let validator = Validator {
            node: self.cfg.id,
            sensor_count: self.cfg.sensors.len(),
            gateway_key: &self.gateway_key,
            limits: self.limits(),
        };
        let active = self.store.active(body.sensor, body.triad);
        let outcome = match validator.check(&set, active) {
            Ok(Verdict::AlreadyActive) => Ok("re-delivery of the active set"),
            Ok(Verdict::Apply) => match self.stage.prepare(&set.body) {
                // Validation makes this unreachable (sensor exists, M0 inverts); refuse
                // rather than persist a set the stage cannot use.
                Err(_) => Err(RejectReason::Malformed),
                Ok(prepared) => match self.store.put(set.clone()) {
                    Err(e) => {
                        tracing::error!(error = %e, "cannot persist parameter set");
                        Err(RejectReason::StorageFailed)
                    }
                    Ok(()) => {
                        self.stage.commit(prepared);
                        Ok("applied")
                    }
                },
            },
            Err(refusal) => {
                tracing::info!(detail = %refusal, "parameter set refused by the rule book");
                Err(refusal.reason())
            }
        };
        let b = &set.body;
        match outcome {
            Ok(what) => {
                tracing::info!(sensor = b.sensor, triad = ?b.triad, version = b.version, "parameter set {what}");
                let v = self.stage.versions(b.sensor);
                self.update(|s| {
                    s.params_applied += 1;
                    if let Some(slot) = s.versions.get_mut(usize::from(b.sensor)) {
                        *slot = v;
                    }
                });
            }
            Err(reason) => {
                tracing::warn!(sensor = b.sensor, triad = ?b.triad, version = b.version, ?reason, "parameter set rejected");
                ack.outcome = ParamOutcome::Rejected(reason);
                self.update(|s| s.params_rejected += 1);
            }
        }
        self.update(|s| s.last_ack = Some(ack.clone()));
        ack
    }

    fn on_sample(&mut self, sensor: u8, sample: Sample) {
        let i = usize::from(sensor);
        if i >= self.batchers.len() {
            return;
        }
        let now = self.now();
        let raw = Reading {
            accel: sample.accel,
            gyro: sample.gyro,
            temp_c: sample.temp_c,
        };
        let corrected = self.stage.correct(sensor, &raw);
        let versions = self.stage.versions(sensor);
        let to_send = match self.batchers[i].kind() {
            borelink_proto::SampleKind::Raw => sample,
            borelink_proto::SampleKind::Corrected => Sample {
                t: sample.t,
                accel: corrected.accel,
                gyro: corrected.gyro,
                temp_c: corrected.temp_c,
            },
        };
        let mut out: Vec<SampleBatch> = Vec::new();
        let ts_ms = now.as_micros() / 1000;
        self.batchers[i].push(&to_send, ts_ms, versions, &mut out);
        for batch in out {
            self.net.submit_samples(now, batch);
        }
        let reading = SensorReading {
            raw: sample,
            corrected: corrected.to_wire(),
            next_seq: self.batchers[i].next_seq(),
            accel_params_version: versions.0,
            gyro_params_version: versions.1,
        };
        let fallbacks = self.stage.fallbacks();
        let uptime = now.as_micros() as f64 / 1e6;
        self.update(|s| {
            if let Some(slot) = s.sensors.get_mut(i) {
                *slot = Some(reading);
            }
            s.uptime_s = uptime;
            s.correction_fallbacks = fallbacks;
        });
    }

    /// The owner's part of the status report: sensor states, corrected readings and the
    /// node's limits (which the gateway checks a push against before signing it).
    fn submit_status(&mut self) {
        let now = self.now();
        let snap = self.handle.snapshot();
        let sensors = self
            .batchers
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let reading = snap.sensors.get(i).copied().flatten();
                SensorStatus {
                    sensor: i as u8,
                    next_seq: b.next_seq(),
                    oldest_retained_seq: b.next_seq(),
                    accel_params_version: self.stage.version(i as u8, Triad::Accel),
                    gyro_params_version: self.stage.version(i as u8, Triad::Gyro),
                    corrected: reading.map(|r| r.corrected),
                }
            })
            .collect();
        let status = NodeStatus {
            node: self.cfg.id,
            boot_epoch: self.store.boot_epoch(),
            uptime_s: (now.as_micros() / 1_000_000).min(u64::from(u32::MAX)) as u32,
            parent: None,
            rank: 0,
            hops: 0,
            parent_link_quality: 0,
            queue_bytes: 0,
            frames_dropped: 0,
            max_condition_number: self.limits().max_condition_number as f32,
            sensors,
        };
        self.net.submit_status(now, status);
    }
}

/// Most extra frames handled after one `recv` before the machine transmits.
const RX_BURST: usize = 32;

/// Polls `f` once: its output if it is ready right now (cancel-safe futures only).
/// Sends frames ready together (see [`borelink_link::LinkSender::send_batch`]); a failure
/// is logged, the frames are left to the protocol's retransmission.
async fn send_logged(tx: &borelink_link::LinkSender, frames: Vec<Vec<u8>>) {
    if let Err(e) = tx.send_batch(frames).await {
        tracing::warn!(error = %e, "link send failed");
    }
}

fn ready_now<F: Future>(f: F) -> Option<F::Output> {
    let mut f = std::pin::pin!(f);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match f.as_mut().poll(&mut cx) {
        std::task::Poll::Ready(v) => Some(v),
        std::task::Poll::Pending => None,
    }
}

async fn sleep_until_opt(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// Completes on SIGINT or SIGTERM (Unix) / Ctrl-C.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(test)]
mod tests {
    use super::ready_now;

    /// The burst drain of the daemon loop: `ready_now(link.recv())` returns each datagram
    /// already waiting, then `None` without blocking, and a later `recv` still gets the next.
    #[tokio::test]
    async fn ready_now_drains_waiting_datagrams_without_blocking() {
        assert_eq!(ready_now(async { 7 }), Some(7));
        assert_eq!(ready_now(std::future::pending::<()>()), None);
        let rx = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let to = rx.local_addr().unwrap();
        let mut buf = [0u8; 16];
        assert!(ready_now(rx.recv_from(&mut buf)).is_none());
        for i in 0..3u8 {
            tx.send_to(&[i], to).unwrap();
        }
        // The first arrives through the normal (waking) path, like the loop's select.
        let (n, _) = rx.recv_from(&mut buf).await.unwrap();
        assert_eq!(&buf[..n], &[0]);
        let mut drained = Vec::new();
        for _ in 0..50 {
            match ready_now(rx.recv_from(&mut buf)) {
                Some(Ok((n, _))) => drained.push(buf[..n].to_vec()),
                _ if drained.len() == 2 => break,
                // Loopback delivery is synchronous, but let the reactor see readiness.
                _ => tokio::task::yield_now().await,
            }
        }
        assert_eq!(drained, vec![vec![1u8], vec![2u8]]);
        assert!(ready_now(rx.recv_from(&mut buf)).is_none());
        tx.send_to(&[9], to).unwrap();
        let (n, _) = rx.recv_from(&mut buf).await.unwrap();
        assert_eq!(&buf[..n], &[9]);
    }
}
