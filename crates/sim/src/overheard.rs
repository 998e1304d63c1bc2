//! Delivery of an intact frame (no bit flipped) to one receiver of a transmission, with
//! the overheard shortcut: most receptions on the string are unicast frames for another
//! station, which a node takes only as "that neighbour is alive". For those the frame's
//! header is checked once per transmission ([`borelink_net::peek_header`]) and the node
//! takes it through [`borelink_net::Node::overhear_known`] without the per-receiver
//! decode and without a `pump`, when that is provably what `handle_frame` + `pump` would
//! have done:
//!
//! - `overhear_known` accepts only a frame unicast to another node from a neighbour the
//!   node already knows, on unauthenticated links: it then changes nothing but a counter
//!   and the neighbour's last-heard time, which is no deadline (no event, no new
//!   transmission, the same `poll_timeout`).
//! - The pump is skipped only while the station's armed timer lies more than 1 µs ahead.
//!   Every input of a machine is followed by a pump that ran until the machine had nothing
//!   to transmit (or its transmitter was busy), and what a node may transmit with an
//!   unchanged state changes with time only at a deadline (a delayed link ack), which is
//!   its timer. A timer at `now` or `now + 1` (re-armed 1 µs late after a timeout that did
//!   not advance) means a deadline may be due: then the full path runs.
//!
//! The reports are byte-identical with and without the shortcut (`docs/PERFORMANCE.md`,
//! "Simulator reach"; `tests/determinism.rs` runs both).

use crate::engine::Sim;
use borelink_net::Instant;
use borelink_proto::FrameHeader;

/// The header of the frame being delivered: checked on first use, once per transmission.
#[derive(Default)]
pub(crate) struct IntactHeader(Option<Option<FrameHeader>>);

impl IntactHeader {
    fn get(&mut self, frame: &[u8]) -> Option<&FrameHeader> {
        self.0
            .get_or_insert_with(|| borelink_net::peek_header(frame))
            .as_ref()
    }
}

impl Sim {
    /// Hand an intact frame to station `r` and pump it, or take the overheard shortcut.
    pub(crate) fn deliver_intact(
        &mut self,
        r: usize,
        now: Instant,
        frame: &[u8],
        header: &mut IntactHeader,
    ) {
        if self.shortcut && self.overhear(r, now, frame, header) {
            return;
        }
        self.deliver(r, now, frame);
        self.pump(r);
    }

    /// The shortcut, when provably equivalent (module docs); `false`: take the full path.
    fn overhear(
        &mut self,
        r: usize,
        now: Instant,
        frame: &[u8],
        header: &mut IntactHeader,
    ) -> bool {
        let s = &mut self.st[r];
        if s.timer_at.is_none_or(|t| t <= self.now.saturating_add(1)) {
            return false;
        }
        let Some(h) = header.get(frame) else {
            return false;
        };
        if h.receiver.is_none_or(|to| to == s.id) {
            return false;
        }
        let Some(node) = s.node_mut() else {
            return false;
        };
        node.overhear_known(now, h)
    }
}
