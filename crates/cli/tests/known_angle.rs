//! `borelink solve --triad gyro` on known-angle time series (issue 12 item 3), through the
//! real binary: a synthetic gyroscope with known `M`, `b` and white noise, sampled at
//! 100 Hz, turned ±360° about each axis at a mean 90 °/s (a smooth rate profile, each sample
//! the mean rate over its interval as a sensor's filter gives), plus two static stations.
//!
//! Over a seeded Monte Carlo the normalized errors `(θ̂ − θ)/σ̂` of `M` and `b` have an RMS
//! near 1 and about 95 % lie within 2σ; the JSON, the text report, the parameter file and
//! the refusals (bad rows named by line, turns about two axes only) are checked. The seed
//! is printed in every assertion message; set `BORELINK_MC_SEED` to replay.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use borelink_calib::ParamFile;
use serde_json::Value;

/// Sensors in the Monte Carlo (each one run of the binary).
const TRIALS: u64 = if cfg!(debug_assertions) { 10 } else { 40 };
const HZ: f64 = 100.0;

fn seed() -> u64 {
    std::env::var("BORELINK_MC_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x6a1e_0360)
}

/// splitmix64 with Box–Muller: no dev-dependency, reproducible from the seed.
struct Rng(u64);

impl Rng {
    fn u(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (a, b) = (self.u(), self.u());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }
}

struct Sensor {
    m: [[f64; 3]; 3],
    b: [f64; 3],
    sigma: f64,
}

fn random_sensor(rng: &mut Rng) -> Sensor {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i == j { 1.0 } else { 0.0 } + 0.02 * rng.gauss();
        }
    }
    Sensor {
        m,
        b: [0.5 * rng.gauss(), 0.5 * rng.gauss(), 0.5 * rng.gauss()],
        sigma: 0.02 + 0.08 * rng.u(),
    }
}

/// One station's rows: `lead` s still, the turn through `angle` over `dur` s (raised-cosine
/// rate), `lead` s still; `t0` is its first time.
fn station_rows(
    out: &mut String,
    label: &str,
    s: &Sensor,
    angle: [f64; 3],
    dur: f64,
    lead: f64,
    t0: f64,
    rng: &mut Rng,
) -> f64 {
    let n = ((2.0 * lead + dur) * HZ).round() as usize + 1;
    let dt = 1.0 / HZ;
    let frac = |t: f64| {
        if dur == 0.0 {
            return 0.0;
        }
        let u = ((t - lead) / dur).clamp(0.0, 1.0);
        u - (2.0 * std::f64::consts::PI * u).sin() / (2.0 * std::f64::consts::PI)
    };
    for i in 0..n {
        let t = i as f64 * dt;
        let df = if i == 0 { 0.0 } else { frac(t) - frac(t - dt) };
        let rate = angle.map(|a| a * df / dt);
        let mut y = [0.0; 3];
        for k in 0..3 {
            y[k] = s.b[k] + s.sigma * rng.gauss();
            for j in 0..3 {
                y[k] += s.m[k][j] * rate[j];
            }
        }
        writeln!(
            out,
            "{label},{:.4},{:.6},{:.6},{:.6},{},{},{}",
            t0 + t,
            y[0],
            y[1],
            y[2],
            angle[0],
            angle[1],
            angle[2]
        )
        .unwrap();
    }
    t0 + (n as f64) * dt
}

/// The full set: two static stations of 10 s, then ±360° about x, y, z at 90 °/s mean.
fn series(s: &Sensor, rng: &mut Rng) -> String {
    let mut out = String::from(
        "# synthetic known-angle gyro\nstation,t,meas_x,meas_y,meas_z,angle_x,angle_y,angle_z\n",
    );
    let mut t = 0.0;
    t = station_rows(&mut out, "still_a", s, [0.0; 3], 0.0, 5.0, t, rng);
    for (k, name) in ["x", "y", "z"].iter().enumerate() {
        for sign in [1.0, -1.0] {
            let mut a = [0.0; 3];
            a[k] = 360.0 * sign;
            let label = format!("{}{name}", if sign > 0.0 { "+" } else { "-" });
            t = station_rows(&mut out, &label, s, a, 4.0, 0.5, t, rng);
        }
    }
    station_rows(&mut out, "still_b", s, [0.0; 3], 0.0, 5.0, t, rng);
    out
}

