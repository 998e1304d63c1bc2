//! Unit tests of the correction stage (moved from the node's `correct.rs`).
#![allow(clippy::needless_range_loop)]

use super::*;

fn body(sensor: u8, triad: Triad, version: u64) -> ParamBody {
    crate::testutil::body(1, sensor, triad, version)
}

fn temp_body() -> ParamBody {
    let mut b = body(0, Triad::Accel, 3);
    b.m = [
        [1.02, 0.01, -0.005],
        [-0.01, 0.98, 0.012],
        [0.004, -0.008, 1.01],
    ];
    b.b = [0.4, -0.3, 0.5];
    b.m_per_c = [[2e-4, 0.0, 0.0], [0.0, -1e-4, 0.0], [0.0, 0.0, 3e-4]];
    b.b_per_c = [0.005, -0.004, 0.007];
    b.ref_temp_c = 25.0;
    b
}

/// measured = M(T)·truth + b(T), computed independently of calib.
#[allow(clippy::needless_range_loop)]
fn forward(b: &ParamBody, truth: [f64; 3], t: f64) -> [f64; 3] {
    let dt = t - f64::from(b.ref_temp_c);
    let mut out = [0.0; 3];
    for i in 0..3 {
        out[i] = f64::from(b.b[i]) + dt * f64::from(b.b_per_c[i]);
        for j in 0..3 {
            out[i] += (f64::from(b.m[i][j]) + dt * f64::from(b.m_per_c[i][j])) * truth[j];
        }
    }
    out
}

fn reading(accel: [f64; 3], gyro: [f64; 3], temp_c: f64) -> Reading {
    Reading {
        accel,
        gyro,
        temp_c,
    }
}

#[test]
fn corrects_with_temperature_terms() {
    let b = temp_body();
    let mut stage = CorrectionStage::new(1);
    stage.install(&b).unwrap();
    assert_eq!(stage.version(0, Triad::Accel), 3);
    assert_eq!(stage.version(0, Triad::Gyro), 0);
    assert_eq!(stage.versions(0), (3, 0));
    let truth = [0.5, -1.0, 9.7];
    for &t in &[-20.0, 25.0, 80.0, 150.0] {
        let raw = reading(forward(&b, truth, t), [1.0, 2.0, 3.0], t);
        let c = stage.correct(0, &raw);
        for k in 0..3 {
            assert!(
                (c.accel[k] - truth[k]).abs() < 1e-9,
                "T={t} k={k}: {:?}",
                c.accel
            );
        }
        // Gyro has no set: passes through.
        assert_eq!(c.gyro, [1.0, 2.0, 3.0]);
        assert_eq!(c.temp_c, t);
    }
    // Ignoring the temperature terms would be visibly wrong at 80 °C.
    let raw = forward(&b, truth, 80.0);
    let no_t = Corrector::from_params(&triad_params(&b))
        .unwrap()
        .apply(raw)
        .unwrap();
    assert!((no_t[0] - truth[0]).abs() > 0.1);
    assert_eq!(stage.fallbacks(), 0);
}

#[test]
fn temperature_is_taken_at_the_wire_quantum() {
    let b = temp_body();
    let params = triad_params(&b);
    let mut stage = CorrectionStage::new(1);
    stage.install(&b).unwrap();
    let raw = [0.7, -0.4, 9.9];
    for &t in &[30.004, 30.006, 29.996, 30.0149, -5.333] {
        let s = reading(raw, [0.0; 3], t);
        let got = stage.correct(0, &s).accel;
        let rounded = libm::round(t / TEMP_STEP_C) * TEMP_STEP_C;
        let want = params.correct(raw, rounded).unwrap();
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-12, "T={t}");
        }
        // The temperature reported is the measured one, not the rounded one.
        assert_eq!(stage.correct(0, &s).temp_c, t);
    }
    // Non-finite temperature: reference parameters, counted.
    let s = reading(raw, [0.0; 3], f64::NAN);
    let before = stage.fallbacks();
    let got = stage.correct(0, &s).accel;
    assert_eq!(stage.fallbacks(), before + 1);
    let want = params.correct(raw, params.ref_temp_c).unwrap();
    for k in 0..3 {
        assert!((got[k] - want[k]).abs() < 1e-12);
    }
}

#[test]
fn singular_at_temperature_falls_back_to_reference() {
    let mut b = body(0, Triad::Gyro, 1);
    b.m_per_c[2][2] = -0.0078125; // M(T)[2][2] = 0 exactly at 25 + 128 = 153 °C
    let mut stage = CorrectionStage::new(2);
    stage.install(&b).unwrap();
    let raw = reading([0.0; 3], [1.0, 2.0, 3.0], 153.0);
    let c = stage.correct(0, &raw);
    assert_eq!(stage.fallbacks(), 1);
    assert!(c.gyro.iter().all(|v| v.is_finite()));
    // Unknown sensor index passes through.
    assert_eq!(stage.correct(9, &raw).gyro, raw.gyro);
    assert_eq!(
        stage.install(&body(7, Triad::Accel, 1)),
        Err(StageError::UnknownSensor(7))
    );
}

#[test]
fn wire_reading_is_f32() {
    let r = reading([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], 25.5);
    let w = r.to_wire();
    assert_eq!(w.accel, [1.0f32, 2.0, 3.0]);
    assert_eq!(w.gyro, [4.0f32, 5.0, 6.0]);
    assert_eq!(w.temp_c, 25.5f32);
}
