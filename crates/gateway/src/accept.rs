//! The gateway's check before it signs a parameter set: everything the target node would
//! refuse by content, with the node's own rule book (`borelink_params`) and the node's
//! reported limits (`NodeStatus::max_condition_number`, kept in the store's `node_limits`; the
//! default for a node never heard): sensor (when the node reported its sensors), finite,
//! invertible, conditioning, plausibility. The version rule is the gateway's own (it assigns
//! versions), and key and signature are its own doing.
//!
//! A refused set is answered `422 Unprocessable Entity` with
//! `{"error": "<message>", "reason": "<RejectReason::as_str()>"}` — the reason name the node
//! would have put in its ack — and nothing is signed, stored or queued.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use borelink_params::{check_target, check_values, NodeLimits};
use borelink_proto::{ParamBody, RejectReason};
use serde_json::json;

use crate::store::{StoreError, StoreReader};

/// A set the target node would refuse: its reason and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Refused {
    /// The reason the node would give.
    pub reason: RejectReason,
    /// What is wrong, for people.
    pub message: String,
}

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        (
            StatusCode::UNPROCESSABLE_ENTITY,
            Json(json!({ "error": self.message, "reason": self.reason.as_str() })),
        )
            .into_response()
    }
}

/// Checks `body` against what the store knows of its target node; `Some` if it would refuse.
pub fn check(reader: &StoreReader, body: &ParamBody) -> Result<Option<Refused>, StoreError> {
    let sensors = reader.reported_sensors(body.target)?;
    let limits = reader.node_limits(body.target)?;
    Ok(refusal(body, sensors.as_deref(), &limits).err())
}

/// The check itself: `sensors` as the node last reported them (`None`: never), `limits` as
/// it last reported them.
pub fn refusal(
    body: &ParamBody,
    sensors: Option<&[u8]>,
    limits: &NodeLimits,
) -> Result<(), Refused> {
    // A node reports its sensors 0..n, so the count is one past the highest index.
    let sensor_count =
        sensors.map(|list| list.iter().map(|&s| usize::from(s) + 1).max().unwrap_or(0));
    check_target(body, body.target, sensor_count)
        .and_then(|()| check_values(body, limits))
        .map_err(|r| Refused {
            reason: r.reason(),
            message: format!("node {} would refuse this set: {r}", body.target),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::Triad;

    fn body() -> ParamBody {
        ParamBody {
            target: 3,
            sensor: 0,
            triad: Triad::Gyro,
            version: 1,
            m: [[1.01, 0.0, 0.0], [0.0, 0.99, 0.0], [0.0, 0.0, 1.0]],
            b: [0.5, -0.5, 0.1],
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 25.0,
            key_id: [0; 8],
        }
    }

    #[test]
    fn refuses_what_the_node_would_with_its_reason() {
        let d = NodeLimits::default();
        assert_eq!(refusal(&body(), Some(&[0]), &d), Ok(()));
        assert_eq!(refusal(&body(), None, &d), Ok(()));
        let mut b = body();
        b.sensor = 1;
        assert_eq!(
            refusal(&b, Some(&[0]), &d).unwrap_err().reason,
            RejectReason::UnknownSensor
        );
        // Unknown sensor list: the node's count is not known, the sensor is not checked.
        assert_eq!(refusal(&b, None, &d), Ok(()));
        let mut b = body();
        b.m = [[1e-30, 0.0, 0.0], [0.0, 1e-30, 0.0], [0.0, 0.0, 1e-30]];
        let r = refusal(&b, None, &d).unwrap_err();
        assert_eq!(r.reason, RejectReason::Implausible);
        assert!(
            r.message.starts_with("node 3 would refuse"),
            "{}",
            r.message
        );
        let mut b = body();
        b.m[2][2] = 1.9;
        let low = NodeLimits {
            max_condition_number: 1.5,
        };
        assert_eq!(refusal(&b, None, &d), Ok(()));
        assert_eq!(
            refusal(&b, None, &low).unwrap_err().reason,
            RejectReason::IllConditioned
        );
    }
}
