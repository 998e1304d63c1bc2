//! The tokio side of a link: [`Link`] owns the receive half and a clonable [`LinkSender`]
//! for the transmit half, executes the [`Impairer`]'s plans (the sender waits out rate-limit
//! pacing; delayed copies are delivered by a background task in arrival order) and keeps
//! counters ([`LinkStats`]).
//!
//! - UDP: `send` transmits one datagram to every configured peer; `send_batch` packs frames
//!   ready together into datagrams of at most `pack_bytes` ([`crate::pack`]); `recv` returns
//!   the frames of each datagram from a listed peer (others dropped and counted unless
//!   `accept_unlisted`), one by one. Frames longer than `max_frame` or empty are dropped
//!   and counted.
//! - Byte stream (serial, pseudo-terminal, any `AsyncRead + AsyncWrite`): `send` writes the
//!   frame, which must end with its only `0x00`; `recv` returns the next `0x00`-delimited
//!   chunk via [`FrameSplitter`].
//!
//! The media are in `udp` and `stream`; this module owns what they share: the
//! sender, the impairment and delay task, the counters and the receive dispatch.
//!
//! `recv` is cancel-safe (usable in `tokio::select!`). `send` is not: a send dropped while it
//! waits for the rate limit loses that frame (it is still counted as sent).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bytes::Bytes;
use tokio::sync::mpsc;
use tokio::time::{sleep_until, Instant};

use crate::config::{Impairment, LinkConfig};
use crate::impair::{ImpairStats, Impairer};
use crate::pack::{packable, Packer};
use crate::LinkError;

mod stream;
mod udp;

use stream::{StreamRx, StreamTx};
use udp::{UdpRx, UdpTx};

/// Most delayed copies in flight at once; more are dropped and counted (`delay_overflow`).
pub const MAX_IN_FLIGHT: usize = 4096;

/// A snapshot of a link's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames accepted by `send` and `send_batch`.
    pub frames_sent: u64,
    /// Bytes accepted by `send` and `send_batch`.
    pub bytes_sent: u64,
    /// Units handed to the impairment and the medium (UDP: datagrams, each to every
    /// peer; a stream: frames). Below `frames_sent` when frames were packed.
    pub datagrams_sent: u64,
    /// Copies put on the medium (UDP: one per peer per copy; stream: one per copy).
    pub transmissions: u64,
    /// Medium write failures (UDP: per peer).
    pub tx_errors: u64,
    /// Frames returned by `recv`.
    pub frames_received: u64,
    /// UDP datagrams received from listed peers (each one or more frames).
    pub datagrams_received: u64,
    /// Bytes returned by `recv`.
    pub bytes_received: u64,
    /// UDP datagrams from sources not in `peers`, dropped.
    pub dropped_unlisted: u64,
    /// Datagrams or stream chunks over `max_frame`, dropped.
    pub dropped_oversize: u64,
    /// Empty datagrams and lone stream delimiters, skipped.
    pub dropped_empty: u64,
    /// Transient receive errors (e.g. ICMP-reported refusals), skipped.
    pub rx_errors: u64,
    /// Delayed copies dropped because [`MAX_IN_FLIGHT`] were already pending.
    pub delay_overflow: u64,
    /// What the impairment did (all zero without impairment).
    pub impairment: ImpairStats,
}

/// Why the link dropped what it received before it became a frame: one reason per
/// `LinkStats::dropped_*` counter. `as_str()` is the stable name a metrics exporter labels
/// its series with (the gateway's `borelink_link_dropped_total{reason}`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LinkDrop {
    /// A UDP datagram from a source not in `peers` ([`LinkStats::dropped_unlisted`]).
    Unlisted,
    /// A datagram or stream chunk over `max_frame` ([`LinkStats::dropped_oversize`]).
    Oversize,
    /// An empty datagram or a lone stream delimiter ([`LinkStats::dropped_empty`]).
    Empty,
}

