//! End to end: `borelink calibrate` (the real binary) against a real gateway and a simulated
//! node on loopback, its configured M and b known (seeded by `demo --setup-only`). The
//! estimate pushed and verified is checked against that configured truth; a station during
//! which the test moves the rig is refused and re-captured; a plan that cannot determine the
//! parameters is refused before any capture; a gateway killed mid-session and restarted on
//! the same database and ports resumes the session, which the CLI re-attaches to and
//! completes under its id; and an operator drives the `prompt` rig through a
//! pseudo-terminal.
//!
//! The plans are the shipped ones with a shorter stillness window (0.25 s instead of 1 s at
//! 200 Hz) and few samples per station, so the whole file stays well under two minutes.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::pty::openpty;
use common::{
    bin, configured_triad, fast_plan, get_json, run_cli, wait_all_seen, wait_for, Background,
    Daemons, World,
};
use serde_json::Value;

/// Exit code of a refused plan (`calibrate.rs`).
const EXIT_PLAN_REFUSED: i32 = 10;

/// A one-node world at 200 Hz without impairment, gateway and node running and heard.
fn world(tag: &str) -> (World, Daemons) {
    let world = World::setup(
        tag,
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
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    (world, d)
}

/// The node's control socket (the `tcp://` rig and the test's hand on the rig).
fn control(world: &World) -> SocketAddr {
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(world.dir.join("node-1.toml")).unwrap()).unwrap();
    cfg["control"].as_str().unwrap().parse().unwrap()
}

/// Sends control lines, each answered `ok`.
fn rig(addr: SocketAddr, lines: &[String]) {
    let s = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut w = s.try_clone().unwrap();
    let mut r = BufReader::new(s);
    for l in lines {
        writeln!(w, "{l}").unwrap();
        let mut reply = String::new();
        r.read_line(&mut reply).unwrap();
        assert!(reply.starts_with("ok"), "{l}: {reply}");
    }
}

