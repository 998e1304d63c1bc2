//! WITS level 0 output (`[wits]`): the latest reading of every sensor stream and every node's
//! status, as the rig-floor displays read them: ASCII records framed by `&&` and `!!` lines,
//! one `IIIIvalue` line per item (a 4-digit item number: 2-digit record, 2-digit item), CR LF
//! line ends, sent every `interval_s` to every client of a TCP port and/or down a serial line.
//! The item numbers are in `docs/integration.md`, "WITS level 0". The record building is
//! pure ([`Latest`], [`status_records`], [`record`]); the TCP server and the serial writer at
//! the end of the file are the edge.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use serde::Deserialize;
use tokio::io::AsyncWriteExt;
use tokio::sync::{broadcast, watch};

use crate::mqtt::plan::SampleRow;
use crate::store::NodeRow;

/// `[wits]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WitsConfig {
    /// TCP address the records are served on (`127.0.0.1:0` picks a port).
    #[serde(default)]
    pub bind: Option<SocketAddr>,
    /// A serial device the records are written to (8N1, no flow control).
    #[serde(default)]
    pub serial: Option<String>,
    /// The serial line's baud rate (default 9600).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Seconds between records (default 1).
    #[serde(default = "default_interval_s")]
    pub interval_s: f64,
}

fn default_interval_s() -> f64 {
    1.0
}

fn default_baud() -> u32 {
    9600
}

/// Baud rates accepted for `wits.baud`.
const BAUD_RANGE: std::ops::RangeInclusive<u32> = 300..=4_000_000;

