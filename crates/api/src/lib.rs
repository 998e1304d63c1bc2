//! The gateway's HTTP API contract: every route's path and the serde types of its request
//! and response bodies, shared by the gateway (`borelink_gateway::api`, the server) and
//! every client (`borelink push`, `status`, `demo`). Types only: no HTTP client, no runtime.
//! The JSON documented in `docs/operations.md` ("HTTP API") is what these types write.
//!
//! Errors are [`ErrorBody`] (`{"error": message}`, plus `"reason"` when the gateway refuses a
//! parameter set by content, HTTP 422). A new endpoint (e.g. the calibration service's) adds
//! its path to [`route`] and its request/response types here, with a JSON shape test.
#![forbid(unsafe_code)]

pub mod calibration;

pub use calibration::{
    CalibrationFailure, CalibrationInfo, CalibrationList, CalibrationLogLine, CalibrationRequest,
    CalibrationResult, ConfirmRequest, PushSummary, StationProgress,
};

use borelink_proto::{NodeId, Triad};
use serde::{Deserialize, Serialize};

/// Route paths: the patterns the server routes (axum `{id}` captures) and the functions
/// clients build concrete paths with.
pub mod route {
    use borelink_proto::NodeId;

    /// `GET`: the string in depth order ([`super::NodeList`]).
    pub const NODES: &str = "/api/v1/nodes";
    /// `GET`: one node ([`super::NodeInfo`]).
    pub const NODE: &str = "/api/v1/nodes/{id}";
    /// `POST` [`super::PushRequest`]: sign and push a parameter set (202
    /// [`super::PushAccepted`]).
    pub const NODE_PARAMS: &str = "/api/v1/nodes/{id}/params";
    /// `POST` [`super::RollbackRequest`]: re-sign an earlier set of (node, sensor, triad) as
    /// the next version and push it (202 [`super::PushAccepted`] with `rollback_of`).
    pub const NODE_PARAMS_ROLLBACK: &str = "/api/v1/nodes/{id}/params/rollback";
    /// `GET`: where a push stands ([`super::PushInfo`]).
    pub const PUSH: &str = "/api/v1/pushes/{id}";
    /// `GET`: Prometheus text format (not JSON).
    pub const METRICS: &str = "/metrics";
    /// `POST` [`super::CalibrationRequest`]: start a calibration session (201
    /// [`super::CalibrationInfo`]; 422 with `reason` `plan_refused` when the plan cannot
    /// determine the parameters). `GET`: every session ([`super::CalibrationList`]).
    pub const CALIBRATIONS: &str = "/api/v1/calibrations";
    /// `GET`: one session's state and progress ([`super::CalibrationInfo`]).
    pub const CALIBRATION: &str = "/api/v1/calibrations/{id}";
    /// `POST` [`super::ConfirmRequest`]: the rig is set for the current station.
    pub const CALIBRATION_CONFIRM: &str = "/api/v1/calibrations/{id}/confirm";
    /// `POST` (no body): cancel the session.
    pub const CALIBRATION_CANCEL: &str = "/api/v1/calibrations/{id}/cancel";
    /// `GET`: the result ([`super::CalibrationResult`]; 409 before the solve).
    pub const CALIBRATION_RESULT: &str = "/api/v1/calibrations/{id}/result";

    /// [`NODE`] for `id`.
    pub fn node(id: NodeId) -> String {
        format!("{NODES}/{id}")
    }

    /// [`NODE_PARAMS`] for `id`.
    pub fn node_params(id: NodeId) -> String {
        format!("{NODES}/{id}/params")
    }

    /// [`NODE_PARAMS_ROLLBACK`] for `id`.
    pub fn node_params_rollback(id: NodeId) -> String {
        format!("{NODES}/{id}/params/rollback")
    }

    /// [`PUSH`] for `id`.
    pub fn push(id: i64) -> String {
        format!("/api/v1/pushes/{id}")
    }

    /// [`CALIBRATION`] for `id`.
    pub fn calibration(id: i64) -> String {
        format!("{CALIBRATIONS}/{id}")
    }

    /// [`CALIBRATION_CONFIRM`] for `id`.
    pub fn calibration_confirm(id: i64) -> String {
        format!("{CALIBRATIONS}/{id}/confirm")
    }

    /// [`CALIBRATION_CANCEL`] for `id`.
    pub fn calibration_cancel(id: i64) -> String {
        format!("{CALIBRATIONS}/{id}/cancel")
    }

