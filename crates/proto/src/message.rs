//! Every message type on the wire.
//!
//! Rules (see `docs/protocol.md`): the frame starts with a version byte; enums are
//! append-only (postcard encodes variants by declaration order); no `skip_serializing_if`,
//! `flatten` or `untagged`. Every variable-length field has a named bound checked on decode.

use alloc::vec::Vec;
use serde::{Deserialize, Serialize};

/// Version byte carried first in every frame.
pub const PROTOCOL_VERSION: u8 = 3;

/// Node identifier. `0` is the surface gateway; string nodes are `1..`, node 1 nearest the surface.
pub type NodeId = u16;

/// The gateway's node id.
pub const GATEWAY_ID: NodeId = 0;

/// Most sensors (IMUs) one node reports.
pub const MAX_SENSORS_PER_NODE: usize = 4;

/// Most selective-ack ranges in one end-to-end ack.
pub const MAX_SACK_RANGES: usize = 8;

/// One frame on any medium: the link-layer header plus one message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Always [`PROTOCOL_VERSION`]; first byte of the encoding.
    pub version: u8,
    /// The node that transmitted this frame on this hop (not the origin).
    pub sender: NodeId,
    /// The intended next hop; `None` = broadcast (beacons), not link-acknowledged. On the
    /// wire one varint: 0 = `None`, else the id + 1 ([`crate::receiver`]).
    #[serde(with = "crate::receiver")]
    pub receiver: Option<NodeId>,
    /// Per (sender, receiver) link sequence number, for hop-by-hop acks. 0 for broadcasts.
    pub link_seq: u16,
    pub message: Message,
}

/// Append-only: add new variants at the end only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    Beacon(Beacon),
    /// A batch in its compressed wire form; [`crate::CompactBatch::resolve`] gives the
    /// full [`SampleBatch`].
    Samples(crate::CompactBatch),
    Status(NodeStatus),
    Params(ParamSet),
    ParamAck(ParamAck),
    EndToEndAck(EndToEndAck),
    LinkAck(LinkAck),
    /// A signed command for one node, sent down from the gateway (routed like `Params`).
    Command(SignedCommand),
    /// The node's answer to a command, sent up (routed like `ParamAck`).
    CommandAck(CommandAck),
}

/// Routing advertisement, broadcast periodically by the gateway and by every joined node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Beacon {
    /// Path cost to the gateway in 1/16 expected transmissions (ETX × 16); gateway = 0.
    pub rank: u16,
    /// Hops to the gateway; gateway = 0.
    pub hops: u8,
    /// The sender's current preferred parent (`None` for the gateway or an orphan).
    pub parent: Option<NodeId>,
    /// Sender's beacon counter (wraps); lets receivers estimate beacon loss.
    pub seq: u16,
    /// Sender's boot epoch: a change tells neighbours it restarted.
    pub boot_epoch: u32,
    /// The route sequence number: the gateway's beacon counter, as the sender last learned
    /// it down its route (wraps; the gateway sends its own `seq`). A route whose number has
    /// stopped advancing leads to no gateway (a cut string): repair does not take it.
    pub route_seq: u16,
}

/// Whether a batch carries raw sensor output or output of the correction stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SampleKind {
    Raw,
    Corrected,
}

/// A batch of consecutive IMU samples from one sensor of one origin node, every field
/// explicit: what the node submits and the gateway delivers. On the wire it travels as a
/// [`crate::CompactBatch`] (the fields a receiver can infer omitted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleBatch {
    /// The node whose sensor produced the samples.
    pub origin: NodeId,
    /// Sensor index on that node.
    pub sensor: u8,
    /// Increments on every restart of the origin; (origin, boot_epoch, seq) is unique.
    pub boot_epoch: u32,
    /// Sequence number of the first sample; sample `i` has `first_seq + i`.
    pub first_seq: u32,
    /// Time of the first sample, milliseconds since the origin booted.
    pub timestamp_ms: u64,
    /// Nominal sample rate, Hz.
    pub rate_hz: u16,
    pub kind: SampleKind,
    /// Accelerometer parameter-set version active when the samples were taken (0 = none).
    pub accel_params_version: u64,
    /// Gyroscope parameter-set version active when the samples were taken (0 = none).
    pub gyro_params_version: u64,
    /// `Some(n)`: when this batch left the origin it still held (and would resend) every
    /// sample of the stream from `first_seq - n` on; anything older that has not arrived
    /// is gone (the same news as a status's `oldest_retained_seq`, but on every frame, so
    /// the gateway closes such gaps at once). `None`: not stated.
    pub retained_span: Option<u32>,
    /// The quantised samples (their encoding is in the codec module).
    pub samples: Samples,
}

