//! Known-angle gyroscope calibration (issue 12 item 3): the sensor is turned through a
//! known angle about a fixed axis (both ways about each axis) and held still at static
//! stations; the measured rate is integrated over each turn.
//!
//! The model is the one of the whole crate, `measured = M·true + b`. Integrated over a
//! turn of duration `T` (the span of the station's sample times, still parts before and
//! after the rotation included) through the rotation vector `θ` (degrees, `axis·angle`):
//! `∫meas dt = M·θ + b·T`. Divided by `T` this is a turntable station with the turn's
//! **mean rate** `θ/T` as truth and the integral over `T` as mean, so the known-angle solve
//! is the crate's weighted least squares ([`crate::solve`]) on those equivalent stations,
//! with every diagnostic of it (condition number, correlations with advice, outliers,
//! poor-fit scaling) and the one report ([`crate::SolveReport`]). A static station (θ = 0)
//! is a station with truth 0 and its sample mean.
//!
//! - **Integration** ([`AngleIntegrator`]): the trapezoid rule over the samples' times,
//!   streamed (O(1) memory), with `Σ wᵢ²` of the trapezoid weights kept for the variance.
//! - **Weights**: the per-sample noise covariance `S` is pooled from the static stations
//!   (each about its own mean, `Σ (nᵢ−1)Sᵢ / Σ (nᵢ−1)`); a turn's integral then has
//!   covariance `S·Σwᵢ²` (white noise), its equivalent mean `S·Σwᵢ²/T²`, a static
//!   station's mean `S/n`. Without a static station of at least
//!   [`MIN_SAMPLES_FOR_COVARIANCE`] samples the stations are weighted equally (the
//!   solver's scaling by the residual scatter) and a warning says why.
//! - **Residuals in degrees** ([`TurnResidual`]): a turn's residual, `∫meas dt − (M̂·θ +
//!   b̂·T)`, is the equivalent station's residual times `T`.
//! - **Design**: [`analyse_turns`] refuses turns about fewer than three independent axes (a
//!   column of `M` is then never excited) and warns when there is no static station (b is
//!   then determined only through the turns' durations, `b·T`, against `M·θ`) and when an
//!   axis is turned one way only (a turn and its opposite separate `M·θ` from `b·T`).
//!
//! Earth rate (≤ 0.0042 °/s) is not modelled: a static station's truth is 0, so it ends
//! up in `b`.

use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;

use crate::linalg::{Mat3, Vec3};
use crate::report::SolveReport;
use crate::solve::{solve, Solution, SolveError, SolveOptions, Weighting};
use crate::station::{Station, StationBuilder, MIN_SAMPLES_FOR_COVARIANCE};

/// A station angle below this (degrees, vector length) counts as static.
pub const STATIC_ANGLE_DEG: f64 = 1e-9;

/// Why a known-angle station or set cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KnownAngleError {
    /// A time, measurement or angle is NaN or infinite.
    #[error("station '{station}': non-finite {what}")]
    NonFinite {
        /// Station label.
        station: String,
        /// Which value.
        what: &'static str,
    },
    /// Sample times must increase strictly within a station.
    #[error("station '{station}': time {t} s is not after the previous sample's {prev} s")]
    TimeNotIncreasing {
        /// Station label.
        station: String,
        /// The offending time.
        t: f64,
        /// The previous time.
        prev: f64,
    },
    /// A turn needs at least two samples (a duration to integrate over).
    #[error("station '{station}': a turn needs at least 2 samples, got {n}")]
    TooFewSamples {
        /// Station label.
        station: String,
        /// Samples given.
        n: usize,
    },
    /// No sample at all.
    #[error("station '{station}': no samples")]
    Empty {
        /// Station label.
        station: String,
    },
    /// The turns do not span three axes.
    #[error(
        "the turns' angle vectors span only {rank} axis direction(s): M's column(s) for the \
         other axis are never excited; turn about each of x, y and z (both ways)"
    )]
    TooFewAxes {
        /// Rank of the angle vectors (0, 1 or 2).
        rank: usize,
    },
    /// The solver refused the equivalent stations.
    #[error("{0}")]
    Solve(#[from] SolveError),
}

