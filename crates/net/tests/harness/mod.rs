//! A tiny deterministic test world for the protocol machines: a virtual clock, a broadcast
//! medium given by an adjacency set (per-hop serialisation at the bit rate, fixed
//! propagation delay, deterministic per-reception loss), one transmitter per machine, and
//! simple owners (sample sources, a parameter store that applies everything).
//! Only for this crate's integration tests; the real simulator lives in `borelink-sim`.
#![allow(dead_code)]

use borelink_net::{
    CommandId, Duration, Gateway, GatewayConfig, GatewayEvent, Instant, Node, NodeConfig,
    NodeEvent, PushId,
};
use borelink_proto::{
    CommandAck, CommandBody, CommandOutcome, NodeCommand, NodeId, ParamAck, ParamBody,
    ParamOutcome, ParamSet, QuantSample, SampleBatch, SampleKind, Samples, Signature,
    SignedCommand, Triad, GATEWAY_ID,
};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, BinaryHeap};

/// A frame in the air: arrival time, tie-break, receiver, bytes.
type InAir = Reverse<(Instant, u64, NodeId, Vec<u8>)>;

pub const PROPAGATION: Duration = Duration::from_micros(50);

/// Deterministic xorshift PRNG.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A sample source on a node: `batch` samples every `period`.
#[derive(Clone, Debug)]
pub struct Source {
    pub period: Duration,
    pub batch: usize,
    pub next_at: Instant,
    pub next_seq: u32,
    pub stop_at: Instant,
}

pub struct NodeSlot {
    pub node: Option<Node>,
    pub epoch: u32,
    pub config: NodeConfig,
    pub source: Option<Source>,
    pub busy_until: Instant,
    pub events: Vec<NodeEvent>,
    pub applied: Vec<ParamSet>,
    /// Commands handed to this node's owner (acknowledged as applied).
    pub commands: Vec<SignedCommand>,
}

pub struct World {
    pub now: Instant,
    pub bps: u32,
    pub loss: f64,
    pub rng: Rng,
    pub gateway: Gateway,
    pub gw_busy_until: Instant,
    pub gw_events: Vec<GatewayEvent>,
    /// Virtual time each gateway event was emitted (parallel to `gw_events`).
    pub gw_event_times: Vec<Instant>,
    /// When each batch was submitted at its origin: (origin, epoch, first_seq).
    pub submitted: BTreeMap<(NodeId, u32, u32), Instant>,
    /// Record submission times (for latency figures).
    pub track_latency: bool,
    pub nodes: BTreeMap<NodeId, NodeSlot>,
    pub adjacency: BTreeSet<(NodeId, NodeId)>,
    air: BinaryHeap<InAir>,
    air_seq: u64,
    /// Bytes put on the medium per sender.
    pub bytes_sent: BTreeMap<NodeId, u64>,
    /// `[auth]` on: the master key the gateway holds (nodes get their derived keys).
    pub auth: Option<borelink_auth::MasterKey>,
    /// Every transmission `(sender, bytes)`, when `record` is set (replay tests).
    pub recorded: Vec<(NodeId, Vec<u8>)>,
    pub record: bool,
}

impl World {
    pub fn new(bps: u32, loss: f64, seed: u64) -> Self {
        let config = GatewayConfig {
            link_bit_rate_bps: bps,
            ..GatewayConfig::default()
        };
        World {
            now: Instant::ZERO,
            bps,
            loss,
            rng: Rng::new(seed),
            gateway: Gateway::new(config, Instant::ZERO),
            gw_busy_until: Instant::ZERO,
            gw_events: Vec::new(),
            gw_event_times: Vec::new(),
            submitted: BTreeMap::new(),
            track_latency: false,
            nodes: BTreeMap::new(),
            adjacency: BTreeSet::new(),
            air: BinaryHeap::new(),
            air_seq: 0,
            bytes_sent: BTreeMap::new(),
            auth: None,
            recorded: Vec::new(),
            record: false,
        }
    }

