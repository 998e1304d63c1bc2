//! The surface gateway's protocol machine: rank-0 beacons, deduplication by
//! (origin, boot epoch, sensor, seq), per-origin gap tracking and in-order delivery
//! ([`crate::stream`]), end-to-end acks under an air-time budget, downward routes learned
//! from upward traffic, and downlink deliveries (parameter pushes and node commands) with
//! retries until acknowledged or failed ([`crate::push`], one tracker for both kinds).

use crate::linkauth::{self, LinkAuth, LinkKeys};
use crate::links::{LinkTiming, Links, RouteTable};
use crate::node::{encode_queued, jitter, max_frame_bytes};
use crate::push::{Downlink, Pushes};
use crate::queue::{Class, Dest, Queued, Queues};
use crate::stats::GatewayStats;
use crate::stream::{Stream, StreamInfo, StreamMeta, StreamOut};
use crate::wire;
use crate::{
    CommandId, CommandState, DownlinkState, DropReason, Duration, GatewayConfig, GatewayEvent,
    Instant, LostSamples, PushId, PushState, Transmit,
};
use borelink_auth::{DOWN, E2E_TAG_LEN, UP};
use borelink_proto::{
    Beacon, CompactBatch, Message, NodeId, NodeStatus, ParamSet, ResolveError, SignedCommand,
    GATEWAY_ID, MAX_SAMPLES_PER_BATCH,
};
use std::collections::{BTreeMap, VecDeque};

const MAX_EVENTS: usize = 65_536;

#[derive(Clone, Debug)]
struct OriginInfo {
    boot_epoch: u32,
    last_heard: Instant,
    /// Latest `next_seq` per sensor from the origin's status (closes an epoch precisely).
    next_seq: BTreeMap<u8, u32>,
    /// `[auth]`: `uptime_s` of the last status accepted in this epoch (an older one is a
    /// replay, refused).
    last_uptime_s: Option<u32>,
}

/// The gateway's protocol machine. See the crate docs for the driving contract.
pub struct Gateway {
    config: GatewayConfig,
    links: Links,
    routes: RouteTable,
    down: Queues,
    origins: BTreeMap<NodeId, OriginInfo>,
    streams: BTreeMap<(NodeId, u8), Stream>,
    pushes: Pushes<ParamSet>,
    commands: Pushes<SignedCommand>,
    beacon_seq: u16,
    next_beacon: Instant,
    beacon_pending: bool,
    ack_tokens: f64,
    tokens_at: Instant,
    next_ack_check: Option<Instant>,
    events: VecDeque<GatewayEvent>,
    stats: GatewayStats,
    /// `[auth]`: the link layer's seal and open (`None`: frames as without auth).
    link_auth: Option<LinkAuth>,
}

impl Gateway {
    pub fn new(config: GatewayConfig, now: Instant) -> Self {
        let timing = LinkTiming::from_bit_rate(config.link_bit_rate_bps, max_frame_bytes());
        let link_auth = config.auth.as_ref().map(|a| {
            LinkAuth::new(
                GATEWAY_ID,
                config.boot_epoch,
                LinkKeys {
                    send: a.master.link_key(),
                    also_accept: a.also_accept.as_ref().map(|m| m.link_key()),
                },
                config.neighbor_capacity.saturating_mul(2),
                linkauth::stale_after(config.beacon_interval),
            )
        });
        Gateway {
            link_auth,
            links: Links::new(
                GATEWAY_ID,
                config.boot_epoch,
                timing,
                config.neighbor_capacity,
            ),
            routes: RouteTable::new(config.route_capacity),
            down: Queues::new(config.downlink_queue_bytes, max_frame_bytes()),
            origins: BTreeMap::new(),
            streams: BTreeMap::new(),
            pushes: Pushes::new(config.push_capacity, config.push_retry_interval),
            commands: Pushes::new(config.push_capacity, config.push_retry_interval),
            beacon_seq: 0,
            next_beacon: now + jitter(config.beacon_interval, GATEWAY_ID, 0),
            beacon_pending: true,
            ack_tokens: 256.0,
            tokens_at: now,
            next_ack_check: None,
            events: VecDeque::new(),
            stats: GatewayStats::default(),
            config,
        }
    }

