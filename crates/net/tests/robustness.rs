//! Untrusted input never panics, is counted, and the machines' timers never spin.

mod harness;

use borelink_net::{Gateway, GatewayConfig, Instant, Node, NodeConfig, NodeEvent};
use borelink_proto::{
    encode_frame, Beacon, EndToEndAck, Frame, LinkAck, Message, ParamAck, ParamOutcome, SeqRange,
    Triad, PROTOCOL_VERSION,
};
use proptest::prelude::*;

fn frame(sender: u16, receiver: Option<u16>, link_seq: u16, message: Message) -> Vec<u8> {
    encode_frame(&Frame {
        version: PROTOCOL_VERSION,
        sender,
        receiver,
        link_seq,
        message,
    })
    .unwrap()
}

fn arb_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (
            any::<u16>(),
            any::<u8>(),
            proptest::option::of(any::<u16>()),
            any::<u16>(),
            any::<u32>()
        )
            .prop_map(
                |(rank, hops, parent, seq, boot_epoch)| Message::Beacon(Beacon {
                    rank,
                    hops,
                    parent,
                    seq,
                    boot_epoch,
                    route_seq: 0
                })
            ),
        (any::<u16>(), any::<u32>()).prop_map(|(cumulative, selective)| Message::LinkAck(
            LinkAck {
                cumulative,
                selective
            }
        )),
        (
            any::<u16>(),
            any::<u8>(),
            any::<u32>(),
            any::<u32>(),
            proptest::collection::vec((any::<u32>(), any::<u32>()), 0..8)
        )
            .prop_map(
                |(origin, sensor, boot_epoch, cumulative, r)| Message::EndToEndAck(EndToEndAck {
                    origin,
                    sensor,
                    boot_epoch,
                    cumulative,
                    sack: r
                        .into_iter()
                        .map(|(start, end)| SeqRange { start, end })
                        .collect(),
                })
            ),
        (any::<u16>(), any::<u8>(), any::<u64>()).prop_map(|(node, sensor, version)| {
            Message::ParamAck(ParamAck {
                node,
                sensor,
                triad: Triad::Gyro,
                version,
                digest: [0; 16],
                outcome: ParamOutcome::Applied,
            })
        }),
        (any::<u16>(), any::<u64>()).prop_map(|(t, v)| Message::Params(harness::param_set(t, v))),
        // Batches with every header field at any value (a few origins and seqs near the
        // ends of their ranges, so batches overlap each other).
        (
            0u16..4,
            prop_oneof![0u32..64, (u32::MAX - 64)..=u32::MAX],
            0usize..20,
            prop_oneof![any::<u64>(), Just(u64::MAX), Just(0u64)],
            any::<u16>(),
            any::<u32>(),
        )
            .prop_map(|(origin, first_seq, n, ts, rate, epoch)| {
                let mut b = batch(origin, first_seq, n, ts, rate);
                b.boot_epoch = epoch % 3;
                Message::Samples(borelink_proto::CompactBatch::standalone(&b))
            }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
        let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
        n.handle_frame(Instant(1), &bytes);
        g.handle_frame(Instant(1), &bytes);
        while n.poll_transmit(Instant(2)).is_some() {}
        while g.poll_transmit(Instant(2)).is_some() {}
    }

    #[test]
    fn random_valid_frames_never_panic_and_timers_advance(
        frames in proptest::collection::vec((0u16..6, proptest::option::of(0u16..6), any::<u16>(), arb_message()), 1..40)
    ) {
        let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
        let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
        let mut now = Instant::ZERO;
        for (sender, receiver, seq, msg) in frames {
            now = now + std::time::Duration::from_millis(37);
            let bytes = frame(sender, receiver, seq, msg);
            n.handle_frame(now, &bytes);
            g.handle_frame(now, &bytes);
            for _ in 0..100 {
                if n.poll_transmit(now).is_none() { break; }
            }
            for _ in 0..100 {
                if g.poll_transmit(now).is_none() { break; }
            }
            while n.poll_event().is_some() {}
            while g.poll_event().is_some() {}
        }
        // After handling its timeout a machine's next timer lies in the future.
        for _ in 0..50 {
            let t = n.poll_timeout().unwrap();
            n.handle_timeout(t);
            while n.poll_transmit(t).is_some() {}
            prop_assert!(n.poll_timeout().unwrap() > t);
            let t = g.poll_timeout().unwrap();
            g.handle_timeout(t);
            while g.poll_transmit(t).is_some() {}
            prop_assert!(g.poll_timeout().unwrap() > t);
        }
    }
}

