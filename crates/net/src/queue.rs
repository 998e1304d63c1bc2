//! Bounded outgoing queues: three strict priorities (control — parameter sets, parameter
//! acks, end-to-end acks — then status, then samples), and deficit round robin between
//! origins inside the sample class so deep origins share an uplink fairly with shallow
//! ones. The whole queue is bounded in bytes; on overflow the longest origin queue loses
//! its oldest frame (or the arrival, when the arrival's own origin is the longest), which
//! keeps buffer shares fair. Every dropped frame is handed back to the caller to count.

use borelink_proto::{Message, NodeId};
use std::collections::{BTreeMap, VecDeque};

/// Priority class of a queued frame; lower is served first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Class {
    Control,
    Status,
    Samples,
}

impl Class {
    pub fn of(msg: &Message) -> Class {
        match msg {
            Message::Samples(_) => Class::Samples,
            Message::Status(_) => Class::Status,
            _ => Class::Control,
        }
    }
}

/// Where a queued frame goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dest {
    /// Toward the gateway through the current parent.
    Up,
    /// Toward `target` (a node) through the downward route table.
    Down(NodeId),
}

/// One message waiting for a transmit opportunity.
#[derive(Clone, Debug, PartialEq)]
pub struct Queued {
    /// The message, when this machine decoded it; `None` for a samples batch being relayed,
    /// whose samples a relay never decodes (`body` is authoritative, `origin` is its
    /// origin; see `wire::peek`).
    pub msg: Option<Message>,
    /// `msg` encoded once (`wire::encode_message`, or the bytes it arrived in): every hop
    /// frames these bytes under its own header instead of running the codec again.
    pub body: Vec<u8>,
    pub class: Class,
    /// Origin of the traffic (fairness key for samples).
    pub origin: NodeId,
    pub dest: Dest,
    /// Encoded size estimate (bytes on the medium).
    pub size: usize,
    /// Times this frame was taken back from a failing next hop and requeued.
    pub reroutes: u8,
}

#[derive(Debug, Default)]
struct Flow {
    q: VecDeque<Queued>,
    bytes: usize,
    deficit: usize,
}

/// A byte-bounded priority queue with per-origin deficit round robin for samples.
#[derive(Debug)]
pub struct Queues {
    cap_bytes: usize,
    bytes: usize,
    quantum: usize,
    control: VecDeque<Queued>,
    status: VecDeque<Queued>,
    flows: BTreeMap<NodeId, Flow>,
    active: VecDeque<NodeId>,
    /// The flow at the front of `active` already received this turn's quantum.
    turn_started: bool,
}

impl Queues {
    /// `quantum` should be at least the largest frame so every turn sends something.
    pub fn new(cap_bytes: usize, quantum: usize) -> Self {
        Queues {
            cap_bytes,
            bytes: 0,
            quantum: quantum.max(1),
            control: VecDeque::new(),
            status: VecDeque::new(),
            flows: BTreeMap::new(),
            active: VecDeque::new(),
            turn_started: false,
        }
    }

    pub fn bytes(&self) -> usize {
        self.bytes
    }

    #[cfg(test)]
    pub fn is_empty(&self) -> bool {
        self.control.is_empty() && self.status.is_empty() && self.active.is_empty()
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.control.len()
            + self.status.len()
            + self.flows.values().map(|f| f.q.len()).sum::<usize>()
    }

    /// Frames queued for `origin`'s sample flow.
    pub fn flow_len(&self, origin: NodeId) -> usize {
        self.flows.get(&origin).map_or(0, |f| f.q.len())
    }

