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

/// Waits until node 1's samples at `rate_hz` are stored.
async fn wait_node(addr: SocketAddr, rate_hz: u16) {
    wait_node_id(addr, 1, rate_hz).await;
}

/// Waits until node `id`'s samples at `rate_hz` are stored.
async fn wait_node_id(addr: SocketAddr, id: u16, rate_hz: u16) {
    let path = format!("/api/v1/nodes/{id}");
    wait_json(addr, &path, "node with samples", |v| {
        v["samples_stored"].as_u64().is_some_and(|n| n > 0) && v["rate_hz"] == rate_hz
    })
    .await;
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
    wait_node(gw.http_addr(), 20).await;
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
fn gateway_config_at(dir: &Path, link: SocketAddr, nodes: &[SocketAddr]) -> GatewayFileConfig {
    let peers: Vec<String> = nodes.iter().map(|a| format!("\"{a}\"")).collect();
    let peers = peers.join(", ");
    let key_path = dir.join("gateway.key");
    if !key_path.exists() {
        let key = borelink_keys::generate();
        borelink_keys::write_signing_key(&key_path, &key, false).unwrap();
        let pub_path = dir.join("gateway.pub");
        borelink_keys::write_verifying_key(&pub_path, &key.verifying_key(), true).unwrap();
    }
    let text = format!(
        "db = {db:?}\nhttp_bind = \"127.0.0.1:0\"\nsigning_key = {key:?}\n\
         [link]\nkind = \"udp\"\nbind = \"{link}\"\npeers = [{peers}]\n\
         [protocol]\nbeacon_interval_s = 0.2\ne2e_ack_interval_s = 0.2\npush_retry_interval_s = 0.5\n\
         [store]\nbatch_interval_s = 0.05\n",
        db = dir.join("data/gateway.db").display().to_string(),
        key = key_path.display().to_string(),
    );
    GatewayFileConfig::parse(&text, &dir.join("gateway.toml")).unwrap()
}

/// A simulated sensor of the node under test: its configured error model (the truth the
/// tests check against).
#[derive(Clone, Copy, Debug)]
struct SimSensor {
    seed: u64,
    m: [[f64; 3]; 3],
    b: [f64; 3],
    /// Per-°C slopes of `m` and `b` about `t0_c` = 25 °C (the simulator's default).
    mt: [[f64; 3]; 3],
    bt: [f64; 3],
    noise_density: f64,
}

/// The good (industrial-grade) accelerometer: [`M`], [`B`].
const GOOD: SimSensor = SimSensor {
    seed: 5,
    m: M,
    b: B,
    mt: [[0.0; 3]; 3],
    bt: [0.0; 3],
    noise_density: 0.001,
};

impl SimSensor {
    /// Its `[[sensor]]` table (200 Hz, constant 25 °C unless the rig's `temp` forces it).
    fn toml(&self) -> String {
        format!(
            "[[sensor]]\nkind = \"simulated\"\nrate_hz = 200\nseed = {seed}\n\
             temperature = {{ kind = \"constant\", celsius = 25.0 }}\n\
             accel = {{ m = {m:?}, b = {b:?}, mt = {mt:?}, bt = {bt:?}, \
             noise_density = {nd:?}, bias_walk = 0.0 }}\n",
            seed = self.seed,
            m = self.m,
            b = self.b,
            mt = self.mt,
            bt = self.bt,
            nd = self.noise_density,
        )
    }

    /// Its noise-free raw output at `truth` and 25 °C (the simulator's forward model).
    fn raw(&self, truth: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| (0..3).map(|j| self.m[i][j] * truth[j]).sum::<f64>() + self.b[i])
    }
}

fn node_config(dir: &Path, id: u16, link: SocketAddr, gateway: SocketAddr) -> NodeConfig {
    node_config_with(dir, id, link, gateway, &[GOOD])
}

