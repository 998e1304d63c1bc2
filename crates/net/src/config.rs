//! Tunables of the protocol machines. Every bound has a name and a default.

use crate::Duration;
use borelink_proto::NodeId;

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
        }
    }
}

/// Configuration of the surface gateway's protocol machine.
#[derive(Clone, Debug)]
pub struct GatewayConfig {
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
}

impl Default for GatewayConfig {
    fn default() -> Self {
        GatewayConfig {
            link_bit_rate_bps: 57_600,
            beacon_interval: Duration::from_secs(5),
            e2e_ack_interval: Duration::from_secs(2),
            push_deadline: Duration::from_secs(300),
            reorder_capacity_samples: 20 * 600,
            downlink_queue_bytes: 16 * 1024,
            max_link_retries: 6,
        }
    }
}
