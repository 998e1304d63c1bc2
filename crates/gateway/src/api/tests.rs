//! API tests: the router driven in-process with `tower::ServiceExt::oneshot`.

use super::*;
use crate::store::{Store, StoreMsg, WriterConfig};
use axum::body::Body;
use axum::http::Request;
use borelink_proto::{NodeStatus, RejectReason, SensorStatus};
use http_body_util::BodyExt;
use serde_json::{json, Value};
use tower::ServiceExt;

struct Fixture {
    store: Option<Store>,
    router: Router,
    pushes: mpsc::Receiver<PushCommand>,
    key: SigningKey,
    metrics: Arc<RuntimeMetrics>,
}

impl Drop for Fixture {
    fn drop(&mut self) {
        if let Some(s) = self.store.take() {
            // Close on a plain thread: the writer's blocking flush must not run on the runtime.
            let _ = std::thread::spawn(move || s.close()).join();
        }
    }
}

fn status(node: u16, hops: u8, sensors: &[u8]) -> NodeStatus {
    NodeStatus {
        node,
        boot_epoch: 1,
        uptime_s: 5,
        parent: Some(node - 1),
        rank: 16 * u16::from(hops),
        hops,
        parent_link_quality: 200,
        queue_bytes: 0,
        frames_dropped: 0,
        max_condition_number: borelink_params::DEFAULT_MAX_CONDITION_NUMBER as f32,
        sensors: sensors
            .iter()
            .map(|&s| SensorStatus {
                sensor: s,
                next_seq: 0,
                oldest_retained_seq: 0,
                accel_params_version: 0,
                gyro_params_version: 0,
                corrected: None,
            })
            .collect(),
    }
}

async fn fixture(name: &str) -> Fixture {
    fixture_with(name, guard::Guard::open()).await
}

async fn fixture_with(name: &str, guard: guard::Guard) -> Fixture {
    let path = crate::store::tests::temp_db(&format!("api-{name}"));
    let store = Store::open(&path, WriterConfig::default()).unwrap();
    let h = store.handle();
    // Node 2 at depth 2 and node 1 at depth 1, both with sensor 0 only.
    h.send(StoreMsg::Status {
        status: status(2, 2, &[0]),
        received_ms: unix_ms(),
    })
    .await
    .unwrap();
    h.send(StoreMsg::Status {
        status: status(1, 1, &[0]),
        received_ms: unix_ms(),
    })
    .await
    .unwrap();
    h.send(StoreMsg::Samples {
        batch: crate::store::tests::batch(1, 0, 1, 0, 5),
        received_ms: unix_ms(),
    })
    .await
    .unwrap();
    h.flush().await.unwrap();
    let key = borelink_keys::generate();
    let (tx, rx) = mpsc::channel(8);
    let metrics = Arc::new(RuntimeMetrics::default());
    let state = ApiState::new(&path, h, key.clone(), tx, metrics.clone(), Some(100))
        .unwrap()
        .with_guard(guard);
    Fixture {
        store: Some(store),
        router: router(state),
        pushes: rx,
        key,
        metrics,
    }
}

async fn call(
    router: &Router,
    method: &str,
    uri: &str,
    body: Option<&str>,
) -> (StatusCode, String, Option<String>) {
    let req = Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json")
        .body(
            body.map(|b| Body::from(b.to_string()))
                .unwrap_or_else(Body::empty),
        )
        .unwrap();
    let resp = router.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let ctype = resp
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string());
    let bytes = resp.into_body().collect().await.unwrap().to_bytes();
    (status, String::from_utf8(bytes.to_vec()).unwrap(), ctype)
}

