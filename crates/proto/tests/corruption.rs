//! Corruption properties: every single-bit flip, every truncation and every insertion of a
//! valid frame into another is rejected, and the streaming decoder recovers the intact frames
//! around the damage. Each test counts what it rejected and asserts the counts.

mod strategies;

use borelink_proto::*;
use proptest::prelude::*;
use strategies::*;

fn link_ack(n: u16) -> Frame {
    Frame {
        version: PROTOCOL_VERSION,
        sender: 1,
        receiver: Some(0),
        link_seq: n,
        message: Message::LinkAck(LinkAck {
            cumulative: n,
            selective: 0,
        }),
    }
}

/// Decodes a whole stream; returns (frames, errors) in order of arrival.
fn decode_stream(bytes: &[u8]) -> (Vec<Frame>, Vec<DecodeError>, DecoderStats) {
    let mut d = FrameDecoder::new();
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    for r in d.push(bytes) {
        match r {
            Ok(f) => frames.push(f),
            Err(e) => errors.push(e),
        }
    }
    (frames, errors, *d.stats())
}

fn every_bit_flip_is_rejected(frame: &Frame) -> Result<(), TestCaseError> {
    let bytes = encode_frame(frame).unwrap();
    let next = link_ack(4242);
    let next_bytes = encode_frame(&next).unwrap();
    let mut flips = 0usize;
    let mut rejected_datagram = 0usize;
    let mut rejected_stream = 0usize;
    let mut buf = bytes.clone();
    let mut stream = Vec::with_capacity(bytes.len() * 2 + next_bytes.len());
    for i in 0..bytes.len() * 8 {
        buf.copy_from_slice(&bytes);
        buf[i / 8] ^= 1 << (i % 8);
        flips += 1;
        if decode_datagram(&buf).is_err() {
            rejected_datagram += 1;
        }
        // Stream: a leading delimiter (writers flush line noise with it), the damaged frame,
        // a delimiter, then an intact frame that must come through.
        stream.clear();
        stream.push(0);
        stream.extend_from_slice(&buf);
        stream.push(0);
        stream.extend_from_slice(&next_bytes);
        let (frames, errors, _) = decode_stream(&stream);
        prop_assert_eq!(
            &frames,
            &vec![next.clone()],
            "flip {} let a frame through",
            i
        );
        if !errors.is_empty() {
            rejected_stream += 1;
        }
    }
    prop_assert_eq!(flips, bytes.len() * 8);
    prop_assert_eq!(rejected_datagram, flips);
    prop_assert_eq!(rejected_stream, flips);
    Ok(())
}

