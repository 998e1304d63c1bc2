//! The parameter-set file (`format = "borelink-params/1"`): what `borelink solve --output`
//! writes, `borelink push` sends and a node persists.
//!
//! [`ParamFile`] is a plain serde type (usable without std); with the `std` feature it also
//! reads and writes TOML. [`ParamFile::validate`] is the check a node runs before applying a
//! set: the right format tag, finite numbers, and `M` invertible with a condition number
//! below a limit.

use alloc::string::String;

use crate::linalg::{Mat3, Vec3};
use crate::model::{CorrectionError, TriadParams};

/// The only format tag this version reads and writes.
pub const PARAM_FORMAT: &str = "borelink-params/1";

/// Which triad a parameter set calibrates: the project's one `Triad` type (`borelink-proto`),
/// written `triad = "accel"` / `"gyro"` as before.
pub use borelink_proto::Triad;

/// Where a parameter set came from (informational; not used by the correction).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Input file or capture the fit came from.
    #[serde(default)]
    pub source: Option<String>,
    /// RMS of the station residuals, measurement units.
    #[serde(default)]
    pub residual_rms: Option<f64>,
    /// Condition number of the fit's design.
    #[serde(default)]
    pub condition_number: Option<f64>,
    /// Degrees of freedom of the fit.
    #[serde(default)]
    pub dof: Option<u64>,
    /// Creation time, RFC 3339 UTC.
    #[serde(default)]
    pub created: Option<String>,
}

/// A parameter-set file. Matrices are row-major (`m[i][j]` multiplies `true[j]` into
/// `measured[i]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamFile {
    /// Must be [`PARAM_FORMAT`].
    pub format: String,
    /// Optional triad tag (push can also give it on the command line).
    #[serde(default)]
    pub triad: Option<Triad>,
    /// `M0`.
    pub m: Mat3,
    /// `b0`.
    pub b: Vec3,
    /// `Mt`, per °C (default zero).
    #[serde(default)]
    pub m_per_c: Mat3,
    /// `bt`, per °C (default zero).
    #[serde(default)]
    pub b_per_c: Vec3,
    /// `T0`, °C (default 25).
    #[serde(default = "default_ref_temp")]
    pub ref_temp_c: f64,
    /// Provenance, informational.
    #[serde(default)]
    pub provenance: Option<Provenance>,
}

fn default_ref_temp() -> f64 {
    TriadParams::IDENTITY.ref_temp_c
}

/// Why a parameter file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamFileError {
    /// Wrong or unknown `format` tag.
    #[error("unsupported format '{found}' (expected '{PARAM_FORMAT}')")]
    Format {
        /// The tag found.
        found: String,
    },
    /// The parameters are not usable.
    #[error("invalid parameters: {0}")]
    Invalid(#[from] CorrectionError),
    /// TOML syntax or schema error.
    #[cfg(feature = "std")]
    #[error("parameter file: {0}")]
    Toml(String),
}

impl ParamFile {
    /// A file for `params`.
    pub fn new(triad: Option<Triad>, params: &TriadParams, provenance: Option<Provenance>) -> Self {
        ParamFile {
            format: String::from(PARAM_FORMAT),
            triad,
            m: params.m,
            b: params.b,
            m_per_c: params.m_per_c,
            b_per_c: params.b_per_c,
            ref_temp_c: params.ref_temp_c,
            provenance,
        }
    }

    /// The parameters, unchecked.
    pub fn params(&self) -> TriadParams {
        TriadParams {
            m: self.m,
            b: self.b,
            m_per_c: self.m_per_c,
            b_per_c: self.b_per_c,
            ref_temp_c: self.ref_temp_c,
        }
    }

    /// Check the format tag, finiteness and the condition number of `M0` against
    /// `max_condition` (policy is `borelink-params`'s); returns the
    /// parameters ready for the correction stage.
    pub fn validate(&self, max_condition: f64) -> Result<TriadParams, ParamFileError> {
        if self.format != PARAM_FORMAT {
            return Err(ParamFileError::Format {
                found: self.format.clone(),
            });
        }
        let p = self.params();
        p.validate(max_condition)?;
        Ok(p)
    }

