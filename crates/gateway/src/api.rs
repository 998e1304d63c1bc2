//! The gateway's HTTP API (axum): node list, parameter pushes and Prometheus metrics.
//!
//! The request and response types and the paths are the contract crate's (`borelink_api`),
//! shared with every client; this module routes, checks and answers.
//!
//! Routes (all JSON except `/metrics`; errors are `{"error": message}` with a 4xx/5xx code,
//! plus `"reason"` on a 422 refusal by content, see [`ApiError::refused`]):
//! - `GET  /api/v1/nodes`               the string in depth order
//! - `GET  /api/v1/nodes/{id}`          one node
//! - `POST /api/v1/nodes/{id}/params`   sign and push a parameter set -> 202 `{push_id, ...}`
//! - `POST /api/v1/nodes/{id}/params/rollback`  re-sign an earlier version as the next -> 202
//! - `GET  /api/v1/pushes/{id}`         where a push stands
//! - `POST /api/v1/nodes/{id}/output`   sign and send a `SetOutput` command -> 202 `CommandInfo`
//! - `GET  /api/v1/commands/{id}`       where a command stands
//! - `GET  /metrics`                    Prometheus text format
//! - `/api/v1/calibrations...`          the calibration service ([`calibration`])

use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::{Extension, Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use borelink_api::{
    route, CommandInfo, ErrorBody, NodeInfo, NodeList, OutputRequest, PushInfo, RateCheck,
    RollbackRequest,
};
use borelink_keys::SigningKey;
use borelink_proto::{NodeId, ParamSet, RejectReason, SampleKind, MAX_SENSORS_PER_NODE};
use tokio::sync::mpsc;

pub use borelink_api::{PushRequest, DEFAULT_REF_TEMP_C, PARAM_FILE_FORMAT};

pub mod calibration;
pub mod guard;
pub mod push;
pub mod serve;

pub use push::{PushFailure, Pusher};

use crate::commands::{CommandError, CommandHandle};
use crate::metrics::{self, RuntimeMetrics};
use crate::store::{unix_ms, StoreError, StoreHandle, StoreReader};

/// A signed set handed to the runtime to push (`push_id` is the store's id).
#[derive(Debug)]
pub struct PushCommand {
    pub push_id: i64,
    pub set: ParamSet,
}

/// Shared state of the API handlers.
#[derive(Clone)]
pub struct ApiState {
    inner: Arc<Inner>,
    /// The calibration service (its routes answer 503 without one).
    calibration: Option<crate::calibration::CalibrationHandle>,
    /// Node commands (`None`: this API state sends none; their endpoints answer 503).
    commands: Option<CommandHandle>,
    /// What the API lets in (tokens, `Host`, `Origin`, JSON bodies).
    guard: guard::Guard,
}

struct Inner {
    reader: Arc<Mutex<StoreReader>>,
    store: StoreHandle,
    pusher: Arc<Pusher>,
    metrics: Arc<RuntimeMetrics>,
    expected_rate_hz: Option<u16>,
}

impl ApiState {
    pub fn new(
        db_path: &std::path::Path,
        store: StoreHandle,
        key: SigningKey,
        pushes: mpsc::Sender<PushCommand>,
        metrics: Arc<RuntimeMetrics>,
        expected_rate_hz: Option<u16>,
    ) -> Result<ApiState, StoreError> {
        let reader = Arc::new(Mutex::new(StoreReader::open(db_path)?));
        let pusher = Arc::new(Pusher::new(reader.clone(), store.clone(), key, pushes));
        Ok(ApiState {
            inner: Arc::new(Inner {
                reader,
                store,
                pusher,
                metrics,
                expected_rate_hz,
            }),
            calibration: None,
            commands: None,
            guard: guard::Guard::open(),
        })
    }

    /// The state with the calibration service's handle (its routes answer from then on).
    pub fn with_calibration(mut self, handle: crate::calibration::CalibrationHandle) -> Self {
        self.calibration = Some(handle);
        self
    }

    /// The signed-push path (shared with the calibration service).
    pub fn pusher(&self) -> Arc<Pusher> {
        self.inner.pusher.clone()
    }

    /// The same state with the admission rules `guard` (default: [`guard::Guard::open`]).
    pub fn with_guard(mut self, guard: guard::Guard) -> ApiState {
        self.guard = guard;
        self
    }

    /// The same state with node commands sent through `commands`.
    pub fn with_commands(mut self, commands: CommandHandle) -> ApiState {
        self.commands = Some(commands);
        self
    }

    /// Runs `f` with the read connection on the blocking pool.
    async fn read<T: Send + 'static>(
        &self,
        f: impl FnOnce(&StoreReader) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, ApiError> {
        blocking_read(&self.inner.reader, f).await
    }
}

/// Runs `f` with `reader` on the blocking pool.
async fn blocking_read<T: Send + 'static>(
    reader: &Arc<Mutex<StoreReader>>,
    f: impl FnOnce(&StoreReader) -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ApiError> {
    let reader = reader.clone();
    tokio::task::spawn_blocking(move || {
        let reader = reader.lock().unwrap_or_else(|p| p.into_inner());
        f(&reader)
    })
    .await
    .map_err(|e| ApiError::internal(format!("query task: {e}")))?
    .map_err(|e| ApiError::internal(e.to_string()))
}

/// An error answer: status code + [`ErrorBody`] (`{"error": message}`, and `"reason"` when
/// refused by content).
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    body: ErrorBody,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            body: ErrorBody {
                error: message.into(),
                reason: None,
                details: Vec::new(),
            },
        }
    }
    /// HTTP 422 `{"error": message, "reason": reason.as_str()}`: a set the target node would
    /// refuse by content, refused before signing with the node's own reason name.
    pub fn refused(reason: RejectReason, message: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::UNPROCESSABLE_ENTITY,
            body: ErrorBody {
                error: message.into(),
                reason: Some(reason.as_str().to_string()),
                details: Vec::new(),
            },
        }
    }
    /// The answer's message.
    pub fn message(&self) -> &str {
        &self.body.error
    }
    /// The answer's status code.
    pub fn status(&self) -> StatusCode {
        self.status
    }
    fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
    fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, message)
    }
    fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(self.body)).into_response()
    }
}

