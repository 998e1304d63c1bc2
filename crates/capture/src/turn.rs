//! One known-angle turn's capture, sans-IO: [`TurnCapture`] is fed the node's delivered
//! samples ([`CaptureSample`], with the time each was measured on the capture's clock) and
//! `now`, and integrates the gyroscope over a window that contains the whole turn and
//! otherwise only still samples, so `∫meas dt = M·θ + b·T` holds for it
//! (`borelink_calib::known_angle`). It reports through the same [`CaptureEvent`]s as
//! [`crate::StationCapture`]; its result is a [`CapturedStation`] carrying the
//! [`TurnRecord`].
//!
//! Timing. The host tells the capture when the rig was told to turn ([`TurnCapture::
//! instruct`], the session's `Instruct`) and when the rig said it is turning
//! ([`TurnCapture::start`], `rig_ready`: a `tcp://` rig's `ok` comes once the turn has
//! begun). Samples arrive late (link delay), and the time each carries is the host's
//! estimate of when it was measured ([`crate::MeasuredClock`]: never earlier than the true
//! time). So:
//!
//! - **Start**: a sample measured at or before the instruction was measured before the turn
//!   can have begun. The capture keeps the last `window` consecutive samples in a ring at
//!   all times (the session seeds it with the samples it saw before the instruction); when
//!   the first sample measured after the instruction arrives, the ring's samples measured
//!   at or before it (at most `window`) are the pre-turn window, and the integration
//!   starts at its first sample. Those measured up to two sample periods (the ring's mean
//!   spacing) before the instruction must be at least [`MIN_PRE_SAMPLES`] and still
//!   (every gyroscope axis' std within the limit, and the accelerometer's if the spec
//!   checks it): a sample's time may be the start of its period and is rounded to the
//!   node's milliseconds, so the last one or two may already carry the turn's start.
//!   Their mean is the pre-turn rate (the bias, roughly).
//! - **End**: once the rig is ready and the turn's expected duration `|angle|/rate` has
//!   passed since (`ready + |angle|/rate`, the latest a turn at the planned rate can end),
//!   the integration ends at the first sample that completes a still window: `window`
//!   consecutive samples all measured after that time, each axis' std within the gyroscope
//!   limit and each axis' mean within the same limit of the pre-turn mean (a turn at a
//!   constant rate has a small std, not a small mean). `T` is the integrated span.
//!   Waiting for rest before a re-do uses the same window, against the last pre-turn mean
//!   seen (std only before any).
//! - **Angle check**: the measured angle, `∫meas dt − pre_mean·T`, must have a norm within
//!   [`ANGLE_RATIO_MIN`]..=[`ANGLE_RATIO_MAX`] times the planned angle's (a rig that did not
//!   turn gives ≈ 0).
//!
//! A turn is re-done (a [`CaptureEvent::Rejected`], after which the session instructs the
//! rig again: a second turn by the same angle is as good, a gyroscope does not care about
//! the orientation) on a sequence gap, a node restart, a non-finite sample, a time that does
//! not increase, silence while integrating, a pre-turn window that is not still, a turn that
//! does not end within the station timeout after the rig was ready, or an angle that fails
//! the check. Before the `Rejected` the capture waits until the sensor is still (a still
//! window measured after the expected end), so the next instruction starts from rest; a
//! sensor never at rest again fails the station (`NotStill`, `NotAtRest`) after the timeout, as do more
//! than `max_recaptures` re-dos (`TooManyRecaptures`).
//!
//! Memory: the ring (`window` samples), the integrator (O(1)), the re-capture reasons.

use alloc::boxed::Box;
use alloc::collections::VecDeque;
use alloc::vec::Vec;

use borelink_calib::known_angle::{AngleIntegrator, TurnRecord};
use borelink_calib::{Station, Triad, Vec3};

use crate::continuity::{continuity, Continuity};
use crate::spec::{SpecError, StationSpec, TurnSpec};
use crate::station::{
    CaptureEvent, CaptureSample, CapturedStation, Exceedance, Failure, Phase, Recapture,
    SampleRange, DEFAULT_PROGRESS_INTERVAL,
};
use crate::time::{Duration, Instant};

