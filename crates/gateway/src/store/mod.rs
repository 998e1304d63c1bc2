//! The gateway's SQLite store: one writer thread ([`Store`], fed through [`StoreHandle`]) and
//! any number of read-only connections ([`StoreReader`]). WAL journal, so readers (the HTTP
//! API, `borelink export`, a backup) never block ingest. Schema in [`schema`].

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use borelink_net::PushState;
use borelink_proto::{ParamSet, RejectReason};
use rusqlite::Connection;
use tokio::sync::{mpsc, oneshot};

pub mod calibrations;
mod commands;
pub mod durable;
mod limits;
mod losses;
mod pending;
mod read;
pub mod schema;
mod stations_export;
mod writer;

pub use pending::PendingPush;
pub use read::{ActiveParam, ExportFilter, NodeRow, PushRow, StoreReader, Totals, EXPORT_HEADER};
pub use stations_export::{StationExportFilter, STATIONS_EXPORT_HEADER};
pub use writer::{StoreMsg, WriterConfig};

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database {path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("database: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("database {path} has schema version {found}, newer than this gateway's {supported}")]
    SchemaTooNew {
        path: PathBuf,
        found: i64,
        supported: i64,
    },
    #[error("{path} is not a borelink gateway database (no schema)")]
    NotAGatewayDb { path: PathBuf },
    #[error(
        "database {path} failed PRAGMA {check}: {output} (refusing to start; recover with \
         `sqlite3 {path} .recover`, or restore from a backup: docs/operations.md, \"Backup\")",
        check = check.pragma()
    )]
    Integrity {
        path: PathBuf,
        check: IntegrityCheck,
        output: String,
    },
    #[error("database {path}: could not enable WAL journal mode")]
    NoWal { path: PathBuf },
    #[error("{what} {value} does not fit SQLite's signed 64-bit integer (largest {max})", max = i64::MAX)]
    OutOfRange { what: &'static str, value: u64 },
    #[error("parameter set version {version} already exists")]
    VersionExists { version: u64 },
    #[error("encoding a record: {0}")]
    Encode(String),
    #[error("store writer thread: {0}")]
    Thread(String),
    #[error("the store is closed")]
    Closed,
    #[error("writing export: {0}")]
    Io(#[from] std::io::Error),
}

/// Which SQLite check the gateway runs on its database at start (`[store] integrity_check`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IntegrityCheck {
    /// `PRAGMA quick_check`: every page readable and well formed (O(N), no index
    /// cross-checks). The default.
    #[default]
    Quick,
    /// `PRAGMA integrity_check`: also every index against its table (slower on a big file).
    Full,
}

impl IntegrityCheck {
    /// Most lines of the check's output quoted in the error.
    const MAX_LINES: usize = 10;

    /// `"quick"` or `"full"` (the config value).
    pub const fn as_str(self) -> &'static str {
        match self {
            IntegrityCheck::Quick => "quick",
            IntegrityCheck::Full => "full",
        }
    }

    /// The pragma it runs.
    pub const fn pragma(self) -> &'static str {
        match self {
            IntegrityCheck::Quick => "quick_check",
            IntegrityCheck::Full => "integrity_check",
        }
    }

    /// Runs the check on `conn`: `Ok(())` when SQLite answers `ok`, else its output (at most
    /// [`Self::MAX_LINES`] lines, or the error that stopped it, e.g. "database disk image is
    /// malformed").
    fn run(self, conn: &Connection) -> Result<(), String> {
        let sql = format!("PRAGMA {}({})", self.pragma(), Self::MAX_LINES);
        let lines = conn.prepare(&sql).and_then(|mut stmt| {
            stmt.query_map([], |r| r.get::<_, String>(0))?
                .collect::<Result<Vec<_>, _>>()
        });
        match lines {
            Ok(lines) if lines.len() == 1 && lines[0] == "ok" => Ok(()),
            Ok(lines) => Err(lines.join("; ")),
            Err(e) => Err(e.to_string()),
        }
    }
}

/// `value` as SQLite's integer, or [`StoreError::OutOfRange`] naming `what` (a wire `u64`
/// above `i64::MAX` is refused, never stored negative).
pub(crate) fn sql_int(what: &'static str, value: u64) -> Result<i64, StoreError> {
    i64::try_from(value).map_err(|_| StoreError::OutOfRange { what, value })
}

/// Running counters of the writer (since this process started; the per-node totals that
/// survive restarts are in the `nodes` table).
#[derive(Debug, Default)]
pub struct StoreCounters {
    pub samples_stored: AtomicU64,
    pub duplicates: AtomicU64,
    pub samples_lost: AtomicU64,
    pub commits: AtomicU64,
    pub write_errors: AtomicU64,
    /// Writes the disk refused (full, I/O error), since start.
    pub storage_failures: AtomicU64,
    /// The failing state: since when (Unix ms) and the error that started it.
    failing: std::sync::Mutex<Option<(i64, String)>>,
}

