//! Header compression of sample batches (`docs/protocol.md`, "SampleBatch on the wire" and
//! "Stream context"): the per-stream [`StreamContext`] (kind, rate, parameter versions and
//! a timestamp anchor) that a batch carries until the gateway holds it, the batch's wire form
//! [`CompactBatch`] with its flags byte, and the one rule that turns a wire batch and a
//! context into a full [`SampleBatch`] ([`CompactBatch::resolve`]).
//!
//! In the spirit of ROHC's optimistic mode: the fields that rarely change travel only while
//! the receiver may lack them, and a 2-bit context generation in every batch lets the
//! receiver refuse (rather than misapply) a context it does not hold.

use core::fmt;

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::message::{NodeId, SampleBatch, SampleKind, Samples};

/// Context generations are carried modulo this (2 bits of the flags byte).
pub const CONTEXT_GEN_MOD: u8 = 4;

/// Largest sensor index carried inside the flags byte; larger ones follow it as a raw byte.
pub const MAX_INLINE_SENSOR: u8 = 6;

const FLAG_CONTEXT: u8 = 1 << 0;
const FLAG_TIMESTAMP: u8 = 1 << 1;
const FLAG_RETAINED: u8 = 1 << 2;
const GEN_SHIFT: u8 = 3;
const SENSOR_SHIFT: u8 = 5;
const SENSOR_ESCAPE: u8 = 7;

/// What rarely changes in one (origin, sensor, boot epoch) stream: carried by a batch while
/// the gateway may not hold it, omitted otherwise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamContext {
    pub kind: SampleKind,
    /// Nominal sample rate in millihertz; 0 = no fixed rate (every batch then carries its
    /// timestamp unless it starts at the anchor).
    pub rate_mhz: u32,
    /// Accelerometer parameter-set version in force (0 = none).
    pub accel_params_version: u64,
    /// Gyroscope parameter-set version in force (0 = none).
    pub gyro_params_version: u64,
    /// Sequence number of the sample whose time is `anchor_ms`.
    pub anchor_seq: u32,
    /// Time of sample `anchor_seq`, ms since the origin booted.
    pub anchor_ms: u64,
}

/// Why a wire batch could not be turned into a full batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ResolveError {
    #[error("the batch carries no stream context and none of its generation is held")]
    NoContext,
    #[error("first_seq {first_seq} is below the context's anchor {anchor_seq}")]
    SeqBeforeAnchor { first_seq: u32, anchor_seq: u32 },
    #[error("no fixed rate and no explicit timestamp: the time of seq {0} is unknown")]
    NoTimestamp(u32),
    #[error("derived timestamp overflows u64 (anchor {anchor_ms} ms + {offset_ms} ms)")]
    TimestampOverflow { anchor_ms: u64, offset_ms: u64 },
    #[error("rate {0} mHz is not a whole number of hertz up to 65535 (SampleBatch::rate_hz)")]
    RateUnsupported(u32),
}

impl StreamContext {
    /// The context of `b`, anchored at its first sample.
    pub fn of(b: &SampleBatch) -> StreamContext {
        StreamContext {
            kind: b.kind,
            rate_mhz: u32::from(b.rate_hz) * 1000,
            accel_params_version: b.accel_params_version,
            gyro_params_version: b.gyro_params_version,
            anchor_seq: b.first_seq,
            anchor_ms: b.timestamp_ms,
        }
    }

    /// Whether `b`'s kind, rate and versions are this context's (the anchor aside).
    pub fn fits(&self, b: &SampleBatch) -> bool {
        self.kind == b.kind
            && self.rate_mhz == u32::from(b.rate_hz) * 1000
            && self.accel_params_version == b.accel_params_version
            && self.gyro_params_version == b.gyro_params_version
    }

    /// The derived time of sample `seq`: `anchor_ms + ⌊(seq − anchor_seq) · 10⁶ / rate_mhz⌋`
    /// (for whole-hertz rates the same as `⌊k · 1000 / rate_hz⌋`). With no fixed rate only the
    /// anchor itself has a derived time. Checked: never wraps.
    pub fn derive(&self, seq: u32) -> Result<u64, ResolveError> {
        let k = seq
            .checked_sub(self.anchor_seq)
            .ok_or(ResolveError::SeqBeforeAnchor {
                first_seq: seq,
                anchor_seq: self.anchor_seq,
            })?;
        if k == 0 {
            return Ok(self.anchor_ms);
        }
        if self.rate_mhz == 0 {
            return Err(ResolveError::NoTimestamp(seq));
        }
        // k < 2^32 and 10^6 < 2^20: the product fits u64.
        let offset_ms = u64::from(k) * 1_000_000 / u64::from(self.rate_mhz);
        self.anchor_ms
            .checked_add(offset_ms)
            .ok_or(ResolveError::TimestampOverflow {
                anchor_ms: self.anchor_ms,
                offset_ms,
            })
    }

