//! The string node's protocol machine: its state, frame intake and dispatch, hop-by-hop ARQ,
//! bounded priority queues with per-origin fairness, transmit selection and timers. What a
//! node does as a relay (other origins' frames, up and down) lives in [`crate::relay`], what
//! it does as an origin (own batches, the resend ring, parameter sets and commands for it) in
//! [`crate::origin`], parent selection and repair in [`crate::routing`].

use crate::linkauth::{self, LinkAuth, LinkKeys};
use crate::links::{LinkTiming, Links, RouteTable, INFINITE_RANK};
use crate::origin::{CommandMemo, ParamMemo};
use crate::queue::{Class, Dest, Queued, Queues};
use crate::relay::upward_origin;
use crate::ring::Ring;
use crate::stats::NodeStats;
use crate::wire;
use crate::{DropReason, Duration, Instant, NodeConfig, NodeEvent, Transmit};
use borelink_auth::{DOWN, E2E_TAG_LEN, UP};
use borelink_proto::{Beacon, Message, NodeId, NodeStatus, MAX_FRAME_LEN, MAX_SAMPLES_PER_BATCH};
use std::collections::VecDeque;

/// A frame taken back from failing next hops more often than this is dropped.
pub const MAX_REROUTES: u8 = 3;

/// A periodic status due while the uplink is saturated waits at most this many further
/// `status_interval`s (so one still goes up every 3 intervals under sustained overload).
pub const MAX_STATUS_DEFERRALS: u8 = 2;
/// Bound on queued events (oldest dropped first if the driver never polls).
const MAX_EVENTS: usize = 4096;

/// A string node's protocol machine. See the crate docs for the driving contract.
pub struct Node {
    pub(crate) config: NodeConfig,
    pub(crate) boot_epoch: u32,
    pub(crate) started: Instant,
    pub(crate) links: Links,
    pub(crate) up: Queues,
    pub(crate) down: Queues,
    pub(crate) ring: Ring,
    pub(crate) routes: RouteTable,
    pub(crate) parent: Option<NodeId>,
    pub(crate) backup: Option<NodeId>,
    pub(crate) rank: u16,
    pub(crate) hops: u8,
    pub(crate) hold_down_until: Option<Instant>,
    /// A candidate better than the current parent by more than the switch threshold, and
    /// since when it has been so without a break (`routing`: the switch waits for it to
    /// stay better for the dwell time).
    pub(crate) better_parent: Option<(NodeId, Instant)>,
    /// The route sequence number learned from the parent (`Beacon::route_seq`), and when it
    /// last changed.
    pub(crate) route_seq: Option<(u16, Instant)>,
    /// The number a route died at (the parent poisoned it, or we orphaned): until a parent
    /// is found, only candidates advertising a newer number qualify (they have heard the
    /// gateway since; the others may sit on the same cut-off piece of string).
    pub(crate) stale_route_seq: Option<u16>,
    pub(crate) rank_before_loss: u16,
    pub(crate) beacon_seq: u16,
    pub(crate) next_beacon: Instant,
    pub(crate) beacon_pending: bool,
    pub(crate) last_beacon_rank: u16,
    pub(crate) next_status: Instant,
    /// Periodic statuses skipped in a row because the uplink was saturated.
    pub(crate) status_deferrals: u8,
    /// When the ring last lost samples (early status only at the start of an episode).
    pub(crate) last_loss_at: Option<Instant>,
    pub(crate) next_maintenance: Instant,
    pub(crate) status_template: Option<NodeStatus>,
    pub(crate) params: VecDeque<ParamMemo>,
    pub(crate) commands: VecDeque<CommandMemo>,
    pub(crate) events: VecDeque<NodeEvent>,
    pub(crate) stats: NodeStats,
    /// `[auth]`: the link layer's seal and open (`None`: frames as without auth).
    pub(crate) link_auth: Option<LinkAuth>,
}

