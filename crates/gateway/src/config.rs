//! The gateway daemon's TOML configuration (`borelink gateway --config FILE`): paths, the
//! HTTP bind address, the `[link]` medium (borelink-link's config), protocol knobs (mapped
//! onto `borelink_net::GatewayConfig`), store batching and optional expectations. Unknown
//! keys are errors. Every key is documented in `docs/operations.md`, "Gateway".

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use borelink_link::LinkConfig;
use borelink_net::GatewayConfig;
use serde::Deserialize;

use crate::store::{IntegrityCheck, WriterConfig};

/// Default HTTP API address.
pub const DEFAULT_HTTP_BIND: &str = "127.0.0.1:7700";

/// Errors in a configuration file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read or does not parse (names the file).
    #[error(transparent)]
    File(#[from] borelink_config::FileError),
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// The whole file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayFileConfig {
    /// SQLite database file (created with its directory if missing).
    pub db: PathBuf,
    /// HTTP API listen address.
    #[serde(default = "default_http_bind")]
    pub http_bind: SocketAddr,
    /// Bearer tokens of the HTTP API (`name:token` a line): with it, every mutating request
    /// needs one; without it, the API must be bound to loopback (`docs/operations.md`).
    #[serde(default)]
    pub http_token_file: Option<PathBuf>,
    /// `[http]`: the API server's bounds.
    #[serde(default)]
    pub http: HttpConfig,
    /// Ed25519 secret key file used to sign parameter sets (`borelink keygen`).
    pub signing_key: PathBuf,
    /// The medium toward the string.
    pub link: LinkConfig,
    #[serde(default)]
    pub protocol: ProtocolConfig,
    #[serde(default)]
    pub store: StoreConfig,
    #[serde(default)]
    pub expect: Expectations,
    /// `[auth]`: frame authentication (docs/security.md). Absent: off, frames as without.
    #[serde(default)]
    pub auth: Option<AuthConfig>,
    /// `[mqtt]`: publication to an MQTT broker (docs/integration.md). Absent: off.
    #[serde(default)]
    pub mqtt: Option<crate::mqtt::MqttConfig>,
    /// `[wits]`: WITS level 0 records on a TCP port (docs/integration.md). Absent: off.
    #[serde(default)]
    pub wits: Option<crate::wits::WitsConfig>,
}

/// `[auth]` of the gateway.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthConfig {
    /// The frame-authentication master key file (`borelink keygen --auth-master`).
    pub master_key: PathBuf,
    /// During a key changeover: the other generation's master key file, also accepted
    /// (docs/security.md, "Frame key rotation").
    #[serde(default)]
    pub accept_master_key: Option<PathBuf>,
}

fn default_http_bind() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 7700))
}

/// `[http]`: bounds of the API server (`crate::api::serve::ServeLimits`); every key optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpConfig {
    /// Seconds a client may take to send a request's headers (default 10).
    pub header_timeout_s: Option<f64>,
    /// Seconds a client may take to send a request's body after its headers (default 30).
    pub body_timeout_s: Option<f64>,
    /// Connections open at once (default 256).
    pub max_connections: Option<usize>,
}

impl HttpConfig {
    /// The server's bounds (validated by the file's check: finite, positive, in range).
    pub fn limits(&self) -> crate::api::serve::ServeLimits {
        let d = crate::api::serve::ServeLimits::default();
        crate::api::serve::ServeLimits {
            header_timeout: self
                .header_timeout_s
                .map_or(d.header_timeout, Duration::from_secs_f64),
            body_timeout: self
                .body_timeout_s
                .map_or(d.body_timeout, Duration::from_secs_f64),
            max_connections: self.max_connections.unwrap_or(d.max_connections),
            ..d
        }
    }
}

/// `[protocol]`: every key optional; absent keys keep `borelink_net::GatewayConfig`'s default.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolConfig {
    pub link_bit_rate_bps: Option<u32>,
    /// Durations in seconds (fractions allowed).
    pub beacon_interval_s: Option<f64>,
    pub e2e_ack_interval_s: Option<f64>,
    pub push_deadline_s: Option<f64>,
    pub push_retry_interval_s: Option<f64>,
    pub reorder_capacity_samples: Option<usize>,
    pub downlink_queue_bytes: Option<usize>,
    pub max_link_retries: Option<u8>,
    pub e2e_ack_budget_percent: Option<u8>,
    pub neighbor_capacity: Option<usize>,
    pub route_capacity: Option<usize>,
    pub stream_capacity: Option<usize>,
    pub push_capacity: Option<usize>,
}

