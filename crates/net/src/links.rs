//! The neighbour table shared by node and gateway: per neighbour the ARQ transmit window
//! and receive filter ([`crate::arq`]), liveness, and what its beacons advertise (rank,
//! hops, parent, boot epoch, beacon reception ratio). Also builds the `LinkAck` frames and
//! retransmissions, and sizes the link timers from the bit rate. Bounded: at most
//! `capacity` neighbours; the stalest idle one is evicted first.

use crate::arq::{RttEstimator, RxLink, TxLink, ETX_UNIT};
use crate::queue::Queued;
use crate::wire;
use crate::{Duration, Instant};
use borelink_proto::{Beacon, LinkAck, Message, NodeId};
use std::collections::BTreeMap;

/// Advertised rank meaning "no route" (poison).
pub const INFINITE_RANK: u16 = u16::MAX;
/// Beacon reception ratio is kept in 1/256.
const PRR_ONE: u32 = 256;

/// What a neighbour's latest beacon said.
#[derive(Clone, Debug)]
pub struct Advert {
    pub rank: u16,
    pub hops: u8,
    pub parent: Option<NodeId>,
    pub seq: u16,
    /// The route sequence number it advertised (`Beacon::route_seq`).
    pub route_seq: u16,
    pub at: Instant,
}

/// One neighbour.
#[derive(Debug)]
pub struct Peer {
    pub id: NodeId,
    pub tx: TxLink<Queued>,
    pub rx: RxLink,
    pub last_heard: Instant,
    pub boot_epoch: Option<u32>,
    pub advert: Option<Advert>,
    /// Beacon reception ratio × 256 (EWMA over expected beacons).
    pub prr: u32,
    /// Not a parent candidate until then (repeated ARQ failure).
    pub failed_until: Option<Instant>,
}

impl Peer {
    /// Link cost in ETX × 16: learned from acks when measured, else from beacon reception.
    pub fn link_cost(&self) -> u32 {
        match self.tx.etx() {
            Some(etx) => etx,
            None => (ETX_UNIT * PRR_ONE / self.prr.max(16)).max(ETX_UNIT) + ETX_UNIT / 2,
        }
    }
}

/// Least retransmission timeout of any link, however fast. On a fast link (loopback, a LAN)
/// the round trip is dominated not by air time but by the hosts: a woken process can wait a
/// scheduler time slice (≈ 4 ms) for a CPU on a loaded machine, and an RTO below that resends
/// frames that were only late (each costs a window slot and a duplicate at the receiver).
/// A real loss does not wait for this floor: selective-ack fast retransmit
/// ([`crate::arq::FAST_RETRANSMIT_AFTER`]) resends a hole as soon as later frames are acked.
/// Slow links are unaffected (their one-hop time is far above it: 83 ms at 57.6 kbit/s).
pub const RTO_FLOOR: Duration = Duration::from_millis(10);

/// Least delay of a link acknowledgement (the delayed-ack timer on fast links).
pub const ACK_DELAY_FLOOR: Duration = Duration::from_millis(2);

/// Timing derived from the link bit rate.
#[derive(Clone, Copy, Debug)]
pub struct LinkTiming {
    pub ack_delay: Duration,
    /// Whether an owed acknowledgement goes out as soon as the transmitter is idle (rather
    /// than only when due: every [`crate::arq::ACK_EVERY`] frames, on a duplicate, or after
    /// `ack_delay`). True where the largest frame's air time is at least
    /// [`ACK_DELAY_FLOOR`] (below ≈ 3 Mbit/s): there air time is the scarce resource and an
    /// idle transmitter sends the ack for free, so the sender's window reopens early. On a
    /// faster link (loopback, a LAN) each datagram costs the hosts more than its air time,
    /// so acks are not spent on idleness: one ack then covers 4 frames instead of about 2.
    pub ack_on_idle: bool,
    pub initial_rto: Duration,
    pub min_rto: Duration,
    pub max_rto: Duration,
}

