//! `borelink allan` end to end: the real binary on a generated gyroscope record with known
//! white noise and rate random walk; the JSON terms, the Kalibr file and the error paths.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("borelink-allan-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(args)
        .output()
        .expect("run borelink")
}

/// Deterministic standard normal draws (Box–Muller over a 64-bit LCG).
struct Gauss(u64);
impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn next(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[test]
fn a_gyro_record_gives_its_noise_density_and_random_walk() {
    // One hour at 50 Hz: white density N, rate random walk K (crossover √3 N/K ≈ 17 s,
    // so the record shows both slopes).
    let (n, k, rate): (f64, f64, f64) = (1e-3, 1e-4, 50.0);
    let tau0 = 1.0 / rate;
    let dir = tmpdir("gyro");
    let input = dir.join("gyro.csv");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&input).unwrap());
    writeln!(f, "t,gx,gy,gz,temp_c").unwrap();
    let mut g = Gauss(7);
    let mut bias = [0.0f64; 3];
    for i in 0..180_000u32 {
        let mut row = [0.0f64; 3];
        for a in 0..3 {
            bias[a] += k * tau0.sqrt() * g.next();
            row[a] = bias[a] + n / tau0.sqrt() * g.next();
        }
        writeln!(
            f,
            "{:.3},{:.8},{:.8},{:.8},25.0",
            f64::from(i) * tau0,
            row[0],
            row[1],
            row[2]
        )
        .unwrap();
    }
    drop(f);
    let yaml = dir.join("imu.yaml");
    let out = run(&[
        "allan",
        "--input",
        input.to_str().unwrap(),
        "--json",
        "--kalibr",
        yaml.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["rows"], 180_000);
    assert!((v["rate_hz"].as_f64().unwrap() - rate).abs() < 1e-6);
    for axis in ["gx", "gy", "gz"] {
        let a = &v["axes"][axis];
        let wn = a["white_density"].as_f64().unwrap();
        assert!((wn / n - 1.0).abs() < 0.1, "{axis}: N {wn}");
        let rw = a["random_walk"].as_f64().expect("random walk resolved");
        assert!((rw / k - 1.0).abs() < 0.5, "{axis}: K {rw}");
    }
    let kn = v["kalibr"]["gyroscope_noise_density"].as_f64().unwrap();
    assert!((kn / n - 1.0).abs() < 0.1);
    assert!(v["kalibr"]["accelerometer_noise_density"].is_null());
    let text = std::fs::read_to_string(&yaml).unwrap();
    assert!(text.contains("gyroscope_noise_density: "), "{text}");
    assert!(text.contains("gyroscope_random_walk: "), "{text}");
    assert!(text.contains("# accelerometer_noise_density: not resolved"));
    assert!(text.contains("rostopic: /imu0") && text.contains("update_rate: 50.000"));

    // The readable report names the same terms.
    let out = run(&["allan", "--input", input.to_str().unwrap()]);
    assert!(out.status.success());
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(report.contains("gyroscope_random_walk") && report.contains("gz"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_fails_with_the_line_or_the_missing_rate() {
    let dir = tmpdir("bad");
    let no_t = dir.join("no_t.csv");
    std::fs::write(&no_t, "ax,ay\n1,2\n3,4\n").unwrap();
    let out = run(&["allan", "--input", no_t.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--rate"));
    let out = run(&["allan", "--input", no_t.to_str().unwrap(), "--rate", "100"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "t,gz\r\n0,1\r\n0.01,x\r\n").unwrap();
    let out = run(&["allan", "--input", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3, column 'gz'"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
