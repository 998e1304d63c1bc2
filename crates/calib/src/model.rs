//! The sensor model and the correction stage a node's firmware runs.
//!
//! Model (seed paper (5)): `measured = M(T) · true + b(T) (+ noise)`, with the temperature
//! terms `M(T) = M0 + (T − T0)·Mt` and `b(T) = b0 + (T − T0)·bt`. Correction (paper (12)):
//! `true ≈ M(T)⁻¹ · (measured − b(T))`. Matrices are row-major: `m[i][j]` multiplies
//! `true[j]` into `measured[i]`.
//!
//! Everything here is `no_std`, allocation-free and panic-free for any input: singular or
//! non-finite parameters give a [`CorrectionError`], never a NaN output.

use crate::linalg::{cond3, det3, inv3, mat_vec3, Mat3, Vec3};

/// Errors of the correction stage.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CorrectionError {
    /// The misalignment matrix (at the requested temperature) has no usable inverse.
    #[error("misalignment matrix is singular (condition number {condition_number:e})")]
    SingularMatrix {
        /// 2-norm condition number of the offending matrix (may be infinite).
        condition_number: f64,
    },
    /// A parameter, the measurement or the temperature is NaN or infinite.
    #[error("non-finite {what}")]
    NonFinite {
        /// Which input was not finite.
        what: &'static str,
    },
    /// The matrix is invertible but worse conditioned than the caller's limit.
    #[error(
        "misalignment matrix condition number {condition_number:.3e} exceeds limit {limit:.3e}"
    )]
    IllConditioned {
        /// 2-norm condition number of `M`.
        condition_number: f64,
        /// The limit it was checked against.
        limit: f64,
    },
}

/// Matrices whose 2-norm condition number exceeds this are treated as singular by
/// [`TriadParams::validate`]; [`Corrector::new`] and [`TriadParams::correct`] refuse
/// matrices whose Hadamard ratio `|det M| / Π|row_i|` is below its inverse.
pub const SINGULAR_CONDITION: f64 = 1e12;

/// Calibration parameters of one triad (accelerometer or gyroscope), temperature-aware.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TriadParams {
    /// `M0`, row-major.
    pub m: Mat3,
    /// `b0`, in the triad's units (m/s² or deg/s).
    pub b: Vec3,
    /// `Mt`: change of `M` per °C.
    pub m_per_c: Mat3,
    /// `bt`: change of `b` per °C (units per °C).
    pub b_per_c: Vec3,
    /// `T0`, °C: temperature at which `M = M0` and `b = b0`.
    pub ref_temp_c: f64,
}

impl TriadParams {
    /// Identity calibration: `M = I`, `b = 0`, no temperature terms.
    pub const IDENTITY: TriadParams = TriadParams {
        m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        b: [0.0; 3],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.0; 3],
        ref_temp_c: 25.0,
    };

    /// Constant (temperature-independent) parameters.
    pub fn constant(m: Mat3, b: Vec3) -> Self {
        TriadParams {
            m,
            b,
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 25.0,
        }
    }

    /// True if both temperature terms are exactly zero.
    pub fn is_constant(&self) -> bool {
        self.m_per_c.iter().flatten().all(|v| *v == 0.0) && self.b_per_c.iter().all(|v| *v == 0.0)
    }

    /// `M(T)` and `b(T)` at temperature `temp_c`.
    pub fn at_temperature(&self, temp_c: f64) -> (Mat3, Vec3) {
        let dt = temp_c - self.ref_temp_c;
        let mut m = self.m;
        let mut b = self.b;
        for i in 0..3 {
            b[i] += dt * self.b_per_c[i];
            for j in 0..3 {
                m[i][j] += dt * self.m_per_c[i][j];
            }
        }
        (m, b)
    }

    /// Forward model: what the sensor reads for `truth` at `temp_c` (noise-free).
    pub fn predict(&self, truth: Vec3, temp_c: f64) -> Vec3 {
        let (m, b) = self.at_temperature(temp_c);
        let mt = mat_vec3(&m, &truth);
        [mt[0] + b[0], mt[1] + b[1], mt[2] + b[2]]
    }

    /// Correction: `M(T)⁻¹ · (measured − b(T))`.
    pub fn correct(&self, measured: Vec3, temp_c: f64) -> Result<Vec3, CorrectionError> {
        if !temp_c.is_finite() {
            return Err(CorrectionError::NonFinite {
                what: "temperature",
            });
        }
        let (m, b) = self.at_temperature(temp_c);
        Corrector::new(m, b)?.apply(measured)
    }

    /// All parameters finite?
    pub fn is_finite(&self) -> bool {
        self.m.iter().flatten().all(|v| v.is_finite())
            && self.b.iter().all(|v| v.is_finite())
            && self.m_per_c.iter().flatten().all(|v| v.is_finite())
            && self.b_per_c.iter().all(|v| v.is_finite())
            && self.ref_temp_c.is_finite()
    }

    /// 2-norm condition number of `M0`.
    pub fn condition_number(&self) -> f64 {
        condition_number(&self.m)
    }

    /// Validation of a received parameter set: finite, and `M0` invertible with a condition
    /// number below `max_condition` (the limit is policy: `borelink-params` owns it).
    pub fn validate(&self, max_condition: f64) -> Result<(), CorrectionError> {
        if !self.is_finite() {
            return Err(CorrectionError::NonFinite { what: "parameter" });
        }
        let c = self.condition_number();
        if !c.is_finite() || c > SINGULAR_CONDITION {
            return Err(CorrectionError::SingularMatrix {
                condition_number: c,
            });
        }
        if c > max_condition {
            return Err(CorrectionError::IllConditioned {
                condition_number: c,
                limit: max_condition,
            });
        }
        Ok(())
    }
}

