//! The rule book: whether a parameter set is accepted, and why not.
//!
//! A node runs [`Validator::check`]; the checks run in this order and the first failure is
//! the [`RejectReason`] in its ack:
//! 1. key id is the gateway key's (`unknown_key`), the signature verifies (`bad_signature`);
//! 2. [`check_target`]: the set targets this node (`wrong_target`) and a sensor it has
//!    (`unknown_sensor`);
//! 3. version: at most [`MAX_VERSION`] ([`check_version`], `version_out_of_range`); an exact
//!    re-delivery of the active set (same version, same digest) is
//!    [`Verdict::AlreadyActive`]; otherwise the version must be strictly greater than the
//!    active one (`stale_version`);
//! 4. [`check_values`]: every value finite (`non_finite`), `M0` invertible (`singular`), its
//!    2-norm condition number at most the node's limit (`ill_conditioned`), and plausible
//!    (`implausible`, below).
//!
//! A command ([`Validator::check_command`]) passes the same rules 1 and 2 (key, signature
//! over the command's own canonical bytes, target, the sensor it names) and then its
//! sequence number must be at most [`MAX_VERSION`] (`version_out_of_range`) and strictly
//! greater than the last one the node accepted (`stale_version`: a replay, or an old
//! command). It carries no values to check.
//!
//! The gateway runs 2 (sensor count when the node reported one), [`check_version`] and 4 with
//! the node's reported [`NodeLimits`] before it signs anything; which version comes next is
//! its own (the highest it knows + 1).
//!
//! # Plausibility
//!
//! `M` is a MEMS triad's scale and cross-axis errors (a few %) possibly times a mounting
//! rotation (singular values 1), so its singular values are close to 1. A set is implausible
//! unless, for every temperature `T` in [`TEMP_SPAN_MIN_C`]..=[`TEMP_SPAN_MAX_C`]:
//! - every singular value of `M(T) = M0 + (T − T0)·Mt` lies in
//!   [`MIN_SINGULAR_VALUE`]..=[`MAX_SINGULAR_VALUE`] (0.5..2: a factor of 2 either way is ten
//!   times any real scale error, and still refuses a unit mix-up — g for m/s² is ×9.8, rad for
//!   deg ×57 — and a vanishing `M` such as `1e-30·I`, whose condition number is a perfect 1);
//! - every `|b_i(T)|` of `b(T) = b0 + (T − T0)·bt` is at most [`max_bias`] of the triad: the
//!   widest full scale the wire quantisation was sized for (±16 g ≈ 160 m/s², ±2000 deg/s,
//!   half of what `borelink_proto::quant` carries). A bias beyond full scale leaves nothing
//!   of the measurement.
//!
//! The bound over the span is rigorous and cheap (one SVD): by Weyl's inequality each
//! singular value of `M(T)` is within `‖M(T) − M0‖₂ ≤ ΔT·‖Mt‖_F` of that of `M0`, with
//! `ΔT = max |T − T0|` over the span. So an accepted set's `M(T)` is invertible over the whole
//! span (the correction stage's fallback only runs outside it).

use borelink_calib::linalg::singular_values3;
use borelink_calib::model::{CorrectionError, TriadParams};
use borelink_proto::quant::{ACCEL, GYRO};
use borelink_proto::{
    NodeCommand, NodeId, ParamBody, ParamSet, RejectReason, SignedCommand, Triad,
};

use crate::digest::{digest, verify, verify_command, VerifyError, VerifyingKey, KEY_ID_LEN};

/// Largest version of a parameter set (and seq of a command) any party accepts: SQLite's
/// largest signed 64-bit integer, so every version a node applies can be stored by the
/// gateway as it is (no wrap to a negative number), and `version + 1` never overflows a `u64`.
pub const MAX_VERSION: u64 = i64::MAX as u64;

/// Default limit on the 2-norm condition number of a pushed `M0` (a node's
/// `max_condition_number` when its config names none; what the gateway assumes for a node it
/// has no status from).
pub const DEFAULT_MAX_CONDITION_NUMBER: f64 = 1e3;