impl Node {
    /// A node that just booted with `boot_epoch` (persisted and incremented by the owner on
    /// every start). It knows no neighbours yet and joins by listening to beacons.
    pub fn new(config: NodeConfig, boot_epoch: u32, now: Instant) -> Self {
        let timing = LinkTiming::from_bit_rate(config.link_bit_rate_bps, max_frame_bytes());
        let max_batch = config.max_batch_samples.clamp(1, MAX_SAMPLES_PER_BATCH);
        let link_auth = config.auth.as_ref().map(|a| {
            LinkAuth::new(
                config.id,
                boot_epoch,
                LinkKeys {
                    send: a.keys.link.clone(),
                    also_accept: a.also_accept.as_ref().map(|k| k.link.clone()),
                },
                config.neighbor_capacity.saturating_mul(2),
                linkauth::stale_after(config.beacon_interval),
            )
        });
        Node {
            link_auth,
            links: Links::new(config.id, boot_epoch, timing, config.neighbor_capacity),
            up: Queues::new(
                config.effective_uplink_bytes(max_frame_bytes()),
                max_frame_bytes(),
            ),
            down: Queues::new(config.downlink_queue_bytes, max_frame_bytes()),
            ring: {
                let mut ring = Ring::new(
                    config.ring_capacity_samples,
                    max_batch,
                    config.e2e_resend_timeout,
                );
                ring.set_timestamp_tolerance(u64::from(config.timestamp_tolerance_ms));
                ring
            },
            routes: RouteTable::new(config.route_capacity),
            parent: None,
            backup: None,
            rank: INFINITE_RANK,
            hops: u8::MAX,
            hold_down_until: None,
            better_parent: None,
            route_seq: None,
            stale_route_seq: None,
            rank_before_loss: INFINITE_RANK,
            beacon_seq: 0,
            next_beacon: now + config.beacon_interval,
            beacon_pending: false,
            last_beacon_rank: INFINITE_RANK,
            next_status: now + jitter(config.status_interval, config.id, 0),
            status_deferrals: 0,
            last_loss_at: None,
            next_maintenance: now + maintenance_tick(&config),
            status_template: None,
            params: VecDeque::new(),
            commands: VecDeque::new(),
            events: VecDeque::new(),
            stats: NodeStats::default(),
            started: now,
            boot_epoch,
            config,
        }
    }

    pub fn config(&self) -> &NodeConfig {
        &self.config
    }

    pub fn boot_epoch(&self) -> u32 {
        self.boot_epoch
    }

    /// A frame heard on the medium (datagram form, framing included).
    pub fn handle_frame(&mut self, now: Instant, bytes: &[u8]) {
        let (opened, e2e) = match linkauth::receive(self.link_auth.as_mut(), now, bytes) {
            Ok(r) => r,
            Err(reason) => {
                if let Some(reason) = reason {
                    self.drop_counted(reason);
                }
                return;
            }
        };
        let bytes = &opened[..];
        let me = self.config.id;
        // A unicast frame for another node only tells us its sender is alive: check the
        // header alone and never parse the message (most receptions are overheard).
        let header = match wire::peek(bytes, me) {
            Ok(wire::Peek::Header(h)) => h,
            Ok(wire::Peek::SamplesForMe {
                header,
                origin,
                body,
            }) => {
                // The relay's fast path: forward the batch's bytes without decoding its
                // samples (the gateway does; `wire::Peek`).
                self.stats.frames_received += 1;
                self.heard(now, header.sender);
                if !self.links.on_unicast(now, header.sender, header.link_seq) {
                    self.stats.dropped.add(DropReason::Duplicate);
                    return;
                }
                let mut body = body;
                // `[auth]`: the origin's end-to-end tag travels on with the message.
                if let Some(t) = e2e {
                    body.extend_from_slice(&t);
                }
                self.relay_up(now, header.sender, origin, Class::Samples, None, body);
                return;
            }
            Err(_) => {
                self.drop_counted(DropReason::Corrupt);
                return;
            }
        };
        if header.sender == me {
            return;
        }
        if wire::overheard(&header, me) {
            self.stats.frames_received += 1;
            self.heard(now, header.sender);
            return;
        }
        // Frames for this node keep their message bytes: what is relayed goes on without
        // being encoded again.
        let decoded = if header.receiver.is_some() {
            wire::decode_with_body(bytes)
        } else {
            wire::decode(bytes).map(|f| (f, Vec::new()))
        };
        let (frame, body) = match decoded {
            Ok(f) => f,
            Err(_) => {
                self.drop_counted(DropReason::Corrupt);
                return;
            }
        };
        self.stats.frames_received += 1;
        self.heard(now, frame.sender);
        match (frame.receiver, frame.message) {
            (None, Message::Beacon(b)) => self.on_beacon(now, frame.sender, &b),
            (Some(r), Message::LinkAck(ack)) if r == me => {
                let _ = self.links.on_ack(now, frame.sender, ack);
            }
            (Some(r), msg) if r == me => {
                if !self.links.on_unicast(now, frame.sender, frame.link_seq) {
                    self.stats.dropped.add(DropReason::Duplicate);
                    return;
                }
                self.dispatch(now, frame.sender, msg, body, e2e);
            }
            _ => {}
        }
    }