/// `[store]`: batching of the SQLite writer.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// Commit after this many samples.
    #[serde(default = "default_batch_samples")]
    pub batch_samples: usize,
    /// Commit at the latest this many seconds after a transaction began.
    #[serde(default = "default_batch_interval_s")]
    pub batch_interval_s: f64,
    /// The check run on the database at start: `"quick"` (`PRAGMA quick_check`, default) or
    /// `"full"` (`PRAGMA integrity_check`).
    #[serde(default)]
    pub integrity_check: IntegrityCheck,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            batch_samples: default_batch_samples(),
            batch_interval_s: default_batch_interval_s(),
            integrity_check: IntegrityCheck::default(),
        }
    }
}

fn default_batch_samples() -> usize {
    WriterConfig::default().batch_samples
}

fn default_batch_interval_s() -> f64 {
    WriterConfig::default().batch_interval.as_secs_f64()
}

/// Longest duration a key accepts (a year): keeps `Duration` arithmetic far from overflow.
const MAX_SECONDS: f64 = 365.0 * 86_400.0;

fn check_seconds(name: &str, v: Option<f64>) -> Result<(), String> {
    match v {
        Some(x) => borelink_config::check::seconds(name, x, MAX_SECONDS)
            .map(drop)
            .map_err(|e| e.to_string()),
        None => Ok(()),
    }
}

/// A protocol timer: at least [`borelink_net::MIN_TIMER_S`] (the bound the node checks too).
fn check_timer(name: &str, v: Option<f64>) -> Result<(), String> {
    match v {
        Some(x) => {
            borelink_config::check::seconds_between(name, x, borelink_net::MIN_TIMER_S, MAX_SECONDS)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        None => Ok(()),
    }
}

fn nonzero<T: Default + PartialEq>(name: &str, v: Option<T>) -> Result<(), String> {
    borelink_config::check::nonzero(name, v).map_err(|e| e.to_string())
}

/// `[expect]`: what the operator expects; deviations are flagged in the API and logs.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expectations {
    /// Nominal sample rate every node should report, Hz.
    pub sample_rate_hz: Option<u16>,
}

impl GatewayFileConfig {
    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<GatewayFileConfig, ConfigError> {
        Self::parse(&borelink_config::read_text(path)?, path)
    }

