//! Helpers shared by the unit tests: a fixed test key, parameter bodies, temporary dirs.

use std::path::{Path, PathBuf};

use borelink_keys::SigningKey;
use borelink_proto::{NodeId, ParamBody, ParamSet, Triad};

pub fn test_key() -> SigningKey {
    SigningKey::from_bytes(&[42; 32])
}

/// A plausible body: near-identity M, small bias, small temperature terms.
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

pub fn signed(
    key: &SigningKey,
    target: NodeId,
    sensor: u8,
    triad: Triad,
    version: u64,
) -> ParamSet {
    borelink_keys::sign(key, body(target, sensor, triad, version))
}

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> Self {
        static COUNTER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("borelink-node-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
