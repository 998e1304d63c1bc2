//! Sans-IO tests of the session machine: a simulated lab (a sensor with known `M` and `b`
//! on a rig that follows the instructions, sampled at 100 Hz with seeded noise, switching
//! its output when asked and applying pushed parameters like a node's correction stage)
//! and a host that answers pushes; the shipped plans from `config/plans/`.

use super::*;
use crate::testutil::Stream;
use alloc::boxed::Box;
use alloc::vec;
use borelink_calib::{Mat3, Triad, Vec3};
use std::path::Path;

/// The configured sensor: a few percent of scale, cross-axis and misalignment, and a bias.
const M: Mat3 = [
    [1.021, 0.012, -0.034],
    [-0.008, 0.987, 0.019],
    [0.027, -0.015, 1.004],
];
const B: Vec3 = [0.052, -0.031, 0.084];
const DT: Duration = Duration::from_millis(10);

fn plan(name: &str) -> Plan {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/plans")
        .join(name);
    Plan::load(&path).unwrap()
}

/// A session of `plan` for node 3, sensor 1: 300 samples a station, 0.5 s settle, 100 Hz.
fn spec(plan_name: &str, push: bool, verify: bool) -> CalibrationSpec {
    CalibrationSpec {
        node: 3,
        sensor: 1,
        plan: plan(plan_name),
        push,
        verify,
        samples: Some(300),
        settle_s: Some(0.5),
        rate_hz: 100.0,
        solve: SolveOptions::default(),
        restore_output: SampleKind::Raw,
        reference: None,
    }
}

/// The lab: rig, sensor and the node's output. A clone replays the rest exactly.
#[derive(Clone)]
struct Lab {
    stream: Stream,
    triad: Triad,
    sensor: TriadParams,
    /// Truth and temperature set point of each station, per stage.
    stations: [Vec<(Vec3, Option<f64>)>; 3],
    /// Pose to reach, and when the rig reports ready (on a whole second, so a resumed
    /// session a few samples late gets the same samples).
    pending: Option<(Vec3, Instant)>,
    output: SampleKind,
    /// Version of the applied set, and the set (the node's correction stage).
    version: u64,
    applied: Option<TriadParams>,
    /// Output switch under way: (kind, when).
    switch_at: Option<(SampleKind, Instant)>,
    /// SetOutput requests to ignore before obeying (u32::MAX: never obey).
    ignore_switches: u32,
    /// Corrected samples report this version instead of the applied one.
    wrong_version: bool,
    /// Feed a decoy before each sample: another kind (or a corrected one of another
    /// version), same seq, values far off.
    decoys: bool,
    /// Shake the rig (m/s² amplitude) until this time.
    shake_until: Option<Instant>,
    /// The rig step of each station, per stage (a `turn` is followed as a turn).
    rigs: [Vec<borelink_calib::RigStep>; 3],
    /// A known-angle turn under way: start, end, rate vector (deg/s).
    turn: Option<(Instant, Instant, Vec3)>,
    /// Turn instructions the rig ignores (a rig that does not turn), first ones first.
    dead_turns: u32,
}

impl Lab {
    fn new(spec: &CalibrationSpec, seed: u64) -> Self {
        let mut stream = Stream::new(seed);
        stream.accel_noise = 2e-3;
        stream.gyro_noise = 0.02;
        let truths = |v: Vec<borelink_calib::PlannedStation>| {
            v.iter().map(|s| (s.truth, s.temp_c)).collect()
        };
        let rigs = |v: Vec<borelink_calib::PlannedStation>| v.iter().map(|s| s.rig).collect();
        let mut lab = Lab {
            stream,
            triad: spec.plan.triad,
            sensor: TriadParams::constant(M, B),
            stations: [
                truths(spec.plan.expanded()),
                truths(spec.plan.verify_stations()),
                truths(spec.plan.verify_stations()),
            ],
            pending: None,
            output: SampleKind::Raw,
            version: 0,
            applied: None,
            switch_at: None,
            ignore_switches: 0,
            wrong_version: false,
            decoys: false,
            shake_until: None,
            rigs: [
                rigs(spec.plan.expanded()),
                rigs(spec.plan.verify_stations()),
                rigs(spec.plan.verify_stations()),
            ],
            turn: None,
            dead_turns: 0,
        };
        lab.set_truth([0.0, 0.0, 9.8]);
        lab
    }

    fn set_truth(&mut self, truth: Vec3) {
        let v = self.sensor.predict(truth, self.stream.temp_c);
        match self.triad {
            Triad::Accel => {
                self.stream.accel = v;
                self.stream.gyro = [0.1, -0.05, 0.02];
            }
            Triad::Gyro => {
                self.stream.gyro = v;
                self.stream.accel = [0.0, 0.0, 9.8];
            }
        }
    }

    fn instruct(&mut self, stage: Stage, index: usize) {
        let (truth, temp) = self.stations[stage.index()][index];
        // Ambient without a set point.
        self.stream.temp_c = temp.unwrap_or(25.0);
        let us = (self.stream.t + Duration::from_millis(200)).as_micros();
        let ready = Instant(us.div_ceil(1_000_000) * 1_000_000);
        if let borelink_calib::RigStep::Turn {
            axis,
            angle_deg,
            rate_deg_s,
        } = self.rigs[stage.index()][index]
        {
            // The rig starts turning 20 ms before it says so (a tcp rig's `ok` comes once
            // the turn is under way) and stops by itself; still (truth 0) after.
            let n = libm::sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
            let rate = core::array::from_fn(|k| axis[k] / n * rate_deg_s * angle_deg.signum());
            let start = Instant(ready.as_micros() - 20_000);
            let dur = Duration::from_secs_f64(angle_deg.abs() / rate_deg_s);
            if self.dead_turns > 0 {
                self.dead_turns -= 1;
            } else {
                self.turn = Some((start, start + dur, rate));
            }
            self.pending = Some(([0.0; 3], ready));
            return;
        }
        self.pending = Some((truth, ready));
    }

