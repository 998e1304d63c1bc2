//! The calibration service's routes (`borelink_api::route::CALIBRATION*`, bodies of
//! `borelink_api::calibration`): create, list, get, confirm, cancel, result. The handlers
//! check what can be checked from the request and the store (plan text, triad, rig, node,
//! its sample rate and output kind), then ask the service task
//! (`crate::calibration::CalibrationHandle`); sessions the service does not hold (finished
//! in an earlier run) are read from the store.
//!
//! Status codes: 201 created; 400 a bad body, rig, plan text, triad or option; 404 an
//! unknown node or session; 409 a node without samples yet, a second active session for a
//! (node, sensor), a confirm for another station, a finished session, a result before the
//! solve; 422 `plan_refused` (with the plan check's errors in `details`) — nothing stored;
//! 503 the service is not running.

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use borelink_api::calibration::failure;
use borelink_api::{
    CalibrationInfo, CalibrationList, CalibrationRequest, CalibrationResult, ConfirmRequest,
    ErrorBody,
};
use borelink_calib::Plan;
use borelink_proto::{Triad, MAX_SENSORS_PER_NODE};

use super::{ApiError, ApiState};
use crate::calibration::{self, CalibrationHandle, Create, Refusal, Request, Rig};
use crate::store::calibrations::NewSession;
use crate::store::unix_ms;

/// Sessions `GET /api/v1/calibrations` lists at most (newest first).
pub const LIST_LIMIT: usize = 200;

impl From<Refusal> for ApiError {
    fn from(r: Refusal) -> ApiError {
        match r {
            Refusal::BadRequest(m) => ApiError::bad_request(m),
            Refusal::NotFound => ApiError::not_found("unknown calibration session"),
            Refusal::Conflict(m) => ApiError::new(StatusCode::CONFLICT, m),
            Refusal::PlanRefused { message, errors } => ApiError {
                status: StatusCode::UNPROCESSABLE_ENTITY,
                body: ErrorBody {
                    error: message,
                    reason: Some(failure::PLAN_REFUSED.to_string()),
                    details: errors,
                },
            },
            Refusal::Internal(m) => ApiError::internal(m),
            Refusal::Unavailable => ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "the calibration service is not running",
            ),
        }
    }
}

fn service(st: &ApiState) -> Result<&CalibrationHandle, ApiError> {
    st.calibration
        .as_ref()
        .ok_or_else(|| Refusal::Unavailable.into())
}

fn parse_session_id(s: &str) -> Result<i64, ApiError> {
    s.parse::<i64>()
        .ok()
        .filter(|id| *id > 0)
        .ok_or_else(|| ApiError::not_found(format!("unknown calibration session {s:?}")))
}

/// The request checked against itself and the store: the session to create.
async fn validate(st: &ApiState, req: CalibrationRequest) -> Result<Create, ApiError> {
    let node = req.node;
    if node == 0 {
        return Err(ApiError::bad_request("node 0 is the gateway itself"));
    }
    let triad: Triad = super::parse_triad(&req.triad)?;
    let sensor = req.sensor;
    if usize::from(sensor) >= MAX_SENSORS_PER_NODE {
        return Err(ApiError::bad_request(format!(
            "bad sensor {sensor}: a node has at most {MAX_SENSORS_PER_NODE} sensors"
        )));
    }
    let rig: Rig = req
        .rig
        .parse()
        .map_err(|e: calibration::rig::BadRig| ApiError::bad_request(e.to_string()))?;
    let plan_name = req
        .plan_name
        .clone()
        .filter(|n| !n.trim().is_empty())
        .unwrap_or_else(|| "plan".to_string());
    let plan = Plan::from_toml_str(&req.plan, &plan_name)
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    if plan.triad != triad {
        return Err(ApiError::bad_request(format!(
            "triad {triad} does not match the plan's triad {}",
            plan.triad
        )));
    }
    if req.verify && !req.push {
        return Err(ApiError::bad_request(
            "verify needs push: the corrected output verified is the pushed solution's",
        ));
    }
    let now = unix_ms();
    let (row, stream) = st
        .read(move |r| Ok((r.node(node, now)?, r.sensor_stream(node, sensor)?)))
        .await?;
    if row.is_none() {
        return Err(ApiError::not_found(format!(
            "unknown node {node}: never heard by this gateway"
        )));
    }
    // The session's own sensor's rate: a node's sensors may run at different rates.
    let Some((rate_hz, restore_output)) = stream.filter(|(rate, _)| *rate > 0) else {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "no samples from node {node} sensor {sensor} yet: its sample rate is not known"
            ),
        ));
    };
    Ok(Create {
        session: NewSession {
            node,
            sensor,
            triad,
            plan_name,
            plan_text: req.plan,
            rig: rig.as_str().to_string(),
            push: req.push,
            verify: req.verify,
            samples: req.samples,
            settle_s: req.settle_s,
            rate_hz: f64::from(rate_hz),
            restore_output,
            // Looked up by the service, after the store's flush (`session_reference`).
            reference: None,
            created_ms: now,
        },
        plan,
        rig,
    })
}

