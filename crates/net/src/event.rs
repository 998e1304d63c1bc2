//! Events the protocol machines hand to their drivers, and the stable names (`as_str`) of the
//! reasons and states they carry (written by hand, never derived from `Debug`).

use borelink_proto::{
    CommandAck, CommandOutcome, NodeId, NodeStatus, ParamAck, ParamOutcome, ParamSet, SampleBatch,
    SignedCommand,
};
use core::fmt;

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
    /// A `ParamAck` naming a pending push whose digest is not the signed set's: refused,
    /// the push stays pending.
    AckMismatch,
    /// `[auth]`: a frame whose trailer is a CRC-32C, not a tag (an unauthenticated station).
    MissingTag,
    /// `[auth]`: a frame whose link tag does not verify (a stranger, a wrong string key, a
    /// corrupted frame).
    BadLinkTag,
    /// `[auth]`: an authentic frame seen already, too old for the window, or from an older
    /// boot epoch of its sender.
    Replay,
    /// `[auth]`: a frame from a sender whose boot epoch is not known yet (none of its
    /// beacons heard).
    UnknownSender,
    /// `[auth]`: a message whose end-to-end tag does not verify under its claimed origin's
    /// key (uplink, at the gateway) or the node's own key (downlink, at its target).
    BadE2eTag,
    /// A samples batch that carries no stream context, at a gateway that holds none of its
    /// generation (it restarted, or missed a re-anchoring): dropped unacknowledged, so the
    /// origin's end-to-end resend (which always carries the context) settles it.
    NoContext,
}

/// Samples declared lost for good: `count` samples from `first_seq` of one sensor stream
/// (`origin`, `sensor`, `boot_epoch`). The one record both machines report a loss with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LostSamples {
    pub origin: NodeId,
    pub sensor: u8,
    pub boot_epoch: u32,
    pub first_seq: u32,
    pub count: u32,
    pub reason: LossReason,
}

/// Events from a string node's machine.
#[derive(Clone, Debug, PartialEq)]
pub enum NodeEvent {
    /// A parameter set addressed to this node arrived: the owner validates it, persists it,
    /// and calls `Node::param_result` with the ack.
    ParamsReceived(ParamSet),
    /// Samples of this node's own sensor evicted from the resend ring unacknowledged
    /// (`origin` is this node).
    SamplesLost(LostSamples),
    /// The preferred parent changed (`None` = orphaned).
    ParentChanged { parent: Option<NodeId> },
    /// A frame was dropped (counted by reason).
    FrameDropped { reason: DropReason },
    /// A command addressed to this node arrived: the owner checks it (the `borelink-params`
    /// rules), applies it, persists its seq, and calls `Node::command_result` with the ack.
    CommandReceived(SignedCommand),
}

/// Identifies one parameter push at the gateway.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PushId(pub u64);

/// Identifies one command delivery at the gateway (its own id space, beside [`PushId`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CommandId(pub u64);

/// Where a downlink delivery (a parameter push or a command) stands; `A` is the target's
/// answer.
#[derive(Clone, Debug, PartialEq)]
pub enum DownlinkState<A> {
    /// Queued or in flight; `attempts` sends so far.
    Pending { attempts: u32 },
    /// The node acknowledged; the ack's outcome says applied or rejected.
    Acknowledged(A),
    /// Deadline passed without an ack.
    Failed { attempts: u32 },
}

/// Where a parameter push stands.
pub type PushState = DownlinkState<ParamAck>;
/// Where a command stands.
pub type CommandState = DownlinkState<CommandAck>;

/// An answer that says applied or rejected (names the acknowledged state).
pub trait AckOutcome {
    /// Did the node apply it?
    fn applied(&self) -> bool;
}

impl AckOutcome for ParamAck {
    fn applied(&self) -> bool {
        matches!(self.outcome, ParamOutcome::Applied)
    }
}

impl AckOutcome for CommandAck {
    fn applied(&self) -> bool {
        matches!(self.outcome, CommandOutcome::Applied)
    }
}

impl LossReason {
    /// Every reason, in declaration order.
    pub const ALL: [LossReason; 3] = [
        LossReason::RingOverflow,
        LossReason::OriginRestarted,
        LossReason::ReorderOverflow,
    ];

    /// The reason's stable snake_case name (`"origin_restarted"`): SQLite, Prometheus labels,
    /// JSON and simulator reports all use it.
    pub const fn as_str(self) -> &'static str {
        match self {
            LossReason::RingOverflow => "ring_overflow",
            LossReason::OriginRestarted => "origin_restarted",
            LossReason::ReorderOverflow => "reorder_overflow",
        }
    }
}