impl LinkTiming {
    /// `max_frame` bytes is the largest frame this machine sends.
    pub fn from_bit_rate(bps: u32, max_frame: usize) -> Self {
        let frame = wire::serialisation_time(max_frame, bps);
        let ack = wire::serialisation_time(24, bps);
        let ack_delay = frame.clamp(ACK_DELAY_FLOOR, Duration::from_secs(2));
        // One data frame, the receiver finishing a frame of its own, the ack delay, the ack.
        let hop = frame * 2 + ack_delay + ack;
        let cap = Duration::from_secs(3).max(hop * 2);
        LinkTiming {
            ack_delay,
            ack_on_idle: frame >= ACK_DELAY_FLOOR,
            initial_rto: (hop * 2).min(cap).max(RTO_FLOOR),
            min_rto: hop.max(RTO_FLOOR),
            max_rto: (hop * 8).clamp(Duration::from_secs(1), Duration::from_secs(60)),
        }
    }
}

/// The neighbour table.
#[derive(Debug)]
pub struct Links {
    me: NodeId,
    first_seq: u16,
    pub timing: LinkTiming,
    capacity: usize,
    peers: BTreeMap<NodeId, Peer>,
}

impl Links {
    pub fn new(me: NodeId, boot_epoch: u32, timing: LinkTiming, capacity: usize) -> Self {
        // Start numbering far from the previous boot's so receivers resynchronise.
        let first_seq = (boot_epoch as u16)
            .wrapping_mul(1031)
            .wrapping_add(me.wrapping_mul(7));
        Links {
            me,
            first_seq,
            timing,
            capacity: capacity.max(2),
            peers: BTreeMap::new(),
        }
    }

    pub fn get(&self, id: NodeId) -> Option<&Peer> {
        self.peers.get(&id)
    }

    pub fn get_mut(&mut self, id: NodeId) -> Option<&mut Peer> {
        self.peers.get_mut(&id)
    }

    pub fn iter(&self) -> impl Iterator<Item = &Peer> {
        self.peers.values()
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.peers.len()
    }

    /// Any frame from `id` was heard: the neighbour exists and is alive. Returns frames
    /// taken back from a neighbour evicted to make room.
    pub fn heard(&mut self, now: Instant, id: NodeId, protect: &[NodeId]) -> Vec<Queued> {
        let mut evicted = Vec::new();
        if !self.peers.contains_key(&id) {
            if self.peers.len() >= self.capacity {
                let victim = self
                    .peers
                    .values()
                    .filter(|p| !protect.contains(&p.id))
                    .min_by_key(|p| (p.tx.in_flight_len() > 0, p.last_heard))
                    .map(|p| p.id);
                if let Some(v) = victim {
                    if let Some(mut p) = self.peers.remove(&v) {
                        evicted = p.tx.drain();
                    }
                }
            }
            let t = self.timing;
            self.peers.insert(
                id,
                Peer {
                    id,
                    tx: TxLink::new(
                        self.first_seq,
                        RttEstimator::new(t.initial_rto, t.min_rto, t.max_rto),
                    ),
                    rx: RxLink::default(),
                    last_heard: now,
                    boot_epoch: None,
                    advert: None,
                    prr: PRR_ONE * 3 / 4,
                    failed_until: None,
                },
            );
        }
        if let Some(p) = self.peers.get_mut(&id) {
            p.last_heard = now;
        }
        evicted
    }

    /// Record a beacon. Returns `true` if the neighbour restarted (new boot epoch).
    pub fn on_beacon(&mut self, now: Instant, id: NodeId, b: &Beacon) -> bool {
        let Some(p) = self.peers.get_mut(&id) else {
            return false;
        };
        let restarted = p.boot_epoch.is_some_and(|e| e != b.boot_epoch);
        if restarted {
            p.rx.reset();
            p.prr = PRR_ONE * 3 / 4;
            p.advert = None;
        }
        p.boot_epoch = Some(b.boot_epoch);
        if let Some(prev) = &p.advert {
            let gap = i32::from(b.seq.wrapping_sub(prev.seq) as i16);
            if (1..=16).contains(&gap) {
                for _ in 1..gap {
                    p.prr = p.prr * 7 / 8;
                }
            }
        }
        p.prr = p.prr * 7 / 8 + PRR_ONE / 8;
        p.advert = Some(Advert {
            rank: b.rank,
            hops: b.hops,
            parent: b.parent,
            seq: b.seq,
            route_seq: b.route_seq,
            at: now,
        });
        restarted
    }

