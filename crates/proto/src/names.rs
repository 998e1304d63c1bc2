//! Stable names of the wire enums that leave the program: in SQLite, JSON, Prometheus labels,
//! command lines and simulator reports. A name is written here once, by hand, never derived
//! from `Debug`, so renaming a variant cannot silently rename a column value or a metric label.

use crate::message::{CommandOutcome, RejectReason, SampleKind, Triad};
use core::fmt;
use core::str::FromStr;

impl Triad {
    /// Both triads, in index order.
    pub const ALL: [Triad; 2] = [Triad::Accel, Triad::Gyro];

    /// `"accel"` or `"gyro"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Triad::Accel => "accel",
            Triad::Gyro => "gyro",
        }
    }

    /// 0 for the accelerometer, 1 for the gyroscope (array index of per-triad tables).
    pub const fn index(self) -> usize {
        match self {
            Triad::Accel => 0,
            Triad::Gyro => 1,
        }
    }
}

impl fmt::Display for Triad {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A triad name that is neither `accel` nor `gyro`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownTriad;

impl fmt::Display for UnknownTriad {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("expected \"accel\" or \"gyro\"")
    }
}

impl core::error::Error for UnknownTriad {}

impl FromStr for Triad {
    type Err = UnknownTriad;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "accel" => Ok(Triad::Accel),
            "gyro" => Ok(Triad::Gyro),
            _ => Err(UnknownTriad),
        }
    }
}

impl RejectReason {
    /// Every reason, in declaration (wire) order.
    pub const ALL: [RejectReason; 12] = [
        RejectReason::BadSignature,
        RejectReason::UnknownKey,
        RejectReason::StaleVersion,
        RejectReason::WrongTarget,
        RejectReason::UnknownSensor,
        RejectReason::NonFinite,
        RejectReason::Singular,
        RejectReason::IllConditioned,
        RejectReason::StorageFailed,
        RejectReason::Malformed,
        RejectReason::Implausible,
        RejectReason::VersionOutOfRange,
    ];

    /// The reason's stable snake_case name (`"ill_conditioned"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            RejectReason::BadSignature => "bad_signature",
            RejectReason::UnknownKey => "unknown_key",
            RejectReason::StaleVersion => "stale_version",
            RejectReason::WrongTarget => "wrong_target",
            RejectReason::UnknownSensor => "unknown_sensor",
            RejectReason::NonFinite => "non_finite",
            RejectReason::Singular => "singular",
            RejectReason::IllConditioned => "ill_conditioned",
            RejectReason::StorageFailed => "storage_failed",
            RejectReason::Malformed => "malformed",
            RejectReason::Implausible => "implausible",
            RejectReason::VersionOutOfRange => "version_out_of_range",
        }
    }

    /// The reason named `name` (the inverse of [`RejectReason::as_str`]).
    pub fn from_name(name: &str) -> Option<RejectReason> {
        RejectReason::ALL.into_iter().find(|r| r.as_str() == name)
    }
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl SampleKind {
    /// Both kinds, in declaration (wire) order.
    pub const ALL: [SampleKind; 2] = [SampleKind::Raw, SampleKind::Corrected];

    /// `"raw"` or `"corrected"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            SampleKind::Raw => "raw",
            SampleKind::Corrected => "corrected",
        }
    }

    /// The kind named `name` (the inverse of [`SampleKind::as_str`]).
    pub fn from_name(name: &str) -> Option<SampleKind> {
        SampleKind::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

impl fmt::Display for SampleKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl CommandOutcome {
    /// Name of an applied command.
    pub const APPLIED: &'static str = "applied";
    /// Name of a refused command.
    pub const REJECTED: &'static str = "rejected";

    /// `"applied"` or `"rejected"` (the reason has its own name).
    pub const fn as_str(self) -> &'static str {
        match self {
            CommandOutcome::Applied => CommandOutcome::APPLIED,
            CommandOutcome::Rejected(_) => CommandOutcome::REJECTED,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triad_names_round_trip() {
        for t in Triad::ALL {
            assert_eq!(t.as_str().parse::<Triad>(), Ok(t));
            assert_eq!(Triad::ALL[t.index()], t);
        }
        assert_eq!("Accel".parse::<Triad>(), Err(UnknownTriad));
    }

    #[test]
    fn triad_json_is_lowercase_and_reads_the_old_names() {
        assert_eq!(serde_json::to_string(&Triad::Gyro).unwrap(), "\"gyro\"");
        assert_eq!(
            serde_json::from_str::<Triad>("\"accel\"").unwrap(),
            Triad::Accel
        );
        assert_eq!(
            serde_json::from_str::<Triad>("\"Accel\"").unwrap(),
            Triad::Accel
        );
        assert_eq!(
            serde_json::from_str::<Triad>("\"Gyro\"").unwrap(),
            Triad::Gyro
        );
    }

    #[test]
    fn reject_reason_names_are_unique_and_round_trip() {
        for (i, r) in RejectReason::ALL.into_iter().enumerate() {
            assert_eq!(RejectReason::from_name(r.as_str()), Some(r));
            for other in &RejectReason::ALL[i + 1..] {
                assert_ne!(r.as_str(), other.as_str());
            }
        }
        assert_eq!(RejectReason::IllConditioned.as_str(), "ill_conditioned");
        assert_eq!(
            RejectReason::VersionOutOfRange.as_str(),
            "version_out_of_range"
        );
    }

    #[test]
    fn sample_kind_names_round_trip() {
        for k in SampleKind::ALL {
            assert_eq!(SampleKind::from_name(k.as_str()), Some(k));
        }
        assert_eq!(SampleKind::Corrected.as_str(), "corrected");
        assert_eq!(SampleKind::from_name("Raw"), None);
        assert_eq!(
            CommandOutcome::Rejected(RejectReason::StaleVersion).as_str(),
            "rejected"
        );
    }
}
