//! One calibration session end to end, sans-IO: [`Calibration`] runs a plan's stations from
//! the node's raw output ([`Stage::Calibrate`]), solves, asks the host to push the solution,
//! and verifies it: the verification stations from the raw output ([`Stage::VerifyRaw`]),
//! then, once the node has switched to corrected output, the same stations again from the
//! node's own correction stage ([`Stage::VerifyCorrected`]), then it asks for the node's
//! previous output kind. It is fed samples ([`StreamSample`]), `now` and the host's answers
//! (rig ready, push started and finished) and emits [`Event`]s; it does no I/O.
//!
//! Each stage is a [`SessionCapture`] over station specs built by one function
//! ([`station_spec`]); the solve is `borelink_calib::solve`, the report
//! [`borelink_calib::SolveReport::from_solution`], the verification
//! [`VerifyReport::from_stations`]. The interface is the issue-10 contract
//! (`prompts/i10-machine.md`); states, events and resume rules are in
//! `docs/calibration.md`, "The session machine".

mod fixture_free;
mod known_angle;
mod spec;

use alloc::boxed::Box;
use alloc::collections::VecDeque;
use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;

use borelink_calib::{Plan, SolveOptions, SolveReport, Station, TriadParams};

use crate::session::{PlannedStation, SessionCapture, SessionEvent, SessionPhase};
use crate::station::{CaptureSample, CapturedStation, Phase};
use crate::time::{Duration, Instant};
use crate::verify::{VerifyReport, VerifyStation};

pub use borelink_proto::SampleKind;
pub use spec::station_spec;
use spec::Instruction;

/// How long the machine waits for the first sample of a requested output kind before it
/// asks again ([`Event::SetOutput`]).
pub const OUTPUT_SWITCH_TIMEOUT: Duration = Duration::from_secs(10);
/// Times [`Event::SetOutput`] is re-emitted after the first before the session fails with
/// [`FailureKind::VerifyFailed`].
pub const OUTPUT_SWITCH_RETRIES: u32 = 3;

/// What the session is told at creation.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSpec {
    /// The node.
    pub node: u16,
    /// Sensor index on the node.
    pub sensor: u8,
    /// The plan (its triad is the session's).
    pub plan: Plan,
    /// Push the solution.
    pub push: bool,
    /// Verify the pushed solution (requires `push`).
    pub verify: bool,
    /// Overrides `plan.samples`.
    pub samples: Option<u32>,
    /// Overrides `plan.settle_s`.
    pub settle_s: Option<f64>,
    /// The node's sample rate, Hz (turns the stillness `window_s` into samples).
    pub rate_hz: f64,
    /// Solver settings.
    pub solve: SolveOptions,
    /// Output kind to ask for after verification (what the node sent before).
    pub restore_output: SampleKind,
    /// Corrected verification means of another sensor of the same node (same triad), for
    /// [`VerifyReport::agreement`]: (sensor, stations).
    pub reference: Option<(u8, Vec<VerifyStation>)>,
}

/// A stage of a session: a list of stations captured from one output kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// The plan's stations, raw output.
    Calibrate,
    /// The verification stations, raw output.
    VerifyRaw,
    /// The verification stations, the node's corrected output under the pushed set.
    VerifyCorrected,
}

impl Stage {
    /// The stages in order.
    pub const ALL: [Stage; 3] = [Stage::Calibrate, Stage::VerifyRaw, Stage::VerifyCorrected];

    /// `"calibrate"`, `"verify_raw"` or `"verify_corrected"` (the values of
    /// `borelink_api::calibration::stage`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Stage::Calibrate => "calibrate",
            Stage::VerifyRaw => "verify_raw",
            Stage::VerifyCorrected => "verify_corrected",
        }
    }

    /// The stage named `name` ([`Stage::as_str`]).
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.as_str() == name)
    }

    /// The output kind the stage captures from.
    pub const fn kind(self) -> SampleKind {
        match self {
            Stage::Calibrate | Stage::VerifyRaw => SampleKind::Raw,
            Stage::VerifyCorrected => SampleKind::Corrected,
        }
    }

    fn index(self) -> usize {
        match self {
            Stage::Calibrate => 0,
            Stage::VerifyRaw => 1,
            Stage::VerifyCorrected => 2,
        }
    }
}

/// Where a session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Waiting for [`Calibration::rig_ready`] for a station.
    AwaitingRig {
        /// Stage.
        stage: Stage,
        /// Station index within the stage.
        index: usize,
    },
    /// Capturing a station.
    Capturing {
        /// Stage.
        stage: Stage,
        /// Station index within the stage.
        index: usize,
    },
    /// After [`Event::Push`], until [`Calibration::push_finished`].
    Pushing,
    /// After [`Event::SetOutput`], until a sample of that kind arrives.
    SwitchingOutput {
        /// The kind asked for.
        to: SampleKind,
    },
    /// Finished.
    Done,
    /// Failed ([`Event::Failed`] said why).
    Failed,
    /// Cancelled.
    Cancelled,
}