    /// The true rate over the sample period ending at `t` (the mean, as a sensor's filter
    /// gives it), during a turn.
    fn turn_rate(&self, t: Instant) -> Option<Vec3> {
        let (start, end, rate) = self.turn?;
        let (a, b) = (t.as_micros().saturating_sub(10_000), t.as_micros());
        let overlap = b
            .min(end.as_micros())
            .saturating_sub(a.max(start.as_micros()));
        let f = overlap as f64 / 10_000.0;
        Some(core::array::from_fn(|k| rate[k] * f))
    }

    fn set_output(&mut self, kind: SampleKind) {
        if self.ignore_switches > 0 {
            self.ignore_switches = self.ignore_switches.saturating_sub(1);
            return;
        }
        self.switch_at = Some((kind, self.stream.t + Duration::from_millis(50)));
    }

    /// The next sample the node delivers (and the decoy before it, if any).
    fn next(&mut self) -> (Option<StreamSample>, StreamSample) {
        self.stream.shake = match self.shake_until {
            Some(t) if self.stream.t < t => 0.5,
            _ => 0.0,
        };
        if let Some(rate) = self.turn_rate(self.stream.t + DT) {
            self.stream.gyro = self.sensor.predict(rate, self.stream.temp_c);
        }
        let mut raw = self.stream.next_sample();
        let mut out = raw;
        if self.output == SampleKind::Corrected {
            let p = self.applied.unwrap_or(TriadParams::IDENTITY);
            let v = *vector(self.triad, &mut raw);
            *vector(self.triad, &mut out) = p.correct(v, raw.temp_c).unwrap();
        }
        let version = if self.wrong_version && self.output == SampleKind::Corrected {
            self.version + 1
        } else {
            self.version
        };
        let real = StreamSample {
            kind: self.output,
            params_version: version,
            sample: out,
        };
        let decoy = self.decoys.then(|| {
            let mut d = real;
            for k in 0..3 {
                vector(self.triad, &mut d.sample)[k] += 5.0;
            }
            match self.output {
                SampleKind::Raw => {
                    d.kind = SampleKind::Corrected;
                    d.params_version = self.version + 1;
                }
                // Alternate: raw output, and corrected output of another version.
                SampleKind::Corrected if raw.seq & 1 == 0 => d.kind = SampleKind::Raw,
                SampleKind::Corrected => d.params_version = self.version + 1,
            }
            d
        });
        (decoy, real)
    }
}

