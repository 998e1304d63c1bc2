//! Sparkplug B on the wire: the topic layout (`spBv1.0/<group>/<message type>/<edge
//! node>[/<device>]`), the subset of the public `sparkplug_b.proto` (Eclipse Tahu,
//! `org.eclipse.tahu.protobuf.Payload`) the gateway writes, as hand-written prost messages
//! (same field numbers and types as the `.proto`, so any Sparkplug decoder reads them and the
//! build needs no `protoc`), and the metric names and data types of borelink's messages
//! (`docs/integration.md`).

use prost::Message;

/// The Sparkplug B namespace, the first topic level.
pub const NAMESPACE: &str = "spBv1.0";

/// Sparkplug message types the gateway publishes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MessageType {
    NBirth,
    NDeath,
    DBirth,
    DDeath,
    DData,
}

impl MessageType {
    /// The topic level, as the Sparkplug specification spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            MessageType::NBirth => "NBIRTH",
            MessageType::NDeath => "NDEATH",
            MessageType::DBirth => "DBIRTH",
            MessageType::DDeath => "DDEATH",
            MessageType::DData => "DDATA",
        }
    }
}

/// `spBv1.0/<group>/<type>/<edge node>` or with `/<device>` for a device message.
pub fn topic(group: &str, ty: MessageType, edge_node: &str, device: Option<&str>) -> String {
    match device {
        Some(d) => format!("{NAMESPACE}/{group}/{}/{edge_node}/{d}", ty.as_str()),
        None => format!("{NAMESPACE}/{group}/{}/{edge_node}", ty.as_str()),
    }
}

/// The Sparkplug device id of a node: `node-<id>`.
pub fn device_id(origin: u16) -> String {
    format!("node-{origin}")
}

/// A Sparkplug id (group, edge node, device) must be a non-empty topic level without the
/// MQTT wildcards or separators (`/`, `+`, `#`).
pub fn check_id(name: &str, v: &str) -> Result<(), String> {
    if v.is_empty() {
        return Err(format!("{name}: empty"));
    }
    if let Some(c) = v
        .chars()
        .find(|c| matches!(c, '/' | '+' | '#') || c.is_control())
    {
        return Err(format!(
            "{name}: {v:?} contains {c:?} (a Sparkplug id is one topic level)"
        ));
    }
    Ok(())
}

/// Sparkplug data type codes (`DataType` of the `.proto`).
pub mod datatype {
    pub const INT64: u32 = 4;
    pub const UINT16: u32 = 6;
    pub const UINT32: u32 = 7;
    pub const UINT64: u32 = 8;
    pub const DOUBLE: u32 = 10;
    pub const BOOLEAN: u32 = 11;
    pub const STRING: u32 = 12;
    pub const DATASET: u32 = 16;
}

/// `Payload` (fields 1-3 of the `.proto`; `uuid` and `body` are not written).
#[derive(Clone, PartialEq, Message)]
pub struct Payload {
    #[prost(uint64, optional, tag = "1")]
    pub timestamp: Option<u64>,
    #[prost(message, repeated, tag = "2")]
    pub metrics: Vec<Metric>,
    #[prost(uint64, optional, tag = "3")]
    pub seq: Option<u64>,
}

/// `Payload.Metric` (no alias, metadata, properties).
#[derive(Clone, PartialEq, Message)]
pub struct Metric {
    #[prost(string, optional, tag = "1")]
    pub name: Option<String>,
    #[prost(uint64, optional, tag = "3")]
    pub timestamp: Option<u64>,
    #[prost(uint32, optional, tag = "4")]
    pub datatype: Option<u32>,
    #[prost(bool, optional, tag = "7")]
    pub is_null: Option<bool>,
    #[prost(oneof = "MetricValue", tags = "10, 11, 13, 14, 15, 17")]
    pub value: Option<MetricValue>,
}

