//! A whole calibration session, sans-IO, against a simulated lab: a sensor with known `M` and
//! `b` on a rig that moves between twelve tilt stations when instructed, sampled at 100 Hz
//! with seeded Gaussian noise. The captured stations must give the solver back the
//! configured `M` and `b` within its reported standard errors, a session resumed at a
//! station index must give the same stations, and lost samples must be re-captured.

// Index loops mirror the per-axis formulas.
#![allow(clippy::needless_range_loop)]

use borelink_calib::linalg::mat_vec3;
use borelink_calib::{gravity_truth, solve, Mat3, SolveOptions, Triad, Vec3, STANDARD_GRAVITY};
use borelink_capture::{
    CaptureSample, CapturedStation, Duration, Instant, PlannedStation, Recapture, SessionCapture,
    SessionEvent, SessionPhase, StationSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SEED: u64 = 0x0b0e_11e5;
const DT: Duration = Duration::from_millis(10);
const ACCEL_NOISE: f64 = 2e-3;
/// How long the rig takes to move to a station before it reports ready.
const MOVE: Duration = Duration::from_millis(800);

/// The configured sensor: a few percent of scale, cross-axis and misalignment, and a bias.
const M: Mat3 = [
    [1.021, 0.012, -0.034],
    [-0.008, 0.987, 0.019],
    [0.027, -0.015, 1.004],
];
const B: Vec3 = [0.052, -0.031, 0.084];

/// The rig instruction the session hands back: pitch and roll, degrees.
type Pose = (f64, f64);

const POSES: [Pose; 12] = [
    (0.0, 0.0),
    (0.0, 180.0),
    (90.0, 0.0),
    (-90.0, 0.0),
    (0.0, 90.0),
    (0.0, -90.0),
    (45.0, 45.0),
    (-45.0, 135.0),
    (45.0, -135.0),
    (-45.0, -45.0),
    (30.0, 60.0),
    (-30.0, -120.0),
];

fn plan() -> Vec<PlannedStation<Pose>> {
    POSES
        .iter()
        .enumerate()
        .map(|(i, &(p, r))| {
            let mut spec = StationSpec::new(
                format!("pitch {p} roll {r}"),
                Triad::Accel,
                gravity_truth(p, r, STANDARD_GRAVITY),
            );
            spec.settle = Duration::from_millis(500);
            spec.window = 50;
            spec.accel_std_max = Some(4.0 * ACCEL_NOISE);
            spec.gyro_std_max = Some(0.05);
            spec.timeout = Duration::from_secs(60);
            spec.silence_timeout = Duration::from_millis(500);
            assert_eq!(spec.samples, 1000, "station {i}: the default N");
            PlannedStation {
                spec,
                instruction: (p, r),
            }
        })
        .collect()
}

/// The lab: the rig, the sensor on it and the node's stream. Everything a sample depends on
/// is in here, so a clone taken when a station is instructed replays the rest exactly.
#[derive(Clone)]
struct Lab {
    t: Instant,
    seq: u32,
    /// Where the rig is (a gravity vector), or moving from it.
    pose: Vec3,
    /// Moving: (towards, started, ready at).
    moving: Option<(Vec3, Instant, Instant)>,
    /// Samples the link loses.
    lost: Vec<u32>,
}

impl Lab {
    fn new() -> Self {
        Lab {
            t: Instant::ZERO,
            seq: 0,
            pose: gravity_truth(0.0, 0.0, STANDARD_GRAVITY),
            moving: None,
            lost: Vec::new(),
        }
    }

    /// The sample with this lab's `seq`: `M · truth + b + noise`, the noise a function of
    /// the seq alone.
    fn sample(&self) -> CaptureSample {
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        rng.set_stream(u64::from(self.seq));
        let mut gauss = || {
            let u: f64 = 1.0 - rng.gen::<f64>();
            let v: f64 = rng.gen::<f64>();
            (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        };
        let truth = match self.moving {
            None => self.pose,
            Some((to, from_t, until)) => {
                let f = (self.t - from_t).as_secs_f64() / (until - from_t).as_secs_f64();
                let mut v = [0.0; 3];
                for k in 0..3 {
                    v[k] =
                        self.pose[k] + f * (to[k] - self.pose[k]) + 0.3 * (self.seq as f64).sin();
                }
                v
            }
        };
        let mut accel = mat_vec3(&M, &truth);
        let mut gyro = [0.0; 3];
        for k in 0..3 {
            accel[k] += B[k] + ACCEL_NOISE * gauss();
            gyro[k] = 0.01 * gauss();
        }
        CaptureSample {
            measured_at: self.t,
            boot_epoch: 7,
            seq: self.seq,
            accel,
            gyro,
            temp_c: 24.0 + 0.05 * gauss(),
        }
    }
}

struct Run {
    events: Vec<SessionEvent<Pose>>,
    /// The lab as it was when each station was instructed.
    at_instruct: Vec<(usize, Lab)>,
    /// When the session ended.
    end: Instant,
}

/// Drive `session` until it ends: move the rig on `Instruct`, report ready when it is in
/// place, feed a sample every 10 ms, fire timers when due.
fn run(session: &mut SessionCapture<Pose>, mut lab: Lab) -> Run {
    let mut out = Run {
        events: Vec::new(),
        at_instruct: Vec::new(),
        end: Instant::ZERO,
    };
    for _ in 0..1_000_000 {
        while let Some(e) = session.poll_event() {
            if let SessionEvent::Instruct { index, instruction } = &e {
                out.at_instruct.push((*index, lab.clone()));
                let to = gravity_truth(instruction.0, instruction.1, STANDARD_GRAVITY);
                lab.moving = Some((to, lab.t, lab.t + MOVE));
            }
            out.events.push(e);
        }
        if !matches!(
            session.phase(),
            SessionPhase::AwaitingRig { .. } | SessionPhase::Capturing { .. }
        ) {
            out.end = lab.t;
            return out;
        }
        lab.t = lab.t + DT;
        lab.seq += 1;
        if let Some((to, _, until)) = lab.moving {
            if lab.t >= until {
                lab.pose = to;
                lab.moving = None;
                assert!(session.rig_ready(lab.t));
            }
        }
        if session.poll_timeout().is_some_and(|t| t <= lab.t) {
            session.handle_timeout(lab.t);
        }
        if !lab.lost.contains(&lab.seq) {
            session.handle_sample(lab.t, &lab.sample());
        }
    }
    panic!("the session did not end");
}

fn done(events: &[SessionEvent<Pose>]) -> Vec<CapturedStation> {
    match events.last() {
        Some(SessionEvent::Done { stations }) => stations.clone(),
        other => panic!("session did not complete: {other:?}"),
    }
}

/// The solve of the captured stations recovers the configured `M` and `b`: every parameter
/// within 4 of its reported standard errors.
fn assert_recovers_truth(stations: &[CapturedStation]) {
    let st: Vec<_> = stations.iter().map(|c| c.station.clone()).collect();
    let sol = solve(&st, &SolveOptions::default()).expect("solve");
    assert!(sol.weighted, "every station has a covariance");
    assert!(!sol.temperature_fitted);
    for i in 0..3 {
        let e = (sol.params.b[i] - B[i]).abs();
        let s = sol.std.b[i];
        assert!(s > 0.0 && s < 1e-3, "b[{i}] std {s}");
        assert!(e < 4.0 * s, "b[{i}]: error {e:e} > 4 x std {s:e}");
        for j in 0..3 {
            let e = (sol.params.m[i][j] - M[i][j]).abs();
            let s = sol.std.m[i][j];
            assert!(s > 0.0 && s < 1e-3, "M[{i}][{j}] std {s}");
            assert!(e < 4.0 * s, "M[{i}][{j}]: error {e:e} > 4 x std {s:e}");
        }
    }
    // The noise model behind the weights is right: chi²/dof near 1 (24 dof).
    let r = sol.reduced_chi2();
    assert!(r > 0.2 && r < 3.0, "reduced chi2 {r}");
}

#[test]
fn twelve_stations_at_100_hz_recover_m_and_b() {
    let mut session = SessionCapture::new(plan()).unwrap();
    let r = run(&mut session, Lab::new());
    let stations = done(&r.events);
    assert_eq!(stations.len(), 12);
    let mut last_seq = 0;
    for (i, c) in stations.iter().enumerate() {
        assert_eq!(c.station.label, plan()[i].spec.label);
        assert_eq!(c.station.n, 1000);
        assert_eq!(c.range.last_seq - c.range.first_seq + 1, 1000);
        assert!(
            c.range.first_seq > last_seq,
            "stations come from disjoint samples"
        );
        last_seq = c.range.last_seq;
        assert!(c.recaptures.is_empty(), "station {i}: {:?}", c.recaptures);
        let t = c.station.temp_c.unwrap();
        assert!((t - 24.0).abs() < 0.01, "station {i} temperature {t}");
    }
    // Move 0.8 s, settle 0.5 s, a 0.5 s window, 10 s of samples: under 12 s a station.
    assert!(r.end < Instant::from_millis(12 * 12_000), "{:?}", r.end);
    assert!(r.end > Instant::from_millis(12 * 10_000), "{:?}", r.end);
    assert_recovers_truth(&stations);
}

#[test]
fn resuming_at_any_station_gives_the_same_result() {
    let mut full = SessionCapture::new(plan()).unwrap();
    let r = run(&mut full, Lab::new());
    let all = done(&r.events);
    for k in [1, 5, 11] {
        let (index, lab) = r.at_instruct[k].clone();
        assert_eq!(index, k);
        let mut resumed = SessionCapture::resume(plan(), all[..k].to_vec()).unwrap();
        assert_eq!(resumed.phase(), SessionPhase::AwaitingRig { index: k });
        let rr = run(&mut resumed, lab);
        assert_eq!(done(&rr.events), all, "resumed at {k}");
        let instructed: Vec<usize> = rr.at_instruct.iter().map(|(i, _)| *i).collect();
        assert_eq!(instructed, (k..12).collect::<Vec<_>>());
    }
}

#[test]
fn lost_samples_are_recaptured_and_the_fit_still_holds() {
    let mut full = SessionCapture::new(plan()).unwrap();
    let clean = done(&run(&mut full, Lab::new()).events);
    // Lose one sample in the middle of station 3's collection.
    let c3 = &clean[3].range;
    let lost = c3.first_seq + 400;
    let mut lab = Lab::new();
    lab.lost.push(lost);
    let mut session = SessionCapture::new(plan()).unwrap();
    let r = run(&mut session, lab);
    let stations = done(&r.events);
    let rejected: Vec<_> = r
        .events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::StationRejected { index, reason, .. } => Some((*index, reason.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(
        rejected,
        [(
            3,
            Recapture::Gap {
                boot_epoch: 7,
                expected: lost,
                got: lost + 1
            }
        )]
    );
    assert_eq!(stations[3].recaptures.len(), 1);
    assert!(stations[3].range.first_seq > lost);
    assert_eq!(&stations[..3], &clean[..3]);
    assert_recovers_truth(&stations);
}
