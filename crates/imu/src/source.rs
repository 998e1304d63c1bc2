//! Async VN-100 source (feature `serial`): reads a serial port (or any `AsyncRead`, e.g. one
//! end of a pseudo-terminal pair in tests), feeds the sync [`VnParser`] and hands out
//! [`Sample`]s stamped with host receive time (seconds since the source was created, tokio
//! clock). It lives in this crate, behind a feature, so the parser stays sync and sans-IO and
//! the link crate stays a pure frame mover.

use std::collections::VecDeque;

use tokio::io::{AsyncRead, AsyncReadExt};
use tokio::time::Instant;

use crate::config::VectornavConfig;
use crate::vectornav::{VnError, VnParser, VnStats};
use crate::Sample;

/// Failure of the byte source itself (parse errors are [`VnError`] values).
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The serial port could not be opened.
    #[error("cannot open {port}: {source}")]
    Open {
        /// The device path.
        port: String,
        /// Why.
        source: tokio_serial::Error,
    },
    /// Reading failed.
    #[error("read: {0}")]
    Io(#[from] std::io::Error),
    /// The byte stream ended.
    #[error("end of stream")]
    Eof,
}

/// A VN-100 sample stream over any async byte reader.
pub struct VectornavSource<R> {
    reader: R,
    parser: VnParser,
    pending: VecDeque<(f64, Result<crate::VnImu, VnError>)>,
    start: Instant,
}

impl VectornavSource<tokio_serial::SerialStream> {
    /// Open the configured serial port (8N1, no flow control).
    pub fn open(cfg: &VectornavConfig) -> Result<Self, SourceError> {
        use tokio_serial::SerialPortBuilderExt;
        let port = tokio_serial::new(&cfg.port, cfg.baud)
            .open_native_async()
            .map_err(|source| SourceError::Open {
                port: cfg.port.clone(),
                source,
            })?;
        Ok(Self::new(port))
    }
}

impl<R: AsyncRead + Unpin> VectornavSource<R> {
    /// Wrap a byte reader.
    pub fn new(reader: R) -> Self {
        VectornavSource {
            reader,
            parser: VnParser::new(),
            pending: VecDeque::new(),
            start: Instant::now(),
        }
    }

    /// Parser counters (parsed, ignored, errors, …).
    pub fn stats(&self) -> VnStats {
        self.parser.stats()
    }

    /// The next parsed line, sample or parse error. Cancel-safe: bytes already read are kept.
    pub async fn next_event(&mut self) -> Result<Result<Sample, VnError>, SourceError> {
        loop {
            if let Some((t, r)) = self.pending.pop_front() {
                return Ok(r.map(|m| m.to_sample(t)));
            }
            let mut chunk = [0u8; 512];
            let n = self.reader.read(&mut chunk).await?;
            if n == 0 {
                return Err(SourceError::Eof);
            }
            let t = self.start.elapsed().as_secs_f64();
            let mut out = Vec::new();
            self.parser.feed(&chunk[..n], &mut out);
            self.pending.extend(out.into_iter().map(|r| (t, r)));
        }
    }

    /// The next good sample; malformed lines are skipped (logged at debug, counted in
    /// [`Self::stats`]).
    pub async fn next_sample(&mut self) -> Result<Sample, SourceError> {
        loop {
            match self.next_event().await? {
                Ok(s) => return Ok(s),
                Err(e) => tracing::debug!(error = %e, "VN-100 line rejected"),
            }
        }
    }
}