    pub fn config(&self) -> &GatewayConfig {
        &self.config
    }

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
        // Overheard unicast between nodes: the header (sender alive) is all we use.
        let header = match wire::decode_header(bytes) {
            Ok(h) => h,
            Err(_) => {
                self.drop_counted(DropReason::Corrupt);
                return;
            }
        };
        if header.sender == GATEWAY_ID {
            return;
        }
        if wire::overheard(&header, GATEWAY_ID) {
            self.stats.frames_received += 1;
            for item in self.links.heard(now, header.sender, &[]) {
                self.push_down(item);
            }
            return;
        }
        let decoded = if self.config.auth.is_some() {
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
        if frame.sender == GATEWAY_ID {
            return;
        }
        self.stats.frames_received += 1;
        for item in self.links.heard(now, frame.sender, &[]) {
            self.push_down(item);
        }
        match (frame.receiver, frame.message) {
            (None, Message::Beacon(b)) => {
                self.links.on_beacon(now, frame.sender, &b);
            }
            (Some(GATEWAY_ID), Message::LinkAck(ack)) => {
                let _ = self.links.on_ack(now, frame.sender, ack);
            }
            (Some(GATEWAY_ID), msg) => {
                let authentic = self.e2e_authentic(&msg, &body, e2e);
                // A message of its link sender's own that fails end to end is a forgery
                // under that sender's id (an insider with the string key): it must not
                // take the real sender's link sequence numbers in the duplicate filter
                // (the real frames would be dropped as duplicates). A relayed one may come
                // from a genuine relay and is taken off its link as usual.
                if !authentic && crate::relay::upward_origin(&msg) == Some(frame.sender) {
                    self.drop_counted(DropReason::BadE2eTag);
                    return;
                }
                if !self.links.on_unicast(now, frame.sender, frame.link_seq) {
                    self.stats.dropped.add(DropReason::Duplicate);
                    return;
                }
                if !authentic {
                    self.drop_counted(DropReason::BadE2eTag);
                    return;
                }
                self.dispatch(now, frame.sender, msg);
            }
            _ => {}
        }
    }

    /// `[auth]`: does the message's end-to-end tag verify under the key of the origin it
    /// claims (or, during a changeover, the other master's)? Always `true` without auth.
    fn e2e_authentic(&self, msg: &Message, body: &[u8], tag: Option<[u8; E2E_TAG_LEN]>) -> bool {
        let Some(auth) = &self.config.auth else {
            return true;
        };
        let Some(origin) = crate::relay::upward_origin(msg) else {
            return false;
        };
        let tag = tag.unwrap_or_default();
        auth.master.e2e_key(origin).verify(UP, body, &tag)
            || auth
                .also_accept
                .as_ref()
                .is_some_and(|m| m.e2e_key(origin).verify(UP, body, &tag))
    }

    /// `msg` for node `target`, encoded once with (under `[auth]`) the gateway's end-to-end
    /// tag under `target`'s key, and the size of a frame carrying it.
    fn downlink_queued(&self, target: NodeId, msg: &Message) -> Option<(Vec<u8>, usize)> {
        let (mut body, size) = encode_queued(GATEWAY_ID, msg)?;
        let Some(auth) = &self.config.auth else {
            return Some((body, size));
        };
        let tag = auth.master.e2e_key(target).tag(DOWN, &body);
        body.extend_from_slice(&tag);
        let size = crate::node::frame_size(GATEWAY_ID, &body)?;
        Some((body, size))
    }

