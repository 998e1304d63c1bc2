//! `borelink solve` end to end: runs the real binary on the shipped paper tables and on
//! generated inputs, checks the JSON, the parameter file and the error paths.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use borelink_calib::{ParamFile, TriadParams};
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn example(name: &str) -> PathBuf {
    repo().join("config/examples").join(name)
}

fn tmpdir() -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "borelink-solve-test-{}-{}",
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

fn solve_json(input: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["solve", "--input", input.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let out = run(&args);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

fn mat(v: &Value) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = v[i][j].as_f64().unwrap();
        }
    }
    m
}

fn vec3(v: &Value) -> [f64; 3] {
    [0, 1, 2].map(|i| v[i].as_f64().unwrap())
}

fn close(a: &[f64; 3], b: &[f64; 3]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1e-300))
}

fn assert_close(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) {
    for i in 0..3 {
        assert!(close(&a[i], &b[i]), "{a:?} vs {b:?}");
    }
}

#[test]
fn table4_gives_equation_15_to_three_decimals() {
    let v = solve_json(&example("table4-vn100-gyro.csv"), &[]);
    let m = mat(&v["m"]);
    let b = vec3(&v["b"]);
    let pm = [
        [-0.929, -0.360, -0.013],
        [0.371, -0.932, 0.004],
        [0.001, -0.001, 0.998],
    ];
    let pb = [-0.046, -0.190, -0.008];
    for i in 0..3 {
        assert!((b[i] - pb[i]).abs() <= 0.0005 + 1e-9, "b[{i}] {}", b[i]);
        for j in 0..3 {
            assert!(
                (m[i][j] - pm[i][j]).abs() <= 0.0005 + 1e-9,
                "m[{i}][{j}] {}",
                m[i][j]
            );
        }
    }
    assert_eq!(v["dof"], 6);
    assert_eq!(v["stations"].as_array().unwrap().len(), 6);
    assert_eq!(v["stations"][0]["station"], "x c.w.");
    assert!(v["m_std"][0][0].as_f64().unwrap() > 0.0);
    assert!(v["warnings"].is_array());
}

#[test]
fn table5_gives_equation_16_with_positive_mzx() {
    let v = solve_json(&example("table5-mpu9255-gyro.csv"), &[]);
    let m = mat(&v["m"]);
    assert!((m[2][0] - 0.014).abs() <= 0.0005, "{}", m[2][0]);
    assert!((m[0][0] - 0.639).abs() <= 0.0005);
    assert!((vec3(&v["b"])[0] - 0.085).abs() <= 0.0005);
}

#[test]
fn table2_vectornav_fits_better_than_13_and_warns_about_bz_mzz() {
    let v = solve_json(&example("table2-vn100-accel.csv"), &[]);
    let rms = v["residual_rms"].as_f64().unwrap();
    assert!((rms - 0.012).abs() < 0.0015 && rms < 0.067, "{rms}");
    let cond = v["condition_number"].as_f64().unwrap();
    assert!((300.0..500.0).contains(&cond), "{cond}");
    let warnings: Vec<&str> = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("b_z and M_zz") && w.contains("cannot be separated")),
        "{warnings:?}"
    );
    assert!(
        warnings.iter().any(|w| w.contains("inverted")),
        "{warnings:?}"
    );
    // The b_z error docs/calibration.md quotes: z's own noise estimate scales it.
    let bz = v["b"][2].as_f64().unwrap();
    let bz_std = v["b_std"][2].as_f64().unwrap();
    assert!(
        (bz - 0.41).abs() < 0.005 && (bz_std - 0.28).abs() < 0.005,
        "{bz} ± {bz_std}"
    );
    // Equal weights: 9 stations − 4 per axis, Student-t.
    assert_eq!(v["dof_per_axis"], 5);
    assert_eq!(v["std_scale"], Value::Null);
    assert_eq!(v["orientation_refined"], false);
    // The same file through the readable report.
    let out = run(&[
        "solve",
        "--input",
        example("table2-vn100-accel.csv").to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("b_z and M_zz"), "{text}");
    assert!(text.contains("pos_8"), "{text}");
    assert!(text.contains("condition number"), "{text}");
    assert!(text.contains("Student-t with 5 dof per axis"), "{text}");
}

