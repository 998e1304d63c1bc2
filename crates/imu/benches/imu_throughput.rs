//! IMU benchmarks (a bench binary that prints figures): simulated samples/s and VN-100
//! `$VNIMU` lines/s through the streaming parser.
//!
//! `cargo bench -p borelink-imu --bench imu_throughput`

use std::time::Instant;

use borelink_imu::vectornav::{format_vnimu, VnParser};
use borelink_imu::{SimulatedConfig, SimulatedImu};

fn main() {
    let quick = !std::env::args().any(|a| a == "--bench");
    let k = if quick { 100 } else { 1 };

    let mut imu = SimulatedImu::new(&SimulatedConfig::default()).unwrap();
    let n = 2_000_000 / k;
    let t = Instant::now();
    let mut acc = 0.0;
    for _ in 0..n {
        acc += imu.next_sample().accel[2];
    }
    std::hint::black_box(acc);
    let s = t.elapsed().as_secs_f64();
    println!(
        "simulated IMU samples                {:>12.0} /s  ({n} in {s:.3} s)",
        n as f64 / s
    );

    let mut text = String::new();
    for _ in 0..1000 {
        text.push_str(&format_vnimu(&borelink_imu::VnImu {
            mag_gauss: [0.1, -0.2, 0.3],
            accel: [0.123, -9.806, 1.5],
            gyro_deg_s: [1.0, -2.0, 30.0],
            temp_c: 31.2,
            pressure_kpa: 101.325,
        }));
    }
    let rounds = 1000 / k;
    let mut p = VnParser::new();
    let mut out = Vec::with_capacity(1000);
    let t = Instant::now();
    for _ in 0..rounds {
        p.feed(text.as_bytes(), &mut out);
        assert_eq!(out.len(), 1000);
        out.clear();
    }
    let s = t.elapsed().as_secs_f64();
    let lines = rounds * 1000;
    println!(
        "VnParser $VNIMU lines                {:>12.0} /s  {:>6.1} MB/s ({lines} in {s:.3} s)",
        lines as f64 / s,
        (rounds * text.len()) as f64 / s / 1e6
    );
}
