//! End to end, issue 12 item 3: `borelink calibrate` (the real binary) with a known-angle
//! gyroscope plan against a real gateway and a simulated node on loopback, the node's
//! control socket as the `tcp://` rig (its `turn` line starts a turn that stops by itself).
//! The gateway's service captures the turns (`capture::TurnCapture`), solves them with the
//! still stations (`calib::known_angle`), pushes and verifies by turns about the diagonals;
//! the pushed `M` and `b` are checked against the node's configured gyroscope, and the
//! session's JSON against the turn stations (the live station's `angle_deg`, the result's
//! per-station `angle_deg`, `duration_s`, `residual_deg`).
//!
//! The plan is the shipped `gyro-known-angle.toml` made faster: turns at 180 °/s (2 s
//! each), a 0.25 s stillness window, 400-sample still stations, three verification turns.

mod common;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::{configured_triad, get_json, repo_file, wait_all_seen, Background, Daemons, World};
use serde_json::Value;

/// The shipped known-angle plan at 180 °/s, a 0.25 s window, three verification turns.
fn fast_plan(world: &World) -> PathBuf {
    let text = std::fs::read_to_string(repo_file("config/plans/gyro-known-angle.toml")).unwrap();
    assert!(
        text.contains("window_s = 1.0") && text.contains("rate_deg_s = 90.0"),
        "gyro-known-angle.toml changed"
    );
    let mut text = text
        .replace("window_s = 1.0", "window_s = 0.25")
        .replace("rate_deg_s = 90.0", "rate_deg_s = 180.0");
    for (label, axis, angle) in [
        ("verify xy cw", "[1.0, 1.0, 0.0]", "360.0"),
        ("verify yz acw", "[0.0, 1.0, 1.0]", "-360.0"),
        ("verify xz cw", "[1.0, 0.0, 1.0]", "360.0"),
    ] {
        text.push_str(&format!(
            "\n[[verify]]\nlabel = \"{label}\"\nkind = \"turn\"\naxis = {axis}\n\
             angle_deg = {angle}\nrate_deg_s = 180.0\n"
        ));
    }
    let path = world.dir.join("fast-gyro-known-angle.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The node's control socket.
fn control(world: &World) -> SocketAddr {
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(world.dir.join("node-1.toml")).unwrap()).unwrap();
    cfg["control"].as_str().unwrap().parse().unwrap()
}

#[test]
fn calibrate_by_known_angle_turns_pushes_and_verifies_the_configured_gyroscope() {
    let world = World::setup(
        "cal-turns",
        1,
        &[
            "--rate-hz",
            "200",
            "--loss",
            "0",
            "--jitter-ms",
            "0",
            "--delay-ms",
            "0",
        ],
    );
    // The simulated gyroscope's error model: a few percent of scale and cross-axis, a bias
    // of about 1 deg/s, no temperature terms (its noise and bias walk are the defaults).
    world.edit_config("node-1.toml", |t| {
        let s = t["sensor"].as_array_mut().unwrap()[0]
            .as_table_mut()
            .unwrap();
        let gyro: toml::Table = toml::from_str(
            "m = [[1.018, -0.009, 0.013], [0.007, 0.979, -0.011], [-0.014, 0.010, 1.026]]\n\
             b = [0.8, -1.4, 0.6]\n\
             mt = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\n\
             bt = [0.0, 0.0, 0.0]\n",
        )
        .unwrap();
        s.insert("gyro".into(), toml::Value::Table(gyro));
    });
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));

    let plan = fast_plan(&world);
    let rig = format!("tcp://{}", control(&world));
    let args = [
        "calibrate",
        "--gateway",
        &world.gateway_url(),
        "--node",
        "1",
        "--sensor",
        "0",
        "--triad",
        "gyro",
        "--plan",
        plan.to_str().unwrap(),
        "--rig",
        &rig,
        "--push",
        "--verify",
        "--json",
        "--samples",
        "400",
        "--settle",
        "0.2",
        "--timeout",
        "100",
    ];
    let bg = Background::start(&world, "calibrate", &args);

    // While it runs: the session's live station is a turn with its planned rotation.
    let deadline = Instant::now() + Duration::from_secs(60);
    let live = loop {
        assert!(
            Instant::now() < deadline,
            "no turn station seen in the session's JSON\nstderr: {}",
            bg.stderr()
        );
        let turn = get_json(world.http, "/api/v1/calibrations").and_then(|v| {
            v["sessions"]
                .as_array()?
                .iter()
                .map(|s| s["station"].clone())
                .find(|st| st["angle_deg"].is_array())
        });
        if let Some(t) = turn {
            break t;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(live["rate_deg_s"], 180.0, "{live:#}");
    let a = live["angle_deg"].as_array().unwrap();
    let norm = a.iter().map(|v| v.as_f64().unwrap().powi(2)).sum::<f64>();
    assert!((norm.sqrt() - 360.0).abs() < 1e-9, "{live:#}");
    assert!(
        live["rig_lines"][0]
            .as_str()
            .unwrap()
            .starts_with("turn 0 "),
        "{live:#}"
    );

    let (code, stdout, stderr) = bg.finish(Duration::from_secs(100));
    assert_eq!(code, Some(0), "stdout: {stdout}\nstderr: {stderr}");
    let r: Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(r["state"], "done", "{r:#}");
    assert_eq!(r["triad"], "gyro", "{r:#}");
    assert_eq!(r["known_angle"], true, "{r:#}");
    assert_eq!(r["push"]["state"], "applied", "{r:#}");

    // The estimate against the configured gyroscope, within 5 reported standard errors.
    let (m, b) = configured_triad(&world, "node-1.toml", "gyro");
    let num = |v: &Value| v.as_f64().unwrap();
    for i in 0..3 {
        let (est, sd) = (num(&r["b"][i]), num(&r["b_std"][i]));
        assert!(sd > 0.0 && sd < 0.05, "b_std[{i}] = {sd}");
        assert!(
            (est - b[i]).abs() <= 5.0 * sd,
            "b[{i}] = {est} ± {sd}, configured {}",
            b[i]
        );
        for j in 0..3 {
            let (est, sd) = (num(&r["m"][i][j]), num(&r["m_std"][i][j]));
            assert!(sd > 0.0 && sd < 1e-3, "m_std[{i}][{j}] = {sd}");
            assert!(
                (est - m[i][j]).abs() <= 5.0 * sd,
                "M[{i}][{j}] = {est} ± {sd}, configured {}",
                m[i][j]
            );
        }
    }

    // The stations: two still, six turns with their angles, spans and residuals in degrees.
    let st = r["stations"].as_array().unwrap();
    assert_eq!(st.len(), 8, "{r:#}");
    let turns: Vec<&Value> = st
        .iter()
        .filter(|s| {
            s["angle_deg"]
                .as_array()
                .unwrap()
                .iter()
                .any(|v| num(v) != 0.0)
        })
        .collect();
    assert_eq!(turns.len(), 6, "{r:#}");
    for t in &turns {
        let dur = num(&t["duration_s"]);
        // 2 s of turn plus a still window on each side and the rig's latency.
        assert!(dur > 2.3 && dur < 6.0, "{t:#}");
        for k in 0..3 {
            assert!(num(&t["residual_deg"][k]).abs() < 1.0, "{t:#}");
        }
    }

    // Verified by turns on the node's corrected output: far better than raw.
    let v = &r["verify"];
    assert_eq!(v["unit"], "deg/s", "{v:#}");
    assert_eq!(v["stations"].as_array().unwrap().len(), 3, "{v:#}");
    let (before, after) = (num(&v["error_before"]), num(&v["error_after"]));
    assert!(before > 1.0, "{v:#}");
    assert!(after < before / 10.0, "{v:#}");
    assert_eq!(v["params_version"], r["push"]["version"], "{v:#}");
}
