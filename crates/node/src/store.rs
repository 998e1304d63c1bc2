//! The node's persistent state: the active parameter set per (sensor, triad), the boot
//! epoch counter and the seq of the last command accepted (so a replayed command is refused
//! after a restart too), in one JSON file per node (`<data_dir>/node-state.json`; a file
//! written before commands existed has no `command_seq` and reads as none accepted).
//!
//! Writes are atomic: the new content goes to `node-state.json.tmp`, is fsynced, renamed over
//! the old file, and the directory is fsynced, so after a crash at any point the file holds
//! either the old or the new state in full. A left-over `.tmp` file (a crash before the rename)
//! is ignored and removed at start.
//!
//! A store file that exists but cannot be read, parsed or checked (wrong format version,
//! another node's id, a digest that does not match its parameter body, two sets for one
//! (sensor, triad)) makes [`ParamStore::open`] fail: the node refuses to start rather than
//! silently losing its calibration and reusing a boot epoch (which would make the gateway
//! mistake new samples for duplicates). The operator moves the file aside to start afresh.
//!
//! Every persisted set is also re-verified at open with the rule book's signature check
//! (`borelink_params::verify`, against the configured gateway key): a set whose body was
//! edited (and its digest recomputed to match), or that another key signed, is refused with
//! a logged reason (`bad_signature`, `unknown_key`) and not loaded, so its triad starts with
//! no set (the correction stage's identity) until the gateway pushes one again. The file as
//! it was is kept beside the state as [`REFUSED_FILE`] (overwritten by the next refusal) so
//! nothing is lost; the other sets, the boot epoch and the command seq load as usual.

use std::collections::BTreeMap;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use borelink_params::{Refusal, VerifyingKey};
use borelink_proto::{NodeId, ParamSet, Triad};
use serde::{Deserialize, Serialize};

/// File name of the state file inside the data directory.
pub const STATE_FILE: &str = "node-state.json";
/// File name of the temporary file a write goes through.
pub const STATE_TMP_FILE: &str = "node-state.json.tmp";
/// Copy of the state file as it was when a persisted set failed re-verification at open.
pub const REFUSED_FILE: &str = "node-state.json.refused";
/// Format version written in the file.
pub const STORE_FORMAT: u32 = 1;
/// Largest state file accepted (a full node holds at most 8 parameter sets).
const MAX_STATE_BYTES: u64 = 1 << 20;

