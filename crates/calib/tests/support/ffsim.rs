//! A synthetic fixture-free record (included by `tests/fixture_free.rs`, the CLI's test and
//! the calib bench with `#[path]`): a
//! sensor with known accelerometer and gyroscope parameters stood still in random poses,
//! turned between them about a random body axis with a smooth (raised-cosine) angle
//! profile, sampled at `rate_hz`. The orientation is exact (one fixed axis per turn), so the
//! truth needs no integration.

#![allow(dead_code)]

use borelink_calib::{Mat3, Vec3};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Standard normal (Box–Muller).
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// The sensor and the scenario.
pub struct Scenario {
    /// Accelerometer `M`, `b` (m/s²) and per-sample noise σ.
    pub m_a: Mat3,
    pub b_a: Vec3,
    pub noise_a: f64,
    /// Gyroscope `M`, `b` (deg/s) and per-sample noise σ (deg/s).
    pub m_g: Mat3,
    pub b_g: Vec3,
    pub noise_g: f64,
    /// Static poses after the first (the first is still for `first_still_s`).
    pub poses: usize,
    pub first_still_s: f64,
    pub still_s: f64,
    pub turn_s: f64,
    /// Turn angles drawn from this range, degrees.
    pub angle_deg: (f64, f64),
    /// Turn axes: `None` random, else always this body axis (a degenerate set).
    pub axis: Option<Vec3>,
    pub rate_hz: f64,
    pub gravity: f64,
}

/// A record and the parameters in the calibrated frame (the accelerometer's lower-triangular
/// convention).
pub struct Simulated {
    pub t: Vec<f64>,
    pub accel: Vec<Vec3>,
    pub gyro: Vec<Vec3>,
    /// Accelerometer `L` (lower triangular) with `M_a = L·Q`.
    pub m_a_frame: Mat3,
    /// Gyroscope `M_g·Qᵀ`.
    pub m_g_frame: Mat3,
    /// Static stretches (start, end) in seconds, as generated.
    pub still: Vec<(f64, f64)>,
}

fn to_na(m: &Mat3) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

fn from_na(m: &Matrix3<f64>) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// A matrix near I: scale errors of σ `scale`, cross terms of σ `cross`.
pub fn near_identity(rng: &mut ChaCha8Rng, scale: f64, cross: f64) -> Mat3 {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            if i == j {
                1.0 + scale * gauss(rng)
            } else {
                cross * gauss(rng)
            }
        })
    })
}

/// `M = L·Q`, `L` lower triangular with a positive diagonal, `Q` orthogonal.
pub fn lq(m: &Mat3) -> (Mat3, Matrix3<f64>) {
    let qr = to_na(m).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut l = r.transpose();
    let mut qt = q.transpose();
    for k in 0..3 {
        if l[(k, k)] < 0.0 {
            l.column_mut(k).neg_mut();
            qt.row_mut(k).neg_mut();
        }
    }
    (from_na(&l), qt)
}

/// A realistic MEMS sensor: scale errors 2 %, cross-axis 1 %, accelerometer bias 0.2 m/s²,
/// gyroscope bias 0.5 deg/s; noise 0.01 m/s² and 0.05 deg/s per sample at 100 Hz.
pub fn mems(rng: &mut ChaCha8Rng, poses: usize) -> Scenario {
    Scenario {
        m_a: near_identity(rng, 0.02, 0.01),
        b_a: [0.2 * gauss(rng), 0.2 * gauss(rng), 0.2 * gauss(rng)],
        noise_a: 0.01,
        m_g: near_identity(rng, 0.02, 0.01),
        b_g: [0.5 * gauss(rng), 0.5 * gauss(rng), 0.5 * gauss(rng)],
        noise_g: 0.05,
        poses,
        first_still_s: 12.0,
        still_s: 4.0,
        turn_s: 2.5,
        angle_deg: (50.0, 130.0),
        axis: None,
        rate_hz: 100.0,
        gravity: 9.80665,
    }
}

fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gauss(rng), gauss(rng), gauss(rng));
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

/// Generate the record.
pub fn simulate(rng: &mut ChaCha8Rng, sc: &Scenario) -> Simulated {
    let dt = 1.0 / sc.rate_hz;
    let g_world = Vector3::new(0.0, 0.0, sc.gravity);
    // Body → world; the first pose random.
    let mut c =
        Rotation3::from_scaled_axis(random_unit(rng) * rng.gen_range(0.0..std::f64::consts::PI));
    let (m_a, m_g) = (to_na(&sc.m_a), to_na(&sc.m_g));
    let ba = Vector3::new(sc.b_a[0], sc.b_a[1], sc.b_a[2]);
    let bg = Vector3::new(sc.b_g[0], sc.b_g[1], sc.b_g[2]);
    let mut out = Simulated {
        t: Vec::new(),
        accel: Vec::new(),
        gyro: Vec::new(),
        m_a_frame: [[0.0; 3]; 3],
        m_g_frame: [[0.0; 3]; 3],
        still: Vec::new(),
    };
    let mut k: u64 = 0;
    let mut sample =
        |out: &mut Simulated, rng: &mut ChaCha8Rng, c: &Rotation3<f64>, w_deg: Vector3<f64>| {
            let f = c.inverse() * g_world;
            let a = m_a * f + ba;
            let g = m_g * w_deg + bg;
            out.t.push(k as f64 * dt);
            out.accel.push([
                a[0] + sc.noise_a * gauss(rng),
                a[1] + sc.noise_a * gauss(rng),
                a[2] + sc.noise_a * gauss(rng),
            ]);
            out.gyro.push([
                g[0] + sc.noise_g * gauss(rng),
                g[1] + sc.noise_g * gauss(rng),
                g[2] + sc.noise_g * gauss(rng),
            ]);
            k += 1;
        };
    let still_n = |s: f64| (s * sc.rate_hz).round() as usize;
    let t0 = 0.0;
    for _ in 0..still_n(sc.first_still_s) {
        sample(&mut out, rng, &c, Vector3::zeros());
    }
    out.still.push((t0, *out.t.last().unwrap()));
    for _ in 0..sc.poses {
        // A random axis at least 30° from the vertical: a turn about gravity leaves the
        // accelerometer unchanged, so no detection by its variance can see it.
        let up = c.inverse() * Vector3::z();
        let axis = match sc.axis {
            Some(a) => Vector3::new(a[0], a[1], a[2]).normalize(),
            None => loop {
                let a = random_unit(rng);
                if a.dot(&up).abs() < 30f64.to_radians().cos() {
                    break a;
                }
            },
        };
        let total = rng.gen_range(sc.angle_deg.0..sc.angle_deg.1).to_radians();
        let n = still_n(sc.turn_s);
        let start = c;
        let unit = Unit::new_normalize(axis);
        for i in 0..n {
            let tau = i as f64 * dt;
            let theta = total * 0.5 * (1.0 - (std::f64::consts::PI * tau / sc.turn_s).cos());
            let rate = total * 0.5 * std::f64::consts::PI / sc.turn_s
                * (std::f64::consts::PI * tau / sc.turn_s).sin();
            c = start * Rotation3::from_axis_angle(&unit, theta);
            sample(&mut out, rng, &c, axis * rate.to_degrees());
        }
        c = start * Rotation3::from_axis_angle(&unit, total);
        let s = out.t.len() as f64 * dt;
        for _ in 0..still_n(sc.still_s) {
            sample(&mut out, rng, &c, Vector3::zeros());
        }
        out.still.push((s, *out.t.last().unwrap()));
    }
    let (l, q) = lq(&sc.m_a);
    out.m_a_frame = l;
    out.m_g_frame = from_na(&(m_g * q.transpose()));
    out
}
