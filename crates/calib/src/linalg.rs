//! Small fixed-size linear algebra helpers (3×3) shared by the model and the solver.
//!
//! All functions are total: non-finite or singular input gives `None`/`INFINITY`, never a
//! panic and never an endless iteration (SVDs run with an iteration cap).

use nalgebra::{Matrix3, Vector3};

/// Row-major 3×3 matrix: `m[i][j]` is row `i`, column `j`.
pub type Mat3 = [[f64; 3]; 3];
/// A 3-vector (x, y, z).
pub type Vec3 = [f64; 3];

/// Iteration cap for every SVD in this crate.
pub(crate) const SVD_MAX_ITER: usize = 1000;

pub(crate) fn to_na(m: &Mat3) -> Matrix3<f64> {
    Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    )
}

#[cfg(test)]
pub(crate) fn from_na(m: &Matrix3<f64>) -> Mat3 {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// `m · v`.
pub fn mat_vec3(m: &Mat3, v: &Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Determinant.
pub fn det3(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse by the adjugate; `None` if the determinant is zero or the result non-finite.
pub fn inv3(m: &Mat3) -> Option<Mat3> {
    let d = det3(m);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let c = |a: usize, b: usize, e: usize, f: usize| m[a][b] * m[e][f] - m[a][f] * m[e][b];
    let adj = [
        [c(1, 1, 2, 2), -c(0, 1, 2, 2), c(0, 1, 1, 2)],
        [-c(1, 0, 2, 2), c(0, 0, 2, 2), -c(0, 0, 1, 2)],
        [c(1, 0, 2, 1), -c(0, 0, 2, 1), c(0, 0, 1, 1)],
    ];
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = adj[i][j] / d;
            if !out[i][j].is_finite() {
                return None;
            }
        }
    }
    Some(out)
}

/// Singular values in descending order, or `None` for non-finite input / no convergence.
pub fn singular_values3(m: &Mat3) -> Option<Vec3> {
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    let svd = to_na(m).try_svd(false, false, f64::EPSILON, SVD_MAX_ITER)?;
    let mut s = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    s.sort_by(|a, b| b.partial_cmp(a).unwrap_or(core::cmp::Ordering::Equal));
    Some(s)
}

/// 2-norm condition number; `INFINITY` if singular or non-finite.
pub fn cond3(m: &Mat3) -> f64 {
    match singular_values3(m) {
        Some(s) if s[2] > 0.0 && s[0].is_finite() => s[0] / s[2],
        _ => f64::INFINITY,
    }
}

/// Lower Cholesky factor `L` of a symmetric positive-definite matrix (`A = L·Lᵀ`), `None`
/// if not positive definite or the pivots are below `rel_tol · max diagonal`.
pub(crate) fn cholesky3(a: &Mat3, rel_tol: f64) -> Option<Matrix3<f64>> {
    if !a.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    let maxd = a[0][0].max(a[1][1]).max(a[2][2]);
    if maxd <= 0.0 {
        return None;
    }
    let sym = to_na(a).symmetric_part();
    let ch = nalgebra::Cholesky::new(sym)?;
    let l = ch.l();
    for k in 0..3 {
        let pivot = l[(k, k)] * l[(k, k)];
        if pivot.is_nan() || pivot <= rel_tol * maxd {
            return None;
        }
    }
    Some(l)
}

/// Solve `L x = v` for lower-triangular `L` (forward substitution).
pub(crate) fn forward_sub(l: &Matrix3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    let x0 = v[0] / l[(0, 0)];
    let x1 = (v[1] - l[(1, 0)] * x0) / l[(1, 1)];
    let x2 = (v[2] - l[(2, 0)] * x0 - l[(2, 1)] * x1) / l[(2, 2)];
    Vector3::new(x0, x1, x2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_roundtrip_and_condition() {
        let m = [[2.0, 0.5, 0.0], [0.1, 1.0, 0.3], [0.0, -0.2, 3.0]];
        let inv = inv3(&m).unwrap();
        let a = to_na(&m) * to_na(&inv);
        assert!((a - Matrix3::identity()).norm() < 1e-14);
        assert_eq!(from_na(&to_na(&m)), m);
        let d = [[4.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.5]];
        assert!((cond3(&d) - 8.0).abs() < 1e-12);
        assert_eq!(cond3(&[[f64::NAN; 3]; 3]), f64::INFINITY);
        assert!(inv3(&[[0.0; 3]; 3]).is_none());
    }

    #[test]
    fn cholesky_rejects_singular() {
        let a = [[4.0, 2.0, 0.0], [2.0, 3.0, 0.0], [0.0, 0.0, 1.0]];
        let l = cholesky3(&a, 1e-12).unwrap();
        assert!((l * l.transpose() - to_na(&a)).norm() < 1e-12);
        let x = forward_sub(&l, &Vector3::new(1.0, 2.0, 3.0));
        assert!((l * x - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        let s = [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(cholesky3(&s, 1e-12).is_none());
    }
}
