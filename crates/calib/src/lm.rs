//! Levenberg–Marquardt on a column-scaled Jacobian: the one iteration shared by the
//! orientation refinement ([`crate::orient`]) and the fixture-free solves
//! ([`crate::fixture_free`]).
//!
//! A problem is a function from the parameter vector `x` to a linearised system: the
//! Jacobian `J = ∂pred/∂x` and the residual `r = y − pred` (both already whitened). Each
//! iteration scales the columns of `J` to unit norm, takes one SVD, and applies the damping
//! `λ` to its singular values (`s/(s² + λ)`); a step is accepted when the cost `|r|²` does not
//! grow, λ falling tenfold, else λ rises tenfold, at most 12 times per iteration (then the
//! point is a minimum to rounding). The loop stops when the decrease is below `1e-12` of the
//! cost or the scaled step below `1e-12`, or at the caller's iteration cap (reported as not
//! converged). At the optimum [`Decomposed::cov`] is `(JᵀJ)⁻¹`.

use alloc::vec;
use alloc::vec::Vec;

use nalgebra::{DMatrix, DVector};

use crate::linalg::SVD_MAX_ITER;
use crate::solve::SolveError;

/// A linearised system at one point.
pub(crate) trait Linearised {
    /// `∂pred/∂x`, whitened.
    fn jacobian(&self) -> &DMatrix<f64>;
    /// `y − pred`, whitened.
    fn residual(&self) -> &DVector<f64>;
    /// `|r|²`.
    fn cost(&self) -> f64 {
        self.residual().norm_squared()
    }
}

/// Column scale (unit norm) and SVD of a Jacobian.
pub(crate) struct Decomposed {
    /// The factor each column was multiplied by.
    pub scale: Vec<f64>,
    /// Left singular vectors.
    pub u: DMatrix<f64>,
    /// Singular values of the scaled matrix.
    pub sv: DVector<f64>,
    /// Right singular vectors, transposed.
    pub v_t: DMatrix<f64>,
}

impl Decomposed {
    /// Element `(i, k)` of `(JᵀJ)⁻¹` in the unscaled parameters.
    pub fn cov(&self, i: usize, k: usize) -> f64 {
        let mut acc = 0.0;
        for r in 0..self.sv.len() {
            acc += self.v_t[(r, i)] * self.v_t[(r, k)] / (self.sv[r] * self.sv[r]);
        }
        acc * self.scale[i] * self.scale[k]
    }

    /// Largest over smallest singular value of the scaled matrix (`INFINITY` if singular).
    pub fn condition_number(&self) -> f64 {
        let max = self.sv.iter().cloned().fold(0.0, f64::max);
        let min = self.sv.iter().cloned().fold(f64::INFINITY, f64::min);
        if min > 0.0 && max.is_finite() {
            max / min
        } else {
            f64::INFINITY
        }
    }

    /// The unscaled-parameter direction of the smallest singular value (the least determined
    /// combination), normalised to unit length.
    pub fn weakest(&self) -> Vec<f64> {
        let mut k = 0;
        for r in 1..self.sv.len() {
            if self.sv[r] < self.sv[k] {
                k = r;
            }
        }
        let mut v: Vec<f64> = (0..self.v_t.ncols())
            .map(|c| self.v_t[(k, c)] * self.scale[c])
            .collect();
        let n = libm::sqrt(v.iter().map(|a| a * a).sum::<f64>());
        if n > 0.0 {
            v.iter_mut().for_each(|a| *a /= n);
        }
        v
    }
}

/// Column-scale and decompose `j`; a non-finite entry or an SVD that does not converge is a
/// [`SolveError::NumericalFailure`].
pub(crate) fn decompose(j: &DMatrix<f64>) -> Result<Decomposed, SolveError> {
    if !j.iter().all(|v| v.is_finite()) {
        return Err(SolveError::NumericalFailure);
    }
    let mut js = j.clone();
    let mut scale = vec![1.0; j.ncols()];
    for c in 0..j.ncols() {
        let nrm = js.column(c).norm();
        if nrm > 0.0 {
            scale[c] = 1.0 / nrm;
            js.column_mut(c).scale_mut(1.0 / nrm);
        }
    }
    let svd = js
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITER)
        .ok_or(SolveError::NumericalFailure)?;
    let u = svd.u.ok_or(SolveError::NumericalFailure)?;
    let v_t = svd.v_t.ok_or(SolveError::NumericalFailure)?;
    Ok(Decomposed {
        scale,
        u,
        sv: svd.singular_values,
        v_t,
    })
}

