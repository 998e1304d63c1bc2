//! Integration tests of the simulated sensor: determinism, the forward model recovered from
//! captured means, noise level, temperature terms and the config TOML as a daemon embeds it.

use borelink_imu::config::TriadModel;
use borelink_imu::{
    Pose, Rotation, SensorConfig, SimulatedConfig, SimulatedImu, TemperatureProfile,
};

fn mean(xs: &[[f64; 3]]) -> [f64; 3] {
    let n = xs.len() as f64;
    [0, 1, 2].map(|i| xs.iter().map(|x| x[i]).sum::<f64>() / n)
}

fn quiet_walk(mut cfg: SimulatedConfig) -> SimulatedConfig {
    cfg.accel.bias_walk = Some(0.0);
    cfg.gyro.bias_walk = Some(0.0);
    cfg
}

#[test]
fn same_seed_same_samples_other_seed_differs() {
    let cfg = SimulatedConfig::default();
    let a = SimulatedImu::new(&cfg).unwrap().samples(200);
    let b = SimulatedImu::new(&cfg).unwrap().samples(200);
    assert_eq!(a, b);
    let c = SimulatedImu::new(&SimulatedConfig { seed: 2, ..cfg })
        .unwrap()
        .samples(200);
    assert_ne!(a, c);
    assert!((a[199].t - 199.0 / 20.0).abs() < 1e-12);
}

#[test]
fn capture_mean_matches_forward_model_at_each_pose() {
    let cfg = quiet_walk(SimulatedConfig {
        rate_hz: 100.0,
        ..Default::default()
    });
    let mut imu = SimulatedImu::new(&cfg).unwrap();
    let (sa, _) = imu.noise_rms();
    // 300 µg/√Hz at 100 Hz: 300e-6 g · √50.
    assert!((sa - 300e-6 * 9.80665 * 50f64.sqrt()).abs() < 1e-12);
    for (p, r) in [
        (0.0, 0.0),
        (10.0, -10.0),
        (-45.0, 30.0),
        (90.0, 0.0),
        (0.0, 180.0),
    ] {
        imu.set_pose(Pose::new(p, r));
        let truth = imu.truth();
        let g = Pose::new(p, r).gravity_direction().map(|d| d * 9.80665);
        assert_eq!(truth.accel, g);
        let (want, _) = imu.expected(&truth);
        let s = imu.samples(4000);
        let m = mean(&s.iter().map(|s| s.accel).collect::<Vec<_>>());
        // Standard error of the mean ≈ sa/√4000 ≈ 3.7e-4; allow 5σ.
        for i in 0..3 {
            assert!(
                (m[i] - want[i]).abs() < 2e-3,
                "pose ({p},{r}) axis {i}: {} vs {}",
                m[i],
                want[i]
            );
        }
        // The measurement really differs from the truth by the configured error model.
        let d = TriadModel::default_accel();
        let z = d.m[2][0] * g[0] + d.m[2][1] * g[1] + d.m[2][2] * g[2] + d.b[2];
        assert!((want[2] - z).abs() < 1e-12);
    }
}

#[test]
fn noise_rms_and_gyro_on_turntable() {
    let cfg = quiet_walk(SimulatedConfig {
        rate_hz: 50.0,
        seed: 7,
        ..Default::default()
    });
    let mut imu = SimulatedImu::new(&cfg).unwrap();
    imu.set_rotation(Some(Rotation {
        axis: [0.0, 0.0, 1.0],
        rate_deg_s: 60.0,
    }))
    .unwrap();
    let (_, sg) = imu.noise_rms();
    let (_, want) = imu.expected(&imu.truth());
    let s = imu.samples(5000);
    let gz: Vec<f64> = s.iter().map(|s| s.gyro[2]).collect();
    let m = gz.iter().sum::<f64>() / gz.len() as f64;
    let sd = (gz.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (gz.len() - 1) as f64).sqrt();
    assert!(
        (m - want[2]).abs() < 5.0 * sg / (5000f64).sqrt(),
        "{m} vs {}",
        want[2]
    );
    assert!((sd / sg - 1.0).abs() < 0.05, "sd {sd} vs rms {sg}");
    // Vertical axis: gravity stays on z.
    assert!((imu.truth().accel[2] - 9.80665).abs() < 1e-9);
}

