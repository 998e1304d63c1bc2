//! Orientation refinement: accelerometer stations whose truth direction is off nominal by a
//! small rotation, estimated jointly with `M` and `b`.
//!
//! Model of station `i`: `measured_i = M(T) · R(δ_i) · truth_i + b(T) + noise`, where
//! `R(δ_i)` is the rotation by the vector `δ_i = α_i e1_i + β_i e2_i`, perpendicular to the
//! truth (`e1_i`, `e2_i` an orthonormal basis of the plane perpendicular to `truth_i`; a
//! rotation about the gravity vector does not change it, so it is not a parameter). The
//! angles have a Gaussian prior `N(0, σ²)` (σ from the plan or `--refine-orientation`),
//! which enters as the regularising rows `α_i/σ`, `β_i/σ` of the least-squares system.
//!
//! The joint estimate minimises `Σ |L_i⁻¹ (mean_i − pred_i)|² + Σ (α_i² + β_i²)/σ²` by
//! Levenberg–Marquardt ([`crate::lm`]), started from the linear WLS (all angles zero), on
//! the column-scaled whitened Jacobian (one SVD per iteration, the damping applied to its
//! singular values, at most [`MAX_ITERATIONS`] iterations). At the optimum the covariance of all parameters
//! is `(JᵀJ)⁻¹` of the augmented system; its θ block is the parameter covariance with the
//! orientation uncertainty marginalised. An angle pair whose posterior σ (the larger of its
//! 2×2 block's two) is above [`IDENTIFIED_RATIO`] × the prior σ is said to be *not
//! identifiable*: the data hardly inform it, and what is reported is mostly the prior (with
//! six ±axis stations, a common rotation of an opposite pair looks exactly like a rotated
//! column of `M`).

use alloc::format;
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::linalg::{forward_sub, Vec3};
use crate::lm::{self, Linearised, Minimum};
use crate::params::N_TEMP;
use crate::solve::{design_block, temp_offsets, RawFit, SolveError};
use crate::station::Station;

/// Iteration cap of the Levenberg–Marquardt loop.
pub const MAX_ITERATIONS: usize = 50;
/// Posterior/prior σ ratio above which a station's orientation error counts as not
/// identifiable from the data.
pub const IDENTIFIED_RATIO: f64 = 0.5;
/// Largest orientation prior accepted, degrees (the model is a small-rotation one).
pub const MAX_PRIOR_DEG: f64 = 10.0;
/// The default prior σ, degrees.
pub const DEFAULT_PRIOR_DEG: f64 = 0.5;

/// The estimated orientation error of one station.
#[derive(Debug, Clone, PartialEq)]
pub struct StationOrientation {
    /// Rotation vector of the truth direction, degrees, in the sensor frame; perpendicular
    /// to the truth (its length is the tilt error).
    pub rotation_deg: Vec3,
    /// Posterior σ of the least determined tilt direction, degrees.
    pub std_deg: f64,
    /// The data determine it (`std_deg ≤ IDENTIFIED_RATIO · prior`).
    pub identifiable: bool,
}

/// The orientation part of a refined solve.
#[derive(Debug, Clone, PartialEq)]
pub struct Orientation {
    /// Prior σ of each angle, degrees.
    pub prior_deg: f64,
    /// Per station, in the stations' order.
    pub stations: Vec<StationOrientation>,
    /// Every station's orientation error is identifiable.
    pub identifiable: bool,
    /// Levenberg–Marquardt iterations taken.
    pub iterations: usize,
    /// The iteration converged (else the best point found is reported, with a warning).
    pub converged: bool,
}

/// Check a prior σ in degrees.
pub(crate) fn check_prior(deg: f64) -> Result<f64, SolveError> {
    if deg.is_finite() && deg > 0.0 && deg <= MAX_PRIOR_DEG {
        Ok(deg)
    } else {
        Err(SolveError::InvalidOption {
            what: format!(
                "orientation prior must be a number of degrees in (0, {MAX_PRIOR_DEG}], got {deg}"
            ),
        })
    }
}

