//! The node daemon's TOML configuration (`borelink node --config FILE`): identity, data
//! directory, the gateway's public key, the `[link]` (borelink-link's [`LinkConfig`]), the
//! `[[sensor]]` list (borelink-imu's [`SensorConfig`] plus `send`), batching, status period,
//! `[protocol]` knobs mapped onto [`borelink_net::NodeConfig`], the condition-number limit and
//! the optional local control socket. Every key is documented in `docs/operations.md`.
//!
//! Relative paths (`data_dir`, `gateway_public_key`) are taken relative to the working
//! directory of the daemon, not of the config file.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use borelink_imu::SensorConfig;
use borelink_link::LinkConfig;
use borelink_proto::{NodeId, SampleKind, GATEWAY_ID, MAX_SAMPLES_PER_BATCH, MAX_SENSORS_PER_NODE};
use serde::{Deserialize, Serialize};

use crate::schedule::RigStep;
use borelink_params::DEFAULT_MAX_CONDITION_NUMBER;

/// Largest accepted `max_condition_number`: above it a matrix counts as singular anyway
/// (`borelink_calib::SINGULAR_CONDITION`), and the limit stays finite as the f32 the status
/// reports.
const MAX_CONDITION_LIMIT: f64 = borelink_calib::SINGULAR_CONDITION;

/// A config that cannot be used; the message names the file and key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read or does not parse (names the file).
    #[error(transparent)]
    File(#[from] borelink_config::FileError),
    #[error("config key `{key}`: {reason}")]
    Invalid { key: String, reason: String },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

impl From<borelink_config::Invalid> for ConfigError {
    fn from(e: borelink_config::Invalid) -> Self {
        invalid(e.key, e.reason)
    }
}

/// What a sensor's batches carry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SendMode {
    /// Raw sensor output (the gateway calibrates from these).
    #[default]
    Raw,
    /// Output of the correction stage.
    Corrected,
}

impl SendMode {
    pub fn kind(self) -> SampleKind {
        match self {
            SendMode::Raw => SampleKind::Raw,
            SendMode::Corrected => SampleKind::Corrected,
        }
    }
}

/// One `[[sensor]]` table: `send` plus the device keys of borelink-imu's `SensorConfig`
/// (`kind = "simulated" | "vectornav"`, ...). Unknown keys are rejected by the device config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeSensorConfig {
    #[serde(default)]
    pub send: SendMode,
    /// Rig schedule of a simulated sensor (see [`crate::schedule`]).
    #[serde(default)]
    pub schedule: Vec<RigStep>,
    /// Repeat the schedule every this many seconds.
    #[serde(default)]
    pub repeat_s: Option<f64>,
    #[serde(flatten)]
    pub device: SensorConfig,
}

/// `[protocol]`: tunables of the node's protocol machine; omitted keys take
/// `borelink_net::NodeConfig::new` defaults.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolConfig {
    pub link_bit_rate_bps: Option<u32>,
    pub beacon_interval_s: Option<f64>,
    pub ring_capacity_samples: Option<usize>,
    pub uplink_queue_bytes: Option<usize>,
    pub downlink_queue_bytes: Option<usize>,
    pub max_link_retries: Option<u8>,
    pub parent_timeout_s: Option<f64>,
    pub e2e_resend_timeout_s: Option<f64>,
    pub max_batch_samples: Option<usize>,
    pub neighbor_capacity: Option<usize>,
    pub route_capacity: Option<usize>,
}

fn default_samples_per_frame() -> usize {
    10
}
fn default_status_interval() -> f64 {
    10.0
}
fn default_max_condition() -> f64 {
    DEFAULT_MAX_CONDITION_NUMBER
}

/// The whole node config file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    /// Node id, `1..`; 1 is nearest the surface. 0 is the gateway's.
    pub id: NodeId,
    /// Directory of the parameter store (`node-state.json`).
    pub data_dir: PathBuf,
    /// The gateway's Ed25519 public key file (`borelink-keys` format).
    pub gateway_public_key: PathBuf,
    /// Samples per batch, `1..=64`.
    #[serde(default = "default_samples_per_frame")]
    pub samples_per_frame: usize,
    /// Status report period, seconds.
    #[serde(default = "default_status_interval")]
    pub status_interval_s: f64,
    /// Largest accepted condition number of a pushed `M0`.
    #[serde(default = "default_max_condition")]
    pub max_condition_number: f64,
    /// Optional local control socket (TCP, line protocol), e.g. `127.0.0.1:7901`.
    #[serde(default)]
    pub control: Option<SocketAddr>,
    pub link: LinkConfig,
    #[serde(default)]
    pub protocol: ProtocolConfig,
    #[serde(default, rename = "sensor")]
    pub sensors: Vec<NodeSensorConfig>,
    /// `[auth]`: frame authentication (docs/security.md). Absent: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auth: Option<NodeAuthConfig>,
}

