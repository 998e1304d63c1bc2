//! Sans-IO sessions of a fixture-free plan (`kind = "unknown"` stations, issue 12 item 4)
//! in the simulated lab of the parent module: a sensor with a random lower-triangular `M`
//! and a random `b`, stood at random still poses (the poses the lab takes are not the
//! plan's hints: the solve never sees a truth), solved by the gravity magnitude, pushed,
//! and verified by the gravity magnitude at fresh random poses. Seeds are printed on
//! failure.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const G: f64 = borelink_calib::STANDARD_GRAVITY;

/// A random unit vector (uniform on the sphere).
fn unit(rng: &mut ChaCha8Rng) -> Vec3 {
    loop {
        let v: Vec3 = core::array::from_fn(|_| rng.gen_range(-1.0..1.0));
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 0.1 && n <= 1.0 {
            return v.map(|x| x / n);
        }
    }
}

/// A MEMS-like sensor: lower-triangular `M` (2 % scale, 1 % cross-axis), 0.2 m/s² biases.
fn random_sensor(rng: &mut ChaCha8Rng) -> TriadParams {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = match i.cmp(&j) {
                core::cmp::Ordering::Equal => 1.0 + rng.gen_range(-0.02..0.02),
                core::cmp::Ordering::Greater => rng.gen_range(-0.01..0.01),
                core::cmp::Ordering::Less => 0.0,
            };
        }
    }
    let b = core::array::from_fn(|_| rng.gen_range(-0.2..0.2));
    TriadParams::constant(m, b)
}

/// The lab of `spec` with a random sensor, random calibration poses and random
/// verification poses (the same poses for the raw and the corrected stage).
fn lab(spec: &CalibrationSpec, seed: u64) -> (Lab, TriadParams) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_f1f0);
    let mut lab = Lab::new(spec, seed);
    let sensor = random_sensor(&mut rng);
    lab.sensor = sensor;
    let n = spec.plan.expanded().len();
    lab.stations[0] = (0..n)
        .map(|_| (unit(&mut rng).map(|u| G * u), None))
        .collect();
    let v: Vec<(Vec3, Option<f64>)> = (0..spec.plan.verify_stations().len())
        .map(|_| (unit(&mut rng).map(|u| G * u), None))
        .collect();
    lab.stations[1] = v.clone();
    lab.stations[2] = v;
    (lab, sensor)
}

fn ff_spec() -> CalibrationSpec {
    spec("accel-fixture-free.toml", true, true)
}

/// One whole session; the solve must recover the sensor within 4 reported σ.
fn session(seed: u64) -> (Calibration, Host, TriadParams) {
    let s = ff_spec();
    let (mut lab, sensor) = lab(&s, seed);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    assert_eq!(
        c.state(),
        State::Done,
        "seed {seed}: {:?}",
        host.events.last()
    );
    assert_eq!(lab.output, SampleKind::Raw);
    (c, host, sensor)
}

/// Normalized errors `(θ̂ − θ)/σ̂` of the nine fitted parameters.
fn normalized(s: &Solved, want: &TriadParams) -> Vec<f64> {
    let r = &s.report;
    let mut out: Vec<f64> = (0..3).map(|k| (r.b[k] - want.b[k]) / r.b_std[k]).collect();
    for i in 0..3 {
        for j in 0..=i {
            out.push((r.m[i][j] - want.m[i][j]) / r.m_std[i][j]);
        }
        for j in i + 1..3 {
            // Fixed by the convention: exactly zero, σ zero.
            assert_eq!((r.m[i][j], r.m_std[i][j]), (0.0, 0.0));
        }
    }
    out
}

