//! borelink Ed25519 key handling for parameter sets.
//!
//! Owns: key pair generation, the key file format (`gateway.key` / `gateway.pub`) and signing
//! [`ParamSet`]s and [`SignedCommand`]s (std). Key ids, the canonical encoding a signature covers, verification and
//! the 16-byte digest carried in [`borelink_proto::ParamAck`] are `borelink-params`' (no_std,
//! what a node runs), re-exported here so a signer and a verifier cannot disagree.
//!
//! # Key file format
//!
//! Both files are UTF-8 text. Lines that are empty or start with `#` are comments; exactly one
//! other line must remain, holding 64 lowercase or uppercase hex digits (32 bytes):
//!
//! - secret key file (`gateway.key`): the 32-byte Ed25519 secret seed. Written with mode
//!   `0600` on Unix (created that way, never widened afterwards).
//! - public key file (`gateway.pub`): the 32-byte compressed Ed25519 public key.
//!
//! The writers put a comment line first naming the kind of key and its key id, e.g.
//! `# borelink ed25519 public key, key id 1a2b3c4d5e6f7081`.
//!
//! # Frame-authentication key files (`borelink-auth` keys)
//!
//! Same rules (comments, one key line, a header naming the kind, mode `0600`):
//!
//! - master key file (`auth-master.key`, the gateway's `[auth] master_key`): header
//!   `# borelink auth master key, key id …`, key line: 64 hex digits.
//! - node key file (a node's `[auth] key`): header `# borelink auth node key, node N, …`,
//!   key line: `N <link key, 64 hex> <end-to-end key, 64 hex>` (space separated), derived
//!   from the master by [`borelink_auth::MasterKey::node_keys`].
//!
//! # What a signature covers
//!
//! The canonical encoding of the [`ParamBody`] ([`canonical_bytes`], which is
//! `ParamBody::signing_bytes` of `borelink-proto`): a domain-separation prefix followed by the
//! body's postcard encoding.
//! The body's `key_id` is part of what is signed, so a signature cannot be re-labelled as
//! coming from another key.

#![forbid(unsafe_code)]

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use borelink_params::VerifyError;
use borelink_proto::{CommandBody, ParamBody, ParamSet, Signature, SignedCommand};
use ed25519_dalek::Signer;
pub use ed25519_dalek::{SigningKey, VerifyingKey};

pub use borelink_params::{
    canonical_bytes, command_canonical_bytes, digest, key_id, DIGEST_LEN, KEY_ID_LEN,
};
/// Domain-separation prefix of the canonical encoding of a [`ParamBody`].
pub use borelink_proto::PARAMS_SIGNING_DOMAIN as SIGNING_DOMAIN;

/// Largest key file accepted by the readers; anything bigger is not a key file.
const MAX_KEY_FILE_BYTES: u64 = 4096;

/// Errors from key handling and verification.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: already exists (refusing to overwrite a key file)")]
    Exists { path: PathBuf },
    #[error("{path}: {reason}")]
    Malformed { path: PathBuf, reason: String },
    /// A key file of the other kind (by its header line): a public key given where a signing
    /// key is expected, or the other way round.
    #[error("{path} is a {found}, not a {expected}")]
    WrongKind {
        path: PathBuf,
        found: &'static str,
        expected: &'static str,
    },
    #[error("key text is malformed: {0}")]
    MalformedText(String),
    #[error("not a valid Ed25519 public key")]
    InvalidPublicKey,
    #[error("signed by unknown key {}", hex(.found))]
    UnknownKey { found: [u8; KEY_ID_LEN] },
    #[error("signature does not verify")]
    BadSignature,
}

/// Generates a fresh key pair from the operating system's random source.
pub fn generate() -> SigningKey {
    SigningKey::generate(&mut rand::rngs::OsRng)
}

/// Signs `body` with `key`. The body's `key_id` is set to the id of `key` first (so callers
/// need not fill it in), and the signature covers that id.
pub fn sign(key: &SigningKey, mut body: ParamBody) -> ParamSet {
    body.key_id = key_id(&key.verifying_key());
    let signature = signature(key, &canonical_bytes(&body));
    ParamSet { body, signature }
}

