//! The scaffolding every borelink TOML config file shares (node and gateway daemons, sensors,
//! links, simulator scenarios): reading a file and parsing it with the file's path in every
//! error ([`FileError`], [`load_toml`]), and the range checks of values that parsed but are
//! unusable ([`Invalid`] and [`check`]). Each config keeps its own error type and wording
//! around these (which key, which file); only the scaffolding lives here.
//!
//! A leaf crate (std; serde and toml behind the default `toml` feature): every crate that
//! reads or checks config may depend on it; the sensor and link crates use only the checks.
#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};

#[cfg(feature = "toml")]
use serde::de::DeserializeOwned;

/// A config file that cannot be read or does not parse; both name the file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid TOML for the config (toml's message: line, column, key).
    #[error("{path}: {message}")]
    Parse {
        /// The file (or a placeholder such as `<config>` for text without a file).
        path: PathBuf,
        /// What toml said, without its trailing newline.
        message: String,
    },
}

impl FileError {
    /// The file the error names.
    pub fn path(&self) -> &Path {
        match self {
            FileError::Read { path, .. } | FileError::Parse { path, .. } => path,
        }
    }
}

/// Reads a config file as text.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|source| FileError::Read {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(feature = "toml")]
/// Parses TOML text into `T`; `path` only names the source in the error.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| FileError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}

#[cfg(feature = "toml")]
/// Reads and parses a TOML file into `T` ([`read_text`] then [`parse_toml`]).
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T, FileError> {
    parse_toml(&read_text(path)?, path)
}

/// A value that parsed but cannot be used: its dotted key and why (`reason` reads after the
/// key: "`protocol.beacon_interval_s` must be ..." is `"{key} {reason}"`).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{key} {reason}")]
pub struct Invalid {
    /// Dotted key, e.g. `protocol.push_deadline_s` or `sensor[0].rate_hz`.
    pub key: String,
    /// What is wrong, e.g. `must be > 0, got -1`.
    pub reason: String,
}

impl Invalid {
    /// An invalid `key` for `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Invalid {
        Invalid {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

/// Range checks with one wording for all configs; each returns an [`Invalid`] naming `key`.
pub mod check {
    use std::time::Duration;

    use super::Invalid;

    /// A duration in seconds: finite, in `(0, max]`.
    pub fn seconds(key: &str, v: f64, max: f64) -> Result<Duration, Invalid> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(Duration::from_secs_f64(v))
        } else {
            Err(Invalid::new(
                key,
                format!("must be a number of seconds in (0, {max}], got {v}"),
            ))
        }
    }

    /// A duration in seconds: finite, in `[min, max]` (`min > 0`: a timer below it cannot
    /// work).
    pub fn seconds_between(key: &str, v: f64, min: f64, max: f64) -> Result<Duration, Invalid> {
        if v.is_finite() && v >= min && v > 0.0 && v <= max {
            Ok(Duration::from_secs_f64(v))
        } else {
            Err(Invalid::new(
                key,
                format!("must be a number of seconds in [{min}, {max}], got {v}"),
            ))
        }
    }

    /// A size that must be at least `min` when given (`None`: the default applies).
    pub fn at_least(key: &str, v: Option<usize>, min: usize, unit: &str) -> Result<(), Invalid> {
        match v {
            Some(x) if x < min => Err(Invalid::new(
                key,
                format!("must be at least {min} {unit}, got {x}"),
            )),
            _ => Ok(()),
        }
    }

    /// A probability: in `[0, 1]` (NaN is not).
    pub fn probability(key: &str, v: f64) -> Result<(), Invalid> {
        if (0.0..=1.0).contains(&v) {
            Ok(())
        } else {
            Err(Invalid::new(key, format!("must be in [0, 1], got {v}")))
        }
    }

    /// A finite number `>= 0`.
    pub fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(Invalid::new(
                key,
                format!("must be a finite number >= 0, got {v}"),
            ))
        }
    }

    /// A finite number `> 0`.
    pub fn positive(key: &str, v: f64) -> Result<(), Invalid> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(Invalid::new(key, format!("must be > 0, got {v}")))
        }
    }

    /// A count that must not be zero when given (`None`: the default applies).
    pub fn nonzero<T: Default + PartialEq>(key: &str, v: Option<T>) -> Result<(), Invalid> {
        if v == Some(T::default()) {
            Err(Invalid::new(key, "must be > 0"))
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(feature = "toml")]
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        #[allow(dead_code)]
        a: u32,
    }

    #[cfg(feature = "toml")]
    #[test]
    fn file_errors_name_the_file_and_the_key() {
        let e = load_toml::<Cfg>(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(matches!(e, FileError::Read { .. }));
        assert!(e.to_string().starts_with("/nonexistent/x.toml: "), "{e}");
        let e = parse_toml::<Cfg>("a = 1\nb = 2\n", Path::new("c.toml")).unwrap_err();
        let s = e.to_string();
        assert!(s.starts_with("c.toml: ") && s.contains('b'), "{s}");
        assert!(!s.ends_with('\n'), "{s:?}");
        assert_eq!(e.path(), Path::new("c.toml"));
        assert_eq!(parse_toml::<Cfg>("a = 3", Path::new("c")).unwrap().a, 3);
    }

    #[test]
    fn checks_bound_their_ranges_and_name_the_key() {
        assert_eq!(
            check::seconds("t", 1.5, 10.0).unwrap(),
            std::time::Duration::from_millis(1500)
        );
        for bad in [0.0, -1.0, 11.0, f64::NAN, f64::INFINITY] {
            let e = check::seconds("p.t", bad, 10.0).unwrap_err();
            assert_eq!(e.key, "p.t");
            assert!(e.to_string().starts_with("p.t must be"), "{e}");
        }
        assert!(check::seconds_between("t", 0.01, 0.01, 10.0).is_ok());
        for bad in [1e-12, 0.0099, 0.0, 10.5, f64::NAN] {
            let e = check::seconds_between("p.b", bad, 0.01, 10.0).unwrap_err();
            assert_eq!(e.key, "p.b");
            assert!(e.to_string().contains("[0.01, 10]"), "{e}");
        }
        assert!(check::at_least("q", None, 768, "bytes").is_ok());
        assert!(check::at_least("q", Some(768), 768, "bytes").is_ok());
        assert_eq!(
            check::at_least("q", Some(1), 768, "bytes")
                .unwrap_err()
                .to_string(),
            "q must be at least 768 bytes, got 1"
        );
        assert!(check::probability("p", 1.0).is_ok() && check::probability("p", 0.0).is_ok());
        assert!(
            check::probability("p", 1.01).is_err() && check::probability("p", f64::NAN).is_err()
        );
        assert!(check::non_negative("x", 0.0).is_ok());
        assert!(
            check::non_negative("x", -0.1).is_err() && check::non_negative("x", f64::NAN).is_err()
        );
        assert!(check::positive("x", 0.1).is_ok() && check::positive("x", 0.0).is_err());
        assert!(
            check::nonzero::<u32>("n", None).is_ok() && check::nonzero("n", Some(3u32)).is_ok()
        );
        assert_eq!(
            check::nonzero("n", Some(0u32)).unwrap_err().to_string(),
            "n must be > 0"
        );
    }
}