    fn dispatch(&mut self, now: Instant, from: NodeId, msg: Message) {
        let origin = match &msg {
            Message::Samples(b) => b.origin,
            Message::Status(s) => s.node,
            Message::ParamAck(a) => a.node,
            Message::CommandAck(a) => a.node,
            _ => return,
        };
        self.routes.learn(origin, from, now);
        if from != origin {
            self.routes.learn(from, from, now);
        }
        self.pushes.node_heard(origin, now);
        self.commands.node_heard(origin, now);
        match msg {
            Message::Samples(b) => {
                if self.origin_epoch(now, b.origin, b.boot_epoch) {
                    self.on_samples(now, b);
                } else {
                    self.drop_counted(DropReason::Duplicate);
                }
            }
            Message::Status(s) => {
                if self.origin_epoch(now, s.node, s.boot_epoch) && self.status_is_newest(&s) {
                    self.on_status(s.clone());
                    self.push_event(GatewayEvent::Status(s));
                } else {
                    // A report from an epoch that has since ended: stale.
                    self.drop_counted(DropReason::Duplicate);
                }
            }
            Message::ParamAck(a) => match self.pushes.on_ack(&a) {
                Ok(Some((id, state))) => {
                    tracing::info!(push = id.0, node = a.node, outcome = ?a.outcome, "push acknowledged");
                    self.stats.pushes_acknowledged += 1;
                    self.push_event(GatewayEvent::PushUpdate { id, state });
                }
                Ok(None) => {}
                Err(id) => {
                    tracing::warn!(
                        push = id.0,
                        node = a.node,
                        version = a.version,
                        "parameter ack refused: its digest is not the signed set's"
                    );
                    self.drop_counted(DropReason::AckMismatch);
                }
            },
            Message::CommandAck(a) => {
                if let Ok(Some((id, state))) = self.commands.on_ack(&a) {
                    tracing::info!(
                        command = id.0,
                        node = a.node,
                        seq = a.seq,
                        outcome = a.outcome.as_str(),
                        "command acknowledged"
                    );
                    self.stats.commands_acknowledged += 1;
                    self.push_event(GatewayEvent::CommandUpdate { id, state });
                }
            }
            _ => {}
        }
    }

    /// `[auth]`: is `s` (of the origin's current epoch) not older than the last status
    /// accepted (by `uptime_s`, which only grows within an epoch)? Records it if so. A relay
    /// holding the string key could otherwise resend an authentic old report. Always `true`
    /// without auth (unchanged behaviour).
    fn status_is_newest(&mut self, s: &NodeStatus) -> bool {
        if self.config.auth.is_none() {
            return true;
        }
        let Some(o) = self.origins.get_mut(&s.node) else {
            return true;
        };
        if o.last_uptime_s.is_some_and(|u| s.uptime_s < u) {
            return false;
        }
        o.last_uptime_s = Some(s.uptime_s);
        true
    }

    /// Track the origin's boot epoch; `false` if `epoch` is older than the one known.
    fn origin_epoch(&mut self, now: Instant, origin: NodeId, epoch: u32) -> bool {
        let known = self.origins.get(&origin).map(|o| o.boot_epoch);
        match known {
            Some(e) if epoch < e => return false,
            Some(e) if epoch == e => {}
            _ => {
                if known.is_some() {
                    tracing::info!(
                        node = origin,
                        boot_epoch = epoch,
                        "origin restarted: closing old epoch"
                    );
                    self.close_epoch(origin);
                }
                self.push_event(GatewayEvent::NodeSeen {
                    node: origin,
                    boot_epoch: epoch,
                });
                self.origins.insert(
                    origin,
                    OriginInfo {
                        boot_epoch: epoch,
                        last_heard: now,
                        next_seq: BTreeMap::new(),
                        last_uptime_s: None,
                    },
                );
            }
        }
        if let Some(o) = self.origins.get_mut(&origin) {
            o.last_heard = now;
        }
        true
    }

    /// A new epoch of `origin` began: its old streams end; their holes are lost.
    fn close_epoch(&mut self, origin: NodeId) {
        let hints = self
            .origins
            .get(&origin)
            .map(|o| o.next_seq.clone())
            .unwrap_or_default();
        let keys: Vec<(NodeId, u8)> = self
            .streams
            .range((origin, 0)..=(origin, u8::MAX))
            .map(|(k, _)| *k)
            .collect();
        for key in keys {
            if let Some(mut s) = self.streams.remove(&key) {
                let mut out = Vec::new();
                s.close(hints.get(&key.1).copied().unwrap_or(0), &mut out);
                self.emit(&s.clone_meta(), out);
            }
        }
    }

    fn stream_mut(&mut self, now: Instant, origin: NodeId, sensor: u8, epoch: u32) -> &mut Stream {
        if !self.streams.contains_key(&(origin, sensor))
            && self.streams.len() >= self.config.stream_capacity
        {
            // Forget the stream of the origin heard least recently.
            let victim = self
                .streams
                .keys()
                .min_by_key(|(o, _)| self.origins.get(o).map_or(Instant::ZERO, |i| i.last_heard))
                .copied();
            if let Some(v) = victim {
                self.streams.remove(&v);
            }
        }
        let _ = now;
        self.streams
            .entry((origin, sensor))
            .or_insert_with(|| Stream::new(origin, sensor, epoch))
    }