/// `calibrate` arguments for node 1 sensor 0 accel with `plan` and `rig`.
fn calibrate_args(world: &World, plan: &Path, rig: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "calibrate",
        "--gateway",
        &world.gateway_url(),
        "--node",
        "1",
        "--sensor",
        "0",
        "--triad",
        "accel",
        "--plan",
        plan.to_str().unwrap(),
        "--rig",
        rig,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The newest session at the gateway (None before there is one or if the gateway is down).
fn session(world: &World) -> Option<Value> {
    let v = get_json(world.http, "/api/v1/calibrations")?;
    v["sessions"]
        .as_array()?
        .iter()
        .max_by_key(|s| s["id"].as_i64())
        .cloned()
}

fn stderr_of(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn calibrate_push_verify_recovers_the_configured_m_and_b() {
    let (world, _d) = world("cal-truth");
    let plan = fast_plan(&world, "recommended-accel.toml");
    let rig = format!("tcp://{}", control(&world));
    let args = calibrate_args(
        &world,
        &plan,
        &rig,
        &[
            "--push",
            "--verify",
            "--json",
            "--samples",
            "100",
            "--settle",
            "0.2",
            "--timeout",
            "100",
        ],
    );
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run_cli(&args, &world.dir, Duration::from_secs(110));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout: {stdout}\nstderr: {}",
        stderr_of(&out)
    );
    let r: Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(r["state"], "done", "{r:#}");
    assert!(r["session"].as_i64().is_some(), "{r:#}");
    assert_eq!(r["push"]["state"], "applied", "{r:#}");
    assert!(r["push"]["version"].as_u64().unwrap() >= 1, "{r:#}");
    // The estimate against the configured truth, within 5 reported standard errors.
    let (m, b) = configured_triad(&world, "node-1.toml", "accel");
    let num = |v: &Value| v.as_f64().unwrap();
    for i in 0..3 {
        let (est, sd) = (num(&r["b"][i]), num(&r["b_std"][i]));
        assert!(sd > 0.0 && sd < 0.01, "b_std[{i}] = {sd}");
        assert!(
            (est - b[i]).abs() <= 5.0 * sd,
            "b[{i}] = {est} ± {sd}, configured {}",
            b[i]
        );
        for j in 0..3 {
            let (est, sd) = (num(&r["m"][i][j]), num(&r["m_std"][i][j]));
            assert!(sd > 0.0 && sd < 0.01, "m_std[{i}][{j}] = {sd}");
            assert!(
                (est - m[i][j]).abs() <= 5.0 * sd,
                "M[{i}][{j}] = {est} ± {sd}, configured {}",
                m[i][j]
            );
        }
    }
    assert!(num(&r["condition_number"]) < 5.0, "{r:#}");
    // Verified on the node's corrected output: far better than raw, near the noise floor.
    let v = &r["verify"];
    assert_eq!(v["unit"], "m/s^2", "{v:#}");
    let (before, after, floor) = (
        num(&v["error_before"]),
        num(&v["error_after"]),
        num(&v["noise_floor"]),
    );
    assert!(after < before / 10.0, "{v:#}");
    assert!(after < 3.0 * floor, "{v:#}");
    assert_eq!(v["per_axis"].as_array().unwrap().len(), 3, "{v:#}");
    assert_eq!(v["params_version"], r["push"]["version"], "{v:#}");

    // The stations go out with their samples (`export --stations`), and solving the
    // calibrate stage of that export again gives the session's M and b.
    let session = r["session"].as_i64().unwrap().to_string();
    let db = world.db();
    let export = world.dir.join("export.csv");
    // To a file: `run_cli` reads the pipes only after the exit.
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
    assert!(out.status.success(), "{}", stderr_of(&out));
    let text = std::fs::read_to_string(&export).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("session,node,sensor,triad,stage,station,label"));
    let calibrate: Vec<&str> = lines
        .filter(|l| l.split(',').nth(4) == Some("calibrate"))
        .collect();
    assert!(calibrate.len() >= 100 * 6, "{} rows", calibrate.len());
    let csv = world.dir.join("stations.csv");
    std::fs::write(&csv, format!("{header}\n{}\n", calibrate.join("\n"))).unwrap();
    let out = run_cli(
        &["solve", "--input", csv.to_str().unwrap(), "--json"],
        &world.dir,
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{}", stderr_of(&out));
    let again: Value = serde_json::from_slice(&out.stdout).unwrap();
    for i in 0..3 {
        let sd = num(&r["b_std"][i]);
        assert!(
            (num(&again["b"][i]) - num(&r["b"][i])).abs() <= 2.0 * sd,
            "b[{i}]: {again:#}"
        );
        for j in 0..3 {
            let sd = num(&r["m_std"][i][j]);
            let d = num(&again["m"][i][j]) - num(&r["m"][i][j]);
            assert!(d.abs() <= 2.0 * sd, "M[{i}][{j}]: {again:#}");
        }
    }
}

#[test]
fn refused_plan_recaptured_station_and_prompt_rig_on_a_pty() {
    let (world, mut d) = world("cal-misc");
    let ctl = control(&world);

    // 1. Three stations cannot determine 12 parameters: refused before any capture.
    let three = world.dir.join("three.toml");
    let six = std::fs::read_to_string(fast_plan(&world, "six-position.toml")).unwrap();
    let cut = six.match_indices("[[station]]").nth(3).unwrap().0;
    std::fs::write(&three, &six[..cut]).unwrap();
    let args = calibrate_args(&world, &three, "prompt", &[]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run_cli(&args, &world.dir, Duration::from_secs(20));
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(EXIT_PLAN_REFUSED), "{err}");
    assert!(err.contains("plan refused before any capture"), "{err}");
    assert!(
        session(&world).is_none(),
        "a refused plan stores no session"
    );

    // 2. The test moves the rig during a station's collection: refused, re-captured.
    let plan = fast_plan(&world, "six-position.toml");
    let args = calibrate_args(
        &world,
        &plan,
        &format!("tcp://{ctl}"),
        &["--samples", "400", "--settle", "0.2", "--json"],
    );
    let bg = Background::start(&world, "motion", &args);
    let (lines, index) = wait_for(
        "station 2 collecting",
        Duration::from_secs(40),
        &mut d,
        || {
            let s = session(&world)?;
            let st = &s["station"];
            (st["index"] == 2 && st["phase"] == "collecting" && st["collected"].as_u64()? > 20)
                .then(|| (st["rig_lines"].clone(), st["index"].clone()))
        },
    );
    let pose = lines
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .find(|l| l.starts_with("pose "))
        .expect("a pose line")
        .to_string();
    let w: Vec<f64> = pose
        .split_whitespace()
        .skip(2)
        .map(|x| x.parse().unwrap())
        .collect();
    rig(ctl, &[format!("pose 0 {} {} 0", w[0] + 20.0, w[1] + 20.0)]);
    // The rig stays moved until the session has noticed (bounded), then goes back.
    wait_for(
        "the session noticing the motion",
        Duration::from_secs(40),
        &mut d,
        || {
            session(&world)?["log"]
                .to_string()
                .contains("moved")
                .then_some(())
        },
    );
    rig(ctl, &[pose]);
    let (code, stdout, stderr) = bg.finish(Duration::from_secs(60));
    assert_eq!(code, Some(0), "stdout: {stdout}\nstderr: {stderr}");
    assert!(
        stderr.contains(&format!("station {}/6", index.as_u64().unwrap() + 1))
            && stderr.contains("re-capturing (1)"),
        "{stderr}"
    );
    let r: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["state"], "done", "{r:#}");
    assert_eq!(r["stations"].as_array().unwrap().len(), 6, "{r:#}");
    let s = session(&world).unwrap();
    let log = s["log"].to_string();
    assert!(
        log.contains("moved"),
        "the session log names the motion: {log}"
    );

    // 3. The prompt rig through a pseudo-terminal: read each instruction, set the rig like
    // an operator, press Enter.
    prompt_rig_on_a_pty(&world, &mut d, &plan, ctl);
}