/// One station's fixed geometry: the truth length and an orthonormal frame (t̂, e1, e2).
struct Frame {
    norm: f64,
    t: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

impl Frame {
    fn new(s: &Station) -> Result<Frame, SolveError> {
        let v = Vector3::new(s.truth[0], s.truth[1], s.truth[2]);
        let norm = v.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(SolveError::InvalidOption {
                what: format!(
                    "station '{}': a zero truth has no direction to refine",
                    s.label
                ),
            });
        }
        let t = v / norm;
        // The axis least aligned with t gives a well-conditioned perpendicular.
        let mut k = 0;
        for j in 1..3 {
            if t[j].abs() < t[k].abs() {
                k = j;
            }
        }
        let mut ax = Vector3::zeros();
        ax[k] = 1.0;
        let e1 = t.cross(&ax).normalize();
        let e2 = t.cross(&e1);
        Ok(Frame { norm, t, e1, e2 })
    }

    /// `R(α e1 + β e2) · truth` and its derivatives by α and β (exact, Rodrigues with the
    /// rotation axis perpendicular to the truth: `u = |t| (cos θ t̂ + sinc θ (β e1 − α e2))`).
    fn rotate(&self, a: f64, b: f64) -> [Vector3<f64>; 3] {
        let th2 = a * a + b * b;
        let th = libm::sqrt(th2);
        let (sinc, q, c) = if th < 1e-4 {
            // Series: sinc = 1 − θ²/6, (sinc)'/θ = −1/3 + θ²/30.
            (1.0 - th2 / 6.0, -1.0 / 3.0 + th2 / 30.0, 1.0 - th2 / 2.0)
        } else {
            let (s, c) = (libm::sin(th), libm::cos(th));
            (s / th, (th * c - s) / (th2 * th), c)
        };
        let w = self.e1 * b - self.e2 * a;
        let u = (self.t * c + w * sinc) * self.norm;
        let du_da = (self.t * (-sinc * a) + w * (q * a) - self.e2 * sinc) * self.norm;
        let du_db = (self.t * (-sinc * b) + w * (q * b) + self.e1 * sinc) * self.norm;
        [u, du_da, du_db]
    }
}

/// The augmented whitened system at `x = [θ, α_0, β_0, α_1, …]`: Jacobian of the
/// prediction, residual `y − pred` (data rows, then prior rows) and the unwhitened station
/// residuals.
struct System {
    j: DMatrix<f64>,
    r: DVector<f64>,
    resid: Vec<Vec3>,
}

impl Linearised for System {
    fn jacobian(&self) -> &DMatrix<f64> {
        &self.j
    }
    fn residual(&self) -> &DVector<f64> {
        &self.r
    }
}

