//! Encoding and decoding of frames for the machines: a thin wrapper over the codec so the
//! machines never depend on its error types, plus the link-timing arithmetic derived from
//! the bit rate (serialisation time of a frame).
//!
//! A message can also be encoded once ([`encode_message`], or taken from a received frame
//! with [`decode_with_body`]) and then framed under any header ([`encode_with_body`]) or
//! measured ([`encoded_len_with_body`]) without running the sample codec again: the bytes
//! are exactly those of [`encode`] for the same frame.

use crate::Duration;
use borelink_proto::{
    cobs, Frame, FrameHeader, Message, NodeId, CRC32C, FRAME_DELIMITER, MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN, PROTOCOL_VERSION,
};

/// Why received bytes were not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("frame does not decode")]
    Malformed,
    #[error("unsupported protocol version {0}")]
    Version(u8),
    #[error("frame too large to encode")]
    TooLarge,
}

/// Encode one frame to its datagram form (framing included).
pub fn encode(frame: &Frame) -> Result<Vec<u8>, WireError> {
    codec::encode(frame)
}

/// Decode one datagram; never panics on any input.
pub fn decode(bytes: &[u8]) -> Result<Frame, WireError> {
    let frame = codec::decode(bytes)?;
    if frame.version != PROTOCOL_VERSION {
        return Err(WireError::Version(frame.version));
    }
    Ok(frame)
}

/// Decode only the header of one datagram (COBS, CRC and version checked, message not
/// parsed): enough for a frame overheard on the way to another node. Accepts exactly the
/// datagrams `borelink_proto::decode_datagram_header` accepts, with the same header, but
/// decodes COBS a block at a time into a reused buffer (no allocation per frame).
pub fn decode_header(bytes: &[u8]) -> Result<FrameHeader, WireError> {
    SCRATCH.with(|buf| {
        let mut buf = buf.borrow_mut();
        let body = checked_body(bytes, &mut buf).ok_or(WireError::Malformed)?;
        parse_header(body).ok_or(WireError::Malformed)
    })
}

std::thread_local! {
    /// The COBS-decoded payload of the datagram being checked.
    static SCRATCH: std::cell::RefCell<Vec<u8>> = std::cell::RefCell::new(Vec::with_capacity(1024));
}

/// The checks of the codec's datagram decoder, in its order: delimiter (only as the last
/// byte), block length, COBS, payload length, CRC-32C, version. Returns the postcard body
/// (CRC stripped).
fn checked_body<'a>(bytes: &[u8], buf: &'a mut Vec<u8>) -> Option<&'a [u8]> {
    let block = match bytes.iter().position(|&b| b == FRAME_DELIMITER) {
        Some(end) if end + 1 != bytes.len() => return None,
        Some(end) => &bytes[..end],
        None => bytes,
    };
    if block.is_empty() || block.len() >= MAX_FRAME_LEN {
        return None;
    }
    buf.clear();
    // COBS. The block holds no zero byte (the delimiter search stopped at the first), so
    // every code is non-zero and only an overrun can fail.
    let mut read = 0;
    while read < block.len() {
        let code = usize::from(block[read]);
        let end = read + code;
        if end > block.len() {
            return None;
        }
        buf.extend_from_slice(&block[read + 1..end]);
        read = end;
        // A code below 0xff marks a zero in the payload, except at the very end.
        if code != 0xff && read < block.len() {
            buf.push(0);
        }
    }
    let n = buf.len();
    if !(1 + CRC_LEN..=MAX_PAYLOAD_LEN).contains(&n) {
        return None;
    }
    let (body, crc) = buf.split_at(n - CRC_LEN);
    let received = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if received != CRC32C.checksum(body) || body[0] != PROTOCOL_VERSION {
        return None;
    }
    Some(body)
}

/// A postcard `u16` varint at `body[*at..]` (at most 3 bytes, the last at most `0b11`).
fn varint_u16(body: &[u8], at: &mut usize) -> Option<u16> {
    let mut out = 0u16;
    for i in 0..3 {
        let val = *body.get(*at)?;
        *at += 1;
        out |= u16::from(val & 0x7f) << (7 * i);
        if val & 0x80 == 0 {
            return (i < 2 || val <= 0b11).then_some(out);
        }
    }
    None
}

