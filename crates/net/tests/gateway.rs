//! The gateway machine fed frames directly: dedupe and epochs, ack budget, routes.

mod harness;

use borelink_net::{
    Duration, Gateway, GatewayConfig, GatewayEvent, Instant, LossReason, LostSamples,
};
use borelink_proto::{
    decode_datagram, encode_frame, Frame, Message, QuantSample, SampleBatch, SampleKind, Samples,
    PROTOCOL_VERSION,
};

fn batch(origin: u16, epoch: u32, first_seq: u32, n: usize) -> SampleBatch {
    SampleBatch {
        origin,
        sensor: 0,
        boot_epoch: epoch,
        first_seq,
        timestamp_ms: 0,
        rate_hz: 100,
        kind: SampleKind::Raw,
        accel_params_version: 0,
        gyro_params_version: 0,
        retained_span: None,
        samples: Samples(vec![QuantSample::default(); n]),
    }
}

fn up(sender: u16, seq: u16, b: SampleBatch) -> Vec<u8> {
    encode_frame(&Frame {
        version: PROTOCOL_VERSION,
        sender,
        receiver: Some(0),
        link_seq: seq,
        message: Message::Samples(borelink_proto::CompactBatch::standalone(&b)),
    })
    .unwrap()
}

fn drain(g: &mut Gateway, now: Instant) -> Vec<Frame> {
    let mut out = Vec::new();
    for _ in 0..10_000 {
        match g.poll_transmit(now) {
            Some(t) => out.push(decode_datagram(&t.bytes).unwrap()),
            None => break,
        }
    }
    out
}

#[test]
fn epochs_dedupe_and_acks() {
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let t = Instant(1_000);
    g.handle_frame(t, &up(1, 10, batch(5, 1, 0, 10)));
    g.handle_frame(t, &up(1, 11, batch(5, 1, 5, 10)));
    let evs: Vec<_> = std::iter::from_fn(|| g.poll_event()).collect();
    assert!(evs.contains(&GatewayEvent::NodeSeen {
        node: 5,
        boot_epoch: 1
    }));
    let delivered: usize = evs
        .iter()
        .map(|e| match e {
            GatewayEvent::Delivered(b) => b.samples.0.len(),
            _ => 0,
        })
        .sum();
    assert_eq!(delivered, 15, "overlap trimmed");
    assert_eq!(g.stats().duplicate_samples, 5);
    assert_eq!(g.routes(), vec![(1, 1), (5, 1)]);
    // The e2e ack goes down through neighbour 1.
    assert!(g.poll_timeout().unwrap() <= Instant(2_000));
    g.handle_timeout(Instant(2_000));
    let frames = drain(&mut g, Instant(2_000));
    let ack = frames
        .iter()
        .find_map(|f| match &f.message {
            Message::EndToEndAck(a) => Some((f.receiver, a.clone())),
            _ => None,
        })
        .expect("e2e ack sent");
    assert_eq!(ack.0, Some(1));
    assert_eq!((ack.1.origin, ack.1.cumulative), (5, 15));
    // A new epoch closes the old one (gap declared lost); stale frames are dropped.
    g.handle_frame(Instant(3_000), &up(1, 12, batch(5, 1, 30, 5)));
    g.handle_frame(Instant(3_000), &up(1, 13, batch(5, 2, 0, 4)));
    g.handle_frame(Instant(3_000), &up(1, 14, batch(5, 1, 15, 5)));
    let evs: Vec<_> = std::iter::from_fn(|| g.poll_event()).collect();
    assert!(evs.iter().any(|e| matches!(
        e,
        GatewayEvent::SamplesLost(LostSamples {
            origin: 5,
            boot_epoch: 1,
            first_seq: 15,
            count: 15,
            reason: LossReason::OriginRestarted,
            ..
        })
    )));
    assert!(evs.contains(&GatewayEvent::NodeSeen {
        node: 5,
        boot_epoch: 2
    }));
    assert_eq!(g.stream(5, 0).unwrap().boot_epoch, 2);
    assert_eq!(g.stats().dropped.duplicate, 1);
}

