//! Framing: `COBS(postcard(Frame) ++ CRC-32C little-endian) ++ 0x00`.
//!
//! [`encode_frame`] produces the bytes of one frame for any medium. [`decode_datagram`] decodes
//! one frame carried alone (a datagram; the trailing delimiter is optional). The streaming
//! decoder for byte streams is [`crate::stream::FrameDecoder`].
//!
//! Decode order: COBS, length, CRC-32C, version byte, postcard, bounds. Every failure is a
//! [`DecodeError`] value; no input panics.

use alloc::vec::Vec;

use crc::{Crc, Table, CRC_32_ISCSI};

use crate::cobs;
use crate::message::{
    CommandBody, Frame, Message, NodeId, ParamBody, MAX_SACK_RANGES, MAX_SENSORS_PER_NODE,
    PROTOCOL_VERSION,
};
use crate::samples::MAX_SAMPLES_PER_BATCH;

/// CRC-32C (Castagnoli, the iSCSI polynomial), slice-by-16 tables (same checksum as the
/// bytewise table, several times faster on frames of a few hundred bytes).
pub static CRC32C: Crc<u32, Table<16>> = Crc::<u32, Table<16>>::new(&CRC_32_ISCSI);

/// The frame delimiter on byte streams.
pub const FRAME_DELIMITER: u8 = 0x00;

/// Bytes of the CRC trailer.
pub const CRC_LEN: usize = 4;

/// Largest `postcard(frame) ++ CRC` (before COBS). Fits a full batch of
/// [`MAX_SAMPLES_PER_BATCH`] samples of arbitrary `i32` values with any header.
pub const MAX_PAYLOAD_LEN: usize = 8192;

/// Largest frame on the wire: COBS of [`MAX_PAYLOAD_LEN`] bytes plus the delimiter.
pub const MAX_FRAME_LEN: usize = cobs::max_encoded_len(MAX_PAYLOAD_LEN) + 1;

/// Largest postcard header of a `Samples` frame: every integer at its longest varint
/// (frame 1 + 3 + 3 + 3, message index 1, batch origin 3, flags 1, escaped sensor 1,
/// boot epoch 5, first seq 5, context 1 + 5 + 10 + 10 + 5 + 10, timestamp 10, retained span
/// 5) plus the byte-string length prefix (2).
const MAX_SAMPLES_HEADER_LEN: usize = 10 + 1 + 3 + 1 + 1 + 5 + 5 + 41 + 10 + 5 + 2;

// The largest legal batch always fits one frame.
const _: () = assert!(
    MAX_SAMPLES_HEADER_LEN + crate::samples::MAX_SAMPLES_ENCODED_LEN + CRC_LEN <= MAX_PAYLOAD_LEN
);

/// Smallest payload: the version byte plus the CRC.
const MIN_PAYLOAD_LEN: usize = 1 + CRC_LEN;

/// Domain-separation prefix of [`ParamBody::signing_bytes`].
pub const PARAMS_SIGNING_DOMAIN: &[u8] = b"borelink/params/v1\0";

/// Domain-separation prefix of [`CommandBody::signing_bytes`]: differs from
/// [`PARAMS_SIGNING_DOMAIN`] within the first bytes, so no signed parameter set can be
/// replayed as a command or the other way round.
pub const COMMAND_SIGNING_DOMAIN: &[u8] = b"borelink/command/v1\0";

/// Why a frame could not be encoded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("frame version {0} is not the supported version {PROTOCOL_VERSION}")]
    UnsupportedVersion(u8),
    #[error("{what} has {len} entries, at most {max} allowed")]
    BoundExceeded {
        what: &'static str,
        len: usize,
        max: usize,
    },
    #[error("encoded frame payload is {len} bytes, at most {MAX_PAYLOAD_LEN} allowed")]
    TooLarge { len: usize },
    #[error("serialisation failed: {0}")]
    Serialize(postcard::Error),
}