/// Signs a command `body` with `key`, like [`sign`]: the key id is filled in first and the
/// signature covers [`command_canonical_bytes`] (the command domain, never a parameter
/// set's).
pub fn sign_command(key: &SigningKey, mut body: CommandBody) -> SignedCommand {
    body.key_id = key_id(&key.verifying_key());
    let signature = signature(key, &command_canonical_bytes(&body));
    SignedCommand { body, signature }
}

fn signature(key: &SigningKey, bytes: &[u8]) -> Signature {
    let sig = key.sign(bytes).to_bytes();
    let mut r = [0u8; 32];
    let mut s = [0u8; 32];
    r.copy_from_slice(&sig[..32]);
    s.copy_from_slice(&sig[32..]);
    Signature(r, s)
}

/// Verifies that `set` was signed by `key`: the no-std check of `borelink-params` (the one a
/// node runs), with its error as a [`KeyError`] (`UnknownKey` / `BadSignature`).
pub fn verify(key: &VerifyingKey, set: &ParamSet) -> Result<(), KeyError> {
    borelink_params::verify(key, set).map_err(|e| match e {
        VerifyError::UnknownKey { found } => KeyError::UnknownKey { found },
        VerifyError::BadSignature => KeyError::BadSignature,
    })
}

/// Lowercase hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[(b >> 4) as usize] as char);
        s.push(DIGITS[(b & 0xf) as usize] as char);
    }
    s
}

fn unhex32(text: &str) -> Result<[u8; 32], String> {
    let bytes = text.as_bytes();
    if bytes.len() != 64 {
        return Err(format!(
            "expected 64 hex digits (32 bytes), found {} characters",
            text.chars().count()
        ));
    }
    let mut out = [0u8; 32];
    for (i, pair) in bytes.chunks_exact(2).enumerate() {
        let hi = nibble(pair[0]).ok_or_else(|| bad_digit(text, 2 * i))?;
        let lo = nibble(pair[1]).ok_or_else(|| bad_digit(text, 2 * i + 1))?;
        out[i] = (hi << 4) | lo;
    }
    Ok(out)
}

fn bad_digit(text: &str, at: usize) -> String {
    format!(
        "invalid hex digit {:?} at column {}",
        text.as_bytes()[at] as char,
        at + 1
    )
}

fn nibble(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// Extracts the one key line from key file text.
fn key_line(text: &str) -> Result<&str, String> {
    let mut lines = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'));
    let first = lines
        .next()
        .ok_or_else(|| "no key line (file is empty or only comments)".to_string())?;
    if lines.next().is_some() {
        return Err("more than one key line".to_string());
    }
    Ok(first)
}

/// Header line of a secret key file (written by [`format_signing_key`]).
const SIGNING_KEY_HEADER: &str = "# borelink ed25519 secret key";
/// Header line of a public key file (written by [`format_verifying_key`]).
const PUBLIC_KEY_HEADER: &str = "# borelink ed25519 public key";
/// What a signing (secret) key file is called in errors.
const SIGNING_KEY_KIND: &str = "signing key";
/// What a public key file is called in errors.
const PUBLIC_KEY_KIND: &str = "public key";
/// Header line of an auth master key file.
const AUTH_MASTER_HEADER: &str = "# borelink auth master key";
/// Header line of an auth node key file.
const AUTH_NODE_HEADER: &str = "# borelink auth node key";
/// What an auth master key file is called in errors.
const AUTH_MASTER_KIND: &str = "frame-auth master key";
/// What an auth node key file is called in errors.
const AUTH_NODE_KIND: &str = "frame-auth node key";

/// The kind a key file's header comment declares (`None`: no borelink header, e.g. a key
/// written by hand; its contents decide).
fn declared_kind(text: &str) -> Option<&'static str> {
    text.lines().map(str::trim).find_map(|l| {
        if l.starts_with(SIGNING_KEY_HEADER) {
            Some(SIGNING_KEY_KIND)
        } else if l.starts_with(PUBLIC_KEY_HEADER) {
            Some(PUBLIC_KEY_KIND)
        } else if l.starts_with(AUTH_MASTER_HEADER) {
            Some(AUTH_MASTER_KIND)
        } else if l.starts_with(AUTH_NODE_HEADER) {
            Some(AUTH_NODE_KIND)
        } else {
            None
        }
    })
}

/// Refuses `text` from `path` when its header declares another kind than `expected`.
fn check_kind(path: &Path, text: &str, expected: &'static str) -> Result<(), KeyError> {
    match declared_kind(text) {
        Some(found) if found != expected => Err(KeyError::WrongKind {
            path: path.to_path_buf(),
            found,
            expected,
        }),
        _ => Ok(()),
    }
}

