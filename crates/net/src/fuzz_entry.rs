//! Fuzzing harness body (not a stable API): the function the `fuzz/` target `net_rx` calls
//! and the corpus replay test (`tests/fuzz_corpus.rs`) runs every committed corpus file
//! through. See `docs/fuzzing.md`.
//!
//! The input is a script of received frames, fed to a [`Node`] (id 3) and a [`Gateway`]
//! alike. Each record is `ctl, len, body[len]` (a short tail is taken as it is):
//! - `ctl & 0x80` clear: `body` is a postcard frame body, sealed with a valid CRC-32C and COBS
//!   ([`borelink_proto::fuzz_entry::seal`]) so the handlers are reached; set: `body` goes to
//!   `handle_frame` raw.
//! - `ctl & 0x40` set: after the frame, time jumps to each machine's `poll_timeout` (if at
//!   most a minute away) and `handle_timeout` runs.
//! - `ctl & 0x3f`: milliseconds × 10 the clock advances before the frame.
//!
//! After every record both machines are drained (transmits, bounded; events) like a driver.

use std::vec::Vec;

use borelink_proto::fuzz_entry::seal;

use crate::{Gateway, GatewayConfig, Instant, Node, NodeConfig};

/// The longest wait for a timer a record may ask for, microseconds.
const MAX_JUMP_US: u64 = 60_000_000;

/// Target `net_rx`.
pub fn net_rx(data: &[u8]) {
    let mut node = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
    let mut gw = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let mut now = Instant::ZERO;
    let mut rest = data;
    while let [ctl, tail @ ..] = rest {
        let (len, tail) = match tail {
            [len, tail @ ..] => (usize::from(*len).min(tail.len()), tail),
            [] => (0, tail),
        };
        let (body, tail) = tail.split_at(len);
        rest = tail;

        now = Instant(now.0 + u64::from(ctl & 0x3f) * 10_000);
        let bytes: Vec<u8> = if ctl & 0x80 == 0 {
            seal(body)
        } else {
            body.to_vec()
        };
        node.handle_frame(now, &bytes);
        gw.handle_frame(now, &bytes);
        if ctl & 0x40 != 0 {
            // The clock stays monotonic for both machines; a timer more than a minute away
            // is not waited for.
            if let Some(t) = node.poll_timeout().filter(|t| t.0 <= now.0 + MAX_JUMP_US) {
                now = now.max(t);
                node.handle_timeout(now);
            }
            if let Some(t) = gw.poll_timeout().filter(|t| t.0 <= now.0 + MAX_JUMP_US) {
                now = now.max(t);
                gw.handle_timeout(now);
            }
        }
        drain(&mut node, &mut gw, now);
    }
}

fn drain(node: &mut Node, gw: &mut Gateway, now: Instant) {
    for _ in 0..64 {
        if node.poll_transmit(now).is_none() {
            break;
        }
    }
    for _ in 0..64 {
        if gw.poll_transmit(now).is_none() {
            break;
        }
    }
    while node.poll_event().is_some() {}
    while gw.poll_event().is_some() {}
}
