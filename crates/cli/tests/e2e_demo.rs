//! End to end: `borelink demo` as a process (it starts a gateway and node agents as its own
//! child processes on loopback) must see every node, calibrate every node's accelerometer
//! and gyroscope from captured stations (pushed and verified: the corrected error within
//! twice the noise floor), and stop everything on SIGINT without leaving a process behind.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, get_json, run_cli, TempDir};
use serde_json::Value;

/// Waits (bounded) until the gateway of a demo world kept in `keep` has heard `n` nodes, so
/// its children are past start-up (running their loops, signal handlers installed).
fn wait_nodes_heard(keep: &Path, n: usize, child: &mut std::process::Child) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(child.try_wait().unwrap().is_none(), "demo exited early");
        let heard = std::fs::read_to_string(keep.join("gateway.toml"))
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .and_then(|t| t.get("http_bind")?.as_str()?.parse().ok())
            .and_then(|http| get_json(http, "/api/v1/nodes"))
            .and_then(|v| Some(v["nodes"].as_array()?.len()))
            .unwrap_or(0);
        if heard >= n {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the demo's gateway heard {heard} of {n} nodes within 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn demo_five_nodes_json_summary() {
    let tmp = TempDir::new("demo");
    let started = Instant::now();
    let out = run_cli(
        &["demo", "--nodes", "5", "--duration", "20", "--json"],
        &tmp.path,
        Duration::from_secs(200),
    );
    let took = started.elapsed();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {stdout}\nstderr: {stderr}",
        out.status
    );
    // Default settings: the whole loop in under three minutes.
    assert!(took < Duration::from_secs(180), "demo took {took:?}");
    let v: Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(v["nodes_seen"], 5, "{v:#}");
    assert_eq!(v["ended_by"], "calibrated", "{v:#}");
    // An accelerometer and a gyroscope push per node.
    assert_eq!(v["pushes_applied"], 10, "{v:#}");
    assert_eq!(v["pushes_failed"], 0, "{v:#}");
    assert_eq!(v["ok"], true, "{v:#}");
    assert!(v["samples_stored"].as_u64().unwrap() > 100, "{v:#}");
    assert!(v["samples_lost"].is_u64(), "{v:#}");
    // Solved from captured stations, the corrected output matches the rig: noise only.
    let worst = v["max_accel_error_after_mg"]
        .as_f64()
        .expect("error measured");
    assert!(worst < 3.0, "corrected accel error {worst} mg\n{v:#}");
    for n in v["nodes"].as_array().unwrap() {
        let before = n["accel_error_before_mg"].as_f64().unwrap_or(f64::INFINITY);
        assert!(
            before > 10.0,
            "uncorrected sensor should be off by tens of mg: {n}"
        );
        assert_eq!(n["active_accel_version"], n["push_version"], "{n}");
    }
    // Every node and triad calibrated, better after, within twice the noise floor.
    let cal = v["calibration"].as_array().expect("calibration list");
    assert_eq!(cal.len(), 10, "{v:#}");
    for node in 1..=5u64 {
        for triad in ["accel", "gyro"] {
            let c = cal
                .iter()
                .find(|c| c["node"] == node && c["triad"] == triad)
                .unwrap_or_else(|| panic!("node {node} {triad} missing: {v:#}"));
            assert_eq!(c["sensor"], 0, "{c}");
            assert_eq!(c["state"], "done", "{c}");
            assert!(c["session"].is_i64() && c["version"].is_u64(), "{c}");
            assert!(c["condition_number"].as_f64().unwrap() < 5.0, "{c}");
            let unit = if triad == "accel" { "m/s^2" } else { "deg/s" };
            assert_eq!(c["unit"], unit, "{c}");
            let f = |k: &str| c[k].as_f64().unwrap_or_else(|| panic!("{k}: {c}"));
            let (before, after, floor) = (f("error_before"), f("error_after"), f("noise_floor"));
            assert!(after < before, "{c}");
            assert!(
                after <= 2.0 * floor,
                "error after not within twice the noise floor: {c}"
            );
        }
    }
    // Every child exited cleanly and the work dir is gone.
    let procs = v["processes"].as_array().unwrap();
    assert_eq!(procs.len(), 6);
    for p in procs {
        assert_eq!(p["exit_code"], 0, "{p}");
        assert!(
            !Path::new(&format!("/proc/{}", p["pid"])).exists(),
            "{p} still alive"
        );
    }
    assert!(!Path::new(v["work_dir"].as_str().unwrap()).exists());
}