/// `[auth]` of a node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeAuthConfig {
    /// This node's frame key file (`borelink keygen --node-key N --master FILE`).
    pub key: PathBuf,
    /// During a key changeover: the other generation's key file, also accepted
    /// (docs/security.md, "Frame key rotation").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accept_key: Option<PathBuf>,
}

/// A timer of the node: at least [`borelink_net::MIN_TIMER_S`] (the bound the gateway checks
/// too), at most a day.
fn secs(key: &str, v: f64) -> Result<Duration, ConfigError> {
    Ok(borelink_config::check::seconds_between(
        key,
        v,
        borelink_net::MIN_TIMER_S,
        86_400.0,
    )?)
}

/// A queue bound: at least [`borelink_net::MIN_QUEUE_BYTES`] (the bound the gateway checks
/// too).
fn queue_bytes(key: &str, v: usize) -> Result<usize, ConfigError> {
    borelink_config::check::at_least(
        key,
        Some(v),
        borelink_net::MIN_QUEUE_BYTES,
        "bytes (one large frame)",
    )?;
    Ok(v)
}

impl NodeConfig {
    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::parse_named(&borelink_config::read_text(path)?, path)
    }

    /// Parses and validates config text.
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        Self::parse_named(text, Path::new("<config>"))
    }

    /// Parses and validates config text; `path` only names the source in errors.
    fn parse_named(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: NodeConfig = borelink_config::parse_toml(text, path)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.id == GATEWAY_ID {
            return Err(invalid("id", "0 is the gateway's id; nodes are 1.."));
        }
        if self.data_dir.as_os_str().is_empty() {
            return Err(invalid("data_dir", "empty path"));
        }
        if self.gateway_public_key.as_os_str().is_empty() {
            return Err(invalid("gateway_public_key", "empty path"));
        }
        if !(1..=MAX_SAMPLES_PER_BATCH).contains(&self.samples_per_frame) {
            return Err(invalid(
                "samples_per_frame",
                format!("must be in 1..={MAX_SAMPLES_PER_BATCH}"),
            ));
        }
        secs("status_interval_s", self.status_interval_s)?;
        if !(1.0..=MAX_CONDITION_LIMIT).contains(&self.max_condition_number) {
            return Err(invalid(
                "max_condition_number",
                format!("must be a number in 1..={MAX_CONDITION_LIMIT:e}"),
            ));
        }
        self.link
            .validate()
            .map_err(|e| invalid("link", e.to_string()))?;
        if self.sensors.is_empty() {
            return Err(invalid("sensor", "at least one [[sensor]] is required"));
        }
        if self.sensors.len() > MAX_SENSORS_PER_NODE {
            return Err(invalid(
                "sensor",
                format!("at most {MAX_SENSORS_PER_NODE} sensors per node"),
            ));
        }
        for (i, s) in self.sensors.iter().enumerate() {
            s.device.validate().map_err(|e| match e {
                borelink_imu::ConfigError::Invalid { key, reason } => {
                    invalid(format!("sensor[{i}].{key}"), reason)
                }
            })?;
            if !s.schedule.is_empty() || s.repeat_s.is_some() {
                if !matches!(s.device, SensorConfig::Simulated(_)) {
                    return Err(invalid(
                        format!("sensor[{i}].schedule"),
                        "only simulated sensors have a rig",
                    ));
                }
                crate::schedule::validate(&s.schedule, s.repeat_s)
                    .map_err(|(key, reason)| invalid(format!("sensor[{i}].{key}"), reason))?;
            }
        }
        self.net_config()?;
        Ok(())
    }

    /// The protocol machine's configuration.
    pub fn net_config(&self) -> Result<borelink_net::NodeConfig, ConfigError> {
        let mut c = borelink_net::NodeConfig::new(self.id);
        let p = &self.protocol;
        c.status_interval = secs("status_interval_s", self.status_interval_s)?;
        if let Some(v) = p.link_bit_rate_bps {
            if v == 0 {
                return Err(invalid("protocol.link_bit_rate_bps", "must be > 0"));
            }
            c.link_bit_rate_bps = v;
        }
        if let Some(v) = p.beacon_interval_s {
            c.beacon_interval = secs("protocol.beacon_interval_s", v)?;
        }
        if let Some(v) = p.parent_timeout_s {
            c.parent_timeout = secs("protocol.parent_timeout_s", v)?;
        }
        if let Some(v) = p.ring_capacity_samples {
            if v == 0 {
                return Err(invalid("protocol.ring_capacity_samples", "must be > 0"));
            }
            c.ring_capacity_samples = v;
        }
        if let Some(v) = p.uplink_queue_bytes {
            c.uplink_queue_bytes = queue_bytes("protocol.uplink_queue_bytes", v)?;
        }
        if let Some(v) = p.downlink_queue_bytes {
            c.downlink_queue_bytes = queue_bytes("protocol.downlink_queue_bytes", v)?;
        }
        if let Some(v) = p.max_link_retries {
            c.max_link_retries = v;
        }
        if let Some(v) = p.e2e_resend_timeout_s {
            c.e2e_resend_timeout = secs("protocol.e2e_resend_timeout_s", v)?;
        }
        if let Some(v) = p.max_batch_samples {
            if !(1..=MAX_SAMPLES_PER_BATCH).contains(&v) {
                return Err(invalid(
                    "protocol.max_batch_samples",
                    format!("must be in 1..={MAX_SAMPLES_PER_BATCH}"),
                ));
            }
            c.max_batch_samples = v;
        }
        for (key, value, target) in [
            (
                "protocol.neighbor_capacity",
                p.neighbor_capacity,
                &mut c.neighbor_capacity,
            ),
            (
                "protocol.route_capacity",
                p.route_capacity,
                &mut c.route_capacity,
            ),
        ] {
            if let Some(v) = value {
                if !(1..=65_536).contains(&v) {
                    return Err(invalid(key, "must be in 1..=65536"));
                }
                *target = v;
            }
        }
        Ok(c)
    }

    /// The status period.
    pub fn status_interval(&self) -> Duration {
        secs("status_interval_s", self.status_interval_s).unwrap_or(Duration::from_secs(10))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
id = 2
data_dir = "data/node-2"
gateway_public_key = "keys/gateway.pub"
samples_per_frame = 5
control = "127.0.0.1:7902"

[link]
kind = "udp"
bind = "127.0.0.1:7802"
peers = ["127.0.0.1:7801", "127.0.0.1:7803"]

[protocol]
beacon_interval_s = 2
max_link_retries = 3

[[sensor]]
kind = "simulated"
send = "corrected"
rate_hz = 50
seed = 7

schedule = [
  { at_s = 0, pose = { pitch_deg = 10 } },
  { at_s = 5, rotation = { axis = [0, 0, 1], rate_deg_s = 30 } },
  { at_s = 10, still = true, temp_c = 40 },
]
repeat_s = 15

[[sensor]]
kind = "vectornav"
port = "/dev/ttyUSB0"
"#;

    #[test]
    fn parses_a_full_config() {
        let c = NodeConfig::parse(GOOD).unwrap();
        assert_eq!(c.id, 2);
        assert_eq!(c.sensors.len(), 2);
        assert_eq!(c.sensors[0].send, SendMode::Corrected);
        assert_eq!(c.sensors[1].send, SendMode::Raw);
        assert_eq!(c.sensors[0].schedule.len(), 3);
        assert_eq!(c.sensors[0].schedule[2].temp_c, Some(40.0));
        assert_eq!(c.sensors[0].repeat_s, Some(15.0));
        assert!(
            matches!(&c.sensors[0].device, SensorConfig::Simulated(s) if s.rate_hz == 50.0 && s.seed == 7)
        );
        let n = c.net_config().unwrap();
        assert_eq!(n.beacon_interval, Duration::from_secs(2));
        assert_eq!(n.max_link_retries, 3);
        let c = NodeConfig::parse(&GOOD.replace(
            "max_link_retries = 3",
            "e2e_resend_timeout_s = 3.5\nneighbor_capacity = 4",
        ))
        .unwrap();
        let n = c.net_config().unwrap();
        assert_eq!(n.e2e_resend_timeout, Duration::from_millis(3500));
        assert_eq!(n.neighbor_capacity, 4);
        assert_eq!(n.status_interval, Duration::from_secs(10));
        assert_eq!(c.max_condition_number, DEFAULT_MAX_CONDITION_NUMBER);
    }

    #[test]
    fn example_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/examples");
        let mut seen = 0;
        for i in 1..=3 {
            let c = NodeConfig::load(&dir.join(format!("node-{i}.toml"))).unwrap();
            assert_eq!(usize::from(c.id), i);
            assert_eq!(
                c.gateway_public_key,
                Path::new("config/examples/keys/gateway.pub")
            );
            seen += 1;
        }
        assert_eq!(seen, 3);
        // The demo public key in the examples is readable and matches the demo secret key.
        let pk = borelink_keys::read_verifying_key(&dir.join("keys/gateway.pub")).unwrap();
        let sk = borelink_keys::read_signing_key(&dir.join("keys/gateway.key")).unwrap();
        assert_eq!(sk.verifying_key(), pk);
    }

    #[test]
    fn load_names_the_file() {
        let e = NodeConfig::load(Path::new("/nonexistent/node.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/node.toml"), "{e}");
        let dir = std::env::temp_dir().join(format!("borelink-node-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(&p, "id = \"x\"\n").unwrap();
        let e = NodeConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains("id"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn err(text: &str) -> String {
        NodeConfig::parse(text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_the_key() {
        let e = err(&GOOD.replace("samples_per_frame = 5", "samples_per_frame = 500"));
        assert!(e.contains("samples_per_frame"), "{e}");
        let e = err(&GOOD.replace("id = 2", "id = 2\nbogus = 1"));
        assert!(e.contains("bogus"), "{e}");
        let e = err(&GOOD.replace("seed = 7", "seed = 7\nsede = 8"));
        assert!(e.contains("sede"), "{e}");
        let e = err(&GOOD.replace("rate_hz = 50", "rate_hz = -1"));
        assert!(e.contains("sensor[0].rate_hz"), "{e}");
        let e = err(&GOOD.replace("send = \"corrected\"", "send = \"cooked\""));
        assert!(e.contains("cooked"), "{e}");
        let e = err(&GOOD.replace("repeat_s = 15", "repeat_s = 5"));
        assert!(e.contains("sensor[0].repeat_s"), "{e}");
        let e = err(&GOOD.replace("at_s = 5,", "at_s = 50,"));
        assert!(e.contains("sensor[0].schedule[2].at_s"), "{e}");
        let e = err(&GOOD.replace(
            "port = \"/dev/ttyUSB0\"",
            "port = \"/dev/ttyUSB0\"\nrepeat_s = 3",
        ));
        assert!(e.contains("sensor[1].schedule"), "{e}");
        let e = err(&GOOD.replace("still = true", "stil = true"));
        assert!(e.contains("stil"), "{e}");
        let e = err(&GOOD.replace("id = 2", "id = 0"));
        assert!(e.contains("`id`"), "{e}");
        for bad in ["0.5", "1e13", "nan"] {
            let e = err(&GOOD.replace("id = 2", &format!("id = 2\nmax_condition_number = {bad}")));
            assert!(e.contains("max_condition_number"), "{bad}: {e}");
        }
        let ok = GOOD.replace("id = 2", "id = 2\nmax_condition_number = 1e12");
        assert_eq!(NodeConfig::parse(&ok).unwrap().max_condition_number, 1e12);
        let e = err(&GOOD.replace("beacon_interval_s = 2", "beacon_interval_s = 0"));
        assert!(e.contains("protocol.beacon_interval_s"), "{e}");
        // Bounds shared with the gateway (borelink_net): a timer below MIN_TIMER_S, a queue
        // below one large frame.
        let e = err(&GOOD.replace("beacon_interval_s = 2", "beacon_interval_s = 1e-12"));
        assert!(e.contains("protocol.beacon_interval_s"), "{e}");
        assert!(e.contains("[0.01, "), "{e}");
        for key in ["downlink_queue_bytes", "uplink_queue_bytes"] {
            let e = err(&GOOD.replace(
                "max_link_retries = 3",
                &format!("max_link_retries = 3\n{key} = 1"),
            ));
            assert!(e.contains(&format!("protocol.{key}")), "{e}");
            assert!(
                e.contains(&borelink_net::MIN_QUEUE_BYTES.to_string()),
                "{e}"
            );
            let ok = GOOD.replace(
                "max_link_retries = 3",
                &format!(
                    "max_link_retries = 3\n{key} = {}",
                    borelink_net::MIN_QUEUE_BYTES
                ),
            );
            NodeConfig::parse(&ok).unwrap().net_config().unwrap();
        }
        let e = err(&GOOD.replace(
            "max_link_retries = 3",
            "max_link_retries = 3\nroute_capacity = 0",
        ));
        assert!(e.contains("protocol.route_capacity"), "{e}");
        let e = err(&GOOD.replace(
            "max_link_retries = 3",
            "max_link_retries = 3\nmax_batch_samples = 257",
        ));
        assert!(e.contains("protocol.max_batch_samples"), "{e}");
        let e = err(&GOOD.replace("max_link_retries = 3", "max_link_retry = 3"));
        assert!(e.contains("max_link_retry"), "{e}");
        let e = err(&GOOD.replace("\"127.0.0.1:7801\", ", "\"127.0.0.1:7803\", "));
        assert!(e.contains("link"), "{e}");
        let e = err(GOOD.split("[[sensor]]").next().unwrap());
        assert!(e.contains("sensor"), "{e}");
    }
}
