//! The calibration service task: owns every running session (its sans-IO machine
//! `borelink_capture::Calibration` and the host state around it) and one select loop over
//! API requests, delivered batches (the driver's [`super::samples::SampleTap`]), rig,
//! push and command completions, the push-state poll and the earliest machine timer. After
//! every input it drains the touched machines' events: stations, the solve, the push, the
//! verification report, the state, failures, warnings and a bounded log are persisted; the
//! rig is driven; the solution is pushed through the API's own path
//! ([`crate::api::Pusher`]); output switches go to the node as downlink commands.
//!
//! Push outcomes: the service polls the store for the push's state (every
//! [`ServiceConfig::push_poll`] while a session waits on one): the runtime records every
//! push update there, and the same lookup serves a session resumed after a restart.
//!
//! Resume: at start every session not finished is rebuilt with `Calibration::resume` from its
//! stored row and stations (a push without an outcome is looked up in `pushes`; still
//! pending: polled like a live one). A session that cannot be rebuilt is marked failed with
//! the reason, never dropped.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use borelink_api::calibration::{failure, state, station_kind};
use borelink_api::{
    CalibrationFailure, CalibrationInfo, CalibrationLogLine, ConfirmRequest, PushRequest,
    StationProgress,
};
use borelink_calib::{Plan, SolveOptions, TriadParams};
use borelink_capture::{
    Calibration, CalibrationError, CalibrationSpec, CapturedStation, Event, Instant, MeasuredClock,
    PushOutcome, PushProgress, Resume, SampleKind, Solved, Stage, State, StreamSample,
    VerifyStation,
};
use borelink_net::PushState;
use borelink_proto::SampleBatch;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

use super::rig::{drive_tcp, Rig, TcpTimeouts};
use super::samples::{capture_samples, params_version, TapReceiver};
use super::{CalibrationHandle, Create, Refusal, Request, LOG_LINES};
use crate::api::{PushFailure, Pusher};
use crate::commands::{CommandHandle, CommandStatus};
use crate::store::calibrations::{
    CalibrationWrite, NewSession, SessionProgress, SessionRow, StoredPush, StoredStation,
};
use crate::store::{unix_ms, StoreError, StoreHandle, StoreMsg, StoreReader};

/// Tuning of the service.
#[derive(Clone, Debug)]
pub struct ServiceConfig {
    /// The tcp rig driver's timeouts.
    pub tcp: TcpTimeouts,
    /// How often the state of a push a session waits on is read from the store.
    pub push_poll: Duration,
    /// Finished sessions kept in memory (older ones are answered from the store).
    pub finished_kept: usize,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            tcp: TcpTimeouts::default(),
            push_poll: Duration::from_millis(250),
            finished_kept: 64,
        }
    }
}

/// Outputs of the tasks the service spawns.
enum Completion {
    /// The tcp rig driver finished the instruction `seq` of session `id`.
    Rig {
        id: i64,
        seq: u64,
        result: Result<(), String>,
    },
    /// The push of session `id` was started (or refused before signing).
    PushStarted {
        id: i64,
        result: Result<borelink_api::PushAccepted, PushFailure>,
    },
    /// The output switch command to the node of session `id` finished.
    Output {
        id: i64,
        kind: SampleKind,
        result: Result<(), String>,
    },
}

/// One session: its machine and the host state around it.
struct Session {
    id: i64,
    new: NewSession,
    rig: Rig,
    machine: Calibration,
    progress: SessionProgress,
    /// Instructions given so far; a rig completion for an older one is ignored.
    instruct_seq: u64,
    /// The progress changed since it was last written.
    dirty: bool,
    /// When the node's delivered samples were measured, on the service's clock.
    clock: MeasuredClock,
}

/// The service task's state.
struct Service {
    config: ServiceConfig,
    origin: tokio::time::Instant,
    store: StoreHandle,
    reader: Arc<Mutex<StoreReader>>,
    pusher: Arc<Pusher>,
    commands: CommandHandle,
    tap: TapReceiver,
    sessions: BTreeMap<i64, Session>,
    /// Ids of finished sessions still held, oldest first.
    finished: VecDeque<i64>,
    done_tx: mpsc::UnboundedSender<Completion>,
    /// Batches dropped by the tap, as last logged.
    dropped_seen: u64,
}