/// The store's write health, as `/metrics` and status report it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoreHealth {
    /// `Some((since_ms, error))` while the disk refuses writes.
    pub failing: Option<(i64, String)>,
    pub storage_failures: u64,
}

impl StoreCounters {
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }

    fn set_failing(&self, error: Option<String>) {
        let mut f = self.failing.lock().unwrap_or_else(|p| p.into_inner());
        *f = error.map(|e| (unix_ms(), e));
    }

    /// The write health now.
    pub fn health(&self) -> StoreHealth {
        StoreHealth {
            failing: self
                .failing
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone(),
            storage_failures: Self::get(&self.storage_failures),
        }
    }
}

/// Where a push stands, as stored in `pushes.state` (+ `pushes.reason`); the state names are
/// `borelink_net::PushState`'s.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PushRecordState {
    Pending,
    Applied,
    Rejected(RejectReason),
    /// The push deadline passed without an acknowledgement.
    Failed,
    /// Failed for the reason given (e.g. the deadline passed while the gateway was down).
    FailedWith(String),
}

impl PushRecordState {
    /// (state column, reason column).
    pub fn parts(&self) -> (&'static str, Option<String>) {
        match self {
            PushRecordState::Pending => (PushState::PENDING, None),
            PushRecordState::Applied => (PushState::APPLIED, None),
            PushRecordState::Rejected(r) => (PushState::REJECTED, Some(r.as_str().to_string())),
            PushRecordState::Failed => (
                PushState::FAILED,
                Some("deadline passed without an acknowledgement".into()),
            ),
            PushRecordState::FailedWith(reason) => (PushState::FAILED, Some(reason.clone())),
        }
    }

    pub fn is_final(&self) -> bool {
        !matches!(self, PushRecordState::Pending)
    }
}

/// Who made a push and why, recorded with it in `pushes` (`pushed_by`, `rollback_of`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PushOrigin {
    /// The bearer token's name, `anonymous` without tokens, `calibration:<session id>` for
    /// the calibration service.
    pub pushed_by: String,
    /// The earlier version a rollback re-signed.
    pub rollback_of: Option<u64>,
}

impl PushOrigin {
    /// An ordinary push by `who`.
    pub fn by(who: impl Into<String>) -> PushOrigin {
        PushOrigin {
            pushed_by: who.into(),
            rollback_of: None,
        }
    }
}

/// Unix time in milliseconds (the gateway's wall clock).
pub fn unix_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// The store: owns the writer thread. Dropping it without [`Store::close`] still commits
/// (the thread ends when the last handle is gone), but `close` waits and reports errors.
pub struct Store {
    handle: StoreHandle,
    thread: Option<JoinHandle<Result<(), StoreError>>>,
    path: PathBuf,
    boot_epoch: u32,
}

/// Cloneable sender to the writer thread.
#[derive(Clone)]
pub struct StoreHandle {
    tx: mpsc::Sender<StoreMsg>,
    counters: Arc<StoreCounters>,
    durable: Arc<durable::Durable>,
}

/// Messages the channel holds before senders wait (back-pressure on ingest).
pub const CHANNEL_CAPACITY: usize = 1024;