/// One quantised IMU sample: integer counts of the quanta documented in `docs/protocol.md`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct QuantSample {
    /// Acceleration x, y, z in counts of the accelerometer quantum.
    pub accel: [i32; 3],
    /// Angular rate x, y, z in counts of the gyroscope quantum.
    pub gyro: [i32; 3],
    /// Temperature in counts of the temperature quantum.
    pub temp: i32,
}

/// The samples of a batch. In memory a plain vector; on the wire a compact
/// entropy-coded block (serde impls in [`crate::samples`]; at most
/// [`crate::MAX_SAMPLES_PER_BATCH`] samples).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Samples(pub Vec<QuantSample>);

/// Periodic node health report, sent up to the gateway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeStatus {
    pub node: NodeId,
    pub boot_epoch: u32,
    pub uptime_s: u32,
    pub parent: Option<NodeId>,
    pub rank: u16,
    pub hops: u8,
    /// Link quality to the parent: acknowledged share of data transmissions, 0..=255 = 0..100 %.
    pub parent_link_quality: u8,
    /// Bytes queued for the uplink right now.
    pub queue_bytes: u32,
    /// Frames this node dropped since boot, all reasons.
    pub frames_dropped: u32,
    /// Per-sensor stream state; at most [`MAX_SENSORS_PER_NODE`] (checked while decoding).
    #[serde(deserialize_with = "crate::bounded::sensors")]
    pub sensors: Vec<SensorStatus>,
    /// The node's limit on the 2-norm condition number of a pushed `M0` (its configured
    /// `max_condition_number`, as f32: the node checks against this same f32 value): the
    /// gateway refuses a set above it before signing. A value
    /// that is not a usable limit (below 1, e.g. the 0 of a status the protocol machine
    /// builds without its owner, or non-finite) states none: the gateway assumes the default.
    pub max_condition_number: f32,
}

/// State of one sensor's sample stream at its origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorStatus {
    pub sensor: u8,
    /// Next sequence number the sensor will use.
    pub next_seq: u32,
    /// Oldest sequence number still held for resend; everything older that the gateway
    /// has not received is lost at the origin (evicted from its ring).
    pub oldest_retained_seq: u32,
    pub accel_params_version: u64,
    pub gyro_params_version: u64,
    /// Latest output of the correction stage (m/s², deg/s, °C), when the node has one.
    pub corrected: Option<CorrectedReading>,
}

/// A corrected reading in physical units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrectedReading {
    pub accel: [f32; 3],
    pub gyro: [f32; 3],
    pub temp_c: f32,
}

/// Which triad of a sensor a parameter set corrects: the one `Triad` type of the project
/// (wire, files, JSON, SQLite, command lines). On the wire postcard encodes it by variant
/// index; in JSON and TOML it is `"accel"` / `"gyro"` ([`Triad::as_str`]); the capitalised
/// names older node stores wrote are still read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Triad {
    /// Accelerometer (m/s²).
    #[serde(alias = "Accel")]
    Accel,
    /// Gyroscope (deg/s).
    #[serde(alias = "Gyro")]
    Gyro,
}

/// The signed part of a parameter set. The signature covers the canonical encoding of this
/// struct (see [`ParamBody::signing_bytes`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamBody {
    pub target: NodeId,
    pub sensor: u8,
    pub triad: Triad,
    /// Strictly increasing per (target, sensor, triad).
    pub version: u64,
    /// `measured = M(T)·true + b(T)`, row-major: `m[i][j]` multiplies `true[j]` into `measured[i]`.
    pub m: [[f32; 3]; 3],
    pub b: [f32; 3],
    /// `M(T) = m + (T − ref_temp_c)·m_per_c`; zeros when no temperature model was fitted.
    pub m_per_c: [[f32; 3]; 3],
    /// `b(T) = b + (T − ref_temp_c)·b_per_c`.
    pub b_per_c: [f32; 3],
    pub ref_temp_c: f32,
    /// Identifies the signing key (first 8 bytes of SHA-256 of the Ed25519 public key).
    pub key_id: [u8; 8],
}