/// Streaming trapezoid integration of one station's samples (see the module doc).
#[derive(Debug, Clone)]
pub struct AngleIntegrator {
    label: String,
    angle_deg: Vec3,
    n: usize,
    t_first: f64,
    t_last: f64,
    last: Vec3,
    integral: Vec3,
    /// Weight of the last sample so far (half the last interval).
    pending_w: f64,
    sum_w2: f64,
    stats: StationBuilder,
    error: Option<KnownAngleError>,
}

impl AngleIntegrator {
    /// Start a station turned through `angle_deg` (rotation vector in degrees; zero for a
    /// static station).
    pub fn new(label: impl Into<String>, angle_deg: Vec3) -> Self {
        let label = label.into();
        AngleIntegrator {
            stats: StationBuilder::new(label.clone(), [0.0; 3]),
            label,
            angle_deg,
            n: 0,
            t_first: 0.0,
            t_last: 0.0,
            last: [0.0; 3],
            integral: [0.0; 3],
            pending_w: 0.0,
            sum_w2: 0.0,
            error: None,
        }
    }

    /// The station's label.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The station's angle.
    pub fn angle_deg(&self) -> Vec3 {
        self.angle_deg
    }

    /// Samples so far.
    pub fn len(&self) -> usize {
        self.n
    }

    /// No sample yet?
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Add one sample measured at `t` seconds (strictly after the previous one).
    pub fn push(&mut self, t: f64, meas: Vec3) -> Result<(), KnownAngleError> {
        if !t.is_finite() {
            return Err(self.non_finite("time"));
        }
        if !meas.iter().all(|v| v.is_finite()) {
            return Err(self.non_finite("measurement"));
        }
        if self.n > 0 {
            // NaN-safe: `!(t > prev)` also refuses equal times.
            if t.partial_cmp(&self.t_last) != Some(core::cmp::Ordering::Greater) {
                return Err(KnownAngleError::TimeNotIncreasing {
                    station: self.label.clone(),
                    t,
                    prev: self.t_last,
                });
            }
            let dt = t - self.t_last;
            for k in 0..3 {
                self.integral[k] += 0.5 * dt * (self.last[k] + meas[k]);
            }
            // The previous sample's weight is now final: half of each adjacent interval.
            let w = self.pending_w + 0.5 * dt;
            self.sum_w2 += w * w;
            self.pending_w = 0.5 * dt;
        } else {
            self.t_first = t;
        }
        self.t_last = t;
        self.last = meas;
        self.n += 1;
        self.stats.push(meas, None);
        Ok(())
    }

    fn non_finite(&mut self, what: &'static str) -> KnownAngleError {
        let e = KnownAngleError::NonFinite {
            station: self.label.clone(),
            what,
        };
        self.error = Some(e.clone());
        e
    }

    /// The integrated station. A turn needs two samples; a static station one.
    pub fn finish(self) -> Result<TurnRecord, KnownAngleError> {
        if let Some(e) = self.error {
            return Err(e);
        }
        if !self.angle_deg.iter().all(|v| v.is_finite()) {
            return Err(KnownAngleError::NonFinite {
                station: self.label,
                what: "angle",
            });
        }
        let is_static = norm(&self.angle_deg) < STATIC_ANGLE_DEG;
        if self.n == 0 {
            return Err(KnownAngleError::Empty {
                station: self.label,
            });
        }
        if !is_static && self.n < 2 {
            return Err(KnownAngleError::TooFewSamples {
                station: self.label,
                n: self.n,
            });
        }
        let sum_w2 = self.sum_w2 + self.pending_w * self.pending_w;
        let stats = self.stats.finish().ok_or(KnownAngleError::Empty {
            station: self.label.clone(),
        })?;
        Ok(TurnRecord {
            label: self.label,
            angle_deg: if is_static { [0.0; 3] } else { self.angle_deg },
            n: self.n,
            duration_s: self.t_last - self.t_first,
            integral: self.integral,
            sum_w2,
            mean: stats.mean,
            cov: stats.cov,
        })
    }
}