/// The triad's vector of a sample.
fn vector(triad: Triad, s: &mut CaptureSample) -> &mut Vec3 {
    match triad {
        Triad::Accel => &mut s.accel,
        Triad::Gyro => &mut s.gyro,
    }
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Policy {
    /// Applied, acknowledged on the next tick.
    Apply,
    Refuse,
    Reject,
    Fail,
}

/// The host: answers pushes and records what it would persist.
#[derive(Clone)]
struct Host {
    policy: Policy,
    next_version: u64,
    /// Acknowledge the applied push on the next tick.
    ack_due: Option<u64>,
    push: Option<PushProgress>,
    events: Vec<Event>,
}

impl Host {
    fn new(policy: Policy) -> Self {
        Host {
            policy,
            next_version: 41,
            ack_due: None,
            push: None,
            events: Vec::new(),
        }
    }

    /// What the host persisted, as a `Resume`.
    fn resume(&self) -> Resume {
        let mut r = Resume::default();
        for e in &self.events {
            match e {
                Event::StationDone { stage, station, .. } => match stage {
                    Stage::Calibrate => r.calibrate.push(station.clone()),
                    Stage::VerifyRaw => r.verify_raw.push(station.clone()),
                    Stage::VerifyCorrected => r.verify_corrected.push(station.clone()),
                },
                Event::Solved(s) => r.solved = Some(s.clone()),
                _ => {}
            }
        }
        r.push = self.push.clone();
        r
    }

    fn finish_push(&mut self, c: &mut Calibration, outcome: PushOutcome) {
        if let Some(p) = self.push.as_mut() {
            p.outcome = Some(outcome.clone());
        }
        c.push_finished(outcome);
    }

    fn handle(&mut self, c: &mut Calibration, lab: &mut Lab, e: &Event) {
        match e {
            Event::Instruct { stage, index, .. } => lab.instruct(*stage, *index),
            Event::SetOutput { kind } => lab.set_output(*kind),
            Event::Push { params } => {
                let version = self.next_version;
                self.next_version += 1;
                if self.policy == Policy::Refuse {
                    let reason = "condition number over the node's limit".into();
                    self.finish_push(c, PushOutcome::Refused { reason });
                    return;
                }
                self.push = Some(PushProgress {
                    id: 7,
                    version,
                    outcome: None,
                });
                c.push_started(7, version);
                match self.policy {
                    Policy::Apply => {
                        lab.applied = Some(*params);
                        lab.version = version;
                        self.ack_due = Some(version);
                    }
                    Policy::Reject => {
                        let reason = "signature".into();
                        self.finish_push(c, PushOutcome::Rejected { reason })
                    }
                    Policy::Fail => {
                        let reason = "deadline passed".into();
                        self.finish_push(c, PushOutcome::Failed { reason })
                    }
                    Policy::Refuse => {}
                }
            }
            _ => {}
        }
    }
}

/// Drive `c` until it finishes, `stop` says so after an event, or `max` ticks pass.
fn run_until(
    c: &mut Calibration,
    lab: &mut Lab,
    host: &mut Host,
    max: usize,
    stop: &mut dyn FnMut(&Event, &mut Lab) -> bool,
) -> bool {
    for _ in 0..max {
        while let Some(e) = c.poll_event() {
            host.handle(c, lab, &e);
            let halt = stop(&e, lab);
            host.events.push(e);
            if halt {
                return true;
            }
        }
        if c.state().is_finished() {
            return true;
        }
        let t = lab.stream.t + DT;
        if let Some((truth, at)) = lab.pending {
            if t >= at {
                lab.pending = None;
                lab.set_truth(truth);
                assert!(c.rig_ready(t));
            }
        }
        if let Some((kind, at)) = lab.switch_at {
            if t >= at {
                lab.output = kind;
                lab.switch_at = None;
            }
        }
        if let Some(v) = host.ack_due.take() {
            host.finish_push(c, PushOutcome::Applied { version: v });
        }
        if c.poll_timeout().is_some_and(|d| d <= t) {
            c.handle_timeout(t);
        }
        let (decoy, s) = lab.next();
        assert_eq!(lab.stream.t, t);
        if let Some(d) = decoy {
            c.handle_sample(t, &d);
        }
        c.handle_sample(t, &s);
    }
    false
}

fn run(c: &mut Calibration, lab: &mut Lab, host: &mut Host) {
    assert!(
        run_until(c, lab, host, 200_000, &mut |_, _| false),
        "the session did not end: {:?}",
        c.state()
    );
}

fn solved(events: &[Event]) -> Solved {
    events
        .iter()
        .find_map(|e| match e {
            Event::Solved(s) => Some(s.clone()),
            _ => None,
        })
        .expect("solved")
}

fn verified(events: &[Event]) -> VerifyReport {
    let mut v = events.iter().filter_map(|e| match e {
        Event::Verified(r) => Some(r.clone()),
        _ => None,
    });
    let r = v.next().expect("verified");
    assert!(v.next().is_none(), "verified twice");
    r
}

fn failure(events: &[Event]) -> (FailureKind, String) {
    match events.last() {
        Some(Event::Failed { kind, message }) => (*kind, message.clone()),
        other => panic!("not failed: {other:?}"),
    }
}

/// Every parameter within 4 reported standard errors of the configured `M` and `b`.
fn assert_recovers(s: &Solved) {
    assert_eq!(s.report.n_params, 12);
    assert_recovers_params(s, &TriadParams::constant(M, B));
}

/// Every parameter within 4 reported standard errors of `want` (`M0`, `b0` at the report's
/// reference temperature; the temperature terms when fitted).
fn assert_recovers_params(s: &Solved, want: &TriadParams) {
    let r = &s.report;
    assert!(r.weighted);
    let (m0, b0) = want.at_temperature(r.ref_temp_c.unwrap());
    let check = |what: &str, got: f64, want: f64, sd: f64| {
        assert!(sd > 0.0 && sd < 1e-3, "{what} std {sd}");
        let e = (got - want).abs();
        assert!(e < 4.0 * sd, "{what}: error {e:e} > 4 x {sd:e}");
    };
    for i in 0..3 {
        check("b", r.b[i], b0[i], r.b_std[i]);
        for j in 0..3 {
            check("M", r.m[i][j], m0[i][j], r.m_std[i][j]);
        }
    }
    if r.temperature_fitted {
        let (mt, bt) = (r.m_per_c.unwrap(), r.b_per_c.unwrap());
        let (mt_sd, bt_sd) = (r.m_per_c_std.unwrap(), r.b_per_c_std.unwrap());
        for i in 0..3 {
            check("bt", bt[i], want.b_per_c[i], bt_sd[i]);
            for j in 0..3 {
                check("Mt", mt[i][j], want.m_per_c[i][j], mt_sd[i][j]);
            }
        }
    }
    assert_eq!(s.params.m, r.m);
    assert_eq!(s.params.b, r.b);
}

fn full_run(spec: CalibrationSpec, seed: u64) -> (Calibration, Lab, Host) {
    let mut lab = Lab::new(&spec, seed);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(spec, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    (c, lab, host)
}

#[test]
fn a_full_session_recovers_m_and_b_and_verifies_the_pushed_set() {
    let (c, lab, host) = full_run(spec("recommended-accel.toml", true, true), 1);
    let ev = &host.events;
    assert_eq!(c.state(), State::Done);
    assert_eq!(ev.last(), Some(&Event::Done));
    assert_eq!(c.stage_totals(), (14 + 2 * 8, 30));
    let s = solved(ev);
    assert_recovers(&s);
    assert_eq!(c.solved(), Some(&s));
    // The sequence: 14 stations, solve, push, 8 raw stations, corrected output, 8 more,
    // the report, raw output again.
    let kinds: Vec<&str> = ev
        .iter()
        .filter_map(|e| match e {
            Event::StationDone { stage, .. } => Some(stage.as_str()),
            Event::Solved(_) => Some("solved"),
            Event::Push { .. } => Some("push"),
            Event::SetOutput {
                kind: SampleKind::Corrected,
            } => Some("corrected"),
            Event::SetOutput {
                kind: SampleKind::Raw,
            } => Some("raw"),
            Event::Verified(_) => Some("verified"),
            Event::Done => Some("done"),
            _ => None,
        })
        .collect();
    let mut want = vec!["calibrate"; 14];
    want.extend(["solved", "push"]);
    want.extend(["verify_raw"; 8]);
    want.push("corrected");
    want.extend(["verify_corrected"; 8]);
    want.extend(["verified", "raw", "done"]);
    assert_eq!(kinds, want);
    assert_eq!(
        c.push(),
        Some(&PushProgress {
            id: 7,
            version: 41,
            outcome: Some(PushOutcome::Applied { version: 41 })
        })
    );
    let r = verified(ev);
    assert_eq!(r.params_version, 41);
    assert_eq!(r.triad, Triad::Accel);
    assert_eq!(r.stations.len(), 8);
    assert_eq!(r.stations[0].label, "verify p30 r30");
    // Raw: a few percent of g off. Corrected by the node: at the noise floor (the
    // parameters' own error is of the same order).
    assert!(r.error_before > 0.05, "{r:?}");
    assert!(
        r.noise_floor > 5e-5 && r.noise_floor < 2e-4,
        "{}",
        r.noise_floor
    );
    assert!(
        r.error_after < 4.0 * r.noise_floor,
        "after {} floor {}",
        r.error_after,
        r.noise_floor
    );
    for k in 0..3 {
        assert!(r.per_axis[k].error_after < 5.0 * r.per_axis[k].noise_floor);
    }
    assert_eq!(lab.output, SampleKind::Raw);
    assert_eq!(c.ignored(), 0);
    assert_eq!(c.poll_timeout(), None);
}

#[test]
fn temperature_set_points_give_the_temperature_terms() {
    let s = spec("recommended-accel-temp.toml", true, true);
    let mut lab = Lab::new(&s, 13);
    lab.sensor.m_per_c = [[3e-4, 0.0, 0.0], [0.0, -2e-4, 0.0], [0.0, 0.0, 1e-4]];
    lab.sensor.b_per_c = [1e-3, -5e-4, 2e-3];
    let sensor = lab.sensor;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    let first = c.poll_event();
    let Some(Event::Instruct { label, lines, .. }) = &first else {
        panic!("{first:?}")
    };
    assert_eq!(label, "+x up @0C");
    assert_eq!(lines, &["temp 1 0", "still 1", "pose 1 90 0 0"]);
    host.handle(&mut c, &mut lab, first.as_ref().unwrap());
    run(&mut c, &mut lab, &mut host);
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    let solved = solved(&host.events);
    assert_eq!(solved.report.n_params, 24);
    assert!(solved.report.temperature_fitted);
    assert_recovers_params(&solved, &sensor);
    // The node corrects with the temperature model; verified at ambient.
    let r = verified(&host.events);
    assert!(r.error_after < 4.0 * r.noise_floor, "{r:?}");
}

#[test]
fn a_gyroscope_session_on_the_turntable_plan() {
    let (c, _, host) = full_run(spec("turntable-200.toml", true, true), 2);
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    assert_recovers(&solved(&host.events));
    let r = verified(&host.events);
    assert_eq!(r.unit, "deg/s");
    assert!(
        r.error_before > 1.0 && r.error_after < 4.0 * r.noise_floor,
        "{r:?}"
    );
}

#[test]
fn the_first_events_are_the_plan_warnings_then_the_first_instruction() {
    let mut c = Calibration::new(spec("paper-table1.toml", false, false), Instant::ZERO).unwrap();
    let mut ev = Vec::new();
    while let Some(e) = c.poll_event() {
        ev.push(e);
    }
    let warnings: Vec<&String> = ev
        .iter()
        .filter_map(|e| match e {
            Event::Warning(w) => Some(w),
            _ => None,
        })
        .collect();
    assert!(warnings.len() >= 2, "{ev:?}");
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("b_z") && w.contains("M_zz")),
        "{warnings:?}"
    );
    assert_eq!(ev.len(), warnings.len() + 1);
    let Some(Event::Instruct {
        stage,
        index,
        total,
        label,
        sentence,
        lines,
    }) = ev.last()
    else {
        panic!("{ev:?}")
    };
    assert_eq!((*stage, *index, *total), (Stage::Calibrate, 0, 9));
    assert_eq!(label, "hm_pos");
    assert_eq!(
        sentence,
        "set the rig to pitch 0°, roll 0° and hold it still"
    );
    assert_eq!(lines, &["still 1", "pose 1 0 0 0"]);
    assert_eq!(
        c.state(),
        State::AwaitingRig {
            stage: Stage::Calibrate,
            index: 0
        }
    );
    let cur = c.current().unwrap();
    assert_eq!(
        (cur.phase, cur.collected, cur.needed),
        (Phase::Idle, 0, 300)
    );
    assert_eq!(c.stage_totals(), (0, 9));
}