/// Parses the text of a secret key file.
pub fn parse_signing_key(text: &str) -> Result<SigningKey, KeyError> {
    let seed = key_line(text)
        .and_then(unhex32)
        .map_err(KeyError::MalformedText)?;
    Ok(SigningKey::from_bytes(&seed))
}

/// Parses the text of a public key file.
pub fn parse_verifying_key(text: &str) -> Result<VerifyingKey, KeyError> {
    let bytes = key_line(text)
        .and_then(unhex32)
        .map_err(KeyError::MalformedText)?;
    VerifyingKey::from_bytes(&bytes).map_err(|_| KeyError::InvalidPublicKey)
}

/// The text of a secret key file for `key`.
pub fn format_signing_key(key: &SigningKey) -> String {
    format!(
        "{SIGNING_KEY_HEADER} (seed), key id {}. Keep private.\n{}\n",
        hex(&key_id(&key.verifying_key())),
        hex(key.as_bytes())
    )
}

/// The text of a public key file for `key`.
pub fn format_verifying_key(key: &VerifyingKey) -> String {
    format!(
        "{PUBLIC_KEY_HEADER}, key id {}\n{}\n",
        hex(&key_id(key)),
        hex(key.as_bytes())
    )
}

fn read_key_text(path: &Path) -> Result<String, KeyError> {
    let io = |source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let meta = fs::metadata(path).map_err(io)?;
    if meta.len() > MAX_KEY_FILE_BYTES {
        return Err(KeyError::Malformed {
            path: path.to_path_buf(),
            reason: format!(
                "{} bytes is too large for a key file (max {MAX_KEY_FILE_BYTES})",
                meta.len()
            ),
        });
    }
    let raw = fs::read(path).map_err(io)?;
    String::from_utf8(raw).map_err(|_| KeyError::Malformed {
        path: path.to_path_buf(),
        reason: "not UTF-8 text".to_string(),
    })
}

fn with_path(path: &Path, err: KeyError) -> KeyError {
    match err {
        KeyError::MalformedText(reason) => KeyError::Malformed {
            path: path.to_path_buf(),
            reason,
        },
        KeyError::InvalidPublicKey => KeyError::Malformed {
            path: path.to_path_buf(),
            reason: "not a valid Ed25519 public key".to_string(),
        },
        other => other,
    }
}

/// Reads a secret key file. A file whose header says it is a public key is refused as such
/// ([`KeyError::WrongKind`]: "... is a public key, not a signing key").
pub fn read_signing_key(path: &Path) -> Result<SigningKey, KeyError> {
    let text = read_key_text(path)?;
    check_kind(path, &text, SIGNING_KEY_KIND)?;
    parse_signing_key(&text).map_err(|e| with_path(path, e))
}

/// Reads a public key file. A file whose header says it is a signing key is refused as such.
pub fn read_verifying_key(path: &Path) -> Result<VerifyingKey, KeyError> {
    let text = read_key_text(path)?;
    check_kind(path, &text, PUBLIC_KEY_KIND)?;
    parse_verifying_key(&text).map_err(|e| with_path(path, e))
}

fn write_file(path: &Path, text: &str, secret: bool, overwrite: bool) -> Result<(), KeyError> {
    let io = |source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut opts = OpenOptions::new();
    opts.write(true);
    if overwrite {
        opts.create(true).truncate(true);
    } else {
        opts.create_new(true);
    }
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = secret;
    let mut file = opts.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            KeyError::Exists {
                path: path.to_path_buf(),
            }
        } else {
            io(e)
        }
    })?;
    #[cfg(unix)]
    if secret {
        // An overwritten file keeps its old mode; make sure a secret is never world-readable.
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(fs::Permissions::from_mode(0o600))
            .map_err(io)?;
    }
    file.write_all(text.as_bytes()).map_err(io)?;
    file.sync_all().map_err(io)
}

/// Writes a secret key file (mode 0600 on Unix). Refuses to replace an existing file unless
/// `overwrite`.
pub fn write_signing_key(path: &Path, key: &SigningKey, overwrite: bool) -> Result<(), KeyError> {
    write_file(path, &format_signing_key(key), true, overwrite)
}