/// A postcard `u32` varint at `body[*at..]` (at most 5 bytes, the last at most `0b1111`).
fn varint_u32(body: &[u8], at: &mut usize) -> Option<u32> {
    let mut out = 0u32;
    for i in 0..5 {
        let val = *body.get(*at)?;
        *at += 1;
        out |= u32::from(val & 0x7f) << (7 * i);
        if val & 0x80 == 0 {
            return (i < 4 || val <= 0b1111).then_some(out);
        }
    }
    None
}

/// Parse the header fields at the start of `body` the way postcard does (a `u16` varint
/// takes at most 3 bytes, the last at most `0b11`; the receiver is a `u32` varint, 0 or a
/// node id + 1).
fn parse_header(body: &[u8]) -> Option<FrameHeader> {
    parse_header_len(body).map(|(h, _)| h)
}

/// [`parse_header`] and the header's length in bytes (where the message starts).
pub(crate) fn parse_header_len(body: &[u8]) -> Option<(FrameHeader, usize)> {
    let varint = varint_u16;
    let version = *body.first()?;
    let mut at = 1;
    let sender = varint(body, &mut at)?;
    let receiver = match varint_u32(body, &mut at)? {
        0 => None,
        r => Some(NodeId::try_from(r - 1).ok()?),
    };
    let link_seq = varint(body, &mut at)?;
    Some((
        FrameHeader {
            version,
            sender,
            receiver,
            link_seq,
        },
        at,
    ))
}

/// Postcard's variant index of `Message::Samples` (the first byte of its message bytes).
pub const SAMPLES_TAG: u8 = 1;

/// What [`peek`] found in a checked frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Peek {
    /// Any frame but a samples batch unicast to the caller: decode it in full if needed.
    Header(FrameHeader),
    /// A samples batch unicast to the caller: its header, the batch's origin and the
    /// message's bytes (what a relay forwards under its own header). The samples are not
    /// decoded: a relay has no use for them, and the gateway decodes them (a batch whose
    /// samples are malformed behind a valid CRC-32C is counted there).
    SamplesForMe {
        header: FrameHeader,
        origin: NodeId,
        body: Vec<u8>,
    },
}

/// The checks of [`decode_header`] (COBS, CRC-32C, version) in one pass, plus, for a frame
/// unicast to `me` that carries a samples batch, the relay's fast path ([`Peek`]).
pub fn peek(bytes: &[u8], me: NodeId) -> Result<Peek, WireError> {
    SCRATCH.with(|buf| {
        let mut buf = buf.borrow_mut();
        let body = checked_body(bytes, &mut buf).ok_or(WireError::Malformed)?;
        let (header, hlen) = parse_header_len(body).ok_or(WireError::Malformed)?;
        let msg = &body[hlen..];
        if header.receiver != Some(me) || msg.first() != Some(&SAMPLES_TAG) {
            return Ok(Peek::Header(header));
        }
        let mut at = 1;
        let origin = varint_u16(msg, &mut at).ok_or(WireError::Malformed)?;
        Ok(Peek::SamplesForMe {
            header,
            origin,
            body: msg.to_vec(),
        })
    })
}

/// The header says the frame is unicast to someone other than `me`.
pub fn overheard(header: &FrameHeader, me: NodeId) -> bool {
    header.receiver.is_some_and(|r| r != me)
}

/// Build a frame with this machine's header.
pub fn frame(sender: NodeId, receiver: Option<NodeId>, link_seq: u16, message: Message) -> Frame {
    Frame {
        version: PROTOCOL_VERSION,
        sender,
        receiver,
        link_seq,
        message,
    }
}

/// Bytes of the CRC trailer.
const CRC_LEN: usize = 4;

/// Longest postcard header: version 1, sender 3, receiver 3, link sequence 3.
const MAX_HEADER_LEN: usize = 10;