    /// `sender` was heard on the medium: refresh its link (evictions are requeued).
    pub(crate) fn heard(&mut self, now: Instant, sender: NodeId) {
        // Parent and backup are never evicted (no allocation: this runs for every frame).
        let mut protect = [0; 2];
        let mut n = 0;
        for id in self.parent.iter().chain(self.backup.iter()) {
            protect[n] = *id;
            n += 1;
        }
        let evicted = self.links.heard(now, sender, &protect[..n]);
        for item in evicted {
            self.requeue(item);
        }
    }

    /// Act on a message addressed to this node; `body` is its encoding (relayed as is).
    fn dispatch(
        &mut self,
        now: Instant,
        from: NodeId,
        msg: Message,
        mut body: Vec<u8>,
        e2e: Option<[u8; E2E_TAG_LEN]>,
    ) {
        let me = self.config.id;
        if let Some(auth) = &self.config.auth {
            let for_me = match &msg {
                Message::Params(s) => s.body.target == me,
                Message::Command(c) => c.body.target == me,
                Message::EndToEndAck(a) => a.origin == me,
                _ => false,
            };
            if for_me {
                // Sent by the gateway to this node: its tag must verify under this node's
                // own key (or, during a changeover, the other generation's).
                let tag = e2e.unwrap_or_default();
                let ok = auth.keys.e2e.verify(DOWN, &body, &tag)
                    || auth
                        .also_accept
                        .as_ref()
                        .is_some_and(|k| k.e2e.verify(DOWN, &body, &tag));
                if !ok {
                    self.drop_counted(DropReason::BadE2eTag);
                    return;
                }
            } else if let Some(t) = e2e {
                // Relayed: the tag travels on with the message.
                body.extend_from_slice(&t);
            }
        }
        match msg {
            Message::Samples(_)
            | Message::Status(_)
            | Message::ParamAck(_)
            | Message::CommandAck(_) => {
                let origin = upward_origin(&msg).unwrap_or(from);
                let class = Class::of(&msg);
                self.relay_up(now, from, origin, class, Some(msg), body);
            }
            Message::Params(set) => {
                if set.body.target == me {
                    self.on_params(set);
                } else {
                    let target = set.body.target;
                    self.forward_down(from, Message::Params(set), body, target);
                }
            }
            Message::Command(cmd) => {
                if cmd.body.target == me {
                    self.on_command(cmd);
                } else {
                    let target = cmd.body.target;
                    self.forward_down(from, Message::Command(cmd), body, target);
                }
            }
            Message::EndToEndAck(ack) => {
                if ack.origin == me {
                    let before = self.ring.fast_resends;
                    let ghosts_before = self.ring.ghosts_proven_lost;
                    self.ring.on_ack(now, &ack);
                    self.stats.e2e_resends += self.ring.fast_resends - before;
                    if self.ring.ghosts_proven_lost > ghosts_before {
                        self.status_soon(now);
                    }
                } else {
                    let target = ack.origin;
                    self.forward_down(from, Message::EndToEndAck(ack), body, target);
                }
            }
            Message::Beacon(_) | Message::LinkAck(_) => {}
        }
    }

    /// Queue `msg`; drops (this frame or evicted ones) are counted.
    pub(crate) fn enqueue(&mut self, msg: Message, origin: NodeId, dest: Dest, reroutes: u8) {
        let Ok(mut body) = wire::encode_message(&msg) else {
            self.drop_counted(DropReason::Oversize);
            return;
        };
        if origin == self.config.id {
            self.tag_own(&mut body);
        }
        let class = Class::of(&msg);
        self.enqueue_body(Some(msg), class, body, origin, dest, reroutes);
    }

