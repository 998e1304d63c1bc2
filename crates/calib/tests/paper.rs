//! Reproduces the seed paper's published calibrations from its tables: (15) and (16) from
//! Tables IV and V, and the least-squares fit of Tables I/II against the published (13).

#![allow(clippy::needless_range_loop)]

use borelink_calib::{
    gravity_truth, solve, turntable_truth, Param, Rotation, SolveOptions, Station, Warning,
    STANDARD_GRAVITY,
};

/// Turntable table: rows = axis rotated, columns = sensor x,y,z output at c.w. and a-c.w.
fn turntable_stations(rows: [[f64; 6]; 3]) -> Vec<Station> {
    let mut out = Vec::new();
    for (axis, row) in rows.iter().enumerate() {
        let mut a = [0.0; 3];
        a[axis] = 1.0;
        for (dir, name, off) in [
            (Rotation::Clockwise, "c.w.", 0),
            (Rotation::Anticlockwise, "a-c.w.", 1),
        ] {
            let truth = turntable_truth(a, 200.0, dir).unwrap();
            let meas = [row[off], row[2 + off], row[4 + off]];
            out.push(Station::from_mean(
                format!("{} {}", ["x", "y", "z"][axis], name),
                truth,
                meas,
            ));
        }
    }
    out
}

const TABLE4: [[f64; 6]; 3] = [
    [-185.875, 185.741, 74.060, -74.429, 0.068, -0.353],
    [-72.021, 71.948, -186.627, 186.225, 0.156, 0.418],
    [-2.667, 2.601, 0.633, -1.004, 199.412, -199.75],
];
const TABLE5: [[f64; 6]; 3] = [
    [127.8232, -127.678, 154.0631, -154.038, 2.809, -2.849],
    [-154.261, 154.480, 126.568, -126.565, 0.930, -1.047],
    [-0.976, 1.120, -0.001, -0.013, 200.138, -200.338],
];

fn assert_printed(name: &str, m: [[f64; 3]; 3], b: [f64; 3], pm: [[f64; 3]; 3], pb: [f64; 3]) {
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (m[i][j] - pm[i][j]).abs() <= 0.0005 + 1e-9,
                "{name}: M[{i}][{j}] = {:.5}, printed {:.3}",
                m[i][j],
                pm[i][j]
            );
        }
        assert!(
            (b[i] - pb[i]).abs() <= 0.0005 + 1e-9,
            "{name}: b[{i}] = {:.5}, printed {:.3}",
            b[i],
            pb[i]
        );
    }
}

#[test]
fn table4_reproduces_equation_15() {
    let sol = solve(&turntable_stations(TABLE4), &SolveOptions::default()).unwrap();
    assert_printed(
        "(15)",
        sol.params.m,
        sol.params.b,
        [
            [-0.929, -0.360, -0.013],
            [0.371, -0.932, 0.004],
            [0.001, -0.001, 0.998],
        ],
        [-0.046, -0.190, -0.008],
    );
    assert_eq!(sol.dof, 6);
    assert!(sol.condition_number < 2.0, "{}", sol.condition_number);
}

#[test]
fn table5_reproduces_equation_16_with_the_mzx_sign_corrected() {
    let sol = solve(&turntable_stations(TABLE5), &SolveOptions::default()).unwrap();
    // (16) prints M_zx = -0.014; the data give +0.014 (misprint).
    assert!((sol.params.m[2][0] - 0.014).abs() <= 0.0005);
    assert_printed(
        "(16)",
        sol.params.m,
        sol.params.b,
        [
            [0.639, -0.772, -0.005],
            [0.770, 0.633, 0.000],
            [0.014, 0.005, 1.001],
        ],
        [0.085, 0.002, -0.059],
    );
}

