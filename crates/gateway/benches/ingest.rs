//! Gateway ingest benchmark: sustained samples per second into SQLite through the real store
//! path (`StoreHandle` -> bounded channel -> writer thread -> batched `INSERT OR IGNORE` in
//! WAL mode), with realistic batches (several origins, 20-sample batches of noisy still-head
//! IMU counts, as `GatewayEvent::Delivered` hands them over).
//!
//! Run: `cargo bench -p borelink-gateway --bench ingest` (prints figures). Without `--bench`
//! (e.g. `cargo test --benches`) it runs a small smoke pass only.

use std::time::Instant;

use borelink_gateway::store::{unix_ms, Store, StoreMsg, WriterConfig};
use borelink_proto::{QuantSample, SampleBatch, SampleKind, Samples};

/// Deterministic noise (xorshift) so every run inserts the same data.
struct Noise(u64);

impl Noise {
    fn next(&mut self, amplitude: i32) -> i32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 % (2 * amplitude as u64 + 1)) as i32 - amplitude
    }
}

fn batches(total: usize, per_batch: usize, origins: u16) -> Vec<SampleBatch> {
    let mut noise = Noise(0x9E37_79B9_7F4A_7C15);
    let mut seq = vec![0u32; usize::from(origins) + 1];
    let mut out = Vec::with_capacity(total / per_batch + 1);
    let mut made = 0;
    while made < total {
        for origin in 1..=origins {
            let s = &mut seq[usize::from(origin)];
            let samples = (0..per_batch)
                .map(|_| QuantSample {
                    accel: [noise.next(40), noise.next(40), 19_613 + noise.next(40)],
                    gyro: [noise.next(10), noise.next(10), noise.next(10)],
                    temp: 4_000 + noise.next(2),
                })
                .collect();
            out.push(SampleBatch {
                origin,
                sensor: 0,
                boot_epoch: 1,
                first_seq: *s,
                timestamp_ms: u64::from(*s) * 10,
                rate_hz: 100,
                kind: SampleKind::Raw,
                accel_params_version: 3,
                gyro_params_version: 2,
                retained_span: None,
                samples: Samples(samples),
            });
            *s += per_batch as u32;
            made += per_batch;
        }
    }
    out
}

/// Inserts `total` samples; returns samples per second (first send to durable flush).
fn run(
    total: usize,
    per_batch: usize,
    origins: u16,
    config: WriterConfig,
    dup: bool,
) -> (f64, u64) {
    let dir = std::env::temp_dir().join(format!("borelink-gw-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let store = Store::open(&dir.join("bench.db"), config).unwrap();
    let h = store.handle();
    let data = batches(total, per_batch, origins);
    let replay = if dup { data.clone() } else { Vec::new() };
    let t0 = Instant::now();
    for batch in data.into_iter().chain(replay) {
        h.blocking_send(StoreMsg::Samples {
            batch,
            received_ms: unix_ms(),
        })
        .unwrap();
    }
    h.blocking_flush().unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let stored = store
        .counters()
        .samples_stored
        .load(std::sync::atomic::Ordering::Relaxed);
    drop(h);
    store.close().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let offered = if dup { 2 * total } else { total };
    (offered as f64 / secs, stored)
}

fn main() {
    let bench = std::env::args().any(|a| a == "--bench");
    let total = if bench { 1_000_000 } else { 10_000 };
    println!("gateway ingest into SQLite (WAL, synchronous=NORMAL), {total} samples per case");
    let cases: [(&str, usize, u16, WriterConfig, bool); 4] = [
        (
            "20-sample batches, 8 origins, commit 10k/200ms",
            20,
            8,
            WriterConfig::default(),
            false,
        ),
        (
            "64-sample batches, 8 origins, commit 10k/200ms",
            64,
            8,
            WriterConfig::default(),
            false,
        ),
        (
            "20-sample batches, 8 origins, commit 1k/200ms",
            20,
            8,
            WriterConfig {
                batch_samples: 1_000,
                ..WriterConfig::default()
            },
            false,
        ),
        (
            "20-sample batches, all sent twice (half duplicates)",
            20,
            8,
            WriterConfig::default(),
            true,
        ),
    ];
    for (name, per_batch, origins, config, dup) in cases {
        let (rate, stored) = run(total, per_batch, origins, config, dup);
        assert!(stored as usize >= total, "stored {stored} of {total}");
        println!(
            "  {name:<55} {:>10.0} samples/s offered ({stored} stored)",
            rate
        );
    }
}