impl State {
    /// The `borelink_api::calibration::state` name.
    pub const fn as_str(self) -> &'static str {
        match self {
            State::AwaitingRig { .. } => "awaiting_rig",
            State::Capturing { .. } => "capturing",
            State::Pushing => "pushing",
            State::SwitchingOutput { .. } => "switching_output",
            State::Done => "done",
            State::Failed => "failed",
            State::Cancelled => "cancelled",
        }
    }

    /// Done, failed or cancelled: nothing changes any more.
    pub const fn is_finished(self) -> bool {
        matches!(self, State::Done | State::Failed | State::Cancelled)
    }
}

/// Why a session failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FailureKind {
    /// A calibration station could not be captured, or the rig failed.
    CaptureFailed,
    /// The fit is refused (rank deficient...) or the gateway refused it before signing.
    SolveRefused,
    /// The node refused the signed set.
    PushRejected,
    /// The push was never acknowledged.
    PushFailed,
    /// A verification station failed, or the node did not switch its output.
    VerifyFailed,
}

impl FailureKind {
    /// The `borelink_api::calibration::failure` name.
    pub const fn as_str(self) -> &'static str {
        match self {
            FailureKind::CaptureFailed => "capture_failed",
            FailureKind::SolveRefused => "solve_refused",
            FailureKind::PushRejected => "push_rejected",
            FailureKind::PushFailed => "push_failed",
            FailureKind::VerifyFailed => "verify_failed",
        }
    }
}

/// How a push ended, as the host tells [`Calibration::push_finished`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PushOutcome {
    /// The gateway refused the set before signing (the node would refuse it by content):
    /// the session fails with [`FailureKind::SolveRefused`].
    Refused {
        /// Why.
        reason: String,
    },
    /// The node applied it; `version` is the signed set's version.
    Applied {
        /// The set's version.
        version: u64,
    },
    /// The node refused the signed set (its `RejectReason` name).
    Rejected {
        /// The reason's name.
        reason: String,
    },
    /// Never acknowledged before the deadline.
    Failed {
        /// Why.
        reason: String,
    },
}

/// One delivered sample of the session's sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamSample {
    /// Raw or corrected output.
    pub kind: SampleKind,
    /// Parameter-set version of this triad active when the sample was taken (from the
    /// batch).
    pub params_version: u64,
    /// The sample.
    pub sample: CaptureSample,
}

/// What the host persisted, to resume a session after a restart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Resume {
    /// Calibration stations captured, in plan order.
    pub calibrate: Vec<CapturedStation>,
    /// Set once solved.
    pub solved: Option<Solved>,
    /// Set once a push was started.
    pub push: Option<PushProgress>,
    /// Verification stations captured from the raw output, in plan order.
    pub verify_raw: Vec<CapturedStation>,
    /// Verification stations captured from the corrected output, in plan order.
    pub verify_corrected: Vec<CapturedStation>,
}

/// The solve of a session.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Solved {
    /// The solver's report.
    pub report: SolveReport,
    /// The parameters to push.
    pub params: TriadParams,
}

/// A started push.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PushProgress {
    /// The host's push id.
    pub id: i64,
    /// The signed set's version.
    pub version: u64,
    /// How it ended, once it did.
    pub outcome: Option<PushOutcome>,
}

