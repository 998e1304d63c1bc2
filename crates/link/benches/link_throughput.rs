//! Link benchmarks (a bench binary that prints figures; no criterion):
//! - UDP `Link` loopback, one sender and one receiver, frames/s and MB/s at 64 and 1024 B;
//! - stream `Link` over a pseudo-terminal pair, frames/s at 64 B;
//! - [`FrameSplitter`] MB/s on a stream of 100-byte frames;
//! - [`Impairer::plan`] plans/s with every effect on.
//!
//! `cargo bench -p borelink-link --bench link_throughput`

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use borelink_link::{FrameSplitter, Impairer, Impairment, Link, UdpConfig};

fn report(name: &str, n: u64, bytes: u64, dt: Duration) {
    let s = dt.as_secs_f64();
    println!(
        "{name:<44} {:>12.0} /s  {:>8.1} MB/s  ({n} in {:.3} s)",
        n as f64 / s,
        bytes as f64 / s / 1e6,
        s
    );
}

async fn udp(size: usize, n: u64) {
    let any = "127.0.0.1:0".parse().unwrap();
    let mut a = Link::udp(&UdpConfig::new(any, vec![])).await.unwrap();
    let mut b = Link::udp(&UdpConfig::new(any, vec![])).await.unwrap();
    let (aa, ba) = (a.local_addr().unwrap(), b.local_addr().unwrap());
    a.set_peers(vec![ba]).unwrap();
    b.set_peers(vec![aa]).unwrap();
    let frame = vec![0x55u8; size];
    let t = Instant::now();
    let mut got = 0u64;
    // Windowed so the kernel receive buffer never overflows: at most 32 frames in flight.
    let mut sent = 0u64;
    while got < n {
        while sent < n && sent - got < 32 {
            a.send(&frame).await.unwrap();
            sent += 1;
        }
        b.recv().await.unwrap();
        got += 1;
    }
    report(
        &format!("udp link loopback, {size} B frames"),
        n,
        n * size as u64,
        t.elapsed(),
    );
}

async fn pty(n: u64) {
    let Ok((x, y)) = tokio_serial::SerialStream::pair() else {
        println!("pty pair unavailable; skipped");
        return;
    };
    let a = Link::from_stream(x, 1024, &Impairment::default()).unwrap();
    let mut b = Link::from_stream(y, 1024, &Impairment::default()).unwrap();
    let mut frame = vec![0x55u8; 63];
    frame.push(0);
    let s = a.sender();
    let t = Instant::now();
    let tx = tokio::spawn(async move {
        for _ in 0..n {
            s.send(&frame).await.unwrap();
        }
    });
    for _ in 0..n {
        b.recv().await.unwrap();
    }
    tx.await.unwrap();
    report(
        "stream link over pty pair, 64 B frames",
        n,
        n * 64,
        t.elapsed(),
    );
}

fn splitter() {
    let mut frame = vec![0x55u8; 99];
    frame.push(0);
    let chunk: Vec<u8> = frame.repeat(100);
    let rounds = 20_000u64;
    let mut s = FrameSplitter::new(1024);
    let mut out = VecDeque::new();
    let t = Instant::now();
    let mut frames = 0u64;
    for _ in 0..rounds {
        s.push(&chunk, &mut out);
        frames += out.len() as u64;
        out.clear();
    }
    report(
        "FrameSplitter, 100 B frames",
        frames,
        rounds * chunk.len() as u64,
        t.elapsed(),
    );
}

fn impairer() {
    let mut i = Impairer::new(Impairment {
        loss: 0.1,
        corrupt: 0.1,
        duplicate: 0.1,
        delay_ms: 5.0,
        jitter_ms: 2.0,
        rate_bps: 57_600.0,
        seed: 1,
    });
    let frame = vec![0x55u8; 100];
    let n = 1_000_000u64;
    let t = Instant::now();
    let mut copies = 0usize;
    for k in 0..n {
        copies += i
            .plan(Duration::from_micros(k * 20), &frame)
            .deliveries
            .len();
    }
    std::hint::black_box(copies);
    report(
        "Impairer::plan, all effects, 100 B",
        n,
        n * 100,
        t.elapsed(),
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` runs once quickly.
    let quick = !std::env::args().any(|a| a == "--bench");
    let k = if quick { 100 } else { 1 };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(udp(64, 200_000 / k));
    rt.block_on(udp(1024, 200_000 / k));
    rt.block_on(pty(100_000 / k));
    if quick {
        return;
    }
    splitter();
    impairer();
}
