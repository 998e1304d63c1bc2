//! Fuzzing harness bodies (not a stable API): the functions the `fuzz/` targets `net_rx` and
//! `net_rx_auth` call and the corpus replay test (`tests/fuzz_corpus.rs`) runs every
//! committed corpus file through. See `docs/fuzzing.md`.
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

use std::collections::BTreeMap;
use std::vec::Vec;

use borelink_auth::{MasterKey, DOWN, UP};
use borelink_proto::fuzz_entry::seal;
use borelink_proto::{Beacon, Message, NodeId};

use crate::linkauth::{LinkAuth, LinkKeys};
use crate::{Duration, Gateway, GatewayAuth, GatewayConfig, Instant, Node, NodeAuth, NodeConfig};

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

/// The fixed master key of target `net_rx_auth` (a test key: the harness must be able to
/// seal what the machines accept).
pub const FUZZ_MASTER: [u8; 32] = [0x42; 32];
/// Most senders the `net_rx_auth` harness seals for (each a link state of its own).
const MAX_FUZZ_SENDERS: usize = 16;

/// Target `net_rx_auth`: the same script as [`net_rx`] fed to a node (id 3) and a gateway
/// that both run with `[auth]` under [`FUZZ_MASTER`]. A record with `ctl & 0x80` clear has
/// its body decoded as a frame and sealed as its claimed sender would: the message's
/// end-to-end tag (its origin's key up, its target's key down; a wrong tag when
/// `ctl & 0x20` is set) and the link tag under that sender's boot epoch and counter, a
/// beacon first for a sender not heard yet; so the fuzzer reaches the handlers behind both
/// checks. A body that does not decode is sent with a CRC (refused `missing_tag`); one with
/// `ctl & 0x80` set goes to `handle_frame` raw. `ctl & 0x40`: timers as in [`net_rx`];
/// `ctl & 0x1f`: milliseconds × 10 the clock advances before the frame.
pub fn net_rx_auth(data: &[u8]) {
    let master = MasterKey::from_bytes(FUZZ_MASTER);
    let node_cfg = NodeConfig {
        auth: Some(NodeAuth {
            keys: master.node_keys(3),
            also_accept: None,
        }),
        ..NodeConfig::new(3)
    };
    let mut node = Node::new(node_cfg, 1, Instant::ZERO);
    let gw_cfg = GatewayConfig {
        auth: Some(GatewayAuth {
            master: master.clone(),
            also_accept: None,
        }),
        ..GatewayConfig::default()
    };
    let mut gw = Gateway::new(gw_cfg, Instant::ZERO);
    let mut senders: BTreeMap<NodeId, LinkAuth> = BTreeMap::new();
    let mut now = Instant::ZERO;
    let mut rest = data;
    while let [ctl, tail @ ..] = rest {
        let (len, tail) = match tail {
            [len, tail @ ..] => (usize::from(*len).min(tail.len()), tail),
            [] => (0, tail),
        };
        let (body, tail) = tail.split_at(len);
        rest = tail;

        now = Instant(now.0 + u64::from(ctl & 0x1f) * 10_000);
        let frames: Vec<Vec<u8>> = if ctl & 0x80 == 0 {
            sealed_as_sender(&master, &mut senders, body, ctl & 0x20 != 0)
                .unwrap_or_else(|| vec![seal(body)])
        } else {
            vec![body.to_vec()]
        };
        for bytes in &frames {
            node.handle_frame(now, bytes);
            gw.handle_frame(now, bytes);
        }
        if ctl & 0x40 != 0 {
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

/// `body` (a postcard frame) sealed as its claimed sender would send it (a beacon of that
/// sender first if it is new), or `None` if it is not a frame.
fn sealed_as_sender(
    master: &MasterKey,
    senders: &mut BTreeMap<NodeId, LinkAuth>,
    body: &[u8],
    wrong_e2e: bool,
) -> Option<Vec<Vec<u8>>> {
    let frame = borelink_proto::decode_datagram(&seal(body)).ok()?;
    let sender = frame.sender;
    let keys = || LinkKeys {
        send: master.link_key(),
        also_accept: None,
    };
    let mut out = Vec::new();
    let beacon_epoch = match &frame.message {
        Message::Beacon(b) if frame.receiver.is_none() => Some(b.boot_epoch),
        _ => None,
    };
    if !senders.contains_key(&sender) && senders.len() >= MAX_FUZZ_SENDERS {
        return None;
    }
    let stale = Duration::from_secs(20);
    match (senders.get(&sender), beacon_epoch) {
        // A beacon of another epoch: that sender rebooted.
        (Some(_), Some(e)) => {
            senders.insert(sender, LinkAuth::new(sender, e, keys(), 8, stale));
        }
        (Some(_), None) => {}
        (None, e) => {
            let epoch = e.unwrap_or(1);
            let mut la = LinkAuth::new(sender, epoch, keys(), 8, stale);
            if e.is_none() {
                let b = crate::wire::frame(
                    sender,
                    None,
                    0,
                    Message::Beacon(Beacon {
                        rank: 16,
                        hops: 1,
                        parent: Some(0),
                        seq: 0,
                        boot_epoch: epoch,
                        route_seq: 0,
                    }),
                );
                out.push(la.seal(&crate::wire::encode(&b).ok()?)?);
            }
            senders.insert(sender, la);
        }
    }
    let la = senders.get_mut(&sender)?;
    let direction_key = match &frame.message {
        Message::Params(s) => Some((DOWN, s.body.target)),
        Message::Command(c) => Some((DOWN, c.body.target)),
        Message::EndToEndAck(a) => Some((DOWN, a.origin)),
        m => crate::relay::upward_origin(m).map(|o| (UP, o)),
    };
    let plain = match direction_key {
        None => crate::wire::encode(&frame).ok()?,
        Some((direction, id)) => {
            let mut msg = crate::wire::encode_message(&frame.message).ok()?;
            let mut tag = master.e2e_key(id).tag(direction, &msg);
            if wrong_e2e {
                tag[0] ^= 1;
            }
            msg.extend_from_slice(&tag);
            crate::wire::encode_with_body(sender, frame.receiver, frame.link_seq, &msg).ok()?
        }
    };
    out.push(la.seal(&plain)?);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GatewayEvent;
    use borelink_proto::{QuantSample, SampleBatch, SampleKind, Samples};

    /// A record body: the postcard bytes of `frame` (its datagram without COBS and CRC).
    fn body_of(frame: &borelink_proto::Frame) -> Vec<u8> {
        let mut dg = crate::wire::encode(frame).unwrap();
        dg.pop();
        let n = borelink_proto::cobs::decode_in_place(&mut dg).unwrap();
        dg.truncate(n - 4);
        dg
    }

    /// The harness's sealing is what the machines accept: a batch sealed as node 1 is
    /// delivered by the gateway, the same with a wrong end-to-end tag is counted.
    #[test]
    fn the_auth_harness_reaches_the_handlers() {
        let master = MasterKey::from_bytes(FUZZ_MASTER);
        let mut gw = Gateway::new(
            GatewayConfig {
                auth: Some(GatewayAuth {
                    master: master.clone(),
                    also_accept: None,
                }),
                ..GatewayConfig::default()
            },
            Instant::ZERO,
        );
        let batch = |first_seq| {
            crate::wire::frame(
                1,
                Some(0),
                first_seq as u16,
                Message::Samples(borelink_proto::CompactBatch::standalone(&SampleBatch {
                    origin: 1,
                    sensor: 0,
                    boot_epoch: 1,
                    first_seq,
                    timestamp_ms: 0,
                    rate_hz: 10,
                    kind: SampleKind::Raw,
                    accel_params_version: 0,
                    gyro_params_version: 0,
                    retained_span: None,
                    samples: Samples(vec![QuantSample::default(); 5]),
                })),
            )
        };
        let mut senders = BTreeMap::new();
        let t = Instant(1_000);
        for (first, wrong) in [(0, false), (5, true)] {
            let frames = sealed_as_sender(&master, &mut senders, &body_of(&batch(first)), wrong)
                .expect("a frame");
            for f in &frames {
                gw.handle_frame(t, f);
            }
        }
        let delivered = std::iter::from_fn(|| gw.poll_event())
            .filter(|e| matches!(e, GatewayEvent::Delivered(_)))
            .count();
        assert_eq!(delivered, 1);
        let dropped = gw.stats().dropped;
        assert_eq!(dropped.bad_e2e_tag, 1);
        assert_eq!(
            dropped.unknown_sender + dropped.bad_link_tag + dropped.replay,
            0
        );
        // Not a frame: sent with a CRC instead (refused `missing_tag` by the machines).
        assert!(sealed_as_sender(&master, &mut senders, &[0xff, 0x00], false).is_none());
    }
}
