//! The demo's generated world: free loopback ports, the chain topology with its radio range,
//! each node's seeded sensor truth (M, b, temperature terms, rig pose, temperature) and the
//! config files (`gateway.toml`, `node-<i>.toml`) written into the work directory.

use std::fmt::Write as _;
use std::net::{SocketAddr, TcpListener, UdpSocket};

use anyhow::{bail, Context};

/// Nodes within this many hops of each other along the string are in radio range.
pub const RADIO_RANGE: u16 = 2;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.80665;

/// Mild link impairment applied by every daemon to what it sends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impairment {
    pub loss: f64,
    pub delay_ms: f64,
    pub jitter_ms: f64,
}

/// The accelerometer truth of one simulated sensor (m/s² units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    pub m: [[f64; 3]; 3],
    pub b: [f64; 3],
    pub mt: [[f64; 3]; 3],
    pub bt: [f64; 3],
    pub t0_c: f64,
    pub temp_c: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

/// One node of the plan.
#[derive(Clone, Debug)]
pub struct NodePlan {
    pub id: u16,
    pub udp: SocketAddr,
    pub control: SocketAddr,
    /// Addresses in radio range (gateway included when in range).
    pub peers: Vec<SocketAddr>,
    pub seed: u64,
    pub truth: Truth,
}

/// The whole generated world.
#[derive(Clone, Debug)]
pub struct Plan {
    pub gateway_udp: SocketAddr,
    pub gateway_http: SocketAddr,
    pub gateway_peers: Vec<SocketAddr>,
    pub nodes: Vec<NodePlan>,
    pub impairment: Impairment,
    pub rate_hz: u32,
    pub seed: u64,
}

/// SplitMix64: a tiny, well-mixed seeded generator (enough for picking demo truths).
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    fn sym(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// A node's truth, drawn within a consumer-MEMS error budget: scale ±3 %, cross-axis ±2 %,
/// bias 20–80 mg per axis, 0.02 %/°C scale drift, ±0.9 mg/°C bias drift; the sensor sits at a
/// fixed tilt (up to ±30°) and temperature (20–60 °C).
pub fn truth_for(seed: u64, id: u16) -> Truth {
    let mut r = SplitMix(seed ^ (u64::from(id) << 32) ^ 0xB0E_11CC);
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i == j {
                1.0 + 0.03 * r.sym()
            } else {
                0.02 * r.sym()
            };
        }
    }
    let mg = GRAVITY / 1000.0;
    let mut b = [0.0; 3];
    for v in &mut b {
        let s = r.sym();
        *v = s.signum() * (20.0 + 60.0 * s.abs()) * mg;
    }
    let mut mt = [[0.0; 3]; 3];
    for (i, row) in mt.iter_mut().enumerate() {
        row[i] = 2e-4;
    }
    let mut bt = [0.0; 3];
    for v in &mut bt {
        *v = 0.9 * r.sym() * mg;
    }
    Truth {
        m,
        b,
        mt,
        bt,
        t0_c: 25.0,
        temp_c: 40.0 + 20.0 * r.sym(),
        pitch_deg: 30.0 * r.sym(),
        roll_deg: 30.0 * r.sym(),
    }
}

/// Free loopback ports: bind everything at once (so they are distinct), then release.
fn free_ports(udp: usize, tcp: usize) -> anyhow::Result<(Vec<SocketAddr>, Vec<SocketAddr>)> {
    let u: Vec<UdpSocket> = (0..udp)
        .map(|_| UdpSocket::bind("127.0.0.1:0"))
        .collect::<Result<_, _>>()
        .context("finding free UDP ports")?;
    let t: Vec<TcpListener> = (0..tcp)
        .map(|_| TcpListener::bind("127.0.0.1:0"))
        .collect::<Result<_, _>>()
        .context("finding free TCP ports")?;
    Ok((
        u.iter().map(|s| s.local_addr()).collect::<Result<_, _>>()?,
        t.iter().map(|s| s.local_addr()).collect::<Result<_, _>>()?,
    ))
}

