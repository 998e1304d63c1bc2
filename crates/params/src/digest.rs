//! What a signature covers and how it is checked: the canonical encoding of a
//! [`ParamBody`] and of a [`CommandBody`] (each with its own domain-separation prefix), the
//! parameter body's 16-byte digest (carried in `ParamAck`), key ids and Ed25519
//! verification. No `std`: a node verifies with exactly this code; `borelink-keys` (std)
//! re-exports it and adds key files and signing.

use alloc::vec::Vec;

use borelink_proto::{CommandBody, ParamBody, ParamSet, Signature, SignedCommand};
pub use ed25519_dalek::VerifyingKey;
use sha2::{Digest, Sha256};

/// Length of a key id in bytes.
pub const KEY_ID_LEN: usize = 8;
/// Length of a parameter-set digest in bytes.
pub const DIGEST_LEN: usize = 16;

/// Why a signature was not accepted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum VerifyError {
    /// The body names a key id other than the expected key's.
    #[error("signed by unknown key {found:02x?}")]
    UnknownKey {
        /// The key id the body carries.
        found: [u8; KEY_ID_LEN],
    },
    /// The signature does not verify over the canonical encoding.
    #[error("signature does not verify")]
    BadSignature,
}

/// First 8 bytes of SHA-256 of the 32 public key bytes.
pub fn key_id(key: &VerifyingKey) -> [u8; KEY_ID_LEN] {
    let hash = Sha256::digest(key.as_bytes());
    let mut id = [0u8; KEY_ID_LEN];
    id.copy_from_slice(&hash[..KEY_ID_LEN]);
    id
}

/// The canonical encoding of a parameter body: the bytes a signature covers and the digest
/// hashes. This is [`ParamBody::signing_bytes`] from `borelink-proto`:
/// `PARAMS_SIGNING_DOMAIN ++ postcard(body)` (postcard is deterministic for this type:
/// fixed-size arrays, f32 as little-endian IEEE bytes, varint integers).
pub fn canonical_bytes(body: &ParamBody) -> Vec<u8> {
    body.signing_bytes()
}

/// First 16 bytes of SHA-256 of the canonical encoding of `body`.
pub fn digest(body: &ParamBody) -> [u8; DIGEST_LEN] {
    let hash = Sha256::digest(canonical_bytes(body));
    let mut d = [0u8; DIGEST_LEN];
    d.copy_from_slice(&hash[..DIGEST_LEN]);
    d
}

/// The canonical encoding of a command body: the bytes its signature covers. This is
/// [`CommandBody::signing_bytes`] from `borelink-proto`: `COMMAND_SIGNING_DOMAIN ++
/// postcard(body)`. The prefix differs from a parameter body's, so no signature over one
/// verifies as the other.
pub fn command_canonical_bytes(body: &CommandBody) -> Vec<u8> {
    body.signing_bytes()
}

/// Verifies that `set` was signed by `key`: the body's key id must be `key`'s
/// ([`VerifyError::UnknownKey`] otherwise) and the signature must verify over the canonical
/// encoding ([`VerifyError::BadSignature`] otherwise). `verify_strict` also rejects weak
/// public keys and non-canonical (malleable) signatures.
pub fn verify(key: &VerifyingKey, set: &ParamSet) -> Result<(), VerifyError> {
    verify_signed(
        key,
        set.body.key_id,
        &canonical_bytes(&set.body),
        &set.signature,
    )
}

/// Verifies that `command` was signed by `key`: the same key handling as [`verify`], over
/// [`command_canonical_bytes`].
pub fn verify_command(key: &VerifyingKey, command: &SignedCommand) -> Result<(), VerifyError> {
    verify_signed(
        key,
        command.body.key_id,
        &command_canonical_bytes(&command.body),
        &command.signature,
    )
}

/// The one signature check: `key_id` names `key`, and `signature` verifies over `bytes`.
fn verify_signed(
    key: &VerifyingKey,
    key_id_found: [u8; KEY_ID_LEN],
    bytes: &[u8],
    signature: &Signature,
) -> Result<(), VerifyError> {
    if key_id_found != key_id(key) {
        return Err(VerifyError::UnknownKey {
            found: key_id_found,
        });
    }
    let mut sig = [0u8; 64];
    sig[..32].copy_from_slice(&signature.0);
    sig[32..].copy_from_slice(&signature.1);
    let sig = ed25519_dalek::Signature::from_bytes(&sig);
    key.verify_strict(bytes, &sig)
        .map_err(|_| VerifyError::BadSignature)
}