#[test]
fn output_writes_a_parameter_file_that_parses_back() {
    let dir = tmpdir();
    let out = dir.join("vn-gyro.toml");
    let v = solve_json(
        &example("table4-vn100-gyro.csv"),
        &["--output", out.to_str().unwrap(), "--triad", "gyro"],
    );
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("format = \"borelink-params/1\""), "{text}");
    let file = ParamFile::from_toml_str(&text).unwrap();
    let params: TriadParams = file.validate(1e3).unwrap();
    // JSON parsing may differ from the printed value in the last bit.
    assert_close(&params.m, &mat(&v["m"]));
    assert!(close(&params.b, &vec3(&v["b"])));
    assert_eq!(file.triad, Some(borelink_calib::Triad::Gyro));
    let prov = file.provenance.unwrap();
    assert!(prov.source.unwrap().ends_with("table4-vn100-gyro.csv"));
    assert_eq!(prov.dof, Some(6));
    assert!(prov.created.unwrap().ends_with('Z'));
    // No temporary files left behind.
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    std::fs::remove_dir_all(&dir).ok();
}

fn expect_failure(csv: &str, needles: &[&str]) {
    let dir = tmpdir();
    let input = dir.join("in.csv");
    let output = dir.join("out.toml");
    std::fs::write(&input, csv).unwrap();
    let out = run(&[
        "solve",
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {csv}");
    for n in needles {
        assert!(err.contains(n), "stderr {err:?} lacks {n:?}");
    }
    assert!(!output.exists(), "nothing may be written on failure");
    assert!(out.stdout.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_fail_with_line_and_column() {
    let head = "truth_x,truth_y,truth_z,meas_x,meas_y,meas_z";
    expect_failure("", &["empty file"]);
    expect_failure(
        "truth_x,truth_y,truth_z,meas_x,meas_z\n0,0,1,0,1\n",
        &["missing required column 'meas_y'"],
    );
    expect_failure(
        &format!("{head}\n0,0,1,0,0,1\n1,0,0,1,zero,0\n"),
        &["line 3", "'meas_y'", "zero"],
    );
    expect_failure(&format!("{head}\n0,0,1,0,0,1\n1,0,0\n"), &["line 3"]);
    expect_failure(&format!("{head}\n"), &["no data rows"]);
    // Coplanar truths: cannot be solved.
    expect_failure(
        &format!(
            "{head}\n0,0,1,0,0,1\n1,0,1,1,0,1\n0,1,1,0,1,1\n1,1,1,1,1,1\n0.5,0.2,1,0.5,0.2,1\n"
        ),
        &["cannot solve", "non-coplanar"],
    );
    expect_failure(
        &format!("{head}\n0,0,1,0,0,1\n1,0,0,1,0,0\n"),
        &["at least 4"],
    );
    // Stations whose samples never vary cannot weight the fit.
    let mut csv = format!("station,{head}\n");
    for (i, t) in ["1,0,0", "-1,0,0", "0,1,0", "0,-1,0", "0,0,1", "0,0,-1"]
        .iter()
        .enumerate()
    {
        for _ in 0..5 {
            csv.push_str(&format!("s{i},{t},{t}\n"));
        }
    }
    expect_failure(&csv, &["singular", "--unweighted"]);
    let out = run(&["solve", "--input", "/nonexistent/borelink.csv"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read"));
}

/// Deterministic pseudo-normal noise (sum of 12 uniforms from an LCG).
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        let mut s = 0.0;
        for _ in 0..12 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += (self.0 >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    }
}

#[test]
fn sampled_stations_with_temperature_and_gravity_scaling() {
    // Truth in g, measurements in m/s²: --gravity scales the truths.
    let g = 9.80665;
    let mut p = TriadParams::constant(
        [
            [0.99, 0.02, -0.01],
            [-0.015, 1.02, 0.004],
            [0.01, -0.003, 0.98],
        ],
        [0.2, -0.15, 0.3],
    );
    p.b_per_c = [0.004, -0.002, 0.006];
    p.m_per_c[0][0] = 3e-4;
    p.ref_temp_c = 30.0;
    let dirs: [[f64; 3]; 6] = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    let mut noise = Noise(42);
    let mut csv =
        String::from("# synthetic\nstation,temp_c,truth_x,truth_y,truth_z,meas_x,meas_y,meas_z\n");
    for temp in [15.0, 30.0, 45.0] {
        for (d, dir) in dirs.iter().enumerate() {
            let t = [dir[0] * g, dir[1] * g, dir[2] * g];
            let m = p.predict(t, temp);
            for _ in 0..30 {
                csv.push_str(&format!(
                    "d{d}@{temp},{temp},{},{},{},{},{},{}\n",
                    dir[0],
                    dir[1],
                    dir[2],
                    m[0] + 0.01 * noise.next(),
                    m[1] + 0.01 * noise.next(),
                    m[2] + 0.01 * noise.next()
                ));
            }
        }
    }
    let dir = tmpdir();
    let input = dir.join("temp.csv");
    std::fs::write(&input, csv).unwrap();
    let out_toml = dir.join("accel.toml");
    let v = solve_json(
        &input,
        &[
            "--gravity",
            "9.80665",
            "--output",
            out_toml.to_str().unwrap(),
        ],
    );
    assert_eq!(v["weighted"], true);
    assert_eq!(v["temperature_fitted"], true);
    assert_eq!(v["n_params"], 24);
    assert_eq!(v["stations"].as_array().unwrap().len(), 18);
    assert_eq!(v["stations"][0]["n"], 30);
    assert!((v["ref_temp_c"].as_f64().unwrap() - 30.0).abs() < 1e-9);
    let m = mat(&v["m"]);
    let bt = vec3(&v["b_per_c"]);
    let mt = mat(&v["m_per_c"]);
    for i in 0..3 {
        assert!((bt[i] - p.b_per_c[i]).abs() < 5e-4, "bt {bt:?}");
        for j in 0..3 {
            assert!((m[i][j] - p.m[i][j]).abs() < 2e-3, "m {m:?}");
        }
    }
    assert!((mt[0][0] - 3e-4).abs() < 1e-4, "{mt:?}");
    let file = ParamFile::from_toml_str(&std::fs::read_to_string(&out_toml).unwrap()).unwrap();
    assert_close(&file.m_per_c, &mt);
    assert_eq!(file.ref_temp_c, v["ref_temp_c"].as_f64().unwrap());
    // Without --gravity the fitted M absorbs g.
    let v1 = solve_json(&input, &["--no-temperature"]);
    assert_eq!(v1["temperature_fitted"], false);
    assert!((mat(&v1["m"])[0][0] / g - 0.99).abs() < 0.01);
    std::fs::remove_dir_all(&dir).ok();
}

/// `R(δ)·t` (Rodrigues), δ a rotation vector in radians.
fn rotate(delta: [f64; 3], t: [f64; 3]) -> [f64; 3] {
    let th = (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt();
    if th == 0.0 {
        return t;
    }
    let k = delta.map(|d| d / th);
    let kxt = [
        k[1] * t[2] - k[2] * t[1],
        k[2] * t[0] - k[0] * t[2],
        k[0] * t[1] - k[1] * t[0],
    ];
    let kt = k[0] * t[0] + k[1] * t[1] + k[2] * t[2];
    let (s, c) = th.sin_cos();
    [0, 1, 2].map(|i| t[i] * c + kxt[i] * s + k[i] * kt * (1.0 - c))
}

#[test]
fn refine_orientation_estimates_each_stations_tilt_error() {
    // Twelve stations (±axes and six 45° tilts) whose poses are off by known rotations of
    // up to ~0.7°, perpendicular to gravity; 100 samples of 0.01 m/s² noise each.
    let g = 9.80665;
    let p = TriadParams::constant(
        [
            [0.99, 0.02, -0.01],
            [-0.015, 1.02, 0.004],
            [0.01, -0.003, 0.98],
        ],
        [0.2, -0.15, 0.3],
    );
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let dirs: [[f64; 3]; 12] = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [h, h, 0.0],
        [-h, -h, 0.0],
        [0.0, h, h],
        [0.0, -h, -h],
        [h, 0.0, -h],
        [-h, 0.0, h],
    ];
    let mut noise = Noise(7);
    let mut truths_delta = Vec::new();
    let mut csv = String::from("station,truth_x,truth_y,truth_z,meas_x,meas_y,meas_z\r\n");
    for (d, dir) in dirs.iter().enumerate() {
        // A rotation vector of 0.3–0.7° perpendicular to the direction.
        let v = [noise.next(), noise.next(), noise.next()];
        let dot = v[0] * dir[0] + v[1] * dir[1] + v[2] * dir[2];
        let perp = [0, 1, 2].map(|i| v[i] - dot * dir[i]);
        let n = (perp[0] * perp[0] + perp[1] * perp[1] + perp[2] * perp[2]).sqrt();
        let ang = (0.3 + 0.4 * (d as f64 / 11.0)).to_radians();
        let delta = perp.map(|x| x / n * ang);
        truths_delta.push(delta.map(f64::to_degrees));
        let actual = rotate(delta, dir.map(|x| x * g));
        let m = p.predict(actual, 25.0);
        for _ in 0..100 {
            csv.push_str(&format!(
                "s{d},{},{},{},{},{},{}\r\n",
                dir[0] * g,
                dir[1] * g,
                dir[2] * g,
                m[0] + 0.01 * noise.next(),
                m[1] + 0.01 * noise.next(),
                m[2] + 0.01 * noise.next()
            ));
        }
    }
    let dir = tmpdir();
    let input = dir.join("tilted.csv");
    std::fs::write(&input, csv).unwrap();

    // Truths taken as exact: a poor fit, its errors scaled and said so.
    let v = solve_json(&input, &[]);
    assert_eq!(v["weighted"], true);
    assert_eq!(v["orientation_refined"], false);
    let scale = v["std_scale"].as_f64().expect("scaled errors");
    let red = v["reduced_chi2"].as_f64().unwrap();
    assert!(
        red > 100.0 && (scale - red.sqrt()).abs() < 1e-9 * scale,
        "{red} {scale}"
    );
    assert!(v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w.as_str().unwrap().contains("scaled by")));
    let text = String::from_utf8_lossy(&run(&["solve", "--input", input.to_str().unwrap()]).stdout)
        .into_owned();
    assert!(
        text.contains("note: poor fit: the standard errors above are scaled"),
        "{text}"
    );

    // Refined: each station's rotation is recovered within its reported error.
    let v = solve_json(&input, &["--refine-orientation"]);
    assert_eq!(v["orientation_refined"], true);
    assert_eq!(v["orientation_prior_deg"], 0.5);
    assert_eq!(v["std_scale"], Value::Null, "{}", v["reduced_chi2"]);
    let red = v["reduced_chi2"].as_f64().unwrap();
    assert!(red < 3.0, "{red}");
    // The common rotation only the prior fixes is named as such.
    let pairs = v["correlated"].as_array().unwrap();
    assert!(
        pairs.iter().any(|c| c["a"] == "M_xy"
            && c["b"] == "M_yx"
            && c["advice"]
                .as_str()
                .unwrap()
                .contains("rotation common to all stations")),
        "{pairs:?}"
    );
    for (k, st) in v["stations"].as_array().unwrap().iter().enumerate() {
        let est = vec3(&st["orientation_errors_deg"]);
        let sd = st["orientation_std_deg"].as_f64().unwrap();
        assert!(sd > 0.0 && sd <= 0.5, "{sd}");
        assert!(st["orientation_identifiable"].is_boolean());
        let tru = truths_delta[k];
        for i in 0..3 {
            assert!(
                (est[i] - tru[i]).abs() <= 4.0 * sd,
                "station {k}: {est:?} vs {tru:?} ± {sd}"
            );
        }
        // Perpendicular to the nominal gravity direction.
        let d = dirs[k];
        assert!((est[0] * d[0] + est[1] * d[1] + est[2] * d[2]).abs() < 1e-9);
    }
    let m = mat(&v["m"]);
    let m_std = mat(&v["m_std"]);
    let b = vec3(&v["b"]);
    let b_std = vec3(&v["b_std"]);
    for i in 0..3 {
        assert!((b[i] - p.b[i]).abs() < 4.0 * b_std[i], "{b:?} ± {b_std:?}");
        for j in 0..3 {
            assert!((m[i][j] - p.m[i][j]).abs() < 4.0 * m_std[i][j], "{m:?}");
        }
    }
    // Another prior, and the readable report's table.
    let v = solve_json(&input, &["--refine-orientation=1.5"]);
    assert_eq!(v["orientation_prior_deg"], 1.5);
    let out = run(&[
        "solve",
        "--input",
        input.to_str().unwrap(),
        "--refine-orientation",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("orientation errors (rotation of each truth direction"),
        "{text}"
    );
    assert!(text.contains("s11"), "{text}");

    // Refused: a prior out of range, a gyroscope.
    for (args, needle) in [
        (vec!["--refine-orientation=0"], "(0, 10]"),
        (vec!["--refine-orientation=11"], "(0, 10]"),
        (
            vec!["--refine-orientation", "--triad", "gyro"],
            "accelerometer",
        ),
    ] {
        let mut a = vec!["solve", "--input", input.to_str().unwrap()];
        a.extend(args);
        let out = run(&a);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{err}");
    }
}

#[test]
fn windows_line_endings_name_the_editors_line() {
    let dir = tmpdir();
    let input = dir.join("excel.csv");
    std::fs::write(
        &input,
        "# exported\r\ntruth_x,truth_y,truth_z,meas_x,meas_y,meas_z\r\n0,0,1,0,0,1\r\n\
         0,0,1,0,x,1\r\n",
    )
    .unwrap();
    let out = run(&["solve", "--input", input.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 4, column 'meas_y'"), "{err}");
}
