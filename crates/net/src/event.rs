//! Events the protocol machines hand to their drivers.

use borelink_proto::{NodeId, NodeStatus, ParamAck, ParamSet, SampleBatch};

/// Why samples were lost for good (the origin cannot resend them). Counted, never silent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LossReason {
    /// The origin's resend ring overflowed before the gateway acknowledged them.
    RingOverflow,
    /// The origin restarted before they were delivered (RAM lost). Reported by the gateway
    /// when it sees a new boot epoch with an open gap in the old one.
    OriginRestarted,
    /// The gateway's reorder buffer overflowed while a gap stayed open.
    ReorderOverflow,
}

/// Why a relay or origin dropped a frame it could not queue (recoverable end to end, counted).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DropReason {
    QueueFull,
    NoRoute,
    RetriesExhausted,
    Corrupt,
    Duplicate,
    /// Too large to encode as one frame.
    Oversize,
}

/// Events from a string node's machine.
#[derive(Clone, Debug, PartialEq)]
pub enum NodeEvent {
    /// A parameter set addressed to this node arrived: the owner validates it, persists it,
    /// and calls `Node::param_result` with the ack.
    ParamsReceived(ParamSet),
    /// Samples of this node's own sensor evicted from the resend ring unacknowledged.
    SamplesLost {
        sensor: u8,
        boot_epoch: u32,
        first_seq: u32,
        count: u32,
        reason: LossReason,
    },
    /// The preferred parent changed (`None` = orphaned).
    ParentChanged { parent: Option<NodeId> },
    /// A frame was dropped (counted by reason).
    FrameDropped { reason: DropReason },
}

/// Identifies one parameter push at the gateway.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PushId(pub u64);

/// Where a push stands.
#[derive(Clone, Debug, PartialEq)]
pub enum PushState {
    /// Queued or in flight; `attempts` sends so far.
    Pending { attempts: u32 },
    /// The node acknowledged; `ack.outcome` says applied or rejected.
    Acknowledged(ParamAck),
    /// Deadline passed without an ack.
    Failed { attempts: u32 },
}

/// Events from the gateway's machine.
#[derive(Clone, Debug, PartialEq)]
pub enum GatewayEvent {
    /// New samples, deduplicated, in sequence order per (origin, sensor, boot epoch).
    Delivered(SampleBatch),
    /// Samples declared lost for good.
    SamplesLost {
        origin: NodeId,
        sensor: u8,
        boot_epoch: u32,
        first_seq: u32,
        count: u32,
        reason: LossReason,
    },
    Status(NodeStatus),
    PushUpdate {
        id: PushId,
        state: PushState,
    },
    /// First frame ever heard from this origin, or a new boot epoch of it.
    NodeSeen {
        node: NodeId,
        boot_epoch: u32,
    },
    FrameDropped {
        reason: DropReason,
    },
}