    /// The same world with frame authentication on: the gateway holds `master`, every node
    /// added later its derived keys (call before adding nodes).
    #[allow(dead_code)]
    pub fn with_auth(mut self, master: borelink_auth::MasterKey) -> Self {
        let config = GatewayConfig {
            auth: Some(borelink_net::GatewayAuth {
                master: master.clone(),
                also_accept: None,
            }),
            ..self.gateway.config().clone()
        };
        self.gateway = Gateway::new(config, self.now);
        self.auth = Some(master);
        self
    }

    pub fn node_config(&self, id: NodeId) -> NodeConfig {
        NodeConfig {
            link_bit_rate_bps: self.bps,
            // The test sources send constant samples, which code to a few bytes whatever
            // their number: unbounded merging would make byte-fair queues look unfair in
            // samples. Real sensors' noise keeps bytes and samples proportional.
            max_batch_samples: 64,
            auth: self.auth.as_ref().map(|m| borelink_net::NodeAuth {
                keys: m.node_keys(id),
                also_accept: None,
            }),
            ..NodeConfig::new(id)
        }
    }

    pub fn add_node(&mut self, config: NodeConfig) {
        let id = config.id;
        let node = Node::new(config.clone(), 1, self.now);
        self.nodes.insert(
            id,
            NodeSlot {
                node: Some(node),
                epoch: 1,
                config,
                source: None,
                busy_until: self.now,
                events: Vec::new(),
                applied: Vec::new(),
                commands: Vec::new(),
            },
        );
    }

    pub fn link(&mut self, a: NodeId, b: NodeId) {
        self.adjacency.insert((a.min(b), a.max(b)));
    }

    pub fn unlink(&mut self, a: NodeId, b: NodeId) {
        self.adjacency.remove(&(a.min(b), a.max(b)));
    }

    /// A string: gateway, then `order[0]` nearest the surface, ...; every pair within
    /// `range` positions is linked (previous links are replaced).
    pub fn string_topology(&mut self, order: &[NodeId], range: usize) {
        self.adjacency.clear();
        let mut all = vec![GATEWAY_ID];
        all.extend_from_slice(order);
        for i in 0..all.len() {
            for j in i + 1..all.len().min(i + range + 1) {
                self.link(all[i], all[j]);
            }
        }
    }

    /// A chain of `n` nodes `1..=n` with a radio range of `range` spacings.
    pub fn chain(bps: u32, loss: f64, seed: u64, n: u16, range: usize) -> Self {
        let mut w = World::new(bps, loss, seed);
        for id in 1..=n {
            let c = w.node_config(id);
            w.add_node(c);
        }
        let order: Vec<NodeId> = (1..=n).collect();
        w.string_topology(&order, range);
        w
    }

    /// Rebuild node `id` with a modified configuration (before traffic starts).
    pub fn reconfigure(&mut self, id: NodeId, f: impl FnOnce(&mut NodeConfig)) {
        let now = self.now;
        let slot = self.nodes.get_mut(&id).expect("node exists");
        f(&mut slot.config);
        slot.node = Some(Node::new(slot.config.clone(), slot.epoch, now));
    }

    pub fn node(&self, id: NodeId) -> &Node {
        self.nodes[&id].node.as_ref().expect("node is up")
    }

    pub fn set_source(&mut self, id: NodeId, period: Duration, batch: usize, until: Duration) {
        let now = self.now;
        let slot = self.nodes.get_mut(&id).expect("node exists");
        let next_seq = slot.source.as_ref().map_or(0, |s| s.next_seq);
        slot.source = Some(Source {
            period,
            batch,
            next_at: now,
            next_seq,
            stop_at: now + until,
        });
    }

