//! The frame header's `receiver` on the wire: one varint, 0 = broadcast (`None`), else the
//! node id + 1 (one byte less than postcard's `Option` tag and value). Used through
//! `#[serde(with = "crate::receiver")]`.

use serde::{de, Deserialize, Deserializer, Serializer};

use crate::message::NodeId;

pub fn serialize<S: Serializer>(r: &Option<NodeId>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u32(r.map_or(0, |id| u32::from(id) + 1))
}

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<NodeId>, D::Error> {
    let v = u32::deserialize(d)?;
    match v.checked_sub(1) {
        None => Ok(None),
        Some(id) => NodeId::try_from(id)
            .map(Some)
            .map_err(|_| de::Error::custom("receiver id above 65535")),
    }
}