    /// `[auth]`: append this node's end-to-end tag to the bytes of a message it originates.
    pub(crate) fn tag_own(&self, body: &mut Vec<u8>) {
        if let Some(auth) = &self.config.auth {
            let tag = auth.keys.e2e.tag(UP, body);
            body.extend_from_slice(&tag);
        }
    }

    /// Queue a message of `class` whose encoding `body` is already known (a frame being
    /// relayed; `msg` is `None` when it was not decoded).
    pub(crate) fn enqueue_body(
        &mut self,
        msg: Option<Message>,
        class: Class,
        body: Vec<u8>,
        origin: NodeId,
        dest: Dest,
        reroutes: u8,
    ) {
        let Some(size) = frame_size(self.config.id, &body) else {
            self.drop_counted(DropReason::Oversize);
            return;
        };
        let item = Queued {
            msg,
            body,
            class,
            origin,
            dest,
            size,
            reroutes,
        };
        self.push_item(item, false);
    }

    fn push_item(&mut self, item: Queued, front: bool) {
        let q = match item.dest {
            Dest::Up => &mut self.up,
            Dest::Down(_) => &mut self.down,
        };
        let dropped = q.push(item, front);
        for d in dropped {
            self.drop_item(d, DropReason::QueueFull);
        }
    }

    /// A frame taken back from a next hop that failed or was evicted: try again.
    pub(crate) fn requeue(&mut self, mut item: Queued) {
        item.reroutes = item.reroutes.saturating_add(1);
        if item.reroutes > MAX_REROUTES {
            self.drop_item(item, DropReason::RetriesExhausted);
            return;
        }
        self.push_item(item, true);
    }

    pub(crate) fn drop_item(&mut self, item: Queued, reason: DropReason) {
        if let Some(Message::Samples(b)) = &item.msg {
            if b.origin == self.config.id {
                // Still in the resend ring: it will go again, nothing is lost.
                self.ring.unsend(b.sensor, b.first_seq);
            }
        }
        self.drop_counted(reason);
    }

    pub(crate) fn drop_counted(&mut self, reason: DropReason) {
        self.stats.dropped.add(reason);
        self.push_event(NodeEvent::FrameDropped { reason });
    }

    pub(crate) fn push_event(&mut self, ev: NodeEvent) {
        if self.events.len() >= MAX_EVENTS {
            self.events.pop_front();
        }
        self.events.push_back(ev);
    }

    /// Called when `now >= poll_timeout()`.
    pub fn handle_timeout(&mut self, now: Instant) {
        for (peer, items) in self.links.on_timeout(now, self.config.max_link_retries) {
            let was_parent = Some(peer) == self.parent;
            for item in items {
                match item.dest {
                    Dest::Up => self.requeue(item),
                    Dest::Down(_) => self.drop_item(item, DropReason::RetriesExhausted),
                }
            }
            if was_parent {
                self.parent_failed(now, peer);
            } else {
                self.routes.remove_via(peer);
            }
        }
        if let Some(p) = self.parent {
            if self.parent_unresponsive(p) {
                self.parent_failed(now, p);
            }
        }
        if now >= self.next_beacon {
            if self.parent.is_some() {
                self.beacon_pending = true;
            }
            self.beacon_seq = self.beacon_seq.wrapping_add(1);
            self.next_beacon =
                now + jitter(self.config.beacon_interval, self.config.id, self.beacon_seq);
        }
        if now >= self.next_status {
            self.periodic_status(now);
        }
        if self.ring.next_deadline().is_some_and(|t| t <= now) {
            let resent = self.ring.on_timeout(now);
            self.stats.e2e_resends += resent as u64;
        }
        if now >= self.next_maintenance {
            self.maintain(now);
            self.next_maintenance = now + maintenance_tick(&self.config);
        }
    }

