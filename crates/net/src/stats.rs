//! Counters the machines expose through `stats()`: every dropped frame and lost sample is
//! counted by reason here, plus traffic totals the simulator reports.

use crate::{DropReason, LossReason};

/// Frames dropped, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DropCounts {
    pub queue_full: u64,
    pub no_route: u64,
    pub retries_exhausted: u64,
    pub corrupt: u64,
    pub duplicate: u64,
    pub oversize: u64,
    pub ack_mismatch: u64,
    pub missing_tag: u64,
    pub bad_link_tag: u64,
    pub replay: u64,
    pub unknown_sender: u64,
    pub bad_e2e_tag: u64,
    pub no_context: u64,
}

impl DropCounts {
    pub fn add(&mut self, reason: DropReason) {
        let c = match reason {
            DropReason::QueueFull => &mut self.queue_full,
            DropReason::NoRoute => &mut self.no_route,
            DropReason::RetriesExhausted => &mut self.retries_exhausted,
            DropReason::Corrupt => &mut self.corrupt,
            DropReason::Duplicate => &mut self.duplicate,
            DropReason::Oversize => &mut self.oversize,
            DropReason::AckMismatch => &mut self.ack_mismatch,
            DropReason::MissingTag => &mut self.missing_tag,
            DropReason::BadLinkTag => &mut self.bad_link_tag,
            DropReason::Replay => &mut self.replay,
            DropReason::UnknownSender => &mut self.unknown_sender,
            DropReason::BadE2eTag => &mut self.bad_e2e_tag,
            DropReason::NoContext => &mut self.no_context,
        };
        *c += 1;
    }

    pub fn total(&self) -> u64 {
        self.queue_full
            + self.no_route
            + self.retries_exhausted
            + self.corrupt
            + self.duplicate
            + self.oversize
            + self.ack_mismatch
            + self.missing_tag
            + self.bad_link_tag
            + self.replay
            + self.unknown_sender
            + self.bad_e2e_tag
            + self.no_context
    }
}

/// Samples lost for good, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LossCounts {
    pub ring_overflow: u64,
    pub origin_restarted: u64,
    pub reorder_overflow: u64,
}

impl LossCounts {
    pub fn add(&mut self, reason: LossReason, n: u64) {
        match reason {
            LossReason::RingOverflow => self.ring_overflow += n,
            LossReason::OriginRestarted => self.origin_restarted += n,
            LossReason::ReorderOverflow => self.reorder_overflow += n,
        }
    }

    pub fn total(&self) -> u64 {
        self.ring_overflow + self.origin_restarted + self.reorder_overflow
    }
}

/// A string node's counters since boot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeStats {
    pub frames_sent: u64,
    pub bytes_sent: u64,
    pub frames_received: u64,
    pub retransmissions: u64,
    pub acks_sent: u64,
    pub beacons_sent: u64,
    pub frames_forwarded_up: u64,
    pub frames_forwarded_down: u64,
    pub dropped: DropCounts,
    /// Own samples evicted from the resend ring unacknowledged.
    pub samples_lost: LossCounts,
    /// Own batches resent end to end (timer or route repair).
    pub e2e_resends: u64,
    pub parent_changes: u64,
    /// Route repairs (parent lost: silence, poison, or ARQ failure).
    pub repairs: u64,
    pub params_received: u64,
}

/// The gateway's counters since start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GatewayStats {
    pub frames_sent: u64,
    pub bytes_sent: u64,
    pub frames_received: u64,
    pub retransmissions: u64,
    pub acks_sent: u64,
    pub beacons_sent: u64,
    pub e2e_acks_sent: u64,
    pub samples_delivered: u64,
    /// Samples received again after delivery (end-to-end resends, link duplicates).
    pub duplicate_samples: u64,
    pub samples_lost: LossCounts,
    pub dropped: DropCounts,
    pub pushes_started: u64,
    pub pushes_acknowledged: u64,
    pub pushes_failed: u64,
    pub push_transmissions: u64,
    pub commands_started: u64,
    pub commands_acknowledged: u64,
    pub commands_failed: u64,
    pub command_transmissions: u64,
}
