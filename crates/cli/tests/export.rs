//! `borelink export`: CSV of a database the test fills through the gateway's real store,
//! including while the store's writer still has the database open (WAL).

use std::path::PathBuf;
use std::process::{Command, Output};

use borelink_gateway::store::{unix_ms, Store, StoreMsg, WriterConfig, EXPORT_HEADER};
use borelink_proto::{QuantSample, SampleBatch, SampleKind, Samples};

fn temp_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("borelink-cli-export-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn borelink(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(args)
        .output()
        .expect("run borelink")
}

fn batch(origin: u16, first_seq: u32, n: usize) -> SampleBatch {
    SampleBatch {
        origin,
        sensor: 0,
        boot_epoch: 1,
        first_seq,
        timestamp_ms: 5_000,
        rate_hz: 50,
        kind: SampleKind::Corrected,
        accel_params_version: 2,
        gyro_params_version: 1,
        retained_span: None,
        samples: Samples(
            (0..n)
                .map(|i| QuantSample {
                    accel: [2 * i as i32, 0, 19_613],
                    gyro: [200, 0, -200],
                    temp: 2_550,
                })
                .collect(),
        ),
    }
}

/// A store with node 1 (30 samples) and node 2 (10 samples), committed, writer still open.
fn filled(name: &str) -> (Store, PathBuf) {
    let db = temp_dir(name).join("gateway.db");
    let store = Store::open(&db, WriterConfig::default()).unwrap();
    let h = store.handle();
    for (origin, seq, n) in [(1, 0, 20), (1, 20, 10), (2, 0, 10)] {
        h.blocking_send(StoreMsg::Samples {
            batch: batch(origin, seq, n),
            received_ms: unix_ms(),
        })
        .unwrap();
    }
    h.blocking_flush().unwrap();
    (store, db)
}

#[test]
fn exports_every_sample_as_csv_while_the_writer_is_open() {
    let (store, db) = filled("all");
    let out = borelink(&["export", "--db", db.to_str().unwrap(), "--csv"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 41, "header + 40 samples");
    assert_eq!(lines[0], EXPORT_HEADER);
    let cols = lines[0].split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == cols));
    // Row 2 of node 1: seq 1, 20 ms after the batch start at 50 Hz, corrected, versions.
    let f: Vec<&str> = lines[2].split(',').collect();
    assert_eq!(&f[..5], &["1", "0", "1", "1", "5020"]);
    assert_eq!(f[6], "corrected");
    assert!(
        (f[7].parse::<f64>().unwrap() - 0.001).abs() < 1e-12,
        "ax = 2 counts of 0.0005"
    );
    assert!((f[9].parse::<f64>().unwrap() - 9.8065).abs() < 1e-9);
    assert!((f[10].parse::<f64>().unwrap() - 1.0).abs() < 1e-12);
    assert!((f[13].parse::<f64>().unwrap() - 25.5).abs() < 1e-9);
    assert_eq!(&f[14..], &["2", "1"]);
    // The export did not change the database: the writer keeps working after it.
    let h = store.handle();
    h.blocking_send(StoreMsg::Samples {
        batch: batch(2, 10, 5),
        received_ms: unix_ms(),
    })
    .unwrap();
    h.blocking_flush().unwrap();
    drop(h);
    store.close().unwrap();
    let out = borelink(&["export", "--db", db.to_str().unwrap(), "--csv"]);
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 46);
}

#[test]
fn filters_by_node_and_writes_a_file() {
    let (store, db) = filled("node");
    let csv = db.with_file_name("node2.csv");
    let out = borelink(&[
        "export",
        "--db",
        db.to_str().unwrap(),
        "--node",
        "2",
        "--csv",
        "--output",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.stdout.is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("10 samples written"));
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 11);
    assert!(lines[1..].iter().all(|l| l.starts_with("2,")));
    // A node with no samples: header only, a warning, still success.
    let out = borelink(&[
        "export",
        "--db",
        db.to_str().unwrap(),
        "--node",
        "9",
        "--csv",
    ]);
    assert!(out.status.success());
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 1);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no samples"));
    store.close().unwrap();
}

#[test]
fn refuses_missing_or_foreign_databases_and_needs_a_format() {
    let dir = temp_dir("errors");
    let missing = dir.join("missing.db");
    let out = borelink(&["export", "--db", missing.to_str().unwrap(), "--csv"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no such database"));
    assert!(!missing.exists(), "export must never create a database");
    let foreign = dir.join("foreign.db");
    std::fs::write(&foreign, b"this is not sqlite at all, just text").unwrap();
    let out = borelink(&["export", "--db", foreign.to_str().unwrap(), "--csv"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(!String::from_utf8_lossy(&out.stderr).is_empty());
    let out = borelink(&["export", "--db", foreign.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "clap usage error without --csv");
}
