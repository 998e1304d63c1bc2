//! Loopback UDP as the daemons' link does it, for the bench threads: frames ready together
//! packed into datagrams sent to every peer, datagrams split into frames, and the
//! non-blocking burst receive (a wait, then everything waiting up to [`RX_BURST`]).

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use borelink_link::{split_datagram, Packer};
use borelink_net::Transmit;

/// Transmits everything `poll` yields as the daemons' UDP link does: frames ready together
/// packed into datagrams of at most `pack_bytes` (0 = one frame per datagram), each sent to
/// every peer.
pub(super) fn transmit_all(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    pack_bytes: usize,
    mut poll: impl FnMut() -> Option<Transmit>,
) {
    let mut packer = Packer::new(pack_bytes);
    while let Some(t) = poll() {
        if let Some(batch) = packer.push(t.bytes) {
            send_datagram(sock, peers, &batch);
        }
    }
    if let Some(batch) = packer.take() {
        send_datagram(sock, peers, &batch);
    }
}

pub(super) fn send_datagram(sock: &UdpSocket, peers: &[SocketAddr], frames: &[Vec<u8>]) {
    let joined;
    let bytes = match frames {
        [one] => one.as_slice(),
        many => {
            joined = many.concat();
            joined.as_slice()
        }
    };
    for p in peers {
        // Refusals (a peer not up yet) are the medium's business, like a lost frame.
        let _ = sock.send_to(bytes, p);
    }
}

/// Hands every frame of one datagram to `handle` (empty frames skipped).
pub(super) fn each_frame(datagram: &[u8], mut handle: impl FnMut(&[u8])) {
    for f in split_datagram(datagram) {
        if f != [0] {
            handle(f);
        }
    }
}

/// Most datagrams handled per wake-up before the machine transmits (like the daemon's
/// `RX_BURST`): a burst is acknowledged with one link ack instead of one ack per frame.
pub const RX_BURST: usize = 64;

/// One datagram from a listed peer if one is waiting (the socket is non-blocking).
pub(super) fn try_recv_listed(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    buf: &mut [u8],
) -> Option<usize> {
    // Bounded: unlisted senders are skipped, at most a burst of them.
    for _ in 0..RX_BURST {
        match sock.recv_from(buf) {
            Ok((n, from)) if peers.contains(&from) => return Some(n),
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return None,
            // ICMP-reported refusals (a peer not up yet) and the like: skip.
            Err(_) => continue,
        }
    }
    None
}

/// Waits up to `timeout` for a datagram from a listed peer, then hands it and every other
/// one already waiting (up to [`RX_BURST`]) to `handle`: a wake-up handles the whole burst
/// before the caller transmits.
pub(super) fn recv_burst(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    buf: &mut [u8],
    timeout: Duration,
    mut handle: impl FnMut(&[u8]),
) {
    let Some(n) = recv_listed(sock, peers, buf, timeout) else {
        return;
    };
    handle(&buf[..n]);
    for _ in 0..RX_BURST {
        let Some(n) = try_recv_listed(sock, peers, buf) else {
            break;
        };
        handle(&buf[..n]);
    }
}

/// Waits for one datagram from a listed peer until `timeout` (µs resolution, `ppoll`);
/// `None` on timeout. The socket must be non-blocking.
pub(super) fn recv_listed(
    sock: &UdpSocket,
    peers: &[SocketAddr],
    buf: &mut [u8],
    timeout: Duration,
) -> Option<usize> {
    if let Some(n) = try_recv_listed(sock, peers, buf) {
        return Some(n);
    }
    use std::os::fd::AsRawFd;
    let mut pfd = libc::pollfd {
        fd: sock.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let t = timeout.max(Duration::from_micros(20));
    let ts = libc::timespec {
        tv_sec: t.as_secs() as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd for the call's duration, a valid timespec, no signal mask.
    let ready = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if ready > 0 {
        try_recv_listed(sock, peers, buf)
    } else {
        None
    }
}

/// A loopback UDP port free right now (bound, then released for a daemon to bind).
pub fn free_port() -> std::io::Result<SocketAddr> {
    UdpSocket::bind("127.0.0.1:0")?.local_addr()
}

pub fn bind_loopback() -> std::io::Result<UdpSocket> {
    UdpSocket::bind("127.0.0.1:0")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// The machines' receive path: a wait returns the first datagram from a listed peer,
    /// the burst drain returns the others without blocking (skipping unlisted senders),
    /// then `None` at once; an empty wait ends at its timeout.
    #[test]
    fn burst_drain_returns_waiting_datagrams_then_none_without_blocking() {
        let rx = bind_loopback().unwrap();
        rx.set_nonblocking(true).unwrap();
        let (peer, stranger) = (bind_loopback().unwrap(), bind_loopback().unwrap());
        let peers = vec![peer.local_addr().unwrap()];
        let to = rx.local_addr().unwrap();
        let mut buf = [0u8; 64];
        let t = Instant::now();
        assert_eq!(
            recv_listed(&rx, &peers, &mut buf, Duration::from_millis(30)),
            None
        );
        assert!(
            t.elapsed() >= Duration::from_millis(25),
            "{:?}",
            t.elapsed()
        );
        peer.send_to(&[1], to).unwrap();
        stranger.send_to(&[99], to).unwrap();
        peer.send_to(&[2, 2], to).unwrap();
        peer.send_to(&[3, 3, 3], to).unwrap();
        assert_eq!(
            recv_listed(&rx, &peers, &mut buf, Duration::from_secs(2)),
            Some(1)
        );
        let mut got = Vec::new();
        for _ in 0..200 {
            match try_recv_listed(&rx, &peers, &mut buf) {
                Some(n) => got.push(buf[..n].to_vec()),
                None if got.len() == 2 => break,
                // Loopback delivery is synchronous, but do not depend on it.
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        assert_eq!(got, vec![vec![2u8, 2], vec![3u8, 3, 3]]);
        // Nothing more will come: a blocking read would hang here.
        assert_eq!(try_recv_listed(&rx, &peers, &mut buf), None);
    }
}
