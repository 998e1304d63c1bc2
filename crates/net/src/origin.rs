//! The origin side of the node machine: this node's own sensor batches (the end-to-end
//! resend ring, `ring.rs`, and the own flow of the uplink queue), loss episodes pulling the
//! status forward, and parameter sets and commands addressed to this node (handed to the
//! owner, answered with its verdict, retries re-acknowledged from memory).

use crate::node::{encode_queued, max_frame_bytes, Node};
use crate::queue::{Class, Dest, Queued};
use crate::{DropReason, Instant, NodeEvent};
use borelink_proto::{
    CommandAck, CompactBatch, Message, ParamAck, SampleBatch, Signature, SignedCommand, Triad,
    MAX_SAMPLES_PER_BATCH,
};
use std::collections::VecDeque;

/// Recent parameter-set answers remembered to re-acknowledge retries.
const RECENT_PARAMS: usize = 16;

/// Bytes of a sample frame that do not depend on the samples (framing, header), roughly.
const SAMPLE_FRAME_OVERHEAD: usize = 32;

#[derive(Clone, Debug)]
pub(crate) struct ParamMemo {
    pub key: (u8, Triad, u64),
    /// The set's signature: it covers the whole body, so a different body with a version
    /// already seen is a different set (handed to the owner, never answered from memory).
    pub signature: Option<borelink_proto::Signature>,
    pub ack: Option<ParamAck>,
}

/// A command handed to the owner: its seq and signature (a retry carries both unchanged),
/// and the owner's answer once given.
#[derive(Clone, Debug)]
pub(crate) struct CommandMemo {
    pub seq: u64,
    pub signature: Signature,
    pub ack: Option<CommandAck>,
}

impl Node {
    /// A command for this node: a retry of one already handed over is answered from memory
    /// (or waits for the owner's answer); anything else goes to the owner.
    pub(crate) fn on_command(&mut self, cmd: SignedCommand) {
        if let Some(memo) = self
            .commands
            .iter()
            .find(|m| m.seq == cmd.body.seq && m.signature == cmd.signature)
        {
            if let Some(ack) = memo.ack.clone() {
                self.enqueue(Message::CommandAck(ack), self.config.id, Dest::Up, 0);
            }
            return;
        }
        if self.commands.len() >= RECENT_PARAMS {
            self.commands.pop_front();
        }
        self.commands.push_back(CommandMemo {
            seq: cmd.body.seq,
            signature: cmd.signature,
            ack: None,
        });
        self.push_event(NodeEvent::CommandReceived(cmd));
    }

    /// The owner's answer to a `NodeEvent::CommandReceived`: sent up to the gateway (and
    /// remembered, so the gateway's retries of that command get it again).
    pub fn command_result(&mut self, now: Instant, ack: CommandAck) {
        let _ = now;
        if let Some(memo) = self
            .commands
            .iter_mut()
            .rev()
            .find(|m| m.seq == ack.seq && m.ack.is_none())
        {
            memo.ack = Some(ack.clone());
        }
        self.enqueue(Message::CommandAck(ack), self.config.id, Dest::Up, 0);
    }

    pub(crate) fn on_params(&mut self, set: borelink_proto::ParamSet) {
        let key = (set.body.sensor, set.body.triad, set.body.version);
        let signature = Some(set.signature);
        if let Some(memo) = self
            .params
            .iter()
            .find(|m| m.key == key && m.signature == signature)
        {
            // A retry: re-acknowledge with the owner's answer, or wait for it.
            if let Some(ack) = memo.ack.clone() {
                self.enqueue(Message::ParamAck(ack), self.config.id, Dest::Up, 0);
            }
            return;
        }
        if self.params.len() >= RECENT_PARAMS {
            self.params.pop_front();
        }
        self.params.push_back(ParamMemo {
            key,
            signature,
            ack: None,
        });
        self.stats.params_received += 1;
        self.push_event(NodeEvent::ParamsReceived(set));
    }