    /// A unicast frame for us with `seq`: `true` if new, `false` if a duplicate.
    pub fn on_unicast(&mut self, now: Instant, from: NodeId, seq: u16) -> bool {
        match self.peers.get_mut(&from) {
            Some(p) => p.rx.on_frame(now, seq),
            None => true,
        }
    }

    /// A `LinkAck` from `from`: the acknowledged frames.
    pub fn on_ack(&mut self, now: Instant, from: NodeId, ack: LinkAck) -> Vec<Queued> {
        match self.peers.get_mut(&from) {
            Some(p) => p.tx.on_ack(now, ack),
            None => Vec::new(),
        }
    }

    /// Expire timers: forces delayed acks due and returns frames given up, per neighbour.
    pub fn on_timeout(&mut self, now: Instant, max_retries: u8) -> Vec<(NodeId, Vec<Queued>)> {
        let mut out = Vec::new();
        let delay = self.timing.ack_delay;
        for p in self.peers.values_mut() {
            if p.rx.ack_due(now, delay) {
                p.rx.force_due();
            }
            let given = p.tx.on_timeout(now, max_retries);
            if !given.is_empty() {
                out.push((p.id, given));
            }
        }
        out
    }

    /// Next link timer (delayed ack or retransmission deadline).
    pub fn next_timeout(&self) -> Option<Instant> {
        let delay = self.timing.ack_delay;
        self.peers
            .values()
            .flat_map(|p| [p.rx.ack_deadline(delay), p.tx.next_deadline()])
            .flatten()
            .min()
    }

    fn ack_frame(&mut self, to: NodeId) -> Option<Vec<u8>> {
        let me = self.me;
        let p = self.peers.get_mut(&to)?;
        let ack = p.rx.take_ack();
        wire::encode(&wire::frame(me, Some(to), 0, Message::LinkAck(ack))).ok()
    }

    /// The link layer's own frames that go before any queued message: an acknowledgement
    /// that is due, then a retransmission whose timer fired (each counted in the caller's
    /// statistics).
    pub fn poll_urgent(
        &mut self,
        now: Instant,
        acks_sent: &mut u64,
        retransmissions: &mut u64,
    ) -> Option<Vec<u8>> {
        if let Some(b) = self.poll_due_ack(now) {
            *acks_sent += 1;
            return Some(b);
        }
        let b = self.poll_retransmit(now)?;
        *retransmissions += 1;
        Some(b)
    }

    /// An acknowledgement that is due now (count reached, duplicate seen, delay over).
    pub fn poll_due_ack(&mut self, now: Instant) -> Option<Vec<u8>> {
        let delay = self.timing.ack_delay;
        let id = self.peers.values().find(|p| p.rx.ack_due(now, delay))?.id;
        self.ack_frame(id)
    }

    /// Any owed acknowledgement (the transmitter is otherwise idle), on links that ack on
    /// idle ([`LinkTiming::ack_on_idle`]).
    pub fn poll_owed_ack(&mut self) -> Option<Vec<u8>> {
        if !self.timing.ack_on_idle {
            return None;
        }
        let id = self.peers.values().find(|p| p.rx.owes_ack())?.id;
        self.ack_frame(id)
    }

    /// A retransmission that is due.
    pub fn poll_retransmit(&mut self, now: Instant) -> Option<Vec<u8>> {
        self.peers.values_mut().find_map(|p| {
            if p.tx.has_retransmit() {
                p.tx.take_retransmit(now)
            } else {
                None
            }
        })
    }

    pub fn can_send(&self, to: NodeId) -> bool {
        self.peers.get(&to).is_some_and(|p| p.tx.can_send_new())
    }

    /// Transmit `item` to `to` for the first time; `Err(item)` if it does not encode.
    pub fn send_new(
        &mut self,
        now: Instant,
        to: NodeId,
        item: Queued,
    ) -> Result<Vec<u8>, Box<Queued>> {
        let me = self.me;
        let Some(p) = self.peers.get_mut(&to) else {
            return Err(Box::new(item));
        };
        match wire::encode_with_body(me, Some(to), p.tx.peek_seq(), &item.body) {
            Ok(bytes) => {
                p.tx.sent_new(now, item, bytes.clone());
                Ok(bytes)
            }
            Err(_) => Err(Box::new(item)),
        }
    }