/// What a session reports.
// The stations and reports are moved out once each; boxing them would only add an
// allocation and change the contract's shape.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Before any capture: a plan-check warning (e.g. `b_z` cannot be separated from
    /// `M_zz`).
    Warning(String),
    /// Set the rig, then call [`Calibration::rig_ready`].
    Instruct {
        /// Stage.
        stage: Stage,
        /// Station index within the stage.
        index: usize,
        /// Stations in the stage.
        total: usize,
        /// Station label.
        label: String,
        /// For an operator (`RigStep::sentence`).
        sentence: String,
        /// For a rig controller (`RigStep::control_lines`, the sensor index as text).
        lines: Vec<String>,
    },
    /// Stillness found, collection started.
    Collecting {
        /// Stage.
        stage: Stage,
        /// Station index.
        index: usize,
    },
    /// Collection progress (at most every 250 ms per station).
    Progress {
        /// Stage.
        stage: Stage,
        /// Station index.
        index: usize,
        /// Samples collected.
        collected: usize,
        /// Samples needed.
        needed: usize,
    },
    /// The station's samples were dropped; it is being re-captured.
    StationRejected {
        /// Stage.
        stage: Stage,
        /// Station index.
        index: usize,
        /// Why, for the operator.
        message: String,
        /// Re-captures of this station so far.
        recaptures: u32,
    },
    /// A station is complete: persist it.
    StationDone {
        /// Stage.
        stage: Stage,
        /// Station index.
        index: usize,
        /// The station.
        station: CapturedStation,
    },
    /// The fit is made (its warnings are in `report.warnings`): persist it.
    Solved(Solved),
    /// Sign and push these parameters, then call [`Calibration::push_started`] and later
    /// [`Calibration::push_finished`].
    Push {
        /// The solution's parameters.
        params: TriadParams,
    },
    /// Ask the node to send this output kind for the sensor. Re-emitted if no sample of that
    /// kind arrives within [`OUTPUT_SWITCH_TIMEOUT`], at most [`OUTPUT_SWITCH_RETRIES`]
    /// times, then the session fails with [`FailureKind::VerifyFailed`].
    SetOutput {
        /// The kind.
        kind: SampleKind,
    },
    /// The verification report: persist it.
    Verified(VerifyReport),
    /// The session is finished.
    Done,
    /// The session failed.
    Failed {
        /// Which failure.
        kind: FailureKind,
        /// Why.
        message: String,
    },
    /// [`Calibration::cancel`] was called.
    Cancelled,
}

/// The current station of a session (awaiting the rig or capturing).
#[derive(Debug, Clone, PartialEq)]
pub struct CurrentStation {
    /// Stage.
    pub stage: Stage,
    /// Index within the stage.
    pub index: usize,
    /// Stations in the stage.
    pub total: usize,
    /// Label.
    pub label: String,
    /// For an operator.
    pub sentence: String,
    /// For a rig controller.
    pub lines: Vec<String>,
    /// `Idle` while awaiting the rig, then the capture's phase.
    pub phase: Phase,
    /// Samples collected in the current attempt.
    pub collected: usize,
    /// Samples needed.
    pub needed: usize,
    /// Re-captures of this station so far.
    pub recaptures: u32,
    /// A known-angle turn's rotation vector and rate; `None` for other stations.
    pub turn: Option<crate::spec::TurnSpec>,
}

/// Why a session cannot be created or resumed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The plan check refused the plan: it cannot determine the parameters.
    #[error("plan refused: {}", errors.join("; "))]
    PlanRefused {
        /// The check's errors.
        errors: Vec<String>,
    },
    /// Anything else wrong with the spec or the resume data.
    #[error("{0}")]
    Invalid(String),
}

/// What a switch of the node's output is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Then {
    /// Capture the verification stations from the corrected output.
    VerifyCorrected,
    /// The node's previous output is back: done.
    Finish,
}

#[derive(Debug, Clone)]
enum Step {
    Capture {
        stage: Stage,
        session: Box<SessionCapture<Instruction>>,
    },
    Pushing,
    Switching {
        to: SampleKind,
        then: Then,
        deadline: Instant,
        /// SetOutput events emitted for this switch.
        sent: u32,
    },
    Done,
    Failed,
    Cancelled,
}

/// One calibration session (see the module doc).
#[derive(Debug, Clone)]
pub struct Calibration {
    spec: CalibrationSpec,
    calibrate: Vec<PlannedStation<Instruction>>,
    /// Empty unless verifying.
    verify: Vec<PlannedStation<Instruction>>,
    step: Step,
    /// The latest `now` the machine was given.
    now: Instant,
    solved: Option<Solved>,
    push: Option<PushProgress>,
    /// The version of the applied push: corrected samples must carry it.
    pushed_version: Option<u64>,
    verify_raw: Vec<CapturedStation>,
    /// Verification stations from the corrected output given to `resume`, used when that
    /// stage starts.
    corrected_resume: Vec<CapturedStation>,
    /// Asked the node for corrected output and not yet back to `restore_output`.
    output_switched: bool,
    /// Stations done when the session ended early (failed, cancelled).
    ended_done: usize,
    ignored: u64,
    /// The last samples fed (as many as the largest turn window; none without turns): a
    /// stage that starts with a turn starts its integration with them.
    recent: VecDeque<StreamSample>,
    recent_cap: usize,
    events: VecDeque<Event>,
}

fn invalid(msg: impl Into<String>) -> CalibrationError {
    CalibrationError::Invalid(msg.into())
}

fn kind_name(k: SampleKind) -> &'static str {
    match k {
        SampleKind::Raw => "raw",
        SampleKind::Corrected => "corrected",
    }
}

