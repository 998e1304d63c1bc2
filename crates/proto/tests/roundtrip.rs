//! Round-trip of every message variant through the datagram and streaming decoders.

mod strategies;

use borelink_proto::*;
use proptest::prelude::*;
use strategies::*;

fn check(frame: &Frame) -> Result<(), TestCaseError> {
    let bytes = encode_frame(frame).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert!(bytes.len() <= MAX_FRAME_LEN);
    prop_assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
    prop_assert_eq!(&decode_datagram(&bytes).unwrap(), frame);
    let mut d = FrameDecoder::new();
    let got: Vec<_> = d.push(&bytes).collect();
    prop_assert_eq!(got, vec![Ok(frame.clone())]);
    Ok(())
}

fn wrap(message: Message) -> Frame {
    Frame {
        version: PROTOCOL_VERSION,
        sender: 5,
        receiver: Some(4),
        link_seq: 77,
        message,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn any_frame_round_trips(f in frame()) { check(&f)?; }

    #[test]
    fn beacon_round_trips(m in beacon()) { check(&wrap(Message::Beacon(m)))?; }

    #[test]
    fn samples_round_trip(m in compact_batch()) { check(&wrap(Message::Samples(m)))?; }

    /// Any batch under any context (fitting or not, carried or not, any generation)
    /// resolves to itself, through the wire, under the context the sender used; a batch
    /// that carries no context is refused without one.
    #[test]
    fn compressed_batches_resolve_to_themselves(
        b in sample_batch(),
        ctx in stream_context(),
        gen in any::<u8>(),
        carry in any::<bool>(),
    ) {
        let c = CompactBatch::compress(&b, &ctx, gen, carry);
        let f = wrap(Message::Samples(c.clone()));
        check(&f)?;
        let Message::Samples(back) = decode_datagram(&encode_frame(&f).unwrap()).unwrap().message else {
            unreachable!()
        };
        prop_assert_eq!(back.context_gen, gen % CONTEXT_GEN_MOD);
        let held = if ctx.fits(&b) { ctx } else { StreamContext::of(&b) };
        prop_assert_eq!(back.resolve(Some(&held)), Ok(b.clone()));
        if back.context.is_none() {
            prop_assert_eq!(back.resolve(None), Err(ResolveError::NoContext));
        } else {
            prop_assert_eq!(back.resolve(None), Ok(b));
        }
    }

    /// A wire batch with arbitrary fields resolves or is refused with an error; never a
    /// panic, never a wrapped timestamp.
    #[test]
    fn arbitrary_wire_batches_resolve_or_refuse(c in compact_batch(), held in stream_context()) {
        if let Ok(b) = c.resolve(Some(&held)) {
            let ctx = c.context.unwrap_or(held);
            if c.timestamp_ms.is_none() {
                prop_assert!(b.timestamp_ms >= ctx.anchor_ms);
                prop_assert_eq!(Ok(b.timestamp_ms), ctx.derive(c.first_seq));
            }
        }
    }

    #[test]
    fn status_round_trips(m in node_status()) { check(&wrap(Message::Status(m)))?; }

    #[test]
    fn params_round_trip(m in param_set()) { check(&wrap(Message::Params(m)))?; }

    #[test]
    fn param_ack_round_trips(m in param_ack()) { check(&wrap(Message::ParamAck(m)))?; }

    #[test]
    fn e2e_ack_round_trips(m in end_to_end_ack()) { check(&wrap(Message::EndToEndAck(m)))?; }

    #[test]
    fn link_ack_round_trips(m in link_ack()) { check(&wrap(Message::LinkAck(m)))?; }

    #[test]
    fn command_round_trips(m in signed_command()) { check(&wrap(Message::Command(m)))?; }

    #[test]
    fn command_ack_round_trips(m in command_ack()) { check(&wrap(Message::CommandAck(m)))?; }

    #[test]
    fn command_signing_bytes_differ_when_the_body_does(a in signed_command(), b in signed_command()) {
        prop_assert_eq!(a.body == b.body, a.body.signing_bytes() == b.body.signing_bytes());
    }

    #[test]
    fn signing_bytes_differ_when_the_body_does(a in param_body(), b in param_body()) {
        prop_assert_eq!(a == b, a.signing_bytes() == b.signing_bytes());
    }

    /// Samples also survive a human-readable format (JSON) as a plain array.
    #[test]
    fn samples_json_round_trip(s in samples()) {
        let json = serde_json::to_string(&s).unwrap();
        let back: Samples = serde_json::from_str(&json).unwrap();
        prop_assert_eq!(back, s);
    }
}

#[test]
fn enum_variant_indices_are_append_only() {
    // postcard encodes a variant by its declaration index: pin them so a reorder fails here.
    let tag = |m: Message| encode_tag(&wrap(m));
    fn encode_tag(f: &Frame) -> u8 {
        let bytes = postcard::to_allocvec(f).unwrap();
        // version(1) sender(1) receiver id + 1 (1) link_seq(1)
        bytes[4]
    }
    let b = Beacon {
        rank: 0,
        hops: 0,
        parent: None,
        seq: 0,
        boot_epoch: 0,
        route_seq: 0,
    };
    assert_eq!(tag(Message::Beacon(b)), 0);
    assert_eq!(
        tag(Message::LinkAck(LinkAck {
            cumulative: 0,
            selective: 0
        })),
        6
    );
    assert_eq!(
        postcard::to_allocvec(&RejectReason::Malformed).unwrap(),
        [9]
    );
    assert_eq!(
        postcard::to_allocvec(&RejectReason::Implausible).unwrap(),
        [10]
    );
    assert_eq!(
        postcard::to_allocvec(&RejectReason::VersionOutOfRange).unwrap(),
        [11]
    );
    assert_eq!(
        postcard::to_allocvec(&ParamOutcome::Rejected(RejectReason::UnknownKey)).unwrap(),
        [1, 1]
    );
    assert_eq!(postcard::to_allocvec(&Triad::Gyro).unwrap(), [1]);
    assert_eq!(postcard::to_allocvec(&SampleKind::Corrected).unwrap(), [1]);
}

#[test]
fn decoding_enforces_vec_bounds() {
    // A status with one sensor too many, encoded by hand (encode_frame refuses it).
    let sensor = SensorStatus {
        sensor: 0,
        next_seq: 1,
        oldest_retained_seq: 0,
        accel_params_version: 0,
        gyro_params_version: 0,
        corrected: None,
    };
    let status = NodeStatus {
        node: 1,
        boot_epoch: 1,
        uptime_s: 1,
        parent: Some(0),
        rank: 16,
        hops: 1,
        parent_link_quality: 255,
        queue_bytes: 0,
        frames_dropped: 0,
        max_condition_number: 1e3,
        sensors: vec![sensor; MAX_SENSORS_PER_NODE + 1],
    };
    let f = wrap(Message::Status(status));
    assert!(matches!(
        encode_frame(&f),
        Err(EncodeError::BoundExceeded { .. })
    ));
    let mut payload = postcard::to_allocvec(&f).unwrap();
    payload.extend_from_slice(&CRC32C.checksum(&payload).to_le_bytes());
    let mut wire = Vec::new();
    cobs::encode_into(&payload, &mut wire);
    // Rejected while reading the sequence (before allocating), as malformed input.
    assert!(matches!(
        decode_datagram(&wire),
        Err(DecodeError::Malformed(_))
    ));
}
