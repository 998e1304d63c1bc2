//! The one HTTP client of the gateway API (`borelink push`, `status`, `calibrate`, `demo`): typed calls
//! over `reqwest` with the contract's types (`borelink_api`), and typed errors that keep the
//! HTTP status and the gateway's error body ([`ClientError`]). [`BlockingClient`] wraps it
//! for the demo's synchronous supervisor loop.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use borelink_api::{
    route, CalibrationInfo, CalibrationRequest, CalibrationResult, ConfirmRequest, ErrorBody,
    NodeList, PushAccepted, PushInfo, PushRequest, RollbackRequest,
};
use borelink_proto::NodeId;
use reqwest::StatusCode;
use serde::de::DeserializeOwned;

/// Default gateway API base URL.
pub const DEFAULT_GATEWAY: &str = "http://127.0.0.1:7700";

/// The environment variable a bearer token may come from (`--token-file` wins).
pub const TOKEN_ENV: &str = "BORELINK_TOKEN";

/// How a command reaches the gateway's API: its URL and, for a gateway with a token file,
/// the caller's bearer token (flattened into every command that talks to a gateway).
#[derive(clap::Args, Clone, Debug)]
pub struct GatewayAccess {
    /// Gateway HTTP API base URL.
    #[arg(long, default_value = DEFAULT_GATEWAY)]
    pub gateway: String,
    /// File holding the API's bearer token (`name:token` or the bare token; the gateway's
    /// `http_token_file` format). Default: the `BORELINK_TOKEN` environment variable.
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
}

impl GatewayAccess {
    /// A client of this gateway, each request bounded by `timeout`.
    pub fn client(&self, timeout: Duration) -> anyhow::Result<Client> {
        let token = match &self.token_file {
            Some(p) => Some(read_token(p)?),
            None => std::env::var(TOKEN_ENV)
                .ok()
                .filter(|t| !t.trim().is_empty()),
        };
        Client::with_token(&self.gateway, timeout, token.as_deref())
    }
}

/// The token of a token file: its first line that is not blank or a `#` comment, after the
/// `name:` when there is one.
pub fn read_token(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the token file {}", path.display()))?;
    let line = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .with_context(|| format!("{}: no token in the file", path.display()))?;
    Ok(line
        .split_once(':')
        .map_or(line, |(_, t)| t.trim())
        .to_string())
}

/// Default time one request may take.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// Why a call did not give the answer asked for.
#[derive(Debug)]
pub enum ClientError {
    /// No answer: the connection failed or timed out.
    Unreachable { base: String, message: String },
    /// The gateway answered an error status, with its error body (a body that is not the
    /// contract's JSON becomes the `error` text).
    Status {
        what: String,
        status: StatusCode,
        body: ErrorBody,
    },
    /// Anything else (the request could not be sent, the answer is not the contract's JSON).
    Other(String),
}

impl ClientError {
    /// The HTTP status of an error answer.
    pub fn status(&self) -> Option<StatusCode> {
        match self {
            ClientError::Status { status, .. } => Some(*status),
            _ => None,
        }
    }

    /// The gateway's reason name of a refusal by content (HTTP 422), if this is one.
    pub fn refusal_reason(&self) -> Option<&str> {
        match self {
            ClientError::Status { status, body, .. }
                if *status == StatusCode::UNPROCESSABLE_ENTITY =>
            {
                body.reason.as_deref()
            }
            _ => None,
        }
    }
}