#[test]
fn e2e_acks_respect_the_air_time_budget() {
    let config = GatewayConfig::default();
    let budget_bytes_per_s = f64::from(config.link_bit_rate_bps) / 8.0
        * f64::from(config.e2e_ack_budget_percent)
        / 100.0;
    let mut g = Gateway::new(config, Instant::ZERO);
    let mut now = Instant(1_000);
    let mut ack_bytes = 0usize;
    // 100 origins each deliver one batch per 100 ms for 20 s; neighbour 1 acknowledges
    // every frame, so only the budget limits the acks.
    for round in 0..200u32 {
        for o in 1..=100u16 {
            g.handle_frame(
                now,
                &up(
                    1,
                    (round * 100 + u32::from(o)) as u16,
                    batch(o, 1, round * 4, 4),
                ),
            );
        }
        while g.poll_event().is_some() {}
        if g.poll_timeout().is_some_and(|t| t <= now) {
            g.handle_timeout(now);
        }
        let mut last_seq = None;
        for f in drain(&mut g, now) {
            if let Message::EndToEndAck(_) = f.message {
                ack_bytes += encode_frame(&f).unwrap().len();
                last_seq = Some(f.link_seq);
            }
        }
        if let Some(seq) = last_seq {
            let ack = Frame {
                version: PROTOCOL_VERSION,
                sender: 1,
                receiver: Some(0),
                link_seq: 0,
                message: Message::LinkAck(borelink_proto::LinkAck {
                    cumulative: seq,
                    selective: 0,
                }),
            };
            g.handle_frame(now, &encode_frame(&ack).unwrap());
        }
        now = now + Duration::from_millis(100);
    }
    let secs = 20.0;
    assert!(
        (ack_bytes as f64) <= budget_bytes_per_s * secs + 2.0 * budget_bytes_per_s + 300.0,
        "{ack_bytes} B of acks in {secs} s against a budget of {budget_bytes_per_s} B/s"
    );
    // The budget is used, not just the window: well over 16 acks went out.
    assert!(
        (ack_bytes as f64) >= 0.5 * budget_bytes_per_s * secs,
        "acks still flow: {ack_bytes} B, {} acks",
        g.stats().e2e_acks_sent
    );
}

#[test]
fn a_batch_stating_what_its_origin_still_holds_closes_older_gaps() {
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let t = Instant(1_000);
    g.handle_frame(t, &up(1, 1, batch(5, 1, 0, 10)));
    // [10, 30) never arrives; a batch from 30 on without the statement waits for it.
    g.handle_frame(t, &up(1, 2, batch(5, 1, 30, 10)));
    let s = g.stream(5, 0).unwrap();
    assert_eq!((s.next_expected, s.buffered), (10, 10));
    // The next batch says the origin holds only from 25 on: [10, 25) is gone, and what
    // is buffered behind the rest of the gap still waits for [25, 30).
    let mut b = batch(5, 1, 40, 10);
    b.retained_span = Some(15);
    g.handle_frame(t, &up(1, 3, b));
    let evs: Vec<_> = std::iter::from_fn(|| g.poll_event()).collect();
    assert!(evs.contains(&GatewayEvent::SamplesLost(LostSamples {
        origin: 5,
        sensor: 0,
        boot_epoch: 1,
        first_seq: 10,
        count: 15,
        reason: LossReason::RingOverflow,
    })));
    let s = g.stream(5, 0).unwrap();
    assert_eq!((s.next_expected, s.buffered, s.lost), (25, 20, 15));
}

/// Attack (a) of issue 11: a `ParamAck` for a pending push, claiming `Applied`, with a digest
/// that is not the signed set's (forged, or the node applied another body) is refused and
/// counted `ack_mismatch`; the push stays pending; the genuine ack then acknowledges it.
#[test]
fn a_param_ack_with_another_digest_is_refused_and_the_push_stays_pending() {
    use borelink_net::{DropReason, PushState};
    use borelink_proto::{ParamAck, ParamOutcome};
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let t = Instant(1_000);
    // Node 5 is heard (a route exists), then a set is pushed to it.
    g.handle_frame(t, &up(5, 10, batch(5, 1, 0, 1)));
    let set = harness::param_set(5, 3);
    let id = g.push_params(t, set.clone());
    assert!(drain(&mut g, t)
        .iter()
        .any(|f| matches!(&f.message, Message::Params(p) if *p == set)));
    let ack = |digest| {
        encode_frame(&Frame {
            version: PROTOCOL_VERSION,
            sender: 5,
            receiver: Some(0),
            link_seq: 11,
            message: Message::ParamAck(ParamAck {
                node: 5,
                sensor: set.body.sensor,
                triad: set.body.triad,
                version: set.body.version,
                digest,
                outcome: ParamOutcome::Applied,
            }),
        })
        .unwrap()
    };
    while g.poll_event().is_some() {}
    let genuine = borelink_params::digest(&set.body);
    let mut other = genuine;
    other[15] ^= 0x80;
    g.handle_frame(Instant(2_000), &ack(other));
    assert_eq!(g.push_state(id), Some(PushState::Pending { attempts: 1 }));
    assert_eq!(g.stats().dropped.ack_mismatch, 1);
    let evs: Vec<_> = std::iter::from_fn(|| g.poll_event()).collect();
    assert!(evs.contains(&GatewayEvent::FrameDropped {
        reason: DropReason::AckMismatch
    }));
    assert!(!evs.iter().any(|e| matches!(
        e,
        GatewayEvent::PushUpdate {
            state: PushState::Acknowledged(_),
            ..
        }
    )));
    // Another link seq (the first was a new frame on the link, not a duplicate).
    let mut bytes = decode_datagram(&ack(genuine)).unwrap();
    bytes.link_seq = 12;
    g.handle_frame(Instant(3_000), &encode_frame(&bytes).unwrap());
    assert_eq!(
        g.push_state(id).map(|s| s.as_str()),
        Some("applied"),
        "{:?}",
        g.push_state(id)
    );
}