    /// A periodic status is due (the timer, or the owner's `submit_status`): queued, unless
    /// the uplink is saturated and fewer than [`MAX_STATUS_DEFERRALS`] were skipped in a row.
    pub(crate) fn periodic_status(&mut self, now: Instant) {
        if self.uplink_congested() && self.status_deferrals < MAX_STATUS_DEFERRALS {
            self.status_deferrals += 1;
        } else {
            self.queue_status(now);
            self.status_deferrals = 0;
        }
        self.next_status = now + self.config.status_interval;
    }

    /// Whether the path up is saturated: own batches wait for the congestion window, or the
    /// uplink queue holds more than a third of its air-time bound. The periodic status then
    /// waits (up to [`MAX_STATUS_DEFERRALS`] intervals): the batches' `retained_span`
    /// carries the loss news meanwhile, and the status's air time goes to samples.
    fn uplink_congested(&self) -> bool {
        let bound = self.config.effective_uplink_bytes(max_frame_bytes());
        self.ring.window_limited() || self.up.bytes() * 3 > bound
    }

    /// The parent has not been heard at all since a frame now retried more than half the
    /// allowed times was first sent: repair early instead of exhausting every retry.
    fn parent_unresponsive(&self, parent: NodeId) -> bool {
        let Some(p) = self.links.get(parent) else {
            return false;
        };
        let half = (self.config.max_link_retries / 2).max(1);
        p.tx.in_flight()
            .any(|f| f.transmissions > half && p.last_heard < f.first_sent)
    }

    /// The next frame to transmit, if any; call whenever the transmitter is free.
    pub fn poll_transmit(&mut self, now: Instant) -> Option<Transmit> {
        let mut bytes = self.next_frame(now)?;
        if let Some(a) = self.link_auth.as_mut() {
            bytes = a.seal(&bytes)?;
        }
        self.stats.frames_sent += 1;
        self.stats.bytes_sent += bytes.len() as u64;
        Some(Transmit { bytes })
    }

    fn next_frame(&mut self, now: Instant) -> Option<Vec<u8>> {
        let stats = &mut self.stats;
        if let Some(b) =
            (self.links).poll_urgent(now, &mut stats.acks_sent, &mut stats.retransmissions)
        {
            return Some(b);
        }
        if self.beacon_pending {
            self.beacon_pending = false;
            if let Some(b) = self.beacon_frame() {
                self.stats.beacons_sent += 1;
                return Some(b);
            }
        }
        // Bounded: every iteration removes one item from a queue.
        for _ in 0..64 {
            let Some(item) = self.pop_next(now) else {
                break;
            };
            let hop = match item.dest {
                Dest::Up => self.parent,
                Dest::Down(t) => self.next_hop_down(t),
            };
            let Some(hop) = hop else {
                match item.dest {
                    Dest::Up => self.push_item(item, true),
                    Dest::Down(_) => self.drop_item(item, DropReason::NoRoute),
                }
                if self.parent.is_none() {
                    break;
                }
                continue;
            };
            if !self.links.can_send(hop) {
                self.push_item(item, true);
                break;
            }
            match self.links.send_new(now, hop, item) {
                Ok(bytes) => return Some(bytes),
                Err(item) => self.drop_item(*item, DropReason::Oversize),
            }
        }
        if let Some(b) = self.links.poll_owed_ack() {
            self.stats.acks_sent += 1;
            return Some(b);
        }
        None
    }

    /// Pick the next queued frame whose next hop can take it: upward control and status,
    /// then downward control, then upward samples (own samples pulled from the ring as a
    /// DRR flow of their own).
    fn pop_next(&mut self, now: Instant) -> Option<Queued> {
        let up_ok = self.parent.is_some_and(|p| self.links.can_send(p));
        if up_ok {
            if let Some(item) = self.up.pop(|_| true, false) {
                return Some(item);
            }
        }
        let links = &self.links;
        let routes = &self.routes;
        let parent = self.parent;
        let down_ok = |q: &Queued| match q.dest {
            Dest::Down(t) => routes
                .next_hop(t)
                .or_else(|| links.get(t).map(|p| p.id))
                .filter(|h| Some(*h) != parent)
                .is_none_or(|h| links.can_send(h)),
            Dest::Up => false,
        };
        if let Some(item) = self.down.pop(down_ok, false) {
            return Some(item);
        }
        if !up_ok {
            return None;
        }
        let me = self.config.id;
        // Keep two own frames queued so the own flow never loses its DRR turn; the rest
        // waits in the ring, where it can still be merged into larger batches.
        while self.up.flow_len(me) < 2 && self.ring.has_unsent() {
            let Some(batch) = self.ring.take_next(now) else {
                break;
            };
            if !self.enqueue_own(batch) {
                break;
            }
        }
        self.up.pop(|_| true, true)
    }

