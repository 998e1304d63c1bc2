//! The relaying side of the node machine: frames of other origins queued up toward the
//! gateway (learning downward routes from them, spotting routing loops) and frames for
//! nodes below forwarded down by the learned routes. Relays never decode a samples batch's
//! samples (`wire::peek` reads the origin).

use crate::node::Node;
use crate::queue::{Class, Dest};
use crate::{DropReason, Instant};
use borelink_proto::{Message, NodeId};

impl Node {
    /// Queue an upward message from `from` (originated by `origin`) toward the gateway.
    pub(crate) fn relay_up(
        &mut self,
        now: Instant,
        from: NodeId,
        origin: NodeId,
        class: Class,
        msg: Option<Message>,
        body: Vec<u8>,
    ) {
        if origin == self.config.id {
            self.drop_counted(DropReason::NoRoute);
            return;
        }
        self.routes.learn(origin, from, now);
        if from != origin {
            self.routes.learn(from, from, now);
        }
        if Some(from) == self.parent {
            // Our parent routes through us: a loop. Leave it and repair.
            self.parent_failed(now, from);
        }
        self.stats.frames_forwarded_up += 1;
        self.enqueue_body(msg, class, body, origin, Dest::Up, 0);
    }

    pub(crate) fn forward_down(
        &mut self,
        from: NodeId,
        msg: Message,
        body: Vec<u8>,
        target: NodeId,
    ) {
        // Never hand a downward frame back to the neighbour it came from (stale routes
        // would otherwise bounce it forever).
        if self.next_hop_down(target).is_none_or(|hop| hop == from) {
            self.drop_counted(DropReason::NoRoute);
            return;
        }
        self.stats.frames_forwarded_down += 1;
        let class = Class::of(&msg);
        self.enqueue_body(Some(msg), class, body, target, Dest::Down(target), 0);
    }

    pub(crate) fn next_hop_down(&self, target: NodeId) -> Option<NodeId> {
        self.routes
            .next_hop(target)
            .or_else(|| self.links.get(target).map(|p| p.id))
            .filter(|hop| Some(*hop) != self.parent)
    }
}

pub(crate) fn upward_origin(msg: &Message) -> Option<NodeId> {
    match msg {
        Message::Samples(b) => Some(b.origin),
        Message::Status(s) => Some(s.node),
        Message::ParamAck(a) => Some(a.node),
        Message::CommandAck(a) => Some(a.node),
        _ => None,
    }
}