    /// Take back every frame outstanding to `to`.
    pub fn drain(&mut self, to: NodeId) -> Vec<Queued> {
        self.peers
            .get_mut(&to)
            .map_or_else(Vec::new, |p| p.tx.drain())
    }

    /// Bytes outstanding in all transmit windows.
    pub fn in_flight_bytes(&self) -> usize {
        self.peers
            .values()
            .flat_map(|p| p.tx.in_flight())
            .map(|f| f.bytes.len())
            .sum()
    }

    /// Forget neighbours not heard since `before` with nothing in flight.
    pub fn expire(&mut self, before: Instant, protect: &[NodeId]) {
        self.peers.retain(|id, p| {
            protect.contains(id) || p.last_heard >= before || p.tx.in_flight_len() > 0
        });
    }
}

/// Downward routes: which neighbour an origin's frames came from, learned from upward
/// traffic. Bounded; the least recently refreshed entry is evicted first.
#[derive(Debug)]
pub struct RouteTable {
    capacity: usize,
    routes: BTreeMap<NodeId, (NodeId, Instant)>,
}

impl RouteTable {
    pub fn new(capacity: usize) -> Self {
        RouteTable {
            capacity: capacity.max(1),
            routes: BTreeMap::new(),
        }
    }

    pub fn learn(&mut self, origin: NodeId, via: NodeId, now: Instant) {
        // A known origin (every relayed frame but the first): one lookup, no eviction.
        if let Some(route) = self.routes.get_mut(&origin) {
            *route = (via, now);
            return;
        }
        if self.routes.len() >= self.capacity {
            if let Some(old) = self
                .routes
                .iter()
                .min_by_key(|(_, (_, t))| *t)
                .map(|(o, _)| *o)
            {
                self.routes.remove(&old);
            }
        }
        self.routes.insert(origin, (via, now));
    }

    pub fn next_hop(&self, target: NodeId) -> Option<NodeId> {
        self.routes.get(&target).map(|(via, _)| *via)
    }

    pub fn remove_via(&mut self, via: NodeId) {
        self.routes.retain(|_, (v, _)| *v != via);
    }

    pub fn expire(&mut self, before: Instant) {
        self.routes.retain(|_, (_, t)| *t >= before);
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.routes.len()
    }

