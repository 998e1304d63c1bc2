//! Fixtures shared by the unit tests: a plausible parameter body, a command, signing them.

use borelink_proto::{
    CommandBody, NodeCommand, NodeId, ParamBody, ParamSet, SampleKind, Signature, SignedCommand,
    Triad,
};
use ed25519_dalek::{Signer, SigningKey};

/// A plausible body: identity M, small bias, a small bias temperature term.
pub fn body(target: NodeId, sensor: u8, triad: Triad, version: u64) -> ParamBody {
    ParamBody {
        target,
        sensor,
        triad,
        version,
        m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        b: [0.1, -0.2, 0.3],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.001, 0.0, -0.001],
        ref_temp_c: 25.0,
        key_id: [0; 8],
    }
}

/// `body` signed by `key` (its key id filled in), as `borelink-keys` signs (keys depends on
/// this crate, so its `sign` is not available here).
pub fn sign(key: &SigningKey, mut body: ParamBody) -> ParamSet {
    body.key_id = crate::key_id(&key.verifying_key());
    let signature = signature(key, &crate::canonical_bytes(&body));
    ParamSet { body, signature }
}

/// A `SetOutput` command body for `target`.
pub fn command(target: NodeId, seq: u64, sensor: u8, kind: SampleKind) -> CommandBody {
    CommandBody {
        target,
        seq,
        command: NodeCommand::SetOutput { sensor, kind },
        key_id: [0; 8],
    }
}

/// `body` signed by `key` (its key id filled in).
pub fn sign_command(key: &SigningKey, mut body: CommandBody) -> SignedCommand {
    body.key_id = crate::key_id(&key.verifying_key());
    let signature = signature(key, &crate::command_canonical_bytes(&body));
    SignedCommand { body, signature }
}

/// `key`'s Ed25519 signature over `bytes`, as the wire carries it.
pub fn signature(key: &SigningKey, bytes: &[u8]) -> Signature {
    let sig = key.sign(bytes).to_bytes();
    let mut r = [0u8; 32];
    let mut s = [0u8; 32];
    r.copy_from_slice(&sig[..32]);
    s.copy_from_slice(&sig[32..]);
    Signature(r, s)
}
