//! The calibration service's HTTP contract (`docs/calibration.md`, "The service"): create a
//! session, read its state and progress, confirm a station on a `prompt` rig, cancel, read
//! the result. Pushing and verification are steps of the session, asked for at creation.
//!
//! Stable names (the `as_str()` of the service's own enums, written here as constants so a
//! client never matches on `Debug` text):
//! - session `state`: [`state`];
//! - `stage`: [`stage`];
//! - station `phase`: [`phase`];
//! - station `kind`: [`station_kind`];
//! - `failure.kind` and the `reason` of a refused creation: [`failure`].

use borelink_calib::SolveReport;
use borelink_capture::VerifyReport;
use borelink_proto::NodeId;
use serde::{Deserialize, Serialize};

/// Session states.
pub mod state {
    /// Waiting for the rig to be set for the current station (a `prompt` rig: for a confirm).
    pub const AWAITING_RIG: &str = "awaiting_rig";
    /// Capturing the current station.
    pub const CAPTURING: &str = "capturing";
    /// Every station in; solving.
    pub const SOLVING: &str = "solving";
    /// The solution's push is pending at the node.
    pub const PUSHING: &str = "pushing";
    /// Asking the node to switch its output (corrected for verification, then back).
    pub const SWITCHING_OUTPUT: &str = "switching_output";
    /// Finished: solved (and pushed and verified when asked).
    pub const DONE: &str = "done";
    /// Ended with a failure (`failure` says which and why).
    pub const FAILED: &str = "failed";
    /// Cancelled.
    pub const CANCELLED: &str = "cancelled";
    /// States after which nothing changes.
    pub const FINISHED: [&str; 3] = [DONE, FAILED, CANCELLED];
}

/// Stages of a session, in order.
pub mod stage {
    /// The plan's stations, raw output.
    pub const CALIBRATE: &str = "calibrate";
    /// Verification stations, raw output (the error before).
    pub const VERIFY_RAW: &str = "verify_raw";
    /// Verification stations, the node's corrected output (the error after).
    pub const VERIFY_CORRECTED: &str = "verify_corrected";
}

/// Phases of the current station's capture.
pub mod phase {
    /// Waiting for the rig.
    pub const AWAITING_RIG: &str = "awaiting_rig";
    /// Waiting for the settle time.
    pub const SETTLING: &str = "settling";
    /// Waiting for a still window.
    pub const WAITING_FOR_STILLNESS: &str = "waiting_for_stillness";
    /// Collecting samples.
    pub const COLLECTING: &str = "collecting";
}

/// What is known of a station's truth (`station.kind`).
pub mod station_kind {
    /// A station of known truth (a rig pose, a gravity vector, a turntable rate...).
    pub const KNOWN: &str = "known";
    /// A fixture-free plan's still pose (`kind = "unknown"`): no truth; the rig's pose is
    /// only a hint.
    pub const UNKNOWN: &str = "unknown";
}

/// Failure kinds (`failure.kind`; `reason` of a 422 refusing a creation).
pub mod failure {
    /// The plan cannot determine the parameters (refused before any capture).
    pub const PLAN_REFUSED: &str = "plan_refused";
    /// A station could not be captured (timeout, too many re-captures, rig error).
    pub const CAPTURE_FAILED: &str = "capture_failed";
    /// The fit is rank-deficient or the target node would refuse it by content.
    pub const SOLVE_REFUSED: &str = "solve_refused";
    /// The node refused the signed set.
    pub const PUSH_REJECTED: &str = "push_rejected";
    /// The push was never acknowledged (deadline passed).
    pub const PUSH_FAILED: &str = "push_failed";
    /// Verification could not be completed (the node did not switch its output, a
    /// verification station failed).
    pub const VERIFY_FAILED: &str = "verify_failed";
}

/// Body of `POST /api/v1/calibrations`. Unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRequest {
    pub node: NodeId,
    pub sensor: u8,
    /// `accel` or `gyro`: must be the plan's triad.
    pub triad: String,
    /// The plan file's text (TOML, the `config/plans/*.toml` format).
    pub plan: String,
    /// The plan's name in messages (its file name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_name: Option<String>,
    /// `prompt` (default: an operator sets the rig and confirms each station) or
    /// `tcp://HOST:PORT` (the gateway drives a rig controller speaking the node control
    /// socket's line protocol).
    #[serde(default = "default_rig")]
    pub rig: String,
    /// Push the solution (signed, as `POST /api/v1/nodes/{id}/params` would) and wait for
    /// the node's ack.
    #[serde(default)]
    pub push: bool,
    /// After the push, capture the verification stations from the node's raw and corrected
    /// output and report the error before and after (needs `push`).
    #[serde(default)]
    pub verify: bool,
    /// Override the plan's samples per station.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u32>,
    /// Override the plan's settle time, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settle_s: Option<f64>,
}

