//! Tests of the shared daemon loop over loopback UDP.

use super::*;
use borelink_link::{LinkConfig, UdpConfig};
use borelink_net::{Gateway, GatewayConfig, GatewayEvent};
use std::time::Duration;

/// The burst drain of the loop: `ready_now(link.recv())` returns each datagram already
/// waiting, then `None` without blocking, and a later `recv` still gets the next.
#[tokio::test]
async fn ready_now_drains_waiting_datagrams_without_blocking() {
    assert_eq!(ready_now(async { 7 }), Some(7));
    assert_eq!(ready_now(std::future::pending::<()>()), None);
    let rx = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = rx.local_addr().unwrap();
    let mut buf = [0u8; 16];
    assert!(ready_now(rx.recv_from(&mut buf)).is_none());
    for i in 0..3u8 {
        tx.send_to(&[i], to).unwrap();
    }
    // The first arrives through the normal (waking) path, like the loop's select.
    let (n, _) = rx.recv_from(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], &[0]);
    let mut drained = Vec::new();
    for _ in 0..50 {
        match ready_now(rx.recv_from(&mut buf)) {
            Some(Ok((n, _))) => drained.push(buf[..n].to_vec()),
            _ if drained.len() == 2 => break,
            // Loopback delivery is synchronous, but let the reactor see readiness.
            _ => tokio::task::yield_now().await,
        }
    }
    assert_eq!(drained, vec![vec![1u8], vec![2u8]]);
    assert!(ready_now(rx.recv_from(&mut buf)).is_none());
    tx.send_to(&[9], to).unwrap();
    let (n, _) = rx.recv_from(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], &[9]);
}

/// A gateway driven by the loop beacons through the transmitter: the peer hears a
/// datagram, the driver reports the send done, and the machine's timer keeps running.
#[tokio::test]
async fn driver_transmits_and_reports_the_send() {
    let peer = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let cfg = LinkConfig::Udp(UdpConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        peers: vec![peer.local_addr().unwrap()],
        accept_unlisted: false,
        max_frame: borelink_link::DEFAULT_MAX_FRAME,
        pack_bytes: borelink_link::DEFAULT_PACK_BYTES,
        impairment: Default::default(),
    });
    let link = Link::open(&cfg).await.unwrap();
    let mut d = Driver::new(Gateway::new(GatewayConfig::default(), Instant::ZERO), link);
    let mut events: Vec<GatewayEvent> = Vec::new();
    let mut sent = 0;
    let mut timers = 0;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while sent == 0 && tokio::time::Instant::now() < deadline {
        d.pump(&mut events);
        match d.next(std::future::pending::<()>()).await {
            Input::Sent { frames, result } => {
                assert!(result.is_ok());
                assert!(frames >= 1);
                sent += frames;
            }
            Input::Timer => timers += 1,
            other => panic!("unexpected input {other:?}"),
        }
    }
    assert!(sent >= 1, "no datagram sent ({timers} timers)");
    let mut buf = [0u8; 2048];
    let n = tokio::time::timeout(Duration::from_secs(1), peer.recv(&mut buf))
        .await
        .expect("the peer hears the datagram")
        .unwrap();
    assert!(n > 0 && buf[n - 1] == 0, "a 0x00-terminated frame");
    // The owner's input is served too (other ready inputs may come first).
    let mut owner = None;
    for _ in 0..100 {
        if let Input::Owner(v) = d.next(async { 5 }).await {
            owner = Some(v);
            break;
        }
        d.pump(&mut events);
    }
    assert_eq!(owner, Some(5));
    d.close().await;
}