impl LinkDrop {
    /// Every reason, in a fixed order.
    pub const ALL: [LinkDrop; 3] = [LinkDrop::Unlisted, LinkDrop::Oversize, LinkDrop::Empty];

    /// The reason's stable name.
    pub const fn as_str(self) -> &'static str {
        match self {
            LinkDrop::Unlisted => "unlisted_source",
            LinkDrop::Oversize => "oversize",
            LinkDrop::Empty => "empty",
        }
    }
}

impl LinkStats {
    /// The drop counter of one reason.
    pub fn dropped(&self, reason: LinkDrop) -> u64 {
        match reason {
            LinkDrop::Unlisted => self.dropped_unlisted,
            LinkDrop::Oversize => self.dropped_oversize,
            LinkDrop::Empty => self.dropped_empty,
        }
    }
}

#[derive(Default)]
pub(super) struct Counters {
    frames_sent: AtomicU64,
    bytes_sent: AtomicU64,
    datagrams_sent: AtomicU64,
    transmissions: AtomicU64,
    tx_errors: AtomicU64,
    frames_received: AtomicU64,
    datagrams_received: AtomicU64,
    bytes_received: AtomicU64,
    dropped_unlisted: AtomicU64,
    dropped_oversize: AtomicU64,
    dropped_empty: AtomicU64,
    rx_errors: AtomicU64,
    delay_overflow: AtomicU64,
}

pub(super) fn bump(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}

/// The transmit half of a medium.
enum Tx {
    Udp(UdpTx),
    Stream(StreamTx),
}

/// The transmit side shared by senders and the delay task.
struct TxCore {
    tx: Tx,
    counters: Arc<Counters>,
}

impl TxCore {
    async fn transmit(&self, bytes: &[u8]) -> Result<(), LinkError> {
        match &self.tx {
            Tx::Udp(u) => u.transmit(bytes, &self.counters).await,
            Tx::Stream(st) => st.transmit(bytes, &self.counters).await,
        }
    }
}

struct Shared {
    core: Arc<TxCore>,
    max_frame: usize,
    /// Packing bound of a UDP link (0: none, and always 0 on a stream).
    pack_bytes: usize,
    stream: bool,
    impairer: Option<Mutex<Impairer>>,
    origin: Instant,
    delayed: Option<mpsc::Sender<(Duration, Vec<u8>)>>,
}

/// A clonable handle that sends on a link (for tasks other than the receiver's).
#[derive(Clone)]
pub struct LinkSender(Arc<Shared>);

impl std::fmt::Debug for LinkSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkSender")
            .field("max_frame", &self.0.max_frame)
            .field("stream", &self.0.stream)
            .finish_non_exhaustive()
    }
}

impl LinkSender {
    /// Broadcast one frame on the medium (subject to the impairment).
    pub async fn send(&self, frame: &[u8]) -> Result<(), LinkError> {
        self.check(frame)?;
        let c = &self.0.core.counters;
        bump(&c.frames_sent, 1);
        bump(&c.bytes_sent, frame.len() as u64);
        self.send_unit(frame).await
    }

    /// Largest datagram `send_batch` packs frames into (0: one frame per send, as on a
    /// stream or with `pack_bytes = 0`). Callers collecting ready frames cut their batches
    /// with a [`crate::Packer`] of this budget.
    pub fn pack_budget(&self) -> usize {
        self.0.pack_bytes
    }