/// Why received bytes are not a valid frame.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("empty frame")]
    Empty,
    #[error("frame longer than {MAX_FRAME_LEN} bytes")]
    Oversize,
    #[error("invalid COBS: {0}")]
    Cobs(#[from] cobs::CobsError),
    #[error("bytes after the frame delimiter")]
    TrailingBytes,
    #[error("frame payload too short: {0} bytes")]
    TooShort(usize),
    #[error("CRC-32C mismatch: frame says {received:#010x}, computed {computed:#010x}")]
    Crc { received: u32, computed: u32 },
    #[error("unsupported protocol version {0}")]
    UnsupportedVersion(u8),
    #[error("malformed frame: {0}")]
    Malformed(postcard::Error),
    #[error("{what} has {len} entries, at most {max} allowed")]
    BoundExceeded {
        what: &'static str,
        len: usize,
        max: usize,
    },
}

/// Checks the named bounds of every variable-length field.
fn check_bounds(frame: &Frame) -> Result<(), (&'static str, usize, usize)> {
    match &frame.message {
        Message::Samples(b) if b.samples.0.len() > MAX_SAMPLES_PER_BATCH => {
            Err(("samples", b.samples.0.len(), MAX_SAMPLES_PER_BATCH))
        }
        Message::Status(s) if s.sensors.len() > MAX_SENSORS_PER_NODE => {
            Err(("status sensors", s.sensors.len(), MAX_SENSORS_PER_NODE))
        }
        Message::EndToEndAck(a) if a.sack.len() > MAX_SACK_RANGES => {
            Err(("sack ranges", a.sack.len(), MAX_SACK_RANGES))
        }
        _ => Ok(()),
    }
}

/// A capacity guess for `postcard(frame) ++ CRC` that avoids regrowing in the common cases.
fn estimated_len(frame: &Frame) -> usize {
    match &frame.message {
        Message::Samples(b) => 48 + 8 * b.samples.0.len(),
        _ => 128,
    }
}

/// Encodes one frame: `COBS(postcard(frame) ++ CRC-32C LE) ++ 0x00`.
pub fn encode_frame(frame: &Frame) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    encode_frame_into(frame, &mut out)?;
    Ok(out)
}

/// Like [`encode_frame`], appending to `out` (on error `out` is left as it was).
pub fn encode_frame_into(frame: &Frame, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    if frame.version != PROTOCOL_VERSION {
        return Err(EncodeError::UnsupportedVersion(frame.version));
    }
    check_bounds(frame).map_err(|(what, len, max)| EncodeError::BoundExceeded {
        what,
        len,
        max,
    })?;
    // postcard(frame) ++ CRC is written after room for COBS's overhead at the end of `out`,
    // then COBS-encoded in place into the room and over itself: no scratch buffer.
    let start = out.len();
    let room = cobs::in_place_room(MAX_PAYLOAD_LEN);
    out.reserve(room + estimated_len(frame) + 1);
    out.resize(start + room, 0);
    if let Err(e) = postcard::serialize_with_flavor(frame, Append(out)) {
        out.truncate(start);
        return Err(EncodeError::Serialize(e));
    }
    let crc = CRC32C.checksum(&out[start + room..]);
    out.extend_from_slice(&crc.to_le_bytes());
    let len = out.len() - start - room;
    if len > MAX_PAYLOAD_LEN {
        out.truncate(start);
        return Err(EncodeError::TooLarge { len });
    }
    cobs::encode_in_place(out, start, start + room);
    out.push(FRAME_DELIMITER);
    Ok(())
}

/// postcard output appended to a borrowed vector (so an error leaves the vector to the
/// caller, which cuts it back).
struct Append<'a>(&'a mut Vec<u8>);