/// The stations of one stage, checked.
fn planned(
    spec: &CalibrationSpec,
    stations: &[borelink_calib::PlannedStation],
) -> Result<Vec<PlannedStation<Instruction>>, CalibrationError> {
    stations
        .iter()
        .map(|s| {
            Ok(PlannedStation {
                spec: station_spec(&spec.plan, s, spec.samples, spec.settle_s, spec.rate_hz)?,
                instruction: Instruction::new(s, spec.sensor),
            })
        })
        .collect()
}

/// Check `captured` against `stations` (labels and truths, not too many); true if complete.
fn check_captured(
    stage: Stage,
    stations: &[PlannedStation<Instruction>],
    captured: &[CapturedStation],
) -> Result<bool, CalibrationError> {
    if captured.is_empty() {
        return Ok(false);
    }
    SessionCapture::resume(stations.to_vec(), captured.to_vec())
        .map_err(|e| invalid(format!("resume, {} stations: {e}", stage.as_str())))?;
    Ok(captured.len() == stations.len())
}

impl Calibration {
    /// A new session. Refuses a plan whose check refuses it
    /// ([`CalibrationError::PlanRefused`] with the check's errors), a station of the other
    /// triad, verify without push, a bad override or rate, a reference that is this sensor,
    /// and station specs that do not validate. First events: a [`Event::Warning`] for each
    /// plan-check warning, then the first [`Event::Instruct`].
    pub fn new(spec: CalibrationSpec, now: Instant) -> Result<Self, CalibrationError> {
        let (mut c, warnings) = Self::build(spec, now)?;
        c.events.extend(warnings.into_iter().map(Event::Warning));
        c.start_stage(Stage::Calibrate, Vec::new());
        Ok(c)
    }

    /// A session resumed from what the host persisted (the plan-check warnings are not
    /// repeated). Captured stations are not captured again, a solved session is not solved
    /// again, a push with an outcome proceeds from it, a push without one waits for
    /// [`push_finished`](Self::push_finished), verification resumes at its first missing
    /// station (re-emitting `SetOutput(Corrected)` first when resuming in
    /// [`Stage::VerifyCorrected`]). Refuses what [`new`](Self::new) refuses and resume data
    /// that does not fit the spec and plan.
    pub fn resume(
        spec: CalibrationSpec,
        resume: Resume,
        now: Instant,
    ) -> Result<Self, CalibrationError> {
        let (mut c, _) = Self::build(spec, now)?;
        let Resume {
            calibrate,
            solved,
            push,
            verify_raw,
            verify_corrected,
        } = resume;
        let verifying = !verify_raw.is_empty() || !verify_corrected.is_empty();
        if !c.spec.verify && verifying {
            return Err(invalid(
                "resume: verification stations, but no verification asked",
            ));
        }
        let calibrated = check_captured(Stage::Calibrate, &c.calibrate, &calibrate)?;
        let raw_done = check_captured(Stage::VerifyRaw, &c.verify, &verify_raw)?;
        check_captured(Stage::VerifyCorrected, &c.verify, &verify_corrected)?;
        if !raw_done && !verify_corrected.is_empty() {
            return Err(invalid(
                "resume: corrected verification stations before the raw ones are complete",
            ));
        }
        if !c.spec.push && push.is_some() {
            return Err(invalid("resume: a push, but no push asked"));
        }
        let Some(solved) = solved else {
            if push.is_some() || verifying {
                return Err(invalid("resume: a push or verification before the solve"));
            }
            c.start_stage(Stage::Calibrate, calibrate);
            return Ok(c);
        };
        if !calibrated {
            return Err(invalid(format!(
                "resume: solved with {} of {} stations captured",
                calibrate.len(),
                c.calibrate.len()
            )));
        }
        c.solved = Some(solved);
        if !c.spec.push {
            c.finish();
            return Ok(c);
        }
        let outcome = push.as_ref().and_then(|p| p.outcome.clone());
        if verifying && !matches!(outcome, Some(PushOutcome::Applied { .. })) {
            return Err(invalid(
                "resume: verification stations without an applied push",
            ));
        }
        match push {
            None => c.start_push(),
            Some(p) => {
                c.push = Some(p);
                c.step = Step::Pushing;
                if let Some(o) = outcome {
                    c.verify_raw = verify_raw;
                    c.corrected_resume = verify_corrected;
                    c.apply_outcome(o);
                }
            }
        }
        Ok(c)
    }