/// The measured angle's norm must be at least this times the planned one.
pub const ANGLE_RATIO_MIN: f64 = 0.5;
/// The measured angle's norm must be at most this times the planned one.
pub const ANGLE_RATIO_MAX: f64 = 2.0;
/// Fewest samples measured before the instruction that start an integration.
pub const MIN_PRE_SAMPLES: usize = 2;

/// Where a turn capture is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Not instructed yet: samples only fill the ring.
    Idle,
    /// Instructed: waiting for the first sample measured after the instruction.
    PreTurn,
    /// Integrating.
    Turning,
    /// A reason to re-do the turn was found: waiting for the sensor to be still.
    Recovering,
    Done,
    Failed,
}

/// Captures one known-angle turn. See the module doc.
#[derive(Debug, Clone)]
pub struct TurnCapture {
    spec: StationSpec,
    turn: TurnSpec,
    limit: f64,
    step: Step,
    progress_interval: Duration,
    instructed: Instant,
    ready: Option<Instant>,
    /// Deadline of the current attempt (from `start`) or of the recovery.
    deadline: Option<Instant>,
    /// Why the turn is being re-done (while recovering).
    pending: Option<Recapture>,
    position: Option<(u32, u32)>,
    last_time: Option<Instant>,
    last_sample_at: Instant,
    /// The last `window` consecutive samples.
    ring: VecDeque<CaptureSample>,
    /// Consecutive samples (ending with the last) measured after the expected end.
    after_end: usize,
    pre_mean: Vec3,
    pre_var: Vec3,
    /// The pre-turn mean of the latest attempt that had one: the rate at rest, which a
    /// recovery's still window must match too (a constant-rate turn has a small std).
    rest: Option<Vec3>,
    integrator: Option<AngleIntegrator>,
    first: (u32, u32),
    last_progress: Option<Instant>,
    recaptures: Vec<Recapture>,
    ignored: u64,
    events: VecDeque<CaptureEvent>,
}

fn norm(v: &Vec3) -> f64 {
    libm::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}

fn secs(t: Instant) -> f64 {
    // µs since the origin: exact in f64 below 2^53 µs (285 years).
    t.as_micros() as f64 * 1e-6
}

/// Mean and sample variance (n − 1) per axis of `v`, two-pass.
fn mean_var<'a>(v: impl Iterator<Item = &'a [f64; 3]> + Clone) -> (Vec3, Vec3, usize) {
    let mut mean = [0.0; 3];
    let mut n = 0usize;
    for x in v.clone() {
        for k in 0..3 {
            mean[k] += x[k];
        }
        n += 1;
    }
    if n == 0 {
        return ([0.0; 3], [0.0; 3], 0);
    }
    for m in mean.iter_mut() {
        *m /= n as f64;
    }
    let mut var = [0.0; 3];
    if n > 1 {
        for x in v {
            for k in 0..3 {
                let d = x[k] - mean[k];
                var[k] += d * d;
            }
        }
        for s in var.iter_mut() {
            *s /= (n - 1) as f64;
        }
    }
    (mean, var, n)
}

impl TurnCapture {
    /// A capture for `spec` (validated; it must carry a [`TurnSpec`]), idle until
    /// [`instruct`](Self::instruct).
    pub fn new(spec: StationSpec) -> Result<Self, SpecError> {
        spec.validate()?;
        let (Some(turn), Some(limit)) = (spec.turn, spec.gyro_std_max) else {
            return Err(SpecError::Threshold {
                label: spec.label.clone(),
                what: "not a turn station",
            });
        };
        Ok(TurnCapture {
            ring: VecDeque::with_capacity(spec.window),
            spec,
            turn,
            limit,
            step: Step::Idle,
            progress_interval: DEFAULT_PROGRESS_INTERVAL,
            instructed: Instant::ZERO,
            ready: None,
            deadline: None,
            pending: None,
            position: None,
            last_time: None,
            last_sample_at: Instant::ZERO,
            after_end: 0,
            pre_mean: [0.0; 3],
            pre_var: [0.0; 3],
            rest: None,
            integrator: None,
            first: (0, 0),
            last_progress: None,
            recaptures: Vec::new(),
            ignored: 0,
            events: VecDeque::new(),
        })
    }

