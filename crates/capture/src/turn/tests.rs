//! Turn capture tests: a simulated lab (the crate's synthetic stream plus a rig that turns
//! after an instruction, a sensor `M`, delivery late and in batches) drives a
//! [`TurnCapture`] the way a session would.

use super::*;
use crate::testutil::{Stream, DT_US};

use borelink_calib::known_angle::{solve_known_angle, TurnRecord};
use borelink_calib::{Mat3, SolveOptions};

const M: Mat3 = [
    [1.01, 0.004, -0.002],
    [0.003, 0.985, 0.006],
    [-0.005, 0.002, 1.02],
];

fn spec(angle: Vec3, rate: f64) -> StationSpec {
    let mut s = StationSpec::new(
        "+x",
        Triad::Gyro,
        core::array::from_fn(|k| angle[k] / norm(&angle) * rate),
    );
    s.samples = 600;
    s.window = 50;
    s.accel_std_max = None;
    s.gyro_std_max = Some(0.1);
    s.timeout = Duration::from_secs(30);
    s.silence_timeout = Duration::from_millis(500);
    s.turn = Some(TurnSpec {
        angle_deg: angle,
        rate_deg_s: rate,
    });
    s
}

/// A rig turn: from `start` (µs, measured time), at `rate` about `axis` (unit) for
/// `angle/rate` seconds.
#[derive(Clone, Copy)]
struct RigTurn {
    start: u64,
    axis: Vec3,
    rate: f64,
    dur_us: u64,
}

struct Lab {
    stream: Stream,
    /// Delivery delay, µs, and batch period (samples are delivered at multiples of it).
    delay: u64,
    batch: u64,
    /// After an instruction at t: the rig starts at t + lag and says ok at start + ok_after.
    lag: u64,
    ok_after: u64,
    /// The rig does nothing when told (a broken rig) for the first `dead` instructions.
    dead: usize,
    /// Angle the rig actually turns, as a factor of the planned one.
    angle_factor: f64,
    turns: Vec<RigTurn>,
    queue: VecDeque<(u64, CaptureSample)>,
    ready_at: Option<u64>,
    instructions: usize,
    /// Drop the samples with these seqs (a gap).
    drop: Vec<u32>,
    /// Each sample's time is the start of its period (the rate over the next period).
    stamp_start: bool,
}

impl Lab {
    fn new(seed: u64) -> Self {
        let mut stream = Stream::new(seed);
        stream.gyro_noise = 0.02;
        Lab {
            stream,
            delay: 0,
            batch: DT_US,
            lag: 2_000,
            ok_after: 20_000,
            dead: 0,
            angle_factor: 1.0,
            turns: Vec::new(),
            queue: VecDeque::new(),
            ready_at: None,
            instructions: 0,
            drop: Vec::new(),
            stamp_start: false,
        }
    }

    /// True mean rate over the sample period ending at `t` (µs).
    fn rate(&self, t: u64) -> Vec3 {
        let (a, b) = (t.saturating_sub(DT_US), t);
        let mut out = [0.0; 3];
        for r in &self.turns {
            let (s, e) = (r.start, r.start + r.dur_us);
            let overlap = b.min(e).saturating_sub(a.max(s)) as f64 / DT_US as f64;
            for k in 0..3 {
                out[k] += r.axis[k] * r.rate * overlap;
            }
        }
        out
    }

    fn instruct(&mut self, cap: &mut TurnCapture, now: u64) {
        self.instructions += 1;
        let t = cap.turn;
        if self.instructions > self.dead {
            let start = now + self.lag;
            let dur = (t.angle_norm() * self.angle_factor / t.rate_deg_s * 1e6) as u64;
            self.turns.push(RigTurn {
                start,
                axis: core::array::from_fn(|k| t.angle_deg[k] / t.angle_norm()),
                rate: t.rate_deg_s,
                dur_us: dur,
            });
            self.ready_at = Some(start + self.ok_after);
        } else {
            self.ready_at = Some(now + self.ok_after);
        }
    }

