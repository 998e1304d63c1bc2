//! Validation of a pushed [`ParamSet`] before anything else happens to it.
//!
//! Checks, in this order (the first failure is the reason in the ack):
//! 1. key id is the configured gateway key's (`UnknownKey`), signature verifies
//!    (`BadSignature`);
//! 2. the set targets this node (`WrongTarget`) and a sensor it has (`UnknownSensor`);
//! 3. version: an exact re-delivery of the active set (same version, same digest) is
//!    [`Verdict::AlreadyActive`] (re-acked `Applied`, nothing rewritten); otherwise the version
//!    must be greater than the active one (`StaleVersion`);
//! 4. every value finite (`NonFinite`), `M0` invertible (`Singular`) and its 2-norm condition
//!    number at most the configured limit (`IllConditioned`).

use borelink_calib::model::{CorrectionError, TriadParams};
use borelink_keys::{KeyError, VerifyingKey};
use borelink_proto::{NodeId, ParamBody, ParamSet, RejectReason};

/// Default limit on the condition number of a pushed `M0`.
pub const DEFAULT_MAX_CONDITION_NUMBER: f64 = 1e3;

/// What the node does with a set that passed validation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// A new set: persist it, apply it, ack `Applied`.
    Apply,
    /// The set already active, delivered again: ack `Applied` again, change nothing.
    AlreadyActive,
}

/// What validation needs to know about the node.
pub struct Validator<'a> {
    pub node: NodeId,
    pub sensor_count: usize,
    pub gateway_key: &'a VerifyingKey,
    pub max_condition_number: f64,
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

impl Validator<'_> {
    /// Validates `set` against the set currently active for its (sensor, triad).
    pub fn check(
        &self,
        set: &ParamSet,
        active: Option<&ParamSet>,
    ) -> Result<Verdict, RejectReason> {
        match borelink_keys::verify(self.gateway_key, set) {
            Ok(()) => {}
            Err(KeyError::UnknownKey { .. }) => return Err(RejectReason::UnknownKey),
            Err(_) => return Err(RejectReason::BadSignature),
        }
        let body = &set.body;
        if body.target != self.node {
            return Err(RejectReason::WrongTarget);
        }
        if usize::from(body.sensor) >= self.sensor_count {
            return Err(RejectReason::UnknownSensor);
        }
        if let Some(active) = active {
            let v = active.body.version;
            if body.version == v
                && borelink_keys::digest(body) == borelink_keys::digest(&active.body)
            {
                return Ok(Verdict::AlreadyActive);
            }
            if body.version <= v {
                return Err(RejectReason::StaleVersion);
            }
        }
        match triad_params(body).validate(self.max_condition_number) {
            Ok(()) => Ok(Verdict::Apply),
            Err(CorrectionError::NonFinite { .. }) => Err(RejectReason::NonFinite),
            Err(CorrectionError::SingularMatrix { .. }) => Err(RejectReason::Singular),
            Err(CorrectionError::IllConditioned { .. }) => Err(RejectReason::IllConditioned),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{body, signed, test_key};
    use borelink_proto::Triad;

    fn check(set: &ParamSet, active: Option<&ParamSet>) -> Result<Verdict, RejectReason> {
        let key = test_key().verifying_key();
        Validator {
            node: 2,
            sensor_count: 2,
            gateway_key: &key,
            max_condition_number: DEFAULT_MAX_CONDITION_NUMBER,
        }
        .check(set, active)
    }

    fn with(f: impl FnOnce(&mut ParamBody)) -> ParamSet {
        let mut b = body(2, 0, Triad::Accel, 5);
        f(&mut b);
        borelink_keys::sign(&test_key(), b)
    }

    #[test]
    fn good_set_applies() {
        assert_eq!(
            check(&signed(&test_key(), 2, 1, Triad::Gyro, 1), None),
            Ok(Verdict::Apply)
        );
    }

    #[test]
    fn signature_and_key() {
        let mut set = signed(&test_key(), 2, 0, Triad::Accel, 5);
        set.body.b[1] += 0.01;
        assert_eq!(check(&set, None), Err(RejectReason::BadSignature));
        let other = borelink_keys::sign(
            &borelink_keys::SigningKey::from_bytes(&[77; 32]),
            body(2, 0, Triad::Accel, 5),
        );
        assert_eq!(check(&other, None), Err(RejectReason::UnknownKey));
    }

    #[test]
    fn target_and_sensor() {
        assert_eq!(
            check(&with(|b| b.target = 3), None),
            Err(RejectReason::WrongTarget)
        );
        assert_eq!(
            check(&with(|b| b.sensor = 2), None),
            Err(RejectReason::UnknownSensor)
        );
    }

    #[test]
    fn versions_and_idempotent_redelivery() {
        let active = signed(&test_key(), 2, 0, Triad::Accel, 5);
        assert_eq!(
            check(&active.clone(), Some(&active)),
            Ok(Verdict::AlreadyActive)
        );
        // Same version, different content: stale.
        assert_eq!(
            check(&with(|b| b.b[0] = 0.5), Some(&active)),
            Err(RejectReason::StaleVersion)
        );
        assert_eq!(
            check(&with(|b| b.version = 4), Some(&active)),
            Err(RejectReason::StaleVersion)
        );
        assert_eq!(
            check(&with(|b| b.version = 6), Some(&active)),
            Ok(Verdict::Apply)
        );
    }

    #[test]
    fn numeric_checks() {
        assert_eq!(
            check(&with(|b| b.m[0][1] = f32::NAN), None),
            Err(RejectReason::NonFinite)
        );
        assert_eq!(
            check(&with(|b| b.b_per_c[2] = f32::INFINITY), None),
            Err(RejectReason::NonFinite)
        );
        assert_eq!(
            check(&with(|b| b.ref_temp_c = f32::NAN), None),
            Err(RejectReason::NonFinite)
        );
        assert_eq!(
            check(
                &with(|b| b.m = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]),
                None
            ),
            Err(RejectReason::Singular)
        );
        assert_eq!(
            check(&with(|b| b.m = [[0.0; 3]; 3]), None),
            Err(RejectReason::Singular)
        );
        assert_eq!(
            check(
                &with(|b| b.m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-4]]),
                None
            ),
            Err(RejectReason::IllConditioned)
        );
        assert_eq!(
            check(
                &with(|b| b.m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-2]]),
                None
            ),
            Ok(Verdict::Apply)
        );
    }
}