    /// Bytes queued per sample origin.
    pub fn flow_bytes(&self) -> impl Iterator<Item = (NodeId, usize)> + '_ {
        self.flows.iter().map(|(o, f)| (*o, f.bytes))
    }

    /// Queue `item` at the tail (or the head with `front`, for frames taken back from a
    /// failed next hop). Returns the frames dropped to respect the byte bound (possibly
    /// `item` itself).
    pub fn push(&mut self, item: Queued, front: bool) -> Vec<Queued> {
        let mut dropped = Vec::new();
        if item.size > self.cap_bytes {
            dropped.push(item);
            return dropped;
        }
        // A newer status of the same origin supersedes the queued one (not a loss).
        if item.class == Class::Status {
            if let Some(old) = self.status.iter_mut().find(|q| q.origin == item.origin) {
                self.bytes = self.bytes - old.size + item.size;
                *old = item;
                self.enforce_bound(&mut dropped);
                return dropped;
            }
        }
        while self.bytes + item.size > self.cap_bytes {
            match self.victim(&item) {
                Some(v) => dropped.push(v),
                None => {
                    dropped.push(item);
                    return dropped;
                }
            }
        }
        self.bytes += item.size;
        match item.class {
            Class::Control => push_deque(&mut self.control, item, front),
            Class::Status => push_deque(&mut self.status, item, front),
            Class::Samples => {
                let origin = item.origin;
                let flow = self.flows.entry(origin).or_default();
                flow.bytes += item.size;
                push_deque(&mut flow.q, item, front);
                if !self.active.contains(&origin) {
                    self.active.push_back(origin);
                }
            }
        }
        dropped
    }

    fn enforce_bound(&mut self, dropped: &mut Vec<Queued>) {
        while self.bytes > self.cap_bytes {
            match self.evict_longest_flow().or_else(|| self.pop_back_status()) {
                Some(v) => dropped.push(v),
                None => break,
            }
        }
    }

    fn pop_back_status(&mut self) -> Option<Queued> {
        let v = self.status.pop_back()?;
        self.bytes -= v.size;
        Some(v)
    }

    /// Pick a queued frame to evict in favour of `item`, or `None` to drop `item` itself.
    fn victim(&mut self, item: &Queued) -> Option<Queued> {
        let longest = self.longest_flow();
        match item.class {
            Class::Samples => {
                let (origin, bytes) = longest?;
                let own = self.flows.get(&item.origin).map_or(0, |f| f.bytes) + item.size;
                if origin == item.origin || own >= bytes {
                    return None;
                }
                self.evict_longest_flow()
            }
            Class::Status => self.evict_longest_flow(),
            Class::Control => self.evict_longest_flow().or_else(|| self.pop_back_status()),
        }
    }

    fn longest_flow(&self) -> Option<(NodeId, usize)> {
        self.flows
            .iter()
            .filter(|(_, f)| !f.q.is_empty())
            .max_by_key(|(o, f)| (f.bytes, core::cmp::Reverse(**o)))
            .map(|(o, f)| (*o, f.bytes))
    }

    /// Evict the oldest frame of the longest sample flow.
    fn evict_longest_flow(&mut self) -> Option<Queued> {
        let (origin, _) = self.longest_flow()?;
        let flow = self.flows.get_mut(&origin)?;
        let v = flow.q.pop_front()?;
        flow.bytes -= v.size;
        self.bytes -= v.size;
        if flow.q.is_empty() {
            self.remove_flow(origin);
        }
        Some(v)
    }

    fn remove_flow(&mut self, origin: NodeId) {
        self.flows.remove(&origin);
        if self.active.front() == Some(&origin) {
            self.turn_started = false;
        }
        self.active.retain(|o| *o != origin);
    }

    /// Take the next frame to send: the first control frame accepted by `ok`, else the
    /// first status frame accepted by `ok`, else the next sample frame in DRR order
    /// (when `samples_ok`).
    pub fn pop(&mut self, ok: impl Fn(&Queued) -> bool, samples_ok: bool) -> Option<Queued> {
        for class in [Class::Control, Class::Status] {
            let q = if class == Class::Control {
                &mut self.control
            } else {
                &mut self.status
            };
            if let Some(i) = q.iter().position(&ok) {
                let item = q.remove(i)?;
                self.bytes -= item.size;
                return Some(item);
            }
        }
        if samples_ok {
            return self.pop_drr();
        }
        None
    }

    /// Deficit round robin: a flow receives one quantum at the start of its turn and sends
    /// while its deficit covers the head frame; then the next flow's turn begins.
    fn pop_drr(&mut self) -> Option<Queued> {
        let rounds = 2 * self.active.len() + 2;
        for _ in 0..rounds {
            let origin = *self.active.front()?;
            let quantum = self.quantum;
            let Some(flow) = self.flows.get_mut(&origin) else {
                self.active.pop_front();
                self.turn_started = false;
                continue;
            };
            if !self.turn_started {
                flow.deficit += quantum;
                self.turn_started = true;
            }
            let Some(size) = flow.q.front().map(|q| q.size) else {
                self.remove_flow(origin);
                continue;
            };
            if flow.deficit >= size {
                let item = flow.q.pop_front()?;
                flow.deficit -= size;
                flow.bytes -= size;
                self.bytes -= size;
                if flow.q.is_empty() {
                    self.remove_flow(origin);
                }
                return Some(item);
            }
            self.active.rotate_left(1);
            self.turn_started = false;
        }
        None
    }

    /// Remove every frame matching `pred` (e.g. all traffic of a closed route).
    pub fn remove_where(&mut self, pred: impl Fn(&Queued) -> bool) -> Vec<Queued> {
        let mut out = Vec::new();
        for q in [&mut self.control, &mut self.status] {
            let mut keep = VecDeque::with_capacity(q.len());
            for item in q.drain(..) {
                if pred(&item) {
                    out.push(item);
                } else {
                    keep.push_back(item);
                }
            }
            *q = keep;
        }
        let origins: Vec<NodeId> = self.flows.keys().copied().collect();
        for origin in origins {
            if let Some(flow) = self.flows.get_mut(&origin) {
                let mut keep = VecDeque::with_capacity(flow.q.len());
                for item in flow.q.drain(..) {
                    if pred(&item) {
                        flow.bytes -= item.size;
                        out.push(item);
                    } else {
                        keep.push_back(item);
                    }
                }
                flow.q = keep;
                if flow.q.is_empty() {
                    self.remove_flow(origin);
                }
            }
        }
        for item in &out {
            self.bytes -= item.size;
        }
        out
    }
}