fn system(
    stations: &[Station],
    whiten: &[Matrix3<f64>],
    frames: &[Frame],
    dt: &[f64],
    p: usize,
    sigma: f64,
    x: &[f64],
) -> System {
    let n = stations.len();
    let cols = p + 2 * n;
    let mut j = DMatrix::<f64>::zeros(5 * n, cols);
    let mut r = DVector::<f64>::zeros(5 * n);
    let mut resid = Vec::with_capacity(n);
    for (si, s) in stations.iter().enumerate() {
        let (a, b) = (x[p + 2 * si], x[p + 2 * si + 1]);
        let [u, du_da, du_db] = frames[si].rotate(a, b);
        // M(T) and b(T) at this station.
        let mut mt = Matrix3::zeros();
        let mut bt = Vector3::zeros();
        for k in 0..3 {
            bt[k] = x[k];
            for c in 0..3 {
                mt[(k, c)] = x[3 + 3 * k + c];
            }
            if p == N_TEMP {
                bt[k] += dt[si] * x[12 + k];
                for c in 0..3 {
                    mt[(k, c)] += dt[si] * x[15 + 3 * k + c];
                }
            }
        }
        let pred = mt * u + bt;
        let mean = Vector3::new(s.mean[0], s.mean[1], s.mean[2]);
        let e = mean - pred;
        resid.push([e[0], e[1], e[2]]);
        let l = &whiten[si];
        let we = forward_sub(l, &e);
        let block = design_block(&[u[0], u[1], u[2]], dt[si], p);
        for c in 0..p {
            let w = forward_sub(l, &Vector3::new(block[0][c], block[1][c], block[2][c]));
            for k in 0..3 {
                j[(3 * si + k, c)] = w[k];
            }
        }
        let wa = forward_sub(l, &(mt * du_da));
        let wb = forward_sub(l, &(mt * du_db));
        for k in 0..3 {
            j[(3 * si + k, p + 2 * si)] = wa[k];
            j[(3 * si + k, p + 2 * si + 1)] = wb[k];
            r[3 * si + k] = we[k];
        }
        // Prior rows: 0 = α/σ + noise.
        let row = 3 * n + 2 * si;
        j[(row, p + 2 * si)] = 1.0 / sigma;
        j[(row + 1, p + 2 * si + 1)] = 1.0 / sigma;
        r[row] = -a / sigma;
        r[row + 1] = -b / sigma;
    }
    System { j, r, resid }
}

/// Refine the linear fit `start` of `stations` (weighted: every `whiten` is `Some`) with an
/// orientation error per station, prior σ `prior_deg` (checked by [`check_prior`]).
/// `ref_temp` is `Some` when `start` is the temperature model.
pub(crate) fn refine(
    stations: &[Station],
    whiten: &[Option<Matrix3<f64>>],
    ref_temp: Option<f64>,
    start: &RawFit,
    prior_deg: f64,
) -> Result<RawFit, SolveError> {
    let prior_deg = check_prior(prior_deg)?;
    let sigma = prior_deg.to_radians();
    let n = stations.len();
    let p = start.n_params;
    let white: Vec<Matrix3<f64>> = whiten
        .iter()
        .zip(stations)
        .map(|(w, s)| {
            w.ok_or_else(|| SolveError::SingularWeights {
                station: s.label.clone(),
            })
        })
        .collect::<Result<_, _>>()?;
    let frames: Vec<Frame> = stations.iter().map(Frame::new).collect::<Result<_, _>>()?;
    let dt = temp_offsets(stations, ref_temp);

    let mut x0: Vec<f64> = start.theta.clone();
    x0.resize(p + 2 * n, 0.0);
    let Minimum {
        x,
        sys,
        iterations,
        converged,
    } = lm::minimise(x0, MAX_ITERATIONS, |x| {
        Ok(system(stations, &white, &frames, &dt, p, sigma, x))
    })?;

    // Covariance and leverages at the optimum (undamped).
    let d = lm::decompose(&sys.j)?;
    let cols = x.len();
    let smin = d.sv.iter().cloned().fold(f64::INFINITY, f64::min);
    if smin.is_nan() || smin <= 0.0 {
        return Err(SolveError::NumericalFailure);
    }
    let cov_full = |i: usize, k: usize| d.cov(i, k);
    let mut cov = vec![0.0; p * p];
    for i in 0..p {
        for k in 0..p {
            cov[i * p + k] = cov_full(i, k);
        }
    }
    let leverage: Vec<f64> = (0..3 * n).map(|r| d.u.row(r).norm_squared()).collect();
    let mut orient = Vec::with_capacity(n);
    for (si, f) in frames.iter().enumerate() {
        let (ia, ib) = (p + 2 * si, p + 2 * si + 1);
        let (a, b) = (x[ia], x[ib]);
        let delta = f.e1 * a + f.e2 * b;
        let (caa, cbb, cab) = (cov_full(ia, ia), cov_full(ib, ib), cov_full(ia, ib));
        let half = 0.5 * (caa + cbb);
        let dev = libm::sqrt(0.25 * (caa - cbb) * (caa - cbb) + cab * cab);
        let std_deg = libm::sqrt((half + dev).max(0.0)).to_degrees();
        orient.push(StationOrientation {
            rotation_deg: [
                delta[0].to_degrees(),
                delta[1].to_degrees(),
                delta[2].to_degrees(),
            ],
            std_deg,
            identifiable: std_deg <= IDENTIFIED_RATIO * prior_deg,
        });
    }
    let prior_chi2: f64 = sys.r.rows(3 * n, 2 * n).norm_squared();
    debug_assert_eq!(cols, p + 2 * n);
    Ok(RawFit {
        theta: x[..p].to_vec(),
        cov,
        n_params: p,
        condition_number: start.condition_number,
        white_resid: sys.r.rows(0, 3 * n).iter().cloned().collect(),
        leverage,
        resid: sys.resid,
        prior_chi2,
        orientation: Some(Orientation {
            prior_deg,
            identifiable: orient.iter().all(|o| o.identifiable),
            stations: orient,
            iterations,
            converged,
        }),
    })
}