/// `Payload.Metric.value`.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum MetricValue {
    #[prost(uint32, tag = "10")]
    IntValue(u32),
    #[prost(uint64, tag = "11")]
    LongValue(u64),
    #[prost(double, tag = "13")]
    DoubleValue(f64),
    #[prost(bool, tag = "14")]
    BooleanValue(bool),
    #[prost(string, tag = "15")]
    StringValue(String),
    #[prost(message, tag = "17")]
    DatasetValue(DataSet),
}

/// `Payload.DataSet`.
#[derive(Clone, PartialEq, Message)]
pub struct DataSet {
    #[prost(uint64, optional, tag = "1")]
    pub num_of_columns: Option<u64>,
    #[prost(string, repeated, tag = "2")]
    pub columns: Vec<String>,
    #[prost(uint32, repeated, packed = "false", tag = "3")]
    pub types: Vec<u32>,
    #[prost(message, repeated, tag = "4")]
    pub rows: Vec<Row>,
}

/// `Payload.DataSet.Row`.
#[derive(Clone, PartialEq, Message)]
pub struct Row {
    #[prost(message, repeated, tag = "1")]
    pub elements: Vec<DataSetValue>,
}

/// `Payload.DataSet.DataSetValue`.
#[derive(Clone, PartialEq, Message)]
pub struct DataSetValue {
    #[prost(oneof = "DataSetValueKind", tags = "1, 2, 4, 5, 6")]
    pub value: Option<DataSetValueKind>,
}

/// `Payload.DataSet.DataSetValue.value`.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum DataSetValueKind {
    #[prost(uint32, tag = "1")]
    IntValue(u32),
    #[prost(uint64, tag = "2")]
    LongValue(u64),
    #[prost(double, tag = "4")]
    DoubleValue(f64),
    #[prost(bool, tag = "5")]
    BooleanValue(bool),
    #[prost(string, tag = "6")]
    StringValue(String),
}

impl Metric {
    fn new(name: &str, datatype: u32, value: MetricValue) -> Metric {
        Metric {
            name: Some(name.to_string()),
            timestamp: None,
            datatype: Some(datatype),
            is_null: None,
            value: Some(value),
        }
    }

    pub fn u16(name: &str, v: u16) -> Metric {
        Metric::new(name, datatype::UINT16, MetricValue::IntValue(u32::from(v)))
    }

    pub fn u32(name: &str, v: u32) -> Metric {
        Metric::new(name, datatype::UINT32, MetricValue::IntValue(v))
    }

    pub fn u64(name: &str, v: u64) -> Metric {
        Metric::new(name, datatype::UINT64, MetricValue::LongValue(v))
    }

    pub fn string(name: &str, v: &str) -> Metric {
        Metric::new(name, datatype::STRING, MetricValue::StringValue(v.into()))
    }

    pub fn boolean(name: &str, v: bool) -> Metric {
        Metric::new(name, datatype::BOOLEAN, MetricValue::BooleanValue(v))
    }

    pub fn dataset(name: &str, v: DataSet) -> Metric {
        Metric::new(name, datatype::DATASET, MetricValue::DatasetValue(v))
    }

    pub fn double(name: &str, v: f64) -> Metric {
        Metric::new(name, datatype::DOUBLE, MetricValue::DoubleValue(v))
    }

    /// A metric of type `datatype` without a value (`is_null`): a `DBIRTH` declaration, or a
    /// field the record does not have.
    pub fn null(name: &str, datatype: u32) -> Metric {
        Metric {
            name: Some(name.to_string()),
            timestamp: None,
            datatype: Some(datatype),
            is_null: Some(true),
            value: None,
        }
    }

    /// The metric's unsigned integer value (`int_value` or `long_value`).
    pub fn as_u64(&self) -> Option<u64> {
        match self.value {
            Some(MetricValue::IntValue(v)) => Some(u64::from(v)),
            Some(MetricValue::LongValue(v)) => Some(v),
            _ => None,
        }
    }
}