pub(super) async fn create(State(st): State<ApiState>, body: Bytes) -> Result<Response, ApiError> {
    let svc = service(&st)?.clone();
    let req: CalibrationRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request(format!("bad request body: {e}")))?;
    let create = Box::new(validate(&st, req).await?);
    let info = svc.ask(|reply| Request::Create { create, reply }).await??;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

pub(super) async fn list(State(st): State<ApiState>) -> Result<Json<CalibrationList>, ApiError> {
    let svc = service(&st)?.clone();
    let live = svc.ask(|reply| Request::List { reply }).await?;
    let stored = st.read(|r| r.calibrations(LIST_LIMIT)).await?;
    let mut sessions: Vec<CalibrationInfo> = stored
        .iter()
        .filter(|row| !live.iter().any(|l| l.id == row.id))
        .map(calibration::stored_info)
        .collect();
    sessions.extend(live);
    sessions.sort_by_key(|s| std::cmp::Reverse(s.id));
    sessions.truncate(LIST_LIMIT);
    Ok(Json(CalibrationList { sessions }))
}

/// A session the service does not hold, from the store (404 if none).
async fn stored(
    st: &ApiState,
    id: i64,
) -> Result<crate::store::calibrations::SessionRow, ApiError> {
    st.read(move |r| r.calibration(id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("unknown calibration session {id}")))
}

pub(super) async fn get(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<CalibrationInfo>, ApiError> {
    let svc = service(&st)?.clone();
    let id = parse_session_id(&id)?;
    if let Some(info) = svc.ask(|reply| Request::Get { id, reply }).await? {
        return Ok(Json(info));
    }
    Ok(Json(calibration::stored_info(&stored(&st, id).await?)))
}

/// Answers a confirm or cancel: the service's, or 409/404 for a session it does not hold.
async fn on_live(
    st: &ApiState,
    id: i64,
    answer: Result<CalibrationInfo, Refusal>,
) -> Result<Json<CalibrationInfo>, ApiError> {
    match answer {
        Ok(info) => Ok(Json(info)),
        Err(Refusal::NotFound) => {
            let row = stored(st, id).await?;
            Err(ApiError::new(
                StatusCode::CONFLICT,
                format!(
                    "calibration {id} is not running (state {})",
                    row.progress.state
                ),
            ))
        }
        Err(other) => Err(other.into()),
    }
}

pub(super) async fn confirm(
    State(st): State<ApiState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<CalibrationInfo>, ApiError> {
    let svc = service(&st)?.clone();
    let id = parse_session_id(&id)?;
    let confirm: ConfirmRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request(format!("bad request body: {e}")))?;
    let answer = svc
        .ask(|reply| Request::Confirm { id, confirm, reply })
        .await?;
    on_live(&st, id, answer).await
}

pub(super) async fn cancel(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<CalibrationInfo>, ApiError> {
    let svc = service(&st)?.clone();
    let id = parse_session_id(&id)?;
    let answer = svc.ask(|reply| Request::Cancel { id, reply }).await?;
    on_live(&st, id, answer).await
}

pub(super) async fn result(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<CalibrationResult>, ApiError> {
    let svc = service(&st)?.clone();
    let id = parse_session_id(&id)?;
    if let Some(r) = svc.ask(|reply| Request::Result { id, reply }).await? {
        return Ok(Json(r?));
    }
    let row = stored(&st, id).await?;
    Ok(Json(calibration::result(id, &row.session, &row.progress)?))
}