    fn build(spec: CalibrationSpec, now: Instant) -> Result<(Self, Vec<String>), CalibrationError> {
        if spec.verify && !spec.push {
            return Err(invalid("verification needs the push"));
        }
        let check = spec.plan.check();
        if check.refused() {
            return Err(CalibrationError::PlanRefused {
                errors: check.errors,
            });
        }
        if let Some((s, _)) = &spec.reference {
            if *s == spec.sensor {
                return Err(invalid(format!(
                    "the reference sensor {s} is the sensor being calibrated"
                )));
            }
        }
        let calibrate = planned(&spec, &spec.plan.expanded())?;
        if calibrate.is_empty() {
            return Err(invalid("the plan has no stations"));
        }
        let verify = if spec.verify {
            let v = planned(&spec, &spec.plan.verify_stations())?;
            if v.is_empty() {
                return Err(invalid("the plan has no verification stations"));
            }
            v
        } else {
            Vec::new()
        };
        let c = Calibration {
            spec,
            calibrate,
            verify,
            step: Step::Done,
            now,
            solved: None,
            push: None,
            pushed_version: None,
            verify_raw: Vec::new(),
            corrected_resume: Vec::new(),
            output_switched: false,
            ended_done: 0,
            ignored: 0,
            recent: VecDeque::new(),
            recent_cap: 0,
            events: VecDeque::new(),
        };
        let mut c = c;
        c.recent_cap = c
            .calibrate
            .iter()
            .chain(&c.verify)
            .filter(|p| p.spec.turn.is_some())
            .map(|p| p.spec.window)
            .max()
            .unwrap_or(0);
        Ok((c, check.warnings))
    }

    /// The spec.
    pub fn spec(&self) -> &CalibrationSpec {
        &self.spec
    }

    /// Where the session is.
    pub fn state(&self) -> State {
        match &self.step {
            Step::Capture { stage, session } => match session.phase() {
                SessionPhase::Capturing { index } => State::Capturing {
                    stage: *stage,
                    index,
                },
                SessionPhase::AwaitingRig { index } => State::AwaitingRig {
                    stage: *stage,
                    index,
                },
                // A session's end is handled as it happens: never observed here.
                SessionPhase::Done
                | SessionPhase::Failed { .. }
                | SessionPhase::Cancelled { .. } => State::AwaitingRig {
                    stage: *stage,
                    index: session.captured().len(),
                },
            },
            Step::Pushing => State::Pushing,
            Step::Switching { to, .. } => State::SwitchingOutput { to: *to },
            Step::Done => State::Done,
            Step::Failed => State::Failed,
            Step::Cancelled => State::Cancelled,
        }
    }

    fn stage_len(&self, stage: Stage) -> usize {
        match stage {
            Stage::Calibrate => self.calibrate.len(),
            Stage::VerifyRaw | Stage::VerifyCorrected => self.verify.len(),
        }
    }

    fn done_count(&self) -> usize {
        let upto = |n: usize| Stage::ALL[..n].iter().map(|s| self.stage_len(*s)).sum();
        match &self.step {
            Step::Capture { stage, session } => upto(stage.index()) + session.captured().len(),
            Step::Pushing => upto(1),
            Step::Switching {
                then: Then::VerifyCorrected,
                ..
            } => upto(2) + self.corrected_resume.len(),
            Step::Switching {
                then: Then::Finish, ..
            }
            | Step::Done => upto(3),
            Step::Failed | Step::Cancelled => self.ended_done,
        }
    }

    /// Stations captured and stations to capture, over all stages.
    pub fn stage_totals(&self) -> (usize, usize) {
        let total = self.calibrate.len() + 2 * self.verify.len();
        (self.done_count(), total)
    }

    /// The current station, while awaiting the rig or capturing.
    pub fn current(&self) -> Option<CurrentStation> {
        let Step::Capture { stage, session } = &self.step else {
            return None;
        };
        let (index, capture) = match session.phase() {
            SessionPhase::AwaitingRig { index } => (index, None),
            SessionPhase::Capturing { index } => (index, session.current()),
            _ => return None,
        };
        let p = session.stations().get(index)?;
        Some(CurrentStation {
            stage: *stage,
            index,
            total: session.stations().len(),
            label: p.instruction.label.clone(),
            sentence: p.instruction.sentence.clone(),
            lines: p.instruction.lines.clone(),
            phase: capture.map_or(Phase::Idle, |c| c.phase()),
            collected: capture.map_or(0, |c| c.collected()),
            needed: p.spec.samples,
            recaptures: capture.map_or(0, |c| {
                u32::try_from(c.recaptures().len()).unwrap_or(u32::MAX)
            }),
            turn: p.spec.turn,
        })
        .map(|mut c| {
            // A known-angle turn: its capture runs from the instruction on.
            if let Some(t) = session.current_turn() {
                if matches!(session.phase(), SessionPhase::Capturing { .. }) {
                    c.phase = t.phase();
                }
                c.collected = t.collected();
                c.recaptures = u32::try_from(t.recaptures().len()).unwrap_or(u32::MAX);
            }
            c
        })
    }