/// Table I pitch/roll of hm_pos, pos_1..pos_8 (degrees).
const TABLE1: [(&str, f64, f64); 9] = [
    ("hm_pos", 0.0, 0.0),
    ("pos_1", -10.0, 0.0),
    ("pos_2", 10.0, 0.0),
    ("pos_3", 0.0, -10.0),
    ("pos_4", 0.0, 10.0),
    ("pos_5", -10.0, 0.0),
    ("pos_6", 10.0, 0.0),
    ("pos_7", 0.0, -10.0),
    ("pos_8", 0.0, 10.0),
];
/// Table II: vn_ax vn_ay vn_az (m/s²), mpu_ax mpu_ay mpu_az (g).
const TABLE2: [[f64; 6]; 9] = [
    [-0.245, 0.109, 10.276, -0.004, -0.003, 1.010],
    [0.400, 1.681, 10.131, 0.129, -0.115, 0.996],
    [-0.883, -1.466, 10.123, -0.137, 0.110, 0.997],
    [-1.811, 0.749, 10.081, 0.108, 0.129, 0.995],
    [1.333, -0.533, 10.175, -0.116, -0.136, 1.000],
    [0.368, 1.709, 10.126, 0.132, -0.113, 0.996],
    [-0.916, -1.436, 10.124, -0.133, 0.112, 0.996],
    [-1.848, 0.778, 10.070, 0.111, 0.132, 0.993],
    [1.296, -0.505, 10.179, -0.113, -0.133, 1.000],
];

fn table2_stations(mpu: bool, g: f64) -> Vec<Station> {
    TABLE1
        .iter()
        .zip(TABLE2.iter())
        .map(|((name, p, r), row)| {
            let meas = if mpu {
                [row[3], row[4], row[5]]
            } else {
                [row[0], row[1], row[2]]
            };
            Station::from_mean(*name, gravity_truth(*p, *r, g), meas)
        })
        .collect()
}

/// RMS residual of published parameters (truth in g) over Table II.
fn published_rms(stations: &[Station], g: f64, m: [[f64; 3]; 3], b: [f64; 3]) -> f64 {
    let mut ss = 0.0;
    for s in stations {
        for i in 0..3 {
            let mut pred = b[i];
            for j in 0..3 {
                pred += m[i][j] * s.truth[j] / g;
            }
            ss += (s.mean[i] - pred).powi(2);
        }
    }
    (ss / (3 * stations.len()) as f64).sqrt()
}

#[test]
fn table2_vectornav_fit_beats_published_13_and_warns() {
    let st = table2_stations(false, STANDARD_GRAVITY);
    let sol = solve(&st, &SolveOptions::default()).unwrap();
    let m13 = [
        [-3.820, 8.100, -1.465],
        [-9.005, -3.826, 0.966],
        [-0.012, 0.293, 9.625],
    ];
    let b13 = [1.188, -0.822, 0.644];
    let rms13 = published_rms(&st, STANDARD_GRAVITY, m13, b13);
    println!(
        "VN: fit rms {:.4} m/s², published (13) rms {:.4}, cond {:.1}, corr(b_z,M_zz) {:.4}",
        sol.residual_rms,
        rms13,
        sol.condition_number,
        sol.correlation(Param::Bias(2), Param::M(2, 2))
    );
    for w in &sol.warnings {
        println!("  warning: {w}");
    }
    println!("{:?}", sol.params);
    assert!(
        (sol.residual_rms - 0.012).abs() < 0.0015,
        "{}",
        sol.residual_rms
    );
    assert!((rms13 - 0.067).abs() < 0.0015, "{rms13}");
    assert!(
        (300.0..500.0).contains(&sol.condition_number),
        "{}",
        sol.condition_number
    );
    assert!(sol.correlation(Param::Bias(2), Param::M(2, 2)) < -0.99);
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::Correlated(p)
        if (p.a == "b_z" && p.b == "M_zz") || (p.a == "M_zz" && p.b == "b_z"))));
    assert!(sol
        .warnings
        .iter()
        .any(|w| matches!(w, Warning::IllConditioned { .. })));
}

#[test]
fn table2_mpu_fit_beats_published_14() {
    let st = table2_stations(true, 1.0);
    let sol = solve(&st, &SolveOptions::default()).unwrap();
    let m14 = [
        [-0.754, -0.658, 0.082],
        [0.658, -0.753, 0.010],
        [0.001, 0.016, 1.061],
    ];
    let b14 = [-0.076, -0.093, -0.052];
    let rms14 = published_rms(&st, 1.0, m14, b14);
    println!(
        "MPU: fit rms {:.5} g, published (14) rms {:.5} g, cond {:.1}",
        sol.residual_rms, rms14, sol.condition_number
    );
    assert!(sol.residual_rms < rms14);
    assert!((300.0..500.0).contains(&sol.condition_number));
}