/// The API router.
pub fn router(state: ApiState) -> Router {
    Router::new()
        .route(route::NODES, get(list_nodes))
        .route(route::NODE, get(get_node))
        .route(route::NODE_PARAMS, post(post_params))
        .route(route::NODE_PARAMS_ROLLBACK, post(post_rollback))
        .route(route::PUSH, get(get_push))
        .route(route::NODE_OUTPUT, post(post_output))
        .route(route::COMMAND, get(get_command))
        .route(route::METRICS, get(get_metrics))
        .route(
            route::CALIBRATIONS,
            get(calibration::list).post(calibration::create),
        )
        .route(route::CALIBRATION, get(calibration::get))
        .route(route::CALIBRATION_CONFIRM, post(calibration::confirm))
        .route(route::CALIBRATION_CANCEL, post(calibration::cancel))
        .route(route::CALIBRATION_RESULT, get(calibration::result))
        .fallback(|| async { ApiError::not_found("no such endpoint") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(
                StatusCode::METHOD_NOT_ALLOWED,
                "method not allowed on this endpoint",
            )
        })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            guard::admit,
        ))
        .with_state(state)
}

fn parse_node_id(s: &str) -> Result<NodeId, ApiError> {
    match s.parse::<NodeId>() {
        Ok(0) => Err(ApiError::bad_request("node 0 is the gateway itself")),
        Ok(id) => Ok(id),
        Err(_) => Err(ApiError::bad_request(format!(
            "bad node id {s:?}: expected an integer 1..=65535"
        ))),
    }
}

/// A triad named in a request (`"accel"` or `"gyro"`), or the 400 that says so.
fn parse_triad(s: &str) -> Result<borelink_proto::Triad, ApiError> {
    s.parse().map_err(|_| {
        ApiError::bad_request(format!("bad triad {s:?}: expected \"accel\" or \"gyro\""))
    })
}

/// The contract's node object: the store's row, plus the rate check when a rate is expected.
fn node_info(mut row: crate::store::NodeRow, expected: Option<u16>) -> NodeInfo {
    row.rate_check = expected.map(|exp| RateCheck {
        expected_rate_hz: exp,
        rate_mismatch: row.rate_hz.is_some_and(|r| r != exp),
    });
    row
}

async fn list_nodes(State(st): State<ApiState>) -> Result<Json<NodeList>, ApiError> {
    let now = unix_ms();
    let rows = st.read(move |r| r.nodes(now)).await?;
    let exp = st.inner.expected_rate_hz;
    let nodes = rows.into_iter().map(|n| node_info(n, exp)).collect();
    let health = st.inner.store.counters().health();
    let store = borelink_api::StoreStatus {
        state: if health.failing.is_some() {
            "failing"
        } else {
            "ok"
        }
        .into(),
        failing_since_ms: health.failing.as_ref().map(|f| f.0),
        error: health.failing.map(|f| f.1),
        write_failures: health.storage_failures,
    };
    Ok(Json(NodeList {
        nodes,
        now_ms: now,
        store: Some(store),
    }))
}