    /// Queue one own batch as the own origin's DRR flow. Under pressure it takes room
    /// like any flow (the longest flow loses a frame); if it cannot enter, it stays in
    /// the ring unsent.
    pub(crate) fn enqueue_own(&mut self, batch: CompactBatch) -> bool {
        let (sensor, first_seq, n) = (batch.sensor, batch.first_seq, batch.samples.0.len());
        let msg = Message::Samples(batch);
        let me = self.config.id;
        let Some((body, size)) = encode_queued(me, &msg).and_then(|(mut body, size)| {
            if self.config.auth.is_none() {
                return Some((body, size));
            }
            self.tag_own(&mut body);
            let size = crate::node::frame_size(me, &body)?;
            Some((body, size))
        }) else {
            self.drop_counted(DropReason::Oversize);
            return false;
        };
        self.ring.set_merge_cap(sensor, merge_cap(n, size));
        let item = Queued {
            msg: Some(msg),
            body,
            class: Class::Samples,
            origin: me,
            dest: Dest::Up,
            size,
            reroutes: 0,
        };
        let mut entered = true;
        for d in self.up.push(item, false) {
            if d.origin == me {
                entered = false;
                self.ring.unsend(sensor, first_seq);
            } else {
                self.drop_item(d, DropReason::QueueFull);
            }
        }
        entered
    }

    /// A completed batch from one of this node's own sensors. Kept in the resend ring until
    /// the gateway acknowledges it end to end; the oldest are evicted (and reported as
    /// `NodeEvent::SamplesLost`) when the ring is full.
    pub fn submit_samples(&mut self, now: Instant, batch: SampleBatch) {
        let mut evs = VecDeque::new();
        let max = MAX_SAMPLES_PER_BATCH;
        let mut evicted = false;
        if batch.samples.0.len() <= max {
            evicted |= self.ring.submit(batch, &mut evs);
        } else {
            for (i, chunk) in batch.samples.0.chunks(max).enumerate() {
                let off = (i * max) as u32;
                let mut part = batch.clone();
                part.first_seq = batch.first_seq.wrapping_add(off);
                part.timestamp_ms =
                    crate::stream::advance_timestamp(batch.timestamp_ms, off, batch.rate_hz);
                part.samples.0 = chunk.to_vec();
                evicted |= self.ring.submit(part, &mut evs);
            }
        }
        if evicted {
            self.status_soon(now);
        }
        for ev in evs {
            if let NodeEvent::SamplesLost(lost) = &ev {
                self.stats
                    .samples_lost
                    .add(lost.reason, u64::from(lost.count));
            }
            self.push_event(ev);
        }
    }

    /// Samples left the ring undelivered: at the start of a loss episode tell the gateway
    /// soon what is gone, so it closes the gap instead of waiting. While losses go on
    /// (sustained overload: the ring evicts every few hundred milliseconds) the periodic
    /// status carries the news; early reports would crowd out the samples the link is
    /// short of.
    pub(crate) fn status_soon(&mut self, now: Instant) {
        let episode_start = self
            .last_loss_at
            .is_none_or(|t| now.saturating_duration_since(t) >= self.config.status_interval);
        self.last_loss_at = Some(now);
        if !episode_start {
            return;
        }
        let soon = now + self.config.e2e_resend_timeout / 4;
        if self.next_status > soon {
            self.next_status = soon;
        }
    }

    /// The owner's verdict on a `NodeEvent::ParamsReceived`: sent up to the gateway.
    pub fn param_result(&mut self, now: Instant, ack: ParamAck) {
        let _ = now;
        let key = (ack.sensor, ack.triad, ack.version);
        // The owner answers sets in the order they were handed over: the newest unanswered
        // memo with this key is the one this verdict belongs to.
        if let Some(memo) = self
            .params
            .iter_mut()
            .rev()
            .find(|m| m.key == key && m.ack.is_none())
        {
            memo.ack = Some(ack.clone());
        } else {
            if self.params.len() >= RECENT_PARAMS {
                self.params.pop_front();
            }
            self.params.push_back(ParamMemo {
                key,
                signature: None,
                ack: Some(ack.clone()),
            });
        }
        self.enqueue(Message::ParamAck(ack), self.config.id, Dest::Up, 0);
    }
}

/// Most samples worth merging into one frame, given that `n` samples encoded to a frame of
/// `size` bytes: as many as fit a [`max_frame_bytes`] frame at that density (a vibrating
/// sensor's samples cost several times a still one's).
pub(crate) fn merge_cap(n: usize, size: usize) -> usize {
    let per_frame = max_frame_bytes().saturating_sub(SAMPLE_FRAME_OVERHEAD);
    let used = size.saturating_sub(SAMPLE_FRAME_OVERHEAD).max(1);
    (n.max(1) * per_frame / used).max(1)
}
