//! `borelink plot` and `borelink allan --plot` end to end: the real binary writes PNG and
//! SVG files of the shipped paper table corrected by its own solve, and of a generated
//! record; bad output names and unusable parameter files are refused.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_borelink"))
        .args(args)
        .output()
        .expect("run borelink")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn station_and_allan_plots_are_written_as_png_and_svg() {
    let dir = std::env::temp_dir().join(format!("borelink-plot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let table = repo().join("config/examples/table4-vn100-gyro.csv");
    let table = table.to_str().unwrap();
    let params = dir.join("gyro.toml");
    ok(&run(&[
        "solve",
        "--input",
        table,
        "--output",
        params.to_str().unwrap(),
    ]));
    let p = params.to_str().unwrap();
    for (kind, file) in [("stations", "st.png"), ("residuals", "res.svg")] {
        let out = dir.join(file);
        ok(&run(&[
            "plot",
            kind,
            "--input",
            table,
            "--params",
            p,
            "--out",
            out.to_str().unwrap(),
        ]));
        let bytes = std::fs::read(&out).unwrap();
        if file.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{file}");
            assert!(bytes.len() > 10_000, "{file}: {} bytes", bytes.len());
        } else {
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.starts_with("<svg"), "{file}");
            // Text is drawn with the embedded font: the captions and station labels are there.
            assert!(
                text.contains("z axis residual") && text.contains("x c.w."),
                "{file}"
            );
        }
    }

    // A record for the Allan plot: white noise on two axes, 20 000 rows at 100 Hz.
    let series = dir.join("series.csv");
    let mut csv = String::from("t,gx,gy\n");
    let mut s = 1u64;
    for i in 0..20_000u32 {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let a = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let b = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        csv.push_str(&format!("{},{a},{b}\n", f64::from(i) / 100.0));
    }
    std::fs::write(&series, csv).unwrap();
    let svg = dir.join("allan.svg");
    ok(&run(&[
        "plot",
        "allan",
        "--input",
        series.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("averaging time") && text.contains("gy"));
    let png = dir.join("allan.png");
    ok(&run(&[
        "allan",
        "--input",
        series.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]));
    assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");

    // Refusals: an unknown extension, a parameter file that is not one.
    let out = run(&[
        "plot",
        "allan",
        "--input",
        series.to_str().unwrap(),
        "--out",
        "x.jpg",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".png or .svg"));
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "format = \"nope\"\n").unwrap();
    let out = run(&[
        "plot",
        "stations",
        "--input",
        table,
        "--params",
        bad.to_str().unwrap(),
        "--out",
        dir.join("never.png").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(!dir.join("never.png").exists());
    std::fs::remove_dir_all(&dir).ok();
}
