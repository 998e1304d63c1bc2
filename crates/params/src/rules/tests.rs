//! Unit tests of every rule (moved from the node's `validate.rs`, plus plausibility).

use super::*;
use crate::testutil::{body, sign};
use ed25519_dalek::SigningKey;

fn test_key() -> SigningKey {
    SigningKey::from_bytes(&[42; 32])
}

fn signed(target: NodeId, sensor: u8, triad: Triad, version: u64) -> ParamSet {
    sign(&test_key(), body(target, sensor, triad, version))
}

fn check_with(
    limits: NodeLimits,
    set: &ParamSet,
    active: Option<&ParamSet>,
) -> Result<Verdict, RejectReason> {
    let key = test_key().verifying_key();
    Validator {
        node: 2,
        sensor_count: 2,
        gateway_key: &key,
        limits,
    }
    .check(set, active)
    .map_err(|r| r.reason())
}

fn check(set: &ParamSet, active: Option<&ParamSet>) -> Result<Verdict, RejectReason> {
    check_with(NodeLimits::default(), set, active)
}

fn with(f: impl FnOnce(&mut ParamBody)) -> ParamSet {
    let mut b = body(2, 0, Triad::Accel, 5);
    f(&mut b);
    sign(&test_key(), b)
}

#[test]
fn good_set_applies() {
    assert_eq!(
        check(&signed(2, 1, Triad::Gyro, 1), None),
        Ok(Verdict::Apply)
    );
}

#[test]
fn signature_and_key() {
    let mut set = signed(2, 0, Triad::Accel, 5);
    set.body.b[1] += 0.01;
    assert_eq!(check(&set, None), Err(RejectReason::BadSignature));
    let other = sign(
        &SigningKey::from_bytes(&[77; 32]),
        body(2, 0, Triad::Accel, 5),
    );
    assert_eq!(check(&other, None), Err(RejectReason::UnknownKey));
    // The key id names the right key but the signature is another key's.
    let mut forged = other;
    forged.body.key_id = crate::key_id(&test_key().verifying_key());
    assert_eq!(check(&forged, None), Err(RejectReason::BadSignature));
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
    // The gateway's form: sensor count unknown, only the target is checked.
    assert_eq!(check_target(&body(2, 9, Triad::Accel, 1), 2, None), Ok(()));
    assert_eq!(
        check_target(&body(2, 1, Triad::Accel, 1), 2, Some(1)),
        Err(Refusal::UnknownSensor {
            sensor: 1,
            count: 1
        })
    );
}

#[test]
fn versions_above_the_bound_are_refused() {
    // The bound itself applies; one above it is refused with or without an active set, and
    // even against an active set at the bound (nothing can follow MAX_VERSION).
    let at = with(|b| b.version = MAX_VERSION);
    assert_eq!(check(&at, None), Ok(Verdict::Apply));
    for v in [MAX_VERSION + 1, u64::MAX] {
        let over = with(|b| b.version = v);
        assert_eq!(check(&over, None), Err(RejectReason::VersionOutOfRange));
        assert_eq!(
            check(&over, Some(&at)),
            Err(RejectReason::VersionOutOfRange)
        );
    }
    assert_eq!(
        check_version(u64::MAX).unwrap_err().reason().as_str(),
        "version_out_of_range"
    );
    assert_eq!(MAX_VERSION, i64::MAX as u64);
}

#[test]
fn versions_and_idempotent_redelivery() {
    let active = signed(2, 0, Triad::Accel, 5);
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
}