/// Smallest accepted singular value of `M(T)` over the temperature span.
pub const MIN_SINGULAR_VALUE: f64 = 0.5;
/// Largest accepted singular value of `M(T)` over the temperature span.
pub const MAX_SINGULAR_VALUE: f64 = 2.0;

/// Lower end of the temperature span the plausibility bound covers, °C (MEMS parts are rated
/// from −40 °C).
pub const TEMP_SPAN_MIN_C: f64 = -40.0;
/// Upper end of the temperature span the plausibility bound covers, °C (high-temperature
/// downhole MEMS parts are rated to 150 °C).
pub const TEMP_SPAN_MAX_C: f64 = 150.0;

/// Largest accepted `|b_i(T)|` of a triad, in its units (m/s², deg/s): half of what the wire
/// quantisation carries, i.e. ±160 m/s² (≈ 16.3 g) and ±2000 deg/s.
pub fn max_bias(triad: Triad) -> f64 {
    match triad {
        Triad::Accel => ACCEL.max_value() / 2.0,
        Triad::Gyro => GYRO.max_value() / 2.0,
    }
}

/// The limits of one node that the gateway must check against: reported in every
/// `NodeStatus` (`max_condition_number`), configured on the node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeLimits {
    /// Largest accepted 2-norm condition number of `M0` (finite, ≥ 1).
    pub max_condition_number: f64,
}

impl Default for NodeLimits {
    fn default() -> Self {
        NodeLimits {
            max_condition_number: DEFAULT_MAX_CONDITION_NUMBER,
        }
    }
}

impl NodeLimits {
    /// Is `v` a usable condition-number limit (finite, at least 1)?
    pub fn valid_condition_limit(v: f64) -> bool {
        v.is_finite() && v >= 1.0
    }

    /// The limits to check a node against from what it reported (`None`: never heard). An
    /// unusable reported value (non-finite, below 1) counts as not reported: the default.
    pub fn reported(max_condition_number: Option<f64>) -> Self {
        match max_condition_number {
            Some(v) if Self::valid_condition_limit(v) => NodeLimits {
                max_condition_number: v,
            },
            _ => NodeLimits::default(),
        }
    }
}

/// Why a set is refused: one variant per check, with what was found. [`Refusal::reason`] is
/// the wire reason (several details map to one reason).
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// Signed by another key than the node's gateway key.
    #[error("signed by unknown key {found:02x?}")]
    UnknownKey {
        /// The body's key id.
        found: [u8; KEY_ID_LEN],
    },
    /// The signature does not verify.
    #[error("signature does not verify")]
    BadSignature,
    /// The set is for another node.
    #[error("the set targets node {target}, not node {node}")]
    WrongTarget {
        /// The body's target.
        target: NodeId,
        /// The node checking.
        node: NodeId,
    },
    /// The node has no such sensor.
    #[error("node has no sensor {sensor} (it has {count})")]
    UnknownSensor {
        /// The body's sensor.
        sensor: u8,
        /// How many sensors the node has.
        count: usize,
    },
    /// Not newer than the active set (or the same version with another body).
    #[error("version {version} is not above the active version {active} (or differs from it)")]
    StaleVersion {
        /// The body's version.
        version: u64,
        /// The active set's version.
        active: u64,
    },
    /// The version (or command seq) is above [`MAX_VERSION`].
    #[error("version {version} is above the largest accepted version {max}", max = MAX_VERSION)]
    VersionOutOfRange {
        /// The body's version (or seq).
        version: u64,
    },
    /// A value is NaN or infinite.
    #[error("non-finite {what}")]
    NonFinite {
        /// Which value.
        what: &'static str,
    },
    /// `M0` has no usable inverse.
    #[error("M0 is singular (condition number {condition_number:e})")]
    Singular {
        /// Its condition number (may be infinite).
        condition_number: f64,
    },
    /// `M0` is invertible but worse conditioned than the node accepts.
    #[error("M0 condition number {condition_number:.4e} exceeds the node's limit {limit}")]
    IllConditioned {
        /// Its condition number.
        condition_number: f64,
        /// The node's limit.
        limit: f64,
    },
    /// The singular values of `M(T)` may leave the plausible range over the span.
    #[error(
        "singular values of M(T) over {lo_t}..{hi_t} °C may reach {low:.4e}..{high:.4e}, outside {min}..{max}",
        lo_t = TEMP_SPAN_MIN_C, hi_t = TEMP_SPAN_MAX_C, min = MIN_SINGULAR_VALUE, max = MAX_SINGULAR_VALUE
    )]
    ImplausibleScale {
        /// Lower bound of the smallest singular value over the span.
        low: f64,
        /// Upper bound of the largest singular value over the span.
        high: f64,
    },
    /// A bias component may exceed the triad's range over the span.
    #[error(
        "|b[{axis}](T)| over {lo_t}..{hi_t} °C may reach {bound:.4e}, above the triad's range {limit}",
        lo_t = TEMP_SPAN_MIN_C, hi_t = TEMP_SPAN_MAX_C
    )]
    ImplausibleBias {
        /// Axis 0..3.
        axis: u8,
        /// Largest `|b_axis(T)|` over the span.
        bound: f64,
        /// [`max_bias`] of the triad.
        limit: f64,
    },
}

