//! The `[link]` configuration the node and gateway daemons embed: a tagged [`LinkConfig`]
//! (`kind = "udp"` or `kind = "serial"`), each with an optional `[link.impairment]` table
//! ([`Impairment`], all effects off by default). Every key is documented in `docs/media.md`.

use std::net::SocketAddr;

use borelink_config::check;
use serde::{Deserialize, Serialize};

use crate::{LinkError, DEFAULT_MAX_FRAME};

/// Largest frame bound a config may ask for (a UDP datagram's payload limit).
pub const MAX_FRAME_LIMIT: usize = 65_507;

/// One link of a daemon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LinkConfig {
    /// UDP datagrams (frames ready together packed into one), sent to every listed peer.
    Udp(UdpConfig),
    /// A serial port carrying `0x00`-delimited frames.
    Serial(SerialConfig),
}

impl LinkConfig {
    /// The impairment table of either kind.
    pub fn impairment(&self) -> &Impairment {
        match self {
            LinkConfig::Udp(c) => &c.impairment,
            LinkConfig::Serial(c) => &c.impairment,
        }
    }

    /// Check every value (the serde types already guarantee well-formed addresses).
    pub fn validate(&self) -> Result<(), LinkError> {
        match self {
            LinkConfig::Udp(c) => c.validate(),
            LinkConfig::Serial(c) => c.validate(),
        }
    }
}

fn default_max_frame() -> usize {
    DEFAULT_MAX_FRAME
}

fn check_max_frame(max_frame: usize) -> Result<(), LinkError> {
    if (2..=MAX_FRAME_LIMIT).contains(&max_frame) {
        Ok(())
    } else {
        Err(LinkError::Config(format!(
            "max_frame {max_frame} outside 2..={MAX_FRAME_LIMIT}"
        )))
    }
}

/// UDP medium: bind one address, hear and reach only the listed peers ("radio range").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UdpConfig {
    /// Local address to bind, e.g. `127.0.0.1:7801` (port 0: any free port).
    pub bind: SocketAddr,
    /// Peers within range: every frame is sent to each; datagrams from others are dropped.
    #[serde(default)]
    pub peers: Vec<SocketAddr>,
    /// Accept datagrams from unlisted sources too (default false: drop and count them).
    #[serde(default)]
    pub accept_unlisted: bool,
    /// Largest frame in bytes; bigger frames are dropped and counted.
    #[serde(default = "default_max_frame")]
    pub max_frame: usize,
    /// Frames ready at the same moment are packed into one datagram of at most this many
    /// bytes (each ends with its `0x00`, as on a serial line); 0 = one frame per datagram.
    /// A frame larger than this goes alone. Receivers accept either way.
    #[serde(default = "default_pack_bytes")]
    pub pack_bytes: usize,
    /// Channel impairment applied to what this side sends (per datagram).
    #[serde(default)]
    pub impairment: Impairment,
}

/// Default packing bound: the UDP payload of one 1500-byte Ethernet MTU.
pub const DEFAULT_PACK_BYTES: usize = 1472;

fn default_pack_bytes() -> usize {
    DEFAULT_PACK_BYTES
}

impl UdpConfig {
    /// A config binding `bind` with `peers` and no impairment.
    pub fn new(bind: SocketAddr, peers: Vec<SocketAddr>) -> Self {
        UdpConfig {
            bind,
            peers,
            accept_unlisted: false,
            max_frame: DEFAULT_MAX_FRAME,
            pack_bytes: DEFAULT_PACK_BYTES,
            impairment: Impairment::default(),
        }
    }

    /// Check the values: no duplicate peer, no peer equal to the bind address.
    pub fn validate(&self) -> Result<(), LinkError> {
        check_max_frame(self.max_frame)?;
        if self.pack_bytes > MAX_FRAME_LIMIT {
            return Err(LinkError::Config(format!(
                "pack_bytes {} above {MAX_FRAME_LIMIT} (0 = no packing)",
                self.pack_bytes
            )));
        }
        for (i, p) in self.peers.iter().enumerate() {
            if self.peers[..i].contains(p) {
                return Err(LinkError::Config(format!("peer {p} listed twice")));
            }
            if *p == self.bind && self.bind.port() != 0 {
                return Err(LinkError::Config(format!("peer {p} is the bind address")));
            }
            if p.port() == 0 {
                return Err(LinkError::Config(format!("peer {p} has port 0")));
            }
        }
        self.impairment.validate()
    }
}

fn default_baud() -> u32 {
    57_600
}

/// Serial medium: a device path at a baud rate, 8N1, no flow control.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    /// Device path, e.g. `/dev/ttyUSB0` or a pseudo-terminal `/dev/pts/N`.
    pub path: String,
    /// Baud rate.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Largest frame in bytes including the `0x00`; longer chunks are dropped and counted.
    #[serde(default = "default_max_frame")]
    pub max_frame: usize,
    /// Channel impairment applied to frames this side sends.
    #[serde(default)]
    pub impairment: Impairment,
}

impl SerialConfig {
    /// Check the values.
    pub fn validate(&self) -> Result<(), LinkError> {
        if self.path.is_empty() {
            return Err(LinkError::Config("serial path is empty".into()));
        }
        if self.baud == 0 {
            return Err(LinkError::Config("baud must be > 0".into()));
        }
        check_max_frame(self.max_frame)?;
        self.impairment.validate()
    }
}