/// Writes a public key file. Refuses to replace an existing file unless `overwrite`.
pub fn write_verifying_key(
    path: &Path,
    key: &VerifyingKey,
    overwrite: bool,
) -> Result<(), KeyError> {
    write_file(path, &format_verifying_key(key), false, overwrite)
}

/// A fresh auth master key from the operating system's random source.
pub fn generate_auth_master() -> borelink_auth::MasterKey {
    let mut bytes = [0u8; 32];
    rand::RngCore::fill_bytes(&mut rand::rngs::OsRng, &mut bytes);
    let key = borelink_auth::MasterKey::from_bytes(bytes);
    zeroize::Zeroize::zeroize(&mut bytes);
    key
}

/// The text of an auth master key file.
pub fn format_auth_master(key: &borelink_auth::MasterKey) -> String {
    format!(
        "{AUTH_MASTER_HEADER}, key id {}. Keep private: every frame key derives from it.\n{}\n",
        hex(&key.id()),
        hex(key.expose_bytes())
    )
}

/// The text of node `keys.node`'s auth key file.
pub fn format_node_keys(keys: &borelink_auth::NodeKeys) -> String {
    format!(
        "{AUTH_NODE_HEADER}, node {}, link key id {}, end-to-end key id {}. Keep private.\n{} {} {}\n",
        keys.node,
        hex(&keys.link.id()),
        hex(&keys.e2e.id()),
        keys.node,
        hex(keys.link.expose_bytes()),
        hex(keys.e2e.expose_bytes())
    )
}

/// Parses the text of an auth master key file.
pub fn parse_auth_master(text: &str) -> Result<borelink_auth::MasterKey, KeyError> {
    let bytes = key_line(text)
        .and_then(unhex32)
        .map_err(KeyError::MalformedText)?;
    Ok(borelink_auth::MasterKey::from_bytes(bytes))
}

/// Parses the text of an auth node key file.
pub fn parse_node_keys(text: &str) -> Result<borelink_auth::NodeKeys, KeyError> {
    let line = key_line(text).map_err(KeyError::MalformedText)?;
    let fields: Vec<&str> = line.split_whitespace().collect();
    let [node, link, e2e] = fields[..] else {
        return Err(KeyError::MalformedText(format!(
            "expected `NODE LINK_KEY E2E_KEY` (3 fields), found {}",
            fields.len()
        )));
    };
    let node: u16 = node
        .parse()
        .map_err(|_| KeyError::MalformedText(format!("node id {node:?} is not 0..=65535")))?;
    let link = unhex32(link).map_err(|e| KeyError::MalformedText(format!("link key: {e}")))?;
    let e2e = unhex32(e2e).map_err(|e| KeyError::MalformedText(format!("end-to-end key: {e}")))?;
    Ok(borelink_auth::NodeKeys {
        node,
        link: borelink_auth::LinkKey::from_bytes(link),
        e2e: borelink_auth::E2eKey::from_bytes(e2e),
    })
}

/// Reads an auth master key file; a file of another kind is refused by name.
pub fn read_auth_master(path: &Path) -> Result<borelink_auth::MasterKey, KeyError> {
    let text = read_key_text(path)?;
    check_kind(path, &text, AUTH_MASTER_KIND)?;
    parse_auth_master(&text).map_err(|e| with_path(path, e))
}

/// Reads an auth node key file; a file of another kind is refused by name.
pub fn read_node_keys(path: &Path) -> Result<borelink_auth::NodeKeys, KeyError> {
    let text = read_key_text(path)?;
    check_kind(path, &text, AUTH_NODE_KIND)?;
    parse_node_keys(&text).map_err(|e| with_path(path, e))
}

/// Writes an auth master key file (mode 0600 on Unix); refuses to replace one unless
/// `overwrite`.
pub fn write_auth_master(
    path: &Path,
    key: &borelink_auth::MasterKey,
    overwrite: bool,
) -> Result<(), KeyError> {
    write_file(path, &format_auth_master(key), true, overwrite)
}

/// Writes an auth node key file (mode 0600 on Unix); refuses to replace one unless
/// `overwrite`.
pub fn write_node_keys(
    path: &Path,
    keys: &borelink_auth::NodeKeys,
    overwrite: bool,
) -> Result<(), KeyError> {
    write_file(path, &format_node_keys(keys), true, overwrite)
}

#[cfg(test)]
mod tests;