/// Labels of the stations whose orientation error is not identifiable, for a warning
/// (at most `max` named, then "and N more").
pub(crate) fn unidentified_labels(o: &Orientation, stations: &[Station], max: usize) -> String {
    let bad: Vec<&str> = o
        .stations
        .iter()
        .zip(stations)
        .filter(|(so, _)| !so.identifiable)
        .map(|(_, s)| s.label.as_str())
        .collect();
    let mut text = String::new();
    for (k, l) in bad.iter().take(max).enumerate() {
        if k > 0 {
            text.push_str(", ");
        }
        text.push('\'');
        text.push_str(l);
        text.push('\'');
    }
    if bad.len() > max {
        text.push_str(&format!(" and {} more", bad.len() - max));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_and_its_derivatives_are_exact() {
        let s = Station::from_mean("s", [1.0, -2.0, 9.0], [0.0; 3]);
        let f = Frame::new(&s).unwrap();
        assert!(f.t.dot(&f.e1).abs() < 1e-15 && f.t.dot(&f.e2).abs() < 1e-15);
        assert!((f.t.cross(&f.e1) - f.e2).norm() < 1e-15);
        for &(a, b) in &[(0.0, 0.0), (0.01, -0.02), (3e-5, 1e-5), (0.2, 0.1)] {
            let [u, da, db] = f.rotate(a, b);
            // A rotation keeps the length and turns by the angle.
            let t: Vector3<f64> = Vector3::new(1.0, -2.0, 9.0);
            assert!((u.norm() - t.norm()).abs() < 1e-12);
            let ang = libm::acos((u.dot(&t) / (t.norm() * t.norm())).min(1.0));
            assert!((ang - libm::sqrt(a * a + b * b)).abs() < 1e-7, "{ang}");
            // The axis is δ: u = R(δ) t matches nalgebra's rotation.
            let delta = f.e1 * a + f.e2 * b;
            let r = nalgebra::Rotation3::new(delta);
            assert!((r * t - u).norm() < 1e-12);
            let h = 1e-7;
            let na = (f.rotate(a + h, b)[0] - f.rotate(a - h, b)[0]) / (2.0 * h);
            let nb = (f.rotate(a, b + h)[0] - f.rotate(a, b - h)[0]) / (2.0 * h);
            assert!((na - da).norm() < 1e-6, "{na} {da}");
            assert!((nb - db).norm() < 1e-6, "{nb} {db}");
        }
    }

    #[test]
    fn priors_outside_the_range_are_refused() {
        assert!(check_prior(0.5).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 10.5] {
            assert!(matches!(
                check_prior(bad),
                Err(SolveError::InvalidOption { .. })
            ));
        }
        let z = Station::from_mean("z", [0.0; 3], [0.0; 3]);
        assert!(Frame::new(&z).is_err());
    }
}
