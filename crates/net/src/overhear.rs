//! The overheard-frame shortcut for a driver that delivers one intact frame to many
//! receivers (the simulator's broadcast medium): the frame's header is checked once per
//! transmission ([`peek_header`]) instead of once per receiver, and a node that already
//! knows the sender takes the frame without parsing it ([`Node::overhear_known`]). Both do
//! exactly what [`Node::handle_frame`] does for such a frame and nothing else, so a driver
//! using them behaves as one calling `handle_frame` (the simulator's reports are identical
//! byte for byte; `docs/PERFORMANCE.md`, "Simulator reach").

use crate::node::Node;
use crate::{wire, Instant};
use borelink_proto::FrameHeader;

/// The header of an intact datagram: COBS, CRC-32C and version checked exactly as
/// [`Node::handle_frame`] checks them (`None`: the frame would be dropped as corrupt).
pub fn peek_header(bytes: &[u8]) -> Option<FrameHeader> {
    wire::decode_header(bytes).ok()
}

impl Node {
    /// Take a frame whose [`peek_header`] is `header` as [`Node::handle_frame`] would, when
    /// that is provably only "a known neighbour is alive": the frame is unicast to another
    /// node, its sender is not this node and is already a neighbour (so hearing it evicts
    /// nothing), and links are not authenticated (no replay window to advance). Then it
    /// counts the frame received, refreshes the sender's last-heard time and returns `true`;
    /// nothing else changes (no event, no transmission, no timer: a neighbour's last-heard
    /// time is not a deadline). Otherwise it changes nothing and returns `false`: hand the
    /// bytes to `handle_frame`.
    pub fn overhear_known(&mut self, now: Instant, header: &FrameHeader) -> bool {
        let me = self.config.id;
        if self.link_auth.is_some()
            || header.sender == me
            || !wire::overheard(header, me)
            || self.links.get(header.sender).is_none()
        {
            return false;
        }
        self.stats.frames_received += 1;
        self.heard(now, header.sender);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NodeConfig;
    use borelink_proto::{Beacon, LinkAck, Message, PROTOCOL_VERSION};

    fn beacon(sender: u16) -> Vec<u8> {
        let b = Beacon {
            rank: 16,
            hops: 1,
            parent: None,
            seq: 1,
            boot_epoch: 1,
            route_seq: 1,
        };
        wire::encode(&wire::frame(sender, None, 0, Message::Beacon(b))).unwrap()
    }

    fn ack_frame(sender: u16, receiver: u16) -> Vec<u8> {
        wire::encode(&wire::frame(
            sender,
            Some(receiver),
            0,
            Message::LinkAck(LinkAck {
                cumulative: 0,
                selective: 0,
            }),
        ))
        .unwrap()
    }

    #[test]
    fn peek_header_checks_like_the_receiver() {
        let f = ack_frame(3, 4);
        let h = peek_header(&f).unwrap();
        assert_eq!(
            (h.version, h.sender, h.receiver),
            (PROTOCOL_VERSION, 3, Some(4))
        );
        let mut bad = f.clone();
        bad[2] ^= 0x10;
        assert!(peek_header(&bad).is_none());
    }

    #[test]
    fn only_known_senders_of_frames_for_others_are_taken() {
        let mut n = Node::new(NodeConfig::new(2), 1, Instant::ZERO);
        let t = Instant(1_000);
        let other = ack_frame(3, 4);
        let h = peek_header(&other).unwrap();
        // Sender unknown: not taken (hearing it would add a neighbour).
        assert!(!n.overhear_known(t, &h));
        assert_eq!(n.stats.frames_received, 0);
        n.handle_frame(t, &beacon(3));
        let before = n.stats.frames_received;
        // For this node, or broadcast, or from itself: not taken.
        for f in [ack_frame(3, 2), beacon(3), ack_frame(2, 4)] {
            assert!(!n.overhear_known(t, &peek_header(&f).unwrap()));
        }
        assert_eq!(n.stats.frames_received, before);
        let timeout = n.poll_timeout();
        assert!(n.overhear_known(Instant(2_000), &h));
        assert_eq!(n.stats.frames_received, before + 1);
        assert_eq!(n.links.get(3).unwrap().last_heard, Instant(2_000));
        assert_eq!(n.poll_timeout(), timeout);
    }

    #[test]
    fn same_state_as_handle_frame() {
        // Two nodes fed the same history, one through handle_frame, one through the
        // shortcut for the overheard frame: same statistics, neighbours and timers.
        let mut a = Node::new(NodeConfig::new(2), 1, Instant::ZERO);
        let mut b = Node::new(NodeConfig::new(2), 1, Instant::ZERO);
        for n in [&mut a, &mut b] {
            n.handle_frame(Instant(1_000), &beacon(3));
            while n.poll_event().is_some() {}
        }
        let f = ack_frame(3, 4);
        a.handle_frame(Instant(5_000), &f);
        assert!(b.overhear_known(Instant(5_000), &peek_header(&f).unwrap()));
        assert_eq!(a.stats, b.stats);
        assert_eq!(a.poll_timeout(), b.poll_timeout());
        assert_eq!(
            a.links.get(3).map(|p| p.last_heard),
            b.links.get(3).map(|p| p.last_heard)
        );
        assert_eq!(a.poll_event().is_some(), b.poll_event().is_some());
        assert_eq!(
            a.poll_transmit(Instant(5_000)),
            b.poll_transmit(Instant(5_000))
        );
    }
}