fn default_rig() -> String {
    "prompt".to_string()
}

/// Body of `POST /api/v1/calibrations/{id}/confirm`: the rig is set for this station (the
/// values of the session's `station`; a confirm for another station is refused with 409,
/// so a late or repeated confirm never confirms the next station).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfirmRequest {
    pub stage: String,
    pub index: usize,
}

/// The current station of a session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StationProgress {
    /// [`stage`] name.
    pub stage: String,
    /// Index within the stage.
    pub index: usize,
    /// Stations in the stage.
    pub total: usize,
    pub label: String,
    /// What the rig must do, for an operator ("set the rig to pitch −10°, roll 0° and hold
    /// it still").
    pub instruction: String,
    /// The same as rig controller lines (`pose`, `rotate`, `still`, `temp`).
    pub rig_lines: Vec<String>,
    /// [`phase`] name.
    pub phase: String,
    pub collected: usize,
    pub needed: usize,
    /// Re-captures of this station so far (for a known-angle turn: re-dos).
    pub recaptures: u32,
    /// [`station_kind`] name: whether the station's truth is known (`None` from a gateway
    /// older than the key).
    #[serde(default)]
    pub kind: Option<String>,
    /// A known-angle turn (issue 12 item 3): the planned rotation vector, degrees
    /// (`axis/|axis| · angle`); absent for other stations. `collected` then counts the
    /// integrated samples and `needed` is the expected count (the turn and a still window
    /// before and after it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_deg: Option<[f64; 3]>,
    /// A known-angle turn: the rig's rate, deg/s; absent for other stations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_deg_s: Option<f64>,
}

/// Why a session failed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibrationFailure {
    /// [`failure`] name.
    pub kind: String,
    pub message: String,
}

/// The push step of a session.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PushSummary {
    /// The push's id (`GET /api/v1/pushes/{id}`).
    pub id: i64,
    pub version: u64,
    /// `pending`, `applied`, `rejected` or `failed`.
    pub state: String,
}

/// A line of a session's log (rejections, warnings, steps), oldest first.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibrationLogLine {
    pub at_ms: i64,
    pub message: String,
}

/// `GET /api/v1/calibrations/{id}` (and the answer to create, confirm and cancel).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationInfo {
    pub id: i64,
    pub node: NodeId,
    pub sensor: u8,
    pub triad: String,
    pub plan: String,
    pub rig: String,
    pub push: bool,
    pub verify: bool,
    /// [`state`] name.
    pub state: String,
    /// The current station (while awaiting the rig or capturing).
    pub station: Option<StationProgress>,
    /// Stations captured, all stages.
    pub stations_done: usize,
    /// Stations to capture, all stages.
    pub stations_total: usize,
    /// The plan check's warnings (before any capture) and the solver's.
    pub warnings: Vec<String>,
    /// The most recent log lines (at most 50).
    pub log: Vec<CalibrationLogLine>,
    pub failure: Option<CalibrationFailure>,
    pub push_info: Option<PushSummary>,
    pub created_ms: i64,
    pub updated_ms: i64,
}

/// `GET /api/v1/calibrations`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationList {
    pub sessions: Vec<CalibrationInfo>,
}

/// `GET /api/v1/calibrations/{id}/result` (409 before the solve): the solver's report
/// (flattened: `m`, `b`, `m_std`, `b_std`, `condition_number`, `residual_rms`,
/// `warnings`, ...), the session id, the push and the verification when done. This object
/// is what `borelink calibrate --json` prints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationResult {
    pub session: i64,
    pub node: NodeId,
    pub sensor: u8,
    pub triad: String,
    /// [`state`] name at the time of the query.
    pub state: String,
    #[serde(flatten)]
    pub report: SolveReport,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub push: Option<PushSummary>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verify: Option<VerifyReport>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<CalibrationFailure>,
}
