//! `borelink solve --fixture-free` end to end: the real binary on a synthetic record of a
//! MEMS sensor in 15 random poses (calib's `tests/support/ffsim.rs`), as CSV: the JSON
//! report, both parameter files, `--gravity`, a record without a gyroscope, and the error
//! paths.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use borelink_calib::{ParamFile, Triad};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

#[path = "../../calib/tests/support/ffsim.rs"]
mod ffsim;

const SEED: u64 = 0xf1f0_c111;

fn tmpdir() -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "borelink-ff-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(args)
        .output()
        .expect("run borelink")
}

/// The record as CSV; `gyro` false leaves the gyroscope columns out.
fn write_csv(dir: &Path, sim: &ffsim::Simulated, gyro: bool) -> PathBuf {
    let mut s = String::from(if gyro {
        "t,ax,ay,az,gx,gy,gz,temp_c\n"
    } else {
        "# accelerometer only\nt,ax,ay,az\n"
    });
    for i in 0..sim.t.len() {
        let a = sim.accel[i];
        write!(s, "{:.4},{:.6},{:.6},{:.6}", sim.t[i], a[0], a[1], a[2]).unwrap();
        if gyro {
            let g = sim.gyro[i];
            write!(s, ",{:.6},{:.6},{:.6},25.0", g[0], g[1], g[2]).unwrap();
        }
        s.push('\n');
    }
    let p = dir.join(if gyro { "rec.csv" } else { "rec-accel.csv" });
    std::fs::write(&p, s).unwrap();
    p
}

fn mat(v: &Value) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| v[i][j].as_f64().unwrap()))
}

