//! The UDP medium: one socket, a peer list that is both the broadcast set and the receive
//! filter (changeable at run time), datagrams of one or more packed frames.

use std::collections::{HashSet, VecDeque};
use std::net::SocketAddr;
use std::sync::Arc;

use bytes::Bytes;
use tokio::net::UdpSocket;

use super::{bump, Counters, Link, Rx, Tx};
use crate::config::UdpConfig;
use crate::pack::split_datagram;
use crate::LinkError;

/// Receive buffer of a UDP link: the largest UDP payload, so a datagram is never cut
/// whatever its sender packs (frames in it are still bounded by `max_frame`).
const MAX_DATAGRAM: usize = 65_536;

/// The transmit half: the socket and the peers every datagram goes to.
pub(super) struct UdpTx {
    sock: Arc<UdpSocket>,
    peers: std::sync::RwLock<Arc<[SocketAddr]>>,
}

impl UdpTx {
    fn count(counters: &Counters, r: std::io::Result<usize>, peer: &SocketAddr) {
        match r {
            Ok(_) => bump(&counters.transmissions, 1),
            Err(e) => {
                bump(&counters.tx_errors, 1);
                tracing::debug!(%peer, error = %e, "udp send failed");
            }
        }
    }

    /// Sends `bytes` to every peer; per-peer failures are counted, never returned.
    pub(super) async fn transmit(
        &self,
        bytes: &[u8],
        counters: &Counters,
    ) -> Result<(), LinkError> {
        let (sock, peers) = (&self.sock, &self.peers);
        // Without waiting first: a loopback or LAN socket almost always has room, so
        // the common case is one system call per peer and no future; the peers
        // whose send would block are then awaited in turn.
        let mut blocked = Vec::new();
        {
            let peers = peers.read().unwrap_or_else(|p| p.into_inner());
            for p in peers.iter() {
                match sock.try_send_to(bytes, *p) {
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => blocked.push(*p),
                    r => Self::count(counters, r, p),
                }
            }
        }
        for p in &blocked {
            let r = sock.send_to(bytes, p).await;
            Self::count(counters, r, p);
        }
        Ok(())
    }
}

/// The receive half: the socket, the source filter and the frames of the last datagram.
pub(super) struct UdpRx {
    sock: Arc<UdpSocket>,
    peers: HashSet<SocketAddr>,
    accept_unlisted: bool,
    buf: Vec<u8>,
    /// Frames of the last datagram not yet returned, with its source.
    pending: VecDeque<(Bytes, SocketAddr)>,
}

impl UdpRx {
    /// The next frame and its source. Cancel-safe.
    pub(super) async fn recv(
        &mut self,
        c: &Counters,
        max: usize,
    ) -> Result<(Bytes, SocketAddr), LinkError> {
        let UdpRx {
            sock,
            peers,
            accept_unlisted,
            buf,
            pending,
        } = self;
        loop {
            if let Some((f, src)) = pending.pop_front() {
                bump(&c.frames_received, 1);
                bump(&c.bytes_received, f.len() as u64);
                return Ok((f, src));
            }
            let (n, src) = match sock.recv_from(buf).await {
                Ok(x) => x,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::ConnectionReset
                    ) =>
                {
                    bump(&c.rx_errors, 1);
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            if !*accept_unlisted && !peers.contains(&src) {
                bump(&c.dropped_unlisted, 1);
                tracing::trace!(%src, "datagram from unlisted source dropped");
                continue;
            }
            bump(&c.datagrams_received, 1);
            if n == 0 {
                bump(&c.dropped_empty, 1);
                continue;
            }
            let datagram = Bytes::copy_from_slice(&buf[..n]);
            let mut at = 0;
            for chunk in split_datagram(&datagram) {
                let len = chunk.len();
                if chunk == [0] {
                    bump(&c.dropped_empty, 1);
                } else if len > max {
                    bump(&c.dropped_oversize, 1);
                } else {
                    pending.push_back((datagram.slice(at..at + len), src));
                }
                at += len;
            }
        }
    }
}

impl Link {
    /// Bind a UDP link.
    pub async fn udp(cfg: &UdpConfig) -> Result<Link, LinkError> {
        cfg.validate()?;
        let sock = UdpSocket::bind(cfg.bind)
            .await
            .map_err(|source| LinkError::Bind {
                addr: cfg.bind,
                source,
            })?;
        let local = sock.local_addr()?;
        let sock = Arc::new(sock);
        let tx = Tx::Udp(UdpTx {
            sock: sock.clone(),
            peers: std::sync::RwLock::new(cfg.peers.clone().into()),
        });
        let rx = Rx::Udp(UdpRx {
            sock,
            peers: cfg.peers.iter().copied().collect(),
            accept_unlisted: cfg.accept_unlisted,
            // Any datagram, whatever the sender packs; frames are bounded one by one.
            buf: vec![0; MAX_DATAGRAM],
            pending: VecDeque::new(),
        });
        tracing::info!(bind = %local, peers = cfg.peers.len(), pack_bytes = cfg.pack_bytes, "udp link up");
        Ok(Link::build(
            tx,
            rx,
            Some(local),
            (cfg.max_frame, cfg.pack_bytes),
            &cfg.impairment,
        ))
    }

    /// Change the UDP peers ("radio range") at run time, for sending and for the receive
    /// filter. Errors on a stream link or a peer listed twice.
    pub fn set_peers(&mut self, new: Vec<SocketAddr>) -> Result<(), LinkError> {
        for (i, p) in new.iter().enumerate() {
            if new[..i].contains(p) {
                return Err(LinkError::Config(format!("peer {p} listed twice")));
            }
        }
        let (Tx::Udp(tx), Rx::Udp(rx)) = (&self.sender.0.core.tx, &mut self.rx) else {
            return Err(LinkError::Config("set_peers on a stream link".into()));
        };
        rx.peers = new.iter().copied().collect();
        *tx.peers.write().unwrap_or_else(|p| p.into_inner()) = new.into();
        Ok(())
    }
}