impl postcard::ser_flavors::Flavor for Append<'_> {
    type Output = ();

    #[inline]
    fn try_extend(&mut self, data: &[u8]) -> postcard::Result<()> {
        self.0.extend_from_slice(data);
        Ok(())
    }

    #[inline]
    fn try_push(&mut self, data: u8) -> postcard::Result<()> {
        self.0.push(data);
        Ok(())
    }

    fn finalize(self) -> postcard::Result<()> {
        Ok(())
    }
}

/// Decodes a COBS block (no delimiter) in place and checks length, CRC and version; returns
/// the postcard body (without the CRC).
fn checked_body(block: &mut [u8]) -> Result<&[u8], DecodeError> {
    if block.is_empty() {
        return Err(DecodeError::Empty);
    }
    if block.len() >= MAX_FRAME_LEN {
        return Err(DecodeError::Oversize);
    }
    let n = cobs::decode_in_place(block)?;
    let payload = &block[..n];
    if n < MIN_PAYLOAD_LEN {
        return Err(DecodeError::TooShort(n));
    }
    if n > MAX_PAYLOAD_LEN {
        return Err(DecodeError::Oversize);
    }
    let (body, crc_bytes) = payload.split_at(n - CRC_LEN);
    let received = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    let computed = CRC32C.checksum(body);
    if received != computed {
        return Err(DecodeError::Crc { received, computed });
    }
    if body[0] != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion(body[0]));
    }
    Ok(body)
}

/// Decodes a COBS block (no delimiter) in place and parses the frame.
pub(crate) fn decode_block(block: &mut [u8]) -> Result<Frame, DecodeError> {
    let body = checked_body(block)?;
    let (frame, rest) = postcard::take_from_bytes::<Frame>(body).map_err(DecodeError::Malformed)?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes);
    }
    check_bounds(&frame).map_err(|(what, len, max)| DecodeError::BoundExceeded {
        what,
        len,
        max,
    })?;
    Ok(frame)
}

/// The link-layer header of a [`Frame`]: its fields before the message, in encoding order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
pub struct FrameHeader {
    pub version: u8,
    pub sender: NodeId,
    #[serde(with = "crate::receiver")]
    pub receiver: Option<NodeId>,
    pub link_seq: u16,
}

/// The datagram's COBS block (delimiter stripped), copied into a scratch buffer.
fn datagram_block(bytes: &[u8]) -> Result<Vec<u8>, DecodeError> {
    let block = match bytes.iter().position(|&b| b == FRAME_DELIMITER) {
        Some(end) if end + 1 != bytes.len() => return Err(DecodeError::TrailingBytes),
        Some(end) => &bytes[..end],
        None => bytes,
    };
    if block.len() >= MAX_FRAME_LEN {
        return Err(DecodeError::Oversize);
    }
    let mut buf = Vec::with_capacity(block.len());
    buf.extend_from_slice(block);
    Ok(buf)
}

/// Decodes only the header of one datagram: COBS, length, CRC-32C and version are checked
/// like [`decode_datagram`], but the message is not parsed (so a frame whose message is
/// malformed may still yield a header). For frames addressed to someone else.
pub fn decode_datagram_header(bytes: &[u8]) -> Result<FrameHeader, DecodeError> {
    let mut buf = datagram_block(bytes)?;
    let body = checked_body(&mut buf)?;
    let (header, _message) =
        postcard::take_from_bytes::<FrameHeader>(body).map_err(DecodeError::Malformed)?;
    Ok(header)
}

/// Decodes one frame carried alone in a datagram. The trailing `0x00` is optional; anything
/// after it is an error.
pub fn decode_datagram(bytes: &[u8]) -> Result<Frame, DecodeError> {
    let mut buf = datagram_block(bytes)?;
    decode_block(&mut buf)
}