fn tmpdir() -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "borelink-known-angle-test-{}-{}",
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

fn solve(path: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "solve",
        "--triad",
        "gyro",
        "--input",
        path.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn m_and_b_lie_within_their_reported_errors_across_sensors() {
    let seed = seed();
    let dir = tmpdir();
    let mut z = Vec::new();
    let mut chi = Vec::new();
    for trial in 0..TRIALS {
        let mut rng = Rng(seed ^ trial.wrapping_mul(0x1000_0001));
        let s = random_sensor(&mut rng);
        let path = dir.join(format!("series-{trial}.csv"));
        std::fs::write(&path, series(&s, &mut rng)).unwrap();
        let out = solve(&path, &["--json"]);
        assert!(
            out.status.success(),
            "seed {seed} trial {trial}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["known_angle"], true, "seed {seed}");
        assert_eq!(v["weighted"], true, "seed {seed}: {}", v["warnings"]);
        assert_eq!(v["stations"].as_array().unwrap().len(), 8, "seed {seed}");
        assert_eq!(v["rows"], 1001 * 2 + 6 * 501, "seed {seed}");
        let w = v["warnings"].as_array().unwrap();
        assert!(
            w.iter().all(|w| !w.as_str().unwrap().contains("one way")),
            "seed {seed}: {w:?}"
        );
        chi.push(f(&v["reduced_chi2"]));
        for i in 0..3 {
            z.push((f(&v["b"][i]) - s.b[i]) / f(&v["b_std"][i]));
            for j in 0..3 {
                z.push((f(&v["m"][i][j]) - s.m[i][j]) / f(&v["m_std"][i][j]));
            }
        }
        // The angle residuals: a few hundredths of a degree for σ ≤ 0.1 °/s.
        for st in v["stations"].as_array().unwrap() {
            for k in 0..3 {
                let r = f(&st["residual_deg"][k]);
                assert!(r.abs() < 0.5, "seed {seed} trial {trial}: {st}");
            }
        }
    }
    let rms = (z.iter().map(|x| x * x).sum::<f64>() / z.len() as f64).sqrt();
    let within = z.iter().filter(|x| x.abs() <= 2.0).count() as f64 / z.len() as f64;
    let mean_chi = chi.iter().sum::<f64>() / chi.len() as f64;
    eprintln!(
        "seed {seed}: normalized RMS {rms:.3}, {:.1} % within 2σ, mean χ²/dof {mean_chi:.3}",
        100.0 * within
    );
    assert!(
        (0.8..1.2).contains(&rms),
        "seed {seed}: normalized RMS {rms}"
    );
    assert!(within > 0.90, "seed {seed}: {within} within 2σ");
    assert!(
        (0.7..1.3).contains(&mean_chi),
        "seed {seed}: mean χ²/dof {mean_chi}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn text_report_and_parameter_file() {
    let seed = seed();
    let dir = tmpdir();
    let mut rng = Rng(seed);
    let s = random_sensor(&mut rng);
    let path = dir.join("series.csv");
    std::fs::write(&path, series(&s, &mut rng)).unwrap();
    let toml = dir.join("gyro.toml");
    let out = solve(&path, &["--output", toml.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("8 stations from"), "{text}");
    assert!(text.contains("known-angle stations"), "{text}");
    assert!(text.contains("+x") && text.contains("still_b"), "{text}");
    assert!(text.contains("parameter set written to"), "{text}");
    let file = ParamFile::from_toml_str(&std::fs::read_to_string(&toml).unwrap()).unwrap();
    assert_eq!(file.triad, Some(borelink_calib::Triad::Gyro));
    for i in 0..3 {
        assert!(
            (file.b[i] - s.b[i]).abs() < 0.05,
            "seed {seed}: {:?} vs {:?}",
            file.b,
            s.b
        );
        for j in 0..3 {
            assert!((file.m[i][j] - s.m[i][j]).abs() < 0.005, "seed {seed}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_is_refused_by_line_and_nothing_is_written() {
    let dir = tmpdir();
    let toml = dir.join("never.toml");
    let check = |body: &str, want: &[&str]| {
        let path = dir.join("bad.csv");
        std::fs::write(&path, body).unwrap();
        let out = solve(&path, &["--output", toml.to_str().unwrap()]);
        assert!(!out.status.success(), "{body}");
        let e = String::from_utf8_lossy(&out.stderr);
        for w in want {
            assert!(e.contains(w), "{body:?}: {e}");
        }
        assert!(!toml.exists());
    };
    let head = "station,t,meas_x,meas_y,meas_z,angle_x,angle_y,angle_z\n";
    check(
        &format!("{head}s,0,0,0,0,0,0,0\ns,0.01,0,zz,0,0,0,0\n"),
        &["line 3", "'meas_y'", "zz"],
    );
    check(
        &format!(
            "{head}s,0,0,0,0,0,0,0\ns,0.01,0,0,0,0,0,0\r\nx,1,0,0,0,90,0,0\nx,1,0,0,0,90,0,0\n"
        ),
        &["line 5", "not after"],
    );
    check(&format!("{head}s,0,0,0,0,0,0\n"), &["line 2", "expected 8"]);
    // Turns about x and y only: M's z column is never excited.
    let mut rng = Rng(1);
    let sensor = random_sensor(&mut rng);
    let mut body = String::from(head);
    let mut t = 0.0;
    t = station_rows(&mut body, "still", &sensor, [0.0; 3], 0.0, 2.0, t, &mut rng);
    for (i, a) in [
        [360.0, 0.0, 0.0],
        [-360.0, 0.0, 0.0],
        [0.0, 360.0, 0.0],
        [0.0, -360.0, 0.0],
    ]
    .into_iter()
    .enumerate()
    {
        t = station_rows(
            &mut body,
            &format!("turn{i}"),
            &sensor,
            a,
            4.0,
            0.5,
            t,
            &mut rng,
        );
    }
    check(
        &body,
        &[
            "cannot solve",
            "span only 2",
            "turn about each of x, y and z",
        ],
    );
    // Accelerometer triad and --gravity do not apply.
    let path = dir.join("ok.csv");
    std::fs::write(&path, series(&sensor, &mut rng)).unwrap();
    let out = run(&[
        "solve",
        "--triad",
        "accel",
        "--input",
        path.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--triad gyro"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn turns_one_way_only_are_warned_about() {
    let dir = tmpdir();
    let mut rng = Rng(seed() ^ 0x55);
    let s = random_sensor(&mut rng);
    let mut body = String::from("station,t,meas_x,meas_y,meas_z,angle_x,angle_y,angle_z\n");
    let mut t = 0.0;
    t = station_rows(&mut body, "still", &s, [0.0; 3], 0.0, 5.0, t, &mut rng);
    for (k, n) in ["x", "y", "z"].iter().enumerate() {
        let mut a = [0.0; 3];
        a[k] = 360.0;
        t = station_rows(&mut body, n, &s, a, 4.0, 0.5, t, &mut rng);
        // Twice, for degrees of freedom.
        a[k] = 720.0;
        t = station_rows(&mut body, &format!("{n}2"), &s, a, 8.0, 0.5, t, &mut rng);
    }
    let path = dir.join("oneway.csv");
    std::fs::write(&path, &body).unwrap();
    let out = solve(&path, &["--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let w: Vec<&str> = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    assert!(
        w.iter()
            .any(|w| w.contains("axis x is turned one way only")),
        "{w:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