/// The postcard encoding of a frame header (version, sender, receiver, link sequence):
/// unsigned LEB128 varints, the receiver as 0 (broadcast) or its id + 1.
fn header_bytes(
    sender: NodeId,
    receiver: Option<NodeId>,
    link_seq: u16,
) -> ([u8; MAX_HEADER_LEN], usize) {
    fn varint(out: &mut [u8; MAX_HEADER_LEN], at: &mut usize, mut v: u32) {
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out[*at] = byte;
                *at += 1;
                return;
            }
            out[*at] = byte | 0x80;
            *at += 1;
        }
    }
    let mut out = [0u8; MAX_HEADER_LEN];
    out[0] = PROTOCOL_VERSION;
    let mut at = 1;
    varint(&mut out, &mut at, u32::from(sender));
    varint(&mut out, &mut at, receiver.map_or(0, |r| u32::from(r) + 1));
    varint(&mut out, &mut at, u32::from(link_seq));
    (out, at)
}

/// The postcard bytes of `msg` alone (what follows the header in every frame carrying it).
/// Runs the codec once; `Err` exactly when [`encode`] of any frame carrying `msg` fails.
pub fn encode_message(msg: &Message) -> Result<Vec<u8>, WireError> {
    // Shortest header: sender 0, broadcast, link sequence 0.
    let mut bytes = encode(&frame(0, None, 0, msg.clone()))?;
    bytes.pop(); // delimiter
    let n = cobs::decode_in_place(&mut bytes).map_err(|_| WireError::Malformed)?;
    let (_, hdr) = header_bytes(0, None, 0);
    bytes.truncate(n - CRC_LEN);
    bytes.drain(..hdr);
    Ok(bytes)
}

/// Frame `body` (from [`encode_message`] or [`decode_with_body`]) under this header: the
/// same bytes as [`encode`] of the frame with the decoded message.
pub fn encode_with_body(
    sender: NodeId,
    receiver: Option<NodeId>,
    link_seq: u16,
    body: &[u8],
) -> Result<Vec<u8>, WireError> {
    let (hdr, hlen) = header_bytes(sender, receiver, link_seq);
    let n = hlen + body.len() + CRC_LEN;
    if n > MAX_PAYLOAD_LEN {
        return Err(WireError::TooLarge);
    }
    let mut payload = Vec::with_capacity(n);
    payload.extend_from_slice(&hdr[..hlen]);
    payload.extend_from_slice(body);
    let crc = CRC32C.checksum(&payload);
    payload.extend_from_slice(&crc.to_le_bytes());
    let mut out = Vec::with_capacity(cobs::max_encoded_len(n) + 1);
    cobs::encode_into(&payload, &mut out);
    out.push(FRAME_DELIMITER);
    Ok(out)
}

/// `encode_with_body(..)?.len()`, computed without building the frame.
pub fn encoded_len_with_body(
    sender: NodeId,
    receiver: Option<NodeId>,
    link_seq: u16,
    body: &[u8],
) -> Result<usize, WireError> {
    let (hdr, hlen) = header_bytes(sender, receiver, link_seq);
    let n = hlen + body.len() + CRC_LEN;
    if n > MAX_PAYLOAD_LEN {
        return Err(WireError::TooLarge);
    }
    let mut digest = CRC32C.digest();
    digest.update(&hdr[..hlen]);
    digest.update(body);
    let crc = digest.finalize().to_le_bytes();
    Ok(cobs_len_parts(&[&hdr[..hlen], body, &crc]) + 1)
}

/// [`cobs_len`] of the concatenation of `parts`, a slice at a time: COBS adds one code byte
/// to start and one after every 254 non-zero bytes in a row, so the length is
/// `1 + n + Σ ⌊run / 254⌋` over the runs of non-zero bytes (a run may span parts).
fn cobs_len_parts(parts: &[&[u8]]) -> usize {
    let mut len = 1;
    let mut run = 0usize;
    for part in parts {
        len += part.len();
        let mut rest = *part;
        // Bounded: every iteration consumes at least one byte of `rest` or ends the loop.
        while let Some(z) = rest.iter().position(|&b| b == 0) {
            len += (run + z) / 254;
            run = 0;
            rest = &rest[z + 1..];
        }
        run += rest.len();
    }
    len + run / 254
}