    /// Run `cap` from `from` µs for at most `max_s` seconds; instructs at `instruct_at`.
    /// Returns every event.
    fn run(&mut self, cap: &mut TurnCapture, instruct_at: u64, max_s: u64) -> Vec<CaptureEvent> {
        let mut out = Vec::new();
        let mut instructed = false;
        let end = self.stream.t.as_micros() + max_s * 1_000_000;
        while self.stream.t.as_micros() < end {
            let next = self.stream.t.as_micros() + DT_US;
            if !instructed && next >= instruct_at {
                cap.instruct(Instant(next));
                self.instruct(cap, next);
                instructed = true;
            }
            let mut s = self.stream.next_sample();
            let t = s.measured_at.as_micros();
            let true_rate = self.rate(if self.stamp_start { t + DT_US } else { t });
            let mr = borelink_calib::linalg::mat_vec3(&M, &true_rate);
            for k in 0..3 {
                s.gyro[k] += mr[k];
            }
            if !self.drop.contains(&s.seq) {
                self.queue.push_back((t + self.delay, s));
            }
            let now = t;
            if now.is_multiple_of(self.batch) {
                while self.queue.front().is_some_and(|(d, _)| *d <= now) {
                    let (_, x) = self.queue.pop_front().unwrap();
                    cap.handle_sample(Instant(now), &x);
                }
            }
            if self.ready_at.is_some_and(|r| r <= now) {
                self.ready_at = None;
                cap.start(Instant(now));
            }
            if cap.poll_timeout().is_some_and(|d| d.as_micros() <= now) {
                cap.handle_timeout(Instant(now));
            }
            while let Some(e) = cap.poll_event() {
                if matches!(e, CaptureEvent::Rejected { .. }) {
                    // The session instructs again at once.
                    self.instruct(cap, now);
                }
                let end = matches!(e, CaptureEvent::Done(_) | CaptureEvent::Failed(_));
                out.push(e);
                if end {
                    return out;
                }
            }
        }
        out
    }
}

fn done(ev: &[CaptureEvent]) -> &CapturedStation {
    match ev.last() {
        Some(CaptureEvent::Done(c)) => c,
        other => panic!("not done: {other:?}\n{ev:?}"),
    }
}

/// `∫meas dt − (M·θ + b·T)` for a record, per axis, against its σ `0.02·√Σw²`.
fn normalized_misfit(r: &TurnRecord, b: Vec3, noise: f64) -> f64 {
    let mt = borelink_calib::linalg::mat_vec3(&M, &r.angle_deg);
    let sigma = noise * libm::sqrt(r.sum_w2);
    (0..3)
        .map(|k| ((r.integral[k] - mt[k] - b[k] * r.duration_s) / sigma).abs())
        .fold(0.0, f64::max)
}

/// Seeds the ring with `pre` seconds of still samples before the instruction at `at` s.
fn seed(lab: &mut Lab, cap: &mut TurnCapture, pre_s: u64) -> u64 {
    for _ in 0..pre_s * 100 {
        let s = lab.stream.next_sample();
        cap.handle_sample(s.measured_at, &s);
    }
    lab.stream.t.as_micros()
}

