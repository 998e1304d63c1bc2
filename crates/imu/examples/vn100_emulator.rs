//! A VN-100 emulator: writes the simulated sensor's samples as `$VNIMU` lines to a serial
//! port (or a pty, e.g. one end of `socat pty,raw,echo=0,link=/tmp/vn pty,raw,echo=0,link=/tmp/node`),
//! so a node with `kind = "vectornav"` can be demonstrated without the device.
//!
//! ```text
//! cargo run -p borelink-imu --example vn100_emulator -- PORT [BAUD] [RATE_HZ] [SEED]
//! ```
//! The magnetometer reads a fixed field and the pressure a fixed 101.325 kPa.

use std::io::Write;
use std::time::{Duration, Instant};

use borelink_imu::vectornav::format_vnimu;
use borelink_imu::{SimulatedConfig, SimulatedImu, VnImu};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(port) = args.first() else {
        eprintln!("usage: vn100_emulator PORT [BAUD] [RATE_HZ] [SEED]");
        std::process::exit(2);
    };
    let num = |i: usize, default: f64| -> f64 {
        args.get(i).map_or(default, |s| {
            s.parse().unwrap_or_else(|_| {
                eprintln!("not a number: {s}");
                std::process::exit(2)
            })
        })
    };
    let baud = num(1, 115_200.0) as u32;
    let cfg = SimulatedConfig {
        rate_hz: num(2, 50.0),
        seed: num(3, 1.0) as u64,
        ..Default::default()
    };
    let mut imu = match SimulatedImu::new(&cfg) {
        Ok(i) => i,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2)
        }
    };
    let mut out = match tokio_serial::new(port, baud).open() {
        Ok(p) => p,
        Err(e) => {
            eprintln!("cannot open {port}: {e}");
            std::process::exit(1)
        }
    };
    eprintln!("emulating a VN-100 on {port} at {} Hz", cfg.rate_hz);
    let start = Instant::now();
    loop {
        let s = imu.next_sample();
        let line = format_vnimu(&VnImu {
            mag_gauss: [0.21, -0.02, 0.43],
            accel: s.accel,
            gyro_deg_s: s.gyro,
            temp_c: s.temp_c,
            pressure_kpa: 101.325,
        });
        if let Err(e) = out.write_all(line.as_bytes()) {
            eprintln!("write: {e}");
            std::process::exit(1);
        }
        let due = start + Duration::from_secs_f64(imu.next_time());
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
    }
}