#[test]
fn temperature_terms_shift_bias_and_scale() {
    let mut cfg = quiet_walk(SimulatedConfig::default());
    cfg.accel.noise_density = Some(0.0);
    cfg.gyro.noise_density = Some(0.0);
    cfg.temp_noise_c = 0.0;
    cfg.temperature = TemperatureProfile::Ramp {
        start_c: 25.0,
        rate_c_per_min: 60.0,
        end_c: 45.0,
    };
    let mut imu = SimulatedImu::new(&cfg).unwrap();
    let first = imu.next_sample();
    // 20 s later (400 samples at 20 Hz) the ramp has reached 45 °C.
    let later = imu.samples(400).pop().unwrap();
    assert_eq!(first.temp_c, 25.0);
    assert_eq!(later.temp_c, 45.0);
    let d = TriadModel::default_accel();
    let g = 9.80665;
    let dz = later.accel[2] - first.accel[2];
    let want = 20.0 * (d.bt[2] + d.mt[2][2] * g);
    assert!((dz - want).abs() < 1e-9, "{dz} vs {want}");
    imu.set_temperature(Some(25.0));
    let back = imu.next_sample();
    assert!((back.accel[2] - first.accel[2]).abs() < 1e-9);
}

#[test]
fn bias_walk_drifts_with_sqrt_time() {
    let mut cfg = SimulatedConfig {
        rate_hz: 100.0,
        ..Default::default()
    };
    cfg.gyro.noise_density = Some(0.0);
    cfg.gyro.bias_walk = Some(0.01);
    // Across many seeds the bias after 20 s has sd 0.01·√20 ≈ 0.045 deg/s.
    let mut sq = 0.0;
    let runs = 40;
    for seed in 0..runs {
        let mut imu = SimulatedImu::new(&SimulatedConfig {
            seed,
            ..cfg.clone()
        })
        .unwrap();
        let first = imu.next_sample().gyro[0];
        let last = imu.samples(2_000).pop().unwrap().gyro[0];
        sq += (last - first).powi(2);
    }
    let sd = (sq / runs as f64).sqrt();
    assert!(sd > 0.027 && sd < 0.063, "walk sd {sd}");
}

const DAEMON_TOML: &str = r#"
[[sensor]]
kind = "simulated"
rate_hz = 50
seed = 9
pose = { pitch_deg = 10, roll_deg = -10 }
[sensor.accel]
m = [[1.01, 0.0, 0.0], [0.0, 0.99, 0.0], [0.0, 0.0, 1.0]]
b = [0.1, -0.2, 0.3]
noise_density = 0.003
[sensor.gyro]
b = [0.5, 0.5, -0.5]
[sensor.temperature]
kind = "sine"
mean_c = 30
amplitude_c = 5
period_s = 600

[[sensor]]
kind = "vectornav"
port = "/dev/ttyUSB0"
"#;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Daemon {
    sensor: Vec<SensorConfig>,
}

#[test]
fn daemon_toml_embeds_sensor_configs() {
    let d: Daemon = toml::from_str(DAEMON_TOML).unwrap();
    assert_eq!(d.sensor.len(), 2);
    let SensorConfig::Simulated(sim) = &d.sensor[0] else {
        panic!("first is simulated")
    };
    sim.validate().unwrap();
    assert_eq!(sim.rate_hz, 50.0);
    assert_eq!(sim.accel_model().b, [0.1, -0.2, 0.3]);
    assert_eq!(sim.accel_model().bt, TriadModel::default_accel().bt);
    assert_eq!(sim.gyro_model().m, TriadModel::default_gyro().m);
    assert_eq!(sim.pose, Pose::new(10.0, -10.0));
    let SensorConfig::Vectornav(vn) = &d.sensor[1] else {
        panic!("second is vectornav")
    };
    assert_eq!((vn.port.as_str(), vn.baud), ("/dev/ttyUSB0", 115_200));
    d.sensor[1].validate().unwrap();
}

#[test]
fn unknown_keys_rejected() {
    for bad in [
        "[[sensor]]\nkind = \"simulated\"\nrate = 5\n",
        "[[sensor]]\nkind = \"simulated\"\n[sensor.accel]\nbias = [0,0,0]\n",
        "[[sensor]]\nkind = \"vectornav\"\nport = \"/dev/x\"\nspeed = 9600\n",
        "[[sensor]]\nkind = \"laser\"\n",
    ] {
        assert!(toml::from_str::<Daemon>(bad).is_err(), "accepted: {bad}");
    }
}