    /// `SampleBatch::rate_hz` of this context's rate.
    pub fn rate_hz(&self) -> Result<u16, ResolveError> {
        if !self.rate_mhz.is_multiple_of(1000) {
            return Err(ResolveError::RateUnsupported(self.rate_mhz));
        }
        u16::try_from(self.rate_mhz / 1000)
            .map_err(|_| ResolveError::RateUnsupported(self.rate_mhz))
    }
}

/// A samples batch as it travels (`Message::Samples`): the stream's identity, the flags
/// byte's presence bits, and only what the gateway cannot infer.
#[derive(Clone, Debug, PartialEq)]
pub struct CompactBatch {
    /// The node whose sensor produced the samples (first on the wire: relays read it).
    pub origin: NodeId,
    /// Sensor index on that node.
    pub sensor: u8,
    /// Generation of the stream context in force, modulo [`CONTEXT_GEN_MOD`].
    pub context_gen: u8,
    pub boot_epoch: u32,
    /// Sequence number of the first sample; sample `i` has `first_seq + i`.
    pub first_seq: u32,
    /// The context in force, while the gateway may lack it (and on every resend).
    pub context: Option<StreamContext>,
    /// Time of the first sample when it is not the context's derived time.
    pub timestamp_ms: Option<u64>,
    /// As [`SampleBatch::retained_span`].
    pub retained_span: Option<u32>,
    pub samples: Samples,
}

impl CompactBatch {
    /// `b` with its own context (anchored at it, generation 0): resolvable with no state.
    pub fn standalone(b: &SampleBatch) -> CompactBatch {
        Self::compress(b, &StreamContext::of(b), 0, true)
    }

    /// `b` under context `ctx` of generation `gen`, carrying the context if `carry`. The
    /// timestamp is explicit when it is not `ctx`'s derived time. A `ctx` that does not fit
    /// `b` is replaced by `b`'s own (carried): the result always resolves to `b`.
    pub fn compress(b: &SampleBatch, ctx: &StreamContext, gen: u8, carry: bool) -> CompactBatch {
        let own;
        let (ctx, carry) = if ctx.fits(b) && ctx.rate_hz().is_ok() {
            (ctx, carry)
        } else {
            own = StreamContext::of(b);
            (&own, true)
        };
        let timestamp_ms =
            (ctx.derive(b.first_seq) != Ok(b.timestamp_ms)).then_some(b.timestamp_ms);
        CompactBatch {
            origin: b.origin,
            sensor: b.sensor,
            context_gen: gen % CONTEXT_GEN_MOD,
            boot_epoch: b.boot_epoch,
            first_seq: b.first_seq,
            context: carry.then_some(*ctx),
            timestamp_ms,
            retained_span: b.retained_span,
            samples: b.samples.clone(),
        }
    }

    /// The full batch, under the context the batch carries or else `held` (the receiver's
    /// context of this stream and generation).
    pub fn resolve(&self, held: Option<&StreamContext>) -> Result<SampleBatch, ResolveError> {
        let ctx = self
            .context
            .as_ref()
            .or(held)
            .ok_or(ResolveError::NoContext)?;
        let timestamp_ms = match self.timestamp_ms {
            Some(t) => t,
            None => ctx.derive(self.first_seq)?,
        };
        Ok(SampleBatch {
            origin: self.origin,
            sensor: self.sensor,
            boot_epoch: self.boot_epoch,
            first_seq: self.first_seq,
            timestamp_ms,
            rate_hz: ctx.rate_hz()?,
            kind: ctx.kind,
            accel_params_version: ctx.accel_params_version,
            gyro_params_version: ctx.gyro_params_version,
            retained_span: self.retained_span,
            samples: self.samples.clone(),
        })
    }

    /// The flags byte: presence bits, context generation, sensor (or its escape).
    fn flags(&self) -> u8 {
        let mut f = 0;
        if self.context.is_some() {
            f |= FLAG_CONTEXT;
        }
        if self.timestamp_ms.is_some() {
            f |= FLAG_TIMESTAMP;
        }
        if self.retained_span.is_some() {
            f |= FLAG_RETAINED;
        }
        f |= (self.context_gen % CONTEXT_GEN_MOD) << GEN_SHIFT;
        f | self.sensor.min(SENSOR_ESCAPE) << SENSOR_SHIFT
    }
}