#[test]
fn a_plan_that_cannot_determine_the_parameters_is_refused() {
    let text = r#"
name = "coplanar"
triad = "accel"
settle_s = 1.0
[stillness]
window_s = 1.0
accel_std = 0.05
gyro_std = 0.5
[[station]]
pitch = 0.0
roll = 0.0
[[station]]
pitch = 0.0
roll = 30.0
[[station]]
pitch = 0.0
roll = 60.0
[[station]]
pitch = 0.0
roll = 90.0
[[station]]
pitch = 0.0
roll = 120.0
"#;
    let mut s = spec("six-position.toml", false, false);
    s.plan = Plan::from_toml_str(text, "coplanar.toml").unwrap();
    let Err(CalibrationError::PlanRefused { errors }) = Calibration::new(s, Instant::ZERO) else {
        panic!("not refused")
    };
    assert!(errors[0].contains("cannot determine"), "{errors:?}");
}

/// A change to a value and a word of the error it must cause.
type Case<T> = (&'static str, Box<dyn Fn(&mut T)>);

#[test]
fn bad_specs_are_refused() {
    let bad: [Case<CalibrationSpec>; 10] = [
        ("verification needs the push", Box::new(|s| s.push = false)),
        (
            "reference sensor 1",
            Box::new(|s| s.reference = Some((1, Vec::new()))),
        ),
        ("at least 10", Box::new(|s| s.samples = Some(9))),
        ("settle time", Box::new(|s| s.settle_s = Some(f64::NAN))),
        ("settle time", Box::new(|s| s.settle_s = Some(-1.0))),
        ("sample rate", Box::new(|s| s.rate_hz = 0.0)),
        ("sample rate", Box::new(|s| s.rate_hz = f64::INFINITY)),
        // 100 000 samples at 100 Hz cannot fit in the 120 s timeout.
        ("station timeout", Box::new(|s| s.samples = Some(100_000))),
        (
            "longer than the settle",
            Box::new(|s| s.settle_s = Some(500.0)),
        ),
        (
            "a gyro station in a accel plan",
            Box::new(|s| {
                s.plan.stations.push(borelink_calib::PlanStation {
                    label: "spin".into(),
                    kind: borelink_calib::StationKind::Turntable {
                        axis: [0.0, 0.0, 1.0],
                        rate_deg_s: 100.0,
                        direction: borelink_calib::Rotation::Clockwise,
                    },
                })
            }),
        ),
    ];
    for (want, f) in bad {
        let mut s = spec("six-position.toml", true, true);
        f(&mut s);
        match Calibration::new(s, Instant::ZERO) {
            Err(CalibrationError::Invalid(m)) => assert!(m.contains(want), "{want}: {m}"),
            Err(e) => panic!("{want}: {e}"),
            Ok(_) => panic!("{want}: accepted"),
        }
    }
}

#[test]
fn station_specs_follow_the_plan_and_the_rate() {
    let s = spec("turntable-200.toml", false, false);
    let p = &s.plan;
    let st = &p.expanded()[0];
    let sp = station_spec(p, st, None, None, 100.0).unwrap();
    assert_eq!(sp.label, st.label);
    assert_eq!(sp.triad, Triad::Gyro);
    assert_eq!(sp.truth, st.truth);
    assert_eq!(sp.samples, p.samples as usize);
    assert_eq!(sp.settle, Duration::from_secs_f64(p.settle_s));
    assert_eq!(
        sp.window,
        libm::round(p.stillness.window_s * 100.0) as usize
    );
    assert_eq!(sp.accel_std_max, None);
    assert_eq!(sp.gyro_std_max, Some(p.stillness.rate_std));
    let want_timeout = p
        .station_timeout_s
        .map_or(crate::spec::DEFAULT_TIMEOUT, Duration::from_secs_f64);
    assert_eq!(sp.timeout, want_timeout);
    assert_eq!(sp.silence_timeout, crate::spec::DEFAULT_SILENCE);
    assert_eq!(sp.max_recaptures, crate::spec::DEFAULT_MAX_RECAPTURES);

    let a = spec("recommended-accel.toml", false, false).plan;
    let sp = station_spec(&a, &a.expanded()[3], Some(50), Some(0.25), 20.0).unwrap();
    assert_eq!((sp.samples, sp.window), (50, 20));
    assert_eq!(sp.settle, Duration::from_millis(250));
    assert_eq!(sp.accel_std_max, Some(a.stillness.accel_std));
    assert_eq!(sp.gyro_std_max, Some(a.stillness.gyro_std));
    // The window is clamped to 2..=MAX_WINDOW.
    let sp = station_spec(&a, &a.expanded()[0], Some(10), None, 1.0).unwrap();
    assert_eq!(sp.window, 2);
    let mut big = a.clone();
    big.stillness.window_s = 3000.0;
    big.station_timeout_s = Some(86_000.0);
    let w = station_spec(&big, &big.expanded()[0], None, None, 100.0)
        .unwrap()
        .window;
    assert_eq!(w, crate::spec::MAX_WINDOW);
}

#[test]
fn motion_in_a_station_is_rejected_and_the_station_recaptured() {
    let s = spec("six-position.toml", false, false);
    let mut lab = Lab::new(&s, 3);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    let mut bumped = false;
    run_until(&mut c, &mut lab, &mut host, 200_000, &mut |e, lab| {
        if let Event::Progress {
            stage: Stage::Calibrate,
            index: 2,
            collected,
            ..
        } = e
        {
            if *collected > 100 && !bumped {
                bumped = true;
                lab.shake_until = Some(lab.stream.t + Duration::from_millis(300));
            }
        }
        false
    });
    assert!(bumped);
    assert_eq!(c.state(), State::Done);
    let rejected: Vec<_> = host
        .events
        .iter()
        .filter_map(|e| match e {
            Event::StationRejected {
                stage,
                index,
                message,
                recaptures,
            } => Some((*stage, *index, message.clone(), *recaptures)),
            _ => None,
        })
        .collect();
    assert_eq!(rejected.len(), 1, "{rejected:?}");
    let (stage, index, message, recaptures) = &rejected[0];
    assert_eq!((*stage, *index, *recaptures), (Stage::Calibrate, 2, 1));
    assert!(message.starts_with("rig moved after"), "{message}");
    let done = host
        .events
        .iter()
        .find_map(|e| match e {
            Event::StationDone {
                index: 2, station, ..
            } => Some(station.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(done.recaptures.len(), 1);
    assert_eq!(done.station.n, 300);
    assert_recovers(&solved(&host.events));
}

#[test]
fn samples_of_the_wrong_kind_or_version_are_ignored_in_every_stage() {
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, 4);
    lab.decoys = true;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    // A decoy mixed in would have shifted a mean by 5 m/s² (the real sample with the same
    // seq would then have been dropped as a duplicate) or broken stillness.
    assert_recovers(&solved(&host.events));
    let r = verified(&host.events);
    assert!(r.error_after < 4.0 * r.noise_floor, "{r:?}");
    for e in &host.events {
        if let Event::StationDone { station, .. } = e {
            assert_eq!(station.ignored, 0);
            assert!(station.recaptures.is_empty());
        }
    }
    // Every decoy fed while a stage was current was counted (a few thousand).
    assert!(c.ignored() > 3000, "{}", c.ignored());
}

#[test]
fn corrected_samples_of_another_version_never_complete_the_switch() {
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, 5);
    lab.wrong_version = true;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    let (kind, message) = failure(&host.events);
    assert_eq!(kind, FailureKind::VerifyFailed);
    assert!(
        message.contains("no corrected sample after 4 requests"),
        "{message}"
    );
    // Asked 1 + 3 times, then, on the way out, for raw output again.
    let asks: Vec<SampleKind> = host
        .events
        .iter()
        .filter_map(|e| match e {
            Event::SetOutput { kind } => Some(*kind),
            _ => None,
        })
        .collect();
    let mut want = vec![SampleKind::Corrected; 4];
    want.push(SampleKind::Raw);
    assert_eq!(asks, want);
    assert!(c.ignored() == 0, "no stage was current");
    assert_eq!(c.stage_totals(), (6 + 8, 6 + 16));
}

#[test]
fn set_output_is_repeated_until_the_node_switches() {
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, 6);
    // The first two requests are lost.
    lab.ignore_switches = 2;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    let mut switch_started = None;
    let mut corrected_instruct = None;
    run_until(&mut c, &mut lab, &mut host, 200_000, &mut |e, lab| {
        match e {
            Event::SetOutput {
                kind: SampleKind::Corrected,
            } if switch_started.is_none() => switch_started = Some(lab.stream.t),
            Event::Instruct {
                stage: Stage::VerifyCorrected,
                index: 0,
                ..
            } => corrected_instruct = Some(lab.stream.t),
            _ => {}
        }
        false
    });
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    let asks = host
        .events
        .iter()
        .filter(|e| {
            matches!(
                e,
                Event::SetOutput {
                    kind: SampleKind::Corrected
                }
            )
        })
        .count();
    assert_eq!(asks, 3);
    // Two timeouts of 10 s, then the switch (50 ms) and the first sample.
    let waited = corrected_instruct.unwrap() - switch_started.unwrap();
    assert!(waited >= Duration::from_secs(20) && waited < Duration::from_millis(20_200));
}

#[test]
fn a_node_that_ignores_set_output_fails_the_session() {
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, 7);
    lab.ignore_switches = u32::MAX;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    let (kind, _) = failure(&host.events);
    assert_eq!(kind, FailureKind::VerifyFailed);
    assert_eq!(c.state(), State::Failed);
    assert_eq!(c.poll_timeout(), None);
}

