//! The surface gateway's protocol machine: rank-0 beacons, deduplication by
//! (origin, boot epoch, seq), per-origin gap tracking and in-order delivery, end-to-end
//! acks, and parameter pushes with retries until acknowledged or failed.

use crate::{GatewayConfig, GatewayEvent, Instant, PushId, PushState, Transmit};
use borelink_proto::ParamSet;

/// The gateway's protocol machine. See the crate docs for the driving contract.
pub struct Gateway {
    config: GatewayConfig,
}

impl Gateway {
    pub fn new(config: GatewayConfig, now: Instant) -> Self {
        let _ = now;
        Gateway { config }
    }

    pub fn config(&self) -> &GatewayConfig {
        &self.config
    }

    pub fn handle_frame(&mut self, now: Instant, bytes: &[u8]) {
        let _ = (now, bytes);
        todo!("net: handle_frame")
    }

    pub fn handle_timeout(&mut self, now: Instant) {
        let _ = now;
        todo!("net: handle_timeout")
    }

    pub fn poll_transmit(&mut self, now: Instant) -> Option<Transmit> {
        let _ = now;
        todo!("net: poll_transmit")
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        todo!("net: poll_timeout")
    }

    pub fn poll_event(&mut self) -> Option<GatewayEvent> {
        todo!("net: poll_event")
    }

    /// Start pushing a signed parameter set to `set.body.target`; retried until the node
    /// acknowledges or the deadline passes. Progress comes as `GatewayEvent::PushUpdate`.
    pub fn push_params(&mut self, now: Instant, set: ParamSet) -> PushId {
        let _ = (now, set);
        todo!("net: push_params")
    }

    pub fn push_state(&self, id: PushId) -> Option<PushState> {
        let _ = id;
        todo!("net: push_state")
    }
}
