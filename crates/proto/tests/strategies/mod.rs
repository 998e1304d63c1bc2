//! proptest strategies for every message type (shared by the integration tests).
#![allow(dead_code)]

use borelink_proto::*;
use proptest::collection::vec;
use proptest::prelude::*;

/// Any f32 bit pattern except NaN (NaN != NaN would break equality checks).
pub fn f32_any() -> impl Strategy<Value = f32> {
    any::<u32>()
        .prop_map(f32::from_bits)
        .prop_filter("not NaN", |v| !v.is_nan())
}

pub fn quant_sample() -> impl Strategy<Value = QuantSample> {
    prop_oneof![
        // full i32 range
        (any::<[i32; 3]>(), any::<[i32; 3]>(), any::<i32>())
            .prop_map(|(accel, gyro, temp)| QuantSample { accel, gyro, temp }),
        // realistic: small noise around typical values
        (
            [-40i32..40, -40..40, 19_573..19_653],
            [-20i32..20, -20..20, -20..20],
            2490i32..2510
        )
            .prop_map(|(accel, gyro, temp)| QuantSample { accel, gyro, temp }),
    ]
}

pub fn samples() -> impl Strategy<Value = Samples> {
    prop_oneof![
        vec(quant_sample(), 0..=MAX_SAMPLES_PER_BATCH),
        // constant channels
        (quant_sample(), 0..=MAX_SAMPLES_PER_BATCH).prop_map(|(s, n)| std::vec![s; n]),
    ]
    .prop_map(Samples)
}

pub fn sample_kind() -> impl Strategy<Value = SampleKind> {
    prop_oneof![Just(SampleKind::Raw), Just(SampleKind::Corrected)]
}

pub fn triad() -> impl Strategy<Value = Triad> {
    prop_oneof![Just(Triad::Accel), Just(Triad::Gyro)]
}

pub fn beacon() -> impl Strategy<Value = Beacon> {
    (
        any::<u16>(),
        any::<u8>(),
        any::<Option<u16>>(),
        any::<u16>(),
        any::<u32>(),
        any::<u16>(),
    )
        .prop_map(|(rank, hops, parent, seq, boot_epoch, route_seq)| Beacon {
            rank,
            hops,
            parent,
            seq,
            boot_epoch,
            route_seq,
        })
}

pub fn stream_context() -> impl Strategy<Value = StreamContext> {
    (
        sample_kind(),
        prop_oneof![
            Just(0u32),
            Just(1),
            Just(100_000),
            Just(u32::MAX),
            any::<u32>()
        ],
        any::<u64>(),
        any::<u64>(),
        any::<u32>(),
        prop_oneof![Just(0u64), Just(u64::MAX), any::<u64>()],
    )
        .prop_map(
            |(kind, rate_mhz, accel_params_version, gyro_params_version, anchor_seq, anchor_ms)| {
                StreamContext {
                    kind,
                    rate_mhz,
                    accel_params_version,
                    gyro_params_version,
                    anchor_seq,
                    anchor_ms,
                }
            },
        )
}

/// Any wire batch: every presence combination, any sensor (escaped or not), extreme values.
pub fn compact_batch() -> impl Strategy<Value = CompactBatch> {
    (
        sample_batch(),
        0..CONTEXT_GEN_MOD,
        proptest::option::of(stream_context()),
        any::<Option<u64>>(),
    )
        .prop_map(|(b, context_gen, context, timestamp_ms)| CompactBatch {
            context_gen,
            context,
            timestamp_ms,
            ..CompactBatch::standalone(&b)
        })
}

pub fn sample_batch() -> impl Strategy<Value = SampleBatch> {
    (
        (
            any::<u16>(),
            any::<u8>(),
            any::<u32>(),
            any::<u32>(),
            any::<u64>(),
        ),
        (
            any::<u16>(),
            sample_kind(),
            any::<u64>(),
            any::<u64>(),
            any::<Option<u32>>(),
        ),
        samples(),
    )
        .prop_map(
            |(
                (origin, sensor, boot_epoch, first_seq, timestamp_ms),
                (rate_hz, kind, accel_params_version, gyro_params_version, retained_span),
                samples,
            )| SampleBatch {
                origin,
                sensor,
                boot_epoch,
                first_seq,
                timestamp_ms,
                rate_hz,
                kind,
                accel_params_version,
                gyro_params_version,
                retained_span,
                samples,
            },
        )
}

pub fn corrected_reading() -> impl Strategy<Value = CorrectedReading> {
    (
        [f32_any(), f32_any(), f32_any()],
        [f32_any(), f32_any(), f32_any()],
        f32_any(),
    )
        .prop_map(|(accel, gyro, temp_c)| CorrectedReading {
            accel,
            gyro,
            temp_c,
        })
}

pub fn sensor_status() -> impl Strategy<Value = SensorStatus> {
    (
        any::<u8>(),
        any::<u32>(),
        any::<u32>(),
        any::<u64>(),
        any::<u64>(),
        proptest::option::of(corrected_reading()),
    )
        .prop_map(
            |(sensor, next_seq, oldest_retained_seq, apv, gpv, corrected)| SensorStatus {
                sensor,
                next_seq,
                oldest_retained_seq,
                accel_params_version: apv,
                gyro_params_version: gpv,
                corrected,
            },
        )
}

