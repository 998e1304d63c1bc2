//! `[mqtt]` of the gateway config: the broker URL (`mqtt://host[:port]` or
//! `mqtts://host[:port]`, the only required key), client id, a credentials file, the
//! Sparkplug group and edge node ids, and the publisher's bounds. Every key is documented in
//! `docs/integration.md`, "Configuration".

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::sparkplug;

/// `[mqtt]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MqttConfig {
    /// `mqtt://host[:port]` (default port 1883) or `mqtts://host[:port]` (TLS, 8883).
    pub url: String,
    /// MQTT client id (default `borelink-<group_id>-<edge_node_id>`).
    #[serde(default)]
    pub client_id: Option<String>,
    /// A file holding `username:password` on its first line (none: no credentials).
    #[serde(default)]
    pub credentials_file: Option<PathBuf>,
    /// PEM file of the CA certificates to trust for `mqtts://` (default: the system's roots).
    #[serde(default)]
    pub ca_file: Option<PathBuf>,
    /// Sparkplug group id (default `borelink`).
    #[serde(default = "default_group_id")]
    pub group_id: String,
    /// Sparkplug edge node id: one per gateway on a broker (default `gateway`).
    #[serde(default = "default_edge_node_id")]
    pub edge_node_id: String,
    /// Most samples in one `DDATA` message (default 500).
    #[serde(default = "default_max_batch_samples")]
    pub max_batch_samples: usize,
    /// Messages published and not yet acknowledged by the broker at most (default 64).
    #[serde(default = "default_max_inflight")]
    pub max_inflight: u16,
    /// Samples waiting for publication at most; beyond, the oldest are skipped (they stay in
    /// SQLite) and counted in `borelink_mqtt_samples_skipped_total` (default 50 000 000).
    #[serde(default = "default_max_backlog_samples")]
    pub max_backlog_samples: u64,
    /// A node with no new sample for this long gets a `DDEATH` (default 60 s).
    #[serde(default = "default_node_lost_s")]
    pub node_lost_s: f64,
    /// MQTT keep-alive (default 15 s).
    #[serde(default = "default_keep_alive_s")]
    pub keep_alive_s: f64,
    /// How often the store is read for new samples (default 0.05 s).
    #[serde(default = "default_poll_interval_s")]
    pub poll_interval_s: f64,
}

fn default_group_id() -> String {
    "borelink".into()
}
fn default_edge_node_id() -> String {
    "gateway".into()
}
fn default_max_batch_samples() -> usize {
    500
}
fn default_max_inflight() -> u16 {
    64
}
fn default_max_backlog_samples() -> u64 {
    50_000_000
}
fn default_node_lost_s() -> f64 {
    60.0
}
fn default_keep_alive_s() -> f64 {
    15.0
}
fn default_poll_interval_s() -> f64 {
    0.05
}

/// A broker address from `url`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrokerUrl {
    pub tls: bool,
    pub host: String,
    pub port: u16,
}

/// Parses `mqtt://host[:port]` / `mqtts://host[:port]` (IPv6 in brackets).
pub fn parse_url(url: &str) -> Result<BrokerUrl, String> {
    let (tls, rest) = if let Some(r) = url.strip_prefix("mqtt://") {
        (false, r)
    } else if let Some(r) = url.strip_prefix("mqtts://") {
        (true, r)
    } else {
        return Err(format!(
            "mqtt.url: {url:?} must start with mqtt:// or mqtts://"
        ));
    };
    let rest = rest.strip_suffix('/').unwrap_or(rest);
    if rest.contains(['/', '@', '?', '#']) {
        return Err(format!(
            "mqtt.url: {url:?}: only a host and a port (credentials go in credentials_file)"
        ));
    }
    let default_port = if tls { 8883 } else { 1883 };
    let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
        let (h, after) = v6
            .split_once(']')
            .ok_or_else(|| format!("mqtt.url: {url:?}: unclosed '['"))?;
        match after {
            "" => (h, None),
            p => (
                h,
                Some(
                    p.strip_prefix(':')
                        .ok_or_else(|| format!("mqtt.url: {url:?}: bad port"))?,
                ),
            ),
        }
    } else {
        match rest.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (rest, None),
        }
    };
    if host.is_empty() {
        return Err(format!("mqtt.url: {url:?}: no host"));
    }
    let port = match port {
        None => default_port,
        Some(p) => match p.parse::<u16>() {
            Ok(0) | Err(_) => return Err(format!("mqtt.url: {url:?}: bad port {p:?}")),
            Ok(p) => p,
        },
    };
    Ok(BrokerUrl {
        tls,
        host: host.to_string(),
        port,
    })
}