impl Refusal {
    /// The reason a node puts in its ack (and the gateway in its 422 answer).
    pub fn reason(&self) -> RejectReason {
        match self {
            Refusal::UnknownKey { .. } => RejectReason::UnknownKey,
            Refusal::BadSignature => RejectReason::BadSignature,
            Refusal::WrongTarget { .. } => RejectReason::WrongTarget,
            Refusal::UnknownSensor { .. } => RejectReason::UnknownSensor,
            Refusal::StaleVersion { .. } => RejectReason::StaleVersion,
            Refusal::VersionOutOfRange { .. } => RejectReason::VersionOutOfRange,
            Refusal::NonFinite { .. } => RejectReason::NonFinite,
            Refusal::Singular { .. } => RejectReason::Singular,
            Refusal::IllConditioned { .. } => RejectReason::IllConditioned,
            Refusal::ImplausibleScale { .. } | Refusal::ImplausibleBias { .. } => {
                RejectReason::Implausible
            }
        }
    }
}

impl From<VerifyError> for Refusal {
    fn from(e: VerifyError) -> Self {
        match e {
            VerifyError::UnknownKey { found } => Refusal::UnknownKey { found },
            VerifyError::BadSignature => Refusal::BadSignature,
        }
    }
}

/// What the node does with a set that passed validation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// A new set: persist it, apply it, ack `Applied`.
    Apply,
    /// The set already active, delivered again: ack `Applied` again, change nothing.
    AlreadyActive,
}

/// The parameters of a body in the correction stage's units (f64).
pub fn triad_params(body: &ParamBody) -> TriadParams {
    let m3 = |m: &[[f32; 3]; 3]| m.map(|row| row.map(f64::from));
    TriadParams {
        m: m3(&body.m),
        b: body.b.map(f64::from),
        m_per_c: m3(&body.m_per_c),
        b_per_c: body.b_per_c.map(f64::from),
        ref_temp_c: f64::from(body.ref_temp_c),
    }
}

/// Rule 2: the set is for `node` and, when the sensor count is known, for a sensor it has.
pub fn check_target(
    body: &ParamBody,
    node: NodeId,
    sensor_count: Option<usize>,
) -> Result<(), Refusal> {
    if body.target != node {
        return Err(Refusal::WrongTarget {
            target: body.target,
            node,
        });
    }
    if let Some(count) = sensor_count {
        if usize::from(body.sensor) >= count {
            return Err(Refusal::UnknownSensor {
                sensor: body.sensor,
                count,
            });
        }
    }
    Ok(())
}

/// Part of rule 3: `version` (a set's version, a command's seq) is at most [`MAX_VERSION`].
pub fn check_version(version: u64) -> Result<(), Refusal> {
    if version > MAX_VERSION {
        return Err(Refusal::VersionOutOfRange { version });
    }
    Ok(())
}