/// Ports from `base` up: UDP `base..=base+n` (gateway first), TCP `base+n+1` (HTTP) and
/// `base+n+2..` (node control). Each is checked free by binding it.
fn base_ports(base: u16, n: usize) -> anyhow::Result<(Vec<SocketAddr>, Vec<SocketAddr>)> {
    let port = |k: usize| -> anyhow::Result<u16> {
        u16::try_from(usize::from(base) + k)
            .ok()
            .filter(|p| *p != 0)
            .with_context(|| format!("--base-port {base} leaves no room for {n} nodes"))
    };
    let mut udp = Vec::new();
    let mut tcp = Vec::new();
    let mut hold_u = Vec::new();
    let mut hold_t = Vec::new();
    for k in 0..=n {
        let a = SocketAddr::from(([127, 0, 0, 1], port(k)?));
        hold_u.push(UdpSocket::bind(a).with_context(|| format!("UDP port {a} is not free"))?);
        udp.push(a);
    }
    for k in 0..=n {
        let a = SocketAddr::from(([127, 0, 0, 1], port(n + 1 + k)?));
        hold_t.push(TcpListener::bind(a).with_context(|| format!("TCP port {a} is not free"))?);
        tcp.push(a);
    }
    Ok((udp, tcp))
}

impl Plan {
    /// `n` nodes in a chain below the gateway, ports free now (or from `base_port`).
    pub fn new(
        n: usize,
        seed: u64,
        base_port: Option<u16>,
        impairment: Impairment,
        rate_hz: u32,
    ) -> anyhow::Result<Plan> {
        if n == 0 || n > 200 {
            bail!("--nodes must be in 1..=200, got {n}");
        }
        let (udp, tcp) = match base_port {
            Some(b) => base_ports(b, n)?,
            None => free_ports(n + 1, n + 1)?,
        };
        let range = usize::from(RADIO_RANGE);
        let in_range = |i: usize| -> Vec<SocketAddr> {
            (i.saturating_sub(range)..=(i + range).min(n))
                .filter(|&j| j != i)
                .map(|j| udp[j])
                .collect()
        };
        let nodes = (1..=n)
            .map(|i| {
                let id = u16::try_from(i).expect("n <= 200");
                NodePlan {
                    id,
                    udp: udp[i],
                    control: tcp[i],
                    peers: in_range(i),
                    seed: seed.wrapping_mul(1000).wrapping_add(i as u64),
                    truth: truth_for(seed, id),
                }
            })
            .collect();
        Ok(Plan {
            gateway_udp: udp[0],
            gateway_http: tcp[0],
            gateway_peers: in_range(0),
            nodes,
            impairment,
            rate_hz,
            seed,
        })
    }

    fn impairment_toml(&self, seed: u64) -> String {
        let i = self.impairment;
        if i.loss == 0.0 && i.delay_ms == 0.0 && i.jitter_ms == 0.0 {
            return String::new();
        }
        format!(
            "\n[link.impairment]\nloss = {:?}\ndelay_ms = {:?}\njitter_ms = {:?}\nseed = {seed}\n",
            i.loss, i.delay_ms, i.jitter_ms
        )
    }

    /// `node-<id>.toml` (paths relative to the work directory).
    pub fn node_toml(&self, node: &NodePlan) -> String {
        let t = &node.truth;
        let mut s = String::new();
        let _ = writeln!(s, "# Generated by `borelink demo` (seed {}).", self.seed);
        let _ = writeln!(s, "id = {}", node.id);
        let _ = writeln!(s, "data_dir = \"data/node-{}\"", node.id);
        s.push_str("gateway_public_key = \"keys/gateway.pub\"\n");
        s.push_str("samples_per_frame = 10\nstatus_interval_s = 2\n");
        let _ = writeln!(s, "control = \"{}\"", node.control);
        s.push_str("\n[link]\nkind = \"udp\"\n");
        let _ = writeln!(s, "bind = \"{}\"", node.udp);
        let _ = writeln!(s, "peers = {}", addr_list(&node.peers));
        s.push_str(&self.impairment_toml(node.seed));
        s.push_str(
            "\n[protocol]\nbeacon_interval_s = 1\nparent_timeout_s = 4\ne2e_resend_timeout_s = 3\n",
        );
        s.push_str("\n[[sensor]]\nkind = \"simulated\"\nsend = \"raw\"\n");
        let _ = writeln!(s, "rate_hz = {}", self.rate_hz);
        let _ = writeln!(s, "seed = {}", node.seed);
        let _ = writeln!(s, "t0_c = {:?}", t.t0_c);
        let _ = writeln!(
            s,
            "pose = {{ pitch_deg = {:?}, roll_deg = {:?} }}",
            t.pitch_deg, t.roll_deg
        );
        let _ = writeln!(
            s,
            "temperature = {{ kind = \"constant\", celsius = {:?} }}",
            t.temp_c
        );
        s.push_str("[sensor.accel]\n");
        let _ = writeln!(s, "m = {}", mat(&t.m));
        let _ = writeln!(s, "b = {}", vec3(&t.b));
        let _ = writeln!(s, "mt = {}", mat(&t.mt));
        let _ = writeln!(s, "bt = {}", vec3(&t.bt));
        // Frame authentication on: the node's keys, derived from the demo's master.
        let _ = writeln!(s, "\n[auth]\nkey = \"keys/node-{}.key\"", node.id);
        s
    }
}

