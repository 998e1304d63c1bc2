//! Golden vectors: one frame of every message type, encoded, must equal the bytes written in
//! `docs/protocol.md` ("Golden vectors"), and those bytes must decode to the same frame. A
//! change of the wire format therefore fails here until the document is changed with it: a
//! deliberate act. `BORELINK_PRINT_GOLDEN=1 cargo test -p borelink-proto --test golden --
//! --nocapture` prints the current encodings for that edit.

use borelink_proto::{
    decode_datagram, encode_frame, Beacon, CommandAck, CommandBody, CommandOutcome, CompactBatch,
    CorrectedReading, EndToEndAck, Frame, LinkAck, Message, NodeCommand, NodeStatus, ParamAck,
    ParamBody, ParamOutcome, ParamSet, QuantSample, RejectReason, SampleBatch, SampleKind, Samples,
    SensorStatus, SeqRange, Signature, SignedCommand, StreamContext, Triad, PROTOCOL_VERSION,
};

mod golden_doc;
use golden_doc::{documented, hex, unhex};

/// The vectors' names and frames, in the document's order.
fn vectors() -> Vec<(&'static str, Frame)> {
    let frame = |sender, receiver, link_seq, message| Frame {
        version: PROTOCOL_VERSION,
        sender,
        receiver,
        link_seq,
        message,
    };
    let body = ParamBody {
        target: 3,
        sensor: 0,
        triad: Triad::Accel,
        version: 7,
        m: [
            [1.01, 0.002, -0.003],
            [0.001, 0.99, 0.004],
            [-0.002, 0.003, 1.02],
        ],
        b: [0.05, -0.12, 0.2],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.001, 0.0, -0.002],
        ref_temp_c: 25.0,
        key_id: [0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88],
    };
    let signature = Signature([0xa5; 32], [0x5a; 32]);
    let samples_batch = SampleBatch {
        origin: 3,
        sensor: 0,
        boot_epoch: 4,
        first_seq: 100,
        timestamp_ms: 5_000,
        rate_hz: 100,
        kind: SampleKind::Raw,
        accel_params_version: 7,
        gyro_params_version: 0,
        retained_span: Some(2_000),
        samples: Samples(
            (0..3)
                .map(|i| QuantSample {
                    accel: [12 + i, -7, 19_613 - i],
                    gyro: [1, -2 + i, 0],
                    temp: 2_500,
                })
                .collect(),
        ),
    };
    vec![
        (
            "beacon",
            frame(
                2,
                None,
                1,
                Message::Beacon(Beacon {
                    rank: 32,
                    hops: 2,
                    parent: Some(1),
                    seq: 9,
                    boot_epoch: 4,
                    route_seq: 300,
                }),
            ),
        ),
        (
            "samples",
            frame(
                3,
                Some(2),
                17,
                Message::Samples(CompactBatch::standalone(&samples_batch)),
            ),
        ),
        (
            // Steady state: the gateway holds the context (anchored at seq 40, 4 400 ms), so
            // the batch carries neither it nor its timestamp (derived: 4 400 + 60·10 ms).
            "samples_lean",
            frame(
                3,
                Some(2),
                17,
                Message::Samples(CompactBatch::compress(
                    &samples_batch,
                    &StreamContext {
                        anchor_seq: 40,
                        anchor_ms: 4_400,
                        ..StreamContext::of(&samples_batch)
                    },
                    1,
                    false,
                )),
            ),
        ),
        (
            "status",
            frame(
                3,
                Some(2),
                18,
                Message::Status(NodeStatus {
                    node: 3,
                    boot_epoch: 4,
                    uptime_s: 3_600,
                    parent: Some(2),
                    rank: 48,
                    hops: 3,
                    parent_link_quality: 240,
                    queue_bytes: 512,
                    frames_dropped: 1,
                    sensors: vec![SensorStatus {
                        sensor: 0,
                        next_seq: 103,
                        oldest_retained_seq: 0,
                        accel_params_version: 7,
                        gyro_params_version: 0,
                        corrected: Some(CorrectedReading {
                            accel: [0.0, 0.0, 9.80665],
                            gyro: [0.0, 0.5, 0.0],
                            temp_c: 25.0,
                        }),
                    }],
                    max_condition_number: 1000.0,
                }),
            ),
        ),
        (
            "params",
            frame(
                2,
                Some(3),
                40,
                Message::Params(ParamSet {
                    body: body.clone(),
                    signature,
                }),
            ),
        ),
        (
            "param_ack_applied",
            frame(
                3,
                Some(2),
                19,
                Message::ParamAck(ParamAck {
                    node: 3,
                    sensor: 0,
                    triad: Triad::Accel,
                    version: 7,
                    digest: [0x3c; 16],
                    outcome: ParamOutcome::Applied,
                }),
            ),
        ),
        (
            "param_ack_rejected",
            frame(
                3,
                Some(2),
                20,
                Message::ParamAck(ParamAck {
                    node: 3,
                    sensor: 1,
                    triad: Triad::Gyro,
                    version: 8,
                    digest: [0xc3; 16],
                    outcome: ParamOutcome::Rejected(RejectReason::IllConditioned),
                }),
            ),
        ),
        (
            "end_to_end_ack",
            frame(
                0,
                Some(1),
                5,
                Message::EndToEndAck(EndToEndAck {
                    origin: 3,
                    sensor: 0,
                    boot_epoch: 4,
                    cumulative: 100,
                    sack: vec![SeqRange {
                        start: 110,
                        end: 120,
                    }],
                }),
            ),
        ),
        (
            "link_ack",
            frame(
                2,
                Some(3),
                0,
                Message::LinkAck(LinkAck {
                    cumulative: 17,
                    selective: 0b101,
                }),
            ),
        ),
        (
            "command",
            frame(
                2,
                Some(3),
                41,
                Message::Command(SignedCommand {
                    body: CommandBody {
                        target: 3,
                        seq: 1_765_966_712_345,
                        command: NodeCommand::SetOutput {
                            sensor: 0,
                            kind: SampleKind::Corrected,
                        },
                        key_id: body.key_id,
                    },
                    signature,
                }),
            ),
        ),
        (
            "command_ack",
            frame(
                3,
                Some(2),
                21,
                Message::CommandAck(CommandAck {
                    node: 3,
                    seq: 1_765_966_712_345,
                    outcome: CommandOutcome::Rejected(RejectReason::StaleVersion),
                }),
            ),
        ),
    ]
}

#[test]
fn every_message_encodes_to_the_documented_bytes_and_back() {
    let vectors = vectors();
    if std::env::var_os("BORELINK_PRINT_GOLDEN").is_some() {
        for (name, frame) in &vectors {
            println!("{name} = {}", hex(&encode_frame(frame).unwrap()));
        }
    }
    let doc = documented("<!-- golden: frames -->");
    let names: Vec<&str> = doc.iter().map(|(n, _)| n.as_str()).collect();
    let want: Vec<&str> = vectors.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names, want,
        "the documented vectors are exactly these, in order"
    );
    for ((name, frame), (_, bytes)) in vectors.iter().zip(&doc) {
        let encoded = hex(&encode_frame(frame).unwrap());
        assert_eq!(
            &encoded, bytes,
            "{name}: the encoding differs from docs/protocol.md"
        );
        let decoded = decode_datagram(&unhex(bytes)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            &decoded, frame,
            "{name}: the documented bytes decode to another frame"
        );
    }
    // Every message type has a vector.
    let kinds: std::collections::HashSet<_> = vectors
        .iter()
        .map(|(_, f)| std::mem::discriminant(&f.message))
        .collect();
    assert_eq!(kinds.len(), 9, "one vector per message type at least");
}
