//! The calibration service over HTTP against a real gateway (`borelink_gateway::start` on
//! loopback): creation refusals (refused plan with details and nothing stored, bad triad,
//! unknown node, no samples yet, bad rig/plan/options), the prompt rig's confirm of the
//! wrong station, cancel; then full sessions fed by a real node runtime whose simulated
//! sensor has a configured M and b, its control socket as the `tcp://` rig: the estimate
//! matches the configured truth within a few reported σ and the push is applied, and a
//! gateway restart mid-session resumes the same session without capturing its stations
//! again.

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use borelink_gateway::store::StoreReader;
use borelink_gateway::{GatewayFileConfig, RunningGateway};
use borelink_node::{NodeConfig, NodeRuntime};
use common::{gateway_config, http, run_node, temp_dir, wait_json};
use serde_json::{json, Value};
use tokio::net::UdpSocket;
use tokio::sync::watch;

fn plan_file(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/plans")
        .join(name);
    std::fs::read_to_string(path).unwrap()
}

async fn post(addr: SocketAddr, path: &str, body: &Value) -> (u16, Value) {
    let (code, text) = http(addr, "POST", path, Some(&body.to_string())).await;
    (
        code,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

async fn get(addr: SocketAddr, path: &str) -> (u16, Value) {
    let (code, text) = http(addr, "GET", path, None).await;
    (
        code,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// A gateway with the in-test node of `common` (node 1, sensor 0 raw at 20 Hz).
async fn gateway_with_test_node(
    name: &str,
) -> (
    RunningGateway,
    watch::Sender<bool>,
    tokio::task::JoinHandle<u32>,
) {
    let dir = temp_dir(name);
    let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let (config, key) = gateway_config(&dir, sock.local_addr().unwrap(), "");
    let gw = borelink_gateway::start(&config).await.unwrap();
    let (stop, rx) = watch::channel(false);
    let node = tokio::spawn(run_node(
        sock,
        gw.link_addr().unwrap(),
        key.verifying_key(),
        1,
        0..100_000,
        rx,
    ));
    wait_json(
        gw.http_addr(),
        "/api/v1/nodes/1",
        "node 1 with samples",
        |v| v["samples_stored"].as_u64().is_some_and(|n| n > 0) && v["rate_hz"] == 20,
    )
    .await;
    (gw, stop, node)
}

fn request(plan: &str) -> Value {
    json!({
        "node": 1, "sensor": 0, "triad": "accel", "plan": plan,
        "plan_name": "six-position.toml", "samples": 20, "settle_s": 0.0,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn creation_refusals_confirm_and_cancel() {
    let (gw, stop, node) = gateway_with_test_node("cal-http").await;
    let addr = gw.http_addr();
    let six = plan_file("six-position.toml");
    let url = "/api/v1/calibrations";

    // A plan whose stations are coplanar (pitch only): refused before anything is stored.
    let coplanar = "name = \"flat\"\ntriad = \"accel\"\nsettle_s = 0.0\n\
        [stillness]\nwindow_s = 0.5\naccel_std = 0.05\ngyro_std = 0.5\n\
        [[station]]\npitch = 0.0\nroll = 0.0\n[[station]]\npitch = 30.0\nroll = 0.0\n\
        [[station]]\npitch = -30.0\nroll = 0.0\n[[station]]\npitch = 60.0\nroll = 0.0\n\
        [[station]]\npitch = -60.0\nroll = 0.0\n";
    let (code, v) = post(addr, url, &request(coplanar)).await;
    assert_eq!(code, 422, "{v}");
    assert_eq!(v["reason"], "plan_refused", "{v}");
    assert!(!v["details"].as_array().unwrap().is_empty(), "{v}");
    let (code, list) = get(addr, url).await;
    assert_eq!(code, 200);
    assert!(list["sessions"].as_array().unwrap().is_empty(), "{list}");

    // Bad requests.
    let bad = |f: &dyn Fn(&mut Value)| {
        let mut r = request(&six);
        f(&mut r);
        r
    };
    for (body, code, needle) in [
        (
            bad(&|r| r["triad"] = json!("gyro")),
            400,
            "does not match the plan",
        ),
        (bad(&|r| r["triad"] = json!("mag")), 400, "bad triad"),
        (bad(&|r| r["node"] = json!(9)), 404, "unknown node 9"),
        (bad(&|r| r["sensor"] = json!(1)), 409, "no samples"),
        (bad(&|r| r["rig"] = json!("serial:/dev/x")), 400, "bad rig"),
        (
            bad(&|r| r["verify"] = json!(true)),
            400,
            "verify needs push",
        ),
        (
            bad(&|r| r["plan"] = json!("name = 3")),
            400,
            "plan six-position.toml",
        ),
        (bad(&|r| r["samples"] = json!(1)), 400, ""),
        (bad(&|r| r["extra"] = json!(1)), 400, "unknown field"),
    ] {
        let (got, v) = post(addr, url, &body).await;
        assert_eq!(got, code, "{body}: {v}");
        assert!(
            v["error"].as_str().unwrap().contains(needle),
            "{needle}: {v}"
        );
    }
    let (_, list) = get(addr, url).await;
    assert!(list["sessions"].as_array().unwrap().is_empty(), "{list}");

    // A prompt session waits for the confirm of its first station.
    let (code, s) = post(addr, url, &request(&six)).await;
    assert_eq!(code, 201, "{s}");
    let id = s["id"].as_i64().unwrap();
    assert_eq!(s["state"], "awaiting_rig", "{s}");
    assert_eq!(s["rig"], "prompt");
    assert_eq!(s["station"]["stage"], "calibrate");
    assert_eq!(s["station"]["index"], 0);
    assert_eq!(s["station"]["phase"], "awaiting_rig");
    assert_eq!(s["stations_total"], 6);
    assert!(
        s["station"]["instruction"]
            .as_str()
            .unwrap()
            .contains("set the rig"),
        "{s}"
    );
    // One active session per (node, sensor).
    let (code, v) = post(addr, url, &request(&six)).await;
    assert_eq!(code, 409, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("already has an active"),
        "{v}"
    );
    // A confirm for another station is refused.
    let confirm = format!("{url}/{id}/confirm");
    for wrong in [
        json!({"stage": "calibrate", "index": 1}),
        json!({"stage": "verify_raw", "index": 0}),
    ] {
        let (code, v) = post(addr, &confirm, &wrong).await;
        assert_eq!(code, 409, "{wrong}: {v}");
    }
    let (code, _) = post(addr, &confirm, &json!({"stage": "calibrate"})).await;
    assert_eq!(code, 400);
    // No result before the solve.
    let (code, v) = get(addr, &format!("{url}/{id}/result")).await;
    assert_eq!(code, 409, "{v}");
    // The right confirm starts the capture.
    let (code, v) = post(addr, &confirm, &json!({"stage": "calibrate", "index": 0})).await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["state"], "capturing", "{v}");
    // Cancel; then the session is finished for every action.
    let (code, v) = post(addr, &format!("{url}/{id}/cancel"), &json!(null)).await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["state"], "cancelled", "{v}");
    let (code, _) = post(addr, &format!("{url}/{id}/cancel"), &json!(null)).await;
    assert_eq!(code, 409);
    let (code, _) = post(addr, &confirm, &json!({"stage": "calibrate", "index": 0})).await;
    assert_eq!(code, 409);
    let (code, v) = get(addr, &format!("{url}/{id}")).await;
    assert_eq!((code, v["state"].as_str()), (200, Some("cancelled")), "{v}");
    for missing in ["/api/v1/calibrations/999", "/api/v1/calibrations/x"] {
        let (code, _) = get(addr, missing).await;
        assert_eq!(code, 404, "{missing}");
    }
    let (_, list) = get(addr, url).await;
    assert_eq!(list["sessions"].as_array().unwrap().len(), 1, "{list}");
    // After the cancel a new session may start.
    let (code, v) = post(addr, url, &request(&six)).await;
    assert_eq!(code, 201, "{v}");

    let _ = stop.send(true);
    node.await.unwrap();
    gw.shutdown().await.unwrap();
}

// ---- full sessions against a real node runtime ----

/// The configured truth of the simulated accelerometer.
const M: [[f64; 3]; 3] = [
    [1.021, 0.012, -0.008],
    [-0.010, 0.987, 0.015],
    [0.006, -0.011, 1.013],
];
const B: [f64; 3] = [0.39, -0.29, 0.49];

fn free_udp_port() -> SocketAddr {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap()
}

/// A gateway config on a fixed link address (so a restarted gateway is found again).
fn gateway_config_at(dir: &Path, link: SocketAddr, node: SocketAddr) -> GatewayFileConfig {
    let key_path = dir.join("gateway.key");
    if !key_path.exists() {
        let key = borelink_keys::generate();
        borelink_keys::write_signing_key(&key_path, &key, false).unwrap();
        let pub_path = dir.join("gateway.pub");
        borelink_keys::write_verifying_key(&pub_path, &key.verifying_key(), true).unwrap();
    }
    let text = format!(
        "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n\
         [link]\nkind = \"udp\"\nbind = \"{link}\"\npeers = [\"{node}\"]\n\
         [protocol]\nbeacon_interval_s = 0.2\ne2e_ack_interval_s = 0.2\npush_retry_interval_s = 0.5\n\
         [store]\nbatch_interval_s = 0.05\n",
        db = dir.join("data/gateway.db").display().to_string(),
        key = key_path.display().to_string(),
    );
    GatewayFileConfig::parse(&text, &dir.join("gateway.toml")).unwrap()
}

fn node_config(dir: &Path, link: SocketAddr, gateway: SocketAddr) -> NodeConfig {
    let text = format!(
        r#"
id = 1
data_dir = "{data}"
gateway_public_key = "{key}"
samples_per_frame = 10
status_interval_s = 1
control = "127.0.0.1:0"

[link]
kind = "udp"
bind = "{link}"
peers = ["{gateway}"]

[protocol]
beacon_interval_s = 0.5
parent_timeout_s = 5

[[sensor]]
kind = "simulated"
rate_hz = 200
seed = 5
temperature = {{ kind = "constant", celsius = 25.0 }}
accel = {{ m = {m:?}, b = {b:?}, mt = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], bt = [0.0, 0.0, 0.0], noise_density = 0.001, bias_walk = 0.0 }}
"#,
        data = dir.join("node-data").display(),
        key = dir.join("gateway.pub").display(),
        m = M,
        b = B,
    );
    NodeConfig::parse(&text).unwrap()
}

struct Lab {
    dir: std::path::PathBuf,
    gw_link: SocketAddr,
    node_link: SocketAddr,
    control: SocketAddr,
    node_stop: tokio::sync::oneshot::Sender<()>,
    node_task: tokio::task::JoinHandle<Result<(), borelink_node::NodeError>>,
}

impl Lab {
    async fn stop(self) {
        let _ = self.node_stop.send(());
        tokio::time::timeout(Duration::from_secs(10), self.node_task)
            .await
            .unwrap()
            .unwrap()
            .unwrap();
    }
}

async fn start_gateway(lab: &Lab) -> RunningGateway {
    let gw = borelink_gateway::start(&gateway_config_at(&lab.dir, lab.gw_link, lab.node_link))
        .await
        .unwrap();
    wait_json(
        gw.http_addr(),
        "/api/v1/nodes/1",
        "node 1 with samples",
        |v| v["samples_stored"].as_u64().is_some_and(|n| n > 0) && v["rate_hz"] == 200,
    )
    .await;
    gw
}

/// A gateway and a real node (simulated accelerometer with [`M`], [`B`] at 200 Hz).
async fn lab(name: &str) -> (Lab, RunningGateway) {
    let dir = temp_dir(name);
    let (gw_link, node_link) = (free_udp_port(), free_udp_port());
    // The gateway writes its key (and the public key the node reads) first.
    let gw = borelink_gateway::start(&gateway_config_at(&dir, gw_link, node_link))
        .await
        .unwrap();
    let node = NodeRuntime::start(node_config(&dir, node_link, gw_link))
        .await
        .unwrap();
    let control = node.control_addr().unwrap();
    let (node_stop, rx) = tokio::sync::oneshot::channel::<()>();
    let node_task = tokio::spawn(node.run(async move {
        let _ = rx.await;
    }));
    wait_json(
        gw.http_addr(),
        "/api/v1/nodes/1",
        "node 1 with samples",
        |v| v["samples_stored"].as_u64().is_some_and(|n| n > 0) && v["rate_hz"] == 200,
    )
    .await;
    let lab = Lab {
        dir,
        gw_link,
        node_link,
        control,
        node_stop,
        node_task,
    };
    (lab, gw)
}

/// The shipped six-position plan with a short stillness window (0.2 s at 200 Hz).
fn fast_six_position() -> String {
    let text = plan_file("six-position.toml");
    assert!(text.contains("window_s = 1.0"));
    text.replace("window_s = 1.0", "window_s = 0.2")
}

/// Polls a session until `ok` (bounded).
async fn wait_session(addr: SocketAddr, id: i64, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(150);
    loop {
        let (code, v) = get(addr, &format!("/api/v1/calibrations/{id}")).await;
        assert_eq!(code, 200, "{v}");
        if ok(&v) {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out waiting for {what}: {v}"
        );
        assert!(
            v["state"] != "failed" && v["state"] != "cancelled",
            "session ended while waiting for {what}: {v}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn tcp_request(lab: &Lab, push: bool, verify: bool) -> Value {
    json!({
        "node": 1, "sensor": 0, "triad": "accel", "plan": fast_six_position(),
        "plan_name": "six-position.toml", "rig": format!("tcp://{}", lab.control),
        "push": push, "verify": verify, "samples": 200, "settle_s": 0.2,
    })
}

/// The estimate against the configured truth, within `k` reported standard errors (plus the
/// quantisation's and f32's floor).
fn check_estimate(r: &Value, k: f64) {
    for i in 0..3 {
        let (b, sb) = (r["b"][i].as_f64().unwrap(), r["b_std"][i].as_f64().unwrap());
        assert!(sb > 0.0 && sb < 0.01, "b_std {sb}");
        assert!(
            (b - B[i]).abs() <= k * sb + 1e-4,
            "b[{i}] = {b} ± {sb}, truth {}",
            B[i]
        );
        for j in 0..3 {
            let (m, sm) = (
                r["m"][i][j].as_f64().unwrap(),
                r["m_std"][i][j].as_f64().unwrap(),
            );
            assert!(
                (m - M[i][j]).abs() <= k * sm + 1e-5,
                "m[{i}][{j}] = {m} ± {sm}, truth {}",
                M[i][j]
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_rig_session_recovers_the_configured_m_and_b_pushes_and_verifies_it() {
    let (lab, gw) = lab("cal-full").await;
    let addr = gw.http_addr();
    let req = tcp_request(&lab, true, true);
    let (code, s) = post(addr, "/api/v1/calibrations", &req).await;
    assert_eq!(code, 201, "{s}");
    let id = s["id"].as_i64().unwrap();
    // Six plan stations, then the eight derived verification tilts raw and corrected.
    assert_eq!(s["stations_total"], 22, "{s}");
    let done = wait_session(addr, id, "done", |v| v["state"] == "done").await;
    assert_eq!(done["stations_done"], 22, "{done}");
    let (code, r) = get(addr, &format!("/api/v1/calibrations/{id}/result")).await;
    assert_eq!(code, 200, "{r}");
    assert_eq!(r["session"], id);
    assert_eq!(r["state"], "done");
    check_estimate(&r, 4.0);
    assert_eq!(r["push"]["state"], "applied", "{r}");
    let version = r["push"]["version"].as_u64().unwrap();
    wait_json(addr, "/api/v1/nodes/1", "the pushed version active", |v| {
        v["params"].as_array().is_some_and(|p| {
            p.iter()
                .any(|p| p["triad"] == "accel" && p["version"] == version)
        })
    })
    .await;
    // Verified from the node's own corrected output under the pushed version.
    let verify = &r["verify"];
    assert_eq!(verify["params_version"].as_u64(), Some(version), "{verify}");
    assert_eq!(verify["unit"], "m/s^2");
    let (before, after, floor) = (
        verify["error_before"].as_f64().unwrap(),
        verify["error_after"].as_f64().unwrap(),
        verify["noise_floor"].as_f64().unwrap(),
    );
    assert!(
        after < before / 10.0,
        "error before {before}, after {after}"
    );
    assert!(
        after < 10.0 * floor + 1e-3,
        "error after {after}, noise floor {floor}"
    );
    assert_eq!(verify["per_axis"].as_array().unwrap().len(), 3);
    // Stored with the session: the stations with their sample ranges.
    let reader = StoreReader::open(&lab.dir.join("data/gateway.db")).unwrap();
    let stations = reader.calibration_stations(id).unwrap();
    assert_eq!(stations.len(), 22);
    for st in &stations {
        let r = st.station.range;
        assert_eq!(
            u64::from(r.last_seq - r.first_seq) + 1,
            st.station.station.n as u64
        );
        assert_eq!(st.station.station.n, 200);
        assert!(st.station.station.cov.is_some());
    }
    // The node is asked back to its previous (raw) output.
    let mut raw_again = false;
    for _ in 0..100 {
        if reader.last_sample_kind(1, 0).unwrap() == Some(borelink_proto::SampleKind::Raw) {
            raw_again = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(raw_again, "the node still sends corrected output");
    drop(reader);
    gw.shutdown().await.unwrap();
    lab.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_restart_mid_session_resumes_it_without_capturing_again() {
    let (lab, gw) = lab("cal-restart").await;
    let addr = gw.http_addr();
    let (code, s) = post(
        addr,
        "/api/v1/calibrations",
        &tcp_request(&lab, false, false),
    )
    .await;
    assert_eq!(code, 201, "{s}");
    let id = s["id"].as_i64().unwrap();
    wait_session(addr, id, "two stations", |v| {
        v["stations_done"].as_u64().is_some_and(|n| n >= 2)
    })
    .await;
    gw.shutdown().await.unwrap();
    let db = lab.dir.join("data/gateway.db");
    let before = StoreReader::open(&db)
        .unwrap()
        .calibration_stations(id)
        .unwrap();
    assert!(before.len() >= 2, "{before:?}");

    let gw = start_gateway(&lab).await;
    let addr = gw.http_addr();
    let v = wait_session(addr, id, "done after the restart", |v| v["state"] == "done").await;
    assert!(
        v["log"]
            .as_array()
            .unwrap()
            .iter()
            .any(|l| l["message"].as_str().unwrap().contains("resumed")),
        "{v}"
    );
    let after = StoreReader::open(&db)
        .unwrap()
        .calibration_stations(id)
        .unwrap();
    assert_eq!(after.len(), 6);
    // The stations captured before the restart are the very same (same samples).
    for b in &before {
        let a = after
            .iter()
            .find(|a| a.stage == b.stage && a.index == b.index)
            .unwrap();
        assert_eq!(a.station, b.station, "station {} captured again", b.index);
    }
    let (code, r) = get(addr, &format!("/api/v1/calibrations/{id}/result")).await;
    assert_eq!(code, 200, "{r}");
    check_estimate(&r, 4.0);
    assert!(r.get("push").is_none(), "{r}");
    gw.shutdown().await.unwrap();
    lab.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_that_cannot_be_resumed_is_failed_with_the_reason() {
    use borelink_gateway::store::calibrations::{NewSession, SessionProgress};
    use borelink_gateway::store::{Store, WriterConfig};
    let dir = temp_dir("cal-unresumable");
    let (config, _key) = gateway_config(&dir, free_udp_port(), "");
    let id = {
        let store = Store::open(&config.db, WriterConfig::default()).unwrap();
        let session = NewSession {
            node: 1,
            sensor: 0,
            triad: borelink_proto::Triad::Accel,
            plan_name: "gone.toml".into(),
            plan_text: "this is no longer a plan".into(),
            rig: "prompt".into(),
            push: false,
            verify: false,
            samples: None,
            settle_s: None,
            rate_hz: 100.0,
            restore_output: borelink_proto::SampleKind::Raw,
            reference: None,
            created_ms: 1,
        };
        let progress = SessionProgress {
            state: "capturing".into(),
            ..SessionProgress::default()
        };
        let id = store
            .handle()
            .new_calibration(session, progress)
            .await
            .unwrap();
        tokio::task::spawn_blocking(move || store.close())
            .await
            .unwrap()
            .unwrap();
        id
    };
    let gw = borelink_gateway::start(&config).await.unwrap();
    let v = wait_json(
        gw.http_addr(),
        &format!("/api/v1/calibrations/{id}"),
        "the session failed",
        |v| v["state"] == "failed",
    )
    .await;
    assert_eq!(v["failure"]["kind"], "plan_refused", "{v}");
    let msg = v["failure"]["message"].as_str().unwrap();
    assert!(
        msg.contains("cannot resume") && msg.contains("gone.toml"),
        "{msg}"
    );
    gw.shutdown().await.unwrap();
}
