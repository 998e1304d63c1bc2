//! Encoding and decoding of frames for the machines: a thin wrapper over the codec so the
//! machines never depend on its error types, plus the link-timing arithmetic derived from
//! the bit rate (serialisation time of a frame).

use crate::Duration;
use borelink_proto::{Frame, FrameHeader, Message, NodeId, PROTOCOL_VERSION};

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