impl DropReason {
    /// Every reason, in declaration order.
    pub const ALL: [DropReason; 13] = [
        DropReason::QueueFull,
        DropReason::NoRoute,
        DropReason::RetriesExhausted,
        DropReason::Corrupt,
        DropReason::Duplicate,
        DropReason::Oversize,
        DropReason::AckMismatch,
        DropReason::MissingTag,
        DropReason::BadLinkTag,
        DropReason::Replay,
        DropReason::UnknownSender,
        DropReason::BadE2eTag,
        DropReason::NoContext,
    ];

    /// The reason's stable snake_case name (`"queue_full"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            DropReason::QueueFull => "queue_full",
            DropReason::NoRoute => "no_route",
            DropReason::RetriesExhausted => "retries_exhausted",
            DropReason::Corrupt => "corrupt",
            DropReason::Duplicate => "duplicate",
            DropReason::Oversize => "oversize",
            DropReason::AckMismatch => "ack_mismatch",
            DropReason::MissingTag => "missing_tag",
            DropReason::BadLinkTag => "bad_link_tag",
            DropReason::Replay => "replay",
            DropReason::UnknownSender => "unknown_sender",
            DropReason::BadE2eTag => "bad_e2e_tag",
            DropReason::NoContext => "no_context",
        }
    }
}

impl<A> DownlinkState<A> {
    /// Queued or in flight.
    pub fn is_pending(&self) -> bool {
        matches!(self, DownlinkState::Pending { .. })
    }
}

impl<A: AckOutcome> DownlinkState<A> {
    /// Name of a push still queued or in flight.
    pub const PENDING: &'static str = "pending";
    /// Name of a push the node acknowledged as applied.
    pub const APPLIED: &'static str = "applied";
    /// Name of a push the node acknowledged as rejected.
    pub const REJECTED: &'static str = "rejected";
    /// Name of a push whose deadline passed without an acknowledgement.
    pub const FAILED: &'static str = "failed";
    /// Every state name, in lifecycle order.
    pub const NAMES: [&'static str; 4] =
        [Self::PENDING, Self::APPLIED, Self::REJECTED, Self::FAILED];

    /// The state's stable name: an acknowledgement is named by its outcome (`"applied"` or
    /// `"rejected"`), as the gateway stores it.
    pub fn as_str(&self) -> &'static str {
        match self {
            DownlinkState::Pending { .. } => Self::PENDING,
            DownlinkState::Acknowledged(ack) if ack.applied() => Self::APPLIED,
            DownlinkState::Acknowledged(_) => Self::REJECTED,
            DownlinkState::Failed { .. } => Self::FAILED,
        }
    }
}

impl fmt::Display for LossReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for DropReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Events from the gateway's machine.
#[derive(Clone, Debug, PartialEq)]
pub enum GatewayEvent {
    /// New samples, deduplicated, in sequence order per (origin, sensor, boot epoch).
    Delivered(SampleBatch),
    /// Samples declared lost for good.
    SamplesLost(LostSamples),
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
    /// A command's delivery progressed (sent, acknowledged, failed).
    CommandUpdate {
        id: CommandId,
        state: CommandState,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{RejectReason, Triad};

    fn unique(names: &[&str]) {
        for (i, n) in names.iter().enumerate() {
            assert!(!names[i + 1..].contains(n), "{n} named twice");
        }
    }

    #[test]
    fn reason_names_are_stable_and_unique() {
        assert_eq!(LossReason::OriginRestarted.as_str(), "origin_restarted");
        assert_eq!(LossReason::RingOverflow.as_str(), "ring_overflow");
        assert_eq!(DropReason::RetriesExhausted.as_str(), "retries_exhausted");
        assert_eq!(DropReason::QueueFull.to_string(), "queue_full");
        unique(&LossReason::ALL.map(LossReason::as_str));
        unique(&DropReason::ALL.map(DropReason::as_str));
    }

    #[test]
    fn push_state_names_follow_the_outcome() {
        let ack = |outcome| ParamAck {
            node: 1,
            sensor: 0,
            triad: Triad::Accel,
            version: 1,
            digest: [0; 16],
            outcome,
        };
        assert_eq!(PushState::Pending { attempts: 2 }.as_str(), "pending");
        assert_eq!(PushState::Failed { attempts: 2 }.as_str(), "failed");
        assert_eq!(
            PushState::Acknowledged(ack(ParamOutcome::Applied)).as_str(),
            "applied"
        );
        assert_eq!(
            PushState::Acknowledged(ack(ParamOutcome::Rejected(RejectReason::Singular))).as_str(),
            "rejected"
        );
        unique(&PushState::NAMES);
    }
}
