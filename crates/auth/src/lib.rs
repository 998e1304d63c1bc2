//! Frame authentication for borelink (issue 11), below the protocol machines and above
//! nothing of ours: keys, their derivation, truncated MACs and replay windows. `no_std`, no
//! allocation.
//!
//! - [`MasterKey`]: 32 random bytes held by the gateway. Everything else is derived from it
//!   by HKDF-SHA256 (RFC 5869, no salt) with domain-separated `info`:
//!   the string's [`LinkKey`] with `b"borelink/link/v1"`, node `N`'s [`E2eKey`] with
//!   `b"borelink/e2e/v1" ++ N` (big-endian `u16`). A node holds its [`NodeKeys`] (the link
//!   key and its own end-to-end key), never the master.
//! - Tags are HMAC-SHA256 truncated: [`LINK_TAG_LEN`] = 4 bytes at the link layer (one
//!   forgery in 2^32 tries, each try costing a frame of air time on a link of a few kbit/s),
//!   [`E2E_TAG_LEN`] = 8 bytes end to end (the message lives longer and is worth more).
//!   Every tag input starts with its own domain string, so no link tag is ever an
//!   end-to-end tag or the other way round. Comparison is constant time (`subtle`).
//! - [`ReplayWindow`]: a sliding 64-entry bitmap over a 64-bit counter whose low bits alone
//!   may travel (extended as IPsec ESN does, [`ReplayWindow::extend`]), so it survives
//!   the wrap-around of a 16-bit on-wire counter.
//!
//! Key material is zeroed on drop and never printed: `Debug` shows the key id only
//! ([`key_id`]: the first 8 bytes of SHA-256 over a domain string and the key).
#![no_std]
#![forbid(unsafe_code)]

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use zeroize::Zeroize;

/// Bytes of every key.
pub const KEY_LEN: usize = 32;
/// Bytes of a link-layer tag.
pub const LINK_TAG_LEN: usize = 4;
/// Bytes of an end-to-end tag.
pub const E2E_TAG_LEN: usize = 8;
/// HKDF `info` of the string's link key.
pub const LINK_INFO: &[u8] = b"borelink/link/v1";
/// HKDF `info` prefix of a node's end-to-end key (the node id follows, big-endian).
pub const E2E_INFO: &[u8] = b"borelink/e2e/v1";
/// Domain string at the start of every link tag's input.
pub const LINK_TAG_DOMAIN: &[u8] = b"borelink/link-tag/v1\0";
/// Domain string at the start of every end-to-end tag's input.
pub const E2E_TAG_DOMAIN: &[u8] = b"borelink/e2e-tag/v1\0";

type HmacSha256 = Hmac<Sha256>;

macro_rules! secret_key {
    ($(#[$m:meta])* $name:ident, $kind:literal) => {
        $(#[$m])*
        #[derive(Clone)]
        pub struct $name([u8; KEY_LEN]);

        impl Drop for $name {
            fn drop(&mut self) {
                self.0.zeroize();
            }
        }

        /// Constant time.
        impl PartialEq for $name {
            fn eq(&self, other: &Self) -> bool {
                ct_eq(&self.0, &other.0)
            }
        }

        impl Eq for $name {}

        impl $name {
            /// The key from its bytes (a key file's contents, a test's constant).
            pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
                $name(bytes)
            }

            /// The secret bytes (for writing a key file).
            pub fn expose_bytes(&self) -> &[u8; KEY_LEN] {
                &self.0
            }

            /// The key's public id ([`key_id`]).
            pub fn id(&self) -> [u8; 8] {
                key_id($kind, &self.0)
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, concat!(stringify!($name), "(id "))?;
                for b in self.id() {
                    write!(f, "{b:02x}")?;
                }
                f.write_str(")")
            }
        }
    };
}

secret_key!(
    /// The gateway's master key: every other key derives from it.
    MasterKey,
    b"master"
);
secret_key!(
    /// The string's link key (one per string): tags every frame hop by hop.
    LinkKey,
    b"link"
);
secret_key!(
    /// One node's end-to-end key: tags the messages it originates and those the gateway
    /// sends it.
    E2eKey,
    b"e2e"
);