    /// The node's machine disappears (crash); its queues and ring are lost.
    pub fn crash(&mut self, id: NodeId) {
        if let Some(slot) = self.nodes.get_mut(&id) {
            slot.node = None;
        }
    }

    /// Restart a crashed node with a new boot epoch; its source starts a new stream at 0.
    pub fn restart(&mut self, id: NodeId) {
        let now = self.now;
        if let Some(slot) = self.nodes.get_mut(&id) {
            slot.epoch += 1;
            slot.node = Some(Node::new(slot.config.clone(), slot.epoch, now));
            slot.busy_until = now;
            if let Some(s) = slot.source.as_mut() {
                s.next_seq = 0;
                s.next_at = now;
            }
        }
    }

    pub fn push(&mut self, target: NodeId, version: u64) -> PushId {
        let set = param_set(target, version);
        let id = self.gateway.push_params(self.now, set);
        self.drain_events();
        id
    }

    /// Start delivering a `SetOutput` command with `seq` to `target` (unsigned: the harness
    /// owner applies everything; the rules are `borelink-params`').
    pub fn command(&mut self, target: NodeId, seq: u64) -> CommandId {
        let cmd = SignedCommand {
            body: CommandBody {
                target,
                seq,
                command: NodeCommand::SetOutput {
                    sensor: 0,
                    kind: SampleKind::Corrected,
                },
                key_id: [0; 8],
            },
            signature: Signature([seq as u8; 32], [0; 32]),
        };
        let id = self.gateway.send_command(self.now, cmd);
        self.drain_events();
        id
    }

    fn drain_events(&mut self) {
        while let Some(ev) = self.gateway.poll_event() {
            self.gw_events.push(ev);
            self.gw_event_times.push(self.now);
        }
        let now = self.now;
        for slot in self.nodes.values_mut() {
            let Some(node) = slot.node.as_mut() else {
                continue;
            };
            while let Some(ev) = node.poll_event() {
                if let NodeEvent::ParamsReceived(set) = &ev {
                    slot.applied.push(set.clone());
                    node.param_result(
                        now,
                        ParamAck {
                            node: set.body.target,
                            sensor: set.body.sensor,
                            triad: set.body.triad,
                            version: set.body.version,
                            digest: borelink_params::digest(&set.body),
                            outcome: ParamOutcome::Applied,
                        },
                    );
                }
                if let NodeEvent::CommandReceived(cmd) = &ev {
                    slot.commands.push(cmd.clone());
                    node.command_result(
                        now,
                        CommandAck {
                            node: cmd.body.target,
                            seq: cmd.body.seq,
                            outcome: CommandOutcome::Applied,
                        },
                    );
                }
                slot.events.push(ev);
            }
        }
    }

    fn neighbours(&self, id: NodeId) -> Vec<NodeId> {
        self.adjacency
            .iter()
            .filter_map(|&(a, b)| {
                if a == id {
                    Some(b)
                } else if b == id {
                    Some(a)
                } else {
                    None
                }
            })
            .collect()
    }

    fn transmit(&mut self, from: NodeId, bytes: Vec<u8>) -> Instant {
        let bits = bytes.len() as u64 * 8;
        let dur = Duration::from_micros((bits * 1_000_000).div_ceil(u64::from(self.bps)));
        let end = self.now + dur;
        *self.bytes_sent.entry(from).or_default() += bytes.len() as u64;
        if self.record {
            self.recorded.push((from, bytes.clone()));
        }
        for to in self.neighbours(from) {
            if self.loss > 0.0 && self.rng.next_f64() < self.loss {
                continue;
            }
            self.air_seq += 1;
            self.air.push(Reverse((
                end + PROPAGATION,
                self.air_seq,
                to,
                bytes.clone(),
            )));
        }
        end
    }

