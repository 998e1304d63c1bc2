//! Allan variance of a sensor rate series (IEEE Std 952 style), for characterising the
//! stochastic part of the model: white noise (angle/velocity random walk, slope −½ on a
//! log-log ADEV plot), bias instability (the flat bottom) and rate random walk / drift
//! (slope +½ / +1).
//!
//! Overlapping estimator: with `θ_k = τ0 · Σ_{i<k} y_i`,
//! `AVAR(m·τ0) = Σ_k (θ_{k+2m} − 2θ_{k+m} + θ_k)² / (2 (m τ0)² (N − 2m))`.

use alloc::vec::Vec;

/// One point of an Allan deviation curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AllanPoint {
    /// Averaging time τ = m·τ0, seconds.
    pub tau: f64,
    /// Allan deviation at τ, in the units of the samples.
    pub adev: f64,
    /// Number of overlapping differences behind the estimate (N + 1 − 2m).
    pub terms: usize,
}

/// Cluster sizes 1, 2, 4, … below `n/2` (octave spacing).
pub fn octave_clusters(n: usize) -> Vec<usize> {
    let mut out = Vec::new();
    let mut m = 1usize;
    while n > 2 * m {
        out.push(m);
        m = match m.checked_mul(2) {
            Some(v) => v,
            None => break,
        };
    }
    out
}

/// Overlapping Allan deviation of `samples` (sample period `tau0` seconds) at each cluster
/// size in `clusters`. Cluster sizes that do not fit (`2m > N`) or are zero are skipped;
/// non-finite samples or a non-positive `tau0` give an empty curve.
pub fn overlapping_adev(samples: &[f64], tau0: f64, clusters: &[usize]) -> Vec<AllanPoint> {
    let n = samples.len();
    if !(tau0.is_finite() && tau0 > 0.0) || samples.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    // Integrated signal θ (length N + 1).
    let mut theta = Vec::with_capacity(n + 1);
    let mut acc = 0.0;
    theta.push(0.0);
    for y in samples {
        acc += y * tau0;
        theta.push(acc);
    }
    let mut out = Vec::new();
    for &m in clusters {
        if m == 0 || 2 * m > n {
            continue;
        }
        let terms = n + 1 - 2 * m;
        let mut sum = 0.0;
        for k in 0..terms {
            let d = theta[k + 2 * m] - 2.0 * theta[k + m] + theta[k];
            sum += d * d;
        }
        let tau = m as f64 * tau0;
        let avar = sum / (2.0 * tau * tau * terms as f64);
        out.push(AllanPoint {
            tau,
            adev: libm::sqrt(avar),
            terms,
        });
    }
    out
}

/// Bias-instability estimate from a curve: the minimum ADEV divided by 0.664 (the flicker
/// floor factor √(2 ln 2 / π)); `None` for an empty curve.
pub fn bias_instability(curve: &[AllanPoint]) -> Option<(f64, f64)> {
    curve
        .iter()
        .min_by(|a, b| {
            a.adev
                .partial_cmp(&b.adev)
                .unwrap_or(core::cmp::Ordering::Equal)
        })
        .map(|p| (p.tau, p.adev / 0.664))
}

/// White-noise coefficient (angle or velocity random walk): `ADEV(τ)·√τ` read at the
/// shortest τ, where white noise dominates; units of the samples × √s.
pub fn random_walk_coefficient(curve: &[AllanPoint]) -> Option<f64> {
    curve.first().map(|p| p.adev * libm::sqrt(p.tau))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.gen();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)
    }

    #[test]
    fn white_noise_has_slope_minus_half() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let sigma = 0.05;
        let tau0 = 0.01;
        let y: Vec<f64> = (0..100_000)
            .map(|_| 0.3 + sigma * gauss(&mut rng))
            .collect();
        let curve = overlapping_adev(&y, tau0, &octave_clusters(y.len()));
        // ADEV(τ) = σ √(τ0/τ) for white rate noise.
        // Only where ≥ 100 independent clusters keep the estimator's scatter below ~7 %.
        for p in curve.iter().filter(|p| p.tau / tau0 <= 1000.0) {
            let expect = sigma * libm::sqrt(tau0 / p.tau);
            assert!((p.adev / expect - 1.0).abs() < 0.15, "{p:?} vs {expect}");
        }
        let n = random_walk_coefficient(&curve).unwrap();
        assert!((n / (sigma * libm::sqrt(tau0)) - 1.0).abs() < 0.02);
    }

    #[test]
    fn a_rate_ramp_has_slope_plus_one() {
        // y = R t gives ADEV(τ) = R τ / √2.
        let r = 0.002;
        let tau0 = 0.1;
        let y: Vec<f64> = (0..4000).map(|k| r * k as f64 * tau0).collect();
        let curve = overlapping_adev(&y, tau0, &[1, 10, 100, 1000]);
        for p in &curve {
            let expect = r * p.tau / libm::sqrt(2.0);
            assert!((p.adev / expect - 1.0).abs() < 1e-6, "{p:?}");
        }
        let (tau, _) = bias_instability(&curve).unwrap();
        assert_eq!(tau, 0.1);
    }

    #[test]
    fn degenerate_inputs_give_empty_curves() {
        assert!(overlapping_adev(&[], 1.0, &[1]).is_empty());
        assert!(overlapping_adev(&[1.0], 1.0, &[1]).is_empty());
        assert_eq!(overlapping_adev(&[1.0, 2.0], 1.0, &[1]).len(), 1);
        assert!(overlapping_adev(&[1.0, 2.0, 3.0], 0.0, &[1]).is_empty());
        assert!(overlapping_adev(&[1.0, f64::NAN, 3.0], 1.0, &[1]).is_empty());
        assert_eq!(overlapping_adev(&[1.0, 2.0, 3.0], 1.0, &[0, 1, 5]).len(), 1);
        assert_eq!(octave_clusters(9), vec![1, 2, 4]);
        assert!(octave_clusters(2).is_empty());
        assert!(bias_instability(&[]).is_none());
    }
}