/// Starts the service task: resumes the unfinished sessions, then serves until `stop`.
pub fn start(
    config: ServiceConfig,
    db: PathBuf,
    store: StoreHandle,
    pusher: Arc<Pusher>,
    commands: CommandHandle,
    tap: TapReceiver,
    stop: watch::Receiver<bool>,
) -> Result<(CalibrationHandle, JoinHandle<()>), StoreError> {
    let reader = Arc::new(Mutex::new(StoreReader::open(&db)?));
    let (tx, rx) = mpsc::channel(64);
    let (done_tx, done_rx) = mpsc::unbounded_channel();
    let service = Service {
        config,
        origin: tokio::time::Instant::now(),
        store,
        reader,
        pusher,
        commands,
        tap,
        sessions: BTreeMap::new(),
        finished: VecDeque::new(),
        done_tx,
        dropped_seen: 0,
    };
    let task = tokio::spawn(service.run(rx, done_rx, stop));
    Ok((CalibrationHandle::new(tx), task))
}

/// Resolves once the stop flag is `true` (or its sender is gone).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}

/// Sleeps until `t`, or forever if `None`.
async fn sleep_until(t: Option<tokio::time::Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

fn log_line(p: &mut SessionProgress, message: String) {
    tracing::debug!(%message, "calibration");
    p.log.push(CalibrationLogLine {
        at_ms: unix_ms(),
        message,
    });
    if p.log.len() > LOG_LINES {
        let extra = p.log.len() - LOG_LINES;
        p.log.drain(..extra);
    }
}

/// The push request for a solution: the same body `POST /api/v1/nodes/{id}/params` takes.
fn push_request(s: &NewSession, params: &TriadParams) -> PushRequest {
    let mut req = PushRequest::new(s.sensor, s.triad, params.m, params.b);
    req.m_per_c = params.m_per_c;
    req.b_per_c = params.b_per_c;
    req.ref_temp_c = params.ref_temp_c;
    req
}

/// The stored form of a push outcome: (state name, reason).
fn outcome_parts(o: &PushOutcome) -> (&'static str, Option<String>) {
    match o {
        PushOutcome::Refused { reason } => (REFUSED, Some(reason.clone())),
        PushOutcome::Applied { .. } => (PushState::APPLIED, None),
        PushOutcome::Rejected { reason } => (PushState::REJECTED, Some(reason.clone())),
        PushOutcome::Failed { reason } => (PushState::FAILED, Some(reason.clone())),
    }
}

/// Stored outcome name of a push the gateway refused before signing.
pub const REFUSED: &str = "refused";

/// The outcome of a stored push step, when it has one.
fn stored_outcome(p: &StoredPush) -> Option<PushOutcome> {
    let reason = p.reason.clone().unwrap_or_default();
    match p.outcome.as_deref()? {
        REFUSED => Some(PushOutcome::Refused { reason }),
        PushState::APPLIED => Some(PushOutcome::Applied {
            version: p.version?,
        }),
        PushState::REJECTED => Some(PushOutcome::Rejected { reason }),
        PushState::FAILED => Some(PushOutcome::Failed { reason }),
        _ => None,
    }
}

/// The outcome of a push as the store has it (`None` while pending).
fn push_row_outcome(row: &borelink_api::PushInfo) -> Option<PushOutcome> {
    let reason = row.reason.clone().unwrap_or_default();
    match row.state.as_str() {
        PushState::APPLIED => Some(PushOutcome::Applied {
            version: row.version,
        }),
        PushState::REJECTED => Some(PushOutcome::Rejected { reason }),
        PushState::FAILED => Some(PushOutcome::Failed { reason }),
        _ => None,
    }
}

/// A new session's `reference` (the two-IMU agreement of its verification report): the
/// corrected verification stations of the latest `done`, verified session of the same node
/// and triad on another sensor, as the store has them **after a flush**. The service writes a
/// session's final progress when it finishes, but the writer commits records only within its
/// batch interval: read without the flush, a session created right after the other sensor's
/// finished would find no reference (and its report no agreement).
pub(crate) async fn session_reference(
    store: &StoreHandle,
    reader: &Arc<Mutex<StoreReader>>,
    s: &NewSession,
) -> Result<Option<(u8, Vec<VerifyStation>)>, StoreError> {
    store.flush().await?;
    let (reader, node, sensor, triad) = (reader.clone(), s.node, s.sensor, s.triad);
    tokio::task::spawn_blocking(move || {
        let reader = reader.lock().unwrap_or_else(|p| p.into_inner());
        reader.calibration_reference(node, sensor, triad, state::DONE)
    })
    .await
    .map_err(|e| StoreError::Thread(e.to_string()))?
}

/// The machine's spec for a stored or new session.
/// The solve estimates the stations' orientation errors with the plan's prior (accelerometer
/// plans: on unless the plan says `orientation_prior_deg = 0`).
fn spec(s: &NewSession, plan: Plan) -> CalibrationSpec {
    let solve = SolveOptions {
        orientation_prior_deg: plan.orientation_prior_deg,
        ..SolveOptions::default()
    };
    CalibrationSpec {
        node: s.node,
        sensor: s.sensor,
        plan,
        push: s.push,
        verify: s.verify,
        samples: s.samples,
        settle_s: s.settle_s,
        rate_hz: s.rate_hz,
        solve,
        restore_output: s.restore_output,
        reference: s.reference.clone(),
    }
}

impl Session {
    fn info(&self) -> CalibrationInfo {
        let awaiting = matches!(self.machine.state(), State::AwaitingRig { .. });
        let station = self.machine.current().map(|c| StationProgress {
            stage: c.stage.as_str().to_string(),
            index: c.index,
            total: c.total,
            label: c.label.clone(),
            instruction: c.sentence.clone(),
            rig_lines: c.lines.clone(),
            phase: super::phase_name(awaiting, c.phase).to_string(),
            collected: c.collected,
            needed: c.needed,
            recaptures: c.recaptures,
            kind: Some(
                if self.machine.spec().plan.fixture_free() {
                    station_kind::UNKNOWN
                } else {
                    station_kind::KNOWN
                }
                .to_string(),
            ),
            angle_deg: c.turn.map(|t| t.angle_deg),
            rate_deg_s: c.turn.map(|t| t.rate_deg_s),
        });
        super::info(self.id, &self.new, &self.progress, station)
    }

    fn finished(&self) -> bool {
        self.machine.state().is_finished()
    }

    /// Whether the session waits for the outcome of a started push.
    fn waits_on_push(&self) -> Option<i64> {
        let p = self.progress.push.as_ref()?;
        if p.outcome.is_some() || self.finished() {
            return None;
        }
        p.id
    }
}

impl Service {
    fn now(&self) -> Instant {
        let us = self.origin.elapsed().as_micros();
        Instant::from_micros(u64::try_from(us).unwrap_or(u64::MAX))
    }

    fn tokio_instant(&self, t: Instant) -> tokio::time::Instant {
        self.origin + Duration::from_micros(t.as_micros())
    }

    async fn read<T: Send + 'static>(
        &self,
        f: impl FnOnce(&StoreReader) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, StoreError> {
        let reader = self.reader.clone();
        tokio::task::spawn_blocking(move || {
            let reader = reader.lock().unwrap_or_else(|p| p.into_inner());
            f(&reader)
        })
        .await
        .map_err(|e| StoreError::Thread(e.to_string()))?
    }

    async fn run(
        mut self,
        mut requests: mpsc::Receiver<Request>,
        mut done_rx: mpsc::UnboundedReceiver<Completion>,
        mut stop: watch::Receiver<bool>,
    ) {
        if let Err(e) = self.resume_all().await {
            tracing::error!(error = %e, "calibration service: cannot read the sessions to resume");
        }
        self.after_input().await;
        let mut push_poll = tokio::time::interval(self.config.push_poll);
        push_poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            let timer = self
                .sessions
                .values()
                .filter_map(|s| s.machine.poll_timeout())
                .min()
                .map(|t| self.tokio_instant(t));
            let polling = self.sessions.values().any(|s| s.waits_on_push().is_some());
            tokio::select! {
                biased;
                () = stopped(&mut stop) => break,
                r = requests.recv() => match r {
                    Some(r) => self.handle_request(r).await,
                    None => break,
                },
                Some(c) = done_rx.recv() => self.handle_completion(c),
                Some(b) = self.tap.rx.recv() => self.handle_batch(&b),
                () = sleep_until(timer) => {
                    let now = self.now();
                    for s in self.sessions.values_mut() {
                        if s.machine.poll_timeout().is_some_and(|t| t <= now) {
                            s.machine.handle_timeout(now);
                        }
                    }
                }
                _ = push_poll.tick(), if polling => self.poll_pushes().await,
            }
            self.after_input().await;
        }
        // Everything said so far is persisted before the store closes.
        self.after_input().await;
        tracing::info!("calibration service stopped");
    }

    /// Drains every machine's events, writes what changed, updates the tap.
    async fn after_input(&mut self) {
        let ids: Vec<i64> = self.sessions.keys().copied().collect();
        for id in ids {
            self.drain(id).await;
        }
        let dropped = self.tap.dropped();
        if dropped > self.dropped_seen {
            let n = dropped - self.dropped_seen;
            self.dropped_seen = dropped;
            for s in self.sessions.values_mut().filter(|s| !s.finished()) {
                log_line(
                    &mut s.progress,
                    format!("{n} batch(es) dropped for calibration (service busy): the station re-captures"),
                );
                s.dirty = true;
            }
        }
        for s in self.sessions.values_mut() {
            if !s.dirty {
                continue;
            }
            s.dirty = false;
            let (done, total) = s.machine.stage_totals();
            s.progress.state = s.machine.state().as_str().to_string();
            s.progress.stations_done = done;
            s.progress.stations_total = total;
            s.progress.updated_ms = unix_ms();
            let msg = StoreMsg::Calibration(Box::new(CalibrationWrite::Progress {
                id: s.id,
                progress: Box::new(s.progress.clone()),
            }));
            if self.store.send(msg).await.is_err() {
                tracing::warn!(
                    id = s.id,
                    "calibration progress not stored: the store is closed"
                );
            }
        }
        self.tap.set_wanted(
            self.sessions
                .values()
                .filter(|s| !s.finished())
                .map(|s| (s.new.node, s.new.sensor)),
        );
        let newly: Vec<i64> = self
            .sessions
            .values()
            .filter(|s| s.finished() && !self.finished.contains(&s.id))
            .map(|s| s.id)
            .collect();
        self.finished.extend(newly);
        while self.finished.len() > self.config.finished_kept {
            if let Some(old) = self.finished.pop_front() {
                self.sessions.remove(&old);
            }
        }
    }

    /// Handles the events of session `id`.
    async fn drain(&mut self, id: i64) {
        let Some(s) = self.sessions.get_mut(&id) else {
            return;
        };
        let mut writes = Vec::new();
        let fixture_free = s.machine.spec().plan.fixture_free();
        while let Some(ev) = s.machine.poll_event() {
            s.dirty = true;
            match ev {
                Event::Warning(w) => {
                    log_line(&mut s.progress, format!("warning: {w}"));
                    s.progress.warnings.push(w);
                }
                Event::Instruct {
                    stage,
                    index,
                    total,
                    label,
                    sentence,
                    lines,
                } => {
                    s.instruct_seq += 1;
                    log_line(
                        &mut s.progress,
                        format!(
                            "{} station {}/{} {label}: {sentence}",
                            stage.as_str(),
                            index + 1,
                            total
                        ),
                    );
                    if let Rig::Tcp { host, port, .. } = &s.rig {
                        let (host, port, seq) = (host.clone(), *port, s.instruct_seq);
                        let (tx, timeouts) = (self.done_tx.clone(), self.config.tcp);
                        tokio::spawn(async move {
                            let result = drive_tcp(&host, port, &lines, timeouts).await;
                            let _ = tx.send(Completion::Rig { id, seq, result });
                        });
                    }
                }
                Event::Collecting { stage, index } => log_line(
                    &mut s.progress,
                    format!(
                        "{} station {}: still, collecting",
                        stage.as_str(),
                        index + 1
                    ),
                ),
                Event::Progress { .. } => s.dirty = false,
                Event::StationRejected {
                    stage,
                    index,
                    message,
                    recaptures,
                } => log_line(
                    &mut s.progress,
                    format!(
                        "{} station {} re-captured ({recaptures}): {message}",
                        stage.as_str(),
                        index + 1
                    ),
                ),
                Event::StationDone {
                    stage,
                    index,
                    station,
                } => {
                    log_line(&mut s.progress, station_line(stage, index, &station));
                    writes.push(CalibrationWrite::Station {
                        session: id,
                        station: Box::new(StoredStation {
                            stage: stage.as_str().to_string(),
                            index,
                            station,
                            truth_unknown: fixture_free,
                        }),
                        at_ms: unix_ms(),
                    });
                }
                Event::Solved(Solved { report, params }) => {
                    log_line(
                        &mut s.progress,
                        format!(
                            "solved: condition number {}, residual RMS {}",
                            fmt_opt(report.condition_number),
                            fmt_opt(report.residual_rms)
                        ),
                    );
                    s.progress.warnings.extend(report.warnings.iter().cloned());
                    s.progress.report = Some(report);
                    s.progress.params = Some(params);
                }
                Event::Push { params } => {
                    log_line(&mut s.progress, "pushing the solution".to_string());
                    let req = push_request(&s.new, &params);
                    let (pusher, tx, node) =
                        (self.pusher.clone(), self.done_tx.clone(), s.new.node);
                    tokio::spawn(async move {
                        let origin = crate::store::PushOrigin::by(format!(
                            "{}{id}",
                            borelink_api::CALIBRATION_PUSHER_PREFIX
                        ));
                        let result = pusher.push(node, &req, origin).await;
                        let _ = tx.send(Completion::PushStarted { id, result });
                    });
                }
                Event::SetOutput { kind } => {
                    log_line(
                        &mut s.progress,
                        format!("asking the node for {} output", kind.as_str()),
                    );
                    let (tx, node, sensor) = (self.done_tx.clone(), s.new.node, s.new.sensor);
                    let commands = self.commands.clone();
                    tokio::spawn(async move {
                        let result = set_output(&commands, node, sensor, kind).await;
                        let _ = tx.send(Completion::Output { id, kind, result });
                    });
                }
                Event::Verified(report) => {
                    log_line(
                        &mut s.progress,
                        format!(
                            "verified: error before {:.3e}, after {:.3e}, noise floor {:.3e} {}",
                            report.error_before,
                            report.error_after,
                            report.noise_floor,
                            report.unit
                        ),
                    );
                    s.progress.verify = Some(report);
                }
                Event::Done => log_line(&mut s.progress, "done".to_string()),
                Event::Failed { kind, message } => {
                    log_line(
                        &mut s.progress,
                        format!("failed ({}): {message}", kind.as_str()),
                    );
                    s.progress.failure = Some(CalibrationFailure {
                        kind: kind.as_str().to_string(),
                        message,
                    });
                }
                Event::Cancelled => log_line(&mut s.progress, "cancelled".to_string()),
            }
        }
        for w in writes {
            if self
                .store
                .send(StoreMsg::Calibration(Box::new(w)))
                .await
                .is_err()
            {
                tracing::warn!(id, "calibration station not stored: the store is closed");
            }
        }
    }

    fn handle_batch(&mut self, batch: &SampleBatch) {
        let now = self.now();
        for s in self.sessions.values_mut() {
            if s.new.node != batch.origin || s.new.sensor != batch.sensor || s.finished() {
                continue;
            }
            let version = params_version(batch, s.new.triad);
            for sample in capture_samples(batch, &mut s.clock, now) {
                s.machine.handle_sample(
                    now,
                    &StreamSample {
                        kind: batch.kind,
                        params_version: version,
                        sample,
                    },
                );
            }
        }
    }

    fn handle_completion(&mut self, c: Completion) {
        let now = self.now();
        match c {
            Completion::Rig { id, seq, result } => {
                let Some(s) = self.sessions.get_mut(&id) else {
                    return;
                };
                if seq != s.instruct_seq || !matches!(s.machine.state(), State::AwaitingRig { .. })
                {
                    return;
                }
                s.dirty = true;
                match result {
                    Ok(()) => {
                        s.machine.rig_ready(now);
                    }
                    Err(m) => s.machine.rig_failed(m),
                }
            }
            Completion::PushStarted { id, result } => {
                let Some(s) = self.sessions.get_mut(&id) else {
                    return;
                };
                s.dirty = true;
                match result {
                    Ok(a) => {
                        log_line(
                            &mut s.progress,
                            format!("push {} started (version {})", a.push_id, a.version),
                        );
                        s.progress.push = Some(StoredPush {
                            id: Some(a.push_id),
                            version: Some(a.version),
                            outcome: None,
                            reason: None,
                        });
                        s.machine.push_started(a.push_id, a.version);
                    }
                    Err(f) => {
                        let outcome = PushOutcome::Refused {
                            reason: f.message().to_string(),
                        };
                        let (name, reason) = outcome_parts(&outcome);
                        s.progress.push = Some(StoredPush {
                            id: None,
                            version: None,
                            outcome: Some(name.to_string()),
                            reason,
                        });
                        s.machine.push_finished(outcome);
                    }
                }
            }
            Completion::Output { id, kind, result } => {
                let Some(s) = self.sessions.get_mut(&id) else {
                    return;
                };
                if let Err(m) = result {
                    s.dirty = true;
                    log_line(
                        &mut s.progress,
                        format!("asking for {} output failed: {m}", kind.as_str()),
                    );
                }
            }
        }
    }

    /// Reads the state of the pushes sessions wait on; hands final ones to the machines.
    async fn poll_pushes(&mut self) {
        let waiting: Vec<(i64, i64)> = self
            .sessions
            .values()
            .filter_map(|s| s.waits_on_push().map(|p| (s.id, p)))
            .collect();
        for (id, push_id) in waiting {
            let row = match self.read(move |r| r.push(push_id)).await {
                Ok(row) => row,
                Err(e) => {
                    tracing::warn!(id, push_id, error = %e, "calibration: cannot read the push");
                    continue;
                }
            };
            let Some(s) = self.sessions.get_mut(&id) else {
                continue;
            };
            let outcome = match row {
                Some(row) => push_row_outcome(&row),
                None => Some(PushOutcome::Failed {
                    reason: format!("push {push_id} is not in the store"),
                }),
            };
            if let Some(outcome) = outcome {
                let (name, reason) = outcome_parts(&outcome);
                if let Some(p) = s.progress.push.as_mut() {
                    p.outcome = Some(name.to_string());
                    p.reason = reason;
                }
                log_line(&mut s.progress, format!("push {push_id}: {name}"));
                s.dirty = true;
                s.machine.push_finished(outcome);
            }
        }
    }

    async fn handle_request(&mut self, r: Request) {
        match r {
            Request::Create { create, reply } => {
                let answer = self.create(*create).await;
                let _ = reply.send(answer);
            }
            Request::Get { id, reply } => {
                let _ = reply.send(self.sessions.get(&id).map(Session::info));
            }
            Request::List { reply } => {
                let _ = reply.send(self.sessions.values().map(Session::info).collect());
            }
            Request::Confirm { id, confirm, reply } => {
                let done = self.confirm(id, &confirm);
                let _ = reply.send(self.answer_after(id, done).await);
            }
            Request::Cancel { id, reply } => {
                let answer = match self.sessions.get_mut(&id) {
                    None => Err(Refusal::NotFound),
                    Some(s) if s.finished() => Err(Refusal::Conflict(format!(
                        "calibration {id} is already {}",
                        s.machine.state().as_str()
                    ))),
                    Some(s) => {
                        s.machine.cancel();
                        s.dirty = true;
                        Ok(())
                    }
                };
                let _ = reply.send(self.answer_after(id, answer).await);
            }
            Request::Result { id, reply } => {
                let answer = self
                    .sessions
                    .get(&id)
                    .map(|s| super::result(id, &s.new, &s.progress));
                let _ = reply.send(answer);
            }
        }
    }

    /// The answer to an action on session `id`: its info after the action's events, or the
    /// refusal.
    async fn answer_after(
        &mut self,
        id: i64,
        done: Result<(), Refusal>,
    ) -> Result<CalibrationInfo, Refusal> {
        self.after_input().await;
        done?;
        self.sessions
            .get(&id)
            .map(Session::info)
            .ok_or(Refusal::NotFound)
    }

    fn confirm(&mut self, id: i64, c: &ConfirmRequest) -> Result<(), Refusal> {
        let now = self.now();
        let s = self.sessions.get_mut(&id).ok_or(Refusal::NotFound)?;
        let State::AwaitingRig { stage, index } = s.machine.state() else {
            return Err(Refusal::Conflict(format!(
                "calibration {id} is not waiting for the rig (state {})",
                s.machine.state().as_str()
            )));
        };
        if s.rig != Rig::Prompt {
            return Err(Refusal::Conflict(format!(
                "calibration {id} drives its rig itself ({})",
                s.rig
            )));
        }
        if c.stage != stage.as_str() || c.index != index {
            return Err(Refusal::Conflict(format!(
                "calibration {id} waits for {} station {index}, not {} station {}",
                stage.as_str(),
                c.stage,
                c.index
            )));
        }
        s.dirty = true;
        s.machine.rig_ready(now);
        Ok(())
    }

    async fn create(&mut self, c: Create) -> Result<CalibrationInfo, Refusal> {
        let Create {
            mut session,
            plan,
            rig,
        } = c;
        if let Some(other) = self
            .sessions
            .values()
            .find(|s| !s.finished() && s.new.node == session.node && s.new.sensor == session.sensor)
        {
            return Err(Refusal::Conflict(format!(
                "node {} sensor {} already has an active calibration ({})",
                session.node, session.sensor, other.id
            )));
        }
        session.reference = session_reference(&self.store, &self.reader, &session)
            .await
            .map_err(|e| Refusal::Internal(format!("cannot read the reference session: {e}")))?;
        let machine = Calibration::new(spec(&session, plan), self.now()).map_err(|e| match e {
            CalibrationError::PlanRefused { errors } => Refusal::PlanRefused {
                message: format!(
                    "plan {} cannot determine the parameters: {}",
                    session.plan_name,
                    errors.join("; ")
                ),
                errors,
            },
            CalibrationError::Invalid(m) => Refusal::BadRequest(m),
        })?;
        let (done, total) = machine.stage_totals();
        let progress = SessionProgress {
            state: machine.state().as_str().to_string(),
            stations_done: done,
            stations_total: total,
            updated_ms: session.created_ms,
            ..SessionProgress::default()
        };
        let id = self
            .store
            .new_calibration(session.clone(), progress.clone())
            .await
            .map_err(|e| Refusal::Internal(format!("cannot store the session: {e}")))?;
        tracing::info!(
            id,
            node = session.node,
            sensor = session.sensor,
            triad = session.triad.as_str(),
            plan = %session.plan_name,
            rig = %rig,
            "calibration session created"
        );
        self.hold(id, session, rig, machine, progress);
        self.after_input().await;
        self.sessions
            .get(&id)
            .map(Session::info)
            .ok_or(Refusal::NotFound)
    }

    /// Runs a new or resumed session (its progress written at the next drain).
    fn hold(
        &mut self,
        id: i64,
        new: NewSession,
        rig: Rig,
        machine: Calibration,
        progress: SessionProgress,
    ) {
        let session = Session {
            id,
            new,
            rig,
            machine,
            progress,
            instruct_seq: 0,
            dirty: true,
            clock: MeasuredClock::new(),
        };
        self.sessions.insert(id, session);
    }

    /// Rebuilds every unfinished stored session.
    async fn resume_all(&mut self) -> Result<(), StoreError> {
        let ids = self
            .read(|r| r.unfinished_calibrations(&state::FINISHED))
            .await?;
        for id in ids {
            let loaded = self
                .read(move |r| {
                    let row = r.calibration(id)?;
                    let stations = r.calibration_stations(id)?;
                    let push = match row
                        .as_ref()
                        .and_then(|row| row.progress.push.as_ref())
                        .filter(|p| p.outcome.is_none())
                        .and_then(|p| p.id)
                    {
                        Some(push_id) => r.push(push_id)?,
                        None => None,
                    };
                    Ok((row, stations, push))
                })
                .await;
            match loaded {
                Ok((Some(row), stations, push)) => self.resume_one(row, stations, push).await,
                Ok((None, ..)) => {}
                Err(e) => {
                    let message = format!("cannot resume after the gateway restart: {e}");
                    self.fail_stored(id, failure::CAPTURE_FAILED, message).await;
                }
            }
        }
        Ok(())
    }

    async fn resume_one(
        &mut self,
        row: SessionRow,
        stations: Vec<StoredStation>,
        push_row: Option<borelink_api::PushInfo>,
    ) {
        let SessionRow {
            id,
            session,
            mut progress,
        } = row;
        let fail = |kind: &'static str, why: String| (kind, why);
        let built =
            (|| {
                let rig: Rig = session.rig.parse().map_err(|e: super::rig::BadRig| {
                    fail(failure::CAPTURE_FAILED, e.to_string())
                })?;
                let plan = Plan::from_toml_str(&session.plan_text, &session.plan_name)
                    .map_err(|e| fail(failure::PLAN_REFUSED, e.to_string()))?;
                let mut resume = Resume {
                    calibrate: Vec::new(),
                    solved: None,
                    push: None,
                    verify_raw: Vec::new(),
                    verify_corrected: Vec::new(),
                };
                for st in stations {
                    let list = match Stage::from_name(&st.stage) {
                        Some(Stage::Calibrate) => &mut resume.calibrate,
                        Some(Stage::VerifyRaw) => &mut resume.verify_raw,
                        Some(Stage::VerifyCorrected) => &mut resume.verify_corrected,
                        None => {
                            return Err(fail(
                                failure::CAPTURE_FAILED,
                                format!("a stored station has an unknown stage {:?}", st.stage),
                            ))
                        }
                    };
                    // Stored in index order; only a contiguous prefix is usable.
                    if st.index == list.len() {
                        list.push(st.station);
                    }
                }
                if let (Some(report), Some(params)) = (progress.report.clone(), progress.params) {
                    resume.solved = Some(Solved { report, params });
                }
                if let Some(p) = &mut progress.push {
                    let mut outcome = stored_outcome(p);
                    if outcome.is_none() {
                        outcome = push_row.as_ref().and_then(push_row_outcome);
                        if let Some(o) = &outcome {
                            let (name, reason) = outcome_parts(o);
                            p.outcome = Some(name.to_string());
                            p.reason = reason;
                        }
                    }
                    // A push refused before signing has no id: its session failed at once, so it
                    // is never resumed.
                    if let (Some(id), Some(version)) = (p.id, p.version) {
                        resume.push = Some(PushProgress {
                            id,
                            version,
                            outcome,
                        });
                    }
                }
                let machine = Calibration::resume(spec(&session, plan), resume, self.now())
                    .map_err(|e| match e {
                        CalibrationError::PlanRefused { errors } => {
                            fail(failure::PLAN_REFUSED, errors.join("; "))
                        }
                        CalibrationError::Invalid(m) => fail(failure::CAPTURE_FAILED, m),
                    })?;
                Ok((rig, machine))
            })();
        match built {
            Ok((rig, machine)) => {
                tracing::info!(
                    id,
                    node = session.node,
                    sensor = session.sensor,
                    "calibration session resumed"
                );
                log_line(&mut progress, "resumed after a gateway restart".to_string());
                self.hold(id, session, rig, machine, progress);
            }
            Err((kind, why)) => {
                let message = format!("cannot resume after the gateway restart: {why}");
                tracing::warn!(id, %message, "calibration session failed");
                progress.state = state::FAILED.to_string();
                progress.failure = Some(CalibrationFailure {
                    kind: kind.to_string(),
                    message: message.clone(),
                });
                log_line(&mut progress, message);
                progress.updated_ms = unix_ms();
                let msg = StoreMsg::Calibration(Box::new(CalibrationWrite::Progress {
                    id,
                    progress: Box::new(progress),
                }));
                let _ = self.store.send(msg).await;
            }
        }
    }

    /// Marks a stored session that cannot even be read as failed.
    async fn fail_stored(&mut self, id: i64, kind: &str, message: String) {
        tracing::warn!(id, %message, "calibration session failed");
        let msg = StoreMsg::Calibration(Box::new(CalibrationWrite::Fail {
            id,
            kind: kind.to_string(),
            message,
            at_ms: unix_ms(),
        }));
        let _ = self.store.send(msg).await;
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.4}"))
}