#[test]
fn demo_stops_cleanly_on_sigint() {
    let tmp = TempDir::new("demo-sigint");
    let keep = tmp.path.join("world");
    let mut child = Command::new(bin())
        .args([
            "demo",
            "--nodes",
            "2",
            "--duration",
            "300",
            "--json",
            "--keep-dir",
        ])
        .arg(&keep)
        .current_dir(&tmp.path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait (bounded) until the gateway has heard both nodes: every child is up.
    wait_nodes_heard(&keep, 2, &mut child);
    // SAFETY: plain syscall on our unreaped child's pid.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("demo did not stop within 30 s of SIGINT");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("{e}: {stdout}\n{}", String::from_utf8_lossy(&out.stderr)));
    assert_eq!(v["ended_by"], "signal", "{v:#}");
    let procs = v["processes"].as_array().unwrap();
    assert_eq!(procs.len(), 3, "{v:#}");
    for p in procs {
        assert_eq!(p["exit_code"], 0, "children stop on SIGTERM: {p}");
        assert!(
            !Path::new(&format!("/proc/{}", p["pid"])).exists(),
            "{p} still alive"
        );
    }
    // --keep-dir keeps configs, keys, database and logs.
    for f in [
        "gateway.toml",
        "node-1.toml",
        "keys/gateway.pub",
        "gateway.db",
        "gateway.log",
    ] {
        assert!(keep.join(f).exists(), "{f} kept");
    }
}

#[test]
fn demo_rejects_bad_arguments() {
    let tmp = TempDir::new("demo-args");
    let out = run_cli(
        &["demo", "--nodes", "0", "--duration", "5"],
        &tmp.path,
        Duration::from_secs(20),
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--nodes"));
    let out = run_cli(
        &["demo", "--duration=0"],
        &tmp.path,
        Duration::from_secs(20),
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration"));
    let out = run_cli(&["demo", "--timeout=1"], &tmp.path, Duration::from_secs(20));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--timeout"));
}

/// The pid of the process running in `cwd` whose command line has `arg`.
fn find_pid(cwd: &Path, arg: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(dir) = std::fs::read_link(e.path().join("cwd")) else {
            continue;
        };
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        let has_arg = cmdline.split(|b| *b == 0).any(|a| a == arg.as_bytes());
        if dir == cwd && has_arg {
            return Some(pid);
        }
    }
    None
}

#[test]
fn demo_reports_a_child_that_dies_and_fails() {
    let tmp = TempDir::new("demo-childdeath");
    let keep = tmp.path.join("world");
    let mut child = Command::new(bin())
        .args([
            "demo",
            "--nodes",
            "2",
            "--duration",
            "300",
            "--json",
            "--keep-dir",
        ])
        .arg(&keep)
        .current_dir(&tmp.path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let pid = loop {
        assert!(
            Instant::now() < deadline,
            "node-2 of the demo never started"
        );
        assert!(child.try_wait().unwrap().is_none(), "demo exited early");
        if let Some(pid) = keep
            .canonicalize()
            .ok()
            .and_then(|k| find_pid(&k, "node-2.toml"))
        {
            break pid;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    wait_nodes_heard(&keep, 2, &mut child);
    // SAFETY: plain syscall; the pid is the demo's node-2 child, found just now.
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("demo did not stop within 30 s of losing a child");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "a dead child fails the demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["ended_by"], "child exited", "{v:#}");
    assert_eq!(v["ok"], false);
    let problems = v["problems"].to_string();
    assert!(problems.contains("node-2 exited early"), "{problems}");
    assert!(problems.contains("node-2.log"), "names the log: {problems}");
    for p in v["processes"].as_array().unwrap() {
        assert!(
            !Path::new(&format!("/proc/{}", p["pid"])).exists(),
            "{p} still alive"
        );
    }
}