impl WitsConfig {
    pub fn validate(&self) -> Result<(), String> {
        borelink_config::check::seconds_between("wits.interval_s", self.interval_s, 0.05, 3600.0)
            .map_err(|e| e.to_string())?;
        if self.bind.is_none() && self.serial.is_none() {
            return Err("[wits]: give bind (a TCP address), serial (a device), or both".into());
        }
        if matches!(&self.serial, Some(p) if p.is_empty()) {
            return Err("wits.serial: empty path".into());
        }
        if !BAUD_RANGE.contains(&self.baud) {
            return Err(format!(
                "wits.baud: {} is outside {}..={}",
                self.baud,
                BAUD_RANGE.start(),
                BAUD_RANGE.end()
            ));
        }
        Ok(())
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

/// The WITS record number of the nodes' status (one record per node).
pub const STATUS_RECORD: u16 = 81;

/// Items of record [`STATUS_RECORD`], in the order sent.
pub mod status_item {
    pub const NODE: u16 = 8101;
    pub const BOOT_EPOCH: u16 = 8102;
    /// The parent's node id (0 = the gateway).
    pub const PARENT: u16 = 8103;
    pub const HOPS: u16 = 8104;
    /// Acknowledged share of transmissions to the parent, percent.
    pub const LINK_QUALITY_PCT: u16 = 8105;
    /// Seconds since the node was last heard.
    pub const LAST_SEEN_S: u16 = 8106;
    pub const UPTIME_S: u16 = 8107;
    pub const QUEUE_BYTES: u16 = 8108;
    pub const FRAMES_DROPPED: u16 = 8109;
    pub const SAMPLES_STORED: u16 = 8110;
    pub const SAMPLES_LOST: u16 = 8111;
    /// The accelerometer / gyroscope parameter-set version active on sensor 0.
    pub const ACCEL_PARAMS_VERSION: u16 = 8112;
    pub const GYRO_PARAMS_VERSION: u16 = 8113;
}

/// A value the gateway does not know (WITS / LAS's conventional absent value).
pub const ABSENT: &str = "-999.25";

/// One record per node (in the store's node order: by hops, then id).
pub fn status_records(nodes: &[NodeRow]) -> String {
    use borelink_proto::Triad;
    use status_item as i;
    fn opt<T: ToString>(v: Option<T>) -> String {
        v.map_or_else(|| ABSENT.to_string(), |v| v.to_string())
    }
    nodes
        .iter()
        .map(|n| {
            record(&[
                (i::NODE, n.id.to_string()),
                (i::BOOT_EPOCH, n.boot_epoch.to_string()),
                (i::PARENT, opt(n.parent)),
                (i::HOPS, opt(n.hops)),
                (
                    i::LINK_QUALITY_PCT,
                    opt(n
                        .link_quality_pct
                        .filter(|x| x.is_finite())
                        .map(|x| format!("{x:.1}"))),
                ),
                (
                    i::LAST_SEEN_S,
                    opt(Some(n.last_seen_s)
                        .filter(|x| x.is_finite())
                        .map(|x| format!("{x:.1}"))),
                ),
                (i::UPTIME_S, opt(n.uptime_s)),
                (i::QUEUE_BYTES, opt(n.queue_bytes)),
                (i::FRAMES_DROPPED, opt(n.frames_dropped)),
                (i::SAMPLES_STORED, n.samples_stored.to_string()),
                (i::SAMPLES_LOST, n.samples_lost.to_string()),
                (
                    i::ACCEL_PARAMS_VERSION,
                    opt(n.active_version(0, Triad::Accel)),
                ),
                (
                    i::GYRO_PARAMS_VERSION,
                    opt(n.active_version(0, Triad::Gyro)),
                ),
            ])
        })
        .collect()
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
    #[error("[wits] cannot open the serial line {path}: {source}")]
    Serial {
        path: String,
        #[source]
        source: tokio_serial::Error,
    },
    #[error("[wits] store: {0}")]
    Store(#[from] crate::store::StoreError),
}

/// Opens the serial line (8N1, no flow control).
fn open_serial(path: &str, baud: u32) -> Result<tokio_serial::SerialStream, WitsError> {
    use tokio_serial::SerialPortBuilderExt;
    tokio_serial::new(path, baud)
        .open_native_async()
        .map_err(|source| WitsError::Serial {
            path: path.to_string(),
            source,
        })
}

/// Wait before reopening a serial line whose write failed.
const SERIAL_RETRY: Duration = Duration::from_secs(1);

/// Writes every record text to the serial line; a failed write (the device went away) is
/// logged and the line reopened after [`SERIAL_RETRY`] until `stop`.
async fn serial_writer(
    path: String,
    baud: u32,
    mut port: Option<tokio_serial::SerialStream>,
    mut rx: broadcast::Receiver<std::sync::Arc<String>>,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        if port.is_none() {
            tokio::select! {
                _ = stop.changed() => return,
                () = tokio::time::sleep(SERIAL_RETRY) => {}
            }
            match open_serial(&path, baud) {
                Ok(p) => {
                    tracing::info!(%path, "WITS: serial line reopened");
                    port = Some(p);
                }
                Err(e) => {
                    tracing::debug!(error = %e, "WITS: serial line still unavailable");
                    continue;
                }
            }
        }
        let Some(p) = port.as_mut() else { continue };
        tokio::select! {
            _ = stop.changed() => return,
            m = rx.recv() => match m {
                Ok(text) => {
                    if let Err(e) = p.write_all(text.as_bytes()).await {
                        tracing::warn!(%path, error = %e, "WITS: serial write failed; reopening");
                        port = None;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(%path, skipped = n, "WITS: serial line slower than the records; older ones skipped");
                }
                Err(_) => return,
            },
        }
    }
}

/// Clients served at once at most.
const MAX_CLIENTS: usize = 32;

/// Starts the output: the TCP server on `cfg.bind` (returns its address) and/or the serial
/// line `cfg.serial` (opened here: a device that cannot be opened fails the start). Stops
/// when `stop` says so.
pub async fn start(
    cfg: &WitsConfig,
    db: &Path,
    mut stop: watch::Receiver<bool>,
) -> Result<(Option<SocketAddr>, tokio::task::JoinHandle<()>), WitsError> {
    let listener = match cfg.bind {
        Some(bind) => {
            let bind_err = |source| WitsError::Bind { addr: bind, source };
            let l = tokio::net::TcpListener::bind(bind)
                .await
                .map_err(bind_err)?;
            let addr = l.local_addr().map_err(bind_err)?;
            Some((l, addr))
        }
        None => None,
    };
    let addr = listener.as_ref().map(|(_, a)| *a);
    // The reader: the store's own read path, under a group name of its own.
    let mut source = crate::mqtt::source_for_wits(db)?;
    let reader = crate::store::StoreReader::open(db)?;
    let (tx, _) = broadcast::channel::<std::sync::Arc<String>>(8);
    if let Some(path) = &cfg.serial {
        let port = open_serial(path, cfg.baud)?;
        tracing::info!(%path, baud = cfg.baud, "WITS level 0 records on the serial line");
        tokio::spawn(serial_writer(
            path.clone(),
            cfg.baud,
            Some(port),
            tx.subscribe(),
            stop.clone(),
        ));
    }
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
                    let mut text = latest.records();
                    match tokio::task::block_in_place(|| reader.nodes(crate::store::unix_ms())) {
                        Ok(nodes) => text.push_str(&status_records(&nodes)),
                        Err(e) => tracing::warn!(error = %e, "WITS: node status read failed"),
                    }
                    if !text.is_empty() {
                        let _ = tx.send(std::sync::Arc::new(text));
                    }
                }
                conn = accept(listener.as_ref()) => {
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

/// The next TCP client, or never without a TCP server.
async fn accept(
    l: Option<&(tokio::net::TcpListener, SocketAddr)>,
) -> std::io::Result<(tokio::net::TcpStream, SocketAddr)> {
    match l {
        Some((l, _)) => l.accept().await,
        None => std::future::pending().await,
    }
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

    #[test]
    fn node_status_records_carry_the_documented_items_and_absent_values() {
        let node = |id, parent| NodeRow {
            id,
            boot_epoch: 3,
            parent,
            hops: parent.map(|_| 2),
            rank: None,
            link_quality_pct: parent.map(|_| 97.25),
            first_seen_ms: 0,
            last_seen_ms: 0,
            last_seen_s: 1.04,
            uptime_s: Some(60),
            queue_bytes: Some(0),
            frames_dropped: Some(4),
            rate_hz: None,
            samples_stored: 1200,
            duplicates: 0,
            gaps: 0,
            samples_lost: 5,
            params: vec![borelink_api::ActiveParam {
                sensor: 0,
                triad: "accel".into(),
                version: 7,
                since_ms: 0,
                source: "ack".into(),
            }],
            rate_check: None,
        };
        let text = status_records(&[node(2, Some(1)), node(5, None)]);
        assert_eq!(
            text.split("!!\r\n").next().unwrap(),
            "&&\r\n81012\r\n81023\r\n81031\r\n81042\r\n810597.2\r\n81061.0\r\n810760\r\n\
             81080\r\n81094\r\n81101200\r\n81115\r\n81127\r\n8113-999.25\r\n"
        );
        assert!(text.contains("81015\r\n8102"));
        assert!(text.contains("8103-999.25\r\n8104-999.25\r\n8105-999.25\r\n"));
        assert_eq!(text.matches("&&").count(), 2);
    }

    #[test]
    fn the_config_needs_a_tcp_address_or_a_serial_line() {
        let cfg = |t: &str| toml::from_str::<WitsConfig>(t).unwrap();
        assert!(cfg("interval_s = 1").validate().is_err());
        assert!(cfg("bind = \"127.0.0.1:0\"").validate().is_ok());
        let serial = cfg("serial = \"/dev/ttyS0\"");
        assert_eq!(serial.baud, 9600);
        assert!(serial.validate().is_ok());
        let e = cfg("serial = \"/dev/ttyS0\"\nbaud = 7")
            .validate()
            .unwrap_err();
        assert!(e.contains("wits.baud"), "{e}");
        assert!(cfg("serial = \"\"").validate().is_err());
        assert!(toml::from_str::<WitsConfig>("serail = \"/dev/x\"").is_err());
    }
}