/// Length of the COBS encoding of `bytes` (no delimiter), as `cobs::encode_into` builds it:
/// one code byte to start, then one byte per input byte, plus one after every run of 254
/// non-zero bytes.
#[cfg(test)]
fn cobs_len<'a>(bytes: impl Iterator<Item = &'a u8>) -> usize {
    let mut len = 1;
    let mut run = 0u32;
    for &b in bytes {
        len += 1;
        if b == 0 {
            run = 0;
        } else {
            run += 1;
            if run == 254 {
                len += 1;
                run = 0;
            }
        }
    }
    len
}

/// Decode one datagram like [`decode`], also returning its message's postcard bytes (for
/// [`encode_with_body`] when the message is forwarded unchanged).
pub fn decode_with_body(bytes: &[u8]) -> Result<(Frame, Vec<u8>), WireError> {
    let frame = decode(bytes)?;
    let end = bytes
        .iter()
        .position(|&b| b == FRAME_DELIMITER)
        .unwrap_or(bytes.len());
    let mut buf = bytes[..end].to_vec();
    let n = cobs::decode_in_place(&mut buf).map_err(|_| WireError::Malformed)?;
    let (hdr, hlen) = header_bytes(frame.sender, frame.receiver, frame.link_seq);
    if n < hlen + CRC_LEN || buf[..hlen] != hdr[..hlen] {
        // A header in a non-canonical encoding: re-encode the message instead.
        let body = encode_message(&frame.message)?;
        return Ok((frame, body));
    }
    buf.truncate(n - CRC_LEN);
    buf.drain(..hlen);
    Ok((frame, buf))
}

/// Time to put `bytes` on a link of `bps` bits per second (8 bits per byte).
pub fn serialisation_time(bytes: usize, bps: u32) -> Duration {
    let bps = u64::from(bps.max(1));
    Duration::from_micros((bytes as u64 * 8 * 1_000_000).div_ceil(bps))
}

mod codec {
    use super::WireError;
    use borelink_proto::Frame;

    pub fn encode(frame: &Frame) -> Result<Vec<u8>, WireError> {
        borelink_proto::encode_frame(frame).map_err(|_| WireError::TooLarge)
    }