    /// Parses and validates TOML text; `path` only names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<GatewayFileConfig, ConfigError> {
        let cfg: GatewayFileConfig = borelink_config::parse_toml(text, path)?;
        cfg.validate().map_err(|message| ConfigError::Invalid {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), String> {
        if self.db.as_os_str().is_empty() {
            return Err("db: empty path".into());
        }
        if self.signing_key.as_os_str().is_empty() {
            return Err("signing_key: empty path".into());
        }
        if self
            .auth
            .as_ref()
            .is_some_and(|a| a.master_key.as_os_str().is_empty())
        {
            return Err("auth.master_key: empty path".into());
        }
        self.link.validate().map_err(|e| format!("link: {e}"))?;
        let p = &self.protocol;
        check_seconds("http.header_timeout_s", self.http.header_timeout_s)?;
        check_seconds("http.body_timeout_s", self.http.body_timeout_s)?;
        nonzero("http.max_connections", self.http.max_connections)?;
        check_timer("protocol.beacon_interval_s", p.beacon_interval_s)?;
        check_timer("protocol.e2e_ack_interval_s", p.e2e_ack_interval_s)?;
        check_timer("protocol.push_deadline_s", p.push_deadline_s)?;
        check_timer("protocol.push_retry_interval_s", p.push_retry_interval_s)?;
        borelink_config::check::at_least(
            "protocol.downlink_queue_bytes",
            p.downlink_queue_bytes,
            borelink_net::MIN_QUEUE_BYTES,
            "bytes (one large frame)",
        )
        .map_err(|e| e.to_string())?;
        check_seconds("store.batch_interval_s", Some(self.store.batch_interval_s))?;
        nonzero("protocol.link_bit_rate_bps", p.link_bit_rate_bps)?;
        let sizes = [
            (
                "protocol.reorder_capacity_samples",
                p.reorder_capacity_samples,
            ),
            ("protocol.downlink_queue_bytes", p.downlink_queue_bytes),
            ("protocol.neighbor_capacity", p.neighbor_capacity),
            ("protocol.route_capacity", p.route_capacity),
            ("protocol.stream_capacity", p.stream_capacity),
            ("protocol.push_capacity", p.push_capacity),
        ];
        for (name, v) in sizes {
            nonzero(name, v)?;
        }
        if let Some(b) = p.e2e_ack_budget_percent {
            if b == 0 || b > 100 {
                return Err(format!(
                    "protocol.e2e_ack_budget_percent must be in 1..=100, got {b}"
                ));
            }
        }
        nonzero("store.batch_samples", Some(self.store.batch_samples))?;
        nonzero("expect.sample_rate_hz", self.expect.sample_rate_hz)?;
        if let Some(m) = &self.mqtt {
            m.validate()?;
        }
        if let Some(w) = &self.wits {
            w.validate()?;
        }
        Ok(())
    }

    /// The protocol machine's configuration: defaults overridden by `[protocol]`.
    pub fn net_config(&self, boot_epoch: u32) -> GatewayConfig {
        let p = &self.protocol;
        let mut c = GatewayConfig {
            boot_epoch,
            // End-to-end acks cover only what the store committed (a full disk loses nothing).
            ack_stored_only: true,
            ..GatewayConfig::default()
        };
        let secs = Duration::from_secs_f64;
        if let Some(v) = p.link_bit_rate_bps {
            c.link_bit_rate_bps = v;
        }
        if let Some(v) = p.beacon_interval_s {
            c.beacon_interval = secs(v);
        }
        if let Some(v) = p.e2e_ack_interval_s {
            c.e2e_ack_interval = secs(v);
        }
        if let Some(v) = p.push_deadline_s {
            c.push_deadline = secs(v);
        }
        if let Some(v) = p.push_retry_interval_s {
            c.push_retry_interval = secs(v);
        }
        if let Some(v) = p.reorder_capacity_samples {
            c.reorder_capacity_samples = v;
        }
        if let Some(v) = p.downlink_queue_bytes {
            c.downlink_queue_bytes = v;
        }
        if let Some(v) = p.max_link_retries {
            c.max_link_retries = v;
        }
        if let Some(v) = p.e2e_ack_budget_percent {
            c.e2e_ack_budget_percent = v;
        }
        if let Some(v) = p.neighbor_capacity {
            c.neighbor_capacity = v;
        }
        if let Some(v) = p.route_capacity {
            c.route_capacity = v;
        }
        if let Some(v) = p.stream_capacity {
            c.stream_capacity = v;
        }
        if let Some(v) = p.push_capacity {
            c.push_capacity = v;
        }
        c
    }

    pub fn writer_config(&self) -> WriterConfig {
        WriterConfig {
            batch_samples: self.store.batch_samples,
            batch_interval: Duration::from_secs_f64(self.store.batch_interval_s),
            integrity_check: self.store.integrity_check,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../../config/examples/gateway.toml");

    #[test]
    fn example_config_parses() {
        let c = GatewayFileConfig::parse(EXAMPLE, Path::new("gateway.toml")).unwrap();
        assert_eq!(c.http_bind.to_string(), DEFAULT_HTTP_BIND);
        assert_eq!(c.db, PathBuf::from("data/gateway.db"));
        assert_eq!(
            c.signing_key,
            PathBuf::from("config/examples/keys/gateway.key")
        );
        assert_eq!(
            c.auth.as_ref().map(|a| a.master_key.clone()),
            Some(PathBuf::from("config/examples/keys/auth-master.key"))
        );
        match &c.link {
            LinkConfig::Udp(u) => {
                assert_eq!(u.bind.to_string(), "127.0.0.1:7800");
                assert_eq!(u.peers.len(), 1);
                assert_eq!(u.peers[0].to_string(), "127.0.0.1:7801");
            }
            other => panic!("expected udp, got {other:?}"),
        }
        let n = c.net_config(3);
        assert_eq!(n.boot_epoch, 3);
        assert_eq!(n.push_deadline, Duration::from_secs(300));
    }

    #[test]
    fn minimal_config_takes_defaults() {
        let text =
            "db = \"x.db\"\nsigning_key = \"k\"\n[link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\n";
        let c = GatewayFileConfig::parse(text, Path::new("m.toml")).unwrap();
        assert_eq!(c.http_bind.to_string(), DEFAULT_HTTP_BIND);
        let n = c.net_config(1);
        let d = GatewayConfig::default();
        assert_eq!(n.beacon_interval, d.beacon_interval);
        assert_eq!(
            c.writer_config().batch_samples,
            WriterConfig::default().batch_samples
        );
        assert_eq!(c.writer_config().integrity_check, IntegrityCheck::Quick);
        let full = format!("{text}[store]\nintegrity_check = \"full\"\n[protocol]\ndownlink_queue_bytes = 768\nbeacon_interval_s = 0.01\n");
        let c = GatewayFileConfig::parse(&full, Path::new("m.toml")).unwrap();
        assert_eq!(c.writer_config().integrity_check, IntegrityCheck::Full);
        assert_eq!(IntegrityCheck::Full.as_str(), "full");
        assert!(c.mqtt.is_none());
        let with_mqtt = format!("{text}[mqtt]\nurl = \"mqtt://127.0.0.1:1883\"\n");
        let c = GatewayFileConfig::parse(&with_mqtt, Path::new("m.toml")).unwrap();
        let m = c.mqtt.unwrap();
        assert_eq!(
            (m.group_id.as_str(), m.edge_node_id.as_str()),
            ("borelink", "gateway")
        );
    }

    #[test]
    fn errors_name_the_problem() {
        let base =
            "db = \"x.db\"\nsigning_key = \"k\"\n[link]\nkind = \"udp\"\nbind = \"127.0.0.1:0\"\n";
        let cases = [
            (format!("{base}bogus = 1\n"), "bogus"),
            (
                format!("{base}[protocol]\npush_deadline_s = 0\n"),
                "push_deadline_s must be",
            ),
            (
                format!("{base}[protocol]\nbeacon_interval_s = nan\n"),
                "beacon_interval_s must be",
            ),
            (
                format!("{base}[protocol]\nbeacon_interval = 5\n"),
                "beacon_interval",
            ),
            (
                format!("{base}[store]\nbatch_samples = 0\n"),
                "batch_samples",
            ),
            (
                format!("{base}[protocol]\ne2e_ack_budget_percent = 101\n"),
                "e2e_ack_budget_percent",
            ),
            ("db = \"x.db\"\n".to_string(), "signing_key"),
            (base.replace("127.0.0.1:0", "not-an-address"), "invalid"),
            (
                format!("{base}[expect]\nsample_rate_hz = 0\n"),
                "sample_rate_hz",
            ),
            // Bounds shared with the node (borelink_net::MIN_TIMER_S, MIN_QUEUE_BYTES).
            (
                format!("{base}[protocol]\nbeacon_interval_s = 1e-12\n"),
                "protocol.beacon_interval_s must be a number of seconds in [0.01, ",
            ),
            (
                format!("{base}[protocol]\npush_retry_interval_s = 0.001\n"),
                "protocol.push_retry_interval_s",
            ),
            (
                format!("{base}[protocol]\ndownlink_queue_bytes = 1\n"),
                "protocol.downlink_queue_bytes must be at least 768 bytes",
            ),
            (
                format!("{base}[store]\nintegrity_check = \"fast\"\n"),
                "integrity_check",
            ),
            (
                format!("{base}[mqtt]\nurl = \"tcp://127.0.0.1:1883\"\n"),
                "mqtt.url",
            ),
            (format!("{base}[mqtt]\ngroup_id = \"g\"\n"), "url"),
        ];
        for (text, want) in cases {
            let e = GatewayFileConfig::parse(&text, Path::new("bad.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("bad.toml: "), "{e}");
            assert!(e.contains(want), "{e:?} should mention {want:?}");
        }
    }
}
