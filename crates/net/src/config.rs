//! Tunables of the protocol machines. Every bound has a name and a default.

use crate::Duration;
use borelink_auth::{MasterKey, NodeKeys};
use borelink_proto::NodeId;

/// A node's frame authentication (`[auth] key`): its keys and, during a key changeover,
/// the other generation's keys, also accepted (docs/security.md, "Rotation").
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeAuth {
    /// The keys it sends with (and accepts).
    pub keys: NodeKeys,
    /// Keys of the other generation, accepted too during a changeover.
    pub also_accept: Option<NodeKeys>,
}

/// The gateway's frame authentication (`[auth] master_key`): the master key every key
/// derives from and, during a changeover, the other generation's master, also accepted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GatewayAuth {
    pub master: MasterKey,
    pub also_accept: Option<MasterKey>,
}

/// A large realistic frame (bytes): the DRR quantum and the link timers are sized for it. A
/// full batch of `MAX_SAMPLES_PER_BATCH` still samples (about 2.3 B each) plus its header fits;
/// the codec's worst case (`borelink_proto::MAX_FRAME_LEN`) is far larger but never seen from
/// real sensors.
pub const LARGE_FRAME_BYTES: usize = 768;

/// Smallest queue bound (`uplink_queue_bytes`, `downlink_queue_bytes`) a node or gateway
/// config accepts: one [`LARGE_FRAME_BYTES`] frame. A smaller queue cannot hold the frames the
/// machines build, so nothing would ever be sent. The one bound both configs check.
pub const MIN_QUEUE_BYTES: usize = LARGE_FRAME_BYTES;

/// Shortest protocol timer (beacon, status, ack and retry intervals, timeouts, deadlines) a
/// node or gateway config accepts, in seconds: 10 ms. Shorter ones cannot work on any medium
/// (a beacon every picosecond is a timer storm that starves everything else). The one bound
/// both configs check.
pub const MIN_TIMER_S: f64 = 0.01;

/// Default of `NodeConfig::timestamp_tolerance_ms`: the jitter of a node daemon's clock at
/// a batch's first sample is of this order, so a steady stream keeps one context.
pub const DEFAULT_TIMESTAMP_TOLERANCE_MS: u32 = 2;

/// Configuration of a string node's protocol machine.
#[derive(Clone, Debug)]
pub struct NodeConfig {
    pub id: NodeId,
    /// Link bit rate, used to pace transmissions and size timeouts before an RTT is measured.
    pub link_bit_rate_bps: u32,
    /// Beacon period (jittered by the machine).
    pub beacon_interval: Duration,
    /// Status report period.
    pub status_interval: Duration,
    /// Samples each origin sensor keeps for end-to-end resend until the gateway acks them.
    pub ring_capacity_samples: usize,
    /// Bound on the bytes waiting for the uplink (all priorities, all origins).
    pub uplink_queue_bytes: usize,
    /// Bound on the bytes waiting to go down (parameter sets, e2e acks).
    pub downlink_queue_bytes: usize,
    /// Hop-by-hop retransmissions before the next hop is declared failing.
    pub max_link_retries: u8,
    /// A parent not heard for this long is dropped and the route repaired.
    pub parent_timeout: Duration,
    /// Lower bound of the end-to-end resend timer of own samples (it adapts upward to the
    /// measured gateway ack latency, and backs off on every resend).
    pub e2e_resend_timeout: Duration,
    /// Unsent contiguous own batches are merged up to this many samples per frame.
    pub max_batch_samples: usize,
    /// Bound on the neighbour table.
    pub neighbor_capacity: usize,
    /// Bound on the downward route table.
    pub route_capacity: usize,
    /// The uplink queue also never holds more than this much air time at the link bit
    /// rate (keeps relay queueing delay well below the end-to-end resend timer).
    pub max_queue_delay: Duration,
    /// Frame authentication; `None`: off (frames carry a CRC-32C, byte for byte the
    /// unauthenticated protocol).
    pub auth: Option<NodeAuth>,
    /// A batch of a fixed-rate stream whose first-sample time is within this many ms of
    /// the time derived from its stream context's anchor carries no timestamp and is
    /// delivered with the derived time; beyond it the stream re-anchors at that batch (a
    /// new context, carried until acknowledged). 0: every delivered time is the node's own.
    pub timestamp_tolerance_ms: u32,
}