/// First 8 bytes of SHA-256(`b"borelink/key-id/v1\0" ++ kind ++ 0 ++ key`): names a key in
/// logs and files without revealing it.
pub fn key_id(kind: &[u8], key: &[u8; KEY_LEN]) -> [u8; 8] {
    let mut h = Sha256::new();
    h.update(b"borelink/key-id/v1\0");
    h.update(kind);
    h.update([0]);
    h.update(key);
    let d = h.finalize();
    let mut id = [0u8; 8];
    id.copy_from_slice(&d[..8]);
    id
}

fn hkdf(master: &MasterKey, info: &[&[u8]]) -> [u8; KEY_LEN] {
    // HKDF-Expand of one block: T(1) = HMAC(PRK, info ++ 0x01), PRK = HMAC(0^32, IKM).
    let hk = hkdf::Hkdf::<Sha256>::new(None, &master.0);
    let mut out = [0u8; KEY_LEN];
    // 32 bytes is far below HKDF's 255 * 32 limit: expand cannot fail.
    if hk.expand_multi_info(info, &mut out).is_err() {
        unreachable!("HKDF-SHA256 expands 32 bytes");
    }
    out
}

impl MasterKey {
    /// The string's link key: HKDF-SHA256(master, info = [`LINK_INFO`]).
    pub fn link_key(&self) -> LinkKey {
        LinkKey(hkdf(self, &[LINK_INFO]))
    }

    /// Node `node`'s end-to-end key: HKDF-SHA256(master, info = [`E2E_INFO`] ++ node BE).
    pub fn e2e_key(&self, node: u16) -> E2eKey {
        E2eKey(hkdf(self, &[E2E_INFO, &node.to_be_bytes()]))
    }

    /// Everything node `node` holds.
    pub fn node_keys(&self, node: u16) -> NodeKeys {
        NodeKeys {
            node,
            link: self.link_key(),
            e2e: self.e2e_key(node),
        }
    }
}

/// What one node holds: the string's link key and its own end-to-end key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeKeys {
    pub node: u16,
    pub link: LinkKey,
    pub e2e: E2eKey,
}

fn mac(key: &[u8; KEY_LEN], parts: &[&[u8]]) -> [u8; 32] {
    let mut m = match HmacSha256::new_from_slice(key) {
        Ok(m) => m,
        Err(_) => unreachable!("HMAC takes keys of any length"),
    };
    for p in parts {
        m.update(p);
    }
    m.finalize().into_bytes().into()
}

fn truncate<const N: usize>(full: [u8; 32]) -> [u8; N] {
    let mut t = [0u8; N];
    t.copy_from_slice(&full[..N]);
    t
}

impl LinkKey {
    /// The link tag of one transmission: HMAC-SHA256(key, [`LINK_TAG_DOMAIN`] ++
    /// sender_epoch BE32 ++ counter BE64 ++ bytes), first [`LINK_TAG_LEN`] bytes. The
    /// counter is the sender's full (extended) transmission counter, the epoch its boot
    /// epoch: neither needs to travel in full for the tag to bind them.
    pub fn tag(&self, sender_epoch: u32, counter: u64, bytes: &[u8]) -> [u8; LINK_TAG_LEN] {
        truncate(mac(
            &self.0,
            &[
                LINK_TAG_DOMAIN,
                &sender_epoch.to_be_bytes(),
                &counter.to_be_bytes(),
                bytes,
            ],
        ))
    }

    /// Does `tag` authenticate these inputs? Constant time in the tag's bytes.
    pub fn verify(&self, sender_epoch: u32, counter: u64, bytes: &[u8], tag: &[u8]) -> bool {
        ct_eq(&self.tag(sender_epoch, counter, bytes), tag)
    }
}

impl E2eKey {
    /// The end-to-end tag of a message's bytes: HMAC-SHA256(key, [`E2E_TAG_DOMAIN`] ++
    /// direction ++ bytes), first [`E2E_TAG_LEN`] bytes. `direction` is 0 for a message the
    /// node originates (up), 1 for one the gateway sends it (down): no message can be
    /// reflected back to its sender.
    pub fn tag(&self, direction: u8, bytes: &[u8]) -> [u8; E2E_TAG_LEN] {
        truncate(mac(&self.0, &[E2E_TAG_DOMAIN, &[direction], bytes]))
    }

