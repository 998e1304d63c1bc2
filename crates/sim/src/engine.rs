//! The event loop: owns the stations (the gateway and every node, each wrapping the real
//! `borelink_net` machine), the virtual clock, the event queue and the broadcast medium's
//! fan-out. Every station's machine is driven the same way, through
//! `borelink_net::Machine` and `borelink_net::pump`: after every input the machine's events
//! are drained (handed to the gateway's or the node's event handling in `owner`), its
//! transmitter is refilled when free, and its timer re-armed.

use crate::channel::{flip_bits, Medium};
use crate::checker::Checker;
use crate::histogram::Histogram;
use crate::overheard::IntactHeader;
use crate::queue::EventQueue;
use crate::scenario::{us, FaultSpec, Scenario};
use crate::SimError;
use borelink_net::{
    pump, Gateway, GatewayConfig, GatewayEvent, Host, Instant, Machine, Node, NodeConfig,
    NodeEvent, Transmit,
};
use borelink_proto::{NodeId, ParamSet, Triad};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::time::Duration as StdDuration;

/// Seconds-long accounting windows (saturation, goodput, peak utilisation).
pub(crate) const WINDOW_US: u64 = 1_000_000;

/// An event of a station's machine (the gateway's or a node's).
pub(crate) enum StationEvent {
    Gateway(GatewayEvent),
    Node(NodeEvent),
}

impl From<GatewayEvent> for StationEvent {
    fn from(e: GatewayEvent) -> Self {
        StationEvent::Gateway(e)
    }
}

impl From<NodeEvent> for StationEvent {
    fn from(e: NodeEvent) -> Self {
        StationEvent::Node(e)
    }
}

/// A station's protocol machine: driven through [`Machine`] alone; the typed view is only
/// for what the owner model does with a node or the gateway (submit samples, push sets).
pub(crate) trait StationMachine: Machine<Event = StationEvent> {
    fn node(&self) -> Option<&Node> {
        None
    }
    fn node_mut(&mut self) -> Option<&mut Node> {
        None
    }
    fn gateway(&self) -> Option<&Gateway> {
        None
    }
    fn gateway_mut(&mut self) -> Option<&mut Gateway> {
        None
    }
}

/// A machine whose events are wrapped as [`StationEvent`]s.
pub(crate) struct Driven<M>(pub M);

impl<M: Machine> Machine for Driven<M>
where
    M::Event: Into<StationEvent>,
{
    type Event = StationEvent;
    fn handle_frame(&mut self, now: Instant, bytes: &[u8]) {
        self.0.handle_frame(now, bytes)
    }
    fn handle_timeout(&mut self, now: Instant) {
        self.0.handle_timeout(now)
    }
    fn poll_transmit(&mut self, now: Instant) -> Option<Transmit> {
        self.0.poll_transmit(now)
    }
    fn poll_timeout(&self) -> Option<Instant> {
        self.0.poll_timeout()
    }
    fn poll_event(&mut self) -> Option<StationEvent> {
        self.0.poll_event().map(Into::into)
    }
    fn hops_to_gateway(&self) -> Option<u8> {
        self.0.hops_to_gateway()
    }
}

impl StationMachine for Driven<Node> {
    fn node(&self) -> Option<&Node> {
        Some(&self.0)
    }
    fn node_mut(&mut self) -> Option<&mut Node> {
        Some(&mut self.0)
    }
}

impl StationMachine for Driven<Gateway> {
    fn gateway(&self) -> Option<&Gateway> {
        Some(&self.0)
    }
    fn gateway_mut(&mut self) -> Option<&mut Gateway> {
        Some(&mut self.0)
    }
}

/// A station's machine (`None` while it is crashed).
pub(crate) type Slot = Option<Box<dyn StationMachine>>;