#[test]
fn corrupt_frames_are_counted() {
    let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
    let mut good = frame(
        2,
        Some(3),
        5,
        Message::LinkAck(LinkAck {
            cumulative: 1,
            selective: 0,
        }),
    );
    let mid = good.len() / 2;
    good[mid] ^= 0x40;
    n.handle_frame(Instant(1), &good);
    n.handle_frame(Instant(1), &[]);
    assert_eq!(n.stats().dropped.corrupt, 2);
    assert!(matches!(
        n.poll_event(),
        Some(NodeEvent::FrameDropped { .. })
    ));
}

#[test]
fn duplicate_parameter_sets_are_applied_once_and_re_acknowledged() {
    let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
    let beacon = Message::Beacon(Beacon {
        rank: 0,
        hops: 0,
        parent: None,
        seq: 1,
        boot_epoch: 1,
        route_seq: 0,
    });
    n.handle_frame(Instant(1), &frame(0, None, 0, beacon));
    assert_eq!(n.parent(), Some(0));
    let set = harness::param_set(3, 4);
    n.handle_frame(
        Instant(2),
        &frame(0, Some(3), 100, Message::Params(set.clone())),
    );
    n.handle_frame(
        Instant(3),
        &frame(0, Some(3), 101, Message::Params(set.clone())),
    );
    let received: Vec<_> = std::iter::from_fn(|| n.poll_event())
        .filter(|e| matches!(e, NodeEvent::ParamsReceived(_)))
        .collect();
    assert_eq!(received.len(), 1, "the retry is deduplicated");
    let ack = ParamAck {
        node: 3,
        sensor: 0,
        triad: Triad::Accel,
        version: 4,
        digest: [9; 16],
        outcome: ParamOutcome::Applied,
    };
    n.param_result(Instant(4), ack.clone());
    let sent_acks = |n: &mut Node, now: Instant| {
        let mut acks = 0;
        while let Some(t) = n.poll_transmit(now) {
            let f = borelink_proto::decode_datagram(&t.bytes).unwrap();
            if f.message == Message::ParamAck(ack.clone()) {
                acks += 1;
            }
        }
        acks
    };
    assert_eq!(sent_acks(&mut n, Instant(5)), 1);
    // A later retry (the ack was lost) is answered again without bothering the owner.
    n.handle_frame(Instant(6), &frame(0, Some(3), 102, Message::Params(set)));
    assert!(
        std::iter::from_fn(|| n.poll_event()).all(|e| !matches!(e, NodeEvent::ParamsReceived(_)))
    );
    assert_eq!(sent_acks(&mut n, Instant(7)), 1);
}