fn json_of(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

const IDENTITY_BODY: &str =
    r#"{"sensor":0,"triad":"accel","m":[[1.01,0,0],[0,0.99,0],[0,0,1]],"b":[0.1,-0.2,0.05]}"#;

#[tokio::test]
async fn lists_nodes_in_depth_order() {
    let f = fixture("list").await;
    let (code, body, _) = call(&f.router, "GET", "/api/v1/nodes", None).await;
    assert_eq!(code, StatusCode::OK);
    let v = json_of(&body);
    let nodes = v["nodes"].as_array().unwrap();
    let ids: Vec<u64> = nodes.iter().map(|n| n["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, vec![1, 2]);
    assert_eq!(nodes[0]["samples_stored"], 5);
    assert_eq!(nodes[0]["parent"], 0);
    assert_eq!(nodes[0]["hops"], 1);
    assert_eq!(nodes[0]["rate_hz"], 100);
    assert_eq!(nodes[0]["rate_mismatch"], false);
    assert!(nodes[0]["last_seen_s"].as_f64().unwrap() >= 0.0);
    assert!(nodes[0]["params"].as_array().unwrap().is_empty());

    let (code, body, _) = call(&f.router, "GET", "/api/v1/nodes/2", None).await;
    assert_eq!(code, StatusCode::OK);
    assert_eq!(json_of(&body)["hops"], 2);
}

#[tokio::test]
async fn node_errors_are_json_4xx() {
    let f = fixture("node-errors").await;
    let (code, body, _) = call(&f.router, "GET", "/api/v1/nodes/42", None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
    assert!(json_of(&body)["error"]
        .as_str()
        .unwrap()
        .contains("unknown node 42"));
    let (code, body, _) = call(&f.router, "GET", "/api/v1/nodes/abc", None).await;
    assert_eq!(code, StatusCode::BAD_REQUEST);
    assert!(json_of(&body)["error"].is_string());
    let (code, body, _) = call(&f.router, "GET", "/api/v1/nodes/1/params", None).await;
    assert_eq!(code, StatusCode::METHOD_NOT_ALLOWED);
    assert!(json_of(&body)["error"].is_string());
    let (code, body, _) = call(&f.router, "GET", "/api/v1/nope", None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
    assert!(json_of(&body)["error"].is_string());
}

#[tokio::test]
async fn push_is_signed_versioned_recorded_and_handed_to_the_runtime() {
    let mut f = fixture("push").await;
    let (code, body, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{body}");
    let v = json_of(&body);
    assert_eq!(v["version"], 1);
    assert_eq!(v["state"], "pending");
    let push_id = v["push_id"].as_i64().unwrap();

    let cmd = f.pushes.try_recv().expect("push handed to the runtime");
    assert_eq!(cmd.push_id, push_id);
    assert_eq!(cmd.set.body.target, 1);
    assert_eq!(cmd.set.body.version, 1);
    assert_eq!(cmd.set.body.m[0][0], 1.01f32);
    assert_eq!(cmd.set.body.b[1], -0.2f32);
    assert_eq!(cmd.set.body.ref_temp_c, DEFAULT_REF_TEMP_C as f32);
    borelink_keys::verify(&f.key.verifying_key(), &cmd.set).expect("signed with the gateway key");

    let (code, body, _) = call(&f.router, "GET", &format!("/api/v1/pushes/{push_id}"), None).await;
    assert_eq!(code, StatusCode::OK);
    let p = json_of(&body);
    assert_eq!(p["state"], "pending");
    assert_eq!(p["attempts"], 0);
    assert_eq!(p["node"], 1);
    assert!(p["created_ms"].as_i64().unwrap() > 0);

    // The next push of the same triad gets the next version; the gyro triad starts at 1.
    let (_, body, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(json_of(&body)["version"], 2);
    let gyro = IDENTITY_BODY.replace("accel", "gyro");
    let (_, body, _) = call(&f.router, "POST", "/api/v1/nodes/1/params", Some(&gyro)).await;
    assert_eq!(json_of(&body)["version"], 1);

    // A parameter file as JSON (format tag, provenance) plus the sensor is accepted as it is.
    let file = r#"{"format":"borelink-params/1","triad":"gyro","sensor":0,"m":[[1,0,0],[0,1,0],[0,0,1]],"b":[0.5,0,0],"m_per_c":[[0,0,0],[0,0,0],[0,0,0]],"b_per_c":[0.01,0,0],"ref_temp_c":20.0,"provenance":{"source":"table4.csv","residual_rms":0.01}}"#;
    let (code, body, _) = call(&f.router, "POST", "/api/v1/nodes/1/params", Some(file)).await;
    assert_eq!(code, StatusCode::ACCEPTED, "{body}");
    assert_eq!(json_of(&body)["version"], 2);
    let (code, body, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(&file.replace("params/1", "params/9")),
    )
    .await;
    assert_eq!(code, StatusCode::BAD_REQUEST);
    assert!(json_of(&body)["error"]
        .as_str()
        .unwrap()
        .contains("unsupported format"));

    // An explicit version must be the next one (3): below, above or far above is refused
    // with the expected version named, nothing is stored, and the next push still works.
    while f.pushes.try_recv().is_ok() {}
    for v in ["2", "10", "18446744073709551615", "9223372036854775808"] {
        let explicit =
            IDENTITY_BODY.replace("\"sensor\":0", &format!("\"sensor\":0,\"version\":{v}"));
        let (code, body, _) =
            call(&f.router, "POST", "/api/v1/nodes/1/params", Some(&explicit)).await;
        assert_eq!(code, StatusCode::CONFLICT, "{v}: {body}");
        let msg = json_of(&body)["error"].as_str().unwrap().to_string();
        assert!(msg.contains("expected 3"), "{v}: {msg}");
        assert!(f.pushes.try_recv().is_err(), "{v}: nothing handed on");
    }
    let next = IDENTITY_BODY.replace("\"sensor\":0", "\"sensor\":0,\"version\":3");
    let (code, body, _) = call(&f.router, "POST", "/api/v1/nodes/1/params", Some(&next)).await;
    assert_eq!(code, StatusCode::ACCEPTED, "{body}");
    assert_eq!(json_of(&body)["version"], 3);
    let (code, body, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{body}");
    assert_eq!(json_of(&body)["version"], 4);
}

#[test]
fn the_next_version_is_the_highest_known_plus_one_within_the_bound() {
    use super::push::next_version;
    use borelink_params::MAX_VERSION;
    assert_eq!(next_version(1, 0, "accel", 0, None).unwrap(), 1);
    assert_eq!(next_version(1, 0, "accel", 7, Some(8)).unwrap(), 8);
    assert!(next_version(1, 0, "accel", 7, Some(9)).is_err());
    assert_eq!(
        next_version(1, 0, "accel", MAX_VERSION - 1, None).unwrap(),
        MAX_VERSION
    );
    // Nothing follows the bound (nor a value above it, as a legacy database may hold).
    for known in [MAX_VERSION, u64::MAX] {
        let Err(super::push::PushFailure::Api(e)) = next_version(1, 0, "accel", known, None) else {
            panic!("{known}: expected a refusal");
        };
        assert_eq!(e.status(), StatusCode::UNPROCESSABLE_ENTITY);
        assert!(
            e.message().contains("version space exhausted"),
            "{}",
            e.message()
        );
    }
}

#[tokio::test]
async fn push_rejects_bad_requests() {
    let mut f = fixture("push-bad").await;
    let cases: [(&str, String, StatusCode, &str); 8] = [
        (
            "/api/v1/nodes/1/params",
            "{not json".into(),
            StatusCode::BAD_REQUEST,
            "bad request body",
        ),
        (
            "/api/v1/nodes/42/params",
            IDENTITY_BODY.into(),
            StatusCode::NOT_FOUND,
            "unknown node 42",
        ),
        (
            "/api/v1/nodes/x/params",
            IDENTITY_BODY.into(),
            StatusCode::BAD_REQUEST,
            "bad node id",
        ),
        (
            "/api/v1/nodes/1/params",
            IDENTITY_BODY.replace("accel", "mag"),
            StatusCode::BAD_REQUEST,
            "bad triad",
        ),
        (
            "/api/v1/nodes/1/params",
            IDENTITY_BODY.replace("1.01", "1e39"),
            StatusCode::BAD_REQUEST,
            "not a finite",
        ),
        (
            "/api/v1/nodes/1/params",
            IDENTITY_BODY.replace("\"sensor\":0", "\"sensor\":3"),
            StatusCode::BAD_REQUEST,
            "no sensor 3",
        ),
        (
            "/api/v1/nodes/1/params",
            IDENTITY_BODY.replace("\"sensor\":0", "\"sensor\":9"),
            StatusCode::BAD_REQUEST,
            "bad sensor",
        ),
        (
            "/api/v1/nodes/1/params",
            IDENTITY_BODY.replace("\"b\"", "\"bias\""),
            StatusCode::BAD_REQUEST,
            "bad request body",
        ),
    ];
    for (uri, body, want, text) in cases {
        let (code, answer, ctype) = call(&f.router, "POST", uri, Some(&body)).await;
        assert_eq!(code, want, "{uri} {body}: {answer}");
        assert_eq!(ctype.as_deref(), Some("application/json"));
        let msg = json_of(&answer)["error"].as_str().unwrap().to_string();
        assert!(msg.contains(text), "{msg:?} should mention {text:?}");
    }
    assert!(
        f.pushes.try_recv().is_err(),
        "no bad request reached the runtime"
    );
    let (code, _, _) = call(&f.router, "GET", "/api/v1/pushes/77", None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
    let (code, _, _) = call(&f.router, "GET", "/api/v1/pushes/abc", None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
}

/// The gateway refuses before signing what the node would refuse by content, with the
/// node's reason name, checking against the limit the node reported in its status.
#[tokio::test]
async fn push_the_node_would_refuse_is_422_with_its_reason_and_nothing_is_signed() {
    let mut f = fixture("push-refused").await;
    let h = f.store.as_ref().unwrap().handle();
    // Node 3 reports a low condition-number limit; node 5 is known from samples only.
    let mut low = status(3, 3, &[0]);
    low.max_condition_number = 1.5;
    h.send(StoreMsg::Status {
        status: low,
        received_ms: unix_ms(),
    })
    .await
    .unwrap();
    h.send(StoreMsg::Samples {
        batch: crate::store::tests::batch(5, 0, 1, 0, 5),
        received_ms: unix_ms(),
    })
    .await
    .unwrap();
    h.flush().await.unwrap();

    let tiny =
        r#"{"sensor":0,"triad":"accel","m":[[1e-30,0,0],[0,1e-30,0],[0,0,1e-30]],"b":[0,0,0]}"#;
    let huge_bias = IDENTITY_BODY.replace("0.05]", "1e6]");
    let cond_1_9 = r#"{"sensor":0,"triad":"gyro","m":[[1.9,0,0],[0,1,0],[0,0,1]],"b":[0,0,0]}"#;
    let cases = [
        ("/api/v1/nodes/1/params", tiny.to_string(), "implausible"),
        ("/api/v1/nodes/1/params", huge_bias, "implausible"),
        (
            "/api/v1/nodes/3/params",
            cond_1_9.to_string(),
            "ill_conditioned",
        ),
    ];
    for (uri, body, reason) in cases {
        let (code, answer, ctype) = call(&f.router, "POST", uri, Some(&body)).await;
        assert_eq!(
            code,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{uri} {body}: {answer}"
        );
        assert_eq!(ctype.as_deref(), Some("application/json"));
        let v = json_of(&answer);
        assert_eq!(v["reason"], reason, "{answer}");
        assert_eq!(
            RejectReason::from_name(v["reason"].as_str().unwrap()).map(|r| r.as_str()),
            Some(reason)
        );
        assert!(
            v["error"].as_str().unwrap().contains("would refuse"),
            "{answer}"
        );
    }
    // Nothing signed, stored or queued: no push record, and versions start at 1 below.
    assert!(
        f.pushes.try_recv().is_err(),
        "a refused set reached the runtime"
    );
    let (code, _, _) = call(&f.router, "GET", "/api/v1/pushes/1", None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);

    // The same condition number 1.9 is fine for nodes with the default limit: node 1 (its
    // status says 1000) and node 5 (never reported a limit).
    for node in [1, 5] {
        let uri = format!("/api/v1/nodes/{node}/params");
        let (code, answer, _) = call(&f.router, "POST", &uri, Some(cond_1_9)).await;
        assert_eq!(code, StatusCode::ACCEPTED, "node {node}: {answer}");
        assert_eq!(json_of(&answer)["version"], 1);
        let cmd = f
            .pushes
            .try_recv()
            .expect("accepted set handed to the runtime");
        assert_eq!(cmd.set.body.target, node);
    }
}

#[tokio::test]
async fn metrics_are_prometheus_text() {
    let f = fixture("metrics").await;
    f.metrics.frame_dropped(borelink_net::DropReason::Corrupt);
    f.metrics.frame_dropped(borelink_net::DropReason::Corrupt);
    let (code, _, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED);
    let (code, body, ctype) = call(&f.router, "GET", "/metrics", None).await;
    assert_eq!(code, StatusCode::OK);
    assert!(ctype.unwrap().starts_with("text/plain; version=0.0.4"));
    for line in body.lines() {
        if line.starts_with('#') {
            assert!(
                line.starts_with("# HELP borelink_") || line.starts_with("# TYPE borelink_"),
                "{line}"
            );
            continue;
        }
        let (series, value) = line
            .rsplit_once(' ')
            .unwrap_or_else(|| panic!("no value: {line}"));
        value
            .parse::<f64>()
            .unwrap_or_else(|_| panic!("bad value: {line}"));
        let name = series.split('{').next().unwrap();
        assert!(
            name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
            "{line}"
        );
        if let Some(labels) = series.strip_prefix(name) {
            assert!(
                labels.is_empty() || (labels.starts_with('{') && labels.ends_with('}')),
                "{line}"
            );
        }
    }
    for want in [
        "borelink_samples_stored_total 5",
        "borelink_duplicate_samples_total 0",
        "borelink_frames_dropped_total{reason=\"corrupt\"} 2",
        "borelink_frames_dropped_total{reason=\"queue_full\"} 0",
        "borelink_samples_lost_total{reason=\"ring_overflow\"} 0",
        "borelink_pushes{state=\"pending\"} 1",
        "borelink_pushes{state=\"applied\"} 0",
        "borelink_node_samples_stored_total{node=\"1\"} 5",
    ] {
        assert!(
            body.lines().any(|l| l == want),
            "missing {want:?} in\n{body}"
        );
    }
    assert!(body.contains("borelink_node_last_seen_timestamp_seconds{node=\"2\"} "));
}

/// The error answers of the contract: a plain one is `{"error"}` only; a refusal by content
/// is HTTP 422 with the node's reason name beside the message.
#[tokio::test]
async fn errors_are_the_contract_error_body_and_refusals_carry_the_reason() {
    async fn parts(e: ApiError) -> (StatusCode, Value) {
        let r = e.into_response();
        let status = r.status();
        let bytes = r.into_body().collect().await.unwrap().to_bytes();
        (status, serde_json::from_slice(&bytes).unwrap())
    }
    let (code, body) = parts(ApiError::not_found("unknown node 9")).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
    assert_eq!(body, json!({"error": "unknown node 9"}));
    let (code, body) = parts(ApiError::refused(
        RejectReason::IllConditioned,
        "condition number 1e9 above the node's limit 1000",
    ))
    .await;
    assert_eq!(code, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(
        body,
        json!({"error": "condition number 1e9 above the node's limit 1000", "reason": "ill_conditioned"})
    );
}

/// A request with the given headers (and a JSON body with its Content-Length when given).
async fn call_with(
    router: &Router,
    method: &str,
    uri: &str,
    headers: &[(&str, &str)],
    body: Option<&str>,
) -> (StatusCode, Value, Option<String>) {
    let mut req = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    if let Some(b) = body {
        req = req.header("content-length", b.len().to_string());
    }
    let req = req
        .body(
            body.map(|b| Body::from(b.to_string()))
                .unwrap_or_else(Body::empty),
        )
        .unwrap();
    let resp = router.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let www = resp
        .headers()
        .get("www-authenticate")
        .map(|v| v.to_str().unwrap().to_string());
    let bytes = resp.into_body().collect().await.unwrap().to_bytes();
    (status, json_of(std::str::from_utf8(&bytes).unwrap()), www)
}

fn token_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("borelink-guard-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("tokens");
    std::fs::write(&p, text).unwrap();
    p
}

const TOKEN: &str = "s3cret-token-0123456789";

#[tokio::test]
async fn with_a_token_file_mutating_requests_need_a_valid_bearer_token() {
    let file = token_file("auth", &format!("# operators\nalice:{TOKEN}\n"));
    let bind: std::net::SocketAddr = "127.0.0.1:7700".parse().unwrap();
    let g = guard::Guard::new(bind, Some(&file)).unwrap();
    assert!(g.requires_token());
    let f = fixture_with("auth", g).await;
    let json = ("content-type", "application/json");
    let (code, v, www) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::UNAUTHORIZED, "{v}");
    assert!(v["error"].as_str().unwrap().contains("bearer token"), "{v}");
    assert_eq!(www.as_deref(), Some("Bearer"));
    let wrong = "Bearer s3cret-token-0123456780";
    let (code, _, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json, ("authorization", wrong)],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    let good = format!("Bearer {TOKEN}");
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json, ("authorization", &good)],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{v}");
    // Reading needs no token.
    let (code, _, _) = call_with(&f.router, "GET", "/api/v1/nodes", &[], None).await;
    assert_eq!(code, StatusCode::OK);
}

#[tokio::test]
async fn non_json_bodies_foreign_hosts_and_cross_origin_requests_are_refused_in_json() {
    let bind: std::net::SocketAddr = "127.0.0.1:7700".parse().unwrap();
    let f = fixture_with("origin", guard::Guard::new(bind, None).unwrap()).await;
    // A form post (what a browser page can send without a preflight).
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[("content-type", "text/plain")],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{v}");
    // DNS rebinding: the right address under another name.
    let (code, v, _) = call_with(
        &f.router,
        "GET",
        "/api/v1/nodes",
        &[("host", "evil.example:7700")],
        None,
    )
    .await;
    assert_eq!(code, StatusCode::MISDIRECTED_REQUEST, "{v}");
    let (code, _, _) = call_with(
        &f.router,
        "GET",
        "/api/v1/nodes",
        &[("host", "localhost:7700")],
        None,
    )
    .await;
    assert_eq!(code, StatusCode::OK);
    // Another origin, even with the right Host.
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[
            ("host", "127.0.0.1:7700"),
            ("origin", "http://evil.example"),
            ("content-type", "application/json"),
        ],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::FORBIDDEN, "{v}");
    assert!(v["error"].as_str().unwrap().contains("cross-origin"), "{v}");
    // The same origin is fine.
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[
            ("host", "127.0.0.1:7700"),
            ("origin", "http://127.0.0.1:7700"),
            ("content-type", "application/json"),
        ],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{v}");
    // A body over the limit: the framework's 413, in the JSON shape.
    let big = format!("{{\"pad\":\"{}\"}}", "x".repeat(3 << 20));
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[("content-type", "application/json")],
        Some(&big),
    )
    .await;
    assert_eq!(code, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    assert!(v["error"].is_string(), "{v}");
}

#[test]
fn an_api_beyond_loopback_needs_a_token_file_and_bad_token_files_are_named() {
    let wide: std::net::SocketAddr = "0.0.0.0:7700".parse().unwrap();
    let e = guard::Guard::new(wide, None).unwrap_err();
    assert!(e.contains("http_token_file"), "{e}");
    let short = token_file("short", "bob:abc\n");
    let e = guard::Guard::new(wide, Some(&short)).unwrap_err();
    assert!(e.contains("line 1") && e.contains("at least 16"), "{e}");
    let empty = token_file("empty", "# nothing\n\n");
    let e = guard::Guard::new(wide, Some(&empty)).unwrap_err();
    assert!(e.contains("no token"), "{e}");
    let ok = token_file("ok", &format!("{TOKEN}\n"));
    assert!(guard::Guard::new(wide, Some(&ok)).unwrap().requires_token());
}

/// Issue 11: every push records the token's name, and a rollback re-signs an earlier set of
/// that very (node, sensor, triad) as the next version.
#[tokio::test]
async fn pushes_record_the_token_name_and_a_rollback_re_signs_an_earlier_set_as_the_next_version() {
    let file = token_file("rollback", &format!("alice:{TOKEN}\nbob:{TOKEN}-bob\n"));
    let bind: std::net::SocketAddr = "127.0.0.1:7700".parse().unwrap();
    let mut f = fixture_with("rollback", guard::Guard::new(bind, Some(&file)).unwrap()).await;
    let json = ("content-type", "application/json");
    let alice = format!("Bearer {TOKEN}");
    let bob = format!("Bearer {TOKEN}-bob");
    // v1 by alice (the identity body), v2 by bob (other values).
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json, ("authorization", &alice)],
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{v}");
    assert_eq!(
        (v["version"].as_u64(), v["pushed_by"].as_str()),
        (Some(1), Some("alice"))
    );
    let v1 = f.pushes.try_recv().unwrap().set;
    let other = IDENTITY_BODY
        .replace("1.01", "1.02")
        .replace("0.1,", "0.3,");
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json, ("authorization", &bob)],
        Some(&other),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{v}");
    let v2_id = v["push_id"].as_i64().unwrap();
    let v2 = f.pushes.try_recv().unwrap().set;
    assert_eq!((v2.body.version, v2.body.m[0][0]), (2, 1.02f32));
    let (_, p, _) = call_with(
        &f.router,
        "GET",
        &format!("/api/v1/pushes/{v2_id}"),
        &[],
        None,
    )
    .await;
    assert_eq!(p["pushed_by"], "bob", "{p}");
    assert_eq!(p["rollback_of"], Value::Null, "{p}");

    // Without a token: 401, nothing signed.
    let body = r#"{"sensor":0,"triad":"accel","to_version":1}"#;
    let url = "/api/v1/nodes/1/params/rollback";
    let (code, v, www) = call_with(&f.router, "POST", url, &[json], Some(body)).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED, "{v}");
    assert_eq!(www.as_deref(), Some("Bearer"));
    assert!(f.pushes.try_recv().is_err());

    // Rollback to v1 by bob: v3 with v1's values, a new signature that verifies.
    let (code, v, _) = call_with(
        &f.router,
        "POST",
        url,
        &[json, ("authorization", &bob)],
        Some(body),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{v}");
    assert_eq!(v["version"], 3, "{v}");
    assert_eq!(
        (v["pushed_by"].as_str(), v["rollback_of"].as_u64()),
        (Some("bob"), Some(1))
    );
    let id = v["push_id"].as_i64().unwrap();
    let cmd = f
        .pushes
        .try_recv()
        .expect("the rollback is handed to the runtime");
    assert_eq!(cmd.push_id, id);
    let v3 = cmd.set;
    assert_eq!(v3.body.version, 3);
    assert_eq!((v3.body.m, v3.body.b), (v1.body.m, v1.body.b));
    assert_eq!(
        (v3.body.m_per_c, v3.body.b_per_c),
        (v1.body.m_per_c, v1.body.b_per_c)
    );
    assert_eq!(v3.body.ref_temp_c, v1.body.ref_temp_c);
    assert_ne!(
        v3.signature, v1.signature,
        "re-signed, not the old signature"
    );
    borelink_keys::verify(&f.key.verifying_key(), &v3).expect("the new signature verifies");
    let (_, p, _) = call_with(&f.router, "GET", &format!("/api/v1/pushes/{id}"), &[], None).await;
    assert_eq!(
        (p["version"].as_u64(), p["state"].as_str()),
        (Some(3), Some("pending"))
    );
    assert_eq!(
        (p["pushed_by"].as_str(), p["rollback_of"].as_u64()),
        (Some("bob"), Some(1)),
        "{p}"
    );

    // Unknown version, a version of the other triad, of another node, of another sensor: 404
    // in the JSON error shape, nothing signed.
    let gyro = IDENTITY_BODY.replace("accel", "gyro");
    let (code, _, _) = call_with(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        &[json, ("authorization", &alice)],
        Some(&gyro),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED);
    let _ = f.pushes.try_recv().unwrap();
    for (node, body) in [
        (1, r#"{"sensor":0,"triad":"accel","to_version":9}"#),
        (1, r#"{"sensor":0,"triad":"gyro","to_version":2}"#),
        (2, r#"{"sensor":0,"triad":"accel","to_version":1}"#),
        (1, r#"{"sensor":1,"triad":"accel","to_version":1}"#),
    ] {
        let url = format!("/api/v1/nodes/{node}/params/rollback");
        let (code, v, _) = call_with(
            &f.router,
            "POST",
            &url,
            &[json, ("authorization", &alice)],
            Some(body),
        )
        .await;
        assert_eq!(code, StatusCode::NOT_FOUND, "{body}: {v}");
        assert!(v["error"].as_str().unwrap().contains("no version"), "{v}");
        assert!(f.pushes.try_recv().is_err(), "{body}");
    }
    // A bad body is a 400, a bad triad too.
    for body in [
        r#"{"sensor":0,"triad":"accel"}"#,
        r#"{"sensor":0,"triad":"mag","to_version":1}"#,
        r#"{"sensor":0,"triad":"accel","to_version":1,"m":[]}"#,
    ] {
        let (code, v, _) = call_with(
            &f.router,
            "POST",
            "/api/v1/nodes/1/params/rollback",
            &[json, ("authorization", &alice)],
            Some(body),
        )
        .await;
        assert_eq!(code, StatusCode::BAD_REQUEST, "{body}: {v}");
    }
}

#[tokio::test]
async fn without_tokens_a_push_is_recorded_as_anonymous() {
    let mut f = fixture("anonymous").await;
    let (code, body, _) = call(
        &f.router,
        "POST",
        "/api/v1/nodes/1/params",
        Some(IDENTITY_BODY),
    )
    .await;
    assert_eq!(code, StatusCode::ACCEPTED, "{body}");
    let id = json_of(&body)["push_id"].as_i64().unwrap();
    let _ = f.pushes.try_recv().unwrap();
    let (_, body, _) = call(&f.router, "GET", &format!("/api/v1/pushes/{id}"), None).await;
    assert_eq!(json_of(&body)["pushed_by"], borelink_api::ANONYMOUS);
}