/// One radio on the string: the gateway (station 0) or a node.
pub(crate) struct Station {
    pub id: NodeId,
    /// Depth index: the gateway is 0, the shallowest node 1.
    pub slot: usize,
    pub machine: Slot,
    /// Incremented on every crash: events of an earlier incarnation are stale.
    pub inc: u32,
    pub crashed_at: u64,
    pub tx_busy: bool,
    /// The time of the armed timer event, if any.
    pub timer_at: Option<u64>,
    /// Active outages on this node's links.
    pub outages: u32,
    // Persisted state (survives crashes): boot epoch counter and applied parameter sets.
    pub boot_epoch: u32,
    pub params: BTreeMap<(u8, Triad), ParamSet>,
    /// Seq of the last command accepted (`None`: never one): a replay is refused.
    pub command_seq: Option<u64>,
    /// When the node first booted (`None` before it is on the string): its presence, for
    /// the per-node-hour figures.
    pub first_boot_at: Option<u64>,
    /// Whether this boot has joined (had its first parent): that first `ParentChanged`
    /// is the boot's join, not a route change.
    pub joined: bool,
    // Sensor state (RAM).
    pub boot_at: u64,
    pub phase_us: u64,
    pub next_seq: u32,
    // Statistics.
    pub busy_us: u64,
    pub frames_tx: u64,
    pub bytes_tx: u64,
    pub frames_rx: u64,
    pub crashes: u32,
    pub win: u64,
    pub win_busy: u64,
    pub peak_busy: u64,
    /// The MAC on a shared channel (`[net] mac`), rebuilt at every boot.
    pub mac: Option<borelink_net::Mac>,
}

impl Station {
    pub(crate) fn new(id: NodeId, slot: usize, machine: Slot) -> Self {
        Station {
            id,
            slot,
            machine,
            inc: 0,
            crashed_at: 0,
            tx_busy: false,
            timer_at: None,
            outages: 0,
            boot_epoch: 1,
            params: BTreeMap::new(),
            command_seq: None,
            first_boot_at: None,
            joined: false,
            boot_at: 0,
            phase_us: 0,
            next_seq: 0,
            busy_us: 0,
            frames_tx: 0,
            bytes_tx: 0,
            frames_rx: 0,
            crashes: 0,
            win: 0,
            win_busy: 0,
            peak_busy: 0,
            mac: None,
        }
    }

    /// The node machine, if this station is a node and up.
    pub(crate) fn node(&self) -> Option<&Node> {
        self.machine.as_deref().and_then(StationMachine::node)
    }

    /// The node machine, if this station is a node and up.
    pub(crate) fn node_mut(&mut self) -> Option<&mut Node> {
        self.machine
            .as_deref_mut()
            .and_then(StationMachine::node_mut)
    }

    pub(crate) fn is_up(&self) -> bool {
        self.machine.is_some()
    }
}

/// Everything that can happen.
pub(crate) enum Ev {
    Timer {
        st: u32,
        inc: u32,
    },
    TxDone {
        st: u32,
        inc: u32,
    },
    Arrive {
        st: u32,
        inc: u32,
        tx_end: u64,
        frame: Rc<[u8]>,
    },
    Batch {
        st: u32,
        inc: u32,
    },
    Status {
        st: u32,
        inc: u32,
    },
    ParamApply {
        st: u32,
        inc: u32,
        set: Box<ParamSet>,
    },
    Restart {
        st: u32,
    },
    FaultStart(u32),
    FaultEnd(u32),
    Push(u32),
}

/// Counters of the medium and the machines.
#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub frames_sent: u64,
    pub bytes_sent: u64,
    pub receptions: u64,
    pub lost_channel: u64,
    pub blocked_outage: u64,
    pub blocked_partition: u64,
    pub aborted_by_crash: u64,
    pub receiver_down: u64,
    pub corrupted: u64,
    pub corrupted_detected: u64,
    pub corrupted_undetected: u64,
    pub node_drops: BTreeMap<String, u64>,
    pub gateway_drops: BTreeMap<String, u64>,
    pub parent_changes: u64,
    /// Of `parent_changes`: each boot's first parent (its join).
    pub joins: u64,
    pub statuses_received: u64,
    pub node_seen: u64,
    pub crashes: u64,
    pub inserts: u64,
    pub outages: u64,
    pub partitions: u64,
    pub loss_changes: u64,
    pub last_delivery_us: u64,
    pub samples_delivered_payload_bits: u64,
    pub offered_payload_bits: u64,
}

/// One parameter push and its fate.
#[derive(Clone, Debug)]
pub(crate) struct PushRec {
    pub target: NodeId,
    pub sent_at: u64,
    /// Some((time, applied?)) once acknowledged; failed pushes have `failed`.
    pub acked: Option<(u64, bool)>,
    pub failed: bool,
}

