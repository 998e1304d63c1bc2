//! One station's capture, sans-IO: [`StationCapture`] is fed the node's delivered samples
//! ([`CaptureSample`]) and `now`, and reports through [`CaptureEvent`]s when it collects,
//! rejects (re-captures), completes ([`CapturedStation`]) or fails ([`Failure`]).
//!
//! States ([`Phase`]): `Idle` → [`StationCapture::start`] → `Settling` (until the settle time
//! has passed; samples only update the stream position) → `WaitingForStillness` (until the
//! window of the last `window` consecutive samples has every checked standard deviation at or
//! below its limit) → `Collecting` (N samples into a Welford accumulator, the window still
//! checked on every sample) → `Done`, or `Failed` from any active state.
//!
//! Settling is judged by when a sample was *measured* ([`CaptureSample::measured_at`], the
//! host's estimate), not when it was delivered: a sample of the old pose that a slow link
//! delivers after the settle time is counted as stale and never looked at.
//!
//! A re-capture drops what was collected and returns to `WaitingForStillness`. Its causes
//! ([`Recapture`]) during collection: motion (a windowed std above its limit), a sequence gap
//! within a boot epoch, a new boot epoch (node restart), a non-finite sample, and silence
//! (no new sample for the silence timeout). Before collection the same discontinuities only
//! empty the window. Samples whose (boot epoch, seq) is not past the last one seen are
//! ignored and counted. Each attempt has the station timeout; more than `max_recaptures`
//! re-captures fail the station.

use alloc::boxed::Box;
use alloc::collections::VecDeque;
use alloc::vec::Vec;
use core::fmt;

use borelink_calib::known_angle::TurnRecord;
use borelink_calib::{Station, StationBuilder, Triad};

use crate::continuity::{continuity, Continuity};
use crate::spec::{SpecError, StationSpec};
use crate::time::{Duration, Instant};
use crate::window::Window;

/// Default minimum interval between two [`CaptureEvent::Progress`] events.
pub const DEFAULT_PROGRESS_INTERVAL: Duration = Duration::from_millis(250);

/// One delivered raw sample, in physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureSample {
    /// When the sample was measured, on the capture's clock (the host's estimate from the
    /// node's own sample time; never later than its delivery). A sample measured before the
    /// settle time ended never enters the stillness window, however late it is delivered:
    /// on a slow or congested link the samples of the old pose keep arriving after the rig
    /// moved.
    pub measured_at: Instant,
    /// The node's boot epoch (increments on every restart).
    pub boot_epoch: u32,
    /// Sample sequence number within the boot epoch (consecutive samples differ by 1).
    pub seq: u32,
    /// Accelerometer, m/s².
    pub accel: [f64; 3],
    /// Gyroscope, deg/s.
    pub gyro: [f64; 3],
    /// Temperature, °C.
    pub temp_c: f64,
}

/// Where a capture is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Not started.
    Idle,
    /// Waiting for the settle time to pass.
    Settling,
    /// Waiting for a still window.
    WaitingForStillness,
    /// Collecting samples.
    Collecting,
    /// Complete ([`CaptureEvent::Done`] was emitted).
    Done,
    /// Failed ([`CaptureEvent::Failed`] was emitted).
    Failed,
}

/// A windowed standard deviation above its limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Exceedance {
    /// Accelerometer or gyroscope.
    pub quantity: Triad,
    /// Axis, 0 = x, 1 = y, 2 = z.
    pub axis: usize,
    /// The window's standard deviation (m/s² or deg/s).
    pub std: f64,
    /// The limit it exceeded.
    pub limit: f64,
    /// Samples in the window.
    pub window: usize,
}

/// Why a station is being re-captured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Recapture {
    /// The rig moved during collection.
    Motion {
        /// The worst exceedance (largest std/limit ratio) in the window.
        exceedance: Exceedance,
        /// Samples collected before the motion.
        collected: usize,
    },
    /// Samples were lost: a sequence gap within a boot epoch.
    Gap {
        /// The boot epoch.
        boot_epoch: u32,
        /// The seq that should have come next.
        expected: u32,
        /// The seq that came.
        got: u32,
    },
    /// The node restarted: a new boot epoch.
    Reboot {
        /// Boot epoch before.
        from: u32,
        /// Boot epoch now.
        to: u32,
    },
    /// A sample with a NaN or infinite value.
    NonFinite {
        /// Its boot epoch.
        boot_epoch: u32,
        /// Its seq.
        seq: u32,
    },
    /// No new sample for the silence timeout.
    Silence {
        /// How long the node had been silent.
        silent_for: Duration,
    },
    /// Known-angle turn ([`crate::TurnCapture`]): the samples measured before the rig was
    /// told to turn do not show a still sensor (fewer than 2 of them, or a windowed std
    /// above the limit), so the integration has no still start.
    NotStillBeforeTurn {
        /// Consecutive samples measured before the instruction (at most the window).
        filled: usize,
        /// The worst exceedance among them, if they were enough to judge.
        exceedance: Option<Exceedance>,
    },
    /// Known-angle turn: the sample times (as measured) do not increase, so the rate cannot
    /// be integrated over them.
    TimeNotIncreasing {
        /// Its boot epoch.
        boot_epoch: u32,
        /// The seq whose time is not after the previous sample's.
        seq: u32,
    },
    /// Known-angle turn: the sensor was not still again within the station timeout after
    /// the rig was ready (the turn never ended).
    TurnNotEnded {
        /// How long the attempt waited.
        waited: Duration,
    },
    /// Known-angle turn: the integrated angle (bias removed) is grossly different from the
    /// plan's (its norm outside [`crate::turn::ANGLE_RATIO_MIN`] ..=
    /// [`crate::turn::ANGLE_RATIO_MAX`] times the planned angle): the rig did not turn, or
    /// turned by another angle.
    TurnAngle {
        /// Norm of the measured angle, degrees.
        measured_deg: f64,
        /// Norm of the planned angle, degrees.
        planned_deg: f64,
    },
}

