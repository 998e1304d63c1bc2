//! End to end, fixture-free (issue 12 item 4): `borelink calibrate --plan
//! accel-fixture-free.toml` (the real binary) against a real gateway and a simulated node
//! on loopback whose accelerometer is configured with a lower-triangular `M` (the
//! convention the fixture-free solve fixes the frame by) and a bias; the node's control
//! socket is the `tcp://` rig (it sets each pose's hint; the solve never sees it). The
//! pushed `M` and `b` must lie within a few reported σ of the configured ones, the
//! verification by the gravity magnitude must come out near its noise floor, the API must
//! show the stations as `kind: "unknown"`, the export must leave their truth empty, and a
//! gateway killed mid-session and restarted on the same database must resume the session
//! without capturing its stored stations again.
//!
//! The shipped plan with a 0.25 s stillness window and 100 samples a station at 200 Hz,
//! so the session (14 poses, 8 verification poses twice) stays well under a minute.

mod common;

use std::time::{Duration, Instant};

use common::{
    configured_triad, fast_plan, get_json, run_cli, wait_all_seen, Background, Daemons, World,
};
use serde_json::Value;

/// Zeroes the upper triangle of a 3×3 TOML matrix (array of arrays) in place.
fn lower_triangular(m: &mut toml::Value) {
    let rows = m.as_array_mut().unwrap();
    for (i, row) in rows.iter_mut().enumerate() {
        for (j, v) in row.as_array_mut().unwrap().iter_mut().enumerate() {
            if j > i {
                *v = toml::Value::Float(0.0);
            }
        }
    }
}