    /// Broadcast frames that are ready together: on a packing UDP link as few datagrams as
    /// [`crate::Packer`] cuts them into (the impairment applies per datagram), otherwise
    /// one frame at a time. Every frame is checked first; if one is refused, none is sent.
    pub async fn send_batch(&self, frames: Vec<Vec<u8>>) -> Result<(), LinkError> {
        for f in &frames {
            self.check(f)?;
        }
        let c = &self.0.core.counters;
        bump(&c.frames_sent, frames.len() as u64);
        bump(
            &c.bytes_sent,
            frames.iter().map(|f| f.len() as u64).sum::<u64>(),
        );
        let mut packer = Packer::new(self.0.pack_bytes);
        let mut result = Ok(());
        let send = |batch: Vec<Vec<u8>>| async move {
            match batch.as_slice() {
                [one] => self.send_unit(one).await,
                many => self.send_unit(&many.concat()).await,
            }
        };
        for f in frames {
            if let Some(batch) = packer.push(f) {
                result = result.and(send(batch).await);
            }
        }
        if let Some(batch) = packer.take() {
            result = result.and(send(batch).await);
        }
        result
    }

    fn check(&self, frame: &[u8]) -> Result<(), LinkError> {
        let s = &*self.0;
        if frame.is_empty() || frame.len() > s.max_frame {
            return Err(LinkError::FrameSize {
                len: frame.len(),
                max: s.max_frame,
            });
        }
        // A stream needs the delimiter; a datagram may omit it, but a 0x00 inside a frame
        // would make the receiver split it there.
        let inner_zero = frame[..frame.len() - 1].contains(&0);
        if inner_zero || (s.stream && !packable(frame)) {
            return Err(LinkError::NotDelimited);
        }
        Ok(())
    }

    /// One datagram (or stream frame) through the impairment onto the medium.
    async fn send_unit(&self, frame: &[u8]) -> Result<(), LinkError> {
        let s = &*self.0;
        let c = &s.core.counters;
        bump(&c.datagrams_sent, 1);
        let Some(imp) = &s.impairer else {
            return s.core.transmit(frame).await;
        };
        let now = Instant::now();
        let plan = imp
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .plan(now - s.origin, frame);
        let done = s.origin + plan.tx_done;
        if done > now {
            sleep_until(done).await;
        }
        for d in plan.deliveries {
            if d.at <= plan.tx_done {
                s.core.transmit(&d.bytes).await?;
            } else if let Some(q) = &s.delayed {
                if q.try_send((d.at, d.bytes)).is_err() {
                    bump(&c.delay_overflow, 1);
                }
            }
        }
        Ok(())
    }

    /// Counters so far (shared with the [`Link`]).
    pub fn stats(&self) -> LinkStats {
        let c = &self.0.core.counters;
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkStats {
            frames_sent: g(&c.frames_sent),
            bytes_sent: g(&c.bytes_sent),
            datagrams_sent: g(&c.datagrams_sent),
            transmissions: g(&c.transmissions),
            tx_errors: g(&c.tx_errors),
            frames_received: g(&c.frames_received),
            datagrams_received: g(&c.datagrams_received),
            bytes_received: g(&c.bytes_received),
            dropped_unlisted: g(&c.dropped_unlisted),
            dropped_oversize: g(&c.dropped_oversize),
            dropped_empty: g(&c.dropped_empty),
            rx_errors: g(&c.rx_errors),
            delay_overflow: g(&c.delay_overflow),
            impairment: self
                .0
                .impairer
                .as_ref()
                .map(|m| m.lock().unwrap_or_else(|p| p.into_inner()).stats())
                .unwrap_or_default(),
        }
    }
}

/// Delivers delayed copies at their arrival time, earliest first (ties in send order).
async fn delay_task(
    core: Arc<TxCore>,
    origin: Instant,
    mut rx: mpsc::Receiver<(Duration, Vec<u8>)>,
) {
    let mut heap: BinaryHeap<Reverse<(Duration, u64, Vec<u8>)>> = BinaryHeap::new();
    let mut seq = 0u64;
    let mut open = true;
    loop {
        let next = heap.peek().map(|Reverse((at, _, _))| origin + *at);
        if !open && next.is_none() {
            return;
        }
        tokio::select! {
            m = rx.recv(), if open => match m {
                Some((at, bytes)) => {
                    if heap.len() >= MAX_IN_FLIGHT {
                        bump(&core.counters.delay_overflow, 1);
                    } else {
                        heap.push(Reverse((at, seq, bytes)));
                        seq += 1;
                    }
                }
                None => open = false,
            },
            _ = sleep_until(next.unwrap_or_else(Instant::now)), if next.is_some() => {
                if let Some(Reverse((_, _, bytes))) = heap.pop() {
                    if let Err(e) = core.transmit(&bytes).await {
                        tracing::debug!(error = %e, "delayed transmit failed");
                    }
                }
            }
        }
    }
}

