//! The side-by-side workload against rust-mavlink, shared by the criterion group
//! `versus_mavlink` and the `codec_profile` example's `versus` mode so both time exactly the
//! same work: one borelink frame of `N` still samples, and the same samples as unsigned
//! MAVLink 2 RAW_IMU frames, one per sample.

use super::{frame, quantised, Scenario};
use borelink_proto::{encode_frame, encode_frame_into, Frame, QuantSample};
use mavlink::dialects::common::{MavMessage, RAW_IMU_DATA};
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

/// Samples per comparison (one borelink frame, `N` MAVLink frames).
pub const N: usize = 10;

/// Both sides' inputs, built once.
pub struct Versus {
    pub frame: Frame,
    /// The borelink frame encoded (the decode input).
    pub ours: Vec<u8>,
    pub msgs: Vec<MavMessage>,
    pub header: MavHeader,
    /// The `N` MAVLink frames back to back (the decode input).
    pub mav_stream: Vec<u8>,
}

impl Versus {
    pub fn new() -> Self {
        let samples = quantised(Scenario::Still, N, 7);
        let msgs: Vec<MavMessage> = samples
            .iter()
            .enumerate()
            .map(|(i, s)| raw_imu(i, s))
            .collect();
        let frame = frame(samples);
        let ours = encode_frame(&frame).expect("the bench frame encodes");
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let mut v = Versus {
            frame,
            ours,
            msgs,
            header,
            mav_stream: Vec::new(),
        };
        let mut stream = Vec::new();
        v.mavlink_encode(&mut stream);
        v.mav_stream = stream;
        v
    }

    /// borelink: the frame into a reused buffer (batch, sample coding, framing, CRC).
    pub fn borelink_encode(&self, out: &mut Vec<u8>) -> usize {
        out.clear();
        encode_frame_into(&self.frame, out).expect("encodes");
        out.len()
    }

    /// MAVLink: one unsigned RAW_IMU frame per sample into a reused buffer.
    pub fn mavlink_encode(&self, out: &mut Vec<u8>) -> usize {
        out.clear();
        for m in &self.msgs {
            mavlink::write_v2_msg(out, self.header, m).expect("writes");
        }
        out.len()
    }

    /// MAVLink: read the `N` frames back.
    pub fn mavlink_decode(stream: &[u8]) -> usize {
        let mut r = MavlinkReader::new(stream);
        let mut n = 0;
        for _ in 0..N {
            let (_, m): (MavHeader, MavMessage) =
                r.read_message(MavlinkVersion::V2).expect("reads");
            n += matches!(m, MavMessage::RAW_IMU(_)) as usize;
        }
        n
    }
}

/// A sample as a MAVLink RAW_IMU message (its fields are i16: the quantised values are
/// clamped, which changes nothing of the cost).
fn raw_imu(i: usize, s: &QuantSample) -> MavMessage {
    let c = |v: i32| v.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16;
    MavMessage::RAW_IMU(RAW_IMU_DATA {
        time_usec: 1_000_000 + 50_000 * i as u64,
        xacc: c(s.accel[0]),
        yacc: c(s.accel[1]),
        zacc: c(s.accel[2]),
        xgyro: c(s.gyro[0]),
        ygyro: c(s.gyro[1]),
        zgyro: c(s.gyro[2]),
        xmag: 0,
        ymag: 0,
        zmag: 0,
    })
}