/// Errors of the parameter store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: corrupt node state: {reason} (refusing to start; move the file aside to \
         start with no parameter sets and boot epoch 0)"
    )]
    Corrupt { path: PathBuf, reason: String },
    #[error("boot epoch counter exhausted")]
    EpochExhausted,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile {
    format: u32,
    node: NodeId,
    boot_epoch: u32,
    params: Vec<StoredSet>,
    /// Seq of the last command accepted (`None`: never one).
    #[serde(default)]
    command_seq: Option<u64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredSet {
    /// Hex of [`borelink_keys::digest`] of the body, checked on load.
    digest: String,
    set: ParamSet,
}

/// A persisted set that failed re-verification at open (not loaded).
#[derive(Clone, Debug, PartialEq)]
pub struct RefusedSet {
    /// Its sensor, triad and version as the file states them.
    pub sensor: u8,
    pub triad: Triad,
    pub version: u64,
    /// Why (its `reason()` is the wire name: `bad_signature`, `unknown_key`).
    pub refusal: Refusal,
}

/// The on-disk state of one node, loaded at start and rewritten atomically on every change.
#[derive(Debug)]
pub struct ParamStore {
    dir: PathBuf,
    node: NodeId,
    boot_epoch: u32,
    params: BTreeMap<(u8, Triad), ParamSet>,
    command_seq: Option<u64>,
    refused: Vec<RefusedSet>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl ParamStore {
    /// Opens (creating the directory if needed) the store of node `node` in `dir` and loads
    /// it; a missing file is an empty store with boot epoch 0. Every persisted set is
    /// re-verified against `gateway_key`; one that fails is not loaded (module docs,
    /// [`ParamStore::refused`]). Does not change the epoch: call [`ParamStore::begin_boot`]
    /// once per start.
    pub fn open(dir: &Path, node: NodeId, gateway_key: &VerifyingKey) -> Result<Self, StoreError> {
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        let tmp = dir.join(STATE_TMP_FILE);
        if tmp.exists() {
            tracing::warn!(path = %tmp.display(), "removing temporary state file left by an interrupted write");
            fs::remove_file(&tmp).map_err(io_err(&tmp))?;
        }
        let path = dir.join(STATE_FILE);
        let mut store = ParamStore {
            dir: dir.to_path_buf(),
            node,
            boot_epoch: 0,
            params: BTreeMap::new(),
            command_seq: None,
            refused: Vec::new(),
        };
        match fs::metadata(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(store),
            Err(e) => return Err(io_err(&path)(e)),
            Ok(meta) if meta.len() > MAX_STATE_BYTES => {
                return Err(corrupt(&path, format!("{} bytes is too large", meta.len())))
            }
            Ok(_) => {}
        }
        let bytes = fs::read(&path).map_err(io_err(&path))?;
        let file: StateFile =
            serde_json::from_slice(&bytes).map_err(|e| corrupt(&path, e.to_string()))?;
        if file.format != STORE_FORMAT {
            return Err(corrupt(
                &path,
                format!("format {} (this build reads {STORE_FORMAT})", file.format),
            ));
        }
        if file.node != node {
            return Err(corrupt(
                &path,
                format!("state of node {}, but this node is {node}", file.node),
            ));
        }
        store.boot_epoch = file.boot_epoch;
        store.command_seq = file.command_seq;
        for (i, stored) in file.params.into_iter().enumerate() {
            let body = &stored.set.body;
            let expect = borelink_keys::hex(&borelink_keys::digest(body));
            if !stored.digest.eq_ignore_ascii_case(&expect) {
                return Err(corrupt(
                    &path,
                    format!("params[{i}]: digest does not match the parameter body"),
                ));
            }
            if body.target != node {
                return Err(corrupt(
                    &path,
                    format!("params[{i}]: targets node {}", body.target),
                ));
            }
            let key = (body.sensor, body.triad);
            if store.params.contains_key(&key) {
                return Err(corrupt(
                    &path,
                    format!("params[{i}]: second set for sensor {} {}", key.0, key.1),
                ));
            }
            if let Err(e) = borelink_params::verify(gateway_key, &stored.set) {
                let refusal = Refusal::from(e);
                tracing::warn!(
                    path = %path.display(),
                    index = i,
                    sensor = body.sensor,
                    triad = body.triad.as_str(),
                    version = body.version,
                    reason = refusal.reason().as_str(),
                    error = %refusal,
                    "persisted parameter set refused at start (not loaded: the triad starts with no set until the gateway pushes one)"
                );
                store.refused.push(RefusedSet {
                    sensor: body.sensor,
                    triad: body.triad,
                    version: body.version,
                    refusal,
                });
                continue;
            }
            store.params.insert(key, stored.set);
        }
        if !store.refused.is_empty() {
            let keep = dir.join(REFUSED_FILE);
            fs::write(&keep, &bytes).map_err(io_err(&keep))?;
            tracing::warn!(path = %keep.display(), "state file as it was kept for inspection");
        }
        Ok(store)
    }

    /// The persisted sets refused at open (empty when every set verified).
    pub fn refused(&self) -> &[RefusedSet] {
        &self.refused
    }

    /// Increments the boot epoch and persists it; returns the new epoch. Called once per
    /// start, before any frame is sent.
    pub fn begin_boot(&mut self) -> Result<u32, StoreError> {
        let next = self
            .boot_epoch
            .checked_add(1)
            .ok_or(StoreError::EpochExhausted)?;
        self.write(next, &self.params, self.command_seq)?;
        self.boot_epoch = next;
        Ok(next)
    }

    /// The current boot epoch (0 before the first [`ParamStore::begin_boot`]).
    pub fn boot_epoch(&self) -> u32 {
        self.boot_epoch
    }

    /// The active set of one triad of one sensor.
    pub fn active(&self, sensor: u8, triad: Triad) -> Option<&ParamSet> {
        self.params.get(&(sensor, triad))
    }

    /// All active sets, ordered by (sensor, triad).
    pub fn all(&self) -> impl Iterator<Item = &ParamSet> {
        self.params.values()
    }

    /// Makes `set` the active set of its (sensor, triad), durably. On error nothing changes,
    /// in memory or on disk.
    pub fn put(&mut self, set: ParamSet) -> Result<(), StoreError> {
        let mut next = self.params.clone();
        next.insert((set.body.sensor, set.body.triad), set);
        self.write(self.boot_epoch, &next, self.command_seq)?;
        self.params = next;
        Ok(())
    }

    /// Seq of the last command accepted (`None`: never one).
    pub fn command_seq(&self) -> Option<u64> {
        self.command_seq
    }

    /// Records `seq` as the last command accepted, durably. On error nothing changes.
    pub fn put_command_seq(&mut self, seq: u64) -> Result<(), StoreError> {
        self.write(self.boot_epoch, &self.params, Some(seq))?;
        self.command_seq = Some(seq);
        Ok(())
    }

    /// Rewrites the file with the current state (used at shutdown).
    pub fn flush(&self) -> Result<(), StoreError> {
        self.write(self.boot_epoch, &self.params, self.command_seq)
    }

    /// Path of the state file.
    pub fn path(&self) -> PathBuf {
        self.dir.join(STATE_FILE)
    }

    fn write(
        &self,
        boot_epoch: u32,
        params: &BTreeMap<(u8, Triad), ParamSet>,
        command_seq: Option<u64>,
    ) -> Result<(), StoreError> {
        let file = StateFile {
            format: STORE_FORMAT,
            node: self.node,
            boot_epoch,
            params: params
                .values()
                .map(|set| StoredSet {
                    digest: borelink_keys::hex(&borelink_keys::digest(&set.body)),
                    set: set.clone(),
                })
                .collect(),
            command_seq,
        };
        let mut bytes = serde_json::to_vec_pretty(&file).map_err(|e| StoreError::Io {
            path: self.path(),
            source: std::io::Error::other(e),
        })?;
        bytes.push(b'\n');
        let tmp = self.dir.join(STATE_TMP_FILE);
        let path = self.path();
        {
            let mut f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .open(&tmp)
                .map_err(io_err(&tmp))?;
            f.write_all(&bytes).map_err(io_err(&tmp))?;
            f.sync_all().map_err(io_err(&tmp))?;
        }
        fs::rename(&tmp, &path).map_err(io_err(&path))?;
        // Make the rename itself durable.
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(io_err(&self.dir))?;
        Ok(())
    }
}

fn corrupt(path: &Path, reason: String) -> StoreError {
    StoreError::Corrupt {
        path: path.to_path_buf(),
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{signed, test_key, TempDir};

    fn vk() -> VerifyingKey {
        test_key().verifying_key()
    }

    #[test]
    fn empty_store_then_epochs_increment_across_opens() {
        let dir = TempDir::new("store-epoch");
        let mut s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        assert_eq!(s.boot_epoch(), 0);
        assert_eq!(s.begin_boot().unwrap(), 1);
        drop(s);
        let mut s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        assert_eq!(s.boot_epoch(), 1);
        assert_eq!(s.begin_boot().unwrap(), 2);
        let s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        assert_eq!(s.boot_epoch(), 2);
    }

    #[test]
    fn sets_survive_reopen() {
        let dir = TempDir::new("store-sets");
        let key = test_key();
        let mut s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        s.begin_boot().unwrap();
        let a = signed(&key, 3, 0, Triad::Accel, 4);
        let g = signed(&key, 3, 1, Triad::Gyro, 9);
        s.put(a.clone()).unwrap();
        s.put(g.clone()).unwrap();
        let newer = signed(&key, 3, 0, Triad::Accel, 5);
        s.put(newer.clone()).unwrap();
        let s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        assert_eq!(s.active(0, Triad::Accel), Some(&newer));
        assert_eq!(s.active(1, Triad::Gyro), Some(&g));
        assert_eq!(s.active(0, Triad::Gyro), None);
        assert_eq!(s.all().count(), 2);
        assert_eq!(s.boot_epoch(), 1);
    }

    #[test]
    fn command_seq_survives_reopen_and_old_files_read_as_none() {
        let dir = TempDir::new("store-command-seq");
        let mut s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        s.begin_boot().unwrap();
        assert_eq!(s.command_seq(), None);
        s.put_command_seq(7).unwrap();
        s.put(signed(&test_key(), 3, 0, Triad::Accel, 1)).unwrap();
        let mut s = ParamStore::open(dir.path(), 3, &vk()).unwrap();
        assert_eq!(s.command_seq(), Some(7));
        s.begin_boot().unwrap();
        assert_eq!(
            ParamStore::open(dir.path(), 3, &vk())
                .unwrap()
                .command_seq(),
            Some(7)
        );
        // A file from before commands existed.
        let old = TempDir::new("store-command-seq-old");
        fs::write(
            old.path().join(STATE_FILE),
            b"{\"format\": 1, \"node\": 3, \"boot_epoch\": 4, \"params\": []}",
        )
        .unwrap();
        let s = ParamStore::open(old.path(), 3, &vk()).unwrap();
        assert_eq!((s.boot_epoch(), s.command_seq()), (4, None));
    }

    #[test]
    fn crash_between_write_and_rename_leaves_old_state() {
        let dir = TempDir::new("store-crash");
        let key = test_key();
        let mut s = ParamStore::open(dir.path(), 1, &vk()).unwrap();
        s.begin_boot().unwrap();
        let old = signed(&key, 1, 0, Triad::Accel, 1);
        s.put(old.clone()).unwrap();
        drop(s);
        // A crash after writing (part of) the temporary file, before the rename.
        fs::write(
            dir.path().join(STATE_TMP_FILE),
            b"{\"format\": 1, \"node\": 1, \"boot_",
        )
        .unwrap();
        let s = ParamStore::open(dir.path(), 1, &vk()).unwrap();
        assert_eq!(s.active(0, Triad::Accel), Some(&old));
        assert_eq!(s.boot_epoch(), 1);
        assert!(
            !dir.path().join(STATE_TMP_FILE).exists(),
            "stale temp file removed"
        );
    }

    #[test]
    fn failed_write_changes_nothing() {
        let dir = TempDir::new("store-fail");
        let key = test_key();
        let mut s = ParamStore::open(dir.path(), 1, &vk()).unwrap();
        let old = signed(&key, 1, 0, Triad::Accel, 1);
        s.put(old.clone()).unwrap();
        // Block the temporary file path with a directory: the write must fail.
        fs::create_dir(dir.path().join(STATE_TMP_FILE)).unwrap();
        let new = signed(&key, 1, 0, Triad::Accel, 2);
        assert!(matches!(s.put(new), Err(StoreError::Io { .. })));
        assert_eq!(s.active(0, Triad::Accel), Some(&old));
        assert!(s.begin_boot().is_err());
        assert_eq!(s.boot_epoch(), 0);
        fs::remove_dir(dir.path().join(STATE_TMP_FILE)).unwrap();
        let s = ParamStore::open(dir.path(), 1, &vk()).unwrap();
        assert_eq!(s.active(0, Triad::Accel), Some(&old));
    }

    #[test]
    fn a_persisted_set_that_fails_its_signature_is_refused_and_the_rest_loads() {
        let dir = TempDir::new("store-resign");
        let key = test_key();
        let mut s = ParamStore::open(dir.path(), 2, &vk()).unwrap();
        s.begin_boot().unwrap();
        s.put_command_seq(6).unwrap();
        let accel = signed(&key, 2, 0, Triad::Accel, 3);
        let gyro = signed(&key, 2, 0, Triad::Gyro, 4);
        s.put(accel.clone()).unwrap();
        s.put(gyro.clone()).unwrap();
        drop(s);
        // Edit the accel body (a bias) and recompute its digest so the digest check passes.
        let path = dir.path().join(STATE_FILE);
        let mut file: serde_json::Value =
            serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        let entry = file["params"]
            .as_array_mut()
            .unwrap()
            .iter_mut()
            .find(|e| e["set"]["body"]["triad"] == "accel")
            .unwrap();
        let mut edited = accel.clone();
        edited.body.b[0] += 0.5;
        entry["set"] = serde_json::to_value(&edited).unwrap();
        entry["digest"] = borelink_keys::hex(&borelink_keys::digest(&edited.body)).into();
        let text = serde_json::to_string_pretty(&file).unwrap();
        fs::write(&path, &text).unwrap();

        let mut s = ParamStore::open(dir.path(), 2, &vk()).unwrap();
        assert_eq!(
            s.active(0, Triad::Accel),
            None,
            "the edited set is not loaded"
        );
        assert_eq!(s.active(0, Triad::Gyro), Some(&gyro));
        assert_eq!((s.boot_epoch(), s.command_seq()), (1, Some(6)));
        assert_eq!(s.refused().len(), 1);
        let r = &s.refused()[0];
        assert_eq!((r.sensor, r.triad, r.version), (0, Triad::Accel, 3));
        assert_eq!(r.refusal.reason().as_str(), "bad_signature");
        // The file as it was is kept.
        assert_eq!(
            fs::read_to_string(dir.path().join(REFUSED_FILE)).unwrap(),
            text
        );
        // The next write drops it from the state; a new push of the triad is accepted.
        s.begin_boot().unwrap();
        s.put(signed(&key, 2, 0, Triad::Accel, 1)).unwrap();
        let s = ParamStore::open(dir.path(), 2, &vk()).unwrap();
        assert!(s.refused().is_empty());
        assert_eq!(s.active(0, Triad::Accel).unwrap().body.version, 1);

        // Another gateway key: every set refused as unknown_key, none loaded, no panic.
        let other = borelink_keys::SigningKey::from_bytes(&[9; 32]).verifying_key();
        let s = ParamStore::open(dir.path(), 2, &other).unwrap();
        assert_eq!(s.all().count(), 0);
        assert!(s
            .refused()
            .iter()
            .all(|r| r.refusal.reason().as_str() == "unknown_key"));
        assert_eq!(s.refused().len(), 2);
    }

    #[test]
    fn corrupt_files_refuse_to_open() {
        let dir = TempDir::new("store-corrupt");
        let key = test_key();
        let mut s = ParamStore::open(dir.path(), 2, &vk()).unwrap();
        s.put(signed(&key, 2, 0, Triad::Accel, 1)).unwrap();
        let good = fs::read_to_string(dir.path().join(STATE_FILE)).unwrap();
        let cases = [
            ("truncated", good[..good.len() / 2].to_string()),
            ("garbage", "\u{0}\u{1}not json".to_string()),
            ("format", good.replace("\"format\": 1", "\"format\": 99")),
            (
                "tampered",
                good.replacen("\"version\": 1", "\"version\": 2", 1),
            ),
            (
                "unknown-field",
                good.replacen("\"format\"", "\"extra\": 0, \"format\"", 1),
            ),
        ];
        for (name, text) in cases {
            assert_ne!(text, good, "{name}: case did not change the file");
            fs::write(dir.path().join(STATE_FILE), &text).unwrap();
            let err = ParamStore::open(dir.path(), 2, &vk()).unwrap_err();
            assert!(matches!(err, StoreError::Corrupt { .. }), "{name}: {err}");
            assert!(err.to_string().contains(STATE_FILE), "{name}: {err}");
        }
        // Another node's state.
        fs::write(dir.path().join(STATE_FILE), &good).unwrap();
        assert!(matches!(
            ParamStore::open(dir.path(), 5, &vk()),
            Err(StoreError::Corrupt { .. })
        ));
        assert!(ParamStore::open(dir.path(), 2, &vk()).is_ok());
    }
}
