//! The string node's protocol machine: routing toward the gateway, relaying both ways,
//! hop-by-hop ARQ, bounded priority queues with per-origin fairness, and the origin's
//! end-to-end resend ring.

use crate::{Instant, NodeConfig, NodeEvent, Transmit};
use borelink_proto::{NodeStatus, ParamAck, SampleBatch};

/// A string node's protocol machine. See the crate docs for the driving contract.
pub struct Node {
    config: NodeConfig,
    boot_epoch: u32,
}

impl Node {
    /// A node that just booted with `boot_epoch` (persisted and incremented by the owner on
    /// every start). It knows no neighbours yet and joins by listening to beacons.
    pub fn new(config: NodeConfig, boot_epoch: u32, now: Instant) -> Self {
        let _ = now;
        Node { config, boot_epoch }
    }

    pub fn config(&self) -> &NodeConfig {
        &self.config
    }

    pub fn boot_epoch(&self) -> u32 {
        self.boot_epoch
    }

    /// A frame heard on the medium (datagram form, framing included).
    pub fn handle_frame(&mut self, now: Instant, bytes: &[u8]) {
        let _ = (now, bytes);
        todo!("net: handle_frame")
    }

    /// Called when `now >= poll_timeout()`.
    pub fn handle_timeout(&mut self, now: Instant) {
        let _ = now;
        todo!("net: handle_timeout")
    }

    /// The next frame to transmit, if any; call whenever the transmitter is free.
    pub fn poll_transmit(&mut self, now: Instant) -> Option<Transmit> {
        let _ = now;
        todo!("net: poll_transmit")
    }

    /// When `handle_timeout` must next be called.
    pub fn poll_timeout(&self) -> Option<Instant> {
        todo!("net: poll_timeout")
    }

    pub fn poll_event(&mut self) -> Option<NodeEvent> {
        todo!("net: poll_event")
    }

    /// A completed batch from one of this node's own sensors. Kept in the resend ring until
    /// the gateway acknowledges it end to end; the oldest are evicted (and reported as
    /// `NodeEvent::SamplesLost`) when the ring is full.
    pub fn submit_samples(&mut self, now: Instant, batch: SampleBatch) {
        let _ = (now, batch);
        todo!("net: submit_samples")
    }

    /// The owner's verdict on a `NodeEvent::ParamsReceived`: sent up to the gateway.
    pub fn param_result(&mut self, now: Instant, ack: ParamAck) {
        let _ = (now, ack);
        todo!("net: param_result")
    }

    /// A status report built by the owner (sensor states, corrected readings); the machine
    /// fills in its routing fields and queues it at status priority.
    pub fn submit_status(&mut self, now: Instant, status: NodeStatus) {
        let _ = (now, status);
        todo!("net: submit_status")
    }

    /// Samples of this node's own sensors held for resend, not yet acknowledged end to end.
    pub fn unacked_samples(&self) -> u64 {
        todo!("net: unacked_samples")
    }
}