fn every_truncation_is_rejected(frame: &Frame) -> Result<(), TestCaseError> {
    let bytes = encode_frame(frame).unwrap();
    // Dropping only the trailing delimiter leaves a valid datagram by design.
    let body = bytes.len() - 1;
    let mut rejected = 0;
    for len in 0..body {
        if decode_datagram(&bytes[..len]).is_err() {
            rejected += 1;
        }
        // In a stream, the truncated frame is closed by the next frame's delimiter.
        let mut stream = bytes[..len].to_vec();
        stream.push(0);
        let (frames, _, _) = decode_stream(&stream);
        prop_assert!(frames.is_empty());
    }
    prop_assert_eq!(rejected, body);
    prop_assert_eq!(&decode_datagram(&bytes[..body]).unwrap(), frame);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn bit_flips_of_any_frame(f in frame()) {
        every_bit_flip_is_rejected(&f)?;
    }

    #[test]
    fn truncations_of_any_frame(f in frame()) {
        every_truncation_is_rejected(&f)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// A valid frame B inserted inside frame A: the datagram is rejected, and in a stream
    /// F1 · A[..k] · B · A[k..] · F2 exactly F1 and F2 come through with two errors counted.
    #[test]
    fn inserted_frame_is_rejected(a in frame(), b in frame(), pos in any::<proptest::sample::Index>()) {
        let a_bytes = encode_frame(&a).unwrap();
        let b_bytes = encode_frame(&b).unwrap();
        // Insertion strictly inside A's COBS block: at least one byte of it on each side
        // (inserting just before A's delimiter glues A to B: one error, tested below).
        let k = 1 + pos.index(a_bytes.len() - 2);
        let mut damaged = a_bytes[..k].to_vec();
        damaged.extend_from_slice(&b_bytes);
        damaged.extend_from_slice(&a_bytes[k..]);
        prop_assert!(decode_datagram(&damaged).is_err());

        let (f1, f2) = (link_ack(1), link_ack(2));
        let mut stream = encode_frame(&f1).unwrap();
        stream.extend_from_slice(&damaged);
        stream.extend_from_slice(&encode_frame(&f2).unwrap());
        let (frames, errors, stats) = decode_stream(&stream);
        prop_assert_eq!(frames, vec![f1, f2]);
        prop_assert_eq!(errors.len(), 2);
        prop_assert_eq!(stats.errors(), 2);
        prop_assert_eq!(stats.frames, 2);
    }

    /// B inserted just before A's delimiter: A's block absorbs B, one error, F2 survives.
    #[test]
    fn frame_inserted_before_delimiter(a in frame(), b in frame()) {
        let a_bytes = encode_frame(&a).unwrap();
        let mut stream = a_bytes[..a_bytes.len() - 1].to_vec();
        stream.extend_from_slice(&encode_frame(&b).unwrap());
        stream.push(0);
        let f2 = link_ack(2);
        stream.extend_from_slice(&encode_frame(&f2).unwrap());
        let (frames, errors, stats) = decode_stream(&stream);
        prop_assert_eq!(frames, vec![f2]);
        prop_assert_eq!(errors.len(), 1);
        prop_assert_eq!(stats.empty, 1);
    }

    /// Garbage between frames: every garbage segment is one counted error, the frames survive.
    #[test]
    fn garbage_between_frames(
        garbage in proptest::collection::vec(any::<u8>(), 0..400),
        frames_in in proptest::collection::vec(frame(), 1..4),
    ) {
        let mut stream = Vec::new();
        for f in &frames_in {
            stream.push(0);
            stream.extend_from_slice(&garbage);
            stream.push(0);
            stream.extend_from_slice(&encode_frame(f).unwrap());
        }
        let segments = garbage.split(|&b| b == 0).filter(|s| !s.is_empty()).count();
        let (frames, errors, stats) = decode_stream(&stream);
        prop_assert_eq!(frames, frames_in.clone());
        prop_assert_eq!(errors.len(), segments * frames_in.len());
        prop_assert_eq!(stats.errors() as usize, segments * frames_in.len());
    }

    /// Arbitrary bytes never panic either decoder, and the stream decoder's buffer stays bounded.
    #[test]
    fn arbitrary_input_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..5000)) {
        let _ = decode_datagram(&bytes);
        let mut d = FrameDecoder::new();
        let cap = d.capacity();
        for r in d.push(&bytes) {
            let _ = r;
        }
        prop_assert!(d.buffered() < MAX_FRAME_LEN);
        prop_assert_eq!(d.capacity(), cap);
    }
}

