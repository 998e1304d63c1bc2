//! The byte-stream medium (a serial port, a pseudo-terminal, any `AsyncRead + AsyncWrite`):
//! each frame written whole and flushed, received `0x00`-delimited via [`FrameSplitter`].

use std::collections::VecDeque;

use bytes::Bytes;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use super::{bump, Counters, Link, Rx, Tx};
use crate::config::{Impairment, SerialConfig};
use crate::split::FrameSplitter;
use crate::LinkError;

type BoxRead = Box<dyn AsyncRead + Send + Unpin>;
type BoxWrite = Box<dyn AsyncWrite + Send + Unpin>;

/// The transmit half: the write side of the stream, one frame at a time.
pub(super) struct StreamTx(tokio::sync::Mutex<BoxWrite>);

impl StreamTx {
    /// Writes and flushes `bytes`; a failure is counted and returned.
    pub(super) async fn transmit(
        &self,
        bytes: &[u8],
        counters: &Counters,
    ) -> Result<(), LinkError> {
        let mut w = self.0.lock().await;
        let r = async {
            w.write_all(bytes).await?;
            w.flush().await
        }
        .await;
        match r {
            Ok(()) => {
                bump(&counters.transmissions, 1);
                Ok(())
            }
            Err(e) => {
                bump(&counters.tx_errors, 1);
                Err(e.into())
            }
        }
    }
}

/// The receive half: the read side, the splitter and frames split but not yet returned.
pub(super) struct StreamRx {
    rd: BoxRead,
    splitter: FrameSplitter,
    pending: VecDeque<Bytes>,
}

impl StreamRx {
    /// The next `0x00`-delimited frame. Cancel-safe.
    pub(super) async fn recv(&mut self, c: &Counters) -> Result<Bytes, LinkError> {
        let StreamRx {
            rd,
            splitter,
            pending,
        } = self;
        loop {
            if let Some(f) = pending.pop_front() {
                bump(&c.frames_received, 1);
                bump(&c.bytes_received, f.len() as u64);
                return Ok(f);
            }
            let mut chunk = [0u8; 1024];
            let n = rd.read(&mut chunk).await?;
            if n == 0 {
                return Err(LinkError::Closed);
            }
            let (o, e) = (splitter.oversize(), splitter.empty());
            splitter.push(&chunk[..n], pending);
            bump(&c.dropped_oversize, splitter.oversize() - o);
            bump(&c.dropped_empty, splitter.empty() - e);
        }
    }
}

impl Link {
    /// Open a serial port (8N1, no flow control) carrying `0x00`-delimited frames.
    pub fn serial(cfg: &SerialConfig) -> Result<Link, LinkError> {
        use tokio_serial::SerialPortBuilderExt;
        cfg.validate()?;
        Link::runtime()?;
        let port = tokio_serial::new(&cfg.path, cfg.baud)
            .open_native_async()
            .map_err(|source| LinkError::SerialOpen {
                path: cfg.path.clone(),
                source,
            })?;
        tracing::info!(path = %cfg.path, baud = cfg.baud, "serial link up");
        Link::from_stream(port, cfg.max_frame, &cfg.impairment)
    }

    /// A stream link over any byte stream (a serial port, a pty, an in-memory duplex).
    pub fn from_stream<S>(
        stream: S,
        max_frame: usize,
        impairment: &Impairment,
    ) -> Result<Link, LinkError>
    where
        S: AsyncRead + AsyncWrite + Send + 'static,
    {
        if max_frame < 2 {
            return Err(LinkError::Config(format!("max_frame {max_frame} < 2")));
        }
        impairment.validate()?;
        Link::runtime()?;
        let (rd, wr) = tokio::io::split(stream);
        let tx = Tx::Stream(StreamTx(tokio::sync::Mutex::new(Box::new(wr))));
        let rx = Rx::Stream(StreamRx {
            rd: Box::new(rd),
            splitter: FrameSplitter::new(max_frame),
            pending: VecDeque::new(),
        });
        Ok(Link::build(tx, rx, None, (max_frame, 0), impairment))
    }
}