/// One integrated station: a turn (angle ≠ 0) or a static station (angle 0).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TurnRecord {
    /// Station label.
    pub label: String,
    /// Rotation vector, degrees (`[0, 0, 0]` for a static station).
    pub angle_deg: Vec3,
    /// Samples.
    pub n: usize,
    /// Span of the sample times, s.
    pub duration_s: f64,
    /// Trapezoid integral of the measurement over the samples, measurement units × s.
    pub integral: Vec3,
    /// `Σ wᵢ²` of the trapezoid weights, s² (the integral's variance is `S·Σwᵢ²`).
    pub sum_w2: f64,
    /// Sample mean of the measurements.
    pub mean: Vec3,
    /// Sample covariance of the measurements (from [`MIN_SAMPLES_FOR_COVARIANCE`] samples);
    /// used for the noise only on static stations.
    pub cov: Option<Mat3>,
}

impl TurnRecord {
    /// A static station (angle zero)?
    pub fn is_static(&self) -> bool {
        norm(&self.angle_deg) < STATIC_ANGLE_DEG
    }
}

/// The residual of one station of a known-angle solve.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TurnResidual {
    /// Station label.
    pub label: String,
    /// Rotation vector, degrees (zero for static).
    pub angle_deg: Vec3,
    /// Span of the sample times, s.
    pub duration_s: f64,
    /// `∫meas dt − (M̂·θ + b̂·T)`, degrees (measurement units × s).
    pub residual_deg: Vec3,
}

/// A known-angle solve: the solver's solution on the equivalent stations plus the turns.
#[derive(Debug, Clone, PartialEq)]
pub struct KnownAngleSolution {
    /// The solution (its stations in the order of the records; truth = mean rate `θ/T`).
    pub solution: Solution,
    /// Per station, in the same order.
    pub turns: Vec<TurnResidual>,
    /// The pooled per-sample noise covariance of the static stations, if estimated.
    pub noise_cov: Option<Mat3>,
    /// Design and weighting warnings of the known-angle set (the solver's own are in
    /// `solution.warnings`).
    pub warnings: Vec<String>,
}

impl KnownAngleSolution {
    /// The one report: the solver's, with each station's angle, duration and residual in
    /// degrees, and the known-angle warnings followed by `extra_warnings`.
    pub fn report(&self, extra_warnings: &[String]) -> SolveReport {
        let mut extra = self.warnings.clone();
        extra.extend(extra_warnings.iter().cloned());
        let mut r = SolveReport::from_solution(&self.solution, &extra);
        for (s, t) in r.stations.iter_mut().zip(&self.turns) {
            s.angle_deg = Some(t.angle_deg);
            s.duration_s = Some(t.duration_s);
            s.residual_deg = Some(t.residual_deg);
        }
        r.known_angle = true;
        r
    }
}

/// What the set of turns determines, before any solve: an error when a column of `M` is
/// never excited, warnings for weak designs (see the module doc). Also the plan check's.
pub fn analyse_turns(angles: &[Vec3]) -> Result<Vec<String>, KnownAngleError> {
    let turns: Vec<Vec3> = angles
        .iter()
        .copied()
        .filter(|a| norm(a) >= STATIC_ANGLE_DEG)
        .collect();
    let rank = angle_rank(&turns);
    if rank < 3 {
        return Err(KnownAngleError::TooFewAxes { rank });
    }
    let mut warnings = Vec::new();
    if turns.len() == angles.len() {
        warnings.push(String::from(
            "no static station: b is determined only through the turns' durations (b·T \
             against M·θ) and the per-sample noise cannot be estimated; add static stations",
        ));
    }
    for (k, name) in ['x', 'y', 'z'].iter().enumerate() {
        let tol = 1e-6;
        let pos = turns.iter().any(|a| a[k] > tol * norm(a));
        let neg = turns.iter().any(|a| a[k] < -tol * norm(a));
        if pos != neg {
            warnings.push(format!(
                "axis {name} is turned one way only: M's column {name} and b are then \
                 separated only by the turns' durations; turn both ways about each axis"
            ));
        }
    }
    Ok(warnings)
}