    fn on_samples(&mut self, now: Instant, c: CompactBatch) {
        let cap = self
            .config
            .reorder_capacity_samples
            .max(MAX_SAMPLES_PER_BATCH);
        let interval = self.config.e2e_ack_interval;
        let s = self.stream_mut(now, c.origin, c.sensor, c.boot_epoch);
        let same_epoch = s.boot_epoch == c.boot_epoch;
        let held = same_epoch.then(|| s.context(c.context_gen)).flatten();
        let b = match c.resolve(held.as_ref()) {
            Ok(b) => b,
            Err(e) => {
                // Unacknowledged: the origin resends it, with its context.
                let reason = if e == ResolveError::NoContext {
                    DropReason::NoContext
                } else {
                    DropReason::Corrupt
                };
                tracing::debug!(origin = c.origin, sensor = c.sensor, first_seq = c.first_seq, error = %e, "batch not resolved");
                self.drop_counted(reason);
                return;
            }
        };
        let s = self.stream_mut(now, c.origin, c.sensor, c.boot_epoch);
        if let (true, Some(ctx)) = (same_epoch, c.context) {
            s.learn_context(c.context_gen, ctx);
        }
        let before = s.duplicates;
        let mut out = Vec::new();
        if s.boot_epoch == b.boot_epoch {
            if let Some(span) = b.retained_span {
                // The origin no longer holds anything below this: close those gaps now.
                let oldest = b.first_seq.saturating_sub(span);
                if oldest > s.next_expected() {
                    s.declare_gone(oldest, crate::LossReason::RingOverflow, &mut out);
                }
            }
        }
        s.on_batch(&b, cap, &mut out);
        let dups = s.duplicates - before;
        let at = ack_due_at(s, interval, now);
        let s = s.clone_meta();
        self.stats.duplicate_samples += dups;
        self.emit(&s, out);
        self.wake_acks(at);
    }

    fn wake_acks(&mut self, at: Option<Instant>) {
        if let Some(at) = at {
            self.next_ack_check = Some(self.next_ack_check.map_or(at, |n| n.min(at)));
        }
    }

    fn on_status(&mut self, st: NodeStatus) {
        if let Some(o) = self.origins.get_mut(&st.node) {
            for sensor in &st.sensors {
                o.next_seq.insert(sensor.sensor, sensor.next_seq);
            }
        }
        for sensor in &st.sensors {
            if let Some(s) = self.streams.get_mut(&(st.node, sensor.sensor)) {
                if s.boot_epoch == st.boot_epoch && sensor.oldest_retained_seq > s.next_expected() {
                    let mut out = Vec::new();
                    s.declare_gone(
                        sensor.oldest_retained_seq,
                        crate::LossReason::RingOverflow,
                        &mut out,
                    );
                    let meta = s.clone_meta();
                    self.emit(&meta, out);
                }
            }
        }
    }

    fn emit(&mut self, s: &StreamMeta, out: Vec<StreamOut>) {
        for o in out {
            match o {
                StreamOut::Delivered(b) => {
                    self.stats.samples_delivered += b.samples.0.len() as u64;
                    self.push_event(GatewayEvent::Delivered(b));
                }
                StreamOut::Lost {
                    first_seq,
                    count,
                    reason,
                } => {
                    self.stats.samples_lost.add(reason, u64::from(count));
                    self.push_event(GatewayEvent::SamplesLost(LostSamples {
                        origin: s.origin,
                        sensor: s.sensor,
                        boot_epoch: s.boot_epoch,
                        first_seq,
                        count,
                        reason,
                    }));
                }
            }
        }
    }