/// A parameter set for one triad of one sensor of one node, sent down from the gateway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamSet {
    pub body: ParamBody,
    /// Ed25519 signature over the canonical encoding of `body`.
    pub signature: Signature,
}

/// A 64-byte Ed25519 signature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Signature(pub [u8; 32], pub [u8; 32]);

/// Why a node refused a parameter set. Append-only.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RejectReason {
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
    /// Finite and well conditioned, but not a MEMS triad's calibration: the singular values
    /// of `M(T)` or `|b(T)|` out of the plausible range (`borelink-params` rules).
    Implausible,
    /// The version (or a command's seq) is above `borelink_params::MAX_VERSION`, the largest
    /// any store can keep (SQLite's signed 64-bit integer); appended in issue 11.
    VersionOutOfRange,
}

/// What the node did with a parameter set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ParamOutcome {
    Applied,
    Rejected(RejectReason),
}

/// The node's answer to a parameter set, sent up to the gateway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamAck {
    pub node: NodeId,
    pub sensor: u8,
    pub triad: Triad,
    pub version: u64,
    /// First 16 bytes of SHA-256 of the canonical encoding of the body the node holds.
    pub digest: [u8; 16],
    pub outcome: ParamOutcome,
}

/// Half-open range of sequence numbers `[start, end)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeqRange {
    pub start: u32,
    pub end: u32,
}

/// The gateway's end-to-end acknowledgement of one origin sensor stream, sent down.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EndToEndAck {
    /// The origin whose samples are acknowledged (the routing target).
    pub origin: NodeId,
    pub sensor: u8,
    pub boot_epoch: u32,
    /// Every sequence number below this is delivered (or accounted lost).
    pub cumulative: u32,
    /// Received ranges above `cumulative`; at most [`MAX_SACK_RANGES`] (checked while decoding).
    #[serde(deserialize_with = "crate::bounded::sack")]
    pub sack: Vec<SeqRange>,
}

/// Hop-by-hop acknowledgement, sent by a receiver back to the frame's sender.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkAck {
    /// Highest link sequence number received in order (cumulative).
    pub cumulative: u16,
    /// Bit `i` set = `cumulative + 1 + i` also received (selective).
    pub selective: u32,
}

/// What a command asks a node to do. Append-only.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NodeCommand {
    /// From the next sample on, `sensor`'s batches carry `kind` (raw or corrected output).
    SetOutput { sensor: u8, kind: SampleKind },
}

/// The signed part of a command. The signature covers [`CommandBody::signing_bytes`]
/// (a domain-separation prefix other than a parameter set's, so a signature over one can
/// never verify as the other).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandBody {
    pub target: NodeId,
    /// Strictly increasing per target: the node accepts only a seq above the last it
    /// accepted (persisted), so a replayed command is refused (`stale_version`).
    pub seq: u64,
    pub command: NodeCommand,
    /// Identifies the signing key (first 8 bytes of SHA-256 of the Ed25519 public key).
    pub key_id: [u8; 8],
}

/// A command for one node, sent down from the gateway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SignedCommand {
    pub body: CommandBody,
    /// Ed25519 signature over [`CommandBody::signing_bytes`].
    pub signature: Signature,
}

/// What the node did with a command. Append-only.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CommandOutcome {
    Applied,
    /// Refused: `bad_signature`, `unknown_key`, `stale_version` (seq not above the last
    /// accepted: a replay), `wrong_target`, `unknown_sensor`, `storage_failed`.
    Rejected(RejectReason),
}

/// The node's answer to a command, sent up to the gateway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandAck {
    pub node: NodeId,
    pub seq: u64,
    pub outcome: CommandOutcome,
}