fn push_deque(q: &mut VecDeque<Queued>, item: Queued, front: bool) {
    if front {
        q.push_front(item);
    } else {
        q.push_back(item);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{LinkAck, SampleBatch, SampleKind, Samples};

    fn sample(origin: NodeId, size: usize) -> Queued {
        Queued {
            msg: Some(Message::Samples(borelink_proto::CompactBatch::standalone(
                &SampleBatch {
                    origin,
                    sensor: 0,
                    boot_epoch: 1,
                    first_seq: 0,
                    timestamp_ms: 0,
                    rate_hz: 100,
                    kind: SampleKind::Raw,
                    accel_params_version: 0,
                    gyro_params_version: 0,
                    retained_span: None,
                    samples: Samples::default(),
                },
            ))),
            body: Vec::new(),
            class: Class::Samples,
            origin,
            dest: Dest::Up,
            size,
            reroutes: 0,
        }
    }

    fn control(size: usize) -> Queued {
        Queued {
            msg: Some(Message::LinkAck(LinkAck {
                cumulative: 0,
                selective: 0,
            })),
            body: Vec::new(),
            class: Class::Control,
            origin: 0,
            dest: Dest::Up,
            size,
            reroutes: 0,
        }
    }

    #[test]
    fn drr_shares_equally_between_origins_under_saturation() {
        let mut q = Queues::new(100_000, 300);
        // Origin 1 floods with big frames, origin 2 with small ones.
        for _ in 0..200 {
            q.push(sample(1, 250), false);
            q.push(sample(2, 100), false);
            q.push(sample(2, 100), false);
            q.push(sample(2, 50), false);
        }
        let mut sent = BTreeMap::new();
        let mut total = 0;
        while total < 30_000 {
            let item = q.pop(|_| true, true).unwrap();
            *sent.entry(item.origin).or_insert(0usize) += item.size;
            total += item.size;
        }
        let a = sent[&1] as f64;
        let b = sent[&2] as f64;
        assert!((a / b - 1.0).abs() < 0.05, "bytes per origin {a} vs {b}");
    }

    #[test]
    fn priorities_are_strict() {
        let mut q = Queues::new(10_000, 300);
        q.push(sample(3, 100), false);
        let mut st = sample(3, 40);
        st.class = Class::Status;
        q.push(st, false);
        q.push(control(20), false);
        assert_eq!(q.pop(|_| true, true).unwrap().class, Class::Control);
        assert_eq!(q.pop(|_| true, true).unwrap().class, Class::Status);
        assert_eq!(q.pop(|_| true, false), None);
        assert_eq!(q.pop(|_| true, true).unwrap().class, Class::Samples);
        assert!(q.is_empty());
    }

    #[test]
    fn byte_bound_is_never_exceeded_and_longest_flow_pays() {
        let mut q = Queues::new(2_000, 300);
        let mut dropped = Vec::new();
        for i in 0..100 {
            dropped.extend(q.push(sample(1, 200), false));
            if i % 4 == 0 {
                dropped.extend(q.push(sample(2, 200), false));
            }
            if i % 10 == 0 {
                dropped.extend(q.push(control(50), false));
            }
            assert!(q.bytes() <= 2_000);
        }
        let queued = q.len();
        assert_eq!(queued + dropped.len(), 100 + 25 + 10);
        // Origin 2 keeps a fair share of the buffer despite origin 1 flooding.
        let per: BTreeMap<_, _> = q.flow_bytes().collect();
        assert!(per[&2] >= 600, "{per:?}");
        // Control frames are never dropped while samples can make room.
        assert!(dropped.iter().all(|d| d.class == Class::Samples));
    }

    #[test]
    fn oversize_and_control_overflow_drop_the_arrival() {
        let mut q = Queues::new(100, 300);
        assert_eq!(q.push(control(101), false).len(), 1);
        assert!(q.push(control(60), false).is_empty());
        let d = q.push(control(60), false);
        assert_eq!(d.len(), 1);
        assert_eq!(q.bytes(), 60);
    }

    #[test]
    fn status_of_same_origin_replaces_older() {
        let mut q = Queues::new(1_000, 300);
        let mut a = sample(4, 40);
        a.class = Class::Status;
        let mut b = a.clone();
        b.size = 50;
        assert!(q.push(a, false).is_empty());
        assert!(q.push(b, false).is_empty());
        assert_eq!(q.bytes(), 50);
        assert_eq!(q.len(), 1);
    }
}