    /// Queue end-to-end acks for streams that need one, within the air-time budget.
    fn schedule_acks(&mut self, now: Instant) {
        let budget = f64::from(self.config.link_bit_rate_bps) / 8.0
            * f64::from(self.config.e2e_ack_budget_percent.max(1))
            / 100.0;
        let burst = (budget * 2.0).max(256.0);
        let dt = now.saturating_duration_since(self.tokens_at).as_secs_f64();
        self.ack_tokens = (self.ack_tokens + dt * budget).min(burst);
        self.tokens_at = now;
        let interval = self.config.e2e_ack_interval;
        let mut due: Vec<(Instant, (NodeId, u8))> = Vec::new();
        let mut next: Option<Instant> = None;
        for (k, s) in &self.streams {
            let Some(at) = ack_due_at(s, interval, now) else {
                continue;
            };
            if at <= now {
                due.push((s.last_ack_at.unwrap_or(Instant::ZERO), *k));
            } else {
                next = Some(next.map_or(at, |n: Instant| n.min(at)));
            }
        }
        due.sort();
        for (_, key) in due {
            let Some(s) = self.streams.get(&key) else {
                continue;
            };
            let ack = s.ack_for(self.config.ack_stored_only);
            let msg = Message::EndToEndAck(ack);
            let Some((body, size)) = self.downlink_queued(key.0, &msg) else {
                continue;
            };
            if self.ack_tokens < size as f64 {
                let wait = Duration::from_secs_f64((size as f64 - self.ack_tokens) / budget);
                let at = now + wait.max(Duration::from_millis(1));
                next = Some(next.map_or(at, |n| n.min(at)));
                break;
            }
            if self.routes.next_hop(key.0).is_none() && self.links.get(key.0).is_none() {
                continue;
            }
            self.ack_tokens -= size as f64;
            // The newest ack supersedes a queued older one for the same stream.
            let _ = self.down.remove_where(|q| {
                matches!(&q.msg, Some(Message::EndToEndAck(a)) if a.origin == key.0 && a.sensor == key.1)
            });
            self.push_down(Queued {
                msg: Some(msg),
                body,
                class: Class::Control,
                origin: GATEWAY_ID,
                dest: Dest::Down(key.0),
                size,
                reroutes: 0,
            });
            self.stats.e2e_acks_sent += 1;
            if let Some(s) = self.streams.get_mut(&key) {
                s.mark_acked();
                s.last_ack_at = Some(now);
            }
        }
        self.next_ack_check = next;
    }

    fn push_down(&mut self, item: Queued) {
        for _ in self.down.push(item, false) {
            self.drop_counted(DropReason::QueueFull);
        }
    }

    fn drop_counted(&mut self, reason: DropReason) {
        self.stats.dropped.add(reason);
        self.push_event(GatewayEvent::FrameDropped { reason });
    }

    fn push_event(&mut self, ev: GatewayEvent) {
        if self.events.len() >= MAX_EVENTS {
            self.events.pop_front();
        }
        self.events.push_back(ev);
    }

    fn next_hop(&self, target: NodeId) -> Option<NodeId> {
        self.routes
            .next_hop(target)
            .or_else(|| self.links.get(target).map(|p| p.id))
    }

    /// The daemon's store committed every sample and loss of (`origin`, `sensor`,
    /// `boot_epoch`) below `up_to`. With [`GatewayConfig::ack_stored_only`] the end-to-end
    /// ack covers only what was reported so (an ack is scheduled when the point moves).
    pub fn stored(
        &mut self,
        now: Instant,
        origin: NodeId,
        sensor: u8,
        boot_epoch: u32,
        up_to: u32,
    ) {
        let interval = self.config.e2e_ack_interval;
        let Some(s) = self.streams.get_mut(&(origin, sensor)) else {
            return;
        };
        if s.boot_epoch != boot_epoch || !s.mark_stored(up_to) {
            return;
        }
        let at = ack_due_at(s, interval, now);
        self.wake_acks(at);
    }

    /// The daemon's store could not keep what this machine delivered of (`origin`,
    /// `sensor`, `boot_epoch`) from `from` on (a full disk): those sequence numbers are
    /// delivered again when the origin resends them (it still holds them: they were never
    /// acknowledged with [`GatewayConfig::ack_stored_only`]).
    pub fn not_stored(&mut self, origin: NodeId, sensor: u8, boot_epoch: u32, from: u32) {
        if let Some(s) = self.streams.get_mut(&(origin, sensor)) {
            if s.boot_epoch == boot_epoch {
                s.rewind(from);
            }
        }
    }

