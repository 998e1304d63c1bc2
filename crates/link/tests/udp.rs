//! UDP link integration tests on loopback (ephemeral ports): broadcast to the listed peers,
//! range modelled by the peer lists, unlisted/oversize datagrams dropped and counted,
//! frames packed into datagrams and split again,
//! impairment over a real socket (exact, seeded), rate-limit pacing on the paused tokio clock.

use std::net::SocketAddr;
use std::time::Duration;

use borelink_link::{Impairment, Link, LinkConfig, UdpConfig};
use tokio::time::{timeout, Instant};

const WAIT: Duration = Duration::from_secs(2);
const QUIET: Duration = Duration::from_millis(150);

fn any() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

async fn link(imp: Impairment) -> Link {
    let mut cfg = UdpConfig::new(any(), vec![]);
    cfg.impairment = imp;
    Link::open(&LinkConfig::Udp(cfg)).await.unwrap()
}

fn addr(l: &Link) -> SocketAddr {
    l.local_addr().unwrap()
}

#[tokio::test]
async fn broadcast_reaches_listed_peers_only() {
    let mut a = link(Impairment::default()).await;
    let mut b = link(Impairment::default()).await;
    let mut c = link(Impairment::default()).await;
    // A chain B - A - C: A hears both, B and C only hear A.
    a.set_peers(vec![addr(&b), addr(&c)]).unwrap();
    b.set_peers(vec![addr(&a)]).unwrap();
    c.set_peers(vec![addr(&a)]).unwrap();

    a.send(b"from a").await.unwrap();
    assert_eq!(
        &timeout(WAIT, b.recv()).await.unwrap().unwrap()[..],
        b"from a"
    );
    assert_eq!(
        &timeout(WAIT, c.recv()).await.unwrap().unwrap()[..],
        b"from a"
    );
    assert_eq!(a.stats().transmissions, 2);

    b.send(b"from b").await.unwrap();
    let (got, src) = timeout(WAIT, a.recv_from()).await.unwrap().unwrap();
    assert_eq!((&got[..], src), (&b"from b"[..], Some(addr(&b))));
    // C is out of B's range.
    assert!(timeout(QUIET, c.recv()).await.is_err());

    // Something C does not list sends to C: dropped and counted.
    let mut d = link(Impairment::default()).await;
    d.set_peers(vec![addr(&c)]).unwrap();
    d.send(b"stranger").await.unwrap();
    assert!(timeout(QUIET, c.recv()).await.is_err());
    assert_eq!(c.stats().dropped_unlisted, 1);
    assert_eq!(c.stats().frames_received, 1);
}

#[tokio::test]
async fn accept_unlisted_when_configured() {
    let mut cfg = UdpConfig::new(any(), vec![]);
    cfg.accept_unlisted = true;
    let mut a = Link::udp(&cfg).await.unwrap();
    let raw = tokio::net::UdpSocket::bind(any()).await.unwrap();
    raw.send_to(b"hi", addr(&a)).await.unwrap();
    assert_eq!(&timeout(WAIT, a.recv()).await.unwrap().unwrap()[..], b"hi");
}

#[tokio::test]
async fn oversize_and_empty_datagrams_dropped() {
    let raw = tokio::net::UdpSocket::bind(any()).await.unwrap();
    let mut cfg = UdpConfig::new(any(), vec![raw.local_addr().unwrap()]);
    cfg.max_frame = 100;
    let mut a = Link::udp(&cfg).await.unwrap();
    raw.send_to(&[1u8; 101], addr(&a)).await.unwrap();
    raw.send_to(&[], addr(&a)).await.unwrap();
    raw.send_to(&[2u8; 100], addr(&a)).await.unwrap();
    let got = timeout(WAIT, a.recv()).await.unwrap().unwrap();
    assert_eq!(got.len(), 100);
    let s = a.stats();
    assert_eq!(
        (s.dropped_oversize, s.dropped_empty, s.frames_received),
        (1, 1, 1)
    );
    // Sending beyond the bound is refused, and so is a 0x00 inside a frame (the receiver
    // would split it there).
    assert!(a.send(&[1u8; 101]).await.is_err());
    assert!(a.send(&[]).await.is_err());
    assert!(matches!(
        a.send(&[1, 0, 2]).await,
        Err(borelink_link::LinkError::NotDelimited)
    ));
}

fn delimited(len: usize, fill: u8) -> Vec<u8> {
    let mut f = vec![fill; len - 1];
    f.push(0);
    f
}