#[test]
fn push_outcomes_end_the_session_with_their_failure() {
    for (policy, want) in [
        (Policy::Refuse, FailureKind::SolveRefused),
        (Policy::Reject, FailureKind::PushRejected),
        (Policy::Fail, FailureKind::PushFailed),
    ] {
        let s = spec("six-position.toml", true, true);
        let mut lab = Lab::new(&s, 8);
        let mut host = Host::new(policy);
        let mut c = Calibration::new(s, lab.stream.t).unwrap();
        run(&mut c, &mut lab, &mut host);
        let (kind, message) = failure(&host.events);
        assert_eq!(kind, want, "{policy:?}: {message}");
        assert_eq!(c.state(), State::Failed);
        assert!(!host
            .events
            .iter()
            .any(|e| matches!(e, Event::SetOutput { .. })));
        let reason = match policy {
            Policy::Refuse => "condition number",
            Policy::Reject => "signature",
            _ => "deadline",
        };
        assert!(message.contains(reason), "{message}");
        // Solved before the push.
        solved(&host.events);
        assert_eq!(c.stage_totals(), (6, 22));
    }
}

#[test]
fn a_fit_the_solver_refuses_is_never_pushed() {
    // A noiseless sensor: every station covariance is singular, the weighted fit refused.
    let s = spec("six-position.toml", true, false);
    let mut lab = Lab::new(&s, 9);
    lab.stream.accel_noise = 0.0;
    lab.stream.gyro_noise = 0.0;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    let (kind, message) = failure(&host.events);
    assert_eq!(kind, FailureKind::SolveRefused);
    assert!(message.contains("singular"), "{message}");
    assert!(!host
        .events
        .iter()
        .any(|e| matches!(e, Event::Push { .. } | Event::Solved(_))));
}