    pub fn handle_timeout(&mut self, now: Instant) {
        for (peer, items) in self.links.on_timeout(now, self.config.max_link_retries) {
            for _ in items {
                self.drop_counted(DropReason::RetriesExhausted);
            }
            self.routes.remove_via(peer);
        }
        if now >= self.next_beacon {
            self.beacon_pending = true;
            self.beacon_seq = self.beacon_seq.wrapping_add(1);
            self.next_beacon =
                now + jitter(self.config.beacon_interval, GATEWAY_ID, self.beacon_seq);
        }
        for (id, state) in self.pushes.expire(now) {
            tracing::warn!(
                push = id.0,
                "push failed: deadline passed without acknowledgement"
            );
            self.stats.pushes_failed += 1;
            self.push_event(GatewayEvent::PushUpdate { id, state });
        }
        for (id, state) in self.commands.expire(now) {
            tracing::warn!(
                command = id.0,
                "command failed: deadline passed without acknowledgement"
            );
            self.stats.commands_failed += 1;
            self.push_event(GatewayEvent::CommandUpdate { id, state });
        }
        let sent = self.send_due(
            now,
            |g| &mut g.pushes,
            |id, state| GatewayEvent::PushUpdate { id, state },
        );
        self.stats.push_transmissions += sent;
        let sent = self.send_due(
            now,
            |g| &mut g.commands,
            |id, state| GatewayEvent::CommandUpdate { id, state },
        );
        self.stats.command_transmissions += sent;
        let horizon = self.config.e2e_ack_interval * 30;
        if let Some(before) = now.as_micros().checked_sub(horizon.as_micros() as u64) {
            self.routes.expire(Instant(before));
            self.links.expire(Instant(before), &[]);
        }
        if self.next_ack_check.is_some_and(|t| t <= now) {
            self.schedule_acks(now);
        }
    }