    pub fn decode(bytes: &[u8]) -> Result<Frame, WireError> {
        borelink_proto::decode_datagram(bytes).map_err(|_| WireError::Malformed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{Beacon, EndToEndAck, LinkAck, SeqRange};

    fn messages() -> Vec<Message> {
        let mut v = vec![
            Message::Beacon(Beacon {
                rank: 32,
                hops: 2,
                parent: Some(2),
                seq: 9,
                boot_epoch: 1,
                route_seq: 0,
            }),
            Message::Beacon(Beacon {
                rank: u16::MAX,
                hops: u8::MAX,
                parent: None,
                seq: u16::MAX,
                boot_epoch: u32::MAX,
                route_seq: 0,
            }),
            Message::LinkAck(LinkAck {
                cumulative: 0,
                selective: 0,
            }),
            Message::LinkAck(LinkAck {
                cumulative: 300,
                selective: u32::MAX,
            }),
        ];
        for n in [0u32, 1, 8] {
            v.push(Message::EndToEndAck(EndToEndAck {
                origin: 200,
                sensor: 1,
                boot_epoch: 70_000,
                cumulative: 1 << 20,
                sack: (0..n)
                    .map(|i| SeqRange {
                        start: (1 << 20) + 10 * i + 2,
                        end: (1 << 20) + 10 * i + 5,
                    })
                    .collect(),
            }));
        }
        v
    }

    #[test]
    fn pre_encoded_bodies_frame_exactly_like_encode() {
        let ids = [0u16, 1, 127, 128, 16_383, 16_384, u16::MAX];
        for msg in messages() {
            let body = encode_message(&msg).unwrap();
            for &sender in &ids {
                for receiver in [None, Some(0), Some(129), Some(u16::MAX)] {
                    for &seq in &ids {
                        let want = encode(&frame(sender, receiver, seq, msg.clone())).unwrap();
                        let got = encode_with_body(sender, receiver, seq, &body).unwrap();
                        assert_eq!(got, want, "{msg:?} {sender} {receiver:?} {seq}");
                        assert_eq!(
                            encoded_len_with_body(sender, receiver, seq, &body),
                            Ok(want.len())
                        );
                        let (f, b) = decode_with_body(&want).unwrap();
                        assert_eq!(f, decode(&want).unwrap());
                        assert_eq!(b, body);
                    }
                }
            }
        }
    }

    fn samples(origin: NodeId) -> Message {
        use borelink_proto::{QuantSample, SampleBatch, SampleKind, Samples};
        Message::Samples(borelink_proto::CompactBatch::standalone(&SampleBatch {
            origin,
            sensor: 1,
            boot_epoch: 3,
            first_seq: 1 << 20,
            timestamp_ms: 123_456,
            rate_hz: 100,
            kind: SampleKind::Raw,
            accel_params_version: 2,
            gyro_params_version: 0,
            retained_span: Some(40),
            samples: Samples(vec![
                QuantSample {
                    accel: [1, -2, 19_600],
                    gyro: [3, 0, -4],
                    temp: 4137,
                };
                5
            ]),
        }))
    }

    #[test]
    fn peek_finds_samples_for_me_and_agrees_with_the_full_decoders() {
        let ids = [0u16, 1, 127, 128, 16_384, u16::MAX];
        let mut msgs = messages();
        msgs.extend(ids.iter().map(|&o| samples(o)));
        for msg in msgs {
            let body = encode_message(&msg).unwrap();
            for &sender in &ids {
                for receiver in [None, Some(0), Some(128), Some(u16::MAX)] {
                    let bytes = encode(&frame(sender, receiver, 77, msg.clone())).unwrap();
                    let header = decode_header(&bytes).unwrap();
                    for me in [0u16, 128, 5] {
                        let got = peek(&bytes, me).unwrap();
                        match (&msg, receiver == Some(me)) {
                            (Message::Samples(b), true) => assert_eq!(
                                got,
                                Peek::SamplesForMe {
                                    header,
                                    origin: b.origin,
                                    body: body.clone(),
                                }
                            ),
                            _ => assert_eq!(got, Peek::Header(header)),
                        }
                    }
                    // Whatever the full decoder refuses, peek refuses (one flipped bit).
                    for i in 0..bytes.len() - 1 {
                        let mut bad = bytes.clone();
                        bad[i] ^= 0x10;
                        assert_eq!(
                            peek(&bad, 0).is_ok(),
                            decode_header(&bad).is_ok(),
                            "byte {i}"
                        );
                    }
                }
            }
        }
        assert_eq!(encode_message(&samples(9)).unwrap()[0], SAMPLES_TAG);
    }

    #[test]
    fn body_helpers_refuse_what_encode_refuses() {
        let too_many = Message::EndToEndAck(EndToEndAck {
            origin: 1,
            sensor: 0,
            boot_epoch: 1,
            cumulative: 0,
            sack: vec![SeqRange { start: 2, end: 3 }; borelink_proto::MAX_SACK_RANGES + 1],
        });
        assert!(encode(&frame(1, None, 0, too_many.clone())).is_err());
        assert_eq!(encode_message(&too_many), Err(WireError::TooLarge));
        let huge = vec![7u8; MAX_PAYLOAD_LEN];
        assert_eq!(
            encode_with_body(1, None, 0, &huge),
            Err(WireError::TooLarge)
        );
        assert_eq!(
            encoded_len_with_body(1, None, 0, &huge),
            Err(WireError::TooLarge)
        );
        assert!(decode_with_body(&[1, 2, 3]).is_err());
    }

    /// A datagram around an arbitrary postcard body (valid COBS and CRC).
    fn datagram(body: &[u8]) -> Vec<u8> {
        let mut payload = body.to_vec();
        let crc = CRC32C.checksum(&payload);
        payload.extend_from_slice(&crc.to_le_bytes());
        let mut out = Vec::new();
        cobs::encode_into(&payload, &mut out);
        out.push(FRAME_DELIMITER);
        out
    }

    fn same_as_codec(bytes: &[u8]) {
        let want = borelink_proto::decode_datagram_header(bytes).ok();
        assert_eq!(decode_header(bytes).ok(), want, "{bytes:?}");
    }

    #[test]
    fn header_decoder_agrees_with_the_codec() {
        let mut x: u64 = 11;
        let mut next = || {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1442695040888963407);
            (x >> 33) as usize
        };
        let mut frames = Vec::new();
        for msg in messages() {
            for (s, r, q) in [
                (0, None, 0),
                (300, Some(7), 200),
                (u16::MAX, Some(u16::MAX), u16::MAX),
            ] {
                frames.push(encode(&frame(s, r, q, msg.clone())).unwrap());
            }
        }
        // Hand-made headers: overlong and overflowing varints, bad option tags, short bodies.
        for body in [
            vec![PROTOCOL_VERSION],
            vec![PROTOCOL_VERSION, 0x80, 0x00, 0, 5],
            vec![
                PROTOCOL_VERSION,
                0xff,
                0xff,
                0x03,
                1,
                0x80,
                0x80,
                0x00,
                9,
                9,
            ],
            vec![PROTOCOL_VERSION, 0xff, 0xff, 0x04, 0, 1],
            vec![PROTOCOL_VERSION, 0xff, 0xff, 0x83, 0, 1],
            vec![PROTOCOL_VERSION, 5, 2, 1],
            vec![PROTOCOL_VERSION, 5, 1],
            vec![PROTOCOL_VERSION, 5, 0],
            vec![PROTOCOL_VERSION + 1, 5, 0, 1],
            vec![PROTOCOL_VERSION; 600],
            vec![],
        ] {
            frames.push(datagram(&body));
        }
        for f in &frames {
            same_as_codec(f);
            same_as_codec(&f[..f.len() - 1]);
            let mut extra = f.clone();
            extra.push(1);
            same_as_codec(&extra);
            for _ in 0..64 {
                let mut c = f.clone();
                let bit = next() % (c.len() * 8);
                c[bit / 8] ^= 1 << (bit % 8);
                same_as_codec(&c);
                let cut = next() % c.len();
                same_as_codec(&c[..cut]);
            }
        }
        for len in [0usize, 1, 2, 5, 40, 300, MAX_FRAME_LEN, MAX_FRAME_LEN + 3] {
            let junk: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            same_as_codec(&junk);
            let nonzero: Vec<u8> = junk.iter().map(|&b| b | 1).collect();
            same_as_codec(&nonzero);
        }
    }

    #[test]
    fn cobs_length_matches_the_encoder() {
        let mut x: u32 = 5;
        for len in [0usize, 1, 253, 254, 255, 508, 509, 1000, 3000] {
            for zero_every in [0u32, 3, 300] {
                let data: Vec<u8> = (0..len)
                    .map(|_| {
                        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                        if zero_every > 0 && (x >> 8).is_multiple_of(zero_every) {
                            0
                        } else {
                            (x >> 16) as u8 | 1
                        }
                    })
                    .collect();
                let mut out = Vec::new();
                cobs::encode_into(&data, &mut out);
                assert_eq!(cobs_len(data.iter()), out.len(), "{len} {zero_every}");
            }
        }
    }

    #[test]
    fn cobs_len_by_parts_is_cobs_len() {
        // Runs of non-zero bytes around and across the 254 boundary, split anywhere.
        let mut x: u32 = 7;
        for round in 0..300 {
            let n = (round * 7) % 900;
            let data: Vec<u8> = (0..n)
                .map(|_| {
                    x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    if (x >> 16).is_multiple_of(1 + round as u32 % 300) {
                        0
                    } else {
                        (x >> 8) as u8 | 1
                    }
                })
                .collect();
            let want = cobs_len(data.iter());
            for cut in [0, n / 3, n / 2, n] {
                let (a, rest) = data.split_at(cut);
                let (b, c) = rest.split_at(rest.len() / 2);
                assert_eq!(cobs_len_parts(&[a, b, c]), want, "round {round} cut {cut}");
            }
            let mut out = Vec::new();
            borelink_proto::cobs::encode_into(&data, &mut out);
            assert_eq!(out.len(), want, "round {round}");
        }
    }
}
