//! Consistent Overhead Byte Stuffing (COBS) for the frame layer.
//!
//! COBS removes every `0x00` from a payload at a cost of at most one byte per 254 plus one,
//! so `0x00` can delimit frames on a byte stream. Encoding appends to a `Vec`; decoding works
//! in place (the output is never longer than the input), validates every code byte and never
//! panics.

use alloc::vec::Vec;

/// Largest COBS encoding of `n` payload bytes (without the delimiter).
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Room `encode_in_place` needs between the encoding's start and a payload of `n` bytes:
/// the most the encoding can be longer than its payload.
pub const fn in_place_room(n: usize) -> usize {
    max_encoded_len(n) - n
}

/// Appends the COBS encoding of `data` to `out` (no delimiter).
pub fn encode_into(data: &[u8], out: &mut Vec<u8>) {
    let start = out.len();
    let room = in_place_room(data.len());
    out.reserve(room + data.len());
    out.resize(start + room, 0);
    out.extend_from_slice(data);
    encode_in_place(out, start, start + room);
}

/// Replaces `buf[dst..]`, which holds `in_place_room(n)` bytes of room (any values) then a
/// payload of `n` bytes starting at `src`, by the COBS encoding of the payload (no
/// delimiter). The encoding is written ahead of the bytes still to be read: its length up
/// to any payload byte exceeds the payload's by at most the room.
pub(crate) fn encode_in_place(buf: &mut Vec<u8>, dst: usize, src: usize) {
    assert!(dst <= src && src <= buf.len() && src - dst >= in_place_room(buf.len() - src));
    let end = buf.len();
    let (mut read, mut write) = (src, dst);
    // Each block: a code byte, then up to 254 non-zero bytes moved down. Only a full block
    // (code 0xff, no zero consumed) brings the writer one byte nearer the reader.
    loop {
        let window = (end - read).min(254);
        match buf[read..read + window].iter().position(|&b| b == 0) {
            Some(i) => {
                buf[write] = i as u8 + 1;
                buf.copy_within(read..read + i, write + 1);
                write += 1 + i;
                read += i + 1;
            }
            None => {
                buf[write] = window as u8 + 1;
                buf.copy_within(read..read + window, write + 1);
                write += 1 + window;
                read += window;
                if window < 254 {
                    break;
                }
            }
        }
    }
    buf.truncate(write);
}

/// Why a COBS block was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CobsError {
    /// A `0x00` inside the block (COBS output never contains one).
    #[error("zero byte inside a COBS block at offset {0}")]
    ZeroByte(usize),
    /// A code byte points past the end of the block.
    #[error("COBS code byte at offset {0} overruns the block")]
    Overrun(usize),
}

/// Decodes a COBS block (no delimiter) in place; returns the decoded length.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let len = buf.len();
    let mut read = 0;
    let mut write = 0;
    while read < len {
        let code = buf[read];
        if code == 0 {
            return Err(CobsError::ZeroByte(read));
        }
        let block_end = read + code as usize;
        if block_end > len {
            return Err(CobsError::Overrun(read));
        }
        read += 1;
        while read < block_end {
            let byte = buf[read];
            if byte == 0 {
                return Err(CobsError::ZeroByte(read));
            }
            buf[write] = byte;
            write += 1;
            read += 1;
        }
        // A code below 0xff marks a zero in the payload, except at the very end.
        if code != 0xff && read < len {
            buf[write] = 0;
            write += 1;
        }
    }
    Ok(write)
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::vec;

    fn round_trip(data: &[u8]) {
        let mut enc = Vec::new();
        encode_into(data, &mut enc);
        assert!(!enc.contains(&0), "{data:?} -> {enc:?}");
        assert!(enc.len() <= max_encoded_len(data.len()));
        let n = decode_in_place(&mut enc).unwrap();
        assert_eq!(&enc[..n], data);
    }

    #[test]
    fn known_vectors() {
        let mut enc = Vec::new();
        encode_into(&[0x11, 0x22, 0x00, 0x33], &mut enc);
        assert_eq!(enc, [0x03, 0x11, 0x22, 0x02, 0x33]);
        enc.clear();
        encode_into(&[0x00], &mut enc);
        assert_eq!(enc, [0x01, 0x01]);
        enc.clear();
        encode_into(&[], &mut enc);
        assert_eq!(enc, [0x01]);
    }

    /// The in-place encoder writes what the plain one (one push at a time into a new vector)
    /// writes, after whatever the output already holds.
    #[test]
    fn in_place_matches_a_plain_encoder() {
        // The encoder as first written: one push at a time.
        fn plain(data: &[u8]) -> Vec<u8> {
            let mut out = vec![0];
            let mut code_pos = 0;
            let mut code: u8 = 1;
            for &byte in data {
                if byte == 0 {
                    out[code_pos] = code;
                    code_pos = out.len();
                    out.push(0);
                    code = 1;
                } else {
                    out.push(byte);
                    code += 1;
                    if code == 0xff {
                        out[code_pos] = code;
                        code_pos = out.len();
                        out.push(0);
                        code = 1;
                    }
                }
            }
            out[code_pos] = code;
            out
        }
        let mut x = 5u32;
        for len in [0usize, 1, 2, 253, 254, 255, 256, 508, 509, 510, 1000] {
            for zeros in [0u32, 1, 17, 128, 256] {
                let data: Vec<u8> = (0..len)
                    .map(|_| {
                        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                        if (x >> 8) % 256 < zeros {
                            0
                        } else {
                            (x >> 16) as u8 | 1
                        }
                    })
                    .collect();
                let mut out = vec![0xaa; 3];
                encode_into(&data, &mut out);
                assert_eq!(&out[..3], &[0xaa; 3]);
                assert_eq!(&out[3..], plain(&data), "len {len} zeros {zeros}");
                round_trip(&data);
            }
        }
    }

    #[test]
    fn round_trips_edge_lengths() {
        for len in [0, 1, 253, 254, 255, 508, 509, 600] {
            round_trip(&vec![7u8; len]);
            round_trip(&vec![0u8; len]);
            let mixed: Vec<u8> = (0..len).map(|i| (i % 5) as u8).collect();
            round_trip(&mixed);
        }
    }

    #[test]
    fn rejects_bad_blocks() {
        assert_eq!(
            decode_in_place(&mut [0x05, 1, 2]),
            Err(CobsError::Overrun(0))
        );
        assert_eq!(
            decode_in_place(&mut [0x03, 1, 0]),
            Err(CobsError::ZeroByte(2))
        );
        assert_eq!(decode_in_place(&mut [0x00]), Err(CobsError::ZeroByte(0)));
    }
}
