//! What the API lets in, before any handler runs (issue 11): bearer tokens for every mutating
//! request, JSON bodies only, the `Host` header checked against the bind address (DNS
//! rebinding) and cross-origin requests refused (a browser page cannot push), and every
//! error the framework itself produces (413, 415, an unmatched extractor) rewritten into the
//! API's JSON error shape. The token file format and the rules are in `docs/operations.md`
//! ("API access").

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::{ApiError, ApiState};

/// Largest error body the JSON rewrite reads back from the framework.
const MAX_REWRITTEN_BODY: usize = 4096;

/// Who a request came from: the token's name (recorded with what it changed).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Caller(pub String);

/// One accepted token.
#[derive(Clone)]
struct Token {
    name: String,
    secret: Vec<u8>,
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Token({:?}, <secret>)", self.name)
    }
}

/// Errors reading a token file.
#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} line {line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: no token in the file")]
    Empty { path: String },
}

/// The API's admission rules.
#[derive(Clone, Debug, Default)]
pub struct Guard {
    tokens: Arc<Vec<Token>>,
    /// `Host` values accepted (`None`: any, the API is bound to a wildcard address).
    hosts: Option<Arc<Vec<String>>>,
}

/// Shortest token accepted (bytes): guessing one must be hopeless.
pub const MIN_TOKEN_LEN: usize = 16;

impl Guard {
    /// No tokens, any `Host`: the rules of an API on loopback without a token file (tests).
    pub fn open() -> Guard {
        Guard::default()
    }

    /// The rules for an API bound to `bind`, with the tokens of `token_file` when given.
    /// Refuses an API bound beyond loopback without tokens.
    pub fn new(bind: SocketAddr, token_file: Option<&Path>) -> Result<Guard, String> {
        let tokens = match token_file {
            Some(p) => read_tokens(p).map_err(|e| e.to_string())?,
            None => Vec::new(),
        };
        if tokens.is_empty() && !bind.ip().is_loopback() {
            return Err(format!(
                "http_bind = \"{bind}\" is beyond loopback: set http_token_file so that every \
                 mutating request needs a bearer token (or bind 127.0.0.1)"
            ));
        }
        Ok(Guard {
            tokens: Arc::new(tokens),
            hosts: None,
        }
        .bound_to(bind))
    }

    /// The same rules with `Host` checked against `addr`, the address the listener really
    /// has (a configured port 0 becomes the port the system chose).
    pub fn bound_to(mut self, addr: SocketAddr) -> Guard {
        self.hosts = if addr.ip().is_unspecified() {
            None
        } else {
            let port = addr.port();
            let mut h = vec![addr.to_string()];
            if addr.ip().is_loopback() {
                h.extend([
                    format!("localhost:{port}"),
                    format!("127.0.0.1:{port}"),
                    format!("[::1]:{port}"),
                ]);
            }
            Some(Arc::new(h))
        };
        self
    }

    /// Whether mutating requests need a token.
    pub fn requires_token(&self) -> bool {
        !self.tokens.is_empty()
    }

    fn host_allowed(&self, host: &str) -> bool {
        match &self.hosts {
            None => true,
            Some(h) => h.iter().any(|a| a.eq_ignore_ascii_case(host)),
        }
    }

    /// The caller named by a valid `Authorization: Bearer` header, if any.
    fn caller(&self, headers: &HeaderMap) -> Option<Caller> {
        let value = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
        let presented = value.strip_prefix("Bearer ")?.trim().as_bytes();
        // Every token is compared, in constant time each, so the time says nothing.
        let mut found = None;
        for t in self.tokens.iter() {
            if constant_time_eq(&t.secret, presented) && found.is_none() {
                found = Some(Caller(t.name.clone()));
            }
        }
        found
    }