impl std::fmt::Display for ClientError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClientError::Unreachable { base, message } => {
                write!(f, "gateway {base} unreachable: {message}")
            }
            ClientError::Status { what, status, body } => {
                write!(f, "{what}: gateway answered {status}: {}", body.error)?;
                if let Some(r) = &body.reason {
                    write!(f, " (reason {r})")?;
                }
                Ok(())
            }
            ClientError::Other(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for ClientError {}

/// The error of a non-success answer: the contract's [`ErrorBody`] when the body is one,
/// otherwise the body text as the message.
pub fn status_error(what: &str, status: StatusCode, text: &str) -> ClientError {
    let body = serde_json::from_str::<ErrorBody>(text).unwrap_or_else(|_| ErrorBody {
        error: if text.is_empty() {
            "no message".into()
        } else {
            text.to_string()
        },
        reason: None,
        details: Vec::new(),
    });
    ClientError::Status {
        what: what.to_string(),
        status,
        body,
    }
}

/// An async client of one gateway.
#[derive(Clone)]
pub struct Client {
    base: String,
    http: reqwest::Client,
}

impl Client {
    /// A client of the API at `base` (`http://host:port`), each request bounded by `timeout`.
    pub fn new(base: &str, timeout: Duration) -> anyhow::Result<Client> {
        Client::with_token(base, timeout, None)
    }

    /// [`Client::new`] sending `Authorization: Bearer <token>` with every request.
    pub fn with_token(
        base: &str,
        timeout: Duration,
        token: Option<&str>,
    ) -> anyhow::Result<Client> {
        let base = base.trim_end_matches('/').to_string();
        anyhow::ensure!(
            base.starts_with("http://") || base.starts_with("https://"),
            "--gateway must be an http:// URL, got {base:?}"
        );
        let mut headers = reqwest::header::HeaderMap::new();
        if let Some(t) = token {
            let mut v = reqwest::header::HeaderValue::from_str(&format!("Bearer {}", t.trim()))
                .context("the token is not a valid header value")?;
            v.set_sensitive(true);
            headers.insert(reqwest::header::AUTHORIZATION, v);
        }
        let http = reqwest::Client::builder()
            .timeout(timeout)
            .default_headers(headers)
            .build()
            .context("building the HTTP client")?;
        Ok(Client { base, http })
    }

    /// Sends `req`; the body text of a success answer.
    async fn text(&self, req: reqwest::RequestBuilder, what: &str) -> Result<String, ClientError> {
        let resp = req.send().await.map_err(|e| {
            if e.is_connect() || e.is_timeout() {
                ClientError::Unreachable {
                    base: self.base.clone(),
                    message: e.to_string(),
                }
            } else {
                ClientError::Other(format!("{what}: {e}"))
            }
        })?;
        let status = resp.status();
        let text = resp
            .text()
            .await
            .map_err(|e| ClientError::Other(format!("{what}: {e}")))?;
        if status.is_success() {
            Ok(text)
        } else {
            Err(status_error(what, status, &text))
        }
    }

    async fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T, ClientError> {
        let what = format!("GET {path}");
        let text = self
            .text(self.http.get(format!("{}{path}", self.base)), &what)
            .await?;
        decode(&what, &text)
    }

    /// `GET /api/v1/nodes`.
    pub async fn nodes(&self) -> Result<NodeList, ClientError> {
        self.get(route::NODES).await
    }

    /// `GET /api/v1/pushes/{id}`.
    pub async fn push(&self, id: i64) -> Result<PushInfo, ClientError> {
        self.get(&route::push(id)).await
    }

    /// `POST path` with a JSON body (`None`: no body).
    async fn post<B: serde::Serialize, T: DeserializeOwned>(
        &self,
        path: &str,
        body: Option<&B>,
    ) -> Result<T, ClientError> {
        let what = format!("POST {path}");
        let mut req = self.http.post(format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(b);
        }
        let text = self.text(req, &what).await?;
        decode(&what, &text)
    }

    /// `POST /api/v1/nodes/{id}/params`: sign and push a set.
    pub async fn push_params(
        &self,
        node: NodeId,
        req: &PushRequest,
    ) -> Result<PushAccepted, ClientError> {
        self.post(&route::node_params(node), Some(req)).await
    }

    /// `POST /api/v1/nodes/{id}/params/rollback`: re-sign an earlier version as the next one
    /// and push it.
    pub async fn rollback_params(
        &self,
        node: NodeId,
        req: &RollbackRequest,
    ) -> Result<PushAccepted, ClientError> {
        self.post(&route::node_params_rollback(node), Some(req))
            .await
    }

    /// `POST /api/v1/calibrations`: start a calibration session (a plan the check refuses
    /// is a 422 with reason `plan_refused` and the check's errors in `details`).
    pub async fn create_calibration(
        &self,
        req: &CalibrationRequest,
    ) -> Result<CalibrationInfo, ClientError> {
        self.post(route::CALIBRATIONS, Some(req)).await
    }

    /// `GET /api/v1/calibrations/{id}`.
    pub async fn calibration(&self, id: i64) -> Result<CalibrationInfo, ClientError> {
        self.get(&route::calibration(id)).await
    }

    /// `POST /api/v1/calibrations/{id}/confirm`: the prompt rig is set for this station.
    pub async fn confirm_station(
        &self,
        id: i64,
        req: &ConfirmRequest,
    ) -> Result<CalibrationInfo, ClientError> {
        self.post(&route::calibration_confirm(id), Some(req)).await
    }

    /// `POST /api/v1/calibrations/{id}/cancel`.
    pub async fn cancel_calibration(&self, id: i64) -> Result<CalibrationInfo, ClientError> {
        self.post::<(), _>(&route::calibration_cancel(id), None)
            .await
    }

    /// `GET /api/v1/calibrations/{id}/result` (409 before the solve).
    pub async fn calibration_result(&self, id: i64) -> Result<CalibrationResult, ClientError> {
        self.get(&route::calibration_result(id)).await
    }

    /// The base URL (`http://host:port`).
    pub fn base(&self) -> &str {
        &self.base
    }

    /// `GET /metrics`: the Prometheus text.
    pub async fn metrics(&self) -> Result<String, ClientError> {
        let what = format!("GET {}", route::METRICS);
        self.text(
            self.http.get(format!("{}{}", self.base, route::METRICS)),
            &what,
        )
        .await
    }
}

fn decode<T: DeserializeOwned>(what: &str, text: &str) -> Result<T, ClientError> {
    serde_json::from_str(text).map_err(|e| {
        ClientError::Other(format!(
            "{what}: the answer is not the API's JSON ({e}): {text:.200}"
        ))
    })
}

/// A current-thread runtime for the CLI's one-shot commands.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// [`Client`] for synchronous code: each call runs on its own current-thread runtime.
pub struct BlockingClient {
    rt: tokio::runtime::Runtime,
    client: Client,
}

impl BlockingClient {
    pub fn new(base: &str, timeout: Duration) -> anyhow::Result<BlockingClient> {
        Ok(BlockingClient {
            rt: runtime()?,
            client: Client::new(base, timeout)?,
        })
    }

    pub fn nodes(&self) -> Result<NodeList, ClientError> {
        self.rt.block_on(self.client.nodes())
    }

    pub fn metrics(&self) -> Result<String, ClientError> {
        self.rt.block_on(self.client.metrics())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_422_body_keeps_the_status_message_and_reason() {
        let e = status_error(
            "POST /api/v1/nodes/3/params",
            StatusCode::UNPROCESSABLE_ENTITY,
            r#"{"error": "condition number 2000 above the node's limit 1000", "reason": "ill_conditioned"}"#,
        );
        assert_eq!(e.refusal_reason(), Some("ill_conditioned"));
        match &e {
            ClientError::Status { status, body, .. } => {
                assert_eq!(*status, StatusCode::UNPROCESSABLE_ENTITY);
                assert_eq!(
                    body.error,
                    "condition number 2000 above the node's limit 1000"
                );
            }
            other => panic!("not a status error: {other:?}"),
        }
        let shown = e.to_string();
        assert!(
            shown.contains("422") && shown.contains("above the node's limit"),
            "{shown}"
        );
        assert!(shown.contains("ill_conditioned"), "{shown}");
    }

    #[test]
    fn other_error_statuses_are_not_refusals() {
        let e = status_error(
            "POST /api/v1/nodes/42/params",
            StatusCode::NOT_FOUND,
            r#"{"error": "unknown node 42: never heard by this gateway"}"#,
        );
        assert_eq!(e.refusal_reason(), None);
        assert_eq!(
            e.to_string(),
            "POST /api/v1/nodes/42/params: gateway answered 404 Not Found: unknown node 42: never heard by this gateway"
        );
        // A reason on another status is kept but is not a refusal by content.
        let e = status_error(
            "x",
            StatusCode::BAD_REQUEST,
            r#"{"error": "e", "reason": "ill_conditioned"}"#,
        );
        assert_eq!(e.refusal_reason(), None);
        // A body that is not the contract's JSON becomes the message.
        let e = status_error("GET /x", StatusCode::BAD_GATEWAY, "upstream down");
        match e {
            ClientError::Status { body, .. } => {
                assert_eq!(body.error, "upstream down");
                assert_eq!(body.reason, None);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn answers_that_are_not_the_contract_are_errors_not_defaults() {
        let e = decode::<PushAccepted>("POST /p", r#"{"push_id": 7}"#).unwrap_err();
        assert!(
            matches!(e, ClientError::Other(ref m) if m.contains("POST /p")),
            "{e}"
        );
    }
}