/// Solve `M` and `b` from integrated stations (see the module doc). `opts` are the
/// solver's (temperature and orientation options do not apply: no temperature is recorded
/// and the truths are rates).
pub fn solve_known_angle(
    records: &[TurnRecord],
    opts: &SolveOptions,
) -> Result<KnownAngleSolution, KnownAngleError> {
    for r in records {
        let bad = |what| KnownAngleError::NonFinite {
            station: r.label.clone(),
            what,
        };
        if !r.angle_deg.iter().all(|v| v.is_finite()) {
            return Err(bad("angle"));
        }
        if !r.integral.iter().all(|v| v.is_finite()) || !r.mean.iter().all(|v| v.is_finite()) {
            return Err(bad("measurement"));
        }
        if !r.duration_s.is_finite() || !r.sum_w2.is_finite() {
            return Err(bad("time"));
        }
        if !r.is_static() && (r.n < 2 || r.duration_s <= 0.0) {
            return Err(KnownAngleError::TooFewSamples {
                station: r.label.clone(),
                n: r.n,
            });
        }
    }
    let angles: Vec<Vec3> = records.iter().map(|r| r.angle_deg).collect();
    let mut warnings = analyse_turns(&angles)?;

    let noise_cov = pooled_noise(records);
    let weighted = opts.weighting == Weighting::Auto && noise_cov.is_some();
    if noise_cov.is_none() {
        warnings.push(format!(
            "no static station with {MIN_SAMPLES_FOR_COVARIANCE} or more samples: the \
             per-sample noise is not known, so the stations are weighted equally"
        ));
    }
    let stations: Vec<Station> = records
        .iter()
        .map(|r| equivalent_station(r, if weighted { noise_cov } else { None }))
        .collect();
    let mut o = *opts;
    o.orientation_prior_deg = None;
    let solution = solve(&stations, &o)?;
    let turns = records
        .iter()
        .zip(&solution.stations)
        .map(|(r, s)| TurnResidual {
            label: r.label.clone(),
            angle_deg: r.angle_deg,
            duration_s: r.duration_s,
            // The rate residual over the station's duration; for a static station the
            // angle the misfit of b integrates to over it.
            residual_deg: scale(&s.residual, r.duration_s),
        })
        .collect();
    Ok(KnownAngleSolution {
        solution,
        turns,
        noise_cov,
        warnings,
    })
}

/// The equivalent solver station of an integrated one: a turn's mean rate `θ/T` as truth,
/// `∫meas dt / T` as mean, and (with the noise `S`) the covariance whose mean covariance
/// (`cov / n`) is `S·Σwᵢ²/T²`; a static station's truth 0, sample mean, and `S`.
pub fn equivalent_station(r: &TurnRecord, noise: Option<Mat3>) -> Station {
    if r.is_static() {
        return Station {
            label: r.label.clone(),
            truth: [0.0; 3],
            mean: r.mean,
            cov: noise,
            n: r.n.max(1),
            temp_c: None,
        };
    }
    let t = r.duration_s;
    let n = r.n.max(1);
    let f = n as f64 * r.sum_w2 / (t * t);
    Station {
        label: r.label.clone(),
        truth: scale(&r.angle_deg, 1.0 / t),
        mean: scale(&r.integral, 1.0 / t),
        cov: noise.map(|s| {
            let mut c = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    c[i][j] = s[i][j] * f;
                }
            }
            c
        }),
        n,
        temp_c: None,
    }
}