async fn get_node(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<NodeInfo>, ApiError> {
    let id = parse_node_id(&id)?;
    let now = unix_ms();
    match st.read(move |r| r.node(id, now)).await? {
        Some(row) => Ok(Json(node_info(row, st.inner.expected_rate_hz))),
        None => Err(ApiError::not_found(format!("unknown node {id}"))),
    }
}

async fn get_push(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<PushInfo>, ApiError> {
    let id: i64 = id
        .parse()
        .map_err(|_| ApiError::not_found(format!("unknown push {id:?}")))?;
    match st.read(move |r| r.push(id)).await? {
        Some(p) => Ok(Json(p)),
        None => Err(ApiError::not_found(format!("unknown push {id}"))),
    }
}

async fn get_metrics(State(st): State<ApiState>) -> Result<Response, ApiError> {
    let now = unix_ms();
    let (totals, nodes) = st.read(move |r| Ok((r.totals()?, r.nodes(now)?))).await?;
    let body = metrics::render(
        &totals,
        &nodes,
        st.inner.store.counters(),
        &st.inner.metrics,
    );
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        body,
    )
        .into_response())
}

/// Who made a request: the token's name (the guard put it there), or
/// [`borelink_api::ANONYMOUS`] when the API runs without tokens.
fn caller_name(caller: Option<Extension<guard::Caller>>) -> String {
    caller.map_or_else(|| borelink_api::ANONYMOUS.to_string(), |Extension(c)| c.0)
}

/// The answer to a push attempt.
fn push_answer(r: Result<borelink_api::PushAccepted, PushFailure>) -> Result<Response, ApiError> {
    match r {
        Ok(answer) => Ok((StatusCode::ACCEPTED, Json(answer)).into_response()),
        Err(PushFailure::Refused(refused)) => Ok(refused.into_response()),
        Err(PushFailure::Api(e)) => Err(e),
    }
}

async fn post_params(
    State(st): State<ApiState>,
    Path(id): Path<String>,
    caller: Option<Extension<guard::Caller>>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let target = parse_node_id(&id)?;
    let req: PushRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request(format!("bad request body: {e}")))?;
    let origin = crate::store::PushOrigin::by(caller_name(caller));
    push_answer(st.inner.pusher.push(target, &req, origin).await)
}

async fn post_rollback(
    State(st): State<ApiState>,
    Path(id): Path<String>,
    caller: Option<Extension<guard::Caller>>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let target = parse_node_id(&id)?;
    let req: RollbackRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request(format!("bad request body: {e}")))?;
    push_answer(
        st.inner
            .pusher
            .rollback(target, &req, caller_name(caller))
            .await,
    )
}

fn commands(st: &ApiState) -> Result<&CommandHandle, ApiError> {
    st.commands.as_ref().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "this gateway sends no node commands",
        )
    })
}

async fn post_output(
    State(st): State<ApiState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let node = parse_node_id(&id)?;
    let req: OutputRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request(format!("bad request body: {e}")))?;
    let kind = SampleKind::from_name(&req.kind).ok_or_else(|| {
        ApiError::bad_request(format!(
            "bad kind {:?}: expected \"raw\" or \"corrected\"",
            req.kind
        ))
    })?;
    if usize::from(req.sensor) >= MAX_SENSORS_PER_NODE {
        return Err(ApiError::bad_request(format!(
            "bad sensor {}: a node has at most {MAX_SENSORS_PER_NODE} sensors",
            req.sensor
        )));
    }
    let ticket = commands(&st)?
        .set_output(node, req.sensor, kind)
        .await
        .map_err(|e| match e {
            CommandError::UnknownNode(_) => ApiError::not_found(e.to_string()),
            CommandError::UnknownSensor { .. } => ApiError::bad_request(e.to_string()),
            CommandError::SeqExhausted(_) => ApiError::new(StatusCode::CONFLICT, e.to_string()),
            CommandError::ShuttingDown => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string())
            }
            CommandError::Store(_) => ApiError::internal(e.to_string()),
        })?;
    Ok((StatusCode::ACCEPTED, Json(ticket.info())).into_response())
}

async fn get_command(
    State(st): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<CommandInfo>, ApiError> {
    let unknown = || ApiError::not_found(format!("unknown command {id:?}"));
    let n: u64 = id.parse().map_err(|_| unknown())?;
    commands(&st)?.get(n).map(Json).ok_or_else(unknown)
}

#[cfg(test)]
mod tests;