    /// Emit [`CaptureEvent::Progress`] at most once per `interval`.
    pub fn with_progress_interval(mut self, interval: Duration) -> Self {
        self.progress_interval = interval;
        self
    }

    /// The spec.
    pub fn spec(&self) -> &StationSpec {
        &self.spec
    }

    /// The phase as a station capture's: `Idle` before the instruction, `WaitingForStillness`
    /// before the integration starts and while waiting for rest to re-do it, `Collecting`
    /// while integrating, then `Done` or `Failed`.
    pub fn phase(&self) -> Phase {
        match self.step {
            Step::Idle => Phase::Idle,
            Step::PreTurn | Step::Recovering => Phase::WaitingForStillness,
            Step::Turning => Phase::Collecting,
            Step::Done => Phase::Done,
            Step::Failed => Phase::Failed,
        }
    }

    /// Samples integrated in the current attempt.
    pub fn collected(&self) -> usize {
        self.integrator.as_ref().map_or(0, AngleIntegrator::len)
    }

    /// Re-dos so far.
    pub fn recaptures(&self) -> &[Recapture] {
        &self.recaptures
    }

    /// Duplicate or old samples ignored so far.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// The rig was told to turn at `now` (a new attempt starts; the ring's samples measured
    /// up to `now` are the pre-turn candidates).
    pub fn instruct(&mut self, now: Instant) {
        if !matches!(self.step, Step::Idle) {
            return;
        }
        self.begin_attempt(now);
    }

    fn begin_attempt(&mut self, now: Instant) {
        self.instructed = now;
        self.ready = None;
        self.deadline = None;
        self.pending = None;
        self.integrator = None;
        self.after_end = 0;
        self.last_progress = None;
        self.step = Step::PreTurn;
    }

    /// The rig says the turn is under way (or done): the expected end and the attempt's
    /// timeout run from `now`.
    pub fn start(&mut self, now: Instant) {
        if self.ready.is_some()
            || !matches!(self.step, Step::PreTurn | Step::Turning | Step::Recovering)
        {
            return;
        }
        self.ready = Some(now);
        self.last_sample_at = now;
        self.deadline = Some(now + self.spec.timeout);
        self.after_end = 0;
    }

    fn expected_end(&self) -> Option<Instant> {
        self.ready.map(|r| r + self.turn.expected_duration())
    }

    fn is_active(&self) -> bool {
        !matches!(self.step, Step::Done | Step::Failed)
    }