fn json_of(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "stderr: {} (seed {SEED:#x})",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_random_pose_record_gives_both_triads_and_their_files() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let sc = ffsim::mems(&mut rng, 15);
    let sim = ffsim::simulate(&mut rng, &sc);
    let dir = tmpdir();
    let csv = write_csv(&dir, &sim, true);
    let (fa, fg) = (dir.join("accel.toml"), dir.join("gyro.toml"));
    let out = run(&[
        "solve",
        "--fixture-free",
        "--input",
        csv.to_str().unwrap(),
        "--json",
        "--output",
        fa.to_str().unwrap(),
        "--output-gyro",
        fg.to_str().unwrap(),
    ]);
    let v = json_of(&out);
    assert_eq!(v["intervals"].as_array().unwrap().len(), 16, "{v}");
    assert_eq!(v["rows"].as_u64().unwrap() as usize, sim.t.len());
    assert_eq!(v["gravity"].as_f64(), Some(9.80665));
    let iv = &v["intervals"][0];
    assert_eq!(iv["label"], "s0");
    assert!(iv["t_start"].as_f64().unwrap() < 0.6 && iv["count"].as_u64().unwrap() > 1000);
    // The accelerometer in the calibrated frame, within 5σ of the truth.
    let a = &v["accel"];
    assert_eq!(a["n_params"], 9);
    assert_eq!(a["stations"].as_array().unwrap().len(), 16);
    let (m, ms) = (mat(&a["m"]), mat(&a["m_std"]));
    for i in 0..3 {
        for j in 0..=i {
            let e = (m[i][j] - sim.m_a_frame[i][j]).abs();
            assert!(
                e < 5.0 * ms[i][j],
                "M_a[{i}][{j}] off by {e} (seed {SEED:#x})"
            );
        }
        let b = a["b"][i].as_f64().unwrap();
        let bs = a["b_std"][i].as_f64().unwrap();
        assert!(
            (b - sc.b_a[i]).abs() < 5.0 * bs,
            "b_a[{i}] (seed {SEED:#x})"
        );
    }
    let g = &v["gyro"];
    assert_eq!(g["stations"].as_array().unwrap().len(), 15);
    let (m, ms) = (mat(&g["m"]), mat(&g["m_std"]));
    for i in 0..3 {
        for j in 0..3 {
            let e = (m[i][j] - sim.m_g_frame[i][j]).abs();
            assert!(
                e < 5.0 * ms[i][j],
                "M_g[{i}][{j}] off by {e} (seed {SEED:#x})"
            );
        }
    }
    // The files: the right triads, the numbers of the report.
    let pa = ParamFile::from_toml_str(&std::fs::read_to_string(&fa).unwrap()).unwrap();
    let pg = ParamFile::from_toml_str(&std::fs::read_to_string(&fg).unwrap()).unwrap();
    assert_eq!(
        (pa.triad, pg.triad),
        (Some(Triad::Accel), Some(Triad::Gyro))
    );
    let same = |x: [[f64; 3]; 3], y: [[f64; 3]; 3]| {
        (0..9).all(|k| (x[k / 3][k % 3] - y[k / 3][k % 3]).abs() < 1e-12)
    };
    assert!(same(pa.m, mat(&a["m"])) && same(pg.m, mat(&g["m"])));
    assert!(pa.validate(1e3).is_ok() && pg.validate(1e3).is_ok());
    // Corrected with the file, a static mean reads g.
    let s = &v["intervals"][5]["accel_mean"];
    let mean = [0, 1, 2].map(|k| s[k].as_f64().unwrap());
    let c = pa.params().correct(mean, 25.0).unwrap();
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    assert!((n - 9.80665).abs() < 5e-3, "{n}");

    // --gravity: the local magnitude scales M.
    let out = run(&[
        "solve",
        "--fixture-free",
        "--input",
        csv.to_str().unwrap(),
        "--gravity",
        "9.79",
        "--json",
    ]);
    let w = json_of(&out);
    let k = w["accel"]["m"][1][1].as_f64().unwrap() / a["m"][1][1].as_f64().unwrap();
    assert!((k - 9.80665 / 9.79).abs() < 1e-6, "{k}");

    // The text report.
    let out = run(&["solve", "--fixture-free", "--input", csv.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "16 static intervals",
        "accelerometer (frame",
        "gyroscope (bias",
        "s3->s4",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn without_a_gyroscope_only_the_accelerometer_is_solved() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 1);
    let sc = ffsim::mems(&mut rng, 12);
    let sim = ffsim::simulate(&mut rng, &sc);
    let dir = tmpdir();
    let csv = write_csv(&dir, &sim, false);
    let v = json_of(&run(&[
        "solve",
        "--fixture-free",
        "--input",
        csv.to_str().unwrap(),
        "--json",
    ]));
    assert!(v["gyro"].is_null());
    assert_eq!(v["intervals"].as_array().unwrap().len(), 13);
    let warned = v["warnings"].as_array().unwrap();
    assert!(
        warned
            .iter()
            .any(|w| w.as_str().unwrap().contains("no gyroscope")),
        "{v}"
    );
    // Asking for a gyro file fails and writes nothing, not even the accelerometer's.
    let fa = dir.join("a.toml");
    let out = run(&[
        "solve",
        "--fixture-free",
        "--input",
        csv.to_str().unwrap(),
        "--output",
        fa.to_str().unwrap(),
        "--output-gyro",
        dir.join("g.toml").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nothing written"), "{err}");
    assert!(!fa.exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_records_and_flags_fail_clearly() {
    let dir = tmpdir();
    let cases: [(&str, &str, &[&str]); 5] = [
        ("ax,ay,az\n1,2,3\n", "needs a 't' column", &[]),
        ("t,ax,ay\n0,1,2\n", "ax,ay,az", &[]),
        ("t,ax,ay,az,gx\n0,1,2,3,4\n", "gx,gy,gz", &[]),
        ("t,ax,ay,az\n0,1,2,3\n0.01,1,2,3\n", "record too short", &[]),
        ("t,ax,ay,az\n0,1,2,3\n", "--triad", &["--triad", "accel"]),
    ];
    for (i, (csv, needle, extra)) in cases.iter().enumerate() {
        let p = dir.join(format!("bad{i}.csv"));
        std::fs::write(&p, csv).unwrap();
        let mut args = vec!["solve", "--fixture-free", "--input", p.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = run(&args);
        assert!(!out.status.success(), "case {i}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "case {i}: {err}");
    }
    // A detection flag without --fixture-free is refused by the parser.
    let out = run(&["solve", "--input", "x.csv", "--static-init", "5"]);
    assert!(!out.status.success());
    std::fs::remove_dir_all(&dir).ok();
}