#[tokio::test]
async fn frames_ready_together_share_a_datagram_and_arrive_one_by_one() {
    let raw = tokio::net::UdpSocket::bind(any()).await.unwrap();
    let mut cfg = UdpConfig::new(any(), vec![raw.local_addr().unwrap()]);
    cfg.pack_bytes = 200;
    let a = Link::udp(&cfg).await.unwrap();
    assert_eq!(a.sender().pack_budget(), 200);
    let frames: Vec<Vec<u8>> = (1..=5).map(|i| delimited(60, i)).collect();
    a.sender().send_batch(frames.clone()).await.unwrap();
    // 5 × 60 bytes in datagrams of at most 200: 3 + 2 frames.
    let mut buf = [0u8; 2048];
    let (n, _) = timeout(WAIT, raw.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], frames[..3].concat().as_slice());
    let (n, _) = timeout(WAIT, raw.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], frames[3..].concat().as_slice());
    let s = a.stats();
    assert_eq!((s.frames_sent, s.datagrams_sent, s.bytes_sent), (5, 2, 300));

    // The receiving side: a packed datagram yields its frames in order; an empty frame and
    // one over `max_frame` inside it are dropped and counted, the rest still arrive.
    let mut rcfg = UdpConfig::new(any(), vec![raw.local_addr().unwrap()]);
    rcfg.max_frame = 100;
    let mut b = Link::udp(&rcfg).await.unwrap();
    let datagram = [
        delimited(10, 1),
        vec![0],
        delimited(101, 2),
        delimited(100, 3),
        vec![4, 4],
    ]
    .concat();
    raw.send_to(&datagram, addr(&b)).await.unwrap();
    let mut got = Vec::new();
    for _ in 0..3 {
        got.push(timeout(WAIT, b.recv()).await.unwrap().unwrap().to_vec());
    }
    assert_eq!(got, vec![delimited(10, 1), delimited(100, 3), vec![4, 4]]);
    assert!(timeout(QUIET, b.recv()).await.is_err());
    let s = b.stats();
    assert_eq!(
        (
            s.datagrams_received,
            s.frames_received,
            s.dropped_empty,
            s.dropped_oversize
        ),
        (1, 3, 1, 1)
    );
}