pub fn node_status() -> impl Strategy<Value = NodeStatus> {
    (
        (
            any::<u16>(),
            any::<u32>(),
            any::<u32>(),
            any::<Option<u16>>(),
            any::<u16>(),
        ),
        (any::<u8>(), any::<u8>(), any::<u32>(), any::<u32>()),
        (vec(sensor_status(), 0..=MAX_SENSORS_PER_NODE), f32_any()),
    )
        .prop_map(
            |(
                (node, boot_epoch, uptime_s, parent, rank),
                (hops, parent_link_quality, queue_bytes, frames_dropped),
                (sensors, max_condition_number),
            )| NodeStatus {
                node,
                boot_epoch,
                uptime_s,
                parent,
                rank,
                hops,
                parent_link_quality,
                queue_bytes,
                frames_dropped,
                max_condition_number,
                sensors,
            },
        )
}

fn mat3() -> impl Strategy<Value = [[f32; 3]; 3]> {
    [
        [f32_any(), f32_any(), f32_any()],
        [f32_any(), f32_any(), f32_any()],
        [f32_any(), f32_any(), f32_any()],
    ]
}

pub fn param_body() -> impl Strategy<Value = ParamBody> {
    (
        (any::<u16>(), any::<u8>(), triad(), any::<u64>()),
        (mat3(), [f32_any(), f32_any(), f32_any()]),
        (
            mat3(),
            [f32_any(), f32_any(), f32_any()],
            f32_any(),
            any::<[u8; 8]>(),
        ),
    )
        .prop_map(
            |((target, sensor, triad, version), (m, b), (m_per_c, b_per_c, ref_temp_c, key_id))| {
                ParamBody {
                    target,
                    sensor,
                    triad,
                    version,
                    m,
                    b,
                    m_per_c,
                    b_per_c,
                    ref_temp_c,
                    key_id,
                }
            },
        )
}

pub fn param_set() -> impl Strategy<Value = ParamSet> {
    (param_body(), any::<[u8; 32]>(), any::<[u8; 32]>()).prop_map(|(body, a, b)| ParamSet {
        body,
        signature: Signature(a, b),
    })
}

pub fn reject_reason() -> impl Strategy<Value = RejectReason> {
    use RejectReason::*;
    proptest::sample::select(std::vec![
        BadSignature,
        UnknownKey,
        StaleVersion,
        WrongTarget,
        UnknownSensor,
        NonFinite,
        Singular,
        IllConditioned,
        StorageFailed,
        Malformed,
        Implausible,
    ])
}

pub fn param_ack() -> impl Strategy<Value = ParamAck> {
    (
        any::<u16>(),
        any::<u8>(),
        triad(),
        any::<u64>(),
        any::<[u8; 16]>(),
        prop_oneof![
            Just(ParamOutcome::Applied),
            reject_reason().prop_map(ParamOutcome::Rejected)
        ],
    )
        .prop_map(|(node, sensor, triad, version, digest, outcome)| ParamAck {
            node,
            sensor,
            triad,
            version,
            digest,
            outcome,
        })
}

pub fn end_to_end_ack() -> impl Strategy<Value = EndToEndAck> {
    (
        any::<u16>(),
        any::<u8>(),
        any::<u32>(),
        any::<u32>(),
        vec(
            (any::<u32>(), any::<u32>()).prop_map(|(start, end)| SeqRange { start, end }),
            0..=MAX_SACK_RANGES,
        ),
    )
        .prop_map(
            |(origin, sensor, boot_epoch, cumulative, sack)| EndToEndAck {
                origin,
                sensor,
                boot_epoch,
                cumulative,
                sack,
            },
        )
}

pub fn link_ack() -> impl Strategy<Value = LinkAck> {
    (any::<u16>(), any::<u32>()).prop_map(|(cumulative, selective)| LinkAck {
        cumulative,
        selective,
    })
}

pub fn signed_command() -> impl Strategy<Value = SignedCommand> {
    (
        any::<u16>(),
        any::<u64>(),
        any::<u8>(),
        sample_kind(),
        any::<[u8; 8]>(),
        any::<[u8; 32]>(),
        any::<[u8; 32]>(),
    )
        .prop_map(|(target, seq, sensor, kind, key_id, a, b)| SignedCommand {
            body: CommandBody {
                target,
                seq,
                command: NodeCommand::SetOutput { sensor, kind },
                key_id,
            },
            signature: Signature(a, b),
        })
}

pub fn command_ack() -> impl Strategy<Value = CommandAck> {
    (
        any::<u16>(),
        any::<u64>(),
        prop_oneof![
            Just(CommandOutcome::Applied),
            reject_reason().prop_map(CommandOutcome::Rejected)
        ],
    )
        .prop_map(|(node, seq, outcome)| CommandAck { node, seq, outcome })
}

pub fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        beacon().prop_map(Message::Beacon),
        compact_batch().prop_map(Message::Samples),
        node_status().prop_map(Message::Status),
        param_set().prop_map(Message::Params),
        param_ack().prop_map(Message::ParamAck),
        end_to_end_ack().prop_map(Message::EndToEndAck),
        link_ack().prop_map(Message::LinkAck),
        signed_command().prop_map(Message::Command),
        command_ack().prop_map(Message::CommandAck),
    ]
}

pub fn frame() -> impl Strategy<Value = Frame> {
    (any::<u16>(), any::<Option<u16>>(), any::<u16>(), message()).prop_map(
        |(sender, receiver, link_seq, message)| Frame {
            version: PROTOCOL_VERSION,
            sender,
            receiver,
            link_seq,
            message,
        },
    )
}