/// Why a station failed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Failure {
    /// The attempt timed out without any sample from the node.
    NoSamples {
        /// How long the attempt waited.
        waited: Duration,
    },
    /// The attempt timed out waiting for stillness.
    NotStill {
        /// How long the attempt waited.
        waited: Duration,
        /// Consecutive samples in the window at the time out.
        filled: usize,
        /// The window size.
        window: usize,
        /// The worst exceedance of the last full window, if a window was ever full.
        last: Option<Exceedance>,
    },
    /// The attempt timed out while collecting (samples too slow for N).
    Incomplete {
        /// How long the attempt waited.
        waited: Duration,
        /// Samples collected.
        collected: usize,
        /// Samples needed.
        needed: usize,
    },
    /// Known-angle turn: waiting for rest before re-doing the turn timed out; the rate
    /// never came back to within the limit of its pre-turn value.
    NotAtRest {
        /// How long the wait lasted.
        waited: Duration,
        /// The largest per-axis difference of the last window's mean rate from the rate
        /// at rest, deg/s (0 if the window never filled).
        off_deg_s: f64,
        /// The limit, deg/s.
        limit: f64,
    },
    /// Another re-capture was needed after `max_recaptures`.
    TooManyRecaptures {
        /// Re-captures already done.
        recaptures: u32,
        /// The reason that would have been one more.
        last: Recapture,
    },
}

/// The contiguous run of samples a station was computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SampleRange {
    /// The boot epoch of every sample.
    pub boot_epoch: u32,
    /// Seq of the first collected sample.
    pub first_seq: u32,
    /// Seq of the last collected sample (`last_seq − first_seq + 1 = station.n`).
    pub last_seq: u32,
}

/// A completed station.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CapturedStation {
    /// Label, truth, mean, sample covariance, count and mean temperature: what the solver
    /// takes.
    pub station: Station,
    /// Where in the node's stream it came from.
    pub range: SampleRange,
    /// The re-captures before it, in order, with their reasons.
    pub recaptures: Vec<Recapture>,
    /// Duplicate or old samples ignored during the station.
    pub ignored: u64,
    /// A known-angle turn's integration ([`crate::TurnCapture`]): what the known-angle solve
    /// takes (`station` then holds the plan's mean rate as truth and the integral over the
    /// turn's nominal duration as mean, see `docs/calibration.md`). `None` for every other
    /// station.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn: Option<Box<TurnRecord>>,
}

/// What a capture reports.
#[derive(Debug, Clone, PartialEq)]
pub enum CaptureEvent {
    /// Stillness was found and the first sample collected.
    Collecting {
        /// Boot epoch of the collected samples.
        boot_epoch: u32,
        /// Seq of the first collected sample.
        first_seq: u32,
    },
    /// Collection progress, at most once per progress interval.
    Progress {
        /// Samples collected.
        collected: usize,
        /// Samples needed.
        needed: usize,
    },
    /// The collected samples were dropped; the station is being re-captured.
    Rejected {
        /// Why.
        recapture: Recapture,
        /// Re-captures so far, this one included.
        recaptures: u32,
    },
    /// The station is complete.
    Done(CapturedStation),
    /// The station failed; the capture does nothing more.
    Failed(Failure),
}

/// Captures one station. See the module doc for the states.
#[derive(Debug, Clone)]
pub struct StationCapture {
    spec: StationSpec,
    phase: Phase,
    progress_interval: Duration,
    attempt_started: Instant,
    settle_end: Instant,
    stale: u64,
    /// Arrival of the last accepted sample (the attempt start before any).
    last_sample_at: Instant,
    /// Any sample accepted during this attempt?
    seen_in_attempt: bool,
    /// (boot epoch, seq) of the last accepted sample.
    position: Option<(u32, u32)>,
    window: Window,
    /// Worst exceedance of the last full window that was not still.
    last_exceedance: Option<Exceedance>,
    builder: Option<StationBuilder>,
    first_seq: u32,
    last_progress: Option<Instant>,
    recaptures: Vec<Recapture>,
    ignored: u64,
    events: VecDeque<CaptureEvent>,
}

fn axis_name(axis: usize) -> char {
    match axis {
        0 => 'x',
        1 => 'y',
        _ => 'z',
    }
}

fn quantity(t: Triad) -> (&'static str, &'static str) {
    match t {
        Triad::Accel => ("accel", "m/s²"),
        Triad::Gyro => ("gyro", "deg/s"),
    }
}