/// The receive half of a medium.
enum Rx {
    Udp(UdpRx),
    Stream(StreamRx),
}

/// One medium: receive here, send here or through [`Link::sender`] clones.
pub struct Link {
    sender: LinkSender,
    rx: Rx,
    local_addr: Option<SocketAddr>,
    max_frame: usize,
}

impl Link {
    /// Open the configured medium.
    pub async fn open(cfg: &LinkConfig) -> Result<Link, LinkError> {
        match cfg {
            LinkConfig::Udp(c) => Link::udp(c).await,
            LinkConfig::Serial(c) => Link::serial(c),
        }
    }

    /// Fails unless called inside a tokio runtime (the delay task and the sockets need one).
    fn runtime() -> Result<(), LinkError> {
        tokio::runtime::Handle::try_current()
            .map(|_| ())
            .map_err(|_| LinkError::Config("a link must be opened inside a tokio runtime".into()))
    }

    /// `(max_frame, pack_bytes)` are the frame bound and the packing bound.
    fn build(
        tx: Tx,
        rx: Rx,
        local_addr: Option<SocketAddr>,
        (max_frame, pack_bytes): (usize, usize),
        impairment: &Impairment,
    ) -> Link {
        let stream = matches!(tx, Tx::Stream(_));
        let core = Arc::new(TxCore {
            tx,
            counters: Arc::new(Counters::default()),
        });
        let origin = Instant::now();
        let delayed = if impairment.delays() {
            let (qtx, qrx) = mpsc::channel(MAX_IN_FLIGHT);
            tokio::spawn(delay_task(core.clone(), origin, qrx));
            Some(qtx)
        } else {
            None
        };
        let impairer =
            (!impairment.is_none()).then(|| Mutex::new(Impairer::new(impairment.clone())));
        Link {
            sender: LinkSender(Arc::new(Shared {
                core,
                max_frame,
                pack_bytes,
                stream,
                impairer,
                origin,
                delayed,
            })),
            rx,
            local_addr,
            max_frame,
        }
    }

    /// The bound UDP address (None for stream links).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local_addr
    }

    /// Largest frame this link carries.
    pub fn max_frame(&self) -> usize {
        self.max_frame
    }

    /// A clonable sender for this link.
    pub fn sender(&self) -> LinkSender {
        self.sender.clone()
    }

    /// Broadcast one frame (see [`LinkSender::send`]).
    pub async fn send(&self, frame: &[u8]) -> Result<(), LinkError> {
        self.sender.send(frame).await
    }

    /// Counters so far.
    pub fn stats(&self) -> LinkStats {
        self.sender.stats()
    }

    /// The next frame's bytes. Cancel-safe.
    pub async fn recv(&mut self) -> Result<Bytes, LinkError> {
        Ok(self.recv_from().await?.0)
    }

    /// The next frame's bytes and, on UDP, its source address. Cancel-safe.
    pub async fn recv_from(&mut self) -> Result<(Bytes, Option<SocketAddr>), LinkError> {
        let c = &self.sender.0.core.counters;
        match &mut self.rx {
            Rx::Udp(u) => u
                .recv(c, self.max_frame)
                .await
                .map(|(f, src)| (f, Some(src))),
            Rx::Stream(st) => st.recv(c).await.map(|f| (f, None)),
        }
    }
}