impl Store {
    /// Opens (creating if needed) the database at `path`, creates missing tables and starts
    /// the writer thread. The parent directory is created if missing.
    pub fn open(path: &Path, config: WriterConfig) -> Result<Store, StoreError> {
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() && !dir.exists() {
                std::fs::create_dir_all(dir)?;
            }
        }
        let open_err = |source| StoreError::Open {
            path: path.to_path_buf(),
            source,
        };
        let conn = Connection::open(path).map_err(open_err)?;
        // Before anything writes: a file whose pages are damaged is refused, not extended.
        config
            .integrity_check
            .run(&conn)
            .map_err(|output| StoreError::Integrity {
                path: path.to_path_buf(),
                check: config.integrity_check,
                output,
            })?;
        schema::configure_writer(&conn).map_err(|e| match e {
            rusqlite::Error::InvalidQuery => StoreError::NoWal {
                path: path.to_path_buf(),
            },
            other => open_err(other),
        })?;
        let found = schema::migrate(&conn).map_err(open_err)?;
        if found > schema::SCHEMA_VERSION {
            return Err(StoreError::SchemaTooNew {
                path: path.to_path_buf(),
                found,
                supported: schema::SCHEMA_VERSION,
            });
        }
        let boot_epoch = schema::next_boot_epoch(&conn)?;
        // Pushes a previous run left pending stay pending: the runtime resumes them (or fails
        // those whose deadline passed meanwhile), see `crate::pushes`.
        let counters = Arc::new(StoreCounters::default());
        let durable = Arc::new(durable::Durable::default());
        let writer = writer::Writer::new(conn, config, counters.clone(), durable.clone())?;
        let (tx, rx) = mpsc::channel(CHANNEL_CAPACITY);
        let thread = std::thread::Builder::new()
            .name("store-writer".into())
            .spawn(move || writer.run(rx))
            .map_err(|e| StoreError::Thread(e.to_string()))?;
        Ok(Store {
            handle: StoreHandle {
                tx,
                counters,
                durable,
            },
            thread: Some(thread),
            path: path.to_path_buf(),
            boot_epoch,
        })
    }

    pub fn handle(&self) -> StoreHandle {
        self.handle.clone()
    }

    /// This run's boot epoch (persisted; one more than the previous run's).
    pub fn boot_epoch(&self) -> u32 {
        self.boot_epoch
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn counters(&self) -> &StoreCounters {
        &self.handle.counters
    }

    /// A new read-only connection to this store's database.
    pub fn reader(&self) -> Result<StoreReader, StoreError> {
        StoreReader::open(&self.path)
    }

    /// Commits everything sent so far and stops the writer thread (other handles' later
    /// sends fail with [`StoreError::Closed`]). Blocking: call it off the async runtime.
    pub fn close(self) -> Result<(), StoreError> {
        let Store { handle, thread, .. } = self;
        let flushed = handle.blocking_flush();
        let _ = handle.blocking_send(StoreMsg::Close);
        drop(handle);
        let joined = match thread {
            Some(t) => t
                .join()
                .map_err(|_| StoreError::Thread("writer panicked".into()))?,
            None => Ok(()),
        };
        flushed.and(joined)
    }
}

impl StoreHandle {
    pub fn counters(&self) -> &StoreCounters {
        &self.counters
    }

    /// What the writer has committed per sample stream (for the end-to-end acks).
    pub fn durable(&self) -> Arc<durable::Durable> {
        self.durable.clone()
    }

    /// Queues a message; waits while the channel is full.
    pub async fn send(&self, msg: StoreMsg) -> Result<(), StoreError> {
        self.tx.send(msg).await.map_err(|_| StoreError::Closed)
    }

    /// Blocking form of [`StoreHandle::send`], for threads outside the async runtime.
    pub fn blocking_send(&self, msg: StoreMsg) -> Result<(), StoreError> {
        self.tx.blocking_send(msg).map_err(|_| StoreError::Closed)
    }

    /// Commits everything queued so far.
    pub async fn flush(&self) -> Result<(), StoreError> {
        let (tx, rx) = oneshot::channel();
        self.send(StoreMsg::Flush { reply: tx }).await?;
        rx.await.map_err(|_| StoreError::Closed)?
    }

    /// Blocking form of [`StoreHandle::flush`].
    pub fn blocking_flush(&self) -> Result<(), StoreError> {
        let (tx, rx) = oneshot::channel();
        self.blocking_send(StoreMsg::Flush { reply: tx })?;
        rx.blocking_recv().map_err(|_| StoreError::Closed)?
    }

    /// Records a new calibration session with its first progress (committed before this
    /// returns); the session id.
    pub async fn new_calibration(
        &self,
        session: calibrations::NewSession,
        progress: calibrations::SessionProgress,
    ) -> Result<i64, StoreError> {
        let (tx, rx) = oneshot::channel();
        self.send(StoreMsg::NewCalibration {
            session: Box::new(session),
            progress: Box::new(progress),
            reply: tx,
        })
        .await?;
        rx.await.map_err(|_| StoreError::Closed)?
    }

    /// Records a signed parameter set and a pending push of it made by `origin` (committed
    /// before this returns); the push id.
    pub async fn new_push(&self, set: ParamSet, origin: PushOrigin) -> Result<i64, StoreError> {
        let (tx, rx) = oneshot::channel();
        self.send(StoreMsg::NewPush {
            set,
            origin,
            at_ms: unix_ms(),
            reply: tx,
        })
        .await?;
        rx.await.map_err(|_| StoreError::Closed)?
    }
}

impl StoreHandle {
    /// Records `seq` as the last command seq allocated for `node` (committed before this
    /// returns).
    pub async fn command_seq(
        &self,
        node: borelink_proto::NodeId,
        seq: u64,
    ) -> Result<(), StoreError> {
        let (tx, rx) = oneshot::channel();
        self.send(StoreMsg::CommandSeq {
            node,
            seq,
            reply: tx,
        })
        .await?;
        rx.await.map_err(|_| StoreError::Closed)?
    }
}

#[cfg(test)]
pub(crate) mod tests;