    fn poll_transmitters(&mut self) {
        let now = self.now;
        if self.gw_busy_until <= now {
            if let Some(t) = self.gateway.poll_transmit(now) {
                self.gw_busy_until = self.transmit(GATEWAY_ID, t.bytes);
            }
        }
        let ids: Vec<NodeId> = self.nodes.keys().copied().collect();
        for id in ids {
            let slot = self.nodes.get_mut(&id).expect("listed");
            if slot.busy_until > now {
                continue;
            }
            let Some(node) = slot.node.as_mut() else {
                continue;
            };
            if let Some(t) = node.poll_transmit(now) {
                let end = self.transmit(id, t.bytes);
                self.nodes.get_mut(&id).expect("listed").busy_until = end;
            }
        }
        self.drain_events();
    }

    fn run_sources(&mut self) {
        let now = self.now;
        let track = self.track_latency;
        let submitted = &mut self.submitted;
        for (id, slot) in self.nodes.iter_mut() {
            let Some(node) = slot.node.as_mut() else {
                continue;
            };
            let Some(src) = slot.source.as_mut() else {
                continue;
            };
            while src.next_at <= now && src.next_at < src.stop_at {
                let batch = SampleBatch {
                    origin: *id,
                    sensor: 0,
                    boot_epoch: slot.epoch,
                    first_seq: src.next_seq,
                    timestamp_ms: src.next_at.as_micros() / 1000,
                    rate_hz: 100,
                    kind: SampleKind::Raw,
                    accel_params_version: 0,
                    gyro_params_version: 0,
                    retained_span: None,
                    samples: Samples(
                        (0..src.batch)
                            .map(|i| {
                                let k = src.next_seq as i32 + i as i32;
                                // Sensor-like noise: a few bits per channel.
                                let n = |m: i32| ((k.wrapping_mul(m) >> 3) & 0xFF) - 128;
                                QuantSample {
                                    accel: [n(7919), n(104_729), 16_384 + n(1_299_709)],
                                    gyro: [n(15_485_863), n(32_452_843), n(49_979_687)],
                                    temp: k,
                                }
                            })
                            .collect(),
                    ),
                };
                if track {
                    submitted.insert((*id, slot.epoch, src.next_seq), now);
                }
                src.next_seq += src.batch as u32;
                src.next_at = src.next_at + src.period;
                node.submit_samples(now, batch);
            }
        }
    }

    fn next_time(&self) -> Option<Instant> {
        let mut t: Vec<Instant> = Vec::new();
        if let Some(Reverse((at, ..))) = self.air.peek() {
            t.push(*at);
        }
        t.extend(self.gateway.poll_timeout());
        if self.gw_busy_until > self.now {
            t.push(self.gw_busy_until);
        }
        for slot in self.nodes.values() {
            let Some(node) = slot.node.as_ref() else {
                continue;
            };
            t.extend(node.poll_timeout());
            if slot.busy_until > self.now {
                t.push(slot.busy_until);
            }
            if let Some(s) = &slot.source {
                if s.next_at < s.stop_at {
                    t.push(s.next_at);
                }
            }
        }
        t.into_iter().min()
    }

    /// Advance one step; `false` if nothing is scheduled before `until`.
    pub fn step(&mut self, until: Instant) -> bool {
        let Some(next) = self.next_time() else {
            self.now = until;
            return false;
        };
        if next > until {
            self.now = until;
            return false;
        }
        self.now = self.now.max(next);
        let now = self.now;
        while let Some(Reverse((at, ..))) = self.air.peek() {
            if *at > now {
                break;
            }
            let Some(Reverse((_, _, to, bytes))) = self.air.pop() else {
                break;
            };
            if to == GATEWAY_ID {
                self.gateway.handle_frame(now, &bytes);
            } else if let Some(node) = self.nodes.get_mut(&to).and_then(|s| s.node.as_mut()) {
                node.handle_frame(now, &bytes);
            }
        }
        if self.gateway.poll_timeout().is_some_and(|t| t <= now) {
            self.gateway.handle_timeout(now);
        }
        for slot in self.nodes.values_mut() {
            if let Some(node) = slot.node.as_mut() {
                if node.poll_timeout().is_some_and(|t| t <= now) {
                    node.handle_timeout(now);
                }
            }
        }
        self.run_sources();
        self.drain_events();
        self.poll_transmitters();
        true
    }

