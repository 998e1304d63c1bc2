//! The node daemon loop (tokio): one task owns the `borelink_net::Node` machine, the
//! parameter store, the correction stage and the batchers; sensor tasks feed it samples, the
//! link feeds it frames, and it drives the machine with the daemons' shared loop
//! (`borelink_drive::Driver`: frames, timers, a transmitter that never stalls
//! reception), handling the machine's events itself.
//!
//! Commands (`NodeEvent::CommandReceived`): the rule book's `Validator::check_command`, then
//! the seq persisted in the store (a replay after a restart is refused), then applied
//! (`SetOutput`: the sensor's batcher closes its batch and switches kind from the next
//! sample), then acknowledged. The switch lives in RAM only: a restart returns every sensor
//! to its configured `send` mode (the calibration service asks again).
//!
//! Start-up order: config → gateway key → store (refuse a corrupt one) → boot epoch
//! incremented and persisted → active sets installed in the correction stage → link opened →
//! sensors started → loop. Nothing is transmitted before the new epoch is on disk.
//! Shutdown (the future passed to [`NodeRuntime::run`] completes, e.g. SIGINT/SIGTERM):
//! partial batches are submitted, pending transmissions flushed, the store rewritten.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use borelink_drive::{Driver, Input};
use borelink_imu::Sample;
use borelink_keys::VerifyingKey;
use borelink_link::Link;
use borelink_net::{Instant, NodeEvent};
use borelink_params::{CorrectionStage, NodeLimits, Reading, Validator, Verdict};
use borelink_proto::{
    CommandAck, CommandOutcome, CorrectedReading, NodeCommand, NodeStatus, ParamAck, ParamOutcome,
    ParamSet, RejectReason, SampleBatch, SampleKind, SensorStatus, SignedCommand, Triad,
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
    /// An `[auth]` key file that cannot be used (names the file and why).
    #[error("[auth] key: {0}")]
    AuthKey(borelink_keys::KeyError),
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
    /// Each sensor's current output kind (its configured `send` mode until a command
    /// switches it).
    pub outputs: Vec<SampleKind>,
    pub commands_applied: u64,
    pub commands_rejected: u64,
    pub last_command_ack: Option<CommandAck>,
    pub samples_lost: u64,
    pub frames_dropped: u64,
    /// `frames_dropped` by reason (`DropReason::as_str`; with `[auth]`, `missing_tag`,
    /// `bad_link_tag`, `replay`, `unknown_sender`, `bad_e2e_tag` among them).
    pub frames_dropped_by_reason: std::collections::BTreeMap<&'static str, u64>,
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
    /// The machine and its loop (derefs to the `borelink_net::Node`).
    net: Driver<borelink_net::Node>,
    samples: mpsc::Receiver<SensorSample>,
    handle: NodeHandle,
    control_addr: Option<SocketAddr>,
}

impl NodeRuntime {
    /// Starts a node from its config (see the module docs for the order of steps).
    pub async fn start(cfg: NodeConfig) -> Result<Self, NodeError> {
        cfg.validate()?;
        let gateway_key = borelink_keys::read_verifying_key(&cfg.gateway_public_key)?;
        let mut store = ParamStore::open(&cfg.data_dir, cfg.id, &gateway_key)?;
        let boot_epoch = store.begin_boot()?;
        let mut stage = CorrectionStage::new(cfg.sensors.len());
        for set in store.all() {
            if let Err(e) = stage.install(&set.body) {
                // A stored set for a sensor the config no longer has, or one that no longer
                // inverts: keep it on disk, do not apply it.
                tracing::warn!(sensor = set.body.sensor, triad = ?set.body.triad, error = %e, "stored parameter set not applied");
            }
        }
        tracing::info!(node = cfg.id, boot_epoch, store = %store.path().display(), active_sets = store.all().count(), refused_sets = store.refused().len(), "node starting");
        let mut net_config = cfg.net_config()?;
        if let Some(auth) = &cfg.auth {
            let read = |path: &std::path::Path| -> Result<borelink_auth::NodeKeys, NodeError> {
                let keys = borelink_keys::read_node_keys(path).map_err(NodeError::AuthKey)?;
                if keys.node != cfg.id {
                    return Err(NodeError::Config(crate::config::ConfigError::Invalid {
                        key: "auth.key".into(),
                        reason: format!(
                            "{} holds node {}'s keys, this node is {}",
                            path.display(),
                            keys.node,
                            cfg.id
                        ),
                    }));
                }
                Ok(keys)
            };
            let keys = read(&auth.key)?;
            let also_accept = match &auth.accept_key {
                Some(p) => Some(read(p)?),
                None => None,
            };
            tracing::info!(
                link_key_id = %borelink_keys::hex(&keys.link.id()),
                changeover = also_accept.is_some(),
                "frame authentication on"
            );
            net_config.auth = Some(borelink_net::NodeAuth { keys, also_accept });
        }
        let link = Link::open(&cfg.link).await?;
        let net = Driver::new(
            borelink_net::Node::new(net_config, boot_epoch, Instant::ZERO),
            link,
        );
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
                outputs: cfg.sensors.iter().map(|s| s.send.kind()).collect(),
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
            samples,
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
        self.net.link().local_addr()
    }

    /// Address the control socket is bound to, if configured.
    pub fn control_addr(&self) -> Option<SocketAddr> {
        self.control_addr
    }

    fn now(&self) -> Instant {
        self.net.now()
    }

