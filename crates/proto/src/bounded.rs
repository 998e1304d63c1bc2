//! Bounded `Vec` deserialisation for the variable-length message fields.
//!
//! serde's default `Vec` visitor pre-allocates from the length the input claims (up to 1 MiB);
//! these visitors allocate at most the field's named bound and reject longer sequences while
//! reading, so a forged length prefix cannot make a decoder allocate.

use alloc::vec::Vec;
use core::fmt;
use core::marker::PhantomData;

use serde::de::{Deserialize, Deserializer, Error, SeqAccess, Visitor};

use crate::message::{SensorStatus, SeqRange, MAX_SACK_RANGES, MAX_SENSORS_PER_NODE};

struct BoundedVec<T, const MAX: usize>(PhantomData<T>);

impl<'de, T: Deserialize<'de>, const MAX: usize> Visitor<'de> for BoundedVec<T, MAX> {
    type Value = Vec<T>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "a sequence of at most {MAX} elements")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
        if let Some(n) = seq.size_hint() {
            if n > MAX {
                return Err(A::Error::invalid_length(n, &self));
            }
        }
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(MAX));
        while let Some(item) = seq.next_element()? {
            if out.len() == MAX {
                return Err(A::Error::invalid_length(MAX + 1, &self));
            }
            out.push(item);
        }
        Ok(out)
    }
}

/// `NodeStatus.sensors`: at most [`MAX_SENSORS_PER_NODE`].
pub(crate) fn sensors<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<SensorStatus>, D::Error> {
    d.deserialize_seq(BoundedVec::<SensorStatus, MAX_SENSORS_PER_NODE>(
        PhantomData,
    ))
}

/// `EndToEndAck.sack`: at most [`MAX_SACK_RANGES`].
pub(crate) fn sack<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<SeqRange>, D::Error> {
    d.deserialize_seq(BoundedVec::<SeqRange, MAX_SACK_RANGES>(PhantomData))
}