/// Deterministic census over one frame of each variant, with the totals asserted.
#[test]
fn corruption_census_per_variant() {
    let body = ParamBody {
        target: 3,
        sensor: 1,
        triad: Triad::Accel,
        version: 12,
        m: [[1.01, 0.002, -0.003], [0.0, 0.99, 0.01], [0.004, 0.0, 1.0]],
        b: [0.05, -0.02, 0.11],
        m_per_c: [[1e-5; 3]; 3],
        b_per_c: [1e-4, -2e-4, 3e-4],
        ref_temp_c: 25.0,
        key_id: *b"borekey1",
    };
    let samples: Vec<QuantSample> = (0..10)
        .map(|i| QuantSample {
            accel: [i, -i, 19_613 + i % 3],
            gyro: [1, -2, i * 7],
            temp: 4137,
        })
        .collect();
    let messages = vec![
        Message::Beacon(Beacon {
            rank: 32,
            hops: 2,
            parent: Some(1),
            seq: 999,
            boot_epoch: 4,
            route_seq: 0,
        }),
        Message::Samples(CompactBatch::standalone(&SampleBatch {
            origin: 9,
            sensor: 0,
            boot_epoch: 3,
            first_seq: 100_000,
            timestamp_ms: 3_600_000,
            rate_hz: 20,
            kind: SampleKind::Raw,
            accel_params_version: 2,
            gyro_params_version: 2,
            retained_span: None,
            samples: Samples(samples),
        })),
        Message::Status(NodeStatus {
            node: 9,
            boot_epoch: 3,
            uptime_s: 3600,
            parent: Some(8),
            rank: 150,
            hops: 9,
            parent_link_quality: 230,
            queue_bytes: 512,
            frames_dropped: 1,
            max_condition_number: 1e3,
            sensors: vec![SensorStatus {
                sensor: 0,
                next_seq: 100_010,
                oldest_retained_seq: 99_000,
                accel_params_version: 2,
                gyro_params_version: 2,
                corrected: Some(CorrectedReading {
                    accel: [0.0, 0.0, 9.8],
                    gyro: [0.0; 3],
                    temp_c: 41.4,
                }),
            }],
        }),
        Message::Params(ParamSet {
            body,
            signature: Signature([7; 32], [9; 32]),
        }),
        Message::ParamAck(ParamAck {
            node: 3,
            sensor: 1,
            triad: Triad::Gyro,
            version: 12,
            digest: [0xab; 16],
            outcome: ParamOutcome::Rejected(RejectReason::StaleVersion),
        }),
        Message::EndToEndAck(EndToEndAck {
            origin: 9,
            sensor: 0,
            boot_epoch: 3,
            cumulative: 100_000,
            sack: vec![SeqRange {
                start: 100_010,
                end: 100_050,
            }],
        }),
        Message::LinkAck(LinkAck {
            cumulative: 1234,
            selective: 0b1011,
        }),
    ];
    let (mut flips, mut truncations) = (0usize, 0usize);
    let mut kinds = DecoderStats::default();
    for message in messages {
        let f = Frame {
            version: PROTOCOL_VERSION,
            sender: 9,
            receiver: Some(8),
            link_seq: 1234,
            message,
        };
        let bytes = encode_frame(&f).unwrap();
        every_bit_flip_is_rejected(&f).unwrap();
        every_truncation_is_rejected(&f).unwrap();
        flips += bytes.len() * 8;
        truncations += bytes.len() - 1;
        // Tally the rejection kinds through one streaming decoder.
        let mut d = FrameDecoder::new();
        for i in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[i / 8] ^= 1 << (i % 8);
            let mut s = vec![0];
            s.extend_from_slice(&b);
            s.push(0);
            for r in d.push(&s) {
                assert!(r.is_err());
            }
        }
        let st = d.stats();
        kinds.crc += st.crc;
        kinds.cobs += st.cobs;
        kinds.too_short += st.too_short;
        kinds.version += st.version;
        kinds.malformed += st.malformed;
        assert_eq!(st.frames, 0);
    }
    eprintln!(
        "census: {flips} single-bit flips and {truncations} truncations rejected; flips by kind: \
         crc {}, cobs {}, too_short {}, version {}, malformed {}",
        kinds.crc, kinds.cobs, kinds.too_short, kinds.version, kinds.malformed
    );
    assert!(flips > 3000, "{flips}");
    assert!(truncations > 300, "{truncations}");
    // Every flip lands in some error counter (a flip can split a frame into two errors).
    assert!(
        kinds.errors() as usize >= flips,
        "{kinds:?} for {flips} flips"
    );
    assert!(
        kinds.crc > 0 && kinds.cobs + kinds.too_short > 0,
        "{kinds:?}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// Feeding a stream in arbitrary chunks, or byte by byte, gives the same results and
    /// counters as feeding it whole.
    #[test]
    fn chunking_does_not_matter(
        frames_in in proptest::collection::vec(frame(), 1..4),
        noise in proptest::collection::vec(any::<u8>(), 0..3000),
        cuts in proptest::collection::vec(any::<proptest::sample::Index>(), 0..8),
    ) {
        let mut stream = noise.clone();
        for f in &frames_in {
            stream.push(0);
            stream.extend_from_slice(&encode_frame(f).unwrap());
        }
        stream.extend_from_slice(&noise);
        let (whole_frames, whole_errors, whole_stats) = decode_stream(&stream);
        let mut points: Vec<usize> = cuts.iter().map(|c| c.index(stream.len() + 1)).collect();
        points.push(0);
        points.push(stream.len());
        points.sort_unstable();
        let mut d = FrameDecoder::new();
        let mut chunked = Vec::new();
        for w in points.windows(2) {
            chunked.extend(d.push(&stream[w[0]..w[1]]));
        }
        let mut by_byte = FrameDecoder::new();
        let bytewise: Vec<_> = stream.iter().filter_map(|&b| by_byte.push_byte(b)).collect();
        let whole: Vec<_> = whole_frames.into_iter().map(Ok)
            .chain(whole_errors.into_iter().map(Err)).collect();
        let sorted = |v: &Vec<Result<Frame, DecodeError>>| {
            let mut oks: Vec<_> = v.iter().filter_map(|r| r.clone().ok()).collect();
            oks.sort_by_key(|f| format!("{f:?}"));
            (oks, v.iter().filter(|r| r.is_err()).count())
        };
        prop_assert_eq!(sorted(&chunked), sorted(&whole));
        prop_assert_eq!(&chunked, &bytewise);
        prop_assert_eq!(d.stats(), &whole_stats);
        prop_assert_eq!(by_byte.stats(), &whole_stats);
        let oks: Vec<_> = chunked.into_iter().filter_map(Result::ok).collect();
        prop_assert_eq!(oks, frames_in);
    }
}