#[test]
fn without_push_the_session_ends_after_the_solve() {
    let (c, _, host) = full_run(spec("six-position.toml", false, false), 10);
    assert_eq!(c.state(), State::Done);
    let n = host.events.len();
    assert!(matches!(host.events[n - 2], Event::Solved(_)));
    assert_eq!(host.events[n - 1], Event::Done);
}

#[test]
fn a_rig_failure_fails_the_capture() {
    let s = spec("six-position.toml", false, false);
    let mut c = Calibration::new(s, Instant::ZERO).unwrap();
    while c.poll_event().is_some() {}
    c.rig_failed("tcp rig 127.0.0.1:9 unreachable".into());
    let ev: Vec<Event> = core::iter::from_fn(|| c.poll_event()).collect();
    let (kind, message) = failure(&ev);
    assert_eq!(kind, FailureKind::CaptureFailed);
    assert!(message.contains("unreachable"), "{message}");
    assert_eq!(c.state(), State::Failed);
    c.rig_failed("again".into());
    assert_eq!(c.poll_event(), None);
}

#[test]
fn a_station_that_fails_fails_the_session_with_its_stage_kind() {
    let s = spec("six-position.toml", false, false);
    let mut c = Calibration::new(s, Instant::ZERO).unwrap();
    while c.poll_event().is_some() {}
    assert!(c.rig_ready(Instant::ZERO));
    assert!(!c.rig_ready(Instant::ZERO), "not awaiting the rig");
    // No sample at all: the station times out.
    let mut t = Instant::ZERO;
    for _ in 0..10 {
        let Some(d) = c.poll_timeout() else { break };
        t = d;
        c.handle_timeout(t);
    }
    let ev: Vec<Event> = core::iter::from_fn(|| c.poll_event()).collect();
    let (kind, message) = failure(&ev);
    assert_eq!(kind, FailureKind::CaptureFailed);
    assert!(
        message.starts_with("calibrate station 0 '+x up': timed out"),
        "{message}"
    );
    assert_eq!(t, Instant::from_millis(120_000));
}

#[test]
fn cancel_ends_the_session_and_restores_a_switched_output() {
    let s = spec("six-position.toml", false, false);
    let mut lab = Lab::new(&s, 11);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run_until(&mut c, &mut lab, &mut host, 200_000, &mut |e, _| {
        matches!(e, Event::Collecting { index: 1, .. })
    });
    while c.poll_event().is_some() {}
    let cur = c.current().unwrap();
    assert_eq!((cur.index, cur.phase), (1, Phase::Collecting));
    assert_eq!(c.stage_totals(), (1, 6));
    c.cancel();
    assert_eq!(c.poll_event(), Some(Event::Cancelled));
    assert_eq!(c.state(), State::Cancelled);
    assert_eq!((c.poll_timeout(), c.current()), (None, None));
    assert_eq!(c.stage_totals(), (1, 6));
    c.cancel();
    let (_, s) = lab.next();
    c.handle_sample(lab.stream.t, &s);
    assert_eq!(c.poll_event(), None);

    // In the corrected verification: raw output is asked for on the way out.
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, 12);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run_until(&mut c, &mut lab, &mut host, 200_000, &mut |e, _| {
        matches!(
            e,
            Event::StationDone {
                stage: Stage::VerifyCorrected,
                index: 2,
                ..
            }
        )
    });
    c.cancel();
    let ev: Vec<Event> = core::iter::from_fn(|| c.poll_event()).collect();
    let n = ev.len();
    assert_eq!(
        ev[n - 2],
        Event::SetOutput {
            kind: SampleKind::Raw
        }
    );
    assert_eq!(ev[n - 1], Event::Cancelled);
}

