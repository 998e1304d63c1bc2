//! Serial (byte-stream) link integration tests: frames over a pseudo-terminal pair made by
//! `tokio_serial::SerialStream::pair()`, oversize chunks and garbage between frames, the
//! delimiter rule on send, and a real `Link::open` of a pty's slave path (talking to its
//! master). Needs no external tool; nothing is skipped. Every wait is bounded.

use std::time::Duration;

use borelink_link::{Impairment, Link, LinkConfig, LinkError, SerialConfig};
use rand::{Rng, SeedableRng};
use tokio::io::AsyncWriteExt;
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(5);

fn frames(seed: u64, n: usize) -> Vec<Vec<u8>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut f: Vec<u8> = (0..rng.gen_range(1..200))
                .map(|_| rng.gen_range(1..=255u8))
                .collect();
            f.push(0);
            f
        })
        .collect()
}

/// A pty pair (master, slave); a failure to make one fails the test.
fn pair() -> (tokio_serial::SerialStream, tokio_serial::SerialStream) {
    tokio_serial::SerialStream::pair().expect("a pseudo-terminal pair")
}

async fn exchange(mut a: Link, mut b: Link, seed: u64) {
    let fa = frames(seed, 200);
    let fb = frames(seed + 1, 200);
    let (sa, sb) = (a.sender(), b.sender());
    let (fa2, fb2) = (fa.clone(), fb.clone());
    let ta = tokio::spawn(async move {
        for f in &fa2 {
            sa.send(f).await.unwrap();
        }
    });
    let tb = tokio::spawn(async move {
        for f in &fb2 {
            sb.send(f).await.unwrap();
        }
    });
    let got_b = timeout(WAIT, async {
        let mut v = Vec::new();
        for _ in 0..fa.len() {
            v.push(b.recv().await.unwrap().to_vec());
        }
        v
    });
    let got_a = timeout(WAIT, async {
        let mut v = Vec::new();
        for _ in 0..fb.len() {
            v.push(a.recv().await.unwrap().to_vec());
        }
        v
    });
    let (got_b, got_a) = tokio::join!(got_b, got_a);
    assert_eq!(got_b.expect("b received in time"), fa);
    assert_eq!(got_a.expect("a received in time"), fb);
    ta.await.unwrap();
    tb.await.unwrap();
    assert_eq!(a.stats().frames_sent, 200);
    assert_eq!(b.stats().frames_received, 200);
}

#[tokio::test]
async fn frames_both_ways_over_pty_pair() {
    let (x, y) = pair();
    let a = Link::from_stream(x, 1024, &Impairment::default()).unwrap();
    let b = Link::from_stream(y, 1024, &Impairment::default()).unwrap();
    exchange(a, b, 1).await;
}

#[tokio::test]
async fn garbage_and_oversize_chunks_are_skipped() {
    let (mut raw, y) = pair();
    let mut link = Link::from_stream(y, 64, &Impairment::default()).unwrap();
    raw.write_all(&[7u8; 500]).await.unwrap(); // no delimiter, far over the bound
    raw.write_all(b"\0\0ok\0").await.unwrap();
    raw.write_all(&[9u8; 64]).await.unwrap(); // 64 + delimiter = 65 > 64
    raw.write_all(b"\0").await.unwrap();
    raw.write_all(&[5u8; 63]).await.unwrap(); // exactly 64 with its delimiter
    raw.write_all(b"\0").await.unwrap();
    raw.flush().await.unwrap();
    assert_eq!(
        &timeout(WAIT, link.recv()).await.unwrap().unwrap()[..],
        b"ok\0"
    );
    let f = timeout(WAIT, link.recv()).await.unwrap().unwrap();
    assert_eq!(f.len(), 64);
    let s = link.stats();
    assert_eq!(s.dropped_oversize, 2);
    assert!(s.dropped_empty >= 1);
}

#[tokio::test]
async fn send_requires_one_trailing_delimiter() {
    let (x, _y) = tokio::io::duplex(4096);
    let link = Link::from_stream(x, 16, &Impairment::default()).unwrap();
    assert!(matches!(
        link.send(b"abc").await,
        Err(LinkError::NotDelimited)
    ));
    assert!(matches!(
        link.send(b"a\0c\0").await,
        Err(LinkError::NotDelimited)
    ));
    assert!(matches!(
        link.send(&[1u8; 17]).await,
        Err(LinkError::FrameSize { .. })
    ));
    link.send(b"abc\0").await.unwrap();
}

#[tokio::test]
async fn closed_stream_reports_closed() {
    let (x, y) = tokio::io::duplex(64);
    let mut link = Link::from_stream(x, 16, &Impairment::default()).unwrap();
    drop(y);
    assert!(matches!(
        timeout(WAIT, link.recv()).await.unwrap(),
        Err(LinkError::Closed)
    ));
}

#[tokio::test(start_paused = true)]
async fn impairment_on_a_stream_link() {
    // Loss and delay applied on a byte stream (in-memory duplex, virtual clock).
    let (x, y) = tokio::io::duplex(1 << 16);
    let imp = Impairment {
        loss: 0.5,
        delay_ms: 30.0,
        seed: 4,
        ..Default::default()
    };
    let a = Link::from_stream(x, 64, &imp).unwrap();
    let mut b = Link::from_stream(y, 64, &Impairment::default()).unwrap();
    let start = tokio::time::Instant::now();
    for i in 1..=100u8 {
        a.send(&[i, 0]).await.unwrap();
    }
    let lost = a.stats().impairment.lost;
    assert!(lost > 30 && lost < 70, "lost {lost}");
    let mut last = 0;
    for _ in 0..(100 - lost) {
        let f = timeout(WAIT, b.recv()).await.unwrap().unwrap();
        assert!(f[0] > last, "order kept without jitter");
        last = f[0];
        assert!(start.elapsed() >= Duration::from_millis(30));
    }
    assert!(timeout(Duration::from_secs(1), b.recv()).await.is_err());
}

#[tokio::test]
async fn missing_device_is_an_open_error() {
    let cfg = SerialConfig {
        path: "/nonexistent/borelink-tty".into(),
        baud: 9600,
        max_frame: 1024,
        impairment: Impairment::default(),
    };
    assert!(matches!(
        Link::serial(&cfg),
        Err(LinkError::SerialOpen { .. })
    ));
    let bad = SerialConfig { baud: 0, ..cfg };
    assert!(matches!(Link::serial(&bad), Err(LinkError::Config(_))));
}

#[test]
fn opening_outside_a_runtime_is_an_error_not_a_panic() {
    let (x, _y) = tokio::io::duplex(64);
    let imp = Impairment {
        delay_ms: 5.0,
        ..Default::default()
    };
    assert!(matches!(
        Link::from_stream(x, 64, &imp),
        Err(LinkError::Config(_))
    ));
}

#[tokio::test]
async fn serial_open_of_a_pty_slave_path() {
    use tokio_serial::SerialPort;
    // The master end as a link; the slave (kept open here) is opened again by path.
    let (master, slave) = pair();
    let path = slave.name().expect("the slave's path");
    let cfg = LinkConfig::Serial(SerialConfig {
        path,
        baud: 57_600,
        max_frame: 1024,
        impairment: Impairment::default(),
    });
    let a = Link::open(&cfg).await.unwrap();
    let b = Link::from_stream(master, 1024, &Impairment::default()).unwrap();
    exchange(a, b, 9).await;
    drop(slave);
}