    /// Queue a copy of every delivery of `tracker` that is due (deferring those without a
    /// route); returns how many were queued.
    fn send_due<T: Downlink>(
        &mut self,
        now: Instant,
        tracker: fn(&mut Self) -> &mut Pushes<T>,
        event: fn(T::Id, DownlinkState<T::Ack>) -> GatewayEvent,
    ) -> u64 {
        let mut sent = 0;
        for id in tracker(self).due(now) {
            let Some(p) = tracker(self).get(id) else {
                continue;
            };
            let (target, msg) = (p.item.target(), p.item.message());
            if self.next_hop(target).is_none() {
                tracker(self).defer(id, now);
                continue;
            }
            let Some((body, size)) = self.downlink_queued(target, &msg) else {
                self.drop_counted(DropReason::Oversize);
                tracker(self).defer(id, now);
                continue;
            };
            self.push_down(Queued {
                msg: Some(msg),
                body,
                class: Class::Control,
                origin: GATEWAY_ID,
                dest: Dest::Down(target),
                size,
                reroutes: 0,
            });
            sent += 1;
            if let Some(state) = tracker(self).sent(id, now) {
                self.push_event(event(id, state));
            }
        }
        sent
    }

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
            let b = Beacon {
                rank: 0,
                hops: 0,
                parent: None,
                seq: self.beacon_seq,
                boot_epoch: self.config.boot_epoch,
                route_seq: crate::routing::gateway_route_seq(
                    self.config.boot_epoch,
                    self.beacon_seq,
                ),
            };
            if let Ok(bytes) = wire::encode(&wire::frame(GATEWAY_ID, None, 0, Message::Beacon(b))) {
                self.stats.beacons_sent += 1;
                return Some(bytes);
            }
        }
        for _ in 0..64 {
            let links = &self.links;
            let routes = &self.routes;
            let ok = |q: &Queued| match q.dest {
                Dest::Down(t) => routes
                    .next_hop(t)
                    .or_else(|| links.get(t).map(|p| p.id))
                    .is_none_or(|h| links.can_send(h)),
                Dest::Up => true,
            };
            let Some(item) = self.down.pop(ok, true) else {
                break;
            };
            let target = match item.dest {
                Dest::Down(t) => t,
                Dest::Up => continue,
            };
            let Some(hop) = self.next_hop(target) else {
                self.drop_counted(DropReason::NoRoute);
                continue;
            };
            match self.links.send_new(now, hop, item) {
                Ok(bytes) => return Some(bytes),
                Err(_) => self.drop_counted(DropReason::Oversize),
            }
        }
        if let Some(b) = self.links.poll_owed_ack() {
            self.stats.acks_sent += 1;
            return Some(b);
        }
        None
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        [
            self.links.next_timeout(),
            Some(self.next_beacon),
            self.next_ack_check,
            self.pushes.next_timeout(),
            self.commands.next_timeout(),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    pub fn poll_event(&mut self) -> Option<GatewayEvent> {
        self.events.pop_front()
    }

    /// Start pushing a signed parameter set to `set.body.target`; retried until the node
    /// acknowledges or the deadline passes. Progress comes as `GatewayEvent::PushUpdate`.
    pub fn push_params(&mut self, now: Instant, set: ParamSet) -> PushId {
        self.stats.pushes_started += 1;
        let started = self.start_delivery(
            now,
            set,
            |g| &mut g.pushes,
            |id, state| GatewayEvent::PushUpdate { id, state },
        );
        started.unwrap_or_else(|id| {
            self.stats.pushes_failed += 1;
            id
        })
    }

    /// Start delivering a signed command to `command.body.target`, like a push: resent until
    /// the node's `CommandAck` or the push deadline. Progress comes as
    /// `GatewayEvent::CommandUpdate`.
    pub fn send_command(&mut self, now: Instant, command: SignedCommand) -> CommandId {
        self.stats.commands_started += 1;
        let started = self.start_delivery(
            now,
            command,
            |g| &mut g.commands,
            |id, state| GatewayEvent::CommandUpdate { id, state },
        );
        started.unwrap_or_else(|id| {
            self.stats.commands_failed += 1;
            id
        })
    }

    /// Registers a delivery in `tracker` and sends it at once if it can; `Err(id)` when the
    /// tracker is full of pending ones (it failed at once). The first state is an event.
    fn start_delivery<T: Downlink>(
        &mut self,
        now: Instant,
        item: T,
        tracker: fn(&mut Self) -> &mut Pushes<T>,
        event: fn(T::Id, DownlinkState<T::Ack>) -> GatewayEvent,
    ) -> Result<T::Id, T::Id> {
        let deadline = self.config.push_deadline;
        match tracker(self).start(now, item, deadline) {
            Ok(id) => {
                self.push_event(event(id, DownlinkState::Pending { attempts: 0 }));
                self.handle_timeout(now);
                Ok(id)
            }
            Err(id) => {
                self.push_event(event(id, DownlinkState::Failed { attempts: 0 }));
                Err(id)
            }
        }
    }

    pub fn command_state(&self, id: CommandId) -> Option<CommandState> {
        self.commands.state(id)
    }

    pub fn push_state(&self, id: PushId) -> Option<PushState> {
        self.pushes.state(id)
    }

    /// Every tracked push and its state.
    pub fn pushes(&self) -> Vec<(PushId, PushState)> {
        self.pushes
            .iter()
            .map(|(id, p)| (id, p.state.clone()))
            .collect()
    }

    pub fn stats(&self) -> GatewayStats {
        self.stats
    }

    /// Per origin sensor stream: delivered count, losses, open gaps.
    pub fn streams(&self) -> Vec<StreamInfo> {
        self.streams.values().map(Stream::info).collect()
    }

    pub fn stream(&self, origin: NodeId, sensor: u8) -> Option<StreamInfo> {
        self.streams.get(&(origin, sensor)).map(Stream::info)
    }

    /// Downward routes: `(origin, next hop)`.
    pub fn routes(&self) -> Vec<(NodeId, NodeId)> {
        self.routes.iter().collect()
    }

    /// Neighbours heard directly.
    pub fn neighbors(&self) -> Vec<NodeId> {
        self.links.iter().map(|p| p.id).collect()
    }

    /// Bytes queued for the downlink plus bytes in transmit windows.
    pub fn queue_bytes(&self) -> usize {
        self.down.bytes() + self.links.in_flight_bytes()
    }
}

/// New samples of one stream after which its ack comes at `e2e_ack_interval / 8` (a fast
/// origin's window must not wait a whole interval).
const FAST_ACK_SAMPLES: u64 = 256;

/// When `s` should next be acknowledged (`None`: nothing new to say). Sooner when the
/// origin resends (it missed an ack) or much progress accumulated.
fn ack_due_at(s: &Stream, interval: Duration, now: Instant) -> Option<Instant> {
    if !s.dirty {
        return None;
    }
    let wait = if s.dup_since_ack {
        interval / 4
    } else if s.progress_since_ack >= FAST_ACK_SAMPLES {
        interval / 8
    } else {
        interval
    };
    Some(s.last_ack_at.map_or(now, |t| t + wait))
}