impl NodeConfig {
    pub fn new(id: NodeId) -> Self {
        NodeConfig {
            id,
            link_bit_rate_bps: 57_600,
            beacon_interval: Duration::from_secs(5),
            status_interval: Duration::from_secs(10),
            ring_capacity_samples: 20 * 600,
            uplink_queue_bytes: 32 * 1024,
            downlink_queue_bytes: 8 * 1024,
            max_link_retries: 6,
            parent_timeout: Duration::from_secs(20),
            e2e_resend_timeout: Duration::from_secs(8),
            max_batch_samples: borelink_proto::MAX_SAMPLES_PER_BATCH,
            neighbor_capacity: 32,
            route_capacity: 1024,
            max_queue_delay: Duration::from_secs(3),
            auth: None,
            timestamp_tolerance_ms: DEFAULT_TIMESTAMP_TOLERANCE_MS,
        }
    }

    /// The uplink queue bound actually applied: `uplink_queue_bytes`, capped by
    /// `max_queue_delay` of air time (but never below four large frames).
    pub fn effective_uplink_bytes(&self, large_frame: usize) -> usize {
        let by_delay = (u128::from(self.link_bit_rate_bps) * self.max_queue_delay.as_micros()
            / 8_000_000) as usize;
        self.uplink_queue_bytes.min(by_delay.max(4 * large_frame))
    }
}

/// Configuration of the surface gateway's protocol machine.
#[derive(Clone, Debug)]
pub struct GatewayConfig {
    /// The gateway's boot epoch (advertised in beacons; increment on every start).
    pub boot_epoch: u32,
    pub link_bit_rate_bps: u32,
    pub beacon_interval: Duration,
    /// How often each origin stream is acknowledged end to end (also sent on progress).
    pub e2e_ack_interval: Duration,
    /// A push not acknowledged by then fails explicitly.
    pub push_deadline: Duration,
    /// Bound on out-of-order samples held per origin stream while a gap is open.
    pub reorder_capacity_samples: usize,
    pub downlink_queue_bytes: usize,
    pub max_link_retries: u8,
    /// A pending push is resent this long after its last transmission (doubling, capped
    /// at four times this) until acknowledged or the deadline passes.
    pub push_retry_interval: Duration,
    /// Share of the link bit rate the end-to-end acks may use (token bucket), in percent.
    pub e2e_ack_budget_percent: u8,
    /// Bounds on the neighbour table, the downward route table and the origin streams.
    pub neighbor_capacity: usize,
    pub route_capacity: usize,
    pub stream_capacity: usize,
    /// Bound on the pushes tracked (finished ones are forgotten oldest first).
    pub push_capacity: usize,
    /// Frame authentication; `None`: off.
    pub auth: Option<GatewayAuth>,
    /// End-to-end acks cover only what the driver reported stored (`Gateway::stored`), with
    /// no SACK ranges: the gateway daemon sets it, so nothing is acknowledged that is not in
    /// its database. Off (acks cover what was delivered) for drivers that keep everything.
    pub ack_stored_only: bool,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        GatewayConfig {
            boot_epoch: 1,
            link_bit_rate_bps: 57_600,
            beacon_interval: Duration::from_secs(5),
            e2e_ack_interval: Duration::from_secs(2),
            push_deadline: Duration::from_secs(300),
            reorder_capacity_samples: 20 * 600,
            downlink_queue_bytes: 16 * 1024,
            max_link_retries: 6,
            push_retry_interval: Duration::from_secs(10),
            e2e_ack_budget_percent: 4,
            neighbor_capacity: 32,
            route_capacity: 1024,
            stream_capacity: 256 * borelink_proto::MAX_SENSORS_PER_NODE,
            push_capacity: 1024,
            auth: None,
            ack_stored_only: false,
        }
    }
}