    /// Feed one delivered sample.
    pub fn handle_sample(&mut self, now: Instant, s: &CaptureSample) {
        self.handle_timeout(now);
        if !self.is_active() {
            return;
        }
        let break_ = match continuity(self.position, s) {
            Continuity::Stale => {
                self.ignored = self.ignored.saturating_add(1);
                return;
            }
            Continuity::Next(break_) => break_,
        };
        self.position = Some((s.boot_epoch, s.seq));
        self.last_sample_at = now;
        let finite = s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite());
        let break_ = break_
            .or_else(|| {
                (!finite).then_some(Recapture::NonFinite {
                    boot_epoch: s.boot_epoch,
                    seq: s.seq,
                })
            })
            .or_else(|| match self.last_time {
                Some(t) if s.measured_at <= t => Some(Recapture::TimeNotIncreasing {
                    boot_epoch: s.boot_epoch,
                    seq: s.seq,
                }),
                _ => None,
            });
        if let Some(r) = break_ {
            // The ring holds consecutive samples only; an integration cannot go on.
            self.ring.clear();
            self.after_end = 0;
            self.last_time = None;
            if self.step == Step::Turning {
                self.redo(now, r);
                if !self.is_active() {
                    return;
                }
            }
            if !finite {
                return;
            }
        }
        self.last_time = Some(s.measured_at);
        if self.ring.len() == self.spec.window {
            self.ring.pop_front();
        }
        self.ring.push_back(*s);
        if self.expected_end().is_some_and(|e| s.measured_at > e) {
            self.after_end = self.after_end.saturating_add(1);
        } else {
            self.after_end = 0;
        }
        match self.step {
            Step::Idle | Step::Done | Step::Failed => {}
            Step::PreTurn => {
                if s.measured_at > self.instructed {
                    self.begin_integration(now, s);
                }
            }
            Step::Turning => self.integrate(now, s),
            Step::Recovering => {
                if self.at_rest(self.rest) {
                    self.finish_recovery(now);
                }
            }
        }
    }

    /// The ring's last `window` samples form a still window after the expected end (the
    /// means within the limit of `reference` when given: the pre-turn mean).
    fn at_rest(&self, reference: Option<Vec3>) -> bool {
        if self.ring.len() < self.spec.window || self.after_end < self.spec.window {
            return false;
        }
        let (mean, var, _) = mean_var(self.ring.iter().map(|s| &s.gyro));
        (0..3).all(|k| {
            libm::sqrt(var[k]) <= self.limit
                && reference.is_none_or(|r| (mean[k] - r[k]).abs() <= self.limit)
        })
    }

    /// The first sample measured after the instruction: judge the pre-turn window and start
    /// integrating at its first sample.
    fn begin_integration(&mut self, now: Instant, s: &CaptureSample) {
        // A sample's time may be the start of its period, and its estimate is rounded
        // (node milliseconds): the last samples before the instruction may already carry
        // a little of the turn. The window judged still ends two sample periods (the
        // ring's mean spacing) before the instruction; the integration still starts at
        // its first sample.
        let margin = match (self.ring.front(), self.ring.back()) {
            (Some(a), Some(b)) if self.ring.len() >= 2 => {
                let span = b.measured_at.saturating_duration_since(a.measured_at);
                2 * span / u32::try_from(self.ring.len() - 1).unwrap_or(u32::MAX)
            }
            _ => Duration::ZERO,
        };
        let cut = Instant(
            self.instructed
                .as_micros()
                .saturating_sub(u64::try_from(margin.as_micros()).unwrap_or(u64::MAX)),
        );
        let pre: Vec<CaptureSample> = self
            .ring
            .iter()
            .filter(|x| x.measured_at <= self.instructed)
            .copied()
            .collect();
        let judged = pre.iter().filter(|x| x.measured_at <= cut).count();
        if judged < MIN_PRE_SAMPLES {
            self.redo(
                now,
                Recapture::NotStillBeforeTurn {
                    filled: judged,
                    exceedance: None,
                },
            );
            return;
        }
        let judged_pre = &pre[..judged];
        let (gm, gv, n) = mean_var(judged_pre.iter().map(|x| &x.gyro));
        let (_, av, _) = mean_var(judged_pre.iter().map(|x| &x.accel));
        let mut worst: Option<(f64, Exceedance)> = None;
        let mut check = |q: Triad, var: &Vec3, limit: Option<f64>| {
            let Some(limit) = limit else { return };
            for (axis, v) in var.iter().enumerate() {
                let std = libm::sqrt(*v);
                let ratio = std / limit;
                if std > limit && worst.as_ref().is_none_or(|(r, _)| ratio > *r) {
                    worst = Some((
                        ratio,
                        Exceedance {
                            quantity: q,
                            axis,
                            std,
                            limit,
                            window: n,
                        },
                    ));
                }
            }
        };
        check(Triad::Gyro, &gv, Some(self.limit));
        check(Triad::Accel, &av, self.spec.accel_std_max);
        if let Some((_, e)) = worst {
            self.redo(
                now,
                Recapture::NotStillBeforeTurn {
                    filled: n,
                    exceedance: Some(e),
                },
            );
            return;
        }
        self.pre_mean = gm;
        self.pre_var = gv;
        self.rest = Some(gm);
        let mut integ = AngleIntegrator::new(self.spec.label.clone(), self.turn.angle_deg);
        for x in pre.iter().chain(core::iter::once(s)) {
            // Times increase within the ring (checked as they came in).
            let _ = integ.push(secs(x.measured_at), x.gyro);
        }
        self.first = (pre[0].boot_epoch, pre[0].seq);
        self.integrator = Some(integ);
        self.step = Step::Turning;
        self.events.push_back(CaptureEvent::Collecting {
            boot_epoch: pre[0].boot_epoch,
            first_seq: pre[0].seq,
        });
        self.progress(now);
    }

    fn integrate(&mut self, now: Instant, s: &CaptureSample) {
        let Some(integ) = self.integrator.as_mut() else {
            return;
        };
        if integ.push(secs(s.measured_at), s.gyro).is_err() {
            self.redo(
                now,
                Recapture::TimeNotIncreasing {
                    boot_epoch: s.boot_epoch,
                    seq: s.seq,
                },
            );
            return;
        }
        self.progress(now);
        if self.at_rest(Some(self.pre_mean)) {
            self.finish_turn(now, s);
        }
    }

    fn progress(&mut self, now: Instant) {
        let due = self
            .last_progress
            .is_none_or(|t| now.saturating_duration_since(t) >= self.progress_interval);
        if due {
            self.last_progress = Some(now);
            self.events.push_back(CaptureEvent::Progress {
                collected: self.collected(),
                needed: self.spec.samples,
            });
        }
    }

    fn finish_turn(&mut self, now: Instant, s: &CaptureSample) {
        let Some(integ) = self.integrator.take() else {
            return;
        };
        let record = match integ.finish() {
            Ok(r) => r,
            Err(_) => {
                // Unreachable: at least the pre-turn samples and this one were pushed, all
                // finite with increasing times.
                self.redo(
                    now,
                    Recapture::TimeNotIncreasing {
                        boot_epoch: s.boot_epoch,
                        seq: s.seq,
                    },
                );
                return;
            }
        };
        let t = record.duration_s;
        let measured: Vec3 = core::array::from_fn(|k| record.integral[k] - self.pre_mean[k] * t);
        let planned = self.turn.angle_norm();
        let ratio = norm(&measured) / planned;
        if !(ANGLE_RATIO_MIN..=ANGLE_RATIO_MAX).contains(&ratio) {
            self.redo(
                now,
                Recapture::TurnAngle {
                    measured_deg: norm(&measured),
                    planned_deg: planned,
                },
            );
            return;
        }
        let station = self.station(&record);
        self.step = Step::Done;
        self.events.push_back(CaptureEvent::Done(CapturedStation {
            station,
            range: SampleRange {
                boot_epoch: self.first.0,
                first_seq: self.first.1,
                last_seq: s.seq,
            },
            recaptures: self.recaptures.clone(),
            ignored: self.ignored,
            turn: Some(Box::new(record)),
        }));
    }

    /// The station form of a turn (see `docs/calibration.md`): truth the plan's (the mean
    /// rate over the nominal duration), mean the integral over the nominal duration
    /// `T₀ = |angle|/rate`, and a covariance whose mean covariance (`cov/n`) is the
    /// integral's, `S·Σwᵢ²/T₀²`, with `S` the pre-turn window's per-axis variance.
    fn station(&self, r: &TurnRecord) -> Station {
        let t0 = self.turn.angle_norm() / self.turn.rate_deg_s;
        let n = r.n.max(1);
        let f = n as f64 * r.sum_w2 / (t0 * t0);
        let mut cov = [[0.0; 3]; 3];
        for k in 0..3 {
            cov[k][k] = self.pre_var[k] * f;
        }
        Station {
            label: self.spec.label.clone(),
            truth: self.spec.truth,
            mean: core::array::from_fn(|k| r.integral[k] / t0),
            cov: Some(cov),
            n,
            temp_c: None,
        }
    }

    /// A reason to re-do the turn: wait for rest, then re-instruct (or fail).
    fn redo(&mut self, now: Instant, reason: Recapture) {
        self.integrator = None;
        if self.pending.is_none() {
            self.pending = Some(reason);
        }
        if self.step != Step::Recovering {
            self.step = Step::Recovering;
            // Waiting for rest has its own timeout (from now, or from the rig's readiness).
            self.deadline = self.ready.map(|_| now + self.spec.timeout);
        }
        if self.at_rest(self.rest) {
            self.finish_recovery(now);
        }
    }

    fn finish_recovery(&mut self, now: Instant) {
        let Some(reason) = self.pending.take() else {
            return;
        };
        let done = u32::try_from(self.recaptures.len()).unwrap_or(u32::MAX);
        if done >= self.spec.max_recaptures {
            self.fail(Failure::TooManyRecaptures {
                recaptures: done,
                last: reason,
            });
            return;
        }
        self.recaptures.push(reason.clone());
        self.events.push_back(CaptureEvent::Rejected {
            recapture: reason,
            recaptures: done.saturating_add(1),
        });
        self.begin_attempt(now);
    }

    fn fail(&mut self, f: Failure) {
        self.step = Step::Failed;
        self.integrator = None;
        self.events.push_back(CaptureEvent::Failed(f));
    }

    /// Apply the timers due at `now`: the attempt's timeout (the turn never ended: re-do),
    /// the recovery's (never still again: fail), silence while integrating (re-do).
    pub fn handle_timeout(&mut self, now: Instant) {
        if !self.is_active() {
            return;
        }
        let Some(ready) = self.ready else {
            return;
        };
        if matches!(self.step, Step::Turning)
            && now.saturating_duration_since(self.last_sample_at) >= self.spec.silence_timeout
        {
            let silent_for = now.saturating_duration_since(self.last_sample_at);
            self.ring.clear();
            self.after_end = 0;
            self.redo(now, Recapture::Silence { silent_for });
            return;
        }
        let Some(deadline) = self.deadline else {
            return;
        };
        if now < deadline {
            return;
        }
        match self.step {
            Step::PreTurn | Step::Turning => {
                if self.position.is_none() {
                    self.fail(Failure::NoSamples {
                        waited: now.saturating_duration_since(ready),
                    });
                    return;
                }
                let waited = now.saturating_duration_since(ready);
                self.redo(now, Recapture::TurnNotEnded { waited });
            }
            Step::Recovering => {
                let (mean, var, n) = mean_var(self.ring.iter().map(|s| &s.gyro));
                let worst_std = (0..3)
                    .map(|axis| Exceedance {
                        quantity: Triad::Gyro,
                        axis,
                        std: libm::sqrt(var[axis]),
                        limit: self.limit,
                        window: n,
                    })
                    .max_by(|a, b| a.std.total_cmp(&b.std))
                    .filter(|e| e.std > e.limit);
                let waited = now.saturating_duration_since(ready);
                match (worst_std, self.rest) {
                    (None, Some(rest)) if n == self.spec.window => {
                        let off = (0..3)
                            .map(|k| (mean[k] - rest[k]).abs())
                            .fold(0.0, f64::max);
                        self.fail(Failure::NotAtRest {
                            waited,
                            off_deg_s: off,
                            limit: self.limit,
                        });
                    }
                    (last, _) => self.fail(Failure::NotStill {
                        waited,
                        filled: self.ring.len(),
                        window: self.spec.window,
                        last,
                    }),
                }
            }
            Step::Idle | Step::Done | Step::Failed => {}
        }
    }

    /// The next time [`handle_timeout`](Self::handle_timeout) must be called, if any (none
    /// before the rig is ready: the host owns that wait).
    pub fn poll_timeout(&self) -> Option<Instant> {
        if !self.is_active() || self.ready.is_none() {
            return None;
        }
        let silence = matches!(self.step, Step::Turning)
            .then(|| self.last_sample_at + self.spec.silence_timeout);
        match (self.deadline, silence) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<CaptureEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests;