    /// Runs the daemon loop until `shutdown` completes, then shuts down gracefully.
    pub async fn run(mut self, shutdown: impl Future<Output = ()>) -> Result<(), NodeError> {
        tokio::pin!(shutdown);
        let mut status_tick = tokio::time::interval(self.cfg.status_interval());
        status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut events = Vec::new();
        loop {
            self.pump(&mut events);
            let (samples, tick, stop) = (&mut self.samples, &mut status_tick, &mut shutdown);
            let owner = async {
                tokio::select! {
                    () = stop => Owner::Shutdown,
                    Some(sample) = samples.recv() => Owner::Sample(sample),
                    _ = tick.tick() => Owner::Status,
                }
            };
            match self.net.next(owner).await {
                Input::Owner(Owner::Shutdown) => break,
                Input::Owner(Owner::Sample((sensor, sample))) => self.on_sample(sensor, sample),
                Input::Owner(Owner::Status) => self.submit_status(),
                Input::ReceiveError(borelink_link::LinkError::Closed) => {
                    tracing::error!("link closed");
                    self.finish(&mut events).await?;
                    return Err(NodeError::Link(borelink_link::LinkError::Closed));
                }
                Input::ReceiveError(e) => tracing::warn!(error = %e, "link receive error"),
                Input::Sent { result: Err(e), .. } => {
                    // The frames are left to the protocol's retransmission.
                    tracing::warn!(error = %e, "link send failed");
                }
                Input::Sent { result: Ok(()), .. } | Input::Received(_) | Input::Timer => {}
            }
        }
        tracing::info!("shutting down");
        self.finish(&mut events).await
    }

    async fn finish(&mut self, events: &mut Vec<NodeEvent>) -> Result<(), NodeError> {
        let now = self.now();
        for b in &mut self.batchers {
            if let Some(batch) = b.flush() {
                self.net.submit_samples(now, batch);
            }
        }
        // Send everything ready (and what handling the events queued), then stop the
        // transmitter.
        loop {
            for e in self.net.flush(events).await {
                tracing::warn!(error = %e, "link send failed");
            }
            if events.is_empty() {
                break;
            }
            for ev in std::mem::take(events) {
                self.on_event(ev);
            }
        }
        for ev in self.net.close().await {
            self.on_event(ev);
        }
        self.store.flush()?;
        tracing::info!(
            boot_epoch = self.store.boot_epoch(),
            "state persisted; node stopped"
        );
        Ok(())
    }

    /// Hands the machine's events to [`NodeRuntime::on_event`] and fills the transmitter,
    /// until handling the events queued nothing new.
    fn pump(&mut self, events: &mut Vec<NodeEvent>) {
        loop {
            self.net.pump(events);
            if events.is_empty() {
                break;
            }
            for ev in std::mem::take(events) {
                self.on_event(ev);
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
            NodeEvent::CommandReceived(cmd) => {
                let ack = self.handle_command(&cmd);
                let now = self.now();
                self.net.command_result(now, ack);
            }
            NodeEvent::SamplesLost(lost) => {
                tracing::warn!(
                    sensor = lost.sensor,
                    boot_epoch = lost.boot_epoch,
                    first_seq = lost.first_seq,
                    count = lost.count,
                    reason = lost.reason.as_str(),
                    "samples lost"
                );
                self.update(|s| s.samples_lost += u64::from(lost.count));
            }
            NodeEvent::ParentChanged { parent } => {
                tracing::info!(?parent, "parent changed");
                self.update(|s| s.parent = parent);
            }
            NodeEvent::FrameDropped { reason } => {
                tracing::debug!(?reason, "frame dropped");
                self.update(|s| {
                    s.frames_dropped += 1;
                    *s.frames_dropped_by_reason
                        .entry(reason.as_str())
                        .or_default() += 1;
                });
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

    /// Validate (the `borelink-params` rule book, against the last accepted seq) → persist
    /// the seq → apply → ack. Nothing changes unless all succeed.
    pub fn handle_command(&mut self, cmd: &SignedCommand) -> CommandAck {
        let b = &cmd.body;
        let validator = Validator {
            node: self.cfg.id,
            sensor_count: self.cfg.sensors.len(),
            gateway_key: &self.gateway_key,
            limits: self.limits(),
        };
        let outcome = match validator.check_command(cmd, self.store.command_seq()) {
            Err(refusal) => {
                tracing::warn!(seq = b.seq, detail = %refusal, "command refused by the rule book");
                Err(refusal.reason())
            }
            Ok(()) => match self.store.put_command_seq(b.seq) {
                Err(e) => {
                    tracing::error!(seq = b.seq, error = %e, "cannot persist the command seq");
                    Err(RejectReason::StorageFailed)
                }
                Ok(()) => {
                    self.apply_command(b.command);
                    Ok(())
                }
            },
        };
        let ack = CommandAck {
            node: self.cfg.id,
            seq: b.seq,
            outcome: match outcome {
                Ok(()) => CommandOutcome::Applied,
                Err(reason) => CommandOutcome::Rejected(reason),
            },
        };
        self.update(|s| {
            match outcome {
                Ok(()) => s.commands_applied += 1,
                Err(_) => s.commands_rejected += 1,
            }
            s.last_command_ack = Some(ack.clone());
        });
        ack
    }

    /// Carries out an accepted command (the rules checked that its sensor exists).
    fn apply_command(&mut self, command: NodeCommand) {
        match command {
            NodeCommand::SetOutput { sensor, kind } => {
                let i = usize::from(sensor);
                let Some(batcher) = self.batchers.get_mut(i) else {
                    return;
                };
                if let Some(batch) = batcher.set_kind(kind) {
                    let now = self.now();
                    self.net.submit_samples(now, batch);
                }
                tracing::info!(sensor, kind = kind.as_str(), "sensor output switched");
                self.update(|s| {
                    if let Some(slot) = s.outputs.get_mut(i) {
                        *slot = kind;
                    }
                });
            }
        }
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

/// The node's own inputs to the loop.
enum Owner {
    Shutdown,
    Sample(SensorSample),
    Status,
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
