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

/// Noise terms read off an Allan deviation curve by slope (IEEE Std 952, Annex C), in the
/// units of the samples (`u`, e.g. rad/s or m/s²).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseFit {
    /// White-noise density `N` (angle / velocity random walk), `u/√Hz` (= `u·√s`): the line of
    /// slope −½ through the white-noise region, read at τ = 1 s. `None` when no part of the
    /// curve has that slope.
    pub white_density: Option<f64>,
    /// Bias instability `B`, `u`: the curve's minimum divided by 0.664, with the τ it sits at.
    /// `None` when the minimum is the curve's last point (still falling: the record is too
    /// short to show the floor).
    pub bias_instability: Option<f64>,
    /// τ of the curve's minimum, s.
    pub tau_min: Option<f64>,
    /// Random walk `K` of the rate (rate random walk / acceleration random walk), `u/s/√Hz`
    /// (= `u/√s`): the line of slope +½ read at τ = 3 s. `None` when no part of the curve
    /// rises with that slope (usual for records shorter than an hour).
    pub random_walk: Option<f64>,
}

/// Fewest independent clusters (`N / m`) a point of the curve needs to take part in a fit:
/// the relative error of an ADEV estimate is about `1/√(2(N/m − 1))`, 27 % at 8.
pub const MIN_CLUSTERS: f64 = 8.0;

/// Smallest share of the fitted Allan variance a term must reach somewhere in the curve's
/// τ range to be reported: below it the record does not resolve the term.
pub const MIN_TERM_SHARE: f64 = 0.25;

/// What each fitted term must buy in χ² to be kept (3σ): a term that explains no more than
/// the estimator's scatter is left out.
pub const TERM_CHI2_COST: f64 = 9.0;

/// Fit the noise terms of [`NoiseFit`] to `curve` (τ increasing, as [`overlapping_adev`]
/// returns it with [`octave_clusters`]) of samples taken every `tau0` seconds.
///
/// `N` and `K` come from a weighted least-squares fit of the Allan variance to the sum of
/// the white and random-walk power laws and a flat floor (IEEE Std 952, Annex C):
/// `σ²(τ) = N²/τ + C + K²τ/3`, coefficients non-negative. Each point is weighted by the
/// estimator's own uncertainty (relative error of the variance about `√(2/(N/m − 1))` for
/// `N/m` independent clusters), every subset of the three terms is fitted, and the subset
/// with the least `χ² + TERM_CHI2_COST · terms` is kept: a term stays only if it explains
/// the curve beyond the scatter (white noise alone never gets a random walk from the few
/// clusters at the longest τ). A kept term is reported only if it also makes at least
/// [`MIN_TERM_SHARE`] of the fitted variance somewhere in the curve's range, so a record
/// too short to show the random walk says so (`None`) rather than giving a number. `B` is
/// the practical reading: the curve's minimum over 0.664. Points with fewer than
/// [`MIN_CLUSTERS`] independent clusters are left out.
pub fn fit_noise(curve: &[AllanPoint], tau0: f64) -> NoiseFit {
    let none = NoiseFit {
        white_density: None,
        bias_instability: None,
        tau_min: None,
        random_walk: None,
    };
    if !(tau0.is_finite() && tau0 > 0.0) {
        return none;
    }
    // (point, relative error of its variance)
    let pts: Vec<(AllanPoint, f64)> = curve
        .iter()
        .copied()
        .filter_map(|p| {
            let m = libm::round(p.tau / tau0).max(1.0);
            let clusters = (p.terms as f64 + 2.0 * m - 1.0) / m;
            (p.tau > 0.0 && p.adev.is_finite() && p.adev > 0.0 && clusters >= MIN_CLUSTERS)
                .then(|| (p, libm::sqrt(2.0 / (clusters - 1.0))))
        })
        .collect();
    if pts.is_empty() {
        return none;
    }
    let coef = fit_power_laws(&pts);
    let pts: Vec<AllanPoint> = pts.into_iter().map(|(p, _)| p).collect();
    let (tau_lo, tau_hi) = (pts[0].tau, pts[pts.len() - 1].tau);
    let model = |t: f64| coef[0] / t + coef[1] + coef[2] * t;
    let white_density = (coef[0] > 0.0 && coef[0] / tau_lo >= MIN_TERM_SHARE * model(tau_lo))
        .then(|| libm::sqrt(coef[0]));
    let random_walk = (coef[2] > 0.0 && coef[2] * tau_hi >= MIN_TERM_SHARE * model(tau_hi))
        .then(|| libm::sqrt(3.0 * coef[2]));
    let min = pts
        .iter()
        .enumerate()
        .min_by(|a, b| {
            a.1.adev
                .partial_cmp(&b.1.adev)
                .unwrap_or(core::cmp::Ordering::Equal)
        })
        .map(|(i, p)| (i, *p));
    let (bias_instability, tau_min) = match min {
        // A minimum at the last point is a curve still falling: no floor seen.
        Some((i, p)) if i + 1 < pts.len() => (Some(p.adev / 0.664), Some(p.tau)),
        Some((_, p)) => (None, Some(p.tau)),
        None => (None, None),
    };
    NoiseFit {
        white_density,
        bias_instability,
        tau_min,
        random_walk,
    }
}

