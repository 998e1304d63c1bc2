//! Pushes a previous run left `pending`, read back so a restarted gateway can resume them:
//! the signed parameter set is rebuilt from `param_sets` exactly as it was signed (values,
//! key id, signature) and checked against its stored digest, so what is resent is the very
//! set the node would have received before the restart.

use borelink_proto::{ParamBody, ParamSet, Signature, Triad};
use rusqlite::OptionalExtension;
use serde::Deserialize;

use super::{StoreError, StoreReader};

/// A push still `pending` in the database.
#[derive(Clone, Debug, PartialEq)]
pub struct PendingPush {
    pub push_id: i64,
    /// Unix ms when the push was created (its deadline counts from here).
    pub created_ms: i64,
    /// Transmissions recorded so far.
    pub attempts: u32,
    /// The stored signed set, or why it cannot be rebuilt (a damaged row).
    pub set: Result<ParamSet, String>,
}

#[derive(Deserialize)]
struct StoredValues {
    m: [[f32; 3]; 3],
    b: [f32; 3],
    m_per_c: [[f32; 3]; 3],
    b_per_c: [f32; 3],
    ref_temp_c: f32,
}

/// Columns of one stored set, as read.
struct StoredSet {
    target: i64,
    sensor: i64,
    triad: String,
    version: i64,
    params_json: String,
    key_id: String,
    signature: Vec<u8>,
    digest: Vec<u8>,
}

fn parse_hex8(s: &str) -> Option<[u8; 8]> {
    if s.len() != 16 || !s.is_ascii() {
        return None;
    }
    let mut out = [0u8; 8];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

fn rebuild(s: &StoredSet) -> Result<ParamSet, String> {
    let target = u16::try_from(s.target).map_err(|_| format!("bad target {}", s.target))?;
    let sensor = u8::try_from(s.sensor).map_err(|_| format!("bad sensor {}", s.sensor))?;
    let triad: Triad = s
        .triad
        .parse()
        .map_err(|_| format!("bad triad {:?}", s.triad))?;
    let version = u64::try_from(s.version).map_err(|_| format!("bad version {}", s.version))?;
    let v: StoredValues =
        serde_json::from_str(&s.params_json).map_err(|e| format!("bad params_json: {e}"))?;
    let key_id = parse_hex8(&s.key_id).ok_or_else(|| format!("bad key_id {:?}", s.key_id))?;
    if s.signature.len() != 64 {
        return Err(format!("signature is {} bytes, not 64", s.signature.len()));
    }
    let mut r = [0u8; 32];
    let mut sig_s = [0u8; 32];
    r.copy_from_slice(&s.signature[..32]);
    sig_s.copy_from_slice(&s.signature[32..]);
    let body = ParamBody {
        target,
        sensor,
        triad,
        version,
        m: v.m,
        b: v.b,
        m_per_c: v.m_per_c,
        b_per_c: v.b_per_c,
        ref_temp_c: v.ref_temp_c,
        key_id,
    };
    if borelink_keys::digest(&body).as_slice() != s.digest.as_slice() {
        return Err("the rebuilt set does not match its stored digest".into());
    }
    Ok(ParamSet {
        body,
        signature: Signature(r, sig_s),
    })
}

impl StoreReader {
    /// The set this gateway signed as `version` for (`target`, `sensor`, `triad`), rebuilt
    /// and checked against its digest (`Err`: a damaged row, why); `None` if it signed none.
    pub fn signed_set(
        &self,
        target: u16,
        sensor: u8,
        triad: Triad,
        version: u64,
    ) -> Result<Option<Result<ParamSet, String>>, StoreError> {
        let Ok(version) = i64::try_from(version) else {
            return Ok(None);
        };
        let mut stmt = self.conn.prepare_cached(
            "SELECT target, sensor, triad, version, params_json, key_id, signature, digest \
             FROM param_sets WHERE target = ?1 AND sensor = ?2 AND triad = ?3 AND version = ?4",
        )?;
        let set = stmt
            .query_row(
                rusqlite::params![target, sensor, triad.as_str(), version],
                |r| {
                    Ok(StoredSet {
                        target: r.get(0)?,
                        sensor: r.get(1)?,
                        triad: r.get(2)?,
                        version: r.get(3)?,
                        params_json: r.get(4)?,
                        key_id: r.get(5)?,
                        signature: r.get(6)?,
                        digest: r.get(7)?,
                    })
                },
            )
            .optional()?;
        Ok(set.map(|s| rebuild(&s)))
    }

    /// Every push still `pending`, oldest first, with its signed set rebuilt.
    pub fn pending_pushes_with_sets(&self) -> Result<Vec<PendingPush>, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT p.id, p.created_ms, p.attempts, s.target, s.sensor, s.triad, s.version, \
             s.params_json, s.key_id, s.signature, s.digest \
             FROM pushes p JOIN param_sets s ON s.id = p.param_set_id \
             WHERE p.state = 'pending' ORDER BY p.id",
        )?;
        let rows = stmt.query_map([], |r| {
            let set = StoredSet {
                target: r.get(3)?,
                sensor: r.get(4)?,
                triad: r.get(5)?,
                version: r.get(6)?,
                params_json: r.get(7)?,
                key_id: r.get(8)?,
                signature: r.get(9)?,
                digest: r.get(10)?,
            };
            Ok(PendingPush {
                push_id: r.get(0)?,
                created_ms: r.get(1)?,
                attempts: r.get::<_, i64>(2)?.clamp(0, i64::from(u32::MAX)) as u32,
                set: rebuild(&set),
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_key_ids_parse_and_bad_ones_are_refused() {
        assert_eq!(
            parse_hex8("00ff10a0b1c2d3e4"),
            Some([0x00, 0xff, 0x10, 0xa0, 0xb1, 0xc2, 0xd3, 0xe4])
        );
        assert_eq!(parse_hex8("00ff"), None);
        assert_eq!(parse_hex8("zzff10a0b1c2d3e4"), None);
        assert_eq!(parse_hex8("é0ff10a0b1c2d3e"), None);
    }
}