/// The per-sample noise covariance pooled over the static stations, each about its own
/// mean; `None` without a static station with a covariance.
pub fn pooled_noise(records: &[TurnRecord]) -> Option<Mat3> {
    let mut acc = [[0.0; 3]; 3];
    let mut dof = 0.0;
    for r in records.iter().filter(|r| r.is_static()) {
        let Some(c) = r.cov else { continue };
        let d = (r.n.saturating_sub(1)) as f64;
        for i in 0..3 {
            for j in 0..3 {
                acc[i][j] += d * c[i][j];
            }
        }
        dof += d;
    }
    if dof <= 0.0 {
        return None;
    }
    for row in acc.iter_mut() {
        for v in row.iter_mut() {
            *v /= dof;
        }
    }
    Some(acc)
}

fn angle_rank(v: &[Vec3]) -> usize {
    if v.is_empty() {
        return 0;
    }
    let m = nalgebra::DMatrix::from_fn(v.len(), 3, |r, k| v[r][k] / norm(&v[r]));
    let Some(svd) = m.try_svd(false, false, f64::EPSILON, crate::linalg::SVD_MAX_ITER) else {
        return 0;
    };
    let sv = svd.singular_values;
    let smax = sv.iter().cloned().fold(0.0, f64::max);
    sv.iter().filter(|&&s| s > 1e-6 * smax && s > 0.0).count()
}

fn norm(v: &Vec3) -> f64 {
    libm::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}