impl ParamBody {
    /// The bytes the Ed25519 signature covers: [`PARAMS_SIGNING_DOMAIN`] followed by the
    /// canonical postcard encoding of the body (fixed field order, varint integers,
    /// little-endian IEEE-754 floats, so equal bodies give equal bytes).
    pub fn signing_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(PARAMS_SIGNING_DOMAIN.len() + 128);
        out.extend_from_slice(PARAMS_SIGNING_DOMAIN);
        // Serialising plain integers, floats and arrays into a Vec cannot fail.
        match postcard::to_extend(self, out) {
            Ok(bytes) => bytes,
            Err(e) => unreachable!("postcard failed on a ParamBody: {e}"),
        }
    }
}

impl CommandBody {
    /// The bytes the Ed25519 signature covers: [`COMMAND_SIGNING_DOMAIN`] followed by the
    /// canonical postcard encoding of the body.
    pub fn signing_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(COMMAND_SIGNING_DOMAIN.len() + 32);
        out.extend_from_slice(COMMAND_SIGNING_DOMAIN);
        // Serialising plain integers, enums and arrays into a Vec cannot fail.
        match postcard::to_extend(self, out) {
            Ok(bytes) => bytes,
            Err(e) => unreachable!("postcard failed on a CommandBody: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::context::CompactBatch;
    use crate::message::{Beacon, LinkAck, QuantSample, SampleBatch, SampleKind, Samples, Triad};
    use crate::stream::FrameDecoder;
    use alloc::vec;

    fn beacon() -> Frame {
        Frame {
            version: PROTOCOL_VERSION,
            sender: 3,
            receiver: None,
            link_seq: 0,
            message: Message::Beacon(Beacon {
                rank: 48,
                hops: 3,
                parent: Some(2),
                seq: 17,
                boot_epoch: 5,
                route_seq: 0,
            }),
        }
    }

    #[test]
    fn header_decode_matches_full_decode_and_checks_crc() {
        for f in [beacon(), big_batch()] {
            let bytes = encode_frame(&f).unwrap();
            let h = decode_datagram_header(&bytes).unwrap();
            assert_eq!(
                h,
                FrameHeader {
                    version: f.version,
                    sender: f.sender,
                    receiver: f.receiver,
                    link_seq: f.link_seq,
                }
            );
            let mut bad = bytes.clone();
            bad[bytes.len() / 2] ^= 0x01;
            assert!(decode_datagram_header(&bad).is_err());
        }
        assert!(decode_datagram_header(&[]).is_err());
        assert!(decode_datagram_header(&[0x01, 0x00]).is_err());
    }

    fn big_batch() -> Frame {
        let samples = (0..MAX_SAMPLES_PER_BATCH as i32)
            .map(|i| {
                let v = if i % 2 == 0 { i32::MIN } else { i32::MAX };
                QuantSample {
                    accel: [v, !v, v],
                    gyro: [v, v, !v],
                    temp: v,
                }
            })
            .collect();
        Frame {
            version: PROTOCOL_VERSION,
            sender: u16::MAX,
            receiver: Some(u16::MAX),
            link_seq: u16::MAX,
            message: Message::Samples(CompactBatch {
                timestamp_ms: Some(u64::MAX),
                retained_span: Some(u32::MAX),
                ..CompactBatch::standalone(&SampleBatch {
                    origin: u16::MAX,
                    sensor: u8::MAX,
                    boot_epoch: u32::MAX,
                    first_seq: u32::MAX,
                    timestamp_ms: u64::MAX,
                    rate_hz: u16::MAX,
                    kind: SampleKind::Corrected,
                    accel_params_version: u64::MAX,
                    gyro_params_version: u64::MAX,
                    retained_span: None,
                    samples: Samples(samples),
                })
            }),
        }
    }

    #[test]
    fn crc_is_crc32c_and_bounds_are_as_documented() {
        assert_eq!(CRC32C.checksum(b"123456789"), 0xE306_9283);
        assert_eq!(MAX_FRAME_LEN, 8226);
        assert_eq!(crate::samples::MAX_SAMPLES_ENCODED_LEN, 7663);
    }

    #[test]
    fn datagram_round_trip_with_and_without_delimiter() {
        let f = beacon();
        let bytes = encode_frame(&f).unwrap();
        assert_eq!(*bytes.last().unwrap(), 0);
        assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
        assert_eq!(decode_datagram(&bytes).unwrap(), f);
        assert_eq!(decode_datagram(&bytes[..bytes.len() - 1]).unwrap(), f);
        let mut extra = bytes.clone();
        extra.push(1);
        assert_eq!(decode_datagram(&extra), Err(DecodeError::TrailingBytes));
        assert_eq!(decode_datagram(&[]), Err(DecodeError::Empty));
        assert_eq!(decode_datagram(&[0]), Err(DecodeError::Empty));
    }

    #[test]
    fn worst_case_batch_fits_max_frame_len() {
        let f = big_batch();
        let bytes = encode_frame(&f).unwrap();
        assert!(bytes.len() <= MAX_FRAME_LEN, "{}", bytes.len());
        assert_eq!(decode_datagram(&bytes).unwrap(), f);
    }

    #[test]
    fn version_checked_before_parsing() {
        // A frame of a future version with a valid CRC and an unparseable body.
        let mut payload = vec![PROTOCOL_VERSION + 1, 0xff, 0xff, 0xff];
        payload.extend_from_slice(&CRC32C.checksum(&payload).to_le_bytes());
        let mut wire = Vec::new();
        cobs::encode_into(&payload, &mut wire);
        assert_eq!(
            decode_datagram(&wire),
            Err(DecodeError::UnsupportedVersion(PROTOCOL_VERSION + 1))
        );
        let mut f = beacon();
        f.version = 9;
        assert_eq!(encode_frame(&f), Err(EncodeError::UnsupportedVersion(9)));
    }

    #[test]
    fn encode_enforces_bounds() {
        let mut f = big_batch();
        if let Message::Samples(b) = &mut f.message {
            b.samples.0.push(QuantSample::default());
        }
        assert!(matches!(
            encode_frame(&f),
            Err(EncodeError::BoundExceeded {
                what: "samples",
                ..
            })
        ));
    }

    #[test]
    fn streaming_decoder_buffer_never_grows() {
        let mut d = FrameDecoder::new();
        let cap = d.capacity();
        assert!(cap >= MAX_FRAME_LEN);
        // Three times the maximum without a delimiter, then a delimiter, then a valid frame.
        let junk = vec![0x55u8; 3 * MAX_FRAME_LEN];
        assert_eq!(d.push(&junk).count(), 0);
        assert!(d.buffered() < MAX_FRAME_LEN);
        assert_eq!(d.capacity(), cap);
        let results: Vec<_> = d.push(&[0]).collect();
        assert_eq!(results, vec![Err(DecodeError::Oversize)]);
        assert_eq!(d.stats().oversize, 1);
        assert_eq!(d.stats().bytes_discarded, junk.len() as u64);
        let f = beacon();
        let results: Vec<_> = d.push(&encode_frame(&f).unwrap()).collect();
        assert_eq!(results, vec![Ok(f)]);
        assert_eq!(d.capacity(), cap);
        // The largest legal frame still passes the streaming decoder.
        let big = big_batch();
        let results: Vec<_> = d.push(&encode_frame(&big).unwrap()).collect();
        assert_eq!(results, vec![Ok(big)]);
        assert_eq!(d.capacity(), cap);
        assert_eq!(d.stats().frames, 2);
    }

    #[test]
    fn streaming_decoder_resyncs_and_skips_idle_fill() {
        let f = Frame {
            message: Message::LinkAck(LinkAck {
                cumulative: 9,
                selective: 0b101,
            }),
            receiver: Some(1),
            link_seq: 3,
            ..beacon()
        };
        let mut stream = vec![0x13, 0x37, 0xaa, 0];
        stream.extend_from_slice(&[0, 0]);
        stream.extend_from_slice(&encode_frame(&f).unwrap());
        let mut d = FrameDecoder::new();
        let results: Vec<_> = d.push(&stream).collect();
        assert_eq!(results.len(), 2);
        assert!(results[0].is_err());
        assert_eq!(results[1], Ok(f));
        assert_eq!(d.stats().errors(), 1);
        assert_eq!(d.stats().empty, 2);
    }

    #[test]
    fn signing_bytes_are_prefixed_and_canonical() {
        let body = ParamBody {
            target: 4,
            sensor: 0,
            triad: Triad::Gyro,
            version: 7,
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.1, 0.2, 0.3],
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 25.0,
            key_id: [1, 2, 3, 4, 5, 6, 7, 8],
        };
        let a = body.signing_bytes();
        assert!(a.starts_with(PARAMS_SIGNING_DOMAIN));
        assert_eq!(
            &a[PARAMS_SIGNING_DOMAIN.len()..],
            postcard::to_allocvec(&body).unwrap()
        );
        let mut other = body.clone();
        other.version = 8;
        assert_ne!(other.signing_bytes(), a);
        assert_eq!(body.clone().signing_bytes(), a);
    }

    #[test]
    fn command_signing_bytes_have_their_own_domain() {
        use crate::message::{NodeCommand, SampleKind};
        let body = CommandBody {
            target: 4,
            seq: 9,
            command: NodeCommand::SetOutput {
                sensor: 1,
                kind: SampleKind::Corrected,
            },
            key_id: [1, 2, 3, 4, 5, 6, 7, 8],
        };
        let a = body.signing_bytes();
        assert!(a.starts_with(COMMAND_SIGNING_DOMAIN));
        assert!(!a.starts_with(PARAMS_SIGNING_DOMAIN));
        assert_eq!(
            &a[COMMAND_SIGNING_DOMAIN.len()..],
            postcard::to_allocvec(&body).unwrap()
        );
        // Neither prefix is a prefix of the other: the two byte sets never coincide.
        let n = PARAMS_SIGNING_DOMAIN
            .len()
            .min(COMMAND_SIGNING_DOMAIN.len());
        assert_ne!(PARAMS_SIGNING_DOMAIN[..n], COMMAND_SIGNING_DOMAIN[..n]);
    }

    /// Every truncation of a command or command-ack frame's postcard body, wrapped with a
    /// valid CRC (so it reaches postcard), is an error, never a panic or a different frame.
    #[test]
    fn truncated_command_bodies_behind_a_valid_crc_are_errors() {
        use crate::message::{
            CommandAck, CommandOutcome, NodeCommand, RejectReason, SampleKind, SignedCommand,
        };
        use crate::Signature;
        let messages = [
            Message::Command(SignedCommand {
                body: CommandBody {
                    target: 300,
                    seq: u64::MAX - 3,
                    command: NodeCommand::SetOutput {
                        sensor: 2,
                        kind: SampleKind::Corrected,
                    },
                    key_id: [9; 8],
                },
                signature: Signature([7; 32], [0xAB; 32]),
            }),
            Message::CommandAck(CommandAck {
                node: 300,
                seq: 1 << 40,
                outcome: CommandOutcome::Rejected(RejectReason::StaleVersion),
            }),
        ];
        for message in messages {
            let frame = Frame {
                message,
                receiver: Some(3),
                link_seq: 1000,
                ..beacon()
            };
            let body = postcard::to_allocvec(&frame).unwrap();
            for len in 1..body.len() {
                let mut payload = body[..len].to_vec();
                let crc = CRC32C.checksum(&payload);
                payload.extend_from_slice(&crc.to_le_bytes());
                let mut bytes = Vec::new();
                cobs::encode_into(&payload, &mut bytes);
                assert!(decode_datagram(&bytes).is_err(), "truncated to {len}");
            }
            let bytes = encode_frame(&frame).unwrap();
            assert_eq!(decode_datagram(&bytes).unwrap(), frame);
        }
    }
}