fn station_line(stage: Stage, index: usize, c: &CapturedStation) -> String {
    let m = c.station.mean;
    format!(
        "{} station {} {} captured: {} samples (seq {}..={}), mean [{:.5}, {:.5}, {:.5}]",
        stage.as_str(),
        index + 1,
        c.station.label,
        c.station.n,
        c.range.first_seq,
        c.range.last_seq,
        m[0],
        m[1],
        m[2]
    )
}

/// Asks node `node` to send `kind` output for `sensor` (the downlink command) and waits for
/// its final state (the machine itself watches for samples of that kind).
async fn set_output(
    commands: &CommandHandle,
    node: u16,
    sensor: u8,
    kind: SampleKind,
) -> Result<(), String> {
    let mut ticket = commands
        .set_output(node, sensor, kind)
        .await
        .map_err(|e| e.to_string())?;
    match ticket.outcome().await {
        CommandStatus::Applied => Ok(()),
        CommandStatus::Rejected(r) => Err(format!("node {node} rejected the command: {r}")),
        CommandStatus::Failed => Err(format!("node {node} did not acknowledge the command")),
        CommandStatus::Pending => Err("the command ended pending".to_string()),
    }
}

#[cfg(test)]
mod spec_tests {
    use super::*;
    use borelink_calib::Triad;
    use borelink_proto::SampleKind;