fn scale(v: &Vec3, f: f64) -> Vec3 {
    [v[0] * f, v[1] * f, v[2] * f]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::mat_vec3;

    /// A smooth turn: rate `θ·ω(t)` with a raised-cosine profile over `dur` seconds after
    /// `lead` seconds still, then `lead` still again; sampled at `hz` as the mean rate over
    /// each sample interval (a sensor's box-car), so the rectangle sum is exact.
    fn turn_samples(
        m: &Mat3,
        b: &Vec3,
        angle: Vec3,
        dur: f64,
        lead: f64,
        hz: f64,
        noise: &mut impl FnMut() -> Vec3,
    ) -> Vec<(f64, Vec3)> {
        let total = 2.0 * lead + dur;
        let n = (total * hz) as usize + 1;
        let dt = 1.0 / hz;
        // Fraction of the turn done by time t.
        let frac = |t: f64| {
            let u = ((t - lead) / dur).clamp(0.0, 1.0);
            u - (2.0 * core::f64::consts::PI * u).sin() / (2.0 * core::f64::consts::PI)
        };
        (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let df = if i == 0 { 0.0 } else { frac(t) - frac(t - dt) };
                let rate = scale(&angle, df / dt);
                let mut y = mat_vec3(m, &rate);
                let e = noise();
                for k in 0..3 {
                    y[k] += b[k] + e[k];
                }
                (t, y)
            })
            .collect()
    }

    fn record(label: &str, angle: Vec3, s: &[(f64, Vec3)]) -> TurnRecord {
        let mut it = AngleIntegrator::new(label, angle);
        for (t, y) in s {
            it.push(*t, *y).unwrap();
        }
        it.finish().unwrap()
    }

    const M: Mat3 = [
        [1.02, 0.01, -0.02],
        [-0.015, 0.98, 0.005],
        [0.01, 0.02, 1.01],
    ];
    const B: Vec3 = [0.3, -0.2, 0.1];

    #[test]
    fn trapezoid_and_its_weights() {
        // Unevenly spaced: t = 0, 1, 3; values 1, 3, 5 on x.
        let mut it = AngleIntegrator::new("a", [90.0, 0.0, 0.0]);
        it.push(0.0, [1.0, 0.0, 0.0]).unwrap();
        it.push(1.0, [3.0, 0.0, 0.0]).unwrap();
        it.push(3.0, [5.0, 0.0, 0.0]).unwrap();
        let r = it.finish().unwrap();
        assert_eq!(r.integral[0], 0.5 * (1.0 + 3.0) + 2.0 * 0.5 * (3.0 + 5.0));
        assert_eq!(r.duration_s, 3.0);
        // Weights 0.5, 1.5, 1.0.
        assert!((r.sum_w2 - (0.25 + 2.25 + 1.0)).abs() < 1e-15);
        assert_eq!(r.n, 3);
        assert!((r.mean[0] - 3.0).abs() < 1e-15);
    }

    #[test]
    fn bad_samples_are_refused_by_name() {
        let mut it = AngleIntegrator::new("t1", [360.0, 0.0, 0.0]);
        it.push(1.0, [0.0; 3]).unwrap();
        let e = it.push(1.0, [0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("t1") && e.to_string().contains("not after"));
        assert!(it.push(f64::NAN, [0.0; 3]).is_err());
        assert!(it.push(2.0, [f64::INFINITY, 0.0, 0.0]).is_err());
        // A non-finite sample poisons the station.
        assert!(matches!(
            it.finish(),
            Err(KnownAngleError::NonFinite { .. })
        ));
        let mut one = AngleIntegrator::new("t2", [0.0, 90.0, 0.0]);
        one.push(0.0, [0.0; 3]).unwrap();
        assert!(matches!(
            one.finish(),
            Err(KnownAngleError::TooFewSamples { n: 1, .. })
        ));
        assert!(matches!(
            AngleIntegrator::new("e", [0.0; 3]).finish(),
            Err(KnownAngleError::Empty { .. })
        ));
    }

    /// A tiny deterministic noise source (no rand in the library's unit tests).
    fn lcg(seed: u64) -> impl FnMut() -> Vec3 {
        let mut s = seed;
        move || {
            let mut out = [0.0; 3];
            for o in out.iter_mut() {
                // Sum of 12 uniforms − 6: near-normal, σ = 1.
                let mut acc = 0.0;
                for _ in 0..12 {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    acc += (s >> 11) as f64 / (1u64 << 53) as f64;
                }
                *o = 0.05 * (acc - 6.0);
            }
            out
        }
    }

    fn full_set(noise: &mut impl FnMut() -> Vec3) -> Vec<TurnRecord> {
        let mut recs = Vec::new();
        for (k, name) in ['x', 'y', 'z'].iter().enumerate() {
            for sign in [1.0, -1.0] {
                let mut a = [0.0; 3];
                a[k] = sign * 360.0;
                let s = turn_samples(&M, &B, a, 4.0, 0.5, 100.0, noise);
                recs.push(record(&format!("{name}{sign:+}"), a, &s));
            }
        }
        for i in 0..2 {
            let s = turn_samples(&M, &B, [0.0; 3], 10.0, 0.0, 100.0, noise);
            recs.push(record(&format!("still{i}"), [0.0; 3], &s));
        }
        recs
    }

    #[test]
    fn six_turns_and_two_static_stations_recover_m_and_b() {
        let recs = full_set(&mut lcg(7));
        let sol = solve_known_angle(&recs, &SolveOptions::default()).unwrap();
        let s = &sol.solution;
        assert!(s.weighted, "{:?}", s.warnings);
        let noise = sol.noise_cov.unwrap();
        assert!((noise[0][0].sqrt() - 0.05).abs() < 0.005, "{noise:?}");
        for i in 0..3 {
            let z = (s.params.b[i] - B[i]) / s.std.b[i];
            assert!(z.abs() < 4.0, "b_{i}: {} ± {}", s.params.b[i], s.std.b[i]);
            for j in 0..3 {
                let z = (s.params.m[i][j] - M[i][j]) / s.std.m[i][j];
                assert!(
                    z.abs() < 4.0,
                    "M_{i}{j}: {} ± {}",
                    s.params.m[i][j],
                    s.std.m[i][j]
                );
            }
        }
        // The angle errors are a few hundredths of a degree: σ·√(Σw²) ≈ 0.05·√(5·0.01²·100).
        for t in &sol.turns {
            for k in 0..3 {
                assert!(t.residual_deg[k].abs() < 0.2, "{t:?}");
            }
        }
        assert!(sol.warnings.is_empty(), "{:?}", sol.warnings);
        assert!(s.reduced_chi2() < 3.0, "{}", s.reduced_chi2());
        // The report carries the turns.
        let r = sol.report(&[String::from("note")]);
        assert!(r.known_angle);
        assert_eq!(r.stations[0].angle_deg, Some([360.0, 0.0, 0.0]));
        assert_eq!(r.stations[0].duration_s, Some(5.0));
        assert_eq!(r.warnings.last().map(String::as_str), Some("note"));
    }

    #[test]
    fn wrong_angles_show_in_the_residuals_and_the_fit() {
        let mut recs = full_set(&mut lcg(11));
        // The x+ turn was really 365°: the fit cannot match it and its opposite.
        let s = turn_samples(&M, &B, [365.0, 0.0, 0.0], 4.0, 0.5, 100.0, &mut lcg(3));
        recs[0] = record("x+1", [360.0, 0.0, 0.0], &s);
        let sol = solve_known_angle(&recs, &SolveOptions::default()).unwrap();
        assert!(sol.solution.reduced_chi2() > 10.0);
        assert!(
            sol.turns[0].residual_deg[0].abs() > 1.0,
            "{:?}",
            sol.turns[0]
        );
    }

    #[test]
    fn designs_that_cannot_determine_m_are_refused_or_warned() {
        let x = [360.0, 0.0, 0.0];
        let y = [0.0, 360.0, 0.0];
        let z = [0.0, 0.0, 360.0];
        let neg = |a: Vec3| scale(&a, -1.0);
        assert!(matches!(
            analyse_turns(&[x, neg(x), y, neg(y), [0.0; 3]]),
            Err(KnownAngleError::TooFewAxes { rank: 2 })
        ));
        let w = analyse_turns(&[x, neg(x), y, neg(y), z, neg(z), [0.0; 3]]).unwrap();
        assert!(w.is_empty(), "{w:?}");
        let w = analyse_turns(&[x, y, z, [0.0; 3]]).unwrap();
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w[0].contains("axis x is turned one way only"));
        let w = analyse_turns(&[x, neg(x), y, neg(y), z, neg(z)]).unwrap();
        assert!(w[0].contains("no static station"), "{w:?}");
    }

    #[test]
    fn without_static_stations_the_fit_is_equally_weighted_and_says_so() {
        let recs: Vec<TurnRecord> = full_set(&mut lcg(5)).into_iter().take(6).collect();
        let sol = solve_known_angle(&recs, &SolveOptions::default()).unwrap();
        assert!(!sol.solution.weighted);
        assert!(sol.noise_cov.is_none());
        assert!(sol.warnings.iter().any(|w| w.contains("weighted equally")));
        for i in 0..3 {
            assert!((sol.solution.params.b[i] - B[i]).abs() < 0.05);
        }
    }

    #[test]
    fn equivalent_stations_carry_the_integrals_variance() {
        let r = TurnRecord {
            label: "t".into(),
            angle_deg: [180.0, 0.0, 0.0],
            n: 5,
            duration_s: 2.0,
            integral: [200.0, 4.0, -2.0],
            sum_w2: 0.5,
            mean: [0.0; 3],
            cov: None,
        };
        let s = equivalent_station(
            &r,
            Some([[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 4.0]]),
        );
        assert_eq!(s.truth, [90.0, 0.0, 0.0]);
        assert_eq!(s.mean, [100.0, 2.0, -1.0]);
        // Mean covariance S·Σw²/T² = 4·0.5/4.
        assert!((s.mean_cov().unwrap()[0][0] - 0.5).abs() < 1e-15);
        let pooled = pooled_noise(&[
            TurnRecord {
                cov: Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
                angle_deg: [0.0; 3],
                n: 11,
                ..r.clone()
            },
            TurnRecord {
                cov: Some([[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 4.0]]),
                angle_deg: [0.0; 3],
                n: 31,
                ..r.clone()
            },
            r,
        ])
        .unwrap();
        assert!((pooled[0][0] - (10.0 + 120.0) / 40.0).abs() < 1e-12);
    }
}
