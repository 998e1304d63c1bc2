//! WITS level 0 output (`[wits]`): the latest reading of every sensor stream, as the
//! rig-floor displays read it: ASCII records framed by `&&` and `!!` lines, one `IIIIvalue`
//! line per item (a 4-digit item number: 2-digit record, 2-digit item), CR LF line ends, sent
//! every `interval_s` to every client of a TCP port. The item numbers are in
//! `docs/integration.md`, "WITS level 0". The record building is pure ([`Latest`],
//! [`record`]); the TCP server at the end of the file is the edge.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use serde::Deserialize;
use tokio::io::AsyncWriteExt;
use tokio::sync::{broadcast, watch};

use crate::mqtt::plan::SampleRow;

/// `[wits]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WitsConfig {
    /// TCP address the records are served on (`127.0.0.1:0` picks a port).
    pub bind: SocketAddr,
    /// Seconds between records (default 1).
    #[serde(default = "default_interval_s")]
    pub interval_s: f64,
}

fn default_interval_s() -> f64 {
    1.0
}

impl WitsConfig {
    pub fn validate(&self) -> Result<(), String> {
        borelink_config::check::seconds_between("wits.interval_s", self.interval_s, 0.05, 3600.0)
            .map(drop)
            .map_err(|e| e.to_string())
    }
}

/// The WITS record number of borelink's readings (beyond the predefined records 1-25).
pub const RECORD: u16 = 80;

/// Items of record [`RECORD`], in the order sent.
pub mod item {
    pub const NODE: u16 = 8001;
    pub const SENSOR: u16 = 8002;
    pub const SEQ: u16 = 8003;
    pub const AX: u16 = 8004;
    pub const AY: u16 = 8005;
    pub const AZ: u16 = 8006;
    pub const GX: u16 = 8007;
    pub const GY: u16 = 8008;
    pub const GZ: u16 = 8009;
    pub const TEMP_C: u16 = 8010;
    /// 1 corrected, 0 raw.
    pub const CORRECTED: u16 = 8011;
    pub const BOOT_EPOCH: u16 = 8012;
}

/// One WITS level 0 record: `&&`, `IIIIvalue` lines, `!!` (CR LF).
pub fn record(items: &[(u16, String)]) -> String {
    let mut s = String::from("&&\r\n");
    for (i, v) in items {
        s.push_str(&format!("{i:04}{v}\r\n"));
    }
    s.push_str("!!\r\n");
    s
}

/// The latest sample per stream `(origin, sensor)`, fed rows in id order.
#[derive(Debug, Default)]
pub struct Latest {
    rows: BTreeMap<(u16, u8), SampleRow>,
    /// Highest id seen.
    pub after: i64,
}

impl Latest {
    pub fn update(&mut self, rows: Vec<SampleRow>) {
        for r in rows {
            self.after = self.after.max(r.id);
            self.rows.insert((r.origin, r.sensor), r);
        }
    }

    /// One record per stream, in (node, sensor) order.
    pub fn records(&self) -> String {
        let f = |x: f64| format!("{x:.5}");
        self.rows
            .values()
            .map(|r| {
                record(&[
                    (item::NODE, r.origin.to_string()),
                    (item::SENSOR, r.sensor.to_string()),
                    (item::SEQ, r.seq.to_string()),
                    (item::AX, f(r.accel[0])),
                    (item::AY, f(r.accel[1])),
                    (item::AZ, f(r.accel[2])),
                    (item::GX, f(r.gyro[0])),
                    (item::GY, f(r.gyro[1])),
                    (item::GZ, f(r.gyro[2])),
                    (item::TEMP_C, format!("{:.2}", r.temp_c)),
                    (item::CORRECTED, u8::from(r.kind == "corrected").to_string()),
                    (item::BOOT_EPOCH, r.boot_epoch.to_string()),
                ])
            })
            .collect()
    }
}

/// Errors starting the WITS server.
#[derive(Debug, thiserror::Error)]
pub enum WitsError {
    #[error("[wits] cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("[wits] store: {0}")]
    Store(#[from] crate::store::StoreError),
}

/// Clients served at once at most.
const MAX_CLIENTS: usize = 32;

/// Starts the server on `cfg.bind`; returns its address. Stops when `stop` says so.
pub async fn start(
    cfg: &WitsConfig,
    db: &Path,
    mut stop: watch::Receiver<bool>,
) -> Result<(SocketAddr, tokio::task::JoinHandle<()>), WitsError> {
    let bind_err = |source| WitsError::Bind {
        addr: cfg.bind,
        source,
    };
    let listener = tokio::net::TcpListener::bind(cfg.bind)
        .await
        .map_err(bind_err)?;
    let addr = listener.local_addr().map_err(bind_err)?;
    // The reader: the store's own read path, under a group name of its own.
    let mut source = crate::mqtt::source_for_wits(db)?;
    let (tx, _) = broadcast::channel::<std::sync::Arc<String>>(8);
    let interval = Duration::from_secs_f64(cfg.interval_s);
    let clients = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let task = tokio::spawn(async move {
        let mut latest = Latest::default();
        let mut tick = tokio::time::interval(interval);
        loop {
            tokio::select! {
                _ = stop.changed() => if *stop.borrow() { break },
                _ = tick.tick() => {
                    // Bounded catch-up per tick: a large backlog is read over several ticks.
                    match tokio::task::block_in_place(|| source.read(latest.after, 50_000)) {
                        Ok((rows, _)) => latest.update(rows),
                        Err(e) => tracing::warn!(error = %e, "WITS: store read failed"),
                    }
                    let text = latest.records();
                    if !text.is_empty() {
                        let _ = tx.send(std::sync::Arc::new(text));
                    }
                }
                conn = listener.accept() => {
                    let Ok((mut sock, peer)) = conn else { continue };
                    if clients.load(std::sync::atomic::Ordering::Relaxed) >= MAX_CLIENTS {
                        tracing::warn!(%peer, "WITS: too many clients, refused");
                        continue;
                    }
                    clients.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let (mut rx, clients, mut stop) = (tx.subscribe(), clients.clone(), stop.clone());
                    tokio::spawn(async move {
                        loop {
                            tokio::select! {
                                _ = stop.changed() => break,
                                m = rx.recv() => match m {
                                    Ok(text) => if sock.write_all(text.as_bytes()).await.is_err() { break },
                                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                                    Err(_) => break,
                                },
                            }
                        }
                        clients.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
                    });
                }
            }
        }
    });
    Ok((addr, task))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_framed_with_four_digit_items() {
        assert_eq!(
            record(&[(item::NODE, "3".into()), (item::AZ, "9.80665".into())]),
            "&&\r\n80013\r\n80069.80665\r\n!!\r\n"
        );
        let mut l = Latest::default();
        let row = |id, origin, seq| SampleRow {
            id,
            origin,
            sensor: 0,
            boot_epoch: 2,
            seq,
            node_time_ms: 0,
            kind: "corrected".into(),
            accel: [0.0, 0.0, 9.80665],
            gyro: [0.0; 3],
            temp_c: 25.0,
        };
        l.update(vec![row(1, 2, 10), row(2, 1, 5), row(3, 2, 11)]);
        assert_eq!(l.after, 3);
        let text = l.records();
        assert_eq!(text.matches("&&\r\n").count(), 2);
        // Node 1 first, and node 2's latest (seq 11).
        let first = text.find("80011\r\n").unwrap();
        let second = text.find("80012\r\n").unwrap();
        assert!(first < second);
        assert!(text.contains("800311\r\n"));
        assert!(!text.contains("800310\r\n"));
        assert!(text.contains("80111\r\n"));
    }
}