/// The simulator.
pub struct Sim {
    pub(crate) sc: Scenario,
    pub(crate) seed: u64,
    pub(crate) medium: Medium,
    pub(crate) q: EventQueue<Ev>,
    pub(crate) now: u64,
    pub(crate) end: u64,
    pub(crate) st: Vec<Station>,
    pub(crate) by_slot: Vec<usize>,
    pub(crate) faults: Vec<FaultSpec>,
    /// Active partitions: (fault index, cut depth in metres).
    pub(crate) partitions: Vec<(u32, f64)>,
    /// Loss rate saved by a loss fault with a duration, restored at its end.
    pub(crate) saved_loss: BTreeMap<u32, f64>,
    pub(crate) rng_chan: ChaCha8Rng,
    pub(crate) rng_misc: ChaCha8Rng,
    pub(crate) checker: Checker,
    /// (origin, epoch) → (boot time, sensor phase): when each batch completed.
    pub(crate) boots: BTreeMap<(NodeId, u32), (u64, u64)>,
    pub(crate) latency: Histogram,
    pub(crate) latency_by_origin: BTreeMap<NodeId, Histogram>,
    pub(crate) pushes: BTreeMap<u64, PushRec>,
    pub(crate) push_versions: BTreeMap<(NodeId, Triad), u64>,
    pub(crate) signing_key: borelink_keys::SigningKey,
    pub(crate) c: Counters,
    pub(crate) top_busy: Vec<u32>,
    pub(crate) payload_bits: Vec<u64>,
    pub(crate) samples_per_window: Vec<u64>,
    pub(crate) generated_per_origin: BTreeMap<NodeId, u64>,
    pub(crate) delivered_per_origin: BTreeMap<NodeId, u64>,
    pub(crate) events: u64,
    pub(crate) ids: BTreeMap<NodeId, usize>,
    /// Reused event buffer of `pump`.
    pub(crate) ev: Vec<StationEvent>,
    /// Set while handling a timer: a machine whose timeout did not advance is re-armed
    /// 1 µs later rather than at the same instant (the loop always makes progress).
    pub(crate) in_timer: bool,
    /// The overheard shortcut (`overheard`): on unless a test compares against the full path.
    pub(crate) shortcut: bool,
    /// The shared medium's receptions (`None`: collision-free).
    pub(crate) air: Option<crate::air::Air>,
    pub(crate) mac_kind: borelink_net::MacKind,
    /// Counters of MACs replaced at reboots.
    pub(crate) mac_deferrals: u64,
    pub(crate) mac_forced: u64,
}

impl Sim {
    /// Build the initial world of a validated scenario.
    pub fn new(sc: &Scenario, seed: u64) -> Result<Sim, SimError> {
        sc.validate()?;
        let l = &sc.link;
        let medium = Medium::new(
            l.bit_rate_bps,
            us(l.latency_ms / 1000.0),
            l.loss,
            l.bit_error_rate,
            sc.string.spacing_m,
            sc.string.radio_range_m,
        );
        let rng_chan = stream_rng(seed, 1);
        let mut rng_misc = stream_rng(seed, 2);
        let generated = match &sc.random_faults {
            Some(r) => {
                let mut rng = stream_rng(seed, 3);
                crate::faults::generate(r, sc.string.nodes, max_id(sc), &mut rng)
            }
            None => Vec::new(),
        };
        let faults = crate::faults::schedule(&sc.fault, generated);
        let mut key = [0u8; 32];
        for (i, chunk) in key.chunks_mut(8).enumerate() {
            chunk.copy_from_slice(&crate::traffic::mix64(seed ^ (0xC0DE + i as u64)).to_le_bytes());
        }
        let signing_key = borelink_keys::SigningKey::from_bytes(&key);
        let _ = &mut rng_misc;
        let mut sim = Sim {
            sc: sc.clone(),
            seed,
            medium,
            q: EventQueue::new(),
            now: 0,
            end: us(sc.duration_s),
            st: Vec::new(),
            by_slot: Vec::new(),
            faults,
            partitions: Vec::new(),
            saved_loss: BTreeMap::new(),
            rng_chan,
            rng_misc,
            checker: Checker::new(),
            boots: BTreeMap::new(),
            latency: Histogram::new(),
            latency_by_origin: BTreeMap::new(),
            pushes: BTreeMap::new(),
            push_versions: BTreeMap::new(),
            signing_key,
            c: Counters::default(),
            top_busy: Vec::new(),
            payload_bits: Vec::new(),
            samples_per_window: Vec::new(),
            generated_per_origin: BTreeMap::new(),
            delivered_per_origin: BTreeMap::new(),
            events: 0,
            ids: BTreeMap::new(),
            ev: Vec::new(),
            in_timer: false,
            shortcut: true,
            air: crate::air::Air::for_link(&sc.link),
            mac_kind: sc.net.mac_kind()?,
            mac_deferrals: 0,
            mac_forced: 0,
        };
        let gw = Gateway::new(sim.gateway_config(), Instant::ZERO);
        sim.st.push(Station::new(0, 0, Some(Box::new(Driven(gw)))));
        sim.st[0].mac = sim.station_mac(0);
        sim.ids.insert(0, 0);
        for id in 1..=sc.string.nodes {
            sim.add_node(id, id as usize);
        }
        sim.rebuild_slots();
        for i in 0..sim.faults.len() {
            let at = us(sim.faults[i].at_s);
            sim.q.push(at, Ev::FaultStart(i as u32));
        }
        for i in 0..sim.sc.push.len() {
            let p = &sim.sc.push[i];
            let at = us(p.at_s.unwrap_or(0.0));
            sim.q.push(at, Ev::Push(i as u32));
        }
        for i in 0..sim.st.len() {
            sim.pump(i);
        }
        Ok(sim)
    }

