//! Shared synthetic-data helpers for the calib integration tests.
#![allow(dead_code, clippy::needless_range_loop)]

use borelink_calib::{Mat3, TriadParams, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Standard normal draw (Box–Muller).
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Uniform random unit vector.
pub fn unit(rng: &mut ChaCha8Rng) -> Vec3 {
    loop {
        let v = [gauss(rng), gauss(rng), gauss(rng)];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 1e-6 {
            return [v[0] / n, v[1] / n, v[2] / n];
        }
    }
}

/// Random MEMS-like M: rotation about a random axis times (I + few-% errors), and bias.
pub fn random_params(rng: &mut ChaCha8Rng, bias_scale: f64) -> TriadParams {
    let axis = unit(rng);
    let ang: f64 = rng.gen_range(-3.0..3.0);
    let (s, c) = ang.sin_cos();
    let [x, y, z] = axis;
    let r = [
        [
            c + x * x * (1.0 - c),
            x * y * (1.0 - c) - z * s,
            x * z * (1.0 - c) + y * s,
        ],
        [
            y * x * (1.0 - c) + z * s,
            c + y * y * (1.0 - c),
            y * z * (1.0 - c) - x * s,
        ],
        [
            z * x * (1.0 - c) - y * s,
            z * y * (1.0 - c) + x * s,
            c + z * z * (1.0 - c),
        ],
    ];
    let mut e = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            e[i][j] = if i == j { 1.0 } else { 0.0 } + 0.03 * gauss(rng);
        }
    }
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                m[i][j] += r[i][k] * e[k][j];
            }
        }
    }
    let b = [
        bias_scale * gauss(rng),
        bias_scale * gauss(rng),
        bias_scale * gauss(rng),
    ];
    TriadParams::constant(m, b)
}

/// Random lower-triangular noise factor with per-axis sigma in [lo, hi] and correlation.
pub fn random_noise_factor(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> Mat3 {
    let mut l = [[0.0; 3]; 3];
    for i in 0..3 {
        l[i][i] = rng.gen_range(lo..hi);
        for j in 0..i {
            l[i][j] = 0.5 * rng.gen_range(-lo..lo);
        }
    }
    l
}

/// `mean + L·z`.
pub fn noisy(rng: &mut ChaCha8Rng, mean: Vec3, l: &Mat3) -> Vec3 {
    let z = [gauss(rng), gauss(rng), gauss(rng)];
    let mut out = mean;
    for i in 0..3 {
        for j in 0..3 {
            out[i] += l[i][j] * z[j];
        }
    }
    out
}