/// A node config with `sensors` as sensor 0, 1, ...
fn node_config_with(
    dir: &Path,
    id: u16,
    link: SocketAddr,
    gateway: SocketAddr,
    sensors: &[SimSensor],
) -> NodeConfig {
    let sensors: String = sensors.iter().map(SimSensor::toml).collect();
    let text = format!(
        r#"
id = {id}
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

{sensors}"#,
        data = dir.join(format!("node-{id}-data")).display(),
        key = dir.join("gateway.pub").display(),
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
    let gw = borelink_gateway::start(&gateway_config_at(&lab.dir, lab.gw_link, &[lab.node_link]))
        .await
        .unwrap();
    wait_node(gw.http_addr(), 200).await;
    gw
}

/// A gateway and a real node (simulated accelerometer with [`M`], [`B`] at 200 Hz).
async fn lab(name: &str) -> (Lab, RunningGateway) {
    lab_with(name, &[GOOD]).await
}

/// A gateway and a real node 1 carrying `sensors` (all at 200 Hz).
async fn lab_with(name: &str, sensors: &[SimSensor]) -> (Lab, RunningGateway) {
    let dir = temp_dir(name);
    let (gw_link, node_link) = (free_udp_port(), free_udp_port());
    // The gateway writes its key (and the public key the node reads) first.
    let gw = borelink_gateway::start(&gateway_config_at(&dir, gw_link, &[node_link]))
        .await
        .unwrap();
    let node = NodeRuntime::start(node_config_with(&dir, 1, node_link, gw_link, sensors))
        .await
        .unwrap();
    let control = node.control_addr().unwrap();
    let (node_stop, rx) = tokio::sync::oneshot::channel::<()>();
    let node_task = tokio::spawn(node.run(async move {
        let _ = rx.await;
    }));
    wait_node(gw.http_addr(), 200).await;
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

/// The stored stations of session `id` once there are `n` (the writer commits within its
/// batch interval; bounded wait).
async fn stations_stored(
    db: &Path,
    id: i64,
    n: usize,
) -> Vec<borelink_gateway::store::calibrations::StoredStation> {
    let reader = StoreReader::open(db).unwrap();
    for _ in 0..100 {
        let stations = reader.calibration_stations(id).unwrap();
        if stations.len() >= n {
            assert_eq!(stations.len(), n);
            return stations;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("session {id}: fewer than {n} stations stored");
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
    tcp_request_to(1, lab.control, push, verify)
}

fn tcp_request_to(node: u16, control: SocketAddr, push: bool, verify: bool) -> Value {
    tcp_request_for(node, 0, control, push, verify)
}

fn tcp_request_for(node: u16, sensor: u8, control: SocketAddr, push: bool, verify: bool) -> Value {
    json!({
        "node": node, "sensor": sensor, "triad": "accel", "plan": fast_six_position(),
        "plan_name": "six-position.toml", "rig": format!("tcp://{control}"),
        "push": push, "verify": verify, "samples": 200, "settle_s": 0.2,
    })
}

/// The estimate against the configured truth ([`GOOD`]), within `k` reported standard errors
/// (plus the quantisation's and f32's floor).
fn check_estimate(r: &Value, k: f64) {
    check_estimate_of(r, k, &GOOD);
}

/// The estimate of `M0`, `b0` against sensor `s`'s configured `m`, `b`, within `k` reported
/// standard errors (plus the quantisation's and f32's floor).
fn check_estimate_of(r: &Value, k: f64, s: &SimSensor) {
    for i in 0..3 {
        let (b, sb) = (r["b"][i].as_f64().unwrap(), r["b_std"][i].as_f64().unwrap());
        assert!(sb > 0.0 && sb < 0.01, "b_std {sb}");
        assert!(
            (b - s.b[i]).abs() <= k * sb + 1e-4,
            "b[{i}] = {b} ± {sb}, truth {}",
            s.b[i]
        );
        for j in 0..3 {
            let (m, sm) = (
                r["m"][i][j].as_f64().unwrap(),
                r["m_std"][i][j].as_f64().unwrap(),
            );
            assert!(
                (m - s.m[i][j]).abs() <= k * sm + 1e-5,
                "m[{i}][{j}] = {m} ± {sm}, truth {}",
                s.m[i][j]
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
    let db = lab.dir.join("data/gateway.db");
    let stations = stations_stored(&db, id, 22).await;
    let reader = StoreReader::open(&db).unwrap();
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
        if reader.sensor_stream(1, 0).unwrap().map(|s| s.1) == Some(borelink_proto::SampleKind::Raw)
        {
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
    let after = stations_stored(&db, id, 6).await;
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_of_two_nodes_run_at_once() {
    let dir = temp_dir("cal-two-nodes");
    let gw_link = free_udp_port();
    let links = [free_udp_port(), free_udp_port()];
    let gw = borelink_gateway::start(&gateway_config_at(&dir, gw_link, &links))
        .await
        .unwrap();
    let addr = gw.http_addr();
    let mut nodes = Vec::new();
    for (i, link) in links.iter().enumerate() {
        let id = i as u16 + 1;
        let node = NodeRuntime::start(node_config(&dir, id, *link, gw_link))
            .await
            .unwrap();
        let control = node.control_addr().unwrap();
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(node.run(async move {
            let _ = rx.await;
        }));
        wait_node_id(addr, id, 200).await;
        nodes.push((id, control, stop, task));
    }
    let mut ids = Vec::new();
    for (node, control, ..) in &nodes {
        let (code, s) = post(
            addr,
            "/api/v1/calibrations",
            &tcp_request_to(*node, *control, false, false),
        )
        .await;
        assert_eq!(code, 201, "{s}");
        ids.push(s["id"].as_i64().unwrap());
    }
    // Both capture at the same time.
    let (_, list) = get(addr, "/api/v1/calibrations").await;
    let active = list["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["state"] == "awaiting_rig" || s["state"] == "capturing")
        .count();
    assert_eq!(active, 2, "{list}");
    for id in &ids {
        wait_session(addr, *id, "done", |v| v["state"] == "done").await;
        let (code, r) = get(addr, &format!("/api/v1/calibrations/{id}/result")).await;
        assert_eq!(code, 200, "{r}");
        check_estimate(&r, 4.0);
    }
    gw.shutdown().await.unwrap();
    for (_, _, stop, task) in nodes {
        let _ = stop.send(());
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .unwrap()
            .unwrap()
            .unwrap();
    }
}

// ---- two sensors on one node ----

/// The consumer-grade second sensor (the paper's MPU-9255 beside the VN-100): several times
/// the scale, misalignment and bias errors of [`GOOD`] and three times its noise density.
const CONSUMER: SimSensor = SimSensor {
    seed: 11,
    m: [
        [0.962, 0.041, -0.029],
        [-0.037, 1.048, 0.033],
        [0.026, -0.044, 0.951],
    ],
    b: [-0.68, 0.83, -0.52],
    mt: [[0.0; 3]; 3],
    bt: [0.0; 3],
    noise_density: 0.003,
};

/// The standard error of a corrected station mean of `s` expected from its configured noise:
/// per-sample RMS `noise_density·√(rate/2)` (the simulator's definition) over √N, for the
/// 200 samples at 200 Hz of [`tcp_request_for`] (the correction's gain is ≈ 1).
fn expected_floor(s: &SimSensor) -> f64 {
    s.noise_density * (200.0f64 / 2.0).sqrt() / 200.0f64.sqrt()
}

/// One command on the node's control socket: the JSON of its `ok <json>` reply.
async fn control(addr: SocketAddr, line: &str) -> Value {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
    let s = tokio::time::timeout(Duration::from_secs(5), tokio::net::TcpStream::connect(addr))
        .await
        .unwrap()
        .unwrap();
    let (rd, mut wr) = s.into_split();
    wr.write_all(format!("{line}\n").as_bytes()).await.unwrap();
    let mut reply = String::new();
    tokio::time::timeout(
        Duration::from_secs(5),
        BufReader::new(rd).read_line(&mut reply),
    )
    .await
    .unwrap()
    .unwrap();
    let json = reply
        .trim()
        .strip_prefix("ok ")
        .unwrap_or_else(|| panic!("{line}: {reply}"));
    serde_json::from_str(json).unwrap()
}

/// The latest raw accelerometer reading of `sensor` (the control socket's `read`).
async fn raw_accel(addr: SocketAddr, sensor: usize) -> [f64; 3] {
    let v = control(addr, &format!("read {sensor}")).await;
    [0, 1, 2].map(|k| v["raw"]["accel"][k].as_f64().unwrap())
}

fn max_abs_diff(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
}

/// Waits (bounded) until the gateway has samples of node 1 `sensor`, so its session can be
/// created.
async fn wait_sensor_samples(db: &Path, sensor: u8) {
    let reader = StoreReader::open(db).unwrap();
    for _ in 0..100 {
        if reader.sensor_stream(1, sensor).unwrap().is_some() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("no samples of sensor {sensor} stored");
}

/// While session `id` (sensor 1) captures a calibration station, each sensor's raw output
/// is where its own rig was put: sensor 1 at the session's current station, sensor 0 still
/// at the last verification station of its own (earlier) session. The simulated node gives
/// every sensor its own rig, moved by `pose <sensor> ...` lines naming it; on a real tool
/// both sensors sit on one rig and share every pose. The test is honest about that: the
/// second session drives sensor 1's rig through the very poses the first drove sensor 0's,
/// and the agreement pairs stations by label and truth (the same poses, captured one session
/// after the other, not simultaneously).
async fn check_each_sensor_has_its_own_rig(
    addr: SocketAddr,
    lab: &Lab,
    id: i64,
    plan: &borelink_calib::Plan,
) {
    let stations = plan.expanded();
    let last_verify = plan.verify_stations().last().unwrap().truth;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        assert!(
            tokio::time::Instant::now() < deadline,
            "session {id} never seen collecting a calibration station"
        );
        let collecting = |v: &Value| {
            (v["state"] == "capturing"
                && v["station"]["stage"] == "calibrate"
                && v["station"]["phase"] == "collecting")
                .then(|| v["station"]["index"].as_u64().unwrap() as usize)
        };
        let (_, v) = get(addr, &format!("/api/v1/calibrations/{id}")).await;
        let Some(index) = collecting(&v) else {
            assert!(v["state"] != "done" && v["state"] != "failed", "{v}");
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let (s0, s1) = (
            raw_accel(lab.control, 0).await,
            raw_accel(lab.control, 1).await,
        );
        let (_, again) = get(addr, &format!("/api/v1/calibrations/{id}")).await;
        if collecting(&again) != Some(index) {
            continue; // the station moved on between the reads: try the next one
        }
        let truth = stations[index].truth;
        // The check discriminates: sensor 0 at this station would read ≥ 1 m/s² elsewhere.
        assert!(max_abs_diff(GOOD.raw(truth), GOOD.raw(last_verify)) > 1.0);
        // Single samples: ≤ 6 per-sample σ (0.01 and 0.03 m/s²) plus quantisation.
        assert!(
            max_abs_diff(s1, CONSUMER.raw(truth)) < 0.2,
            "sensor 1 at calibrate station {index} reads {s1:?}, expected {:?}",
            CONSUMER.raw(truth)
        );
        assert!(
            max_abs_diff(s0, GOOD.raw(last_verify)) < 0.07,
            "sensor 0 moved: reads {s0:?}, expected {:?} (its last verification pose)",
            GOOD.raw(last_verify)
        );
        return;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_sensors_of_one_node_each_recover_their_own_m_and_b_and_the_second_agrees_with_the_first(
) {
    let sensors = [GOOD, CONSUMER];
    let (lab, gw) = lab_with("cal-two-imu", &sensors).await;
    let addr = gw.http_addr();
    let db = lab.dir.join("data/gateway.db");
    let plan =
        borelink_calib::Plan::from_toml_str(&fast_six_position(), "six-position.toml").unwrap();
    let verify_truths: Vec<[f64; 3]> = plan.verify_stations().iter().map(|s| s.truth).collect();
    let mut results = Vec::new();
    for (sensor, truth) in sensors.iter().enumerate() {
        wait_sensor_samples(&db, sensor as u8).await;
        let req = tcp_request_for(1, sensor as u8, lab.control, true, true);
        let (code, s) = post(addr, "/api/v1/calibrations", &req).await;
        assert_eq!(code, 201, "{s}");
        let id = s["id"].as_i64().unwrap();
        assert_eq!(s["sensor"], sensor, "{s}");
        // Every rig line of the session names its own sensor.
        let lines = s["station"]["rig_lines"].as_array().unwrap();
        assert!(!lines.is_empty(), "{s}");
        for line in lines {
            let words: Vec<&str> = line.as_str().unwrap().split_whitespace().collect();
            assert_eq!(words[1], sensor.to_string(), "{line}");
        }
        if sensor == 1 {
            check_each_sensor_has_its_own_rig(addr, &lab, id, &plan).await;
        }
        wait_session(addr, id, "done", |v| v["state"] == "done").await;
        let (code, r) = get(addr, &format!("/api/v1/calibrations/{id}/result")).await;
        assert_eq!(code, 200, "{r}");
        assert_eq!(r["sensor"], sensor, "{r}");
        check_estimate_of(&r, 4.0, truth);
        assert_eq!(r["push"]["state"], "applied", "{r}");
        let verify = &r["verify"];
        assert_eq!(
            verify["params_version"].as_u64(),
            r["push"]["version"].as_u64()
        );
        let (before, after, floor) = (
            verify["error_before"].as_f64().unwrap(),
            verify["error_after"].as_f64().unwrap(),
            verify["noise_floor"].as_f64().unwrap(),
        );
        let expected = expected_floor(truth);
        assert!(
            floor > expected / 2.0 && floor < expected * 2.0,
            "sensor {sensor}: noise floor {floor}, expected from its noise {expected}"
        );
        assert!(
            after < before / 10.0 && after < 10.0 * expected + 1e-3,
            "sensor {sensor}: error before {before}, after {after}"
        );
        assert_eq!(
            verify["stations"].as_array().unwrap().len(),
            verify_truths.len()
        );
        results.push(r);
    }
    let (first, second) = (&results[0]["verify"], &results[1]["verify"]);
    // The first sensor had nothing to agree with.
    assert!(first.get("agreement").is_none(), "{first}");
    // The second names the first and every verification station is matched.
    let a = &second["agreement"];
    assert_eq!(a["reference_sensor"], 0, "{second}");
    assert_eq!(
        a["stations"].as_u64(),
        Some(verify_truths.len() as u64),
        "{a}"
    );
    let rms = a["rms_difference"].as_f64().unwrap();
    // The raw disagreement of the two sensors at the verification truths, from their
    // configured error models.
    let raw_disagreement = {
        let d: Vec<f64> = verify_truths
            .iter()
            .flat_map(|t| {
                let (r0, r1) = (GOOD.raw(*t), CONSUMER.raw(*t));
                (0..3).map(move |k| r1[k] - r0[k])
            })
            .collect();
        (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
    };
    assert!(raw_disagreement > 0.5, "{raw_disagreement}");
    // Corrected, they agree to within a few times their noise floors combined (each
    // difference carries both station means' noise and both estimates' errors).
    let floors = expected_floor(&GOOD).hypot(expected_floor(&CONSUMER));
    assert!(
        rms < 5.0 * floors,
        "agreement RMS {rms}, combined noise floors {floors}"
    );
    assert!(
        rms < raw_disagreement / 50.0,
        "agreement RMS {rms}, raw disagreement {raw_disagreement}"
    );
    // It is the RMS difference of the two reports' corrected means at the same stations.
    let (s0, s1) = (
        first["stations"].as_array().unwrap(),
        second["stations"].as_array().unwrap(),
    );
    let mut sum = 0.0;
    for (x, y) in s0.iter().zip(s1) {
        assert_eq!(x["label"], y["label"]);
        for k in 0..3 {
            let d =
                y["corrected_mean"][k].as_f64().unwrap() - x["corrected_mean"][k].as_f64().unwrap();
            sum += d * d;
        }
    }
    let recomputed = (sum / (3 * s0.len()) as f64).sqrt();
    assert!((recomputed - rms).abs() < 1e-9, "{recomputed} vs {rms}");
    eprintln!(
        "two sensors: agreement RMS {rms:.3e} m/s^2 over {} stations; combined noise floors \
         {floors:.3e}; raw disagreement {raw_disagreement:.3}; errors after {:.3e} / {:.3e}",
        verify_truths.len(),
        first["error_after"].as_f64().unwrap(),
        second["error_after"].as_f64().unwrap(),
    );
    gw.shutdown().await.unwrap();
    lab.stop().await;
}

// ---- temperature set points through a real node ----

/// The good accelerometer with temperature terms: per °C a few 1e-4 of scale and
/// cross-axis, and a few mm/s² of bias (about `t0_c` = 25 °C).
const WARM: SimSensor = SimSensor {
    mt: [
        [2.0e-4, 3.0e-5, 0.0],
        [-2.0e-5, -1.5e-4, 1.0e-5],
        [0.0, 2.0e-5, 1.0e-4],
    ],
    bt: [4.0e-3, -3.0e-3, 5.0e-3],
    ..GOOD
};

/// The shipped temperature plan with a short stillness window (0.2 s at 200 Hz).
fn fast_temperature_plan() -> String {
    let text = plan_file("recommended-accel-temp.toml");
    assert!(text.contains("window_s = 1.0"));
    text.replace("window_s = 1.0", "window_s = 0.2")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn temperature_set_points_through_a_real_node_give_the_temperature_terms_pushed_and_used() {
    let (lab, gw) = lab_with("cal-temp", &[WARM]).await;
    let addr = gw.http_addr();
    let plan_text = fast_temperature_plan();
    let plan =
        borelink_calib::Plan::from_toml_str(&plan_text, "recommended-accel-temp.toml").unwrap();
    let req = json!({
        "node": 1, "sensor": 0, "triad": "accel", "plan": plan_text,
        "plan_name": "recommended-accel-temp.toml", "rig": format!("tcp://{}", lab.control),
        "push": true, "verify": true, "samples": 100, "settle_s": 0.2,
    });
    let (code, s) = post(addr, "/api/v1/calibrations", &req).await;
    assert_eq!(code, 201, "{s}");
    let id = s["id"].as_i64().unwrap();
    // The first station sets the first temperature point through the rig's `temp` line.
    assert_eq!(s["station"]["rig_lines"][0], "temp 0 0", "{s}");
    assert_eq!(
        s["stations_total"].as_u64(),
        Some((plan.expanded().len() + 2 * plan.verify_stations().len()) as u64)
    );
    wait_session(addr, id, "done", |v| v["state"] == "done").await;
    let (code, r) = get(addr, &format!("/api/v1/calibrations/{id}/result")).await;
    assert_eq!(code, 200, "{r}");
    assert_eq!(r["temperature_fitted"], true, "{r}");
    assert_eq!(r["n_params"], 24, "{r}");
    // M0, b0 are at the solver's reference temperature: the configured model there.
    let t_ref = r["ref_temp_c"].as_f64().unwrap();
    let dt = t_ref - 25.0;
    let at_ref = SimSensor {
        m: [0, 1, 2].map(|i| [0, 1, 2].map(|j| WARM.m[i][j] + dt * WARM.mt[i][j])),
        b: [0, 1, 2].map(|i| WARM.b[i] + dt * WARM.bt[i]),
        ..WARM
    };
    check_estimate_of(&r, 4.0, &at_ref);
    for i in 0..3 {
        let (bt, s) = (
            r["b_per_c"][i].as_f64().unwrap(),
            r["b_per_c_std"][i].as_f64().unwrap(),
        );
        assert!(s > 0.0 && s < 1e-3, "b_per_c_std {s}");
        assert!(
            (bt - WARM.bt[i]).abs() <= 4.0 * s + 1e-6,
            "b_per_c[{i}] = {bt} ± {s}, truth {}",
            WARM.bt[i]
        );
        for j in 0..3 {
            let (mt, s) = (
                r["m_per_c"][i][j].as_f64().unwrap(),
                r["m_per_c_std"][i][j].as_f64().unwrap(),
            );
            assert!(
                (mt - WARM.mt[i][j]).abs() <= 4.0 * s + 1e-7,
                "m_per_c[{i}][{j}] = {mt} ± {s}, truth {}",
                WARM.mt[i][j]
            );
        }
    }
    // The set the node applied (its own state file) carries the temperature terms.
    assert_eq!(r["push"]["state"], "applied", "{r}");
    let version = r["push"]["version"].as_u64().unwrap();
    let state_file = lab.dir.join("node-1-data/node-state.json");
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(&state_file).unwrap()).unwrap();
    let body = state["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| &p["set"]["body"])
        .find(|b| b["sensor"] == 0 && b["triad"] == "accel" && b["version"] == version)
        .unwrap_or_else(|| panic!("version {version} not in {state}"));
    let close = |a: &Value, b: &Value| {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        (a - b).abs() <= 1e-6 * b.abs().max(1e-3)
    };
    assert!(close(&body["ref_temp_c"], &r["ref_temp_c"]), "{body}");
    for i in 0..3 {
        assert!(close(&body["b_per_c"][i], &r["b_per_c"][i]), "{body}");
        for j in 0..3 {
            assert!(close(&body["m_per_c"][i][j], &r["m_per_c"][i][j]), "{body}");
        }
    }
    // Verified at the temperature the rig left the sensor at (the last set point): the
    // node's corrected output is right there only with the temperature terms applied.
    let t_verify = *plan.temperatures_c.last().unwrap();
    let temp = control(lab.control, "read 0").await["raw"]["temp_c"]
        .as_f64()
        .unwrap();
    assert!((temp - t_verify).abs() < 1.0, "sensor at {temp} °C");
    let verify = &r["verify"];
    let (after, floor) = (
        verify["error_after"].as_f64().unwrap(),
        verify["noise_floor"].as_f64().unwrap(),
    );
    // What a correction without the temperature terms would leave there (from the
    // configured model): (Mt·truth + bt)·(T − T0) at the verification truths.
    let untempered = {
        let d: Vec<f64> = plan
            .verify_stations()
            .iter()
            .flat_map(|s| {
                (0..3).map(move |i| {
                    let mt: f64 = (0..3).map(|j| WARM.mt[i][j] * s.truth[j]).sum();
                    (mt + WARM.bt[i]) * (t_verify - 25.0)
                })
            })
            .collect();
        (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
    };
    assert!(
        after < 10.0 * floor + 1e-3 && after < untempered / 5.0,
        "error after {after}, noise floor {floor}, without the temperature terms {untempered}"
    );
    eprintln!(
        "temperature: ref {t_ref} °C, error after {after:.3e} at {temp:.1} °C, floor \
         {floor:.3e}, without temperature terms {untempered:.3e}"
    );
    gw.shutdown().await.unwrap();
    lab.stop().await;
}