    /// Does `tag` authenticate `bytes` in `direction`? Constant time in the tag's bytes.
    pub fn verify(&self, direction: u8, bytes: &[u8], tag: &[u8]) -> bool {
        ct_eq(&self.tag(direction, bytes), tag)
    }
}

/// `direction` of an end-to-end tag on a message a node originates.
pub const UP: u8 = 0;
/// `direction` of an end-to-end tag on a message the gateway sends a node.
pub const DOWN: u8 = 1;

fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && bool::from(a.ct_eq(b))
}

/// Width of the replay window (bits of its bitmap).
pub const WINDOW: u64 = 64;

/// How a counter value stands against a [`ReplayWindow`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Freshness {
    /// Never seen and not too old: accept it (after its tag verified).
    Fresh,
    /// Seen already: a replay (or a duplicated datagram).
    Seen,
    /// At or below the window's bottom: too old to tell, refused as a replay.
    TooOld,
}

/// A sliding window over a 64-bit counter: the highest value accepted and a bitmap of the
/// [`WINDOW`] values at and below it. [`ReplayWindow::check`] never changes it;
/// [`ReplayWindow::accept`] does, and must be called only once the value's tag verified
/// (so a forged frame can never move the window).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReplayWindow {
    /// Highest accepted value; `None` before the first.
    top: Option<u64>,
    /// Bit `i` set: `top - i` was accepted.
    seen: u64,
}

impl ReplayWindow {
    /// A window that has accepted nothing.
    pub const fn new() -> Self {
        ReplayWindow { top: None, seen: 0 }
    }

    /// The highest accepted value.
    pub fn top(&self) -> Option<u64> {
        self.top
    }

    /// The full counter whose low `bits` bits are `low` and which lies nearest the top (at
    /// most `2^(bits-1)` below or below `2^(bits-1)` above it), as IPsec ESN infers the high
    /// half. Before the first accepted value the high bits are zero. Saturates at the ends
    /// of `u64` (a value that would wrap is taken from the other side, which no genuine
    /// sender reaches). `bits` is 1..=63.
    pub fn extend(&self, low: u64, bits: u32) -> u64 {
        let bits = bits.clamp(1, 63);
        let modulus = 1u64 << bits;
        let mask = modulus - 1;
        let low = low & mask;
        let Some(top) = self.top else {
            return low;
        };
        let half = modulus / 2;
        let base = top & !mask;
        let candidate = base | low;
        if candidate > top {
            // Ahead of the top: plausible if less than half the modulus ahead.
            if candidate - top < half {
                candidate
            } else {
                candidate.checked_sub(modulus).unwrap_or(candidate)
            }
        } else if top - candidate <= half {
            candidate
        } else {
            candidate.checked_add(modulus).unwrap_or(candidate)
        }
    }

    /// How `value` stands (no change).
    pub fn check(&self, value: u64) -> Freshness {
        let Some(top) = self.top else {
            return Freshness::Fresh;
        };
        if value > top {
            return Freshness::Fresh;
        }
        let back = top - value;
        if back >= WINDOW {
            Freshness::TooOld
        } else if self.seen & (1u64 << back) != 0 {
            Freshness::Seen
        } else {
            Freshness::Fresh
        }
    }

    /// Take in everything `other` accepted that lies inside this window (two windows over
    /// the same counter merged into the one ahead; `other`'s top must not be above ours).
    pub fn absorb(&mut self, other: &ReplayWindow) {
        let (Some(top), Some(other_top)) = (self.top, other.top) else {
            return;
        };
        if other_top > top {
            return;
        }
        let back = top - other_top;
        if back < WINDOW {
            self.seen |= other.seen << back;
        }
    }

    /// Record `value` as accepted (it was [`Freshness::Fresh`] and its tag verified).
    pub fn accept(&mut self, value: u64) {
        match self.top {
            None => {
                self.top = Some(value);
                self.seen = 1;
            }
            Some(top) if value > top => {
                let shift = value - top;
                self.seen = if shift >= WINDOW {
                    0
                } else {
                    self.seen << shift
                };
                self.seen |= 1;
                self.top = Some(value);
            }
            Some(top) => {
                let back = top - value;
                if back < WINDOW {
                    self.seen |= 1u64 << back;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