    /// Parse TOML (no validation beyond the schema; call [`ParamFile::validate`]).
    #[cfg(feature = "std")]
    pub fn from_toml_str(s: &str) -> Result<Self, ParamFileError> {
        toml::from_str(s).map_err(|e| ParamFileError::Toml(e.to_string()))
    }

    /// Serialise to TOML.
    #[cfg(feature = "std")]
    pub fn to_toml_string(&self) -> Result<String, ParamFileError> {
        toml::to_string(self).map_err(|e| ParamFileError::Toml(e.to_string()))
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    /// A limit for the round-trip tests (the policy default lives in `borelink-params`).
    const DEFAULT_MAX_CONDITION: f64 = 1e3;

    fn file() -> ParamFile {
        let mut p = TriadParams::constant(
            [[0.99, 0.01, 0.0], [-0.01, 1.01, 0.002], [0.0, 0.003, 0.98]],
            [0.05, -0.1, 0.2],
        );
        p.b_per_c = [1e-3, 0.0, -2e-3];
        ParamFile::new(
            Some(Triad::Accel),
            &p,
            Some(Provenance {
                source: Some("x.csv".into()),
                residual_rms: Some(0.01),
                condition_number: Some(3.0),
                dof: Some(15),
                created: Some("2026-01-01T00:00:00Z".into()),
            }),
        )
    }

    #[test]
    fn toml_roundtrip() {
        let f = file();
        let s = f.to_toml_string().unwrap();
        assert!(s.contains("format = \"borelink-params/1\""), "{s}");
        assert!(s.contains("triad = \"accel\""), "{s}");
        let back = ParamFile::from_toml_str(&s).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.validate(DEFAULT_MAX_CONDITION).unwrap(), f.params());
        // The gyro tag the same way; the file's triad is the project's one Triad type.
        let mut g = f;
        g.triad = Some(borelink_proto::Triad::Gyro);
        let s = g.to_toml_string().unwrap();
        assert!(s.contains("triad = \"gyro\""), "{s}");
        assert_eq!(
            ParamFile::from_toml_str(&s).unwrap().triad,
            Some(Triad::Gyro)
        );
    }

    #[test]
    fn minimal_file_gets_defaults() {
        let s =
            "format = \"borelink-params/1\"\nm = [[1,0,0],[0,1,0],[0,0,1]]\nb = [0.1, 0.2, 0.3]\n";
        // Integers are accepted where floats are expected.
        let f = ParamFile::from_toml_str(s).unwrap();
        assert_eq!(f.m[2][2], 1.0);
        let s = "format = \"borelink-params/1\"\nm = [[1.0,0.0,0.0],[0.0,1.0,0.0],[0.0,0.0,1.0]]\nb = [0.1, 0.2, 0.3]\n";
        let f = ParamFile::from_toml_str(s).unwrap();
        assert_eq!(f.triad, None);
        assert_eq!(f.ref_temp_c, 25.0);
        assert!(f.params().is_constant());
        assert!(f.validate(DEFAULT_MAX_CONDITION).is_ok());
    }

    #[test]
    fn bad_files_are_refused() {
        let mut f = file();
        f.format = "borelink-params/2".into();
        assert!(matches!(
            f.validate(DEFAULT_MAX_CONDITION),
            Err(ParamFileError::Format { .. })
        ));
        let mut f = file();
        f.m = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(matches!(
            f.validate(DEFAULT_MAX_CONDITION),
            Err(ParamFileError::Invalid(
                CorrectionError::SingularMatrix { .. }
            ))
        ));
        assert!(ParamFile::from_toml_str("format = 3").is_err());
        assert!(ParamFile::from_toml_str("").is_err());
        let s = file().to_toml_string().unwrap() + "\nunknown = 1\n";
        assert!(ParamFile::from_toml_str(&s).is_err());
        let s = file()
            .to_toml_string()
            .unwrap()
            .replace("triad = \"accel\"", "triad = \"mag\"");
        assert!(ParamFile::from_toml_str(&s).is_err());
    }
}