fn secs(d: &Duration) -> f64 {
    d.as_secs_f64()
}

impl fmt::Display for Exceedance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (q, unit) = quantity(self.quantity);
        write!(
            f,
            "{q} {} std {:.3e} {unit} > limit {:.3e} over {} samples",
            axis_name(self.axis),
            self.std,
            self.limit,
            self.window
        )
    }
}

impl fmt::Display for Recapture {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Recapture::Motion {
                exceedance,
                collected,
            } => write!(
                f,
                "rig moved after {collected} collected samples: {exceedance}"
            ),
            Recapture::Gap {
                boot_epoch,
                expected,
                got,
            } => write!(
                f,
                "samples lost: expected seq {expected}, got {got} (boot epoch {boot_epoch})"
            ),
            Recapture::Reboot { from, to } => {
                write!(f, "node restarted: boot epoch {from} -> {to}")
            }
            Recapture::NonFinite { boot_epoch, seq } => write!(
                f,
                "non-finite sample at seq {seq} (boot epoch {boot_epoch})"
            ),
            Recapture::Silence { silent_for } => {
                write!(f, "node silent for {:.1} s", secs(silent_for))
            }
            Recapture::NotStillBeforeTurn {
                filled,
                exceedance: Some(e),
            } => write!(
                f,
                "not still before the turn ({filled} samples before the instruction): {e}"
            ),
            Recapture::NotStillBeforeTurn {
                filled,
                exceedance: None,
            } => write!(
                f,
                "only {filled} consecutive sample(s) measured before the turn was instructed; \
                 at least 2 are needed to start the integration still"
            ),
            Recapture::TimeNotIncreasing { boot_epoch, seq } => write!(
                f,
                "sample time not after the previous one at seq {seq} (boot epoch {boot_epoch})"
            ),
            Recapture::TurnNotEnded { waited } => write!(
                f,
                "the turn did not end: not still again after {:.1} s",
                secs(waited)
            ),
            Recapture::TurnAngle {
                measured_deg,
                planned_deg,
            } => write!(
                f,
                "turned {measured_deg:.1}° where {planned_deg:.1}° were planned"
            ),
        }
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Failure::NoSamples { waited } => {
                write!(
                    f,
                    "timed out: no sample from the node in {:.1} s",
                    secs(waited)
                )
            }
            Failure::NotStill {
                waited,
                filled,
                window,
                last,
            } => {
                write!(f, "timed out: not still after {:.1} s", secs(waited))?;
                match last {
                    Some(e) if filled == window => write!(f, ": {e}"),
                    Some(e) => write!(
                        f,
                        " ({filled} of {window} consecutive samples in the window; last full \
                         window: {e})"
                    ),
                    None => write!(
                        f,
                        ": only {filled} of {window} consecutive samples in the window"
                    ),
                }
            }
            Failure::Incomplete {
                waited,
                collected,
                needed,
            } => write!(
                f,
                "timed out after {:.1} s with {collected} of {needed} samples collected",
                secs(waited)
            ),
            Failure::NotAtRest {
                waited,
                off_deg_s,
                limit,
            } => write!(
                f,
                "timed out: the sensor was not at rest again after {:.1} s (mean rate \
                 {off_deg_s:.3} deg/s off its rate at rest, limit {limit:.3})",
                secs(waited)
            ),
            Failure::TooManyRecaptures { recaptures, last } => write!(
                f,
                "gave up after {recaptures} re-capture(s); last reason: {last}"
            ),
        }
    }
}

impl StationCapture {
    /// A capture for `spec` (checked with [`StationSpec::validate`]), idle until
    /// [`start`](Self::start).
    pub fn new(spec: StationSpec) -> Result<Self, SpecError> {
        spec.validate()?;
        let window = Window::new(spec.window);
        Ok(StationCapture {
            spec,
            phase: Phase::Idle,
            progress_interval: DEFAULT_PROGRESS_INTERVAL,
            attempt_started: Instant::ZERO,
            settle_end: Instant::ZERO,
            stale: 0,
            last_sample_at: Instant::ZERO,
            seen_in_attempt: false,
            position: None,
            window,
            last_exceedance: None,
            builder: None,
            first_seq: 0,
            last_progress: None,
            recaptures: Vec::new(),
            ignored: 0,
            events: VecDeque::new(),
        })
    }

    /// Emit [`CaptureEvent::Progress`] at most once per `interval` (default
    /// [`DEFAULT_PROGRESS_INTERVAL`]).
    pub fn with_progress_interval(mut self, interval: Duration) -> Self {
        self.progress_interval = interval;
        self
    }

    /// The spec.
    pub fn spec(&self) -> &StationSpec {
        &self.spec
    }

    /// Current state.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Samples collected in the current attempt.
    pub fn collected(&self) -> usize {
        self.builder.as_ref().map_or(0, |b| b.len())
    }

    /// Re-captures so far.
    pub fn recaptures(&self) -> &[Recapture] {
        &self.recaptures
    }

    /// Duplicate or old samples ignored so far.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// Samples delivered after the settle time that were measured before it ended (not
    /// looked at).
    pub fn stale(&self) -> u64 {
        self.stale
    }