#[test]
fn a_fixture_free_session_pushes_the_configured_m_and_b_and_verifies_by_the_magnitude() {
    let world = World::setup(
        "cal-fixture-free",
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
    // A lower-triangular accelerometer M (and temperature term), so the convention's
    // frame is the configured one.
    world.edit_config("node-1.toml", |t| {
        let accel = t["sensor"].as_array_mut().unwrap()[0]
            .as_table_mut()
            .unwrap()["accel"]
            .as_table_mut()
            .unwrap();
        lower_triangular(accel.get_mut("m").unwrap());
        lower_triangular(accel.get_mut("mt").unwrap());
    });
    let (m_conf, b_conf) = configured_triad(&world, "node-1.toml", "accel");
    assert!(m_conf[0][1] == 0.0 && m_conf[0][2] == 0.0 && m_conf[1][2] == 0.0);
    assert!(
        m_conf[1][0] != 0.0 || m_conf[2][0] != 0.0 || m_conf[2][1] != 0.0,
        "the demo's sensor has no cross-axis terms left to recover"
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));

    let plan = fast_plan(&world, "accel-fixture-free.toml");
    let rig = format!("tcp://{}", world.control_addr("node-1.toml"));
    let url = world.gateway_url();
    let started = Instant::now();
    let mut bg = Background::start(
        &world,
        "calibrate",
        &[
            "calibrate",
            "--gateway",
            &url,
            "--node",
            "1",
            "--sensor",
            "0",
            "--triad",
            "accel",
            "--plan",
            plan.to_str().unwrap(),
            "--rig",
            &rig,
            "--push",
            "--verify",
            "--json",
            "--samples",
            "100",
            "--settle",
            "0.2",
            "--timeout",
            "100",
            "--reconnect-for",
            "40",
        ],
    );
    // While it runs: the API's current station is an unknown pose, told by its hint; once
    // four poses are in, the gateway is killed and restarted on the same database, and the
    // session resumes there (the CLI re-attaches).
    let mut seen_station: Option<Value> = None;
    let mut restarted: Option<(i64, u64, i64)> = None;
    while bg.child.try_wait().unwrap().is_none() {
        let s = get_json(world.http, "/api/v1/calibrations")
            .and_then(|v| v["sessions"].as_array().and_then(|a| a.first().cloned()));
        if let Some(s) = s {
            if seen_station.is_none() && s["station"].is_object() {
                seen_station = Some(s["station"].clone());
            }
            let done = s["stations_done"].as_u64().unwrap_or(0);
            if restarted.is_none() && done >= 4 {
                d.kill9("gateway");
                let deadline = Instant::now() + Duration::from_secs(30);
                while !bg.stderr().contains("retrying") {
                    assert!(Instant::now() < deadline, "the client never noticed");
                    std::thread::sleep(Duration::from_millis(50));
                }
                let killed_ms = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap()
                    .as_millis() as i64;
                d.start("gateway");
                restarted = Some((s["id"].as_i64().unwrap(), done, killed_ms));
            }
        }
        assert!(
            started.elapsed() < Duration::from_secs(110),
            "calibrate did not finish\nstderr: {}",
            bg.stderr()
        );
        d.assert_running();
        std::thread::sleep(Duration::from_millis(100));
    }
    let elapsed = started.elapsed();
    let (code, stdout, stderr) = bg.finish(Duration::from_secs(5));
    assert_eq!(code, Some(0), "stdout: {stdout}\nstderr: {stderr}");
    println!("fixture-free session: {elapsed:?}");
    let station = seen_station.expect("a current station seen over the API");
    assert_eq!(station["kind"], "unknown", "{station:#}");
    assert!(
        station["instruction"]
            .as_str()
            .unwrap()
            .starts_with("stand the string at about pitch"),
        "{station:#}"
    );
    assert!(stderr.contains("stand the string") || stderr.contains("moving the rig"));

    let r: Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(r["state"], "done", "{r:#}");
    // Resumed after the restart: the same session, its stations not captured again.
    let (id, done_before, killed_ms) = restarted.expect("the gateway was restarted mid-session");
    assert!(stderr.contains("gateway reachable again"), "{stderr}");
    assert_eq!(r["session"].as_i64(), Some(id), "{r:#}");
    // A station captured again would have been stored again (INSERT OR REPLACE) after the
    // kill: the ones reported done before it still carry their first capture time (all but
    // possibly the last, which the killed writer may not have committed yet). Their `kind`
    // says they have no truth.
    let conn = rusqlite::Connection::open_with_flags(
        world.db(),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap();
    let (early, unknown, total): (i64, i64, i64) = conn
        .query_row(
            "SELECT SUM(stage = 'calibrate' AND captured_ms < ?2), SUM(kind = 'unknown'), \
             COUNT(*) FROM calibration_stations WHERE session = ?1",
            rusqlite::params![id, killed_ms],
            |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?)),
        )
        .unwrap();
    assert!(
        early + 1 >= done_before as i64,
        "{early} kept of {done_before}"
    );
    assert_eq!((unknown, total), (30, 30));
    println!("restarted after {done_before} stations, {early} kept");
    assert_eq!(r["push"]["state"], "applied", "{r:#}");
    assert_eq!(r["n_params"], 9, "{r:#}");
    assert_eq!(r["stations"].as_array().unwrap().len(), 14, "{r:#}");
    let num = |v: &Value| v.as_f64().unwrap();
    // The pushed M (lower triangular by the convention) and b against the configured ones.
    for i in 0..3 {
        let (est, sd) = (num(&r["b"][i]), num(&r["b_std"][i]));
        assert!(sd > 0.0 && sd < 0.01, "b_std[{i}] = {sd}");
        assert!(
            (est - b_conf[i]).abs() <= 5.0 * sd,
            "b[{i}] = {est} ± {sd}, configured {}",
            b_conf[i]
        );
        for j in 0..3 {
            let (est, sd) = (num(&r["m"][i][j]), num(&r["m_std"][i][j]));
            if j > i {
                assert_eq!(
                    (est, sd),
                    (0.0, 0.0),
                    "M[{i}][{j}]: fixed by the convention"
                );
                continue;
            }
            assert!(sd > 0.0 && sd < 0.01, "m_std[{i}][{j}] = {sd}");
            assert!(
                (est - m_conf[i][j]).abs() <= 5.0 * sd,
                "M[{i}][{j}] = {est} ± {sd}, configured {}",
                m_conf[i][j]
            );
        }
    }
    // Verified on the node's corrected output by the gravity magnitude.
    let v = &r["verify"];
    let g = &v["gravity_magnitude"];
    assert_eq!(g["stations"].as_array().unwrap().len(), 8, "{v:#}");
    assert_eq!(num(&g["gravity"]), 9.80665, "{v:#}");
    let (before, after, floor) = (
        num(&g["error_before"]),
        num(&g["error_after"]),
        num(&g["noise_floor"]),
    );
    println!("magnitude: before {before:.3e} after {after:.3e} floor {floor:.3e} m/s²");
    assert_eq!(
        (num(&v["error_before"]), num(&v["error_after"])),
        (before, after)
    );
    assert!(after < before / 10.0, "{v:#}");
    assert!(after < 3.0 * floor, "{v:#}");
    assert_eq!(v["params_version"], r["push"]["version"], "{v:#}");

    // The stored stations have no truth: the export leaves the truth cells empty.
    let session = r["session"].as_i64().unwrap().to_string();
    let export = world.dir.join("export.csv");
    let db = world.db();
    let out = run_cli(
        &[
            "export",
            "--db",
            db.to_str().unwrap(),
            "--stations",
            "--session",
            &session,
            "--csv",
            "--output",
            export.to_str().unwrap(),
        ],
        &world.dir,
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&export).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert!(rows.len() >= 100 * 30, "{} rows", rows.len());
    for row in &rows {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(&cells[8..11], ["", "", ""], "{row}");
    }
}