impl Payload {
    /// The metric named `name`, if present.
    pub fn metric(&self, name: &str) -> Option<&Metric> {
        self.metrics
            .iter()
            .find(|m| m.name.as_deref() == Some(name))
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode_to_vec()
    }

    /// Decodes a payload (a consumer's side; the tests use it).
    pub fn from_bytes(b: &[u8]) -> Result<Payload, prost::DecodeError> {
        Payload::decode(b)
    }
}

/// Metric names of a samples `DDATA` (the deduplication key and the samples).
pub mod names {
    pub const ORIGIN: &str = "origin";
    pub const SENSOR: &str = "sensor";
    pub const BOOT_EPOCH: &str = "boot_epoch";
    pub const FIRST_SEQ: &str = "first_seq";
    pub const COUNT: &str = "count";
    pub const KIND: &str = "kind";
    pub const SAMPLES: &str = "samples";
    /// `NBIRTH`/`NDEATH`: the birth-death sequence number.
    pub const BD_SEQ: &str = "bdSeq";
    /// `NBIRTH`: the rebirth command metric Sparkplug host applications expect.
    pub const REBIRTH: &str = "Node Control/Rebirth";
}

/// Columns of the `samples` data set, in order (seq, node time, accel m/s², gyro rad/s, °C).
pub const SAMPLE_COLUMNS: [&str; 9] = [
    "seq",
    "node_time_ms",
    "ax",
    "ay",
    "az",
    "gx",
    "gy",
    "gz",
    "temp_c",
];

/// The data types of [`SAMPLE_COLUMNS`].
pub const SAMPLE_TYPES: [u32; 9] = [
    datatype::UINT64,
    datatype::INT64,
    datatype::DOUBLE,
    datatype::DOUBLE,
    datatype::DOUBLE,
    datatype::DOUBLE,
    datatype::DOUBLE,
    datatype::DOUBLE,
    datatype::DOUBLE,
];

/// An empty samples data set with its columns declared (the `DBIRTH` template).
pub fn samples_dataset(rows: Vec<Row>) -> DataSet {
    DataSet {
        num_of_columns: Some(SAMPLE_COLUMNS.len() as u64),
        columns: SAMPLE_COLUMNS.iter().map(|c| c.to_string()).collect(),
        types: SAMPLE_TYPES.to_vec(),
        rows,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_follow_the_sparkplug_layout() {
        assert_eq!(
            topic("rig7", MessageType::DData, "well-a", Some("node-3")),
            "spBv1.0/rig7/DDATA/well-a/node-3"
        );
        assert_eq!(
            topic("rig7", MessageType::NBirth, "well-a", None),
            "spBv1.0/rig7/NBIRTH/well-a"
        );
        assert!(check_id("group_id", "a/b").is_err());
        assert!(check_id("group_id", "a+").is_err());
        assert!(check_id("group_id", "").is_err());
        assert!(check_id("group_id", "rig-7").is_ok());
    }

    #[test]
    fn payload_round_trips_and_uses_the_proto_field_numbers() {
        let p = Payload {
            timestamp: Some(1),
            metrics: vec![Metric::u64("first_seq", 300)],
            seq: Some(2),
        };
        let b = p.to_bytes();
        // timestamp: field 1 varint; metrics: field 2 length-delimited; seq: field 3 varint.
        assert_eq!(&b[..2], &[0x08, 0x01]);
        assert_eq!(b[2], 0x12);
        assert_eq!(&b[b.len() - 2..], &[0x18, 0x02]);
        assert_eq!(Payload::from_bytes(&b).unwrap(), p);
        assert_eq!(
            Payload::from_bytes(&b)
                .unwrap()
                .metric("first_seq")
                .and_then(Metric::as_u64),
            Some(300)
        );
        assert!(Payload::from_bytes(&[0xff, 0xff]).is_err());
    }
}