/// Interrupt a full run after the first event `at` matches, resume from what the host
/// persisted, and check the final solve and verification equal the uninterrupted run's.
fn resume_gives_the_same_result(
    seed: u64,
    at: &dyn Fn(&Event) -> bool,
    check: &dyn Fn(&Calibration),
) {
    let s = spec("six-position.toml", true, true);
    let mut lab = Lab::new(&s, seed);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s.clone(), lab.stream.t).unwrap();
    assert!(run_until(
        &mut c,
        &mut lab,
        &mut host,
        200_000,
        &mut |e, _| at(e)
    ));
    assert!(!c.state().is_finished());
    let (mut lab2, mut host2) = (lab.clone(), host.clone());
    run(&mut c, &mut lab, &mut host);
    assert_eq!(c.state(), State::Done);

    let mut r = Calibration::resume(s, host2.resume(), lab2.stream.t).unwrap();
    check(&r);
    run(&mut r, &mut lab2, &mut host2);
    assert_eq!(r.state(), State::Done, "{:?}", host2.events.last());
    assert_eq!(solved(&host2.events), solved(&host.events));
    assert_eq!(verified(&host2.events), verified(&host.events));
    assert_eq!(lab2.output, SampleKind::Raw);
    // Nothing captured twice.
    let done = |h: &Host| {
        h.events
            .iter()
            .filter(|e| matches!(e, Event::StationDone { .. }))
            .count()
    };
    assert_eq!(done(&host2), done(&host));
    assert_eq!(done(&host), 22);
}

#[test]
fn resume_mid_calibration() {
    resume_gives_the_same_result(
        20,
        &|e| {
            matches!(
                e,
                Event::StationDone {
                    stage: Stage::Calibrate,
                    index: 2,
                    ..
                }
            )
        },
        &|r| {
            assert_eq!(
                r.state(),
                State::AwaitingRig {
                    stage: Stage::Calibrate,
                    index: 3
                }
            );
            assert_eq!(r.stage_totals(), (3, 22));
        },
    );
}

#[test]
fn resume_after_the_solve() {
    resume_gives_the_same_result(21, &|e| matches!(e, Event::Solved(_)), &|r| {
        assert_eq!(r.state(), State::Pushing);
        assert!(r.solved().is_some());
        assert_eq!(r.stage_totals(), (6, 22));
    });
}

#[test]
fn resume_while_pushing_without_an_outcome() {
    resume_gives_the_same_result(22, &|e| matches!(e, Event::Push { .. }), &|r| {
        assert_eq!(r.state(), State::Pushing);
        assert_eq!(
            r.push().map(|p| (p.id, p.version, p.outcome.clone())),
            Some((7, 41, None))
        );
    });
}

#[test]
fn resume_mid_raw_verification() {
    resume_gives_the_same_result(
        23,
        &|e| {
            matches!(
                e,
                Event::StationDone {
                    stage: Stage::VerifyRaw,
                    index: 4,
                    ..
                }
            )
        },
        &|r| {
            assert_eq!(
                r.state(),
                State::AwaitingRig {
                    stage: Stage::VerifyRaw,
                    index: 5
                }
            );
            assert_eq!(r.stage_totals(), (11, 22));
        },
    );
}

#[test]
fn resume_mid_corrected_verification_asks_for_corrected_output_first() {
    resume_gives_the_same_result(
        24,
        &|e| {
            matches!(
                e,
                Event::StationDone {
                    stage: Stage::VerifyCorrected,
                    index: 3,
                    ..
                }
            )
        },
        &|r| {
            assert_eq!(
                r.state(),
                State::SwitchingOutput {
                    to: SampleKind::Corrected
                }
            );
            assert_eq!(r.stage_totals(), (18, 22));
        },
    );
}

#[test]
fn resume_after_the_last_corrected_station_reports_and_restores() {
    resume_gives_the_same_result(
        25,
        &|e| {
            matches!(
                e,
                Event::StationDone {
                    stage: Stage::VerifyCorrected,
                    index: 7,
                    ..
                }
            )
        },
        &|r| {
            assert_eq!(
                r.state(),
                State::SwitchingOutput {
                    to: SampleKind::Raw
                }
            );
            assert_eq!(r.stage_totals(), (22, 22));
        },
    );
}

#[test]
fn resume_data_that_does_not_fit_is_refused() {
    let s = spec("six-position.toml", true, true);
    let (_, _, host) = full_run(s.clone(), 30);
    let full = host.resume();
    let cases: [Case<Resume>; 6] = [
        ("before the solve", Box::new(|r| r.solved = None)),
        (
            "solved with 5 of 6",
            Box::new(|r| {
                r.calibrate.pop();
            }),
        ),
        ("calibrate stations", Box::new(|r| r.calibrate.swap(0, 1))),
        (
            "without an applied push",
            Box::new(|r| r.push.as_mut().unwrap().outcome = None),
        ),
        (
            "before the raw ones",
            Box::new(|r| {
                r.verify_raw.pop();
            }),
        ),
        (
            "verify_corrected stations",
            Box::new(|r| {
                let extra = r.verify_corrected[0].clone();
                r.verify_corrected.push(extra);
            }),
        ),
    ];
    for (want, f) in cases {
        let mut r = full.clone();
        f(&mut r);
        match Calibration::resume(s.clone(), r, Instant::ZERO) {
            Err(CalibrationError::Invalid(m)) => assert!(m.contains(want), "{want}: {m}"),
            Err(e) => panic!("{want}: {e}"),
            Ok(_) => panic!("{want}: accepted"),
        }
    }
    let mut no_verify = s.clone();
    no_verify.verify = false;
    assert!(Calibration::resume(no_verify, full.clone(), Instant::ZERO).is_err());
    let mut no_push = s.clone();
    no_push.push = false;
    no_push.verify = false;
    let mut r = full.clone();
    r.verify_raw.clear();
    r.verify_corrected.clear();
    assert!(Calibration::resume(no_push, r, Instant::ZERO).is_err());
    // A push that failed resumes as failed.
    let mut r = full;
    r.verify_raw.clear();
    r.verify_corrected.clear();
    r.push.as_mut().unwrap().outcome = Some(PushOutcome::Rejected {
        reason: "version".into(),
    });
    let mut c = Calibration::resume(s, r, Instant::ZERO).unwrap();
    assert_eq!(c.state(), State::Failed);
    let ev: Vec<Event> = core::iter::from_fn(|| c.poll_event()).collect();
    assert_eq!(failure(&ev).0, FailureKind::PushRejected);
}