    pub(crate) fn node_config(&self, id: NodeId) -> NodeConfig {
        let mut c = NodeConfig::new(id);
        let n = &self.sc.net;
        c.link_bit_rate_bps = self.sc.link.bit_rate_bps;
        if self.sc.traffic.status_interval_s > 0.0 {
            c.status_interval = StdDuration::from_micros(us(self.sc.traffic.status_interval_s));
        }
        if let Some(v) = n.ring_capacity_samples {
            c.ring_capacity_samples = v;
        }
        if let Some(v) = n.uplink_queue_bytes {
            c.uplink_queue_bytes = v;
        }
        if let Some(v) = n.downlink_queue_bytes {
            c.downlink_queue_bytes = v;
        }
        if let Some(v) = n.beacon_interval_s {
            c.beacon_interval = StdDuration::from_micros(us(v));
        }
        if let Some(v) = n.parent_timeout_s {
            c.parent_timeout = StdDuration::from_micros(us(v));
        }
        if let Some(v) = n.max_link_retries {
            c.max_link_retries = v;
        }
        if let Some(v) = n.route_capacity {
            c.route_capacity = v;
        }
        if let Some(master) = self.auth_master() {
            c.auth = Some(borelink_net::NodeAuth {
                keys: master.node_keys(id),
                also_accept: None,
            });
        }
        c
    }

    /// `[net] auth = true`: the string's master key (from the seed: simulated keys are not
    /// secrets, only distinct per seed).
    fn auth_master(&self) -> Option<borelink_auth::MasterKey> {
        if !self.sc.net.auth {
            return None;
        }
        let mut bytes = [0x5au8; 32];
        bytes[..8].copy_from_slice(&self.seed.to_le_bytes());
        Some(borelink_auth::MasterKey::from_bytes(bytes))
    }

    fn gateway_config(&self) -> GatewayConfig {
        let mut c = GatewayConfig {
            auth: self.auth_master().map(|master| borelink_net::GatewayAuth {
                master,
                also_accept: None,
            }),
            ..GatewayConfig::default()
        };
        let n = &self.sc.net;
        c.link_bit_rate_bps = self.sc.link.bit_rate_bps;
        if let Some(v) = n.beacon_interval_s {
            c.beacon_interval = StdDuration::from_micros(us(v));
        }
        if let Some(v) = n.push_deadline_s {
            c.push_deadline = StdDuration::from_micros(us(v));
        }
        if let Some(v) = n.e2e_ack_interval_s {
            c.e2e_ack_interval = StdDuration::from_micros(us(v));
        }
        if let Some(v) = n.reorder_capacity_samples {
            c.reorder_capacity_samples = v;
        }
        if let Some(v) = n.downlink_queue_bytes {
            c.downlink_queue_bytes = v;
        }
        if let Some(v) = n.max_link_retries {
            c.max_link_retries = v;
        }
        if let Some(v) = n.route_capacity {
            c.route_capacity = v;
        }
        c
    }

    /// Create a node at `slot` and boot it (epoch 1).
    pub(crate) fn add_node(&mut self, id: NodeId, slot: usize) -> usize {
        let idx = self.st.len();
        self.st.push(Station::new(id, slot, None));
        self.ids.insert(id, idx);
        self.boot(idx);
        idx
    }

    pub(crate) fn rebuild_slots(&mut self) {
        let max = self.st.iter().map(|s| s.slot).max().unwrap_or(0);
        self.by_slot = vec![usize::MAX; max + 1];
        for (i, s) in self.st.iter().enumerate() {
            self.by_slot[s.slot] = i;
        }
    }