    /// The solve, once made.
    pub fn solved(&self) -> Option<&Solved> {
        self.solved.as_ref()
    }

    /// The push, once started.
    pub fn push(&self) -> Option<&PushProgress> {
        self.push.as_ref()
    }

    /// Samples ignored while capturing because of their kind, or (corrected) their
    /// parameter-set version.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// The rig is set for the instructed station: start capturing it. False (nothing done)
    /// unless awaiting the rig.
    pub fn rig_ready(&mut self, now: Instant) -> bool {
        self.tick(now);
        let Step::Capture { session, .. } = &mut self.step else {
            return false;
        };
        let ok = session.rig_ready(now);
        self.drain();
        ok
    }

    /// A rig driver error (rig unreachable, an `err` reply): the session fails with
    /// [`FailureKind::CaptureFailed`]. Ignored unless a station is current.
    pub fn rig_failed(&mut self, message: String) {
        if let Step::Capture { stage, session } = &self.step {
            let index = session.captured().len();
            let msg = format!("{} station {index}: rig: {message}", stage.as_str());
            self.fail(FailureKind::CaptureFailed, msg);
        }
    }

    /// Feed one delivered sample of the session's sensor.
    pub fn handle_sample(&mut self, now: Instant, s: &StreamSample) {
        self.tick(now);
        if self.recent_cap > 0 {
            if self.recent.len() == self.recent_cap {
                self.recent.pop_front();
            }
            self.recent.push_back(*s);
        }
        let capture_stage = match &self.step {
            Step::Capture { stage, .. } => Some(*stage),
            _ => None,
        };
        let wanted = capture_stage.is_some_and(|st| self.wanted(st, s));
        match &mut self.step {
            Step::Capture { session, .. } => {
                if wanted {
                    session.handle_sample(now, &s.sample);
                    self.drain();
                } else {
                    self.ignored = self.ignored.saturating_add(1);
                }
            }
            Step::Switching { to, then, .. } => {
                let (to, then) = (*to, *then);
                let wanted = s.kind == to
                    && (then != Then::VerifyCorrected
                        || Some(s.params_version) == self.pushed_version);
                if wanted {
                    self.switched(then);
                }
            }
            Step::Pushing | Step::Done | Step::Failed | Step::Cancelled => {}
        }
    }

    /// Apply the timers due at `now`.
    pub fn handle_timeout(&mut self, now: Instant) {
        self.tick(now);
        match &mut self.step {
            Step::Capture { session, .. } => {
                session.handle_timeout(now);
                self.drain();
            }
            Step::Switching {
                to, deadline, sent, ..
            } => {
                if now < *deadline {
                    return;
                }
                let to = *to;
                if *sent > OUTPUT_SWITCH_RETRIES {
                    let asked = *sent;
                    if self.output_switched && to == self.spec.restore_output {
                        // Asked for enough: do not ask again on the way out.
                        self.output_switched = false;
                    }
                    self.fail(
                        FailureKind::VerifyFailed,
                        format!(
                            "the node sent no {} sample after {asked} requests, {} s apart",
                            kind_name(to),
                            OUTPUT_SWITCH_TIMEOUT.as_secs()
                        ),
                    );
                    return;
                }
                *sent += 1;
                *deadline = now + OUTPUT_SWITCH_TIMEOUT;
                self.events.push_back(Event::SetOutput { kind: to });
            }
            Step::Pushing | Step::Done | Step::Failed | Step::Cancelled => {}
        }
    }

    /// The next time [`handle_timeout`](Self::handle_timeout) must be called, if any (none
    /// while awaiting the rig or the push: the host owns those waits).
    pub fn poll_timeout(&self) -> Option<Instant> {
        match &self.step {
            Step::Capture { session, .. } => session.poll_timeout(),
            Step::Switching { deadline, .. } => Some(*deadline),
            _ => None,
        }
    }

    /// The host started the push asked for by [`Event::Push`]: its id and the signed set's
    /// version (persist them as the [`PushProgress`]). Ignored unless pushing.
    pub fn push_started(&mut self, id: i64, version: u64) {
        if matches!(self.step, Step::Pushing) {
            self.push = Some(PushProgress {
                id,
                version,
                outcome: None,
            });
        }
    }

    /// The push ended (a [`PushOutcome::Refused`] may come without `push_started`).
    /// Ignored unless pushing.
    pub fn push_finished(&mut self, outcome: PushOutcome) {
        if !matches!(self.step, Step::Pushing) {
            return;
        }
        if let Some(p) = self.push.as_mut() {
            p.outcome = Some(outcome.clone());
        }
        self.apply_outcome(outcome);
    }