#[test]
fn the_agreement_with_a_reference_sensor_is_reported() {
    let (_, _, first) = full_run(spec("six-position.toml", true, true), 40);
    let reference = verified(&first.events).stations;
    let mut s = spec("six-position.toml", true, true);
    s.sensor = 2;
    s.reference = Some((1, reference.clone()));
    let (_, _, second) = full_run(s, 41);
    let r = verified(&second.events);
    let a = r.agreement.clone().unwrap();
    assert_eq!((a.reference_sensor, a.stations), (1, 8));
    // Both corrected to the same truth: they agree to their noise.
    assert!(
        a.rms_difference < 4.0 * r.noise_floor,
        "{a:?} {}",
        r.noise_floor
    );
    let diffs = r
        .stations
        .iter()
        .zip(&reference)
        .flat_map(|(s, q)| (0..3).map(move |k| s.corrected_mean[k] - q.corrected_mean[k]));
    let want = libm::sqrt(diffs.map(|d| d * d).sum::<f64>() / 24.0);
    assert!((a.rms_difference - want).abs() < 1e-15);
}

#[test]
fn names_are_the_api_contracts() {
    let stages: Vec<&str> = Stage::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(stages, ["calibrate", "verify_raw", "verify_corrected"]);
    for s in Stage::ALL {
        assert_eq!(Stage::from_name(s.as_str()), Some(s));
    }
    assert_eq!(Stage::from_name("solve"), None);
    let st = Stage::Calibrate;
    let states = [
        (
            State::AwaitingRig {
                stage: st,
                index: 0,
            },
            "awaiting_rig",
        ),
        (
            State::Capturing {
                stage: st,
                index: 0,
            },
            "capturing",
        ),
        (State::Pushing, "pushing"),
        (
            State::SwitchingOutput {
                to: SampleKind::Raw,
            },
            "switching_output",
        ),
        (State::Done, "done"),
        (State::Failed, "failed"),
        (State::Cancelled, "cancelled"),
    ];
    for (s, n) in states {
        assert_eq!(s.as_str(), n);
    }
    let kinds = [
        (FailureKind::CaptureFailed, "capture_failed"),
        (FailureKind::SolveRefused, "solve_refused"),
        (FailureKind::PushRejected, "push_rejected"),
        (FailureKind::PushFailed, "push_failed"),
        (FailureKind::VerifyFailed, "verify_failed"),
    ];
    for (k, n) in kinds {
        assert_eq!(k.as_str(), n);
    }
}

mod fixture_free;
/// Known-angle plans (issue 12 item 3): the turns are captured by the turn capture and
/// solved with the still stations by `calib::known_angle`; the verification stations of
/// the shipped plan are derived turns about the diagonals.
#[test]
fn a_known_angle_session_recovers_m_and_b_and_verifies_by_turns() {
    let s = spec("gyro-known-angle.toml", true, true);
    assert!(s
        .plan
        .verify_stations()
        .iter()
        .all(|v| matches!(v.rig, borelink_calib::RigStep::Turn { .. })));
    let (c, _, host) = full_run(s, 60);
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    let sol = solved(&host.events);
    assert!(sol.report.known_angle);
    assert_recovers(&sol);
    // The turns carry their integration; the still stations do not.
    let done: Vec<&CapturedStation> = host
        .events
        .iter()
        .filter_map(|e| match e {
            Event::StationDone {
                stage: Stage::Calibrate,
                station,
                ..
            } => Some(station),
            _ => None,
        })
        .collect();
    assert_eq!(done.len(), 8);
    assert!(done[0].turn.is_none() && done[7].turn.is_none());
    for t in &done[1..7] {
        let r = t.turn.as_ref().unwrap();
        assert!(r.duration_s > 4.0 && r.duration_s < 7.0, "{r:?}");
        assert!(t.recaptures.is_empty(), "{:?}", t.recaptures);
    }
    // Each station's residual in degrees is reported.
    assert!(sol.report.stations.iter().all(|s| s.residual_deg.is_some()));
    let r = verified(&host.events);
    assert_eq!(r.unit, "deg/s");
    assert_eq!(r.stations.len(), 6);
    // Raw: a few percent of 90 deg/s off; corrected: the solve's own uncertainty (M's
    // ~1e-4 times 90 deg/s) and the noise.
    assert!(r.error_before > 1.0 && r.error_after < 0.05, "{r:?}");
}

#[test]
fn a_turn_the_rig_did_not_make_is_instructed_again() {
    let s = spec("gyro-known-angle.toml", true, false);
    let mut lab = Lab::new(&s, 61);
    lab.dead_turns = 1;
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    assert_eq!(c.state(), State::Done, "{:?}", host.events.last());
    let ev = &host.events;
    let p = ev
        .iter()
        .position(|e| matches!(e, Event::StationRejected { index: 1, .. }))
        .expect("rejected");
    let Event::StationRejected {
        message,
        recaptures,
        ..
    } = &ev[p]
    else {
        unreachable!()
    };
    assert!(message.contains("360.0° were planned"), "{message}");
    assert_eq!(*recaptures, 1);
    // Instructed again for the same station, right after.
    assert!(matches!(
        &ev[p + 1],
        Event::Instruct {
            stage: Stage::Calibrate,
            index: 1,
            lines,
            ..
        } if lines == &["turn 1 1 0 0 360 90"]
    ));
    assert_recovers(&solved(ev));
}

#[test]
fn a_known_angle_session_resumes_with_its_stored_turns() {
    let s = spec("gyro-known-angle.toml", true, true);
    let mut lab = Lab::new(&s, 62);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s.clone(), lab.stream.t).unwrap();
    assert!(run_until(
        &mut c,
        &mut lab,
        &mut host,
        200_000,
        &mut |e, _| {
            matches!(
                e,
                Event::StationDone {
                    stage: Stage::Calibrate,
                    index: 3,
                    ..
                }
            )
        }
    ));
    let before = host.resume();
    assert_eq!(before.calibrate.len(), 4);
    assert!(before.calibrate[1].turn.is_some());
    let mut r = Calibration::resume(s, before.clone(), lab.stream.t).unwrap();
    let mut host2 = host.clone();
    run(&mut r, &mut lab, &mut host2);
    assert_eq!(r.state(), State::Done, "{:?}", host2.events.last());
    let after = host2.resume();
    // The stored turns are used as they are, the rest captured after the restart.
    assert_eq!(after.calibrate[..4], before.calibrate[..]);
    assert_eq!(after.calibrate.len(), 8);
    assert_recovers(&solved(&host2.events));
    assert!(verified(&host2.events).error_after < 0.05);
}
