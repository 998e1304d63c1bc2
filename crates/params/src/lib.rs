//! borelink parameter-set rule book: the one place that decides whether a pushed
//! [`ParamSet`](borelink_proto::ParamSet) is accepted, and the correction stage that applies
//! an accepted one.
//!
//! Owns:
//! - [`digest`]: the canonical bytes a signature covers (parameter sets and commands, each
//!   with its own domain prefix), the 16-byte digest, key ids and Ed25519 verification (`borelink-keys` adds key files and signing on top, with `std`);
//! - [`rules`]: every acceptance rule (key, signature, target, sensor, version, finite,
//!   invertible, conditioning, plausibility), the limits a node reports in its status, and
//!   the [`Validator`] a node runs (for parameter sets and for commands,
//!   [`Validator::check_command`]); the gateway runs the content part before signing;
//! - [`correct`]: the correction stage `true ≈ M(T)⁻¹ · (measured − b(T))` per sensor and
//!   triad.
//!
//! Used by the node daemon, the simulator's node owner and the gateway API, so all three
//! refuse the same sets with the same [`RejectReason`](borelink_proto::RejectReason).
//! Sans-IO and `no_std` (`alloc` only, `--no-default-features`): it is what node firmware
//! would run.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

extern crate alloc;

pub mod correct;
pub mod digest;
pub mod rules;

#[cfg(test)]
mod testutil;

pub use correct::{CorrectionStage, Prepared, Reading, StageError, TEMP_STEP_C};
pub use digest::{
    canonical_bytes, command_canonical_bytes, digest, key_id, verify, verify_command, VerifyError,
    VerifyingKey, DIGEST_LEN, KEY_ID_LEN,
};
pub use rules::{
    check_target, check_values, check_version, max_bias, triad_params, NodeLimits, Refusal,
    Validator, Verdict, DEFAULT_MAX_CONDITION_NUMBER, MAX_SINGULAR_VALUE, MAX_VERSION,
    MIN_SINGULAR_VALUE, TEMP_SPAN_MAX_C, TEMP_SPAN_MIN_C,
};