#[tokio::test]
async fn without_packing_every_frame_is_its_own_datagram() {
    let raw = tokio::net::UdpSocket::bind(any()).await.unwrap();
    let mut cfg = UdpConfig::new(any(), vec![raw.local_addr().unwrap()]);
    cfg.pack_bytes = 0;
    let a = Link::udp(&cfg).await.unwrap();
    let frames: Vec<Vec<u8>> = (1..=3).map(|i| delimited(20, i)).collect();
    a.sender().send_batch(frames.clone()).await.unwrap();
    let mut buf = [0u8; 256];
    for f in &frames {
        let (n, _) = timeout(WAIT, raw.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(&buf[..n], f.as_slice());
    }
    assert_eq!(a.stats().datagrams_sent, 3);
    // A refused frame refuses the whole batch: nothing is sent.
    let bad = vec![delimited(20, 1), vec![]];
    assert!(a.sender().send_batch(bad).await.is_err());
    assert!(timeout(QUIET, raw.recv_from(&mut buf)).await.is_err());
}

#[tokio::test]
async fn bind_conflict_is_an_error() {
    let a = link(Impairment::default()).await;
    let cfg = UdpConfig::new(addr(&a), vec![]);
    assert!(matches!(
        Link::udp(&cfg).await,
        Err(borelink_link::LinkError::Bind { .. })
    ));
}

/// Loss over a real socket: every frame the impairer keeps arrives, none it drops does.
async fn lossy_run(seed: u64) -> (u64, Vec<u32>) {
    let imp = Impairment {
        loss: 0.3,
        seed,
        ..Default::default()
    };
    let mut a = link(imp).await;
    let mut b = link(Impairment::default()).await;
    a.set_peers(vec![addr(&b)]).unwrap();
    b.set_peers(vec![addr(&a)]).unwrap();
    let mut arrived = Vec::new();
    for i in 0..1000u32 {
        let lost_before = a.stats().impairment.lost;
        // Frames carry no 0x00 but their delimiter (COBS guarantees it for real ones).
        a.send(&[1 + (i % 200) as u8, 1 + (i / 200) as u8, 0])
            .await
            .unwrap();
        if a.stats().impairment.lost == lost_before {
            let f = timeout(WAIT, b.recv()).await.unwrap().unwrap();
            arrived.push(u32::from(f[0] - 1) + 200 * u32::from(f[1] - 1));
        }
    }
    assert!(
        timeout(QUIET, b.recv()).await.is_err(),
        "a lost frame arrived"
    );
    let s = a.stats();
    assert_eq!(s.frames_sent, 1000);
    assert_eq!(s.transmissions + s.impairment.lost, 1000);
    assert_eq!(b.stats().frames_received, arrived.len() as u64);
    (s.impairment.lost, arrived)
}

#[tokio::test]
async fn loss_statistics_exact_and_reproducible() {
    let (lost, arrived) = lossy_run(7).await;
    // Binomial(1000, 0.3): sd ≈ 14.5; 5 sd.
    assert!((lost as i64 - 300).abs() < 73, "lost {lost}");
    assert!(arrived.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(lossy_run(7).await, (lost, arrived.clone()));
    assert_ne!(lossy_run(8).await.1, arrived);
}

#[tokio::test]
async fn corruption_flips_exactly_one_bit_on_the_wire() {
    let mut a = link(Impairment {
        corrupt: 1.0,
        seed: 3,
        ..Default::default()
    })
    .await;
    let mut b = link(Impairment::default()).await;
    a.set_peers(vec![addr(&b)]).unwrap();
    b.set_peers(vec![addr(&a)]).unwrap();
    // No byte can become 0x00 by one bit flip (which would split the frame in two).
    let frame: Vec<u8> = (0..64u8).map(|b| b | 0x81).collect();
    for _ in 0..50 {
        a.send(&frame).await.unwrap();
        let got = timeout(WAIT, b.recv()).await.unwrap().unwrap();
        let flipped: u32 = got
            .iter()
            .zip(&frame)
            .map(|(x, y)| (x ^ y).count_ones())
            .sum();
        assert_eq!(flipped, 1);
    }
    assert_eq!(a.stats().impairment.corrupted, 50);
}

#[tokio::test(start_paused = true)]
async fn rate_limit_paces_on_virtual_time() {
    // 100-byte frames at 8000 bit/s: 100 ms each on the paused clock.
    let mut a = link(Impairment {
        rate_bps: 8000.0,
        ..Default::default()
    })
    .await;
    let mut b = link(Impairment::default()).await;
    a.set_peers(vec![addr(&b)]).unwrap();
    b.set_peers(vec![addr(&a)]).unwrap();
    let start = Instant::now();
    let sender = a.sender();
    let tx = tokio::spawn(async move {
        for i in 1..=10u8 {
            sender.send(&[i; 100]).await.unwrap();
        }
        // Each send returns when its frame is serialised: the sender is held back.
        start.elapsed()
    });
    let mut times = Vec::new();
    for i in 1..=10u8 {
        let f = timeout(Duration::from_secs(10), b.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(f[0], i);
        times.push(start.elapsed());
    }
    let sender_done = tx.await.unwrap();
    assert!(sender_done >= Duration::from_secs(1) && sender_done < Duration::from_millis(1005));
    for (k, t) in times.iter().enumerate() {
        let want = Duration::from_millis(100 * (k as u64 + 1));
        assert!(
            *t >= want && *t < want + Duration::from_millis(5),
            "frame {k} at {t:?}"
        );
    }
    // Ten frames offered at once by concurrent senders queue behind each other.
    let mut set = tokio::task::JoinSet::new();
    let t0 = Instant::now();
    for i in 1..=10u8 {
        let s = a.sender();
        set.spawn(async move { s.send(&[i; 100]).await.unwrap() });
    }
    while set.join_next().await.is_some() {}
    assert!(t0.elapsed() >= Duration::from_secs(1));
    // Waits 0.1 + 0.2 + … + 0.9 s = 4.5 s in total.
    assert!(
        a.stats().impairment.pacing_wait_ns >= 4_400_000_000,
        "{:?}",
        a.stats()
    );
}

#[tokio::test(start_paused = true)]
async fn delay_and_jitter_on_virtual_time() {
    let mut a = link(Impairment {
        delay_ms: 200.0,
        jitter_ms: 50.0,
        duplicate: 0.5,
        seed: 11,
        ..Default::default()
    })
    .await;
    let mut b = link(Impairment::default()).await;
    a.set_peers(vec![addr(&b)]).unwrap();
    b.set_peers(vec![addr(&a)]).unwrap();
    let start = Instant::now();
    for i in 1..=20u8 {
        a.send(&[i]).await.unwrap();
    }
    // Sending returns at once; copies arrive 200–250 ms later.
    assert!(start.elapsed() < Duration::from_millis(1));
    let dup = a.stats().impairment.duplicated;
    assert!(dup > 3 && dup < 17, "duplicated {dup}");
    let mut seen = [0u32; 20];
    for _ in 0..(20 + dup) {
        let f = timeout(Duration::from_secs(10), b.recv())
            .await
            .unwrap()
            .unwrap();
        let t = start.elapsed();
        assert!(
            t >= Duration::from_millis(200) && t <= Duration::from_millis(255),
            "{t:?}"
        );
        seen[f[0] as usize - 1] += 1;
    }
    assert!(seen.iter().all(|&n| n == 1 || n == 2));
    assert!(timeout(Duration::from_secs(1), b.recv()).await.is_err());
}
