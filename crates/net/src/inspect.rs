//! Read-only introspection of the node machine (routing state, neighbours, queues,
//! counters) and the status report it fills in and sends up at status priority.

use crate::links::INFINITE_RANK;
use crate::node::Node;
use crate::queue::Dest;
use crate::stats::NodeStats;
use crate::{Duration, Instant};
use borelink_proto::{Message, NodeId, NodeStatus, SensorStatus, MAX_SENSORS_PER_NODE};

/// A neighbour as the node sees it (read-only introspection).
#[derive(Clone, Debug, PartialEq)]
pub struct NeighborInfo {
    pub id: NodeId,
    pub rank: Option<u16>,
    pub hops: Option<u8>,
    pub parent: Option<NodeId>,
    /// Link cost in ETX × 16.
    pub link_cost: u32,
    pub last_heard: Instant,
    pub srtt: Option<Duration>,
    pub rto: Duration,
    pub in_flight: usize,
}

impl Node {
    /// A status report built by the owner (sensor states, corrected readings); the machine
    /// fills in its routing fields and queues it at status priority. The machine also sends
    /// the latest report every `status_interval`.
    pub fn submit_status(&mut self, now: Instant, status: NodeStatus) {
        self.status_template = Some(status);
        self.periodic_status(now);
    }

    pub(crate) fn queue_status(&mut self, now: Instant) {
        let status = self.build_status(now);
        self.enqueue(Message::Status(status), self.config.id, Dest::Up, 0);
    }

    /// The status this node would report now.
    pub fn build_status(&self, now: Instant) -> NodeStatus {
        let mut s = self.status_template.clone().unwrap_or(NodeStatus {
            node: self.config.id,
            boot_epoch: self.boot_epoch,
            uptime_s: 0,
            parent: None,
            rank: INFINITE_RANK,
            hops: u8::MAX,
            parent_link_quality: 0,
            queue_bytes: 0,
            frames_dropped: 0,
            max_condition_number: 0.0,
            sensors: Vec::new(),
        });
        s.node = self.config.id;
        s.boot_epoch = self.boot_epoch;
        if self.status_template.is_none() {
            s.uptime_s = now.saturating_duration_since(self.started).as_secs() as u32;
        }
        s.parent = self.parent;
        s.rank = self.rank;
        s.hops = self.hops;
        s.parent_link_quality = self
            .parent
            .and_then(|p| self.links.get(p))
            .map_or(0, |p| p.tx.quality());
        s.queue_bytes = self.queue_bytes() as u32;
        s.frames_dropped = self.stats.dropped.total().min(u64::from(u32::MAX)) as u32;
        for (sensor, next_seq, oldest) in self.ring.sensor_states() {
            if let Some(st) = s.sensors.iter_mut().find(|x| x.sensor == sensor) {
                st.oldest_retained_seq = oldest;
                if next_seq.wrapping_sub(st.next_seq) as i32 > 0 {
                    st.next_seq = next_seq;
                }
            } else if s.sensors.len() < MAX_SENSORS_PER_NODE {
                s.sensors.push(SensorStatus {
                    sensor,
                    next_seq,
                    oldest_retained_seq: oldest,
                    accel_params_version: 0,
                    gyro_params_version: 0,
                    corrected: None,
                });
            }
        }
        s.sensors.truncate(MAX_SENSORS_PER_NODE);
        s
    }

    /// Samples of this node's own sensors held for resend, not yet acknowledged end to end.
    pub fn unacked_samples(&self) -> u64 {
        self.ring.unacked()
    }

    /// End-to-end congestion window of own batches, and how many are in the network.
    pub fn e2e_window(&self) -> (f64, usize) {
        (self.ring.cwnd(), self.ring.in_network())
    }

    /// Current end-to-end resend timeout of own batches.
    pub fn e2e_rto(&self) -> Duration {
        self.ring.e2e_rto()
    }

    /// Bytes queued per sample origin in the uplink queue.
    pub fn uplink_flows(&self) -> Vec<(NodeId, usize)> {
        self.up.flow_bytes().collect()
    }

    /// The preferred parent (`None` while orphaned).
    pub fn parent(&self) -> Option<NodeId> {
        self.parent
    }

    /// The second-best parent, used when the preferred one fails.
    pub fn backup_parent(&self) -> Option<NodeId> {
        self.backup
    }

    /// Path cost to the gateway in ETX × 16 (`u16::MAX` = no route).
    pub fn rank(&self) -> u16 {
        self.rank
    }

    /// Hops to the gateway (`u8::MAX` = no route).
    pub fn hops(&self) -> u8 {
        self.hops
    }

    pub fn neighbors(&self) -> Vec<NeighborInfo> {
        self.links
            .iter()
            .map(|p| NeighborInfo {
                id: p.id,
                rank: p.advert.as_ref().map(|a| a.rank),
                hops: p.advert.as_ref().map(|a| a.hops),
                parent: p.advert.as_ref().and_then(|a| a.parent),
                link_cost: p.link_cost(),
                last_heard: p.last_heard,
                srtt: p.tx.rtt.srtt(),
                rto: p.tx.rtt.rto(),
                in_flight: p.tx.in_flight_len(),
            })
            .collect()
    }

    /// Downward routes: `(origin, next hop)`.
    pub fn routes(&self) -> Vec<(NodeId, NodeId)> {
        self.routes.iter().collect()
    }

    pub fn stats(&self) -> NodeStats {
        self.stats
    }

    /// Bytes queued for transmission (both directions) plus bytes in transmit windows.
    pub fn queue_bytes(&self) -> usize {
        self.up.bytes() + self.down.bytes() + self.links.in_flight_bytes()
    }

    /// Bytes queued for the uplink only (bounded by
    /// [`NodeConfig::effective_uplink_bytes`] ≤ `uplink_queue_bytes`).
    pub fn uplink_queue_bytes(&self) -> usize {
        self.up.bytes()
    }

    /// Bytes queued for the downlink only (bounded by `downlink_queue_bytes`).
    pub fn downlink_queue_bytes(&self) -> usize {
        self.down.bytes()
    }
}
