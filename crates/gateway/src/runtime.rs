//! The gateway daemon: drives the sans-IO `borelink_net::Gateway` over a `borelink_link::Link`
//! with the daemons' shared loop (`borelink_drive::Driver`: frames, timers, a transmitter
//! task; events -> the store), serves the HTTP API, sends node commands
//! ([`crate::commands`]), resumes the pushes a
//! previous run left pending ([`crate::pushes`]), and shuts down gracefully (stop the API,
//! flush and close the store).

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use borelink_drive::Input;
use borelink_link::Link;
use borelink_net::{Gateway, GatewayEvent, Instant};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

use crate::api::{self, ApiState, PushCommand};
use crate::calibration::{self, samples::SampleTap};
use crate::commands::{CommandDriver, CommandHandle, CommandRequest};
use crate::config::GatewayFileConfig;
use crate::metrics::RuntimeMetrics;
use crate::pushes::{plan_resume, PushTable, Update};
use crate::store::{unix_ms, PushRecordState, Store, StoreError, StoreHandle, StoreMsg};

/// Errors starting or running the gateway.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error("signing key: {0}")]
    Key(#[from] borelink_keys::KeyError),
    /// An `[auth]` key file that cannot be used (names the file and why).
    #[error("[auth] master key: {0}")]
    AuthKey(borelink_keys::KeyError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("link: {0}")]
    Link(#[from] borelink_link::LinkError),
    #[error("HTTP API: cannot listen on {addr}: {source}")]
    HttpBind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("HTTP API: {0}")]
    Http(std::io::Error),
    #[error("task failed: {0}")]
    Task(String),
    /// The API's access settings cannot work (a token file, a bind beyond loopback).
    #[error("HTTP API: {0}")]
    Access(String),
    /// The MQTT publisher cannot start or its store failed (a broker that is down is not
    /// an error: it is retried).
    #[error(transparent)]
    Mqtt(#[from] crate::mqtt::MqttError),
    #[error(transparent)]
    Wits(#[from] crate::wits::WitsError),
}

/// What a run did, reported at shutdown.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    pub boot_epoch: u32,
    pub frames_received: u64,
    pub frames_transmitted: u64,
    pub samples_stored: u64,
    pub duplicates: u64,
}

/// A started gateway. Call [`RunningGateway::shutdown`] (or await [`RunningGateway::wait`]
/// after the shutdown signal given to [`start`] fires).
pub struct RunningGateway {
    http_addr: SocketAddr,
    /// The WITS level 0 server's address (with `[wits]`).
    wits_addr: Option<SocketAddr>,
    link_addr: Option<SocketAddr>,
    boot_epoch: u32,
    stop: watch::Sender<bool>,
    task: JoinHandle<Result<RunSummary, GatewayError>>,
    commands: CommandHandle,
}

impl RunningGateway {
    /// The address the HTTP API listens on (useful with port 0).
    pub fn http_addr(&self) -> SocketAddr {
        self.http_addr
    }

    /// The WITS level 0 server's address (useful with port 0), with `[wits]`.
    pub fn wits_addr(&self) -> Option<SocketAddr> {
        self.wits_addr
    }

    /// The link's local address (UDP).
    pub fn link_addr(&self) -> Option<SocketAddr> {
        self.link_addr
    }

    pub fn boot_epoch(&self) -> u32 {
        self.boot_epoch
    }

    /// The handle on node commands (`SetOutput`).
    pub fn commands(&self) -> CommandHandle {
        self.commands.clone()
    }

    /// Stops everything, flushes the store and reports.
    pub async fn shutdown(self) -> Result<RunSummary, GatewayError> {
        let _ = self.stop.send(true);
        self.wait().await
    }

    /// Waits until the gateway stops (by [`RunningGateway::shutdown`] or a fatal error).
    pub async fn wait(self) -> Result<RunSummary, GatewayError> {
        self.task
            .await
            .map_err(|e| GatewayError::Task(e.to_string()))?
    }

    /// A handle that stops the gateway when `true` is sent.
    pub fn stopper(&self) -> watch::Sender<bool> {
        self.stop.clone()
    }
}

/// Opens the store, key, link and HTTP listener and starts the gateway. Must run inside a
/// multi-threaded tokio runtime.
pub async fn start(config: &GatewayFileConfig) -> Result<RunningGateway, GatewayError> {
    let guard = api::guard::Guard::new(config.http_bind, config.http_token_file.as_deref())
        .map_err(GatewayError::Access)?;
    if guard.requires_token() {
        tracing::info!(bind = %config.http_bind, "HTTP API: mutating requests need a bearer token");
    }
    let key = borelink_keys::read_signing_key(&config.signing_key)?;
    let store = {
        let (db, wc) = (config.db.clone(), config.writer_config());
        tokio::task::spawn_blocking(move || Store::open(&db, wc))
            .await
            .map_err(|e| GatewayError::Task(e.to_string()))??
    };
    let boot_epoch = store.boot_epoch();
    let mut net_config = config.net_config(boot_epoch);
    if let Some(auth) = &config.auth {
        let read =
            |p: &std::path::Path| borelink_keys::read_auth_master(p).map_err(GatewayError::AuthKey);
        let master = read(&auth.master_key)?;
        let also_accept = match &auth.accept_master_key {
            Some(p) => Some(read(p)?),
            None => None,
        };
        tracing::info!(
            master_key_id = %borelink_keys::hex(&master.id()),
            changeover = also_accept.is_some(),
            "frame authentication on"
        );
        net_config.auth = Some(borelink_net::GatewayAuth {
            master,
            also_accept,
        });
    }
    let pending = {
        let reader = store.reader()?;
        tokio::task::spawn_blocking(move || reader.pending_pushes_with_sets())
            .await
            .map_err(|e| GatewayError::Task(e.to_string()))??
    };
    let plan = plan_resume(pending, unix_ms(), net_config.push_deadline);
    for (push_id, attempts, reason) in plan.fail {
        tracing::warn!(push_id, %reason, "push left pending by the previous run: failed");
        store
            .handle()
            .send(StoreMsg::PushUpdate {
                push_id,
                state: PushRecordState::FailedWith(reason),
                attempts,
                at_ms: unix_ms(),
            })
            .await?;
    }
    store.handle().flush().await?;
    let link = Link::open(&config.link).await?;
    let link_addr = link.local_addr();
    let listener = tokio::net::TcpListener::bind(config.http_bind)
        .await
        .map_err(|source| GatewayError::HttpBind {
            addr: config.http_bind,
            source,
        })?;
    let http_addr = listener.local_addr().map_err(GatewayError::Http)?;

    let metrics = Arc::new(RuntimeMetrics::default());
    metrics.attach_link(link.sender());
    let (push_tx, push_rx) = mpsc::channel(64);
    // Node commands (issue 10): the handle the API and the calibration service hold.
    let (command_tx, command_rx) = mpsc::channel(64);
    let commands = CommandHandle::new(store.path(), store.handle(), key.clone(), command_tx)?;
    let state = ApiState::new(
        store.path(),
        store.handle(),
        key.clone(),
        push_tx,
        metrics.clone(),
        config.expect.sample_rate_hz,
    )?
    .with_commands(commands.clone())
    .with_guard(guard.bound_to(http_addr));
    let (stop, stop_rx) = watch::channel(false);
    let (state, calibration_tap, calibration_task) =
        start_calibration(&store, state, commands.clone(), stop_rx.clone())?;
    // MQTT publication (issue 13): a task of its own reading the store.
    let mqtt = match &config.mqtt {
        Some(m) => Some(crate::mqtt::start(
            m,
            store.path(),
            u64::from(boot_epoch % 256),
            metrics.mqtt.clone(),
            stop_rx.clone(),
        )?),
        None => None,
    };
    // WITS level 0 records (issue 13): a TCP server of its own reading the store.
    let (wits_addr, wits) = match &config.wits {
        Some(w) => {
            let (addr, task) = crate::wits::start(w, store.path(), stop_rx.clone()).await?;
            if let Some(addr) = addr {
                tracing::info!(%addr, "WITS level 0 records served");
            }
            (addr, Some(task))
        }
        None => (None, None),
    };
    let http = tokio::spawn(api::serve::serve(
        listener,
        api::router(state),
        config.http.limits(),
        metrics.http.clone(),
        stop_rx.clone(),
    ));
    let net = Gateway::new(net_config, Instant::ZERO);
    let mut driver = Driver {
        net: borelink_drive::Driver::new(net, link),
        store: store.handle(),
        metrics: metrics.clone(),
        pushes: PushTable::default(),
        expected_rate_hz: config.expect.sample_rate_hz,
        warned_rate: std::collections::HashSet::new(),
        calibration: calibration_tap,
        commands: CommandDriver::default(),
        command_rx,
        durable: store.handle().durable(),
    };
    for r in plan.resume {
        let now = driver.net.now();
        let id = driver.net.machine().push_params(now, r.set);
        let due = tokio::time::Instant::now() + r.remaining;
        driver.pushes.resumed(id, r.push_id, r.attempts, due);
        tracing::info!(
            push_id = r.push_id,
            remaining_s = r.remaining.as_secs_f64(),
            "resuming a push left pending by the previous run"
        );
    }
    tracing::info!(%http_addr, link = ?link_addr, boot_epoch, db = %config.db.display(), "gateway started");
    let task = tokio::spawn(run(
        driver,
        store,
        (http, calibration_task, mqtt, wits),
        push_rx,
        (stop.clone(), stop_rx),
        boot_epoch,
    ));
    Ok(RunningGateway {
        wits_addr,
        http_addr,
        link_addr,
        boot_epoch,
        stop,
        task,
        commands,
    })
}

type HttpTask = JoinHandle<std::io::Result<()>>;
type MqttTask = JoinHandle<Result<(), crate::mqtt::MqttError>>;

/// Calibration service: the service task (resuming unfinished sessions), the driver's sample
/// tap, and the API state with the service's handle.
fn start_calibration(
    store: &Store,
    state: ApiState,
    commands: CommandHandle,
    stop_rx: watch::Receiver<bool>,
) -> Result<(ApiState, SampleTap, JoinHandle<()>), GatewayError> {
    let (tap, tap_rx) = calibration::samples::tap(calibration::samples::TAP_CAPACITY);
    let (handle, task) = calibration::start(
        calibration::ServiceConfig::default(),
        store.path().to_path_buf(),
        store.handle(),
        state.pusher(),
        commands,
        tap_rx,
        stop_rx,
    )?;
    Ok((state.with_calibration(handle), tap, task))
}

async fn run(
    mut driver: Driver,
    store: Store,
    (http, calibration, mqtt, wits): (
        HttpTask,
        JoinHandle<()>,
        Option<MqttTask>,
        Option<JoinHandle<()>>,
    ),
    push_rx: mpsc::Receiver<PushCommand>,
    (stop, stop_rx): (watch::Sender<bool>, watch::Receiver<bool>),
    boot_epoch: u32,
) -> Result<RunSummary, GatewayError> {
    let loop_result = driver.drive(push_rx, stop_rx).await;
    // Stop the API too (already asked if we got here by the signal; not if by an error).
    let _ = stop.send(true);
    let http_result = match http.await {
        Ok(r) => r.map_err(GatewayError::Http),
        Err(e) => Err(GatewayError::Task(e.to_string())),
    };
    // The calibration service writes its last progress before the store is flushed.
    let calibration_result = calibration
        .await
        .map_err(|e| GatewayError::Task(e.to_string()));
    let mqtt_result = match mqtt {
        Some(t) => match t.await {
            Ok(r) => r.map_err(GatewayError::Mqtt),
            Err(e) => Err(GatewayError::Task(e.to_string())),
        },
        None => Ok(()),
    };
    if let Some(w) = wits {
        let _ = w.await;
    }
    let flushed = driver.store.flush().await;
    let summary = RunSummary {
        boot_epoch,
        frames_received: driver.metrics.frames_received.load(Ordering::Relaxed),
        frames_transmitted: driver.metrics.frames_transmitted.load(Ordering::Relaxed),
        samples_stored: store.counters().samples_stored.load(Ordering::Relaxed),
        duplicates: store.counters().duplicates.load(Ordering::Relaxed),
    };
    drop(driver);
    let closed = tokio::task::spawn_blocking(move || store.close())
        .await
        .map_err(|e| GatewayError::Task(e.to_string()))?;
    loop_result?;
    http_result?;
    calibration_result?;
    mqtt_result?;
    flushed?;
    closed?;
    tracing::info!(?summary, "gateway stopped; store flushed");
    Ok(summary)
}

struct Driver {
    net: borelink_drive::Driver<Gateway>,
    store: StoreHandle,
    metrics: Arc<RuntimeMetrics>,
    /// Machine push id -> stored push.
    pushes: PushTable,
    expected_rate_hz: Option<u16>,
    warned_rate: std::collections::HashSet<u16>,
    /// Delivered batches for the calibration service's sessions.
    calibration: SampleTap,
    /// Node commands: started from `command_rx`, their updates sent to their tickets.
    commands: CommandDriver,
    command_rx: mpsc::Receiver<CommandRequest>,
    /// What the store committed per stream: the machine acks only that.
    durable: Arc<crate::store::durable::Durable>,
}

impl Driver {
    /// The protocol loop; returns when `stop_rx` says stop (or the store is gone).
    async fn drive(
        &mut self,
        mut push_rx: mpsc::Receiver<PushCommand>,
        mut stop_rx: watch::Receiver<bool>,
    ) -> Result<(), GatewayError> {
        let mut events = Vec::new();
        let result = loop {
            self.net.pump(&mut events);
            if let Err(e) = self.handle_events(&mut events).await {
                break Err(e);
            }
            let push_expiry = sleep_until(self.pushes.next_deadline());
            let command_rx = &mut self.command_rx;
            let durable = self.durable.clone();
            let owner = async {
                tokio::select! {
                    biased;
                    () = stopped(&mut stop_rx) => Owner::Stop,
                    cmd = push_rx.recv() => Owner::Push(cmd),
                    Some(req) = command_rx.recv() => Owner::Command(req),
                    () = durable.changed() => Owner::Stored,
                    () = push_expiry => Owner::PushExpiry,
                }
            };
            match self.net.next(owner).await {
                Input::Owner(Owner::Stop) => break Ok(()),
                Input::Sent { frames, result } => match result {
                    Ok(()) => {
                        self.metrics
                            .frames_transmitted
                            .fetch_add(frames, Ordering::Relaxed);
                    }
                    Err(e) => {
                        self.metrics.link_errors.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!(error = %e, "link send failed");
                    }
                },
                Input::Received(n) => {
                    self.metrics.frames_received.fetch_add(n, Ordering::Relaxed);
                }
                Input::ReceiveError(e) => {
                    self.metrics.link_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(error = %e, "link receive failed");
                    // Do not spin on a persistent error.
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                Input::Owner(Owner::Push(cmd)) => {
                    if let Some(cmd) = cmd {
                        let now = self.net.now();
                        let id = self.net.machine().push_params(now, cmd.set);
                        self.pushes.started(id, cmd.push_id);
                    }
                }
                Input::Owner(Owner::Command(req)) => {
                    let now = self.net.now();
                    self.commands.start(self.net.machine(), now, req);
                }
                Input::Owner(Owner::Stored) => {
                    let now = self.net.now();
                    let machine = self.net.machine();
                    for ((origin, sensor, epoch), p) in self.durable.take() {
                        if let Some(up_to) = p.stored {
                            machine.stored(now, origin, sensor, epoch, up_to);
                        }
                        if let Some(from) = p.rewind_from {
                            machine.not_stored(origin, sensor, epoch, from);
                        }
                    }
                }
                Input::Owner(Owner::PushExpiry) => {
                    if let Err(e) = self.expire_resumed_pushes().await {
                        break Err(e);
                    }
                }
                Input::Timer => {}
            }
        };
        // Record what the machine said before stopping.
        events.extend(self.net.close().await);
        let drained = self.handle_events(&mut events).await;
        result.and(drained)
    }

    async fn handle_events(&mut self, events: &mut Vec<GatewayEvent>) -> Result<(), GatewayError> {
        for ev in events.drain(..) {
            let at_ms = unix_ms();
            let msg = match ev {
                GatewayEvent::Delivered(batch) => {
                    self.check_rate(batch.origin, batch.rate_hz);
                    self.calibration.offer(&batch);
                    StoreMsg::Samples {
                        batch,
                        received_ms: at_ms,
                    }
                }
                GatewayEvent::SamplesLost(lost) => {
                    // The store warns for what is really lost: after a restart much of a
                    // declaration covers samples an earlier run stored.
                    tracing::debug!(
                        origin = lost.origin,
                        sensor = lost.sensor,
                        boot_epoch = lost.boot_epoch,
                        first_seq = lost.first_seq,
                        count = lost.count,
                        reason = lost.reason.as_str(),
                        "samples declared lost"
                    );
                    StoreMsg::Loss { lost, at_ms }
                }
                GatewayEvent::Status(status) => StoreMsg::Status {
                    status,
                    received_ms: at_ms,
                },
                GatewayEvent::NodeSeen { node, boot_epoch } => {
                    tracing::info!(node, boot_epoch, "node seen");
                    StoreMsg::NodeSeen {
                        node,
                        boot_epoch,
                        at_ms,
                    }
                }
                GatewayEvent::FrameDropped { reason } => {
                    self.metrics.frame_dropped(reason);
                    continue;
                }
                GatewayEvent::CommandUpdate { id, state } => {
                    self.commands.update(id, &state);
                    continue;
                }
                GatewayEvent::PushUpdate { id, state } => match self.pushes.update(id, &state) {
                    Update::Record {
                        push_id,
                        state,
                        attempts,
                        ack,
                    } => {
                        if let Some(ack) = ack {
                            tracing::info!(
                                push_id,
                                node = ack.node,
                                version = ack.version,
                                ?state,
                                "push acknowledged"
                            );
                            self.store.send(StoreMsg::Ack { ack, at_ms }).await?;
                        } else if state == PushRecordState::Failed {
                            tracing::warn!(push_id, attempts, "push failed: deadline passed");
                        }
                        StoreMsg::PushUpdate {
                            push_id,
                            state,
                            attempts,
                            at_ms,
                        }
                    }
                    Update::LateAck(ack) => {
                        tracing::info!(
                            node = ack.node,
                            version = ack.version,
                            "acknowledgement of a push that already failed at its deadline"
                        );
                        StoreMsg::Ack { ack, at_ms }
                    }
                    Update::Ignore => continue,
                    Update::Unknown => {
                        tracing::warn!(?id, "update for a push this run did not start");
                        continue;
                    }
                },
            };
            self.store.send(msg).await?;
        }
        Ok(())
    }

    /// Resumed pushes whose remaining deadline ran out fail, like the machine's own.
    async fn expire_resumed_pushes(&mut self) -> Result<(), GatewayError> {
        for (push_id, attempts) in self.pushes.expire(tokio::time::Instant::now()) {
            tracing::warn!(push_id, attempts, "resumed push failed: deadline passed");
            self.store
                .send(StoreMsg::PushUpdate {
                    push_id,
                    state: PushRecordState::Failed,
                    attempts,
                    at_ms: unix_ms(),
                })
                .await?;
        }
        Ok(())
    }

    fn check_rate(&mut self, node: u16, rate_hz: u16) {
        if let Some(exp) = self.expected_rate_hz {
            if rate_hz != exp && self.warned_rate.insert(node) {
                tracing::warn!(
                    node,
                    rate_hz,
                    expected = exp,
                    "node samples at an unexpected rate"
                );
            }
        }
    }
}

/// The gateway's own inputs to the loop.
enum Owner {
    Stop,
    Push(Option<PushCommand>),
    /// A signed node command from the [`CommandHandle`].
    Command(CommandRequest),
    /// The store reported what it committed (or could not keep).
    Stored,
    PushExpiry,
}

/// Sleeps until `t`, or forever if `None`.
async fn sleep_until(t: Option<tokio::time::Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// Resolves once the stop flag is `true` (or its sender is gone).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}