/// The end point of a minimisation.
pub(crate) struct Minimum<S> {
    /// The parameters.
    pub x: Vec<f64>,
    /// The system there.
    pub sys: S,
    /// Iterations taken.
    pub iterations: usize,
    /// Stopped by a convergence test, not the cap.
    pub converged: bool,
}

/// Minimise `|r(x)|²` from `x0` (see the module doc), at most `max_iterations` iterations.
pub(crate) fn minimise<S: Linearised>(
    x0: Vec<f64>,
    max_iterations: usize,
    mut eval: impl FnMut(&[f64]) -> Result<S, SolveError>,
) -> Result<Minimum<S>, SolveError> {
    let mut x = x0;
    let mut sys = eval(&x)?;
    let mut cost = sys.cost();
    if !cost.is_finite() {
        return Err(SolveError::NumericalFailure);
    }
    let mut lambda = 1e-3;
    let mut converged = false;
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        let d = decompose(sys.jacobian())?;
        let utr = d.u.transpose() * sys.residual();
        let mut accepted = None;
        // Damping: at most 12 increases per iteration.
        for _ in 0..12 {
            let mut step = vec![0.0; x.len()];
            for k in 0..d.sv.len() {
                let s = d.sv[k];
                let f = s / (s * s + lambda) * utr[k];
                for c in 0..x.len() {
                    step[c] += d.v_t[(k, c)] * f;
                }
            }
            let x_new: Vec<f64> = x
                .iter()
                .zip(&step)
                .zip(&d.scale)
                .map(|((xi, si), sc)| xi + si * sc)
                .collect();
            // A point where the model cannot be evaluated counts as a worse one.
            if let Ok(sys_new) = eval(&x_new) {
                let cost_new = sys_new.cost();
                if cost_new.is_finite() && cost_new <= cost {
                    let scaled_step = libm::sqrt(step.iter().map(|v| v * v).sum::<f64>());
                    accepted = Some((x_new, sys_new, cost_new, scaled_step));
                    lambda = (lambda / 10.0).max(1e-12);
                    break;
                }
            }
            lambda *= 10.0;
        }
        let Some((x_new, sys_new, cost_new, scaled_step)) = accepted else {
            // No damping decreases the cost: at the minimum to rounding.
            converged = true;
            break;
        };
        let decrease = cost - cost_new;
        x = x_new;
        sys = sys_new;
        cost = cost_new;
        if decrease <= 1e-12 * cost.max(1.0) || scaled_step <= 1e-12 {
            converged = true;
            break;
        }
    }
    Ok(Minimum {
        x,
        sys,
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Sys {
        j: DMatrix<f64>,
        r: DVector<f64>,
    }
    impl Linearised for Sys {
        fn jacobian(&self) -> &DMatrix<f64> {
            &self.j
        }
        fn residual(&self) -> &DVector<f64> {
            &self.r
        }
    }

    #[test]
    fn fits_an_exponential_and_reports_its_covariance() {
        // y = a·exp(k·t) at five times, exact: the minimum is (2, −0.5) with zero cost.
        let ts = [0.0, 0.5, 1.0, 1.5, 2.0];
        let ys: Vec<f64> = ts.iter().map(|t| 2.0 * libm::exp(-0.5 * t)).collect();
        let eval = |x: &[f64]| -> Result<Sys, SolveError> {
            let mut j = DMatrix::zeros(5, 2);
            let mut r = DVector::zeros(5);
            for (i, t) in ts.iter().enumerate() {
                let e = libm::exp(x[1] * t);
                j[(i, 0)] = e;
                j[(i, 1)] = x[0] * t * e;
                r[i] = ys[i] - x[0] * e;
            }
            Ok(Sys { j, r })
        };
        let m = minimise(vec![1.0, 0.0], 50, eval).unwrap();
        assert!(m.converged);
        assert!(
            (m.x[0] - 2.0).abs() < 1e-9 && (m.x[1] + 0.5).abs() < 1e-9,
            "{:?}",
            m.x
        );
        let d = decompose(&m.sys.j).unwrap();
        let jtj = m.sys.j.transpose() * &m.sys.j;
        let inv = jtj.try_inverse().unwrap();
        for i in 0..2 {
            for k in 0..2 {
                assert!((d.cov(i, k) - inv[(i, k)]).abs() < 1e-9 * inv[(i, i)].abs());
            }
        }
        assert!(d.condition_number() >= 1.0 && d.condition_number().is_finite());
        assert_eq!(d.weakest().len(), 2);
        assert!(decompose(&DMatrix::from_element(2, 2, f64::NAN)).is_err());
    }
}