#[test]
fn a_turn_integrates_to_m_theta_plus_b_t() {
    let mut lab = Lab::new(1);
    let mut cap = TurnCapture::new(spec([360.0, 0.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let ev = lab.run(&mut cap, t0 + DT_US, 20);
    let c = done(&ev);
    let r = c.turn.as_ref().unwrap();
    assert!(matches!(ev[0], CaptureEvent::Collecting { .. }));
    // The integration starts with the seeded still window (50 samples before the
    // instruction) and ends with a still window after the expected end.
    assert_eq!(c.range.last_seq - c.range.first_seq + 1, r.n as u32);
    assert!(
        r.duration_s > 2.0 + 0.49 && r.duration_s < 3.2,
        "{}",
        r.duration_s
    );
    let b = lab.stream.gyro;
    let z = normalized_misfit(r, b, 0.02);
    assert!(z < 4.0, "misfit {z}σ: {r:?}");
    // The station form: truth the plan's mean rate, mean the integral over 2 s.
    assert_eq!(c.station.truth, [180.0, 0.0, 0.0]);
    assert!((c.station.mean[0] - r.integral[0] / 2.0).abs() < 1e-12);
    assert!(c.station.cov.is_some() && c.recaptures.is_empty());
}

#[test]
fn a_late_batched_stream_gives_the_same_integral() {
    // 300 ms late, delivered in 100 ms batches; the rig starts 2 ms after the instruction
    // and its ok comes 20 ms later, long before the turn's first samples arrive.
    let mut lab = Lab::new(2);
    lab.delay = 300_000;
    lab.batch = 100_000;
    let mut cap = TurnCapture::new(spec([0.0, -360.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let ev = lab.run(&mut cap, t0 + 5 * DT_US, 20);
    let r = done(&ev).turn.clone().unwrap();
    let z = normalized_misfit(&r, lab.stream.gyro, 0.02);
    assert!(z < 4.0, "misfit {z}σ: {r:?}");
    // Without a seed (the samples before the instruction all arrive late): still whole.
    let mut lab = Lab::new(3);
    lab.delay = 300_000;
    lab.batch = 100_000;
    let mut cap = TurnCapture::new(spec([0.0, 0.0, 360.0], 180.0)).unwrap();
    let ev = lab.run(&mut cap, 1_000_000, 20);
    let r = done(&ev).turn.clone().unwrap();
    assert!(normalized_misfit(&r, lab.stream.gyro, 0.02) < 4.0);
}

#[test]
fn samples_stamped_at_the_start_of_their_period_start_still() {
    // The rig starts 2 ms after the instruction: the last sample stamped before it already
    // carries 8 ms of the turn. The still check leaves it out, the integral keeps it.
    let mut lab = Lab::new(11);
    lab.stamp_start = true;
    let mut cap = TurnCapture::new(spec([360.0, 0.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let ev = lab.run(&mut cap, t0 + DT_US, 20);
    let c = done(&ev);
    assert!(c.recaptures.is_empty(), "{:?}", c.recaptures);
    let z = normalized_misfit(c.turn.as_ref().unwrap(), lab.stream.gyro, 0.02);
    assert!(z < 4.0, "misfit {z}σ: {c:?}");
}

#[test]
fn several_turns_solve_to_the_sensor() {
    let mut records = Vec::new();
    let mut lab = Lab::new(4);
    for (i, a) in [
        [360.0, 0.0, 0.0],
        [-360.0, 0.0, 0.0],
        [0.0, 360.0, 0.0],
        [0.0, -360.0, 0.0],
        [0.0, 0.0, 360.0],
        [0.0, 0.0, -360.0],
    ]
    .into_iter()
    .enumerate()
    {
        let mut s = spec(a, 180.0);
        s.label = alloc::format!("t{i}");
        let mut cap = TurnCapture::new(s).unwrap();
        let t0 = seed(&mut lab, &mut cap, 1);
        let ev = lab.run(&mut cap, t0 + DT_US, 20);
        records.push(*done(&ev).turn.clone().unwrap());
    }
    // A static station from the same stream.
    let mut integ = AngleIntegrator::new("still", [0.0; 3]);
    for _ in 0..1000 {
        let s = lab.stream.next_sample();
        integ.push(secs(s.measured_at), s.gyro).unwrap();
    }
    records.push(integ.finish().unwrap());
    let sol = solve_known_angle(&records, &SolveOptions::default()).unwrap();
    let p = &sol.solution;
    for i in 0..3 {
        assert!(
            (p.params.b[i] - lab.stream.gyro[i]).abs() < 4.0 * p.std.b[i],
            "b{i}"
        );
        for j in 0..3 {
            assert!(
                (p.params.m[i][j] - M[i][j]).abs() < 4.0 * p.std.m[i][j],
                "M{i}{j}: {} vs {} ± {}",
                p.params.m[i][j],
                M[i][j],
                p.std.m[i][j]
            );
        }
    }
}

#[test]
fn a_rig_that_does_not_turn_is_told_again() {
    let mut lab = Lab::new(5);
    lab.dead = 1;
    let mut cap = TurnCapture::new(spec([360.0, 0.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let ev = lab.run(&mut cap, t0 + DT_US, 30);
    let c = done(&ev);
    assert_eq!(lab.instructions, 2);
    assert!(
        matches!(c.recaptures[..], [Recapture::TurnAngle { measured_deg, planned_deg }]
            if measured_deg < 10.0 && planned_deg == 360.0),
        "{:?}",
        c.recaptures
    );
    assert!(normalized_misfit(c.turn.as_ref().unwrap(), lab.stream.gyro, 0.02) < 4.0);
    // A rig that turns a third of the angle: refused too (and a broken rig for good fails).
    let mut lab = Lab::new(6);
    lab.angle_factor = 0.3;
    let mut s = spec([360.0, 0.0, 0.0], 180.0);
    s.max_recaptures = 1;
    let mut cap = TurnCapture::new(s).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let ev = lab.run(&mut cap, t0 + DT_US, 30);
    let Some(CaptureEvent::Failed(Failure::TooManyRecaptures {
        recaptures: 1,
        last,
    })) = ev.last()
    else {
        panic!("{ev:?}")
    };
    assert!(last.to_string().contains("360.0° were planned"), "{last}");
}

#[test]
fn a_gap_during_the_turn_redoes_it_after_rest() {
    let mut lab = Lab::new(7);
    let mut cap = TurnCapture::new(spec([0.0, 360.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    let seq = lab.stream.seq;
    lab.drop = alloc::vec![seq + 80, seq + 81];
    let ev = lab.run(&mut cap, t0 + DT_US, 30);
    let c = done(&ev);
    assert!(
        matches!(c.recaptures[..], [Recapture::Gap { .. }]),
        "{:?}",
        c.recaptures
    );
    assert_eq!(lab.instructions, 2);
    // The re-instruction came only once the first turn had ended: the second turn's
    // integration starts after the first turn.
    let first_turn_end = lab.turns[0].start + lab.turns[0].dur_us;
    assert!(lab.turns[1].start > first_turn_end);
    assert!(normalized_misfit(c.turn.as_ref().unwrap(), lab.stream.gyro, 0.02) < 4.0);
}

#[test]
fn motion_before_the_instruction_and_non_finite_samples_are_refused() {
    // Shaking gyro before the instruction: the pre-turn window is not still.
    let mut lab = Lab::new(8);
    let mut cap = TurnCapture::new(spec([360.0, 0.0, 0.0], 180.0)).unwrap();
    lab.stream.gyro_noise = 1.0;
    let t0 = seed(&mut lab, &mut cap, 1);
    lab.stream.gyro_noise = 0.02;
    let ev = lab.run(&mut cap, t0 + DT_US, 30);
    let c = done(&ev);
    assert!(
        matches!(
            c.recaptures[..],
            [Recapture::NotStillBeforeTurn {
                exceedance: Some(_),
                ..
            }]
        ),
        "{:?}",
        c.recaptures
    );
    // A NaN while turning.
    let mut lab = Lab::new(9);
    let mut cap = TurnCapture::new(spec([360.0, 0.0, 0.0], 180.0)).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    cap.instruct(Instant(t0));
    lab.instruct(&mut cap, t0);
    for _ in 0..50 {
        let s = lab.stream.next_sample();
        cap.handle_sample(s.measured_at, &s);
    }
    let mut bad = lab.stream.next_sample();
    bad.gyro[1] = f64::NAN;
    cap.handle_sample(bad.measured_at, &bad);
    assert_eq!(cap.phase(), Phase::WaitingForStillness);
    let ev = lab.run(&mut cap, 0, 30);
    assert!(matches!(
        done(&ev).recaptures[..],
        [Recapture::NonFinite { .. }]
    ));
}

#[test]
fn a_turn_that_never_ends_times_out_then_fails_when_never_still() {
    let mut lab = Lab::new(10);
    let mut s = spec([360.0, 0.0, 0.0], 180.0);
    s.timeout = Duration::from_secs(5);
    let mut cap = TurnCapture::new(s).unwrap();
    let t0 = seed(&mut lab, &mut cap, 1);
    // The rig turns on and on.
    lab.angle_factor = 100.0;
    let ev = lab.run(&mut cap, t0 + DT_US, 30);
    let Some(CaptureEvent::Failed(Failure::NotAtRest { off_deg_s, .. })) = ev.last() else {
        panic!("{ev:?}")
    };
    assert!(*off_deg_s > 100.0, "{off_deg_s}");
    assert_eq!(cap.recaptures().len(), 0);
    assert!(cap.poll_timeout().is_none());
}

#[test]
fn bad_turn_specs_are_refused() {
    let mut s = spec([360.0, 0.0, 0.0], 180.0);
    s.turn = Some(TurnSpec {
        angle_deg: [0.0; 3],
        rate_deg_s: 90.0,
    });
    assert!(TurnCapture::new(s).is_err());
    let mut s = spec([360.0, 0.0, 0.0], 1.0);
    s.timeout = Duration::from_secs(100);
    assert!(s.validate().is_err(), "a 360 s turn in a 100 s timeout");
    let mut s = spec([360.0, 0.0, 0.0], 180.0);
    s.turn = None;
    assert!(TurnCapture::new(s).is_err());
}
