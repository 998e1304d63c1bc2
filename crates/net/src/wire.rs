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
    cobs, Frame, FrameHeader, Message, NodeId, CRC32C, FRAME_DELIMITER, MAX_PAYLOAD_LEN,
    PROTOCOL_VERSION,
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
/// parsed): enough for a frame overheard on the way to another node.
pub fn decode_header(bytes: &[u8]) -> Result<FrameHeader, WireError> {
    borelink_proto::decode_datagram_header(bytes).map_err(|_| WireError::Malformed)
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

/// Longest postcard header: version 1, sender 3, receiver 1 + 3, link sequence 3.
const MAX_HEADER_LEN: usize = 11;

/// The postcard encoding of a frame header (version, sender, receiver, link sequence):
/// unsigned LEB128 varints, `Option` as a 0/1 tag.
fn header_bytes(
    sender: NodeId,
    receiver: Option<NodeId>,
    link_seq: u16,
) -> ([u8; MAX_HEADER_LEN], usize) {
    fn varint(out: &mut [u8; MAX_HEADER_LEN], at: &mut usize, mut v: u16) {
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
    varint(&mut out, &mut at, sender);
    match receiver {
        None => {
            out[at] = 0;
            at += 1;
        }
        Some(r) => {
            out[at] = 1;
            at += 1;
            varint(&mut out, &mut at, r);
        }
    }
    varint(&mut out, &mut at, link_seq);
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
    Ok(cobs_len(hdr[..hlen].iter().chain(body).chain(&crc)) + 1)
}

/// Length of the COBS encoding of `bytes` (no delimiter), as `cobs::encode_into` builds it:
/// one code byte to start, then one byte per input byte, plus one after every run of 254
/// non-zero bytes.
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
            }),
            Message::Beacon(Beacon {
                rank: u16::MAX,
                hops: u8::MAX,
                parent: None,
                seq: u16::MAX,
                boot_epoch: u32::MAX,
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

    #[test]
    fn cobs_length_matches_the_encoder() {
        let mut x: u32 = 5;
        for len in [0usize, 1, 253, 254, 255, 508, 509, 1000, 3000] {
            for zero_every in [0u32, 3, 300] {
                let data: Vec<u8> = (0..len)
                    .map(|_| {
                        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                        if zero_every > 0 && (x >> 8) % zero_every == 0 {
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
}