    /// Stop the session (ignored once it has ended). If the node was asked for corrected
    /// output, it is asked for `restore_output` first.
    pub fn cancel(&mut self) {
        if self.state().is_finished() {
            return;
        }
        self.end();
        self.step = Step::Cancelled;
        self.events.push_back(Event::Cancelled);
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Whether `s` is a sample `stage` captures from (its kind; for the corrected stage,
    /// the pushed version).
    fn wanted(&self, stage: Stage, s: &StreamSample) -> bool {
        s.kind == stage.kind()
            && (stage != Stage::VerifyCorrected || Some(s.params_version) == self.pushed_version)
    }

    fn tick(&mut self, now: Instant) {
        self.now = self.now.max(now);
    }

    /// Start `stage` with the stations already captured in it.
    fn start_stage(&mut self, stage: Stage, captured: Vec<CapturedStation>) {
        let stations = match stage {
            Stage::Calibrate => self.calibrate.clone(),
            Stage::VerifyRaw | Stage::VerifyCorrected => self.verify.clone(),
        };
        let seed: Vec<CaptureSample> = self
            .recent
            .iter()
            .filter(|s| self.wanted(stage, s))
            .map(|s| s.sample)
            .collect();
        match SessionCapture::resume_seeded(stations, captured, self.now, &seed) {
            Ok(session) => {
                self.step = Step::Capture {
                    stage,
                    session: Box::new(session),
                };
                self.drain();
            }
            // Checked when the session was built or resumed.
            Err(e) => self.fail(
                stage_failure(stage),
                format!("{} stations: {e}", stage.as_str()),
            ),
        }
    }

    /// Translate the current stage's events; act on its end.
    fn drain(&mut self) {
        let (stage, evs) = {
            let Step::Capture { stage, session } = &mut self.step else {
                return;
            };
            let mut evs = Vec::new();
            while let Some(e) = session.poll_event() {
                evs.push(e);
            }
            (*stage, evs)
        };
        for e in evs {
            match e {
                SessionEvent::Instruct { index, instruction } => {
                    self.events.push_back(Event::Instruct {
                        stage,
                        index,
                        total: self.stage_len(stage),
                        label: instruction.label,
                        sentence: instruction.sentence,
                        lines: instruction.lines,
                    })
                }
                SessionEvent::Collecting { index, .. } => {
                    self.events.push_back(Event::Collecting { stage, index })
                }
                SessionEvent::Progress {
                    index,
                    collected,
                    needed,
                } => self.events.push_back(Event::Progress {
                    stage,
                    index,
                    collected,
                    needed,
                }),
                SessionEvent::StationRejected {
                    index,
                    reason,
                    recaptures,
                } => self.events.push_back(Event::StationRejected {
                    stage,
                    index,
                    message: reason.to_string(),
                    recaptures,
                }),
                SessionEvent::StationDone { index, station } => {
                    self.events.push_back(Event::StationDone {
                        stage,
                        index,
                        station,
                    })
                }
                SessionEvent::Done { stations } => {
                    self.stage_done(stage, stations);
                    return;
                }
                SessionEvent::Failed { index, reason } => {
                    let label = self.station_label(stage, index);
                    self.fail(
                        stage_failure(stage),
                        format!("{} station {index} '{label}': {reason}", stage.as_str()),
                    );
                    return;
                }
                SessionEvent::Cancelled { .. } => {}
            }
        }
    }

    fn station_label(&self, stage: Stage, index: usize) -> String {
        let list = match stage {
            Stage::Calibrate => &self.calibrate,
            _ => &self.verify,
        };
        list.get(index)
            .map(|p| p.instruction.label.clone())
            .unwrap_or_default()
    }

    fn stage_done(&mut self, stage: Stage, stations: Vec<CapturedStation>) {
        match stage {
            Stage::Calibrate => self.solve(stations),
            Stage::VerifyRaw => {
                self.verify_raw = stations;
                if self.corrected_resume.len() == self.verify.len() {
                    // Resumed after the corrected stations were all in.
                    let corrected = core::mem::take(&mut self.corrected_resume);
                    self.verified(corrected);
                } else {
                    self.switch_output(SampleKind::Corrected, Then::VerifyCorrected);
                }
            }
            Stage::VerifyCorrected => self.verified(stations),
        }
    }

    fn solve(&mut self, stations: Vec<CapturedStation>) {
        let solved = if self.calibrate.iter().any(|p| p.spec.turn.is_some()) {
            // A known-angle plan: turns and still stations through `calib::known_angle`.
            let records = known_angle::records(&stations, self.spec.rate_hz);
            borelink_calib::solve_known_angle(&records, &self.spec.solve)
                .map(|sol| Solved {
                    report: sol.report(&[]),
                    params: sol.solution.params,
                })
                .map_err(|e| e.to_string())
        } else if self.spec.plan.fixture_free() {
            let st: Vec<Station> = stations.into_iter().map(|c| c.station).collect();
            fixture_free::solve(&self.spec.plan, &st)
        } else {
            let st: Vec<Station> = stations.into_iter().map(|c| c.station).collect();
            borelink_calib::solve(&st, &self.spec.solve)
                .map(|sol| Solved {
                    report: SolveReport::from_solution(&sol, &[]),
                    params: sol.params,
                })
                .map_err(|e| e.to_string())
        };
        match solved {
            Err(e) => self.fail(FailureKind::SolveRefused, format!("solve refused: {e}")),
            Ok(solved) => {
                self.solved = Some(solved.clone());
                self.events.push_back(Event::Solved(solved));
                if self.spec.push {
                    self.start_push();
                } else {
                    self.finish();
                }
            }
        }
    }

    fn start_push(&mut self) {
        if let Some(s) = &self.solved {
            self.events.push_back(Event::Push { params: s.params });
            self.step = Step::Pushing;
        }
    }

    fn apply_outcome(&mut self, outcome: PushOutcome) {
        match outcome {
            PushOutcome::Refused { reason } => self.fail(
                FailureKind::SolveRefused,
                format!("the gateway refused the solution before signing: {reason}"),
            ),
            PushOutcome::Rejected { reason } => self.fail(
                FailureKind::PushRejected,
                format!("the node rejected the parameter set: {reason}"),
            ),
            PushOutcome::Failed { reason } => self.fail(
                FailureKind::PushFailed,
                format!("the push was not acknowledged: {reason}"),
            ),
            PushOutcome::Applied { version } => {
                self.pushed_version = Some(version);
                if self.spec.verify {
                    let raw = core::mem::take(&mut self.verify_raw);
                    self.start_stage(Stage::VerifyRaw, raw);
                } else {
                    self.finish();
                }
            }
        }
    }

    fn switch_output(&mut self, to: SampleKind, then: Then) {
        if then == Then::VerifyCorrected {
            self.output_switched = true;
        }
        self.events.push_back(Event::SetOutput { kind: to });
        self.step = Step::Switching {
            to,
            then,
            deadline: self.now + OUTPUT_SWITCH_TIMEOUT,
            sent: 1,
        };
    }

    fn switched(&mut self, then: Then) {
        match then {
            Then::VerifyCorrected => {
                let captured = core::mem::take(&mut self.corrected_resume);
                self.start_stage(Stage::VerifyCorrected, captured);
            }
            Then::Finish => {
                self.output_switched = false;
                self.finish();
            }
        }
    }

    fn verified(&mut self, corrected: Vec<CapturedStation>) {
        let raw: Vec<Station> = self.verify_raw.iter().map(|c| c.station.clone()).collect();
        let corr: Vec<Station> = corrected.into_iter().map(|c| c.station).collect();
        let reference = self
            .spec
            .reference
            .as_ref()
            .map(|(s, st)| (*s, st.as_slice()));
        let version = self.pushed_version.unwrap_or(0);
        let report = if self.spec.plan.fixture_free() {
            fixture_free::verify(&self.spec.plan, &raw, &corr, version)
        } else {
            VerifyReport::from_stations(self.spec.plan.triad, &raw, &corr, version, reference)
        };
        match report {
            Ok(r) => {
                self.events.push_back(Event::Verified(r));
                self.switch_output(self.spec.restore_output, Then::Finish);
            }
            Err(e) => self.fail(FailureKind::VerifyFailed, format!("verification: {e}")),
        }
    }

    fn finish(&mut self) {
        self.step = Step::Done;
        self.events.push_back(Event::Done);
    }

    /// Before an early end: remember the count, ask for the previous output back.
    fn end(&mut self) {
        self.ended_done = self.done_count();
        if self.output_switched {
            self.output_switched = false;
            self.events.push_back(Event::SetOutput {
                kind: self.spec.restore_output,
            });
        }
    }

    fn fail(&mut self, kind: FailureKind, message: String) {
        self.end();
        self.step = Step::Failed;
        self.events.push_back(Event::Failed { kind, message });
    }
}

/// The failure of a station capture in `stage`.
fn stage_failure(stage: Stage) -> FailureKind {
    match stage {
        Stage::Calibrate => FailureKind::CaptureFailed,
        Stage::VerifyRaw | Stage::VerifyCorrected => FailureKind::VerifyFailed,
    }
}

#[cfg(test)]
mod tests;
