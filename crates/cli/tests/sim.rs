//! End-to-end test of `borelink sim`: the real binary on the shipped smoke scenario.

use std::path::PathBuf;
use std::process::Command;

fn scenario(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/scenarios")
        .join(name)
}

#[test]
fn smoke_json_report_passes() {
    let out = Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(["sim", "--scenario"])
        .arg(scenario("smoke.toml"))
        .arg("--json")
        .output()
        .expect("run borelink");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {stdout}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    for key in [
        "samples_generated",
        "samples_delivered",
        "samples_lost",
        "samples_in_flight",
        "samples_unaccounted",
        "duplicates_delivered",
        "frames_corrupted_detected",
        "latency_ms",
        "pushes",
        "fairness_jain",
        "goodput_ratio",
        "sim_seconds",
        "wall_seconds",
        "events",
        "hops",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {stdout}");
    }
    assert_eq!(v["samples_unaccounted"], 0);
    assert_eq!(v["duplicates_delivered"], 0);
    assert_eq!(v["passed"], true);
    assert!(
        v["samples_generated"].as_u64().unwrap() > 5 * 20 * 50,
        "{}",
        v["samples_generated"]
    );
    // No loss configured: nearly everything generated arrives within the minute.
    let gen = v["samples_generated"].as_u64().unwrap() as f64;
    let del = v["samples_delivered"].as_u64().unwrap() as f64;
    assert!(del / gen > 0.9, "delivered {del} of {gen}");
    assert_eq!(v["pushes"]["sent"], 1);
    assert_eq!(v["pushes"]["applied"], 1, "{}", v["pushes"]);
    assert_eq!(v["hops"].as_array().unwrap().len(), 6);
    assert_eq!(v["sim_seconds"].as_f64(), Some(60.0));
}

#[test]
fn seed_override_and_text_report() {
    let out = Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(["sim", "--seed", "99", "--scenario"])
        .arg(scenario("smoke.toml"))
        .output()
        .expect("run borelink");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("(seed 99): PASS"), "{stdout}");
    assert!(stdout.contains("latency:"), "{stdout}");
}

#[test]
fn unknown_key_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("borelink-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    let text = std::fs::read_to_string(scenario("smoke.toml"))
        .unwrap()
        .replace("spacing_m", "spaceing_m");
    std::fs::write(&path, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(["sim", "--scenario"])
        .arg(&path)
        .output()
        .expect("run borelink");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("spaceing_m"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
