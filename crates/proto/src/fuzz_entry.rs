//! Fuzzing harness bodies (not a stable API): the functions the `fuzz/` targets call and the
//! corpus replay test (`tests/fuzz_corpus.rs`) runs every committed corpus file through, so a
//! fuzz finding becomes a stable regression test. See `docs/fuzzing.md`.
//!
//! [`seal`] is the CRC choice: instead of a build option that skips the CRC check, a harness
//! that wants to reach the message parser (or a machine's handlers) treats its input as the
//! postcard body and appends the correct CRC-32C and the COBS framing itself. Production code
//! is the code fuzzed.

use alloc::vec::Vec;

use crate::frame::{decode_datagram, decode_datagram_header, encode_frame, CRC32C};
use crate::stream::FrameDecoder;
use crate::{cobs, FRAME_DELIMITER};

/// Frames `body` as a datagram the way [`encode_frame`] does:
/// `COBS(body ++ CRC-32C LE) ++ 0x00`, whatever the body holds (no length check).
pub fn seal(body: &[u8]) -> Vec<u8> {
    let mut payload = Vec::with_capacity(body.len() + 4);
    payload.extend_from_slice(body);
    payload.extend_from_slice(&CRC32C.checksum(body).to_le_bytes());
    let mut out = Vec::with_capacity(cobs::max_encoded_len(payload.len()) + 1);
    cobs::encode_into(&payload, &mut out);
    out.push(FRAME_DELIMITER);
    out
}

/// Target `frame_decoder`: `data` as a raw datagram, as a byte stream (whole and split at
/// every 7th byte), and as a postcard body sealed with a valid CRC. Any frame that decodes
/// must re-encode, and its encoding must be a fixed point (`encode(decode(e)) == e`; compared
/// as bytes, so NaN payloads are fine).
pub fn frame_decoder(data: &[u8]) {
    let _ = decode_datagram_header(data);
    check_roundtrip(decode_datagram(data));

    let mut whole = FrameDecoder::new();
    for r in whole.push(data) {
        check_roundtrip(r);
    }
    let mut split = FrameDecoder::new();
    for chunk in data.chunks(7) {
        for r in split.push(chunk) {
            check_roundtrip(r);
        }
    }
    assert_eq!(
        whole.stats(),
        split.stats(),
        "stream statistics depend on chunking"
    );
    assert!(whole.buffered() <= whole.capacity());

    let sealed = seal(data);
    let _ = decode_datagram_header(&sealed);
    check_roundtrip(decode_datagram(&sealed));
}

fn check_roundtrip<E>(r: Result<crate::Frame, E>) {
    let Ok(frame) = r else { return };
    let bytes = encode_frame(&frame).expect("a decoded frame re-encodes");
    let again = decode_datagram(&bytes).expect("a re-encoded frame decodes");
    let bytes2 = encode_frame(&again).expect("a decoded frame re-encodes");
    assert_eq!(bytes, bytes2, "encoding is not a fixed point");
}