    fn session(triad: Triad) -> NewSession {
        NewSession {
            node: 1,
            sensor: 0,
            triad,
            plan_name: String::from("p.toml"),
            plan_text: String::new(),
            rig: String::from("prompt"),
            push: false,
            verify: false,
            samples: None,
            settle_s: None,
            rate_hz: 100.0,
            restore_output: SampleKind::Raw,
            reference: None,
            created_ms: 0,
        }
    }

    fn plan(file: &str, extra: &str) -> Plan {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/plans/");
        let text = std::fs::read_to_string(format!("{path}{file}")).unwrap();
        Plan::from_toml_str(&format!("{extra}{text}"), file).unwrap()
    }

    #[test]
    fn accelerometer_sessions_solve_with_the_plans_orientation_prior() {
        // On by default (0.5°), the plan's value otherwise, off with 0; never for a gyro.
        let s = spec(&session(Triad::Accel), plan("six-position.toml", ""));
        assert_eq!(s.solve.orientation_prior_deg, Some(0.5));
        let p = plan("six-position.toml", "orientation_prior_deg = 1.0\n");
        assert_eq!(
            spec(&session(Triad::Accel), p).solve.orientation_prior_deg,
            Some(1.0)
        );
        let p = plan("six-position.toml", "orientation_prior_deg = 0\n");
        assert_eq!(
            spec(&session(Triad::Accel), p).solve.orientation_prior_deg,
            None
        );
        let p = plan("turntable-200.toml", "");
        assert_eq!(
            spec(&session(Triad::Gyro), p).solve.orientation_prior_deg,
            None
        );
    }
}