    /// [`CALIBRATION_RESULT`] for `id`.
    pub fn calibration_result(id: i64) -> String {
        format!("{CALIBRATIONS}/{id}/result")
    }

    // --- Node commands (issue 10) ---

    /// `POST` [`super::OutputRequest`]: sign and send a `SetOutput` command (202
    /// [`super::CommandInfo`]).
    pub const NODE_OUTPUT: &str = "/api/v1/nodes/{id}/output";
    /// `GET`: where a command stands ([`super::CommandInfo`]).
    pub const COMMAND: &str = "/api/v1/commands/{id}";

    /// [`NODE_OUTPUT`] for `id`.
    pub fn node_output(id: NodeId) -> String {
        format!("{NODES}/{id}/output")
    }

    /// [`COMMAND`] for `id`.
    pub fn command(id: u64) -> String {
        format!("/api/v1/commands/{id}")
    }
}

/// The parameter-file format tag a [`PushRequest`] may carry in `format`.
pub const PARAM_FILE_FORMAT: &str = "borelink-params/1";

/// Reference temperature when a request names none (only matters with temperature terms).
pub const DEFAULT_REF_TEMP_C: f64 = 25.0;

fn default_ref_temp() -> f64 {
    DEFAULT_REF_TEMP_C
}

/// Every error answer: `{"error": message}`, with `"reason"` (a stable
/// `RejectReason::as_str()` name such as `ill_conditioned`) only on HTTP 422, when the
/// gateway refuses a set its target node would refuse by content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Itemised reasons (a refused plan's errors), when there are several.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub details: Vec<String>,
}

/// Body of `POST /api/v1/nodes/{id}/params`. Unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushRequest {
    pub sensor: u8,
    /// `accel` or `gyro` (kept as text so the gateway names a bad value in its own words).
    pub triad: String,
    /// Explicit version: must equal the next one, highest known + 1 (409 otherwise), at most
    /// `borelink_params::MAX_VERSION`; default: that next version.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
    pub m: [[f64; 3]; 3],
    pub b: [f64; 3],
    #[serde(default)]
    pub m_per_c: [[f64; 3]; 3],
    #[serde(default)]
    pub b_per_c: [f64; 3],
    #[serde(default = "default_ref_temp")]
    pub ref_temp_c: f64,
    /// Accepted so a parameter file (`borelink solve --output`) converted to JSON can be
    /// posted as it is: must be [`PARAM_FILE_FORMAT`] when present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    /// The parameter file's provenance table: informational, ignored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<serde_json::Value>,
}

impl PushRequest {
    /// A request for constant parameters `m`, `b` (no temperature terms, default reference
    /// temperature, the gateway picks the version).
    pub fn new(sensor: u8, triad: Triad, m: [[f64; 3]; 3], b: [f64; 3]) -> PushRequest {
        PushRequest {
            sensor,
            triad: triad.as_str().to_string(),
            version: None,
            m,
            b,
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: DEFAULT_REF_TEMP_C,
            format: None,
            provenance: None,
        }
    }

    /// The triad named, if it is one.
    pub fn triad(&self) -> Option<Triad> {
        self.triad.parse().ok()
    }
}

/// Who a push was made by when the API runs without tokens (`pushed_by`).
pub const ANONYMOUS: &str = "anonymous";

/// Prefix of `pushed_by` for a push the calibration service made: `calibration:<session id>`.
pub const CALIBRATION_PUSHER_PREFIX: &str = "calibration:";

/// Body of `POST /api/v1/nodes/{id}/params/rollback`: push again the set the gateway signed
/// as `to_version` for (node, `sensor`, `triad`), re-signed as the next version. Unknown keys
/// are refused.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RollbackRequest {
    pub sensor: u8,
    /// `accel` or `gyro`.
    pub triad: String,
    /// The earlier version whose values are pushed again.
    pub to_version: u64,
}

/// 202 answer to a [`PushRequest`] or a [`RollbackRequest`]: the push is stored and pending.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PushAccepted {
    pub push_id: i64,
    pub node: NodeId,
    pub sensor: u8,
    pub triad: Triad,
    pub version: u64,
    /// Hex id of the key that signed the set.
    pub key_id: String,
    /// Always `pending` in this answer.
    pub state: String,
    /// Who made the push: the bearer token's name, [`ANONYMOUS`] when the API runs without
    /// tokens, `calibration:<session id>` for the calibration service (absent from an older
    /// gateway's answer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pushed_by: Option<String>,
    /// The earlier version this push re-signed (a rollback); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rollback_of: Option<u64>,
}