/// 2-norm condition number `σmax/σmin` of a 3×3 matrix; `f64::INFINITY` when singular or
/// non-finite.
pub fn condition_number(m: &Mat3) -> f64 {
    cond3(m)
}

/// Precomputed correction for constant parameters: holds `M⁻¹` and `b`, so each sample
/// costs one 3×3 multiply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrector {
    m_inv: Mat3,
    b: Vec3,
}

impl Corrector {
    /// Inverts `m`; refuses singular (Hadamard ratio below `1/SINGULAR_CONDITION`) or
    /// non-finite input.
    pub fn new(m: Mat3, b: Vec3) -> Result<Self, CorrectionError> {
        if !m.iter().flatten().all(|v| v.is_finite()) || !b.iter().all(|v| v.is_finite()) {
            return Err(CorrectionError::NonFinite { what: "parameter" });
        }
        // Cheap singularity test (no SVD, so correcting at a new temperature stays fast):
        // the Hadamard ratio |det M| / (|row0|·|row1|·|row2|) is 1 for orthogonal rows and
        // 0 for singular M; below 1/SINGULAR_CONDITION the matrix counts as singular.
        let norms: f64 = m
            .iter()
            .map(|r| libm::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]))
            .product();
        let d = det3(&m);
        let singular = || CorrectionError::SingularMatrix {
            condition_number: cond3(&m),
        };
        if norms.is_nan() || norms <= 0.0 || libm::fabs(d) < norms / SINGULAR_CONDITION {
            return Err(singular());
        }
        let m_inv = inv3(&m).ok_or_else(singular)?;
        Ok(Corrector { m_inv, b })
    }

    /// Corrector for constant `params` (temperature terms ignored: evaluated at `T0`).
    pub fn from_params(params: &TriadParams) -> Result<Self, CorrectionError> {
        Corrector::new(params.m, params.b)
    }

    /// `M⁻¹ · (measured − b)`.
    pub fn apply(&self, measured: Vec3) -> Result<Vec3, CorrectionError> {
        if !measured.iter().all(|v| v.is_finite()) {
            return Err(CorrectionError::NonFinite {
                what: "measurement",
            });
        }
        let d = [
            measured[0] - self.b[0],
            measured[1] - self.b[1],
            measured[2] - self.b[2],
        ];
        Ok(mat_vec3(&self.m_inv, &d))
    }

    /// The precomputed inverse `M⁻¹`.
    pub fn m_inv(&self) -> &Mat3 {
        &self.m_inv
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TriadParams {
        TriadParams {
            m: [
                [0.98, 0.02, -0.01],
                [-0.015, 1.03, 0.005],
                [0.01, 0.0, 0.97],
            ],
            b: [0.1, -0.2, 0.05],
            m_per_c: [[1e-4, 0.0, 0.0], [0.0, -2e-4, 0.0], [0.0, 0.0, 5e-5]],
            b_per_c: [0.003, -0.001, 0.002],
            ref_temp_c: 25.0,
        }
    }

    #[test]
    fn correct_inverts_predict_across_temperature() {
        let p = sample();
        for &t in &[-10.0, 25.0, 60.0, 125.0] {
            let truth = [0.3, -9.5, 2.0];
            let meas = p.predict(truth, t);
            let back = p.correct(meas, t).unwrap();
            for k in 0..3 {
                assert!((back[k] - truth[k]).abs() < 1e-12, "t={t} k={k}");
            }
        }
    }

    #[test]
    fn corrector_matches_params_at_reference() {
        let p = sample();
        let c = Corrector::from_params(&p).unwrap();
        let meas = [1.0, 2.0, 3.0];
        let a = c.apply(meas).unwrap();
        let b = p.correct(meas, p.ref_temp_c).unwrap();
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-14);
        }
    }

    #[test]
    fn singular_and_nonfinite_are_refused() {
        let sing = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]];
        assert!(matches!(
            Corrector::new(sing, [0.0; 3]),
            Err(CorrectionError::SingularMatrix { .. })
        ));
        assert!(matches!(
            Corrector::new([[0.0; 3]; 3], [0.0; 3]),
            Err(CorrectionError::SingularMatrix { .. })
        ));
        let mut p = sample();
        p.m[1][1] = f64::NAN;
        assert!(matches!(
            p.correct([0.0; 3], 25.0),
            Err(CorrectionError::NonFinite { .. })
        ));
        let c = Corrector::from_params(&sample()).unwrap();
        assert!(c.apply([f64::INFINITY, 0.0, 0.0]).is_err());
        assert!(sample().correct([0.0; 3], f64::NAN).is_err());
        // Temperature terms that make M(T) singular at some T.
        let mut q = TriadParams::constant(
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0; 3],
        );
        q.m_per_c[2][2] = -0.01;
        assert!(q.correct([0.0, 0.0, 1.0], 125.0).is_err());
        assert!(q.correct([0.0, 0.0, 1.0], 30.0).is_ok());
    }

    #[test]
    fn validate_uses_the_condition_limit() {
        let limit = 100.0;
        let p = sample();
        assert!(p.condition_number() < 1.2);
        assert!(p.validate(limit).is_ok());
        let mut q = p;
        q.m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-3]];
        assert!((q.condition_number() - 1e3).abs() < 1e-6);
        assert!(matches!(
            q.validate(limit),
            Err(CorrectionError::IllConditioned { .. })
        ));
        assert!(q.validate(1e4).is_ok());
    }
}