    /// Turn the simulator's shortcuts off or on (on by default): off, every reception goes
    /// through `handle_frame` and `pump`. The report is the same either way; this is the
    /// reference the shortcuts are tested against (`tests/determinism.rs`).
    pub fn set_shortcuts(&mut self, on: bool) {
        self.shortcut = on;
    }

    /// Run to the scenario's end.
    pub fn run(&mut self) -> Result<(), SimError> {
        while let Some(t) = self.q.peek_time() {
            if t > self.end {
                break;
            }
            let Some((t, ev)) = self.q.pop() else { break };
            self.now = t;
            self.events += 1;
            self.dispatch(ev)?;
        }
        self.now = self.end;
        Ok(())
    }

    fn dispatch(&mut self, ev: Ev) -> Result<(), SimError> {
        match ev {
            Ev::Timer { st, inc } => {
                let i = st as usize;
                if self.st[i].inc != inc || self.st[i].timer_at != Some(self.now) {
                    return Ok(());
                }
                self.st[i].timer_at = None;
                let now = Instant(self.now);
                let Some(m) = &mut self.st[i].machine else {
                    return Ok(());
                };
                m.handle_timeout(now);
                self.in_timer = true;
                self.pump(i);
                self.in_timer = false;
            }
            Ev::TxDone { st, inc } => {
                let i = st as usize;
                if self.st[i].inc == inc {
                    self.st[i].tx_busy = false;
                    self.pump(i);
                }
            }
            Ev::Arrive {
                st,
                inc,
                tx_end,
                frame,
            } => self.arrive(st as usize, inc, tx_end, &frame),
            Ev::Batch { st, inc } => self.batch(st as usize, inc),
            Ev::Status { st, inc } => self.status(st as usize, inc),
            Ev::ParamApply { st, inc, set } => {
                if self.st[st as usize].inc == inc {
                    self.apply_params(st as usize, *set);
                }
            }
            Ev::Restart { st } => self.boot(st as usize),
            Ev::FaultStart(f) => self.fault_start(f),
            Ev::FaultEnd(f) => self.fault_end(f),
            Ev::Push(p) => self.push(p),
        }
        Ok(())
    }

    /// Drain the machine's events, refill its transmitter, re-arm its timer.
    pub(crate) fn pump(&mut self, i: usize) {
        if !self.st[i].is_up() {
            return;
        }
        let now = Instant(self.now);
        let mut events = std::mem::take(&mut self.ev);
        let t = pump(&mut StationHost { sim: self, i }, now, &mut events);
        self.ev = events;
        let floor = if self.in_timer {
            self.now + 1
        } else {
            self.now
        };
        let want = t.map(|t| t.0.max(floor));
        if want != self.st[i].timer_at {
            self.st[i].timer_at = want;
            if let Some(at) = want {
                let inc = self.st[i].inc;
                self.q.push(at, Ev::Timer { st: i as u32, inc });
            }
        }
    }

    fn start_tx(&mut self, i: usize, bytes: Vec<u8>) {
        let dur = self.medium.serialisation_us(bytes.len());
        let now = self.now;
        let s = &mut self.st[i];
        s.tx_busy = true;
        s.busy_us += dur;
        s.frames_tx += 1;
        s.bytes_tx += bytes.len() as u64;
        let w = now / WINDOW_US;
        if w != s.win {
            s.peak_busy = s.peak_busy.max(s.win_busy);
            s.win = w;
            s.win_busy = 0;
        }
        s.win_busy += dur;
        let inc = s.inc;
        if s.slot == 1 {
            add_busy(&mut self.top_busy, now, dur);
        }
        self.c.frames_sent += 1;
        self.c.bytes_sent += bytes.len() as u64;
        self.q.push(now + dur, Ev::TxDone { st: i as u32, inc });
        self.air_start(i, dur);
        let frame: Rc<[u8]> = bytes.into();
        self.q.push(
            now + dur + self.medium.latency_us,
            Ev::Arrive {
                st: i as u32,
                inc,
                tx_end: now + dur,
                frame,
            },
        );
    }

