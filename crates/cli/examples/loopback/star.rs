//! A star of real daemons on loopback for the calibration benches: one `borelink gateway`
//! (HTTP API, SQLite store, signing key) and `borelink node` daemons with one simulated raw
//! sensor each, every node a direct peer of the gateway (radio range: the gateway only).
//! Renders their configs from ports bound free now, and starts them under [`Children`].
//! Keys are the example pair in `config/examples/keys` (the nodes accept the gateway's
//! pushes).

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::Command;

use super::{Children, FAST_BPS};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

/// The planned star: addresses of the gateway and of each node.
#[derive(Clone, Debug)]
pub struct Star {
    pub gateway_udp: SocketAddr,
    pub gateway_http: SocketAddr,
    /// (id, UDP bind, control socket) per node, ids from 1.
    pub nodes: Vec<(u16, SocketAddr, SocketAddr)>,
    /// Every node's simulated sensor rate, Hz.
    pub rate_hz: u32,
}

impl Star {
    /// `n` nodes at `rate_hz`; every port bound at once (so distinct), then released.
    pub fn new(n: usize, rate_hz: u32) -> std::io::Result<Star> {
        let udp: Vec<UdpSocket> = (0..=n)
            .map(|_| UdpSocket::bind("127.0.0.1:0"))
            .collect::<Result<_, _>>()?;
        let tcp: Vec<std::net::TcpListener> = (0..=n)
            .map(|_| std::net::TcpListener::bind("127.0.0.1:0"))
            .collect::<Result<_, _>>()?;
        let u: Vec<SocketAddr> = udp
            .iter()
            .map(|s| s.local_addr())
            .collect::<Result<_, _>>()?;
        let t: Vec<SocketAddr> = tcp
            .iter()
            .map(|s| s.local_addr())
            .collect::<Result<_, _>>()?;
        let nodes = (1..=n)
            .map(|i| (u16::try_from(i).unwrap_or(u16::MAX), u[i], t[i]))
            .collect();
        Ok(Star {
            gateway_udp: u[0],
            gateway_http: t[0],
            nodes,
            rate_hz,
        })
    }

    /// `gateway.toml`: every node a peer, room for them all as neighbours, the example
    /// signing key, 1 s beacons and e2e acks, the nodes' rate expected.
    pub fn gateway_toml(&self, dir: &Path) -> String {
        let peers: Vec<String> = self.nodes.iter().map(|n| format!("\"{}\"", n.1)).collect();
        let cap = (2 * self.nodes.len()).max(32);
        format!(
            "db = \"{db}\"\nsigning_key = \"{key}\"\nhttp_bind = \"{http}\"\n\n\
             [link]\nkind = \"udp\"\nbind = \"{udp}\"\npeers = [{peers}]\n\n\
             [protocol]\nlink_bit_rate_bps = {bps}\nbeacon_interval_s = 1\ne2e_ack_interval_s = 1\n\
             push_retry_interval_s = 2\npush_deadline_s = 60\nneighbor_capacity = {cap}\n\
             route_capacity = {route}\n\n[expect]\nsample_rate_hz = {rate}\n",
            db = dir.join("gateway.db").display(),
            key = repo("config/examples/keys/gateway.key").display(),
            http = self.gateway_http,
            udp = self.gateway_udp,
            peers = peers.join(", "),
            bps = FAST_BPS,
            route = cap.max(256),
            rate = self.rate_hz,
        )
    }

    /// `node-<id>.toml`: the gateway its only peer, one simulated raw sensor (default error
    /// model, constant temperature) at the star's rate, the demo's protocol timers.
    pub fn node_toml(&self, id: u16, bind: SocketAddr, control: SocketAddr, dir: &Path) -> String {
        format!(
            "id = {id}\ndata_dir = \"{data}\"\ngateway_public_key = \"{key}\"\n\
             samples_per_frame = 10\nstatus_interval_s = 2\ncontrol = \"{control}\"\n\n\
             [link]\nkind = \"udp\"\nbind = \"{bind}\"\npeers = [\"{gw}\"]\n\n\
             [protocol]\nlink_bit_rate_bps = {bps}\nbeacon_interval_s = 1\nparent_timeout_s = 4\n\
             e2e_resend_timeout_s = 3\n\n\
             [[sensor]]\nkind = \"simulated\"\nsend = \"raw\"\nrate_hz = {rate}\nseed = {id}\n\
             temperature = {{ kind = \"constant\", celsius = 35.0 }}\n",
            data = dir.join(format!("node-{id}")).display(),
            key = repo("config/examples/keys/gateway.pub").display(),
            gw = self.gateway_udp,
            bps = FAST_BPS,
            rate = self.rate_hz,
        )
    }

    /// Writes every config into `kids.dir` and starts the gateway, then the nodes. Returns
    /// the gateway's pid and the nodes' pids.
    pub fn start(&self, kids: &mut Children, bin: &Path) -> std::io::Result<(u32, Vec<u32>)> {
        let dir = kids.dir.clone();
        let gw_cfg = dir.join("gateway.toml");
        std::fs::write(&gw_cfg, self.gateway_toml(&dir))?;
        let mut cmd = Command::new(bin);
        cmd.arg("gateway").arg("--config").arg(&gw_cfg);
        cmd.env("RUST_LOG", "warn");
        let gw = kids.spawn("gateway", cmd)?;
        let mut pids = Vec::new();
        for &(id, bind, control) in &self.nodes {
            let name = format!("node-{id}");
            let cfg = dir.join(format!("{name}.toml"));
            std::fs::write(&cfg, self.node_toml(id, bind, control, &dir))?;
            let mut cmd = Command::new(bin);
            cmd.arg("node").arg("--config").arg(&cfg);
            cmd.env("RUST_LOG", "warn");
            pids.push(kids.spawn(&name, cmd)?);
        }
        Ok((gw, pids))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn star_configs_parse_and_validate() {
        let star = Star::new(40, 100).unwrap();
        let dir = Path::new("/tmp/calibration-load-test");
        let gw = borelink_gateway::config::GatewayFileConfig::parse(
            &star.gateway_toml(dir),
            Path::new("gateway.toml"),
        )
        .unwrap();
        match &gw.link {
            borelink_link::LinkConfig::Udp(u) => assert_eq!(u.peers.len(), 40),
            other => panic!("not udp: {other:?}"),
        }
        let (id, bind, control) = star.nodes[39];
        assert_eq!(id, 40);
        let cfg =
            borelink_node::NodeConfig::parse(&star.node_toml(id, bind, control, dir)).unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.control, Some(control));
        assert_eq!(cfg.sensors.len(), 1);
    }
}