impl Serialize for CompactBatch {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // A postcard tuple carries no length: absent fields cost nothing.
        let mut t = s.serialize_tuple(MAX_FIELDS)?;
        t.serialize_element(&self.origin)?;
        t.serialize_element(&self.flags())?;
        if self.sensor >= SENSOR_ESCAPE {
            t.serialize_element(&self.sensor)?;
        }
        t.serialize_element(&self.boot_epoch)?;
        t.serialize_element(&self.first_seq)?;
        if let Some(c) = &self.context {
            t.serialize_element(c)?;
        }
        if let Some(ts) = &self.timestamp_ms {
            t.serialize_element(ts)?;
        }
        if let Some(r) = &self.retained_span {
            t.serialize_element(r)?;
        }
        t.serialize_element(&self.samples)?;
        t.end()
    }
}

/// Most fields a wire batch has (every optional one present).
const MAX_FIELDS: usize = 9;

impl<'de> Deserialize<'de> for CompactBatch {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_tuple(MAX_FIELDS, BatchVisitor)
    }
}

struct BatchVisitor;

fn next<'de, T: Deserialize<'de>, A: SeqAccess<'de>>(
    seq: &mut A,
    what: &'static str,
) -> Result<T, A::Error> {
    seq.next_element()?.ok_or_else(|| de::Error::custom(what))
}