    fn arrive(&mut self, sender: usize, inc: u32, tx_end: u64, frame: &[u8]) {
        let fates = self.air_finish(sender, tx_end);
        if self.st[sender].inc != inc && self.st[sender].crashed_at < tx_end {
            // The transmitter lost power mid-frame: nobody hears a complete frame.
            self.c.aborted_by_crash += 1;
            return;
        }
        let s_slot = self.st[sender].slot;
        let reach = self.medium.reach_slots;
        let lo = s_slot.saturating_sub(reach);
        let hi = (s_slot + reach).min(self.by_slot.len() - 1);
        let s_depth = self.medium.depth_m(s_slot);
        let sender_out = self.st[sender].outages > 0;
        let mut intact = IntactHeader::default();
        for slot in lo..=hi {
            if slot == s_slot {
                continue;
            }
            let r = self.by_slot[slot];
            if r == usize::MAX {
                continue;
            }
            if !self.st[r].is_up() {
                self.c.receiver_down += 1;
                continue;
            }
            if sender_out || self.st[r].outages > 0 {
                self.c.blocked_outage += 1;
                continue;
            }
            let r_depth = self.medium.depth_m(slot);
            if self
                .partitions
                .iter()
                .any(|&(_, cut)| (s_depth < cut) != (r_depth < cut))
            {
                self.c.blocked_partition += 1;
                continue;
            }
            if self.air_lost(fates.as_deref(), r, slot) {
                continue;
            }
            if self.medium.draw_loss(&mut self.rng_chan) {
                self.c.lost_channel += 1;
                continue;
            }
            self.c.receptions += 1;
            self.st[r].frames_rx += 1;
            let flips = self.medium.draw_flips(&mut self.rng_chan, frame.len());
            let now = Instant(self.now);
            if flips > 0 {
                let mut copy = frame.to_vec();
                flip_bits(&mut self.rng_chan, &mut copy, flips);
                self.c.corrupted += 1;
                if crate::wire::decodes(&copy) {
                    self.c.corrupted_undetected += 1;
                } else {
                    self.c.corrupted_detected += 1;
                }
                self.deliver(r, now, &copy);
                self.pump(r);
            } else {
                self.deliver_intact(r, now, frame, &mut intact);
            }
        }
    }

    pub(crate) fn deliver(&mut self, r: usize, now: Instant, bytes: &[u8]) {
        if let Some(m) = &mut self.st[r].machine {
            m.handle_frame(now, bytes);
        }
    }
}

/// Station `i` of the simulation as the host of [`pump`]: its events go to the owner model,
/// its frames onto the medium.
struct StationHost<'a> {
    sim: &'a mut Sim,
    i: usize,
}

impl Host for StationHost<'_> {
    type M = dyn StationMachine;

    fn machine(&mut self) -> Option<&mut (dyn StationMachine + 'static)> {
        self.sim.st[self.i].machine.as_deref_mut()
    }

    fn on_event(&mut self, _now: Instant, event: StationEvent) {
        match event {
            StationEvent::Gateway(e) => self.sim.gateway_event(&e),
            StationEvent::Node(e) => self.sim.node_event(self.i, &e),
        }
    }

    fn transmitter_free(&self) -> bool {
        !self.sim.st[self.i].tx_busy
    }

    fn transmit(&mut self, _now: Instant, t: Transmit) {
        self.sim.start_tx(self.i, t.bytes);
    }

    fn mac(&mut self) -> Option<&mut borelink_net::Mac> {
        self.sim.st[self.i].mac.as_mut()
    }

    fn carrier_busy(&self) -> bool {
        self.sim.carrier_busy(self.i)
    }
}

/// An independent ChaCha8 stream of the scenario seed.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn max_id(sc: &Scenario) -> u16 {
    crate::scenario::expand_faults(&sc.fault)
        .iter()
        .filter_map(|f| f.node)
        .chain(std::iter::once(sc.string.nodes))
        .max()
        .unwrap_or(sc.string.nodes)
}

/// Add `dur` µs of transmitter time starting at `start` to per-window totals.
pub(crate) fn add_busy(windows: &mut Vec<u32>, start: u64, dur: u64) {
    let mut t = start;
    let end = start + dur;
    while t < end {
        let w = (t / WINDOW_US) as usize;
        let w_end = (w as u64 + 1) * WINDOW_US;
        let part = end.min(w_end) - t;
        if windows.len() <= w {
            windows.resize(w + 1, 0);
        }
        windows[w] = windows[w].saturating_add(part as u32);
        t += part;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn busy_time_splits_across_windows() {
        let mut w = Vec::new();
        add_busy(&mut w, 900_000, 200_000);
        assert_eq!(w, vec![100_000, 100_000]);
        add_busy(&mut w, 2_500_000, 10);
        assert_eq!(w[2], 10);
    }
}