    /// Checks `req` against the rules: `Err` is the answer to send instead.
    fn check(&self, req: &mut Request) -> Result<(), ApiError> {
        let headers = req.headers();
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        if let Some(host) = host {
            if !self.host_allowed(host) {
                return Err(ApiError::new(
                    StatusCode::MISDIRECTED_REQUEST,
                    format!("Host {host:?} is not this API's address"),
                ));
            }
        }
        if let Some(origin) = headers.get(header::ORIGIN) {
            let same = match (origin.to_str().ok(), host) {
                (Some(o), Some(h)) => o
                    .strip_prefix("http://")
                    .or_else(|| o.strip_prefix("https://"))
                    .is_some_and(|o| o.eq_ignore_ascii_case(h)),
                _ => false,
            };
            if !same {
                return Err(ApiError::new(
                    StatusCode::FORBIDDEN,
                    "cross-origin requests are refused",
                ));
            }
        }
        let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
        if !mutating {
            return Ok(());
        }
        if self.requires_token() {
            let Some(caller) = self.caller(headers) else {
                return Err(ApiError::new(
                    StatusCode::UNAUTHORIZED,
                    "a bearer token is needed for this request (Authorization: Bearer <token>)",
                ));
            };
            req.extensions_mut().insert(caller);
        }
        // A body is announced by a non-zero Content-Length or a Transfer-Encoding.
        let h = req.headers();
        let has_body = h.contains_key(header::TRANSFER_ENCODING)
            || h.get(header::CONTENT_LENGTH)
                .and_then(|v| v.to_str().ok())
                .is_some_and(|v| v.trim() != "0");
        let json = h
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .is_some_and(|v| v.trim().eq_ignore_ascii_case("application/json"));
        if has_body && !json {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "request bodies must be Content-Type: application/json",
            ));
        }
        Ok(())
    }
}

/// The middleware: the rules, then the handler, then errors into the JSON shape.
pub(super) async fn admit(State(st): State<ApiState>, mut req: Request, next: Next) -> Response {
    if let Err(e) = st.guard.check(&mut req) {
        let unauthorized = e.status() == StatusCode::UNAUTHORIZED;
        let mut resp = e.into_response();
        if unauthorized {
            resp.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        return resp;
    }
    json_errors(next.run(req).await).await
}

/// An error answer that is not JSON (the framework's own: 413, 415, a rejected extractor)
/// rewritten as `{"error": text}` with the same status.
async fn json_errors(resp: Response) -> Response {
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let text = match axum::body::to_bytes(resp.into_body(), MAX_REWRITTEN_BODY).await {
        Ok(b) if !b.is_empty() => String::from_utf8_lossy(&b).trim().to_string(),
        _ => status.canonical_reason().unwrap_or("error").to_string(),
    };
    ApiError::new(status, text).into_response()
}

/// Compares two byte strings in time that depends only on their lengths.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Reads a token file: one token a line, `name:token` (the name is recorded with what the
/// caller changes) or a bare token (named `token`); blank lines and `#` comments skipped.
fn read_tokens(path: &Path) -> Result<Vec<Token>, TokenFileError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| TokenFileError::Read {
        path: p.clone(),
        source,
    })?;
    let mut tokens = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (name, secret) = match line.split_once(':') {
            Some((n, s)) => (n.trim(), s.trim()),
            None => ("token", line),
        };
        let bad = |message: String| TokenFileError::Line {
            path: p.clone(),
            line: i + 1,
            message,
        };
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.@".contains(c))
        {
            return Err(bad(format!(
                "bad token name {name:?} (letters, digits, - _ . @)"
            )));
        }
        if secret.len() < MIN_TOKEN_LEN || !secret.chars().all(|c| c.is_ascii_graphic()) {
            return Err(bad(format!(
                "a token is at least {MIN_TOKEN_LEN} printable characters without spaces"
            )));
        }
        tokens.push(Token {
            name: name.to_string(),
            secret: secret.as_bytes().to_vec(),
        });
    }
    if tokens.is_empty() {
        return Err(TokenFileError::Empty { path: p });
    }
    Ok(tokens)
}