#[test]
fn a_different_set_with_a_seen_version_goes_to_the_owner() {
    let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
    let beacon = Message::Beacon(Beacon {
        rank: 0,
        hops: 0,
        parent: None,
        seq: 1,
        boot_epoch: 1,
        route_seq: 0,
    });
    n.handle_frame(Instant(1), &frame(0, None, 0, beacon));
    let genuine = harness::param_set(3, 4);
    n.handle_frame(
        Instant(2),
        &frame(0, Some(3), 100, Message::Params(genuine.clone())),
    );
    n.param_result(
        Instant(3),
        ParamAck {
            node: 3,
            sensor: 0,
            triad: Triad::Accel,
            version: 4,
            digest: [9; 16],
            outcome: ParamOutcome::Applied,
        },
    );
    // Same (sensor, triad, version), different body: never answered from memory.
    let mut forged = genuine.clone();
    forged.body.b[0] += 1.0;
    forged.signature.0[0] ^= 1;
    n.handle_frame(
        Instant(4),
        &frame(0, Some(3), 101, Message::Params(forged.clone())),
    );
    let received: Vec<_> = std::iter::from_fn(|| n.poll_event())
        .filter_map(|e| match e {
            NodeEvent::ParamsReceived(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(received, vec![genuine, forged]);
}

/// Valid COBS + CRC + header around a message that does not decode (unknown variant).
fn frame_with_bad_message(sender: u8, receiver: u8) -> Vec<u8> {
    // Receiver on the wire: its id + 1.
    let mut body = vec![PROTOCOL_VERSION, sender, receiver + 1, 5, 0x7f];
    let crc = borelink_proto::CRC32C.checksum(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    let mut out = Vec::new();
    borelink_proto::cobs::encode_into(&body, &mut out);
    out.push(0);
    out
}

#[test]
fn overheard_frames_are_checked_by_header_only() {
    let mut n = Node::new(NodeConfig::new(3), 1, Instant::ZERO);
    // For node 9: only the header is used (sender alive), the message is never parsed.
    n.handle_frame(Instant(1), &frame_with_bad_message(2, 9));
    assert_eq!(n.stats().frames_received, 1);
    assert_eq!(n.stats().dropped.corrupt, 0);
    // The same message addressed to this node is parsed and refused.
    n.handle_frame(Instant(2), &frame_with_bad_message(2, 3));
    assert_eq!(n.stats().frames_received, 1);
    assert_eq!(n.stats().dropped.corrupt, 1);
    // A corrupted overheard frame still fails the header's CRC check.
    let mut bad = frame_with_bad_message(2, 9);
    bad[2] ^= 0x40;
    n.handle_frame(Instant(3), &bad);
    assert_eq!(n.stats().dropped.corrupt, 2);
}

fn batch(
    origin: u16,
    first_seq: u32,
    n: usize,
    timestamp_ms: u64,
    rate_hz: u16,
) -> borelink_proto::SampleBatch {
    borelink_proto::SampleBatch {
        origin,
        sensor: 0,
        boot_epoch: 1,
        first_seq,
        timestamp_ms,
        rate_hz,
        kind: borelink_proto::SampleKind::Raw,
        accel_params_version: u64::MAX,
        gyro_params_version: u64::MAX,
        retained_span: Some(u32::MAX),
        samples: borelink_proto::Samples(
            (0..n)
                .map(|i| borelink_proto::QuantSample {
                    accel: [i as i32, i32::MIN, i32::MAX],
                    gyro: [0, 0, 0],
                    temp: 0,
                })
                .collect(),
        ),
    }
}

/// Extreme field values in CRC-valid batches (a timestamp near `u64::MAX`, seqs near
/// `u32::MAX`, overlapping what was delivered) are handled without a panic in any build
/// (this test also runs in CI's debug pass, where overflow checks are on).
#[test]
fn extreme_batch_fields_overlapping_delivered_data_never_panic() {
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let mut now = Instant::ZERO;
    let mut link_seq = 0u16;
    let mut send = |g: &mut Gateway, b: borelink_proto::SampleBatch| {
        now = now + std::time::Duration::from_millis(10);
        link_seq = link_seq.wrapping_add(1);
        g.handle_frame(
            now,
            &frame(
                5,
                Some(0),
                link_seq,
                Message::Samples(borelink_proto::CompactBatch::standalone(&b)),
            ),
        );
        while g.poll_transmit(now).is_some() {}
        while g.poll_event().is_some() {}
    };
    send(&mut g, batch(5, 0, 10, 0, 100));
    // Overlaps seqs 5..10 that were delivered: the new part is sliced off at seq 10.
    send(&mut g, batch(5, 5, 10, u64::MAX - 1, 1));
    send(&mut g, batch(5, 12, 10, u64::MAX, u16::MAX));
    // Seqs at the end of the space, overlapping each other.
    send(&mut g, batch(5, u32::MAX - 4, 10, u64::MAX, 1));
    send(&mut g, batch(5, u32::MAX - 8, 10, u64::MAX - 3, 7));
    send(&mut g, batch(6, u32::MAX, 3, u64::MAX, 0));
    assert!(g.poll_timeout().is_some());
}