/// `GET /api/v1/pushes/{id}`: a push as stored.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PushInfo {
    pub id: i64,
    pub node: NodeId,
    pub sensor: u8,
    pub triad: String,
    pub version: u64,
    /// `pending`, `applied`, `rejected` or `failed`.
    pub state: String,
    /// Why it was rejected (the node's reason name) or failed.
    pub reason: Option<String>,
    pub attempts: u32,
    pub created_ms: i64,
    pub updated_ms: i64,
    pub finished_ms: Option<i64>,
    /// Who made the push (see [`PushAccepted::pushed_by`]); `null` for a push recorded by a
    /// gateway older than schema version 2, which did not record it.
    #[serde(default)]
    pub pushed_by: Option<String>,
    /// The earlier version this push re-signed, `null` for an ordinary push.
    #[serde(default)]
    pub rollback_of: Option<u64>,
}

/// One parameter version active at a node.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActiveParam {
    pub sensor: u8,
    pub triad: String,
    pub version: u64,
    /// Unix ms when the gateway learned it became active.
    pub since_ms: i64,
    /// How the gateway learned it: `ack`, `status` or `samples`.
    pub source: String,
}

/// Present on a node when the gateway's config sets `[expect] sample_rate_hz`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RateCheck {
    pub expected_rate_hz: u16,
    /// The node's last batch rate differs from the expected one.
    pub rate_mismatch: bool,
}

/// `GET /api/v1/nodes/{id}` (and each entry of [`NodeList`]): a node as the gateway sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeInfo {
    pub id: NodeId,
    pub boot_epoch: u32,
    pub parent: Option<NodeId>,
    pub hops: Option<u8>,
    pub rank: Option<u16>,
    /// Acknowledged share of data transmissions to its parent, percent (from its last status).
    pub link_quality_pct: Option<f64>,
    pub first_seen_ms: i64,
    pub last_seen_ms: i64,
    /// Seconds since the node was last heard, at the time of the query.
    pub last_seen_s: f64,
    pub uptime_s: Option<u32>,
    pub queue_bytes: Option<u32>,
    pub frames_dropped: Option<u32>,
    /// Nominal sample rate of its last batch, Hz.
    pub rate_hz: Option<u16>,
    pub samples_stored: u64,
    pub duplicates: u64,
    /// Number of loss records (gaps declared lost for good) that add lost samples.
    pub gaps: u64,
    /// Distinct samples in those gaps.
    pub samples_lost: u64,
    pub params: Vec<ActiveParam>,
    /// `expected_rate_hz` and `rate_mismatch`, only with an expected rate configured.
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub rate_check: Option<RateCheck>,
}

impl NodeInfo {
    /// The version active at (`sensor`, `triad`), if the gateway knows one.
    pub fn active_version(&self, sensor: u8, triad: Triad) -> Option<u64> {
        self.params
            .iter()
            .find(|p| p.sensor == sensor && p.triad == triad.as_str())
            .map(|p| p.version)
    }
}

/// `GET /api/v1/nodes`: every node heard, in depth order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeList {
    pub nodes: Vec<NodeInfo>,
    /// The gateway's clock at the query (Unix ms).
    pub now_ms: i64,
    /// The store's write health (absent from an older gateway's answer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub store: Option<StoreStatus>,
}

/// The gateway store's write health, in [`NodeList`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoreStatus {
    /// `ok`, or `failing` while the disk refuses writes (full, I/O error): nothing more is
    /// acknowledged end to end until it writes again, the nodes keep their samples.
    pub state: String,
    /// Since when it is failing (Unix ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failing_since_ms: Option<i64>,
    /// The error that started the failing state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Writes the disk refused since the gateway started.
    pub write_failures: u64,
}

// --- Node commands (issue 10) ---

/// Body of `POST /api/v1/nodes/{id}/output`: switch one sensor's output. `kind` is a
/// `SampleKind::as_str` name, `"raw"` or `"corrected"`. Unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputRequest {
    pub sensor: u8,
    pub kind: String,
}

/// A command as the gateway tracks it: the 202 answer to an [`OutputRequest`] and
/// `GET /api/v1/commands/{id}`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandInfo {
    pub command_id: u64,
    pub node: NodeId,
    pub sensor: u8,
    /// `raw` or `corrected`.
    pub kind: String,
    /// The command's seq (strictly increasing per node, across gateway restarts).
    pub seq: u64,
    /// `pending`, `applied`, `rejected` or `failed` (no ack by the deadline).
    pub state: String,
    /// The node's reason name when rejected.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

#[cfg(test)]
mod tests;