#[test]
fn random_poses_recover_m_and_b_within_their_errors_and_verify_by_the_magnitude() {
    let mut all = Vec::new();
    for seed in 1..=6u64 {
        let (c, host, sensor) = session(seed);
        let s = solved(&host.events);
        assert_eq!(s.report.n_params, 9, "seed {seed}");
        assert!(s.report.weighted);
        assert_eq!(s.report.stations.len(), 14);
        assert_eq!(s.params.m, s.report.m);
        let z = normalized(&s, &sensor);
        for v in &z {
            assert!(v.abs() < 4.0, "seed {seed}: normalized errors {z:?}");
        }
        all.extend(z);
        let r = verified(&host.events);
        let m = r.gravity_magnitude.as_ref().expect("magnitude check");
        assert_eq!(m.stations.len(), 8);
        assert_eq!(m.gravity, G);
        assert_eq!(
            (r.error_before, r.error_after, r.noise_floor),
            (m.error_before, m.error_after, m.noise_floor)
        );
        assert!(r.stations.is_empty() && r.per_axis.is_empty());
        // Raw: the sensor's scale and bias show in the magnitude; corrected: near the
        // noise floor (the parameters' own error is of its order).
        assert!(m.error_before > 0.01, "seed {seed}: {m:?}");
        assert!(
            m.noise_floor > 2e-5 && m.noise_floor < 3e-4,
            "seed {seed}: {m:?}"
        );
        assert!(
            m.error_after < 4.0 * m.noise_floor,
            "seed {seed}: after {} floor {}",
            m.error_after,
            m.noise_floor
        );
        assert!(m.error_after < m.error_before);
        assert_eq!(c.stage_totals(), (14 + 2 * 8, 30));
    }
    let rms = (all.iter().map(|v| v * v).sum::<f64>() / all.len() as f64).sqrt();
    println!(
        "fixture-free sessions: normalized error RMS {rms:.2} over {}",
        all.len()
    );
    assert!(rms > 0.5 && rms < 1.6, "normalized error RMS {rms}");
}

#[test]
fn the_rig_is_told_the_hint_and_the_operator_to_stand_the_string() {
    let s = ff_spec();
    let c = Calibration::new(s, Instant::ZERO).unwrap();
    let cur = c.current().unwrap();
    assert_eq!(cur.lines, ["still 1", "pose 1 0 0 0"]);
    assert!(
        cur.sentence
            .starts_with("stand the string at about pitch 0°, roll 0°"),
        "{}",
        cur.sentence
    );
}

#[test]
fn too_few_distinct_poses_fail_the_solve_with_its_reason() {
    // Every pose the same: the magnitude cannot determine anything.
    let s = ff_spec();
    let (mut lab, _) = lab(&s, 3);
    let same = lab.stations[0][0];
    for st in lab.stations[0].iter_mut() {
        *st = same;
    }
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s, lab.stream.t).unwrap();
    run(&mut c, &mut lab, &mut host);
    let (kind, msg) = failure(&host.events);
    assert_eq!(kind, FailureKind::SolveRefused, "{msg}");
    assert!(msg.starts_with("solve refused:"), "{msg}");
}

/// Interrupt at the first event `at` matches, resume from what the host persisted: the
/// same solve and verification as the uninterrupted run, nothing captured twice.
fn resume_same(seed: u64, at: &dyn Fn(&Event) -> bool) {
    let s = ff_spec();
    let (mut lab, _) = lab(&s, seed);
    let mut host = Host::new(Policy::Apply);
    let mut c = Calibration::new(s.clone(), lab.stream.t).unwrap();
    assert!(run_until(
        &mut c,
        &mut lab,
        &mut host,
        400_000,
        &mut |e, _| at(e)
    ));
    assert!(!c.state().is_finished(), "seed {seed}");
    let (mut lab2, mut host2) = (lab.clone(), host.clone());
    run(&mut c, &mut lab, &mut host);
    assert_eq!(c.state(), State::Done, "seed {seed}");
    let mut r = Calibration::resume(s, host2.resume(), lab2.stream.t).unwrap();
    run(&mut r, &mut lab2, &mut host2);
    assert_eq!(
        r.state(),
        State::Done,
        "seed {seed}: {:?}",
        host2.events.last()
    );
    assert_eq!(solved(&host2.events), solved(&host.events), "seed {seed}");
    assert_eq!(
        verified(&host2.events),
        verified(&host.events),
        "seed {seed}"
    );
    let done = |h: &Host| {
        h.events
            .iter()
            .filter(|e| matches!(e, Event::StationDone { .. }))
            .count()
    };
    assert_eq!(done(&host2), done(&host));
    assert_eq!(done(&host), 30);
}

#[test]
fn resume_mid_calibration_and_mid_verification() {
    resume_same(11, &|e| {
        matches!(
            e,
            Event::StationDone {
                stage: Stage::Calibrate,
                index: 6,
                ..
            }
        )
    });
    resume_same(12, &|e| matches!(e, Event::Solved(_)));
    resume_same(13, &|e| {
        matches!(
            e,
            Event::StationDone {
                stage: Stage::VerifyCorrected,
                index: 3,
                ..
            }
        )
    });
}