/// Channel impairment on the sending side; every effect is off by default. See
/// [`crate::impair`] for the exact model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Impairment {
    /// Probability in [0, 1] that a frame is lost.
    pub loss: f64,
    /// Probability in [0, 1] that a delivered copy has exactly one random bit flipped.
    pub corrupt: f64,
    /// Probability in [0, 1] that a frame is delivered twice.
    pub duplicate: f64,
    /// Fixed one-way delay, ms.
    pub delay_ms: f64,
    /// Extra delay uniform in [0, jitter_ms] per copy, ms (frames may overtake each other).
    pub jitter_ms: f64,
    /// Serialisation rate in bit/s (8 bits per byte); 0 = unlimited.
    pub rate_bps: f64,
    /// Seed of the impairment RNG (ChaCha8): the same seed gives the same decisions.
    pub seed: u64,
}

impl Default for Impairment {
    fn default() -> Self {
        Impairment {
            loss: 0.0,
            corrupt: 0.0,
            duplicate: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            rate_bps: 0.0,
            seed: 0,
        }
    }
}

impl Impairment {
    /// True when no effect is enabled (the link then skips the impairment path).
    pub fn is_none(&self) -> bool {
        self.loss == 0.0
            && self.corrupt == 0.0
            && self.duplicate == 0.0
            && self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.rate_bps == 0.0
    }

    /// True when copies can be delivered after the sender returns (delay or jitter).
    pub fn delays(&self) -> bool {
        self.delay_ms > 0.0 || self.jitter_ms > 0.0
    }

    /// Check the values.
    pub fn validate(&self) -> Result<(), LinkError> {
        let config = |e: borelink_config::Invalid| LinkError::Config(e.to_string());
        for (name, p) in [
            ("impairment.loss", self.loss),
            ("impairment.corrupt", self.corrupt),
            ("impairment.duplicate", self.duplicate),
        ] {
            check::probability(name, p).map_err(config)?;
        }
        for (name, v) in [
            ("impairment.delay_ms", self.delay_ms),
            ("impairment.jitter_ms", self.jitter_ms),
            ("impairment.rate_bps", self.rate_bps),
        ] {
            check::non_negative(name, v).map_err(config)?;
        }
        if self.delay_ms > crate::impair::MAX_DELAY_MS
            || self.jitter_ms > crate::impair::MAX_DELAY_MS
        {
            return Err(LinkError::Config("impairment delays above one hour".into()));
        }
        if self.rate_bps > 0.0 && self.rate_bps < crate::impair::MIN_RATE_BPS {
            return Err(LinkError::Config(format!(
                "impairment.rate_bps = {} is below {} bit/s",
                self.rate_bps,
                crate::impair::MIN_RATE_BPS
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Daemon {
        link: LinkConfig,
    }

    #[test]
    fn udp_and_serial_tables() {
        let d: Daemon = toml::from_str(
            r#"
            [link]
            kind = "udp"
            bind = "127.0.0.1:7801"
            peers = ["127.0.0.1:7800", "127.0.0.1:7802"]
            [link.impairment]
            loss = 0.1
            rate_bps = 57600
            "#,
        )
        .unwrap();
        d.link.validate().unwrap();
        let LinkConfig::Udp(u) = &d.link else {
            panic!()
        };
        assert_eq!(u.peers.len(), 2);
        assert_eq!(u.max_frame, DEFAULT_MAX_FRAME);
        assert_eq!(d.link.impairment().loss, 0.1);
        assert_eq!(d.link.impairment().delay_ms, 0.0);

        let d: Daemon =
            toml::from_str("[link]\nkind = \"serial\"\npath = \"/dev/ttyUSB0\"\n").unwrap();
        let LinkConfig::Serial(s) = &d.link else {
            panic!()
        };
        assert_eq!(s.baud, 57_600);
        assert!(d.link.impairment().is_none());
    }

    #[test]
    fn bad_addresses_and_keys_rejected() {
        for bad in [
            "[link]\nkind = \"udp\"\nbind = \"127.0.0.1\"\n",
            "[link]\nkind = \"udp\"\nbind = \"localhost:7000\"\n",
            "[link]\nkind = \"udp\"\nbind = \"127.0.0.1:1\"\npeers = [\"1.2.3.4:99999\"]\n",
            "[link]\nkind = \"udp\"\nbind = \"127.0.0.1:1\"\nport = 3\n",
            "[link]\nkind = \"serial\"\npath = \"/dev/x\"\n[link.impairment]\nlos = 0.1\n",
            "[link]\nkind = \"radio\"\n",
        ] {
            assert!(toml::from_str::<Daemon>(bad).is_err(), "accepted {bad}");
        }
    }

    #[test]
    fn validation() {
        let a: SocketAddr = "127.0.0.1:7000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:7001".parse().unwrap();
        UdpConfig::new(a, vec![b]).validate().unwrap();
        assert!(UdpConfig::new(a, vec![b, b]).validate().is_err());
        assert!(UdpConfig::new(a, vec![a]).validate().is_err());
        let mut c = UdpConfig::new(a, vec![b]);
        c.impairment.loss = 1.5;
        assert!(c.validate().is_err());
        c.impairment.loss = 0.5;
        c.impairment.jitter_ms = f64::NAN;
        assert!(c.validate().is_err());
        c.impairment.jitter_ms = 0.0;
        c.max_frame = 1;
        assert!(c.validate().is_err());
    }
}