    #[cfg(test)]
    pub fn is_empty(&self) -> bool {
        self.routes.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = (NodeId, NodeId)> + '_ {
        self.routes.iter().map(|(o, (v, _))| (*o, *v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_scales_with_bit_rate_and_is_capped() {
        let fast = LinkTiming::from_bit_rate(57_600, 256);
        assert!(fast.initial_rto < Duration::from_secs(1), "{fast:?}");
        assert!(fast.initial_rto > wire::serialisation_time(512, 57_600));
        let slow = LinkTiming::from_bit_rate(100, 256);
        // A 256-byte frame takes 20 s at 100 bit/s: the cap yields to physics.
        assert!(slow.initial_rto > Duration::from_secs(40));
        let mid = LinkTiming::from_bit_rate(9_600, 64);
        assert!(mid.initial_rto <= Duration::from_secs(3));
    }

    #[test]
    fn fast_links_keep_the_rto_floor_slow_links_their_hop_time() {
        // 1 Gbit/s: the hop time is the 2 ms ack-delay clamp, below the floor.
        let fast = LinkTiming::from_bit_rate(1_000_000_000, 256);
        assert_eq!(fast.min_rto, RTO_FLOOR);
        assert!(fast.initial_rto >= RTO_FLOOR && fast.max_rto >= fast.initial_rto);
        // A measured loopback round trip of 0.8 ms does not pull the timeout below it.
        let mut rtt = RttEstimator::new(fast.initial_rto, fast.min_rto, fast.max_rto);
        for _ in 0..50 {
            rtt.sample(Duration::from_micros(800));
        }
        assert_eq!(rtt.rto(), RTO_FLOOR);
        // 57.6 kbit/s: one hop of a 256-byte frame is far above the floor and unchanged.
        let slow = LinkTiming::from_bit_rate(57_600, 256);
        let frame = wire::serialisation_time(256, 57_600);
        assert!(
            slow.min_rto > frame * 2 && slow.min_rto > RTO_FLOOR * 4,
            "{slow:?}"
        );
    }

    #[test]
    fn fast_links_ack_when_due_slow_links_also_on_idle() {
        let slow = LinkTiming::from_bit_rate(57_600, 768);
        let fast = LinkTiming::from_bit_rate(1_000_000_000, 768);
        assert!(slow.ack_on_idle && !fast.ack_on_idle);
        for (timing, idle_ack) in [(slow, true), (fast, false)] {
            let mut l = Links::new(1, 1, timing, 4);
            let t0 = Instant(0);
            l.heard(t0, 2, &[]);
            assert!(l.on_unicast(t0, 2, 100));
            assert!(l.poll_due_ack(t0).is_none());
            assert_eq!(l.poll_owed_ack().is_some(), idle_ack, "{timing:?}");
            if idle_ack {
                continue;
            }
            // Fast: due after the delay, or at once when ACK_EVERY frames are owed.
            assert!(l.poll_due_ack(t0 + timing.ack_delay).is_some());
            for seq in 101..101 + crate::arq::ACK_EVERY {
                assert!(l.poll_due_ack(t0).is_none());
                assert!(l.on_unicast(t0, 2, seq));
            }
            assert!(l.poll_due_ack(t0).is_some());
            assert!(l.poll_owed_ack().is_none());
        }
    }

    #[test]
    fn route_table_is_bounded_and_refreshes() {
        let mut r = RouteTable::new(2);
        r.learn(5, 1, Instant(1));
        r.learn(6, 1, Instant(2));
        r.learn(5, 2, Instant(3));
        r.learn(7, 2, Instant(4));
        assert_eq!(r.len(), 2);
        assert_eq!(r.next_hop(6), None);
        assert_eq!(r.next_hop(5), Some(2));
        r.remove_via(2);
        assert!(r.is_empty());
    }

    #[test]
    fn neighbour_table_is_bounded() {
        let t = LinkTiming::from_bit_rate(57_600, 256);
        let mut l = Links::new(1, 1, t, 3);
        for id in 2..10 {
            l.heard(Instant(u64::from(id)), id, &[2]);
        }
        assert_eq!(l.len(), 3);
        assert!(l.get(2).is_some(), "protected neighbour kept");
        assert!(l.get(9).is_some());
    }

    #[test]
    fn beacon_loss_lowers_reception_ratio() {
        let t = LinkTiming::from_bit_rate(57_600, 256);
        let mut l = Links::new(1, 1, t, 8);
        l.heard(Instant(0), 2, &[]);
        let mut b = Beacon {
            rank: 16,
            hops: 1,
            parent: Some(0),
            seq: 0,
            boot_epoch: 1,
            route_seq: 0,
        };
        for s in 0..40 {
            b.seq = s;
            l.on_beacon(Instant(0), 2, &b);
        }
        let good = l.get(2).unwrap().link_cost();
        l.heard(Instant(0), 3, &[]);
        for s in 0..40 {
            b.seq = s * 2;
            l.on_beacon(Instant(0), 3, &b);
        }
        let lossy = l.get(3).unwrap().link_cost();
        assert!(lossy > good + 8, "{good} vs {lossy}");
        b.boot_epoch = 2;
        assert!(l.on_beacon(Instant(0), 3, &b));
    }

    #[test]
    fn the_default_route_table_holds_a_300_node_string() {
        // The shallowest relay of a 300-node string (9 km) learns a route to every node
        // below it (all through its one child); none may be evicted.
        for capacity in [
            crate::NodeConfig::new(1).route_capacity,
            crate::GatewayConfig::default().route_capacity,
        ] {
            let mut t = RouteTable::new(capacity);
            for origin in 2..=301u16 {
                t.learn(origin, 2, Instant(u64::from(origin)));
            }
            assert_eq!(t.len(), 300, "capacity {capacity}");
            assert!((2..=301u16).all(|o| t.next_hop(o) == Some(2)));
        }
    }
}