fn addr_list(a: &[SocketAddr]) -> String {
    let items: Vec<String> = a.iter().map(|x| format!("\"{x}\"")).collect();
    format!("[{}]", items.join(", "))
}

fn vec3(v: &[f64; 3]) -> String {
    format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2])
}

fn mat(m: &[[f64; 3]; 3]) -> String {
    format!("[{}, {}, {}]", vec3(&m[0]), vec3(&m[1]), vec3(&m[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mild() -> Impairment {
        Impairment {
            loss: 0.02,
            delay_ms: 1.0,
            jitter_ms: 2.0,
        }
    }

    #[test]
    fn chain_topology_has_radio_range_two() {
        let p = Plan::new(5, 7, None, mild(), 10).unwrap();
        assert_eq!(p.gateway_peers, vec![p.nodes[0].udp, p.nodes[1].udp]);
        let n3 = &p.nodes[2];
        assert_eq!(
            n3.peers,
            vec![
                p.nodes[0].udp,
                p.nodes[1].udp,
                p.nodes[3].udp,
                p.nodes[4].udp
            ]
        );
        let n1 = &p.nodes[0];
        assert_eq!(
            n1.peers,
            vec![p.gateway_udp, p.nodes[1].udp, p.nodes[2].udp]
        );
        let mut all: Vec<SocketAddr> = p.nodes.iter().map(|n| n.udp).collect();
        all.push(p.gateway_udp);
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 6, "distinct ports");
    }

    #[test]
    fn truths_differ_per_node_and_are_seeded() {
        let a = truth_for(1, 1);
        assert_eq!(a, truth_for(1, 1));
        assert_ne!(a, truth_for(1, 2));
        assert_ne!(a, truth_for(2, 1));
        for id in 1..50 {
            let t = truth_for(3, id);
            for i in 0..3 {
                assert!((t.m[i][i] - 1.0).abs() <= 0.03);
                let mg = t.b[i].abs() / (GRAVITY / 1000.0);
                assert!((20.0..=80.0).contains(&mg), "{mg}");
            }
            assert!((20.0..=60.0).contains(&t.temp_c));
        }
    }

    #[test]
    fn node_configs_parse_and_validate() {
        let p = Plan::new(3, 1, None, mild(), 10).unwrap();
        for n in &p.nodes {
            let text = p.node_toml(n);
            let cfg =
                borelink_node::NodeConfig::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
            assert_eq!(cfg.id, n.id);
            assert_eq!(cfg.control, Some(n.control));
        }
        let none = Impairment {
            loss: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
        };
        let p = Plan::new(1, 1, None, none, 5).unwrap();
        let text = p.node_toml(&p.nodes[0]);
        assert!(!text.contains("impairment"));
        borelink_node::NodeConfig::parse(&text).unwrap();
    }

    #[test]
    fn base_port_is_checked() {
        let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
        let base = taken.local_addr().unwrap().port();
        let err = Plan::new(2, 1, Some(base), mild(), 10).unwrap_err();
        assert!(format!("{err:#}").contains("not free"), "{err:#}");
        assert!(Plan::new(2, 1, Some(65534), mild(), 10).is_err());
    }
}