#[test]
fn condition_limit_is_the_nodes() {
    // Condition number 1.8: inside the plausible range, above a limit of 1.5.
    let set = with(|b| b.m = [[1.8, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(check(&set, None), Ok(Verdict::Apply));
    let low = NodeLimits {
        max_condition_number: 1.5,
    };
    assert_eq!(
        check_with(low, &set, None),
        Err(RejectReason::IllConditioned)
    );
    assert!(matches!(
        check_values(&set.body, &low),
        Err(Refusal::IllConditioned { limit, .. }) if limit == 1.5
    ));
    // A mounting rotation (condition number 1) with a few % scale error is fine at 1.5.
    let (c, s) = (0.6f32, 0.8f32);
    let rot = with(|b| b.m = [[1.03 * c, -s, 0.0], [s, 0.98 * c, 0.0], [0.0, 0.0, 1.01]]);
    assert_eq!(check_with(low, &rot, None), Ok(Verdict::Apply));
}

#[test]
fn vanishing_or_huge_m_is_implausible() {
    // The case nobody refused before: condition number exactly 1.
    let tiny = with(|b| b.m = [[1e-30, 0.0, 0.0], [0.0, 1e-30, 0.0], [0.0, 0.0, 1e-30]]);
    assert_eq!(check(&tiny, None), Err(RejectReason::Implausible));
    assert!(matches!(
        check_values(&tiny.body, &NodeLimits::default()),
        Err(Refusal::ImplausibleScale { .. })
    ));
    // A unit mix-up (g for m/s²): ×9.8, perfectly conditioned.
    let g = with(|b| b.m = [[9.8, 0.0, 0.0], [0.0, 9.8, 0.0], [0.0, 0.0, 9.8]]);
    assert_eq!(check(&g, None), Err(RejectReason::Implausible));
    // Just inside and just outside the range.
    let edge = |v: f32| with(move |b| b.m = [[v, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(check(&edge(0.51), None), Ok(Verdict::Apply));
    assert_eq!(check(&edge(0.49), None), Err(RejectReason::Implausible));
    assert_eq!(check(&edge(1.99), None), Ok(Verdict::Apply));
    assert_eq!(check(&edge(2.01), None), Err(RejectReason::Implausible));
}

#[test]
fn temperature_terms_count_over_the_span() {
    // M0 = I, Mt[0][0] = 0.003: 125 °C from T0 = 25 at 150 °C, so σ stays in 0.625..1.375;
    // 0.01 would reach 2.25 at 150 °C and -0.25 at -40 °C.
    let ok = with(|b| b.m_per_c = [[0.003, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]);
    assert_eq!(check(&ok, None), Ok(Verdict::Apply));
    let bad = with(|b| b.m_per_c = [[0.01, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]);
    assert_eq!(check(&bad, None), Err(RejectReason::Implausible));
    // A reference temperature far outside the span stretches the span's distance from T0.
    let far = with(|b| {
        b.m_per_c[0][0] = 1e-4;
        b.ref_temp_c = 1e5;
    });
    assert_eq!(check(&far, None), Err(RejectReason::Implausible));
}

#[test]
fn huge_bias_is_implausible() {
    assert_eq!(max_bias(Triad::Accel), 160.0);
    assert_eq!(max_bias(Triad::Gyro), 2000.0);
    let huge = with(|b| b.b[1] = 1e6);
    assert_eq!(check(&huge, None), Err(RejectReason::Implausible));
    assert!(matches!(
        check_values(&huge.body, &NodeLimits::default()),
        Err(Refusal::ImplausibleBias { axis: 1, .. })
    ));
    // 500 deg/s is a gyro's business, not an accelerometer's (m/s²).
    let mut gyro = body(2, 0, Triad::Gyro, 1);
    gyro.b[2] = 500.0;
    assert_eq!(check_values(&gyro, &NodeLimits::default()), Ok(()));
    let mut accel = gyro.clone();
    accel.triad = Triad::Accel;
    assert_eq!(
        check_values(&accel, &NodeLimits::default()).map_err(|r| r.reason()),
        Err(RejectReason::Implausible)
    );
    // The bias temperature term counts over the span: 0 + 125·1.3 = 162.5 > 160.
    let drift = with(|b| {
        b.b = [0.0; 3];
        b.b_per_c = [1.3, 0.0, 0.0];
    });
    assert_eq!(check(&drift, None), Err(RejectReason::Implausible));
}

#[test]
fn reported_limits() {
    assert_eq!(NodeLimits::reported(None), NodeLimits::default());
    assert_eq!(NodeLimits::reported(Some(50.0)).max_condition_number, 50.0);
    for bad in [0.0, 0.5, f64::NAN, f64::INFINITY, -3.0] {
        assert_eq!(NodeLimits::reported(Some(bad)), NodeLimits::default());
    }
}

#[test]
fn refusals_name_their_reason_and_explain() {
    let r = check_values(
        &with(|b| b.m = [[1e-30, 0.0, 0.0], [0.0, 1e-30, 0.0], [0.0, 0.0, 1e-30]]).body,
        &NodeLimits::default(),
    )
    .unwrap_err();
    assert_eq!(r.reason().as_str(), "implausible");
    let text = alloc::format!("{r}");
    assert!(text.contains("singular values"), "{text}");
    assert!(text.contains("0.5..2"), "{text}");
}

fn check_cmd(cmd: &SignedCommand, last: Option<u64>) -> Result<(), RejectReason> {
    let key = test_key().verifying_key();
    Validator {
        node: 2,
        sensor_count: 2,
        gateway_key: &key,
        limits: NodeLimits::default(),
    }
    .check_command(cmd, last)
    .map_err(|r| r.reason())
}

#[test]
fn command_rules_in_order() {
    use crate::testutil::{command, sign_command};
    use borelink_proto::SampleKind::Corrected;
    let ok = sign_command(&test_key(), command(2, 5, 1, Corrected));
    assert_eq!(check_cmd(&ok, None), Ok(()));
    assert_eq!(check_cmd(&ok, Some(4)), Ok(()));
    // Replayed or older: stale.
    assert_eq!(check_cmd(&ok, Some(5)), Err(RejectReason::StaleVersion));
    assert_eq!(check_cmd(&ok, Some(9)), Err(RejectReason::StaleVersion));
    // A seq above the bound.
    let huge = sign_command(&test_key(), command(2, u64::MAX, 1, Corrected));
    assert_eq!(check_cmd(&huge, None), Err(RejectReason::VersionOutOfRange));
    // Another key.
    let other = SigningKey::from_bytes(&[7; 32]);
    let foreign = sign_command(&other, command(2, 5, 1, Corrected));
    assert_eq!(check_cmd(&foreign, None), Err(RejectReason::UnknownKey));
    // The right key id, a tampered body: the signature no longer verifies.
    let mut tampered = ok.clone();
    tampered.body.seq = 6;
    assert_eq!(check_cmd(&tampered, None), Err(RejectReason::BadSignature));
    // Key before target: a stranger's command for another node is unknown_key.
    let wrong = sign_command(&test_key(), command(3, 5, 1, Corrected));
    assert_eq!(check_cmd(&wrong, None), Err(RejectReason::WrongTarget));
    let sensor = sign_command(&test_key(), command(2, 5, 2, Corrected));
    assert_eq!(check_cmd(&sensor, None), Err(RejectReason::UnknownSensor));
}

#[test]
fn a_signature_never_crosses_between_parameter_sets_and_commands() {
    use crate::testutil::{command, sign_command, signature};
    use borelink_proto::{SampleKind, COMMAND_SIGNING_DOMAIN, PARAMS_SIGNING_DOMAIN};
    let key = test_key();
    let id = crate::key_id(&key.verifying_key());
    // A command body signed as if it were a parameter body (the params domain): refused.
    let mut body = command(2, 1, 0, SampleKind::Corrected);
    body.key_id = id;
    let mut as_params = PARAMS_SIGNING_DOMAIN.to_vec();
    as_params.extend_from_slice(&body.signing_bytes()[COMMAND_SIGNING_DOMAIN.len()..]);
    let forged = SignedCommand {
        signature: signature(&key, &as_params),
        body: body.clone(),
    };
    assert_eq!(check_cmd(&forged, None), Err(RejectReason::BadSignature));
    let genuine = sign_command(&key, body);
    assert_eq!(check_cmd(&genuine, None), Ok(()));
    // A parameter body signed in the command domain: refused by the parameter rules.
    let mut pbody = crate::testutil::body(2, 0, Triad::Gyro, 1);
    pbody.key_id = id;
    let mut as_command = COMMAND_SIGNING_DOMAIN.to_vec();
    as_command.extend_from_slice(&pbody.signing_bytes()[PARAMS_SIGNING_DOMAIN.len()..]);
    let forged = ParamSet {
        signature: signature(&key, &as_command),
        body: pbody.clone(),
    };
    assert_eq!(check(&forged, None), Err(RejectReason::BadSignature));
    assert_eq!(check(&sign(&key, pbody.clone()), None), Ok(Verdict::Apply));
    assert_eq!(check(&sign(&key, pbody.clone()), None), Ok(Verdict::Apply));
    // A real parameter set's signature moved onto a command: refused.
    let set = sign(&key, pbody);
    let moved = SignedCommand {
        signature: set.signature,
        body: genuine.body.clone(),
    };
    assert_eq!(check_cmd(&moved, None), Err(RejectReason::BadSignature));
}