    /// Run for `d` of virtual time (bounded number of steps).
    pub fn run_for(&mut self, d: Duration) {
        let until = self.now + d;
        let mut steps = 0u64;
        while self.step(until) {
            steps += 1;
            assert!(steps < 20_000_000, "runaway simulation");
        }
    }

    /// Run until `pred` holds or `d` passes; returns whether it held.
    pub fn run_until(&mut self, d: Duration, mut pred: impl FnMut(&World) -> bool) -> bool {
        let until = self.now + d;
        let mut steps = 0u64;
        loop {
            if pred(self) {
                return true;
            }
            if !self.step(until) {
                return pred(self);
            }
            steps += 1;
            assert!(steps < 20_000_000, "runaway simulation");
        }
    }

    /// Samples delivered per origin (sum over Delivered events) and lost per origin.
    pub fn delivered(&self, origin: NodeId) -> u64 {
        self.gw_events
            .iter()
            .map(|e| match e {
                GatewayEvent::Delivered(b) if b.origin == origin => b.samples.0.len() as u64,
                _ => 0,
            })
            .sum()
    }

    pub fn lost(&self, origin: NodeId) -> u64 {
        self.gw_events
            .iter()
            .map(|e| match e {
                GatewayEvent::SamplesLost(l) if l.origin == origin => u64::from(l.count),
                _ => 0,
            })
            .sum()
    }

    /// Check that the delivered samples of `origin` are in order without repeats per epoch.
    pub fn assert_in_order(&self, origin: NodeId) {
        let mut next: BTreeMap<u32, u32> = BTreeMap::new();
        for e in &self.gw_events {
            match e {
                GatewayEvent::Delivered(b) if b.origin == origin => {
                    let n = next.entry(b.boot_epoch).or_insert(0);
                    assert!(
                        b.first_seq >= *n,
                        "origin {origin}: repeat/out of order at {}",
                        b.first_seq
                    );
                    for (i, s) in b.samples.0.iter().enumerate() {
                        assert_eq!(s.temp as u32, b.first_seq + i as u32, "payload matches seq");
                    }
                    *n = b.first_seq + b.samples.0.len() as u32;
                }
                GatewayEvent::SamplesLost(l) if l.origin == origin => {
                    let n = next.entry(l.boot_epoch).or_insert(0);
                    *n = (*n).max(l.first_seq + l.count);
                }
                _ => {}
            }
        }
    }

    /// Latency of every delivered batch whose submission was tracked: (origin, latency).
    pub fn latencies(&self) -> Vec<(NodeId, Duration)> {
        self.gw_events
            .iter()
            .zip(&self.gw_event_times)
            .filter_map(|(e, t)| match e {
                GatewayEvent::Delivered(b) => self
                    .submitted
                    .get(&(b.origin, b.boot_epoch, b.first_seq))
                    .map(|s| (b.origin, t.saturating_duration_since(*s))),
                _ => None,
            })
            .collect()
    }

    pub fn generated(&self, id: NodeId) -> u32 {
        self.nodes[&id].source.as_ref().map_or(0, |s| s.next_seq)
    }
}

pub fn param_set(target: NodeId, version: u64) -> ParamSet {
    ParamSet {
        body: ParamBody {
            target,
            sensor: 0,
            triad: Triad::Accel,
            version,
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.01, -0.02, 0.03],
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 25.0,
            key_id: [7; 8],
        },
        signature: Signature([1; 32], [2; 32]),
    }
}

pub fn secs(s: u64) -> Duration {
    Duration::from_secs(s)
}

pub fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}