impl<'de> Visitor<'de> for BatchVisitor {
    type Value = CompactBatch;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a compact sample batch")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<CompactBatch, A::Error> {
        let origin: NodeId = next(&mut seq, "batch origin")?;
        let flags: u8 = next(&mut seq, "batch flags")?;
        let inline = flags >> SENSOR_SHIFT;
        let sensor = if inline == SENSOR_ESCAPE {
            let s: u8 = next(&mut seq, "batch sensor")?;
            if s < SENSOR_ESCAPE {
                // One encoding per value: an escaped sensor must not fit the flags.
                return Err(de::Error::custom("escaped sensor index below 7"));
            }
            s
        } else {
            inline
        };
        let boot_epoch = next(&mut seq, "batch boot_epoch")?;
        let first_seq = next(&mut seq, "batch first_seq")?;
        let context = if flags & FLAG_CONTEXT != 0 {
            Some(next(&mut seq, "batch context")?)
        } else {
            None
        };
        let timestamp_ms = if flags & FLAG_TIMESTAMP != 0 {
            Some(next(&mut seq, "batch timestamp")?)
        } else {
            None
        };
        let retained_span = if flags & FLAG_RETAINED != 0 {
            Some(next(&mut seq, "batch retained_span")?)
        } else {
            None
        };
        let samples = next(&mut seq, "batch samples")?;
        Ok(CompactBatch {
            origin,
            sensor,
            context_gen: (flags >> GEN_SHIFT) & (CONTEXT_GEN_MOD - 1),
            boot_epoch,
            first_seq,
            context,
            timestamp_ms,
            retained_span,
            samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::QuantSample;
    use alloc::vec;

    fn batch(first_seq: u32, timestamp_ms: u64, rate_hz: u16) -> SampleBatch {
        SampleBatch {
            origin: 3,
            sensor: 1,
            boot_epoch: 2,
            first_seq,
            timestamp_ms,
            rate_hz,
            kind: SampleKind::Corrected,
            accel_params_version: 7,
            gyro_params_version: 9,
            retained_span: None,
            samples: Samples(vec![QuantSample::default(); 3]),
        }
    }

    fn round_trip(c: &CompactBatch) -> CompactBatch {
        let bytes = postcard::to_allocvec(c).unwrap();
        let (back, rest) = postcard::take_from_bytes::<CompactBatch>(&bytes).unwrap();
        assert!(rest.is_empty());
        back
    }

    #[test]
    fn standalone_resolves_without_state() {
        for b in [
            batch(0, 0, 100),
            batch(u32::MAX, u64::MAX, u16::MAX),
            batch(5, 77, 0),
        ] {
            let c = CompactBatch::standalone(&b);
            assert_eq!(c.timestamp_ms, None);
            let back = round_trip(&c);
            assert_eq!(back, c);
            assert_eq!(back.resolve(None).unwrap(), b);
        }
    }

    #[test]
    fn derived_timestamp_is_omitted_and_restored() {
        let anchor = batch(100, 5_000, 100);
        let ctx = StreamContext::of(&anchor);
        let later = batch(130, 5_300, 100);
        let c = CompactBatch::compress(&later, &ctx, 1, false);
        assert_eq!((c.context, c.timestamp_ms, c.context_gen), (None, None, 1));
        let back = round_trip(&c);
        assert_eq!(back.resolve(None), Err(ResolveError::NoContext));
        assert_eq!(back.resolve(Some(&ctx)).unwrap(), later);
        // Not the derived time: carried explicitly, still exact.
        let off = batch(130, 5_301, 100);
        let c = CompactBatch::compress(&off, &ctx, 1, false);
        assert_eq!(c.timestamp_ms, Some(5_301));
        assert_eq!(round_trip(&c).resolve(Some(&ctx)).unwrap(), off);
    }

    #[test]
    fn rounding_is_floor_of_the_anchor_offset() {
        let ctx = StreamContext::of(&batch(0, 10, 3));
        assert_eq!(ctx.derive(1), Ok(10 + 333));
        assert_eq!(ctx.derive(2), Ok(10 + 666));
        assert_eq!(ctx.derive(3), Ok(10 + 1000));
        let sub_hz = StreamContext {
            rate_mhz: 500,
            ..ctx
        };
        assert_eq!(sub_hz.derive(3), Ok(10 + 6000));
        assert_eq!(sub_hz.rate_hz(), Err(ResolveError::RateUnsupported(500)));
    }

    #[test]
    fn derivation_refuses_overflow_and_seq_before_anchor() {
        let ctx = StreamContext::of(&batch(10, u64::MAX - 5, 1));
        assert_eq!(ctx.derive(10), Ok(u64::MAX - 5));
        assert_eq!(
            ctx.derive(11),
            Err(ResolveError::TimestampOverflow {
                anchor_ms: u64::MAX - 5,
                offset_ms: 1000
            })
        );
        assert_eq!(
            ctx.derive(9),
            Err(ResolveError::SeqBeforeAnchor {
                first_seq: 9,
                anchor_seq: 10
            })
        );
        let no_rate = StreamContext::of(&batch(10, 0, 0));
        assert_eq!(no_rate.derive(11), Err(ResolveError::NoTimestamp(11)));
        // A wire batch relying on an overflowing derivation is refused, not wrapped.
        let c = CompactBatch {
            first_seq: u32::MAX,
            context: Some(StreamContext {
                anchor_seq: 0,
                rate_mhz: 1,
                ..ctx
            }),
            ..CompactBatch::standalone(&batch(0, 0, 1))
        };
        assert!(matches!(
            round_trip(&c).resolve(None),
            Err(ResolveError::TimestampOverflow { .. })
        ));
    }

    #[test]
    fn rate_zero_carries_explicit_timestamps() {
        let ctx = StreamContext::of(&batch(0, 0, 0));
        let b = batch(3, 40, 0);
        let c = CompactBatch::compress(&b, &ctx, 0, false);
        assert_eq!(c.timestamp_ms, Some(40));
        assert_eq!(round_trip(&c).resolve(Some(&ctx)).unwrap(), b);
    }

    #[test]
    fn a_context_that_does_not_fit_is_replaced_and_carried() {
        let ctx = StreamContext::of(&batch(0, 0, 100));
        let mut b = batch(10, 100, 100);
        b.accel_params_version = 8;
        let c = CompactBatch::compress(&b, &ctx, 2, false);
        assert_eq!(c.context, Some(StreamContext::of(&b)));
        assert_eq!(round_trip(&c).resolve(Some(&ctx)).unwrap(), b);
    }

    #[test]
    fn sensor_escape_and_flags_are_canonical() {
        for sensor in [0, 6, 7, 8, 255] {
            let mut b = batch(1, 2, 100);
            b.sensor = sensor;
            b.retained_span = Some(u32::MAX);
            let c = CompactBatch::compress(&b, &StreamContext::of(&b), 3, sensor % 2 == 0);
            let bytes = postcard::to_allocvec(&c).unwrap();
            assert!(bytes.len() > 4 + usize::from(sensor >= 7));
            let back = round_trip(&c);
            assert_eq!(back, c);
            assert_eq!(back.resolve(Some(&StreamContext::of(&b))).unwrap(), b);
        }
        // An escaped sensor that would fit the flags byte is not a valid encoding.
        let bytes = [3u8, 7 << SENSOR_SHIFT, 6, 2, 1, 0];
        assert!(postcard::from_bytes::<CompactBatch>(&bytes).is_err());
        // Truncated: an error, never a short batch.
        let c = CompactBatch::standalone(&batch(1, 2, 100));
        let bytes = postcard::to_allocvec(&c).unwrap();
        for len in 0..bytes.len() {
            assert!(
                postcard::from_bytes::<CompactBatch>(&bytes[..len]).is_err(),
                "{len}"
            );
        }
    }

    #[test]
    fn omitted_fields_cost_nothing() {
        let b = batch(1000, 10_000, 100);
        let ctx = StreamContext::of(&batch(0, 0, 100));
        let lean = postcard::to_allocvec(&CompactBatch::compress(&b, &ctx, 0, false)).unwrap();
        let full = postcard::to_allocvec(&CompactBatch::compress(&b, &ctx, 0, true)).unwrap();
        // origin 1, flags 1, epoch 1, first_seq 2, samples (length + bytes).
        assert_eq!(
            lean.len(),
            5 + postcard::to_allocvec(&b.samples).unwrap().len()
        );
        // The context: kind 1, rate 100 000 mHz 3, versions 1 + 1, anchor 1 + 1.
        assert_eq!(full.len(), lean.len() + 8);
    }
}