/// `username:password` from the first line of `path`.
pub fn read_credentials(path: &Path) -> Result<(String, String), String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("mqtt.credentials_file {}: {e}", path.display()))?;
    let line = text.lines().next().unwrap_or("");
    match line.split_once(':') {
        Some((u, p)) if !u.is_empty() => Ok((u.to_string(), p.to_string())),
        _ => Err(format!(
            "mqtt.credentials_file {}: the first line must be username:password",
            path.display()
        )),
    }
}

impl MqttConfig {
    /// Checks every key (called by the gateway config's validation).
    pub fn validate(&self) -> Result<(), String> {
        parse_url(&self.url)?;
        sparkplug::check_id("mqtt.group_id", &self.group_id)?;
        sparkplug::check_id("mqtt.edge_node_id", &self.edge_node_id)?;
        if let Some(c) = &self.client_id {
            if c.is_empty() {
                return Err("mqtt.client_id: empty".into());
            }
        }
        if self.max_batch_samples == 0 || self.max_batch_samples > 100_000 {
            return Err(format!(
                "mqtt.max_batch_samples must be in 1..=100000, got {}",
                self.max_batch_samples
            ));
        }
        if self.max_inflight == 0 {
            return Err("mqtt.max_inflight must be at least 1".into());
        }
        if self.max_backlog_samples == 0 {
            return Err("mqtt.max_backlog_samples must be at least 1".into());
        }
        let year = 365.0 * 86_400.0;
        for (name, v, min) in [
            ("mqtt.node_lost_s", self.node_lost_s, 0.1),
            ("mqtt.keep_alive_s", self.keep_alive_s, 1.0),
            ("mqtt.poll_interval_s", self.poll_interval_s, 0.001),
        ] {
            borelink_config::check::seconds_between(name, v, min, year)
                .map_err(|e| e.to_string())?;
        }
        if self.keep_alive_s > f64::from(u16::MAX) {
            return Err("mqtt.keep_alive_s must be at most 65535".into());
        }
        Ok(())
    }

    /// The client id used (the key or its default).
    pub fn client_id(&self) -> String {
        self.client_id
            .clone()
            .unwrap_or_else(|| format!("borelink-{}-{}", self.group_id, self.edge_node_id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(extra: &str) -> Result<MqttConfig, String> {
        let c: MqttConfig = toml::from_str(&format!("url = \"mqtt://127.0.0.1:1883\"\n{extra}"))
            .map_err(|e| e.to_string())?;
        c.validate().map(|()| c)
    }

    #[test]
    fn a_url_alone_takes_every_default() {
        let c = cfg("").unwrap();
        assert_eq!(c.group_id, "borelink");
        assert_eq!(c.edge_node_id, "gateway");
        assert_eq!(c.client_id(), "borelink-borelink-gateway");
        assert_eq!(c.max_batch_samples, 500);
        assert!(c.credentials_file.is_none());
    }

    #[test]
    fn urls() {
        let u = |s| parse_url(s);
        assert_eq!(
            u("mqtt://127.0.0.1:1884").unwrap(),
            BrokerUrl {
                tls: false,
                host: "127.0.0.1".into(),
                port: 1884
            }
        );
        assert_eq!(u("mqtts://broker.example").unwrap().port, 8883);
        assert!(u("mqtts://broker.example").unwrap().tls);
        assert_eq!(u("mqtt://[::1]:99").unwrap().host, "::1");
        assert_eq!(u("mqtt://[::1]").unwrap().port, 1883);
        for bad in [
            "http://x",
            "mqtt://",
            "mqtt://h:0",
            "mqtt://h:70000",
            "mqtt://u:p@h",
            "mqtt://h/topic",
            "mqtt://[::1",
        ] {
            assert!(u(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn errors_name_the_key() {
        for (extra, want) in [
            ("edge_node_id = \"a/b\"", "mqtt.edge_node_id"),
            ("group_id = \"\"", "mqtt.group_id"),
            ("max_batch_samples = 0", "mqtt.max_batch_samples"),
            ("max_inflight = 0", "mqtt.max_inflight"),
            ("node_lost_s = -1", "mqtt.node_lost_s"),
            ("keep_alive_s = nan", "mqtt.keep_alive_s"),
            ("bogus = 1", "bogus"),
        ] {
            let e = cfg(extra).unwrap_err();
            assert!(e.contains(want), "{e:?} should mention {want}");
        }
    }

    #[test]
    fn credentials_come_from_a_file() {
        let dir = std::env::temp_dir().join(format!("borelink-mqtt-cred-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("cred");
        std::fs::write(&f, "gw:s3cr:et\n").unwrap();
        assert_eq!(
            read_credentials(&f).unwrap(),
            ("gw".to_string(), "s3cr:et".to_string())
        );
        std::fs::write(&f, "nocolon\n").unwrap();
        assert!(read_credentials(&f)
            .unwrap_err()
            .contains("username:password"));
        assert!(read_credentials(&dir.join("missing")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
