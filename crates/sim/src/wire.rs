//! The simulator's own look at the bytes on the medium, through the real codec of
//! `borelink_proto`: whether a corrupted copy still decodes (the CRC must reject it), and
//! the payload size of delivered samples (the numerator of goodput).

use borelink_proto::QuantSample;

/// Whether `bytes` decode as a frame (datagram form).
pub fn decodes(bytes: &[u8]) -> bool {
    borelink_proto::decode_datagram(bytes).is_ok()
}

/// Sample payload bits of a batch: the size of its compact sample block as the codec
/// encodes it (headers, framing, COBS, CRC, acks and beacons are all overhead). Measured
/// by the codec's own length function, without writing the block.
pub fn payload_bits(samples: &[QuantSample]) -> u64 {
    match borelink_proto::samples::encoded_samples_len(samples) {
        Ok(len) => len as u64 * 8,
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::{Beacon, Frame, Message, PROTOCOL_VERSION};

    #[test]
    fn crc_rejects_flipped_bits() {
        let frame = Frame {
            version: PROTOCOL_VERSION,
            sender: 3,
            receiver: None,
            link_seq: 0,
            message: Message::Beacon(Beacon {
                rank: 32,
                hops: 2,
                parent: Some(2),
                seq: 9,
                boot_epoch: 1,
                route_seq: 0,
            }),
        };
        let bytes = borelink_proto::encode_frame(&frame).unwrap();
        assert!(decodes(&bytes));
        for bit in 0..(bytes.len() - 1) * 8 {
            let mut c = bytes.clone();
            c[bit / 8] ^= 1 << (bit % 8);
            assert!(!decodes(&c), "bit {bit} flip slipped through");
        }
    }

    #[test]
    fn payload_is_the_encoded_sample_block() {
        let s: Vec<_> = (0..10)
            .map(|i| crate::traffic::sample(1, 1, 1, 0, i))
            .collect();
        let bits = payload_bits(&s);
        assert!(bits > 0 && bits < 10 * 7 * 32, "{bits}");
        let encoded = borelink_proto::encode_samples(&s).unwrap();
        assert_eq!(bits, encoded.len() as u64 * 8);
    }
}