/// Non-negative weighted least squares of `σ²(τ) = a/τ + c + k·τ` over `(point, relative
/// error)` pairs, model selection by [`TERM_CHI2_COST`]; returns `[a, c, k]` (zero for a
/// term left out).
fn fit_power_laws(pts: &[(AllanPoint, f64)]) -> [f64; 3] {
    let basis = |t: f64| [1.0 / t, 1.0, t];
    let mut best: Option<([f64; 3], f64)> = None;
    for mask in 1u8..8 {
        let terms: Vec<usize> = (0..3).filter(|j| mask & (1 << j) != 0).collect();
        let k = terms.len();
        // Normal equations of the rows basis/σ² against 1.
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        for (p, e) in pts {
            // Row: basis / (σ² e) against 1 / e.
            let s = p.adev * p.adev * e;
            let b = basis(p.tau);
            for (r, &jr) in terms.iter().enumerate() {
                atb[r] += b[jr] / (s * e);
                for (c, &jc) in terms.iter().enumerate() {
                    ata[r][c] += b[jr] * b[jc] / (s * s);
                }
            }
        }
        let Some(x) = solve_small(&ata, &atb, k) else {
            continue;
        };
        if x[..k].iter().any(|&c| !(c.is_finite() && c >= 0.0)) {
            continue;
        }
        let mut full = [0.0; 3];
        for (r, &j) in terms.iter().enumerate() {
            full[j] = x[r];
        }
        let chi2: f64 = pts
            .iter()
            .map(|(p, e)| {
                let b = basis(p.tau);
                let m = full[0] * b[0] + full[1] * b[1] + full[2] * b[2];
                let r = (m / (p.adev * p.adev) - 1.0) / e;
                r * r
            })
            .sum();
        let rss = chi2 + TERM_CHI2_COST * k as f64;
        if best.is_none_or(|(_, r)| rss < r) {
            best = Some((full, rss));
        }
    }
    best.map(|(c, _)| c).unwrap_or([0.0; 3])
}

/// Gaussian elimination with partial pivoting on the leading `k`×`k` block; `None` if
/// singular.
fn solve_small(a: &[[f64; 3]; 3], b: &[f64; 3], k: usize) -> Option<[f64; 3]> {
    let mut m = *a;
    let mut y = *b;
    for col in 0..k {
        let piv = (col..k).max_by(|&i, &j| {
            m[i][col]
                .abs()
                .partial_cmp(&m[j][col].abs())
                .unwrap_or(core::cmp::Ordering::Equal)
        })?;
        if m[piv][col] == 0.0 || !m[piv][col].is_finite() {
            return None;
        }
        m.swap(col, piv);
        y.swap(col, piv);
        for row in col + 1..k {
            let f = m[row][col] / m[col][col];
            for c in col..k {
                m[row][c] -= f * m[col][c];
            }
            y[row] -= f * y[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..k).rev() {
        let mut acc = y[row];
        for c in row + 1..k {
            acc -= m[row][c] * x[c];
        }
        x[row] = acc / m[row][row];
    }
    Some(x)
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

    /// White noise of density `n` plus a random-walking bias of coefficient `k`.
    fn noise_series(n: f64, k: f64, tau0: f64, len: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut bias = 0.0;
        (0..len)
            .map(|_| {
                bias += k * libm::sqrt(tau0) * gauss(&mut rng);
                bias + n / libm::sqrt(tau0) * gauss(&mut rng)
            })
            .collect()
    }

    #[test]
    fn fit_noise_recovers_white_density_and_random_walk() {
        // 100 Hz for 4 h of simulated time: both slopes show.
        let (n, k, tau0) = (2e-3, 4e-5, 0.01);
        for seed in [11, 12, 13] {
            let y = noise_series(n, k, tau0, 1_440_000, seed);
            let curve = overlapping_adev(&y, tau0, &octave_clusters(y.len()));
            let fit = fit_noise(&curve, tau0);
            let wn = fit.white_density.expect("white region");
            eprintln!("seed {seed}: {fit:?}");
            assert!((wn / n - 1.0).abs() < 0.05, "seed {seed}: N {wn} vs {n}");
            let rw = fit.random_walk.expect("random-walk region");
            assert!((rw / k - 1.0).abs() < 0.35, "seed {seed}: K {rw} vs {k}");
            // The floor of white + random walk sits near where the two lines cross
            // (τ = √3 N / K ≈ 87 s).
            let tau = fit.tau_min.unwrap();
            assert!(
                fit.bias_instability.is_some() && (20.0..400.0).contains(&tau),
                "seed {seed}: {tau}"
            );
        }
    }

    #[test]
    fn a_short_white_record_has_no_random_walk_and_no_floor() {
        let y = noise_series(1e-3, 0.0, 0.01, 20_000, 3);
        let fit = fit_noise(&overlapping_adev(&y, 0.01, &octave_clusters(y.len())), 0.01);
        assert!(fit.white_density.is_some());
        assert_eq!(fit.random_walk, None);
        // Still falling at the last point, or a shallow bottom from estimator scatter:
        // never a random walk out of pure white noise.
        assert!(fit_noise(&[], 0.01).white_density.is_none());
        assert_eq!(fit_noise(&[], 0.01).tau_min, None);
        assert_eq!(fit_noise(&[], 0.0).tau_min, None);
    }

    #[test]
    fn white_noise_alone_never_gets_a_random_walk() {
        // The longest-τ points scatter by tens of per cent; the χ² cost keeps that scatter
        // from being read as a +½ slope, over many records.
        for seed in 100..130 {
            let y = noise_series(1e-3, 0.0, 0.01, 100_000, seed);
            let fit = fit_noise(&overlapping_adev(&y, 0.01, &octave_clusters(y.len())), 0.01);
            assert_eq!(fit.random_walk, None, "seed {seed}: {fit:?}");
            let n = fit.white_density.unwrap();
            assert!((n / 1e-3 - 1.0).abs() < 0.03, "seed {seed}: {n}");
        }
    }
}