fn prompt_rig_on_a_pty(world: &World, d: &mut Daemons, plan: &Path, ctl: SocketAddr) {
    let (master, slave) = openpty();
    let args = calibrate_args(
        world,
        plan,
        "prompt",
        &["--samples", "100", "--settle", "0.2"],
    );
    let mut child = Command::new(bin())
        .args(&args)
        .current_dir(&world.dir)
        .stdin(Stdio::from(slave.try_clone().unwrap()))
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::from(slave))
        .spawn()
        .unwrap();
    let screen = Arc::new(Mutex::new(String::new()));
    let mut keyboard = std::fs::File::from(master.try_clone().unwrap());
    {
        let screen = screen.clone();
        let mut tty = std::fs::File::from(master);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            // Ends with EIO once the child has exited and the slave is closed.
            while let Ok(n) = tty.read(&mut buf) {
                if n == 0 {
                    break;
                }
                screen
                    .lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
    }
    let prompts = |s: &Arc<Mutex<String>>| s.lock().unwrap().matches("then press Enter").count();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut answered = 0;
    loop {
        assert!(
            Instant::now() < deadline,
            "prompt rig: timed out; screen:\n{}",
            screen.lock().unwrap()
        );
        if let Some(st) = child.try_wait().unwrap() {
            let shown = screen.lock().unwrap().clone();
            assert_eq!(st.code(), Some(0), "screen:\n{shown}");
            assert_eq!(answered, 6, "one instruction per station:\n{shown}");
            assert!(shown.contains("set the rig to"), "{shown}");
            assert!(shown.contains(": done"), "{shown}");
            return;
        }
        d.assert_running();
        if prompts(&screen) > answered {
            // The operator reads the station to set, sets the rig, presses Enter.
            let s = session(world).expect("session");
            let st = &s["station"];
            assert_eq!(st["phase"], "awaiting_rig", "{s:#}");
            assert_eq!(st["index"], answered, "{s:#}");
            let lines: Vec<String> = st["rig_lines"]
                .as_array()
                .unwrap()
                .iter()
                .map(|l| l.as_str().unwrap().to_string())
                .collect();
            rig(ctl, &lines);
            keyboard.write_all(b"\n").unwrap();
            answered += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_gateway_restart_mid_session_resumes_it() {
    let (world, mut d) = world("cal-restart");
    let plan = fast_plan(&world, "six-position.toml");
    let rig = format!("tcp://{}", control(&world));
    let args = calibrate_args(
        &world,
        &plan,
        &rig,
        &[
            "--samples",
            "200",
            "--settle",
            "0.2",
            "--json",
            "--reconnect-for",
            "40",
        ],
    );
    let bg = Background::start(&world, "restart", &args);
    let id = wait_for(
        "two stations captured",
        Duration::from_secs(40),
        &mut d,
        || {
            let s = session(&world)?;
            (s["stations_done"].as_u64()? >= 2).then(|| s["id"].as_i64())?
        },
    );
    d.kill9("gateway");
    // Restart once the client has noticed the gateway gone (bounded), not after a guess.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !bg.stderr().contains("retrying") {
        assert!(
            Instant::now() < deadline,
            "the client never noticed the gateway gone: {}",
            bg.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    d.start("gateway");
    let (code, stdout, stderr) = bg.finish(Duration::from_secs(80));
    assert_eq!(code, Some(0), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stderr.contains("retrying for up to 40 s"), "{stderr}");
    assert!(stderr.contains("gateway reachable again"), "{stderr}");
    let r: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        r["session"].as_i64(),
        Some(id),
        "the same session completed: {r:#}"
    );
    assert_eq!(r["state"], "done", "{r:#}");
    assert_eq!(r["stations"].as_array().unwrap().len(), 6, "{r:#}");
}