/// Rule 4: finite, invertible, conditioned within `limits`, plausible (module docs).
pub fn check_values(body: &ParamBody, limits: &NodeLimits) -> Result<(), Refusal> {
    let p = triad_params(body);
    match p.validate(limits.max_condition_number) {
        Ok(()) => {}
        Err(CorrectionError::NonFinite { what }) => return Err(Refusal::NonFinite { what }),
        Err(CorrectionError::SingularMatrix { condition_number }) => {
            return Err(Refusal::Singular { condition_number })
        }
        Err(CorrectionError::IllConditioned {
            condition_number,
            limit,
        }) => {
            return Err(Refusal::IllConditioned {
                condition_number,
                limit,
            })
        }
    }
    // Finite from here on (validate checked every value).
    let dt =
        libm::fabs(TEMP_SPAN_MIN_C - p.ref_temp_c).max(libm::fabs(TEMP_SPAN_MAX_C - p.ref_temp_c));
    let mt_norm = libm::sqrt(p.m_per_c.iter().flatten().map(|v| v * v).sum::<f64>());
    let spread = dt * mt_norm;
    // validate() found M0 invertible, so its SVD converged; a failure here is refused too.
    let Some(s) = singular_values3(&p.m) else {
        return Err(Refusal::Singular {
            condition_number: f64::INFINITY,
        });
    };
    let (low, high) = (s[2] - spread, s[0] + spread);
    let plausible = MIN_SINGULAR_VALUE..=MAX_SINGULAR_VALUE;
    if !plausible.contains(&low) || !plausible.contains(&high) {
        return Err(Refusal::ImplausibleScale { low, high });
    }
    let limit = max_bias(body.triad);
    for axis in 0..3 {
        let bound = libm::fabs(p.b[axis]) + dt * libm::fabs(p.b_per_c[axis]);
        if !(0.0..=limit).contains(&bound) {
            return Err(Refusal::ImplausibleBias {
                axis: axis as u8,
                bound,
                limit,
            });
        }
    }
    Ok(())
}

/// What validation needs to know about the node.
#[derive(Clone, Copy, Debug)]
pub struct Validator<'a> {
    /// This node's id.
    pub node: NodeId,
    /// Sensors 0..sensor_count exist.
    pub sensor_count: usize,
    /// The gateway's public key.
    pub gateway_key: &'a VerifyingKey,
    /// This node's limits (the ones it reports in its status).
    pub limits: NodeLimits,
}

impl Validator<'_> {
    /// Validates `set` against the set currently active for its (sensor, triad): every rule
    /// of the module docs, in order.
    pub fn check(&self, set: &ParamSet, active: Option<&ParamSet>) -> Result<Verdict, Refusal> {
        verify(self.gateway_key, set)?;
        let body = &set.body;
        check_target(body, self.node, Some(self.sensor_count))?;
        check_version(body.version)?;
        if let Some(active) = active {
            let v = active.body.version;
            if body.version == v && digest(body) == digest(&active.body) {
                return Ok(Verdict::AlreadyActive);
            }
            if body.version <= v {
                return Err(Refusal::StaleVersion {
                    version: body.version,
                    active: v,
                });
            }
        }
        check_values(body, &self.limits)?;
        Ok(Verdict::Apply)
    }
}

impl Validator<'_> {
    /// Validates a command against `last_seq`, the sequence number of the last command this
    /// node accepted (`None`: never one): key and signature, target, the named sensor
    /// exists, `seq > last_seq`. `Ok` means apply it (then persist its seq as the last).
    pub fn check_command(
        &self,
        command: &SignedCommand,
        last_seq: Option<u64>,
    ) -> Result<(), Refusal> {
        verify_command(self.gateway_key, command)?;
        let body = &command.body;
        if body.target != self.node {
            return Err(Refusal::WrongTarget {
                target: body.target,
                node: self.node,
            });
        }
        match body.command {
            NodeCommand::SetOutput { sensor, .. } => {
                if usize::from(sensor) >= self.sensor_count {
                    return Err(Refusal::UnknownSensor {
                        sensor,
                        count: self.sensor_count,
                    });
                }
            }
        }
        check_version(body.seq)?;
        if let Some(last) = last_seq {
            if body.seq <= last {
                return Err(Refusal::StaleVersion {
                    version: body.seq,
                    active: last,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