    /// The rig is in place: start settling. Ignored unless idle.
    pub fn start(&mut self, now: Instant) {
        if self.phase != Phase::Idle {
            return;
        }
        self.phase = Phase::Settling;
        self.settle_end = now + self.spec.settle;
        self.begin_attempt(now);
    }

    /// The next time [`handle_timeout`](Self::handle_timeout) must be called, if any.
    pub fn poll_timeout(&self) -> Option<Instant> {
        let deadline = self.attempt_started + self.spec.timeout;
        match self.phase {
            Phase::Settling => Some(deadline.min(self.settle_end)),
            Phase::WaitingForStillness => Some(deadline),
            Phase::Collecting => {
                Some(deadline.min(self.last_sample_at + self.spec.silence_timeout))
            }
            Phase::Idle | Phase::Done | Phase::Failed => None,
        }
    }

    /// Apply the timers due at `now` (settle end, station timeout, silence). Harmless to call
    /// early or often.
    pub fn handle_timeout(&mut self, now: Instant) {
        if self.phase == Phase::Settling && now >= self.settle_end {
            self.phase = Phase::WaitingForStillness;
            self.window.clear();
        }
        if !self.is_active() {
            return;
        }
        let waited = now - self.attempt_started;
        if waited >= self.spec.timeout {
            let failure = if !self.seen_in_attempt {
                Failure::NoSamples { waited }
            } else if self.phase == Phase::Collecting {
                Failure::Incomplete {
                    waited,
                    collected: self.collected(),
                    needed: self.spec.samples,
                }
            } else {
                Failure::NotStill {
                    waited,
                    filled: self.window.len(),
                    window: self.spec.window,
                    last: self.last_exceedance,
                }
            };
            self.fail(failure);
            return;
        }
        let silent_for = now - self.last_sample_at;
        if self.phase == Phase::Collecting && silent_for >= self.spec.silence_timeout {
            self.discontinuity(now, Recapture::Silence { silent_for });
        }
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
        self.seen_in_attempt = true;
        if let Some(r) = break_ {
            self.discontinuity(now, r);
            if !self.is_active() {
                return;
            }
        }
        let values = [
            s.accel[0], s.accel[1], s.accel[2], s.gyro[0], s.gyro[1], s.gyro[2],
        ];
        if !(values.iter().all(|v| v.is_finite()) && s.temp_c.is_finite()) {
            self.discontinuity(
                now,
                Recapture::NonFinite {
                    boot_epoch: s.boot_epoch,
                    seq: s.seq,
                },
            );
            return;
        }
        match self.phase {
            Phase::WaitingForStillness if s.measured_at < self.settle_end => {
                // Measured while the rig was still settling (delivered late): not evidence.
                self.stale = self.stale.saturating_add(1);
            }
            Phase::WaitingForStillness => {
                self.window.push(values);
                if self.window.is_full() {
                    match self.worst_exceedance() {
                        None => {
                            self.phase = Phase::Collecting;
                            self.builder = Some(StationBuilder::new(
                                self.spec.label.clone(),
                                self.spec.truth,
                            ));
                            self.last_progress = None;
                        }
                        Some(e) => self.last_exceedance = Some(e),
                    }
                }
            }
            Phase::Collecting => {
                self.window.push(values);
                if let Some(exceedance) = self.worst_exceedance() {
                    self.last_exceedance = Some(exceedance);
                    let collected = self.collected();
                    self.recapture(
                        now,
                        Recapture::Motion {
                            exceedance,
                            collected,
                        },
                    );
                    return;
                }
                self.collect(now, s);
            }
            Phase::Idle | Phase::Settling | Phase::Done | Phase::Failed => {}
        }
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<CaptureEvent> {
        self.events.pop_front()
    }

    fn is_active(&self) -> bool {
        matches!(
            self.phase,
            Phase::Settling | Phase::WaitingForStillness | Phase::Collecting
        )
    }

    fn begin_attempt(&mut self, now: Instant) {
        self.attempt_started = now;
        self.last_sample_at = now;
        self.seen_in_attempt = false;
        self.last_exceedance = None;
    }

    fn collect(&mut self, now: Instant, s: &CaptureSample) {
        let Some(b) = self.builder.as_mut() else {
            return;
        };
        let v = match self.spec.triad {
            Triad::Accel => s.accel,
            Triad::Gyro => s.gyro,
        };
        b.push(v, Some(s.temp_c));
        let collected = b.len();
        if collected == 1 {
            self.first_seq = s.seq;
            self.events.push_back(CaptureEvent::Collecting {
                boot_epoch: s.boot_epoch,
                first_seq: s.seq,
            });
        }
        if collected >= self.spec.samples {
            let Some(station) = self.builder.take().and_then(StationBuilder::finish) else {
                return;
            };
            self.phase = Phase::Done;
            self.events.push_back(CaptureEvent::Done(CapturedStation {
                station,
                range: SampleRange {
                    boot_epoch: s.boot_epoch,
                    first_seq: self.first_seq,
                    last_seq: s.seq,
                },
                recaptures: self.recaptures.clone(),
                ignored: self.ignored,
                turn: None,
            }));
            return;
        }
        let due = match self.last_progress {
            None => true,
            Some(t) => now >= t + self.progress_interval,
        };
        if due {
            self.last_progress = Some(now);
            self.events.push_back(CaptureEvent::Progress {
                collected,
                needed: self.spec.samples,
            });
        }
    }

    /// The window's worst std/limit ratio above 1, if any.
    fn worst_exceedance(&self) -> Option<Exceedance> {
        let std = self.window.std();
        let mut worst: Option<(f64, Exceedance)> = None;
        for c in 0..6 {
            let (quantity, limit) = if c < 3 {
                (Triad::Accel, self.spec.accel_std_max)
            } else {
                (Triad::Gyro, self.spec.gyro_std_max)
            };
            let Some(limit) = limit else { continue };
            // A NaN std (cannot happen for finite input) would count as motion.
            let still = matches!(
                std[c].partial_cmp(&limit),
                Some(core::cmp::Ordering::Less | core::cmp::Ordering::Equal)
            );
            if still {
                continue;
            }
            let ratio = std[c] / limit;
            let worse = match &worst {
                None => true,
                Some((r, _)) => ratio > *r,
            };
            if worse {
                worst = Some((
                    ratio,
                    Exceedance {
                        quantity,
                        axis: c % 3,
                        std: std[c],
                        limit,
                        window: self.window.len(),
                    },
                ));
            }
        }
        worst.map(|(_, e)| e)
    }

    /// The stream broke (gap, restart, bad sample, silence): the window no longer holds
    /// consecutive samples; a collection in progress is re-captured.
    fn discontinuity(&mut self, now: Instant, r: Recapture) {
        self.window.clear();
        if self.phase == Phase::Collecting {
            self.recapture(now, r);
        }
    }

    fn recapture(&mut self, now: Instant, r: Recapture) {
        self.builder = None;
        let done = u32::try_from(self.recaptures.len()).unwrap_or(u32::MAX);
        if done >= self.spec.max_recaptures {
            self.fail(Failure::TooManyRecaptures {
                recaptures: done,
                last: r,
            });
            return;
        }
        self.recaptures.push(r.clone());
        self.phase = Phase::WaitingForStillness;
        self.begin_attempt(now);
        // Every other reason is a sample that arrived now.
        self.seen_in_attempt = !matches!(r, Recapture::Silence { .. });
        self.events.push_back(CaptureEvent::Rejected {
            recapture: r,
            recaptures: done.saturating_add(1),
        });
    }

    fn fail(&mut self, f: Failure) {
        self.builder = None;
        self.phase = Phase::Failed;
        self.events.push_back(CaptureEvent::Failed(f));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{spec, Stream, DT_US};
    use alloc::string::ToString;

    /// Feed `n` samples from `stream` (timers first, as a runtime would), returning the
    /// events and every sample fed.
    fn feed(
        c: &mut StationCapture,
        stream: &mut Stream,
        n: usize,
        log: &mut Vec<CaptureSample>,
    ) -> Vec<CaptureEvent> {
        let mut out = Vec::new();
        for _ in 0..n {
            let s = stream.next_sample();
            if c.poll_timeout().is_some_and(|t| t <= stream.t) {
                c.handle_timeout(stream.t);
            }
            c.handle_sample(stream.t, &s);
            log.push(s);
            while let Some(e) = c.poll_event() {
                out.push(e);
            }
        }
        out
    }

    fn started(stream: &Stream) -> StationCapture {
        let mut c = StationCapture::new(spec()).unwrap();
        c.start(stream.t);
        c
    }

    fn done(events: &[CaptureEvent]) -> Option<&CapturedStation> {
        events.iter().find_map(|e| match e {
            CaptureEvent::Done(s) => Some(s),
            _ => None,
        })
    }

    fn rejections(events: &[CaptureEvent]) -> Vec<&Recapture> {
        events
            .iter()
            .filter_map(|e| match e {
                CaptureEvent::Rejected { recapture, .. } => Some(recapture),
                _ => None,
            })
            .collect()
    }

    fn first_collected(events: &[CaptureEvent]) -> Option<u32> {
        events.iter().find_map(|e| match e {
            CaptureEvent::Collecting { first_seq, .. } => Some(*first_seq),
            _ => None,
        })
    }

    #[test]
    fn stillness_is_looked_for_only_after_the_settle_time() {
        // Still from the start: settle ends at 1 s (sample 100), the window of 50 fills with
        // samples 100..=149, collection starts at 150 and ends at 349.
        let mut st = Stream::new(1);
        let mut c = started(&st);
        assert_eq!(c.phase(), Phase::Settling);
        assert_eq!(c.poll_timeout(), Some(Instant::from_millis(1000)));
        let ev = feed(&mut c, &mut st, 400, &mut Vec::new());
        assert_eq!(first_collected(&ev), Some(150));
        let d = done(&ev).unwrap();
        assert_eq!(
            d.range,
            SampleRange {
                boot_epoch: 1,
                first_seq: 150,
                last_seq: 349
            }
        );
        assert_eq!(d.station.n, 200);
        assert!(d.recaptures.is_empty());
        assert_eq!(c.phase(), Phase::Done);
        assert_eq!(c.poll_timeout(), None);

        // Moving until 1.5 s (past the settle time): the first still window is 151..=200.
        let mut st = Stream::new(2);
        let mut c = started(&st);
        st.shake = 0.05;
        let mut ev = feed(&mut c, &mut st, 150, &mut Vec::new());
        assert_eq!(c.phase(), Phase::WaitingForStillness);
        st.shake = 0.0;
        ev.extend(feed(&mut c, &mut st, 300, &mut Vec::new()));
        assert_eq!(first_collected(&ev), Some(201));
        assert!(
            rejections(&ev).is_empty(),
            "motion before collection is no re-capture"
        );
        assert!(done(&ev).is_some());
    }

    #[test]
    fn samples_measured_before_the_settle_end_but_delivered_late_are_not_looked_at() {
        // A slow link: every sample arrives 1.5 s after it was measured, so the first 150
        // samples delivered after the settle end (1 s) were measured before it, at the old
        // pose (accel x off by 1 m/s²). None of them may enter the window.
        let mut st = Stream::new(5);
        let mut c = started(&st);
        let lag = Duration::from_millis(1500);
        let mut ev = Vec::new();
        for _ in 0..600 {
            let mut s = st.next_sample();
            let delivered = st.t + lag;
            if s.measured_at < Instant::from_millis(1000) {
                s.accel[0] += 1.0;
            }
            if c.poll_timeout().is_some_and(|t| t <= delivered) {
                c.handle_timeout(delivered);
            }
            c.handle_sample(delivered, &s);
            while let Some(e) = c.poll_event() {
                ev.push(e);
            }
        }
        // Seqs 1..=99 were measured before 1 s (seq 100 at exactly 1 s) and all delivered
        // after it (from 1.51 s on): 99 stale samples, then the window of 100..=149.
        assert_eq!(c.stale(), 99);
        assert_eq!(first_collected(&ev), Some(150));
        let d = done(&ev).expect("station done");
        assert!(
            (d.station.mean[0] - 0.3).abs() < 0.01,
            "{:?}",
            d.station.mean
        );
    }

    #[test]
    fn motion_during_collection_is_rejected_and_recaptured() {
        let mut st = Stream::new(3);
        let mut c = started(&st);
        // Collection starts at sample 150 (see above): 100 collected after 249.
        let mut ev = feed(&mut c, &mut st, 249, &mut Vec::new());
        assert_eq!(c.phase(), Phase::Collecting);
        assert_eq!(c.collected(), 100);
        // The rig is bumped along y.
        st.accel[1] += 0.05;
        ev.extend(feed(&mut c, &mut st, 10, &mut Vec::new()));
        let r = rejections(&ev);
        assert_eq!(r.len(), 1);
        let Recapture::Motion {
            exceedance,
            collected,
        } = r[0]
        else {
            panic!("not motion: {:?}", r[0]);
        };
        assert_eq!(exceedance.quantity, Triad::Accel);
        assert_eq!(exceedance.axis, 1);
        assert!(exceedance.std > 5e-3 && exceedance.limit == 5e-3);
        assert_eq!(*collected, 100);
        let msg = r[0].to_string();
        assert!(
            msg.contains("rig moved") && msg.contains("accel y"),
            "{msg}"
        );
        assert_eq!(c.phase(), Phase::WaitingForStillness);
        // Still again at the new position: a full still window, then N more samples.
        ev.extend(feed(&mut c, &mut st, 400, &mut Vec::new()));
        let d = done(&ev).unwrap();
        assert_eq!(d.recaptures.len(), 1);
        assert_eq!(c.recaptures(), &d.recaptures[..]);
        // The step came at sample 250; the first window without it is 250..=299.
        assert_eq!(d.range.first_seq, 300);
        assert!((d.station.mean[1] - (-0.15)).abs() < 1e-3);
    }

    /// Collect 100 samples, apply `brk` to the stream, and return the events of the rest.
    fn break_collection(
        seed: u64,
        brk: impl FnOnce(&mut StationCapture, &mut Stream),
    ) -> Vec<CaptureEvent> {
        let mut st = Stream::new(seed);
        let mut c = started(&st);
        let mut ev = feed(&mut c, &mut st, 249, &mut Vec::new());
        assert_eq!(c.collected(), 100);
        brk(&mut c, &mut st);
        while let Some(e) = c.poll_event() {
            ev.push(e);
        }
        ev.extend(feed(&mut c, &mut st, 400, &mut Vec::new()));
        ev
    }

    #[test]
    fn a_sequence_gap_causes_a_recapture() {
        let ev = break_collection(4, |_, st| st.seq += 3);
        assert_eq!(
            rejections(&ev),
            [&Recapture::Gap {
                boot_epoch: 1,
                expected: 250,
                got: 253
            }]
        );
        let d = done(&ev).unwrap();
        // The gap empties the window: 50 new samples from 253 on, then collection.
        assert_eq!(d.range.first_seq, 303);
        assert_eq!(d.recaptures.len(), 1);
    }

    #[test]
    fn a_node_restart_causes_a_recapture() {
        let ev = break_collection(5, |_, st| {
            st.epoch = 2;
            st.seq = 0;
        });
        assert_eq!(rejections(&ev), [&Recapture::Reboot { from: 1, to: 2 }]);
        let d = done(&ev).unwrap();
        assert_eq!(d.range.boot_epoch, 2);
        assert_eq!(d.range.first_seq, 51);
        assert!(rejections(&ev)[0].to_string().contains("restarted"));
    }

    #[test]
    fn silence_causes_a_recapture_when_samples_resume() {
        let ev = break_collection(6, |c, st| {
            // 0.5 s without a sample: the timer fires at the silence timeout.
            let t = c.poll_timeout().unwrap();
            assert_eq!(t, st.t + Duration::from_millis(500));
            c.handle_timeout(t);
            assert_eq!(c.phase(), Phase::WaitingForStillness);
            st.t = t;
        });
        assert_eq!(
            rejections(&ev),
            [&Recapture::Silence {
                silent_for: Duration::from_millis(500)
            }]
        );
        let d = done(&ev).unwrap();
        assert_eq!(d.range.first_seq, 300);
        assert_eq!(d.station.n, 200);
    }

    #[test]
    fn a_non_finite_sample_causes_a_recapture() {
        let mut st = Stream::new(7);
        let mut c = started(&st);
        let mut ev = feed(&mut c, &mut st, 249, &mut Vec::new());
        let mut bad = st.next_sample();
        bad.gyro[2] = f64::NAN;
        c.handle_sample(st.t, &bad);
        ev.extend(feed(&mut c, &mut st, 400, &mut Vec::new()));
        assert_eq!(
            rejections(&ev),
            [&Recapture::NonFinite {
                boot_epoch: 1,
                seq: 250
            }]
        );
        assert_eq!(done(&ev).unwrap().range.first_seq, 301);
    }

    #[test]
    fn too_many_recaptures_fail_the_station() {
        let mut s = spec();
        s.max_recaptures = 1;
        let mut st = Stream::new(8);
        let mut c = StationCapture::new(s).unwrap();
        c.start(st.t);
        let mut ev = feed(&mut c, &mut st, 250, &mut Vec::new());
        st.seq += 1;
        ev.extend(feed(&mut c, &mut st, 100, &mut Vec::new()));
        assert_eq!(rejections(&ev).len(), 1);
        assert_eq!(c.phase(), Phase::Collecting);
        st.seq += 1;
        ev.extend(feed(&mut c, &mut st, 10, &mut Vec::new()));
        assert_eq!(c.phase(), Phase::Failed);
        let Some(CaptureEvent::Failed(f)) = ev.last() else {
            panic!("{:?}", ev.last());
        };
        assert!(matches!(
            f,
            Failure::TooManyRecaptures {
                recaptures: 1,
                last: Recapture::Gap { .. }
            }
        ));
        assert!(f.to_string().contains("samples lost"), "{f}");
        // Nothing more happens.
        assert!(feed(&mut c, &mut st, 300, &mut Vec::new()).is_empty());
    }

    #[test]
    fn a_station_that_never_settles_times_out_with_a_message() {
        let mut st = Stream::new(9);
        let mut c = started(&st);
        st.shake = 0.02;
        // 30 s timeout at 100 Hz: 3000 samples.
        let ev = feed(&mut c, &mut st, 3100, &mut Vec::new());
        assert_eq!(c.phase(), Phase::Failed);
        let fails: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                CaptureEvent::Failed(f) => Some(f),
                _ => None,
            })
            .collect();
        assert_eq!(fails.len(), 1);
        let Failure::NotStill {
            waited,
            filled,
            window,
            last: Some(e),
        } = fails[0]
        else {
            panic!("{:?}", fails[0]);
        };
        assert_eq!(*waited, Duration::from_secs(30));
        assert_eq!((*filled, *window), (50, 50));
        assert_eq!(e.quantity, Triad::Accel);
        let msg = fails[0].to_string();
        assert!(msg.contains("not still after 30.0 s: accel"), "{msg}");

        // No sample at all: the timer alone ends it.
        let mut c = StationCapture::new(spec()).unwrap();
        c.start(Instant::ZERO);
        let mut t = Instant::ZERO;
        let mut n = 0;
        while let Some(next) = c.poll_timeout() {
            assert!(next > t || n == 0);
            t = next;
            c.handle_timeout(t);
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(t, Instant::from_millis(30_000));
        let Some(CaptureEvent::Failed(f)) = c.poll_event() else {
            panic!()
        };
        assert!(f.to_string().contains("no sample"), "{f}");
    }

    #[test]
    fn old_and_duplicate_samples_are_ignored_and_counted() {
        let mut st = Stream::new(10);
        let mut c = started(&st);
        let mut log = Vec::new();
        let mut ev = feed(&mut c, &mut st, 250, &mut log);
        let last = *log.last().unwrap();
        let old = log[log.len() - 5];
        let mut stale_epoch = last;
        stale_epoch.boot_epoch = 0;
        stale_epoch.seq = 10_000;
        stale_epoch.accel[0] += 1.0;
        for s in [last, old, stale_epoch] {
            c.handle_sample(st.t, &s);
        }
        assert_eq!(c.ignored(), 3);
        ev.extend(feed(&mut c, &mut st, 150, &mut log));
        assert!(rejections(&ev).is_empty());
        let d = done(&ev).unwrap();
        assert_eq!(d.ignored, 3);
        assert_eq!(d.range.last_seq - d.range.first_seq + 1, 200);
        assert_eq!(d.station.n, 200);
    }

    #[test]
    fn mean_and_covariance_are_those_of_exactly_the_collected_samples() {
        for triad in [Triad::Accel, Triad::Gyro] {
            let mut s = spec();
            s.triad = triad;
            let mut st = Stream::new(11);
            let mut c = StationCapture::new(s).unwrap();
            c.start(st.t);
            let mut log = Vec::new();
            let ev = feed(&mut c, &mut st, 400, &mut log);
            let d = done(&ev).unwrap();
            let kept: Vec<&CaptureSample> = log
                .iter()
                .filter(|x| (d.range.first_seq..=d.range.last_seq).contains(&x.seq))
                .collect();
            assert_eq!(kept.len(), d.station.n);
            let v = |x: &CaptureSample| match triad {
                Triad::Accel => x.accel,
                Triad::Gyro => x.gyro,
            };
            let n = kept.len() as f64;
            let mut mean = [0.0; 3];
            let mut temp = 0.0;
            for x in &kept {
                for k in 0..3 {
                    mean[k] += v(x)[k] / n;
                }
                temp += x.temp_c / n;
            }
            let mut cov = [[0.0; 3]; 3];
            for x in &kept {
                for i in 0..3 {
                    for j in 0..3 {
                        cov[i][j] += (v(x)[i] - mean[i]) * (v(x)[j] - mean[j]) / (n - 1.0);
                    }
                }
            }
            let got = d.station.cov.unwrap();
            for i in 0..3 {
                let rel = (d.station.mean[i] - mean[i]).abs() / mean[i].abs();
                assert!(rel < 1e-12, "{triad:?} mean {i}: {rel:e}");
                for j in 0..3 {
                    // Relative to the axes' scale, so near-zero cross terms are judged fairly.
                    let scale = libm::sqrt(cov[i][i] * cov[j][j]);
                    let rel = (got[i][j] - cov[i][j]).abs() / scale;
                    assert!(rel < 1e-12, "{triad:?} cov {i}{j}: {rel:e}");
                }
            }
            assert!((d.station.temp_c.unwrap() - temp).abs() / temp < 1e-12);
            assert_eq!(d.station.truth, spec().truth);
            assert_eq!(d.station.label, "pos_1");
        }
    }

    #[test]
    fn progress_is_rate_limited() {
        let mut st = Stream::new(12);
        let mut c = started(&st);
        let ev = feed(&mut c, &mut st, 400, &mut Vec::new());
        let p: Vec<usize> = ev
            .iter()
            .filter_map(|e| match e {
                CaptureEvent::Progress { collected, needed } => {
                    assert_eq!(*needed, 200);
                    Some(*collected)
                }
                _ => None,
            })
            .collect();
        // 200 samples at 100 Hz = 2 s, one event per 250 ms: 1, 26, 51, ..., 176.
        assert_eq!(p, [1, 26, 51, 76, 101, 126, 151, 176]);
        assert_eq!(DT_US, 10_000);
    }

    #[test]
    fn a_turntable_station_checks_the_rate_steadiness_only() {
        let mut s = spec();
        s.triad = Triad::Gyro;
        s.truth = [0.0, 0.0, 200.0];
        s.accel_std_max = None;
        let mut st = Stream::new(13);
        st.gyro = [0.4, -0.3, 201.0];
        // The accelerometer sees the rotation: far above any stillness limit.
        st.shake = 0.5;
        let mut c = StationCapture::new(s.clone()).unwrap();
        c.start(st.t);
        let ev = feed(&mut c, &mut st, 400, &mut Vec::new());
        let d = done(&ev).unwrap();
        assert!((d.station.mean[2] - 201.0).abs() < 0.01);

        // An unsteady rate is motion.
        let mut c = StationCapture::new(s).unwrap();
        c.start(st.t);
        let mut ev = feed(&mut c, &mut st, 250, &mut Vec::new());
        st.gyro[2] += 1.0;
        ev.extend(feed(&mut c, &mut st, 10, &mut Vec::new()));
        let r = rejections(&ev);
        assert!(
            matches!(
                r[..],
                [Recapture::Motion {
                    exceedance: Exceedance {
                        quantity: Triad::Gyro,
                        axis: 2,
                        ..
                    },
                    ..
                }]
            ),
            "{r:?}"
        );
        assert!(r[0].to_string().contains("gyro z"));
    }

    #[test]
    fn start_twice_and_samples_before_start_change_nothing() {
        let mut st = Stream::new(14);
        let mut c = StationCapture::new(spec()).unwrap();
        assert_eq!(c.poll_timeout(), None);
        let s = st.next_sample();
        c.handle_sample(st.t, &s);
        c.handle_timeout(Instant(u64::MAX));
        assert_eq!(c.phase(), Phase::Idle);
        assert!(c.poll_event().is_none());
        c.start(st.t);
        c.start(st.t + Duration::from_secs(5));
        assert_eq!(c.poll_timeout(), Some(st.t + Duration::from_secs(1)));
    }
}