    fn beacon_frame(&mut self) -> Option<Vec<u8>> {
        self.last_beacon_rank = self.rank;
        let b = Beacon {
            rank: self.rank,
            hops: self.hops,
            parent: self.parent,
            seq: self.beacon_seq,
            boot_epoch: self.boot_epoch,
            route_seq: self.route_seq.map_or(0, |(seq, _)| seq),
        };
        wire::encode(&wire::frame(self.config.id, None, 0, Message::Beacon(b))).ok()
    }

    /// When `handle_timeout` must next be called.
    pub fn poll_timeout(&self) -> Option<Instant> {
        [
            self.links.next_timeout(),
            Some(self.next_beacon),
            Some(self.next_status),
            Some(self.next_maintenance),
            self.ring.next_deadline(),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    pub fn poll_event(&mut self) -> Option<NodeEvent> {
        self.events.pop_front()
    }
}

/// A large realistic frame ([`crate::config::LARGE_FRAME_BYTES`]): the DRR quantum and the
/// link timers are sized for it.
pub(crate) fn max_frame_bytes() -> usize {
    crate::config::LARGE_FRAME_BYTES.min(MAX_FRAME_LEN)
}

/// Size on the medium of a unicast frame from `me` carrying the message encoded as `body`
/// (largest link sequence number), `None` if too large.
pub(crate) fn frame_size(me: NodeId, body: &[u8]) -> Option<usize> {
    wire::encoded_len_with_body(me, Some(me), u16::MAX, body).ok()
}

/// `msg` encoded once, with the size of a unicast frame carrying it.
pub(crate) fn encode_queued(me: NodeId, msg: &Message) -> Option<(Vec<u8>, usize)> {
    let body = wire::encode_message(msg).ok()?;
    let size = frame_size(me, &body)?;
    Some((body, size))
}

/// `base` scaled by a deterministic factor in [0.75, 1.25) (no RNG in the machine).
pub(crate) fn jitter(base: Duration, id: NodeId, seq: u16) -> Duration {
    let mut x = (u64::from(id) << 16 | u64::from(seq)).wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    let permille = 750 + (x % 500);
    base * permille as u32 / 1000
}

fn maintenance_tick(c: &NodeConfig) -> Duration {
    (c.parent_timeout / 4).max(Duration::from_millis(100))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::origin::merge_cap;
    use borelink_proto::SampleBatch;

    fn batch(first_seq: u32, n: usize) -> SampleBatch {
        crate::ring::tests::batch(0, first_seq, n)
    }

    #[test]
    fn merging_stops_at_a_large_frame_of_the_samples_actual_density() {
        // Still samples (~2.3 B): a large frame holds about 300.
        assert!(
            (280..=320).contains(&merge_cap(50, 32 + 115)),
            "{}",
            merge_cap(50, 147)
        );
        // Vibrating samples (~12.7 B): about 58.
        assert!((50..=65).contains(&merge_cap(50, 32 + 635)));
        // Degenerate sizes never give zero.
        assert_eq!(merge_cap(1, 100_000), 1);
        assert!(merge_cap(10, 0) >= 10);
    }

    #[test]
    fn a_saturated_uplink_defers_the_periodic_status_at_most_twice() {
        let mut c = NodeConfig::new(4);
        c.status_interval = Duration::from_secs(10);
        let t0 = Instant::ZERO;
        let mut n = Node::new(c, 1, t0);
        // Takes the queued statuses out (a newer own status replaces a queued one).
        let statuses = |n: &mut Node| n.up.remove_where(|q| q.class == Class::Status).len();
        // Idle uplink: every periodic status is queued.
        n.periodic_status(t0);
        assert_eq!(statuses(&mut n), 1);
        // No parent, so relayed frames pile up: more than a third of the bound.
        let bound = n.config.effective_uplink_bytes(max_frame_bytes());
        let mut origin = 100;
        while n.up.bytes() * 3 <= bound {
            let b = crate::ring::tests::batch(0, 0, 200);
            let msg = Message::Samples(borelink_proto::CompactBatch::standalone(&b));
            n.enqueue(msg, origin, Dest::Up, 0);
            origin += 1;
            assert!(origin < 1000, "the queue never filled");
        }
        let mut queued = Vec::new();
        for k in 1..=6u64 {
            n.periodic_status(t0 + Duration::from_secs(10 * k));
            queued.push(statuses(&mut n) == 1);
            assert_eq!(n.next_status, t0 + Duration::from_secs(10 * k + 10));
        }
        assert_eq!(queued, [false, false, true, false, false, true]);
    }

    #[test]
    fn ring_losses_pull_the_status_forward_only_at_the_start_of_an_episode() {
        let mut c = NodeConfig::new(4);
        c.ring_capacity_samples = 20;
        c.status_interval = Duration::from_secs(10);
        c.e2e_resend_timeout = Duration::from_secs(8);
        let t0 = Instant::ZERO;
        let mut n = Node::new(c, 1, t0);
        n.next_status = t0 + Duration::from_secs(10);
        // Fill the ring (no parent: nothing leaves), then overflow it.
        n.submit_samples(t0, batch(0, 10));
        n.submit_samples(t0, batch(10, 10));
        assert_eq!(n.next_status, t0 + Duration::from_secs(10));
        let t1 = t0 + Duration::from_secs(1);
        n.submit_samples(t1, batch(20, 10));
        assert_eq!(n.next_status, t1 + Duration::from_secs(2), "early report");
        // The losses go on: no earlier report than the periodic one.
        n.next_status = t1 + Duration::from_secs(10);
        for i in 0..8u32 {
            let t = t1 + Duration::from_secs(u64::from(i) + 1);
            n.submit_samples(t, batch(30 + 10 * i, 10));
        }
        assert_eq!(n.next_status, t1 + Duration::from_secs(10));
        // Quiet for a whole status interval: the next loss starts a new episode.
        let t2 = t1 + Duration::from_secs(8 + 10);
        n.next_status = t2 + Duration::from_secs(5);
        n.submit_samples(t2, batch(110, 10));
        assert_eq!(n.next_status, t2 + Duration::from_secs(2));
    }

    #[test]
    fn a_relay_forwards_samples_bytes_without_decoding_the_samples() {
        use borelink_proto::Beacon;
        let t0 = Instant::ZERO;
        let mut relay = Node::new(NodeConfig::new(1), 1, t0);
        let beacon = Beacon {
            rank: 0,
            hops: 0,
            parent: None,
            seq: 0,
            boot_epoch: 1,
            route_seq: 0,
        };
        let b = wire::encode(&wire::frame(0, None, 0, Message::Beacon(beacon))).unwrap();
        relay.handle_frame(t0, &b);
        assert_eq!(relay.parent(), Some(0));
        // A batch from node 2 whose sample bytes are not a valid coding (behind a valid
        // CRC): a relay never looks at them, it forwards the bytes as they came.
        let mut b2 = batch(0, 10);
        b2.origin = 2;
        let mut body = wire::encode_message(&Message::Samples(
            borelink_proto::CompactBatch::standalone(&b2),
        ))
        .unwrap();
        let n = body.len();
        for x in &mut body[n - 8..] {
            *x = 0xEE;
        }
        let frame = wire::encode_with_body(2, Some(1), 40, &body).unwrap();
        assert!(
            wire::decode(&frame).is_err(),
            "the samples really are malformed"
        );
        relay.handle_frame(t0, &frame);
        let mut forwarded = None;
        for _ in 0..16 {
            let Some(t) = relay.poll_transmit(t0) else {
                break;
            };
            if let Ok(wire::Peek::SamplesForMe { origin, body, .. }) = wire::peek(&t.bytes, 0) {
                forwarded = Some((origin, body));
            }
        }
        assert_eq!(forwarded, Some((2, body)));
        assert_eq!(relay.stats().frames_forwarded_up, 1);
        assert_eq!(relay.stats().dropped.corrupt, 0);
    }
}
