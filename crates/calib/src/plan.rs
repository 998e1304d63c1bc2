//! Calibration plans: which stations to capture for one triad, how to capture them
//! (samples, settle time, stillness thresholds, timeouts, temperature set points), what each
//! station's truth is, what the rig must be told for it, and the check a plan passes before
//! any capture starts.
//!
//! The types are `no_std` (+ alloc); the TOML parser ([`Plan::from_toml_str`], [`Plan::load`])
//! needs the `std` feature. Format and shipped plans: `docs/calibration.md`, section "Plans".
//!
//! Conventions:
//! - tilt stations use [`gravity_truth`]'s convention (seed paper Table I); yaw turns about
//!   gravity and does not change the accelerometer truth, it is passed to the rig only. The
//!   node control socket's `pose <sensor> <pitch> <roll> [<yaw>]` uses the same convention
//!   (`borelink_imu::rig::Pose::gravity_direction`), so one pose means one truth everywhere;
//! - a gravity-vector station is turned into the pitch/roll that gives it:
//!   `pitch = asin(x/|v|)`, `roll = atan2(y, z)`;
//! - turntable stations: truth `±rate·axis/|axis|`, clockwise positive (paper), sent to the
//!   rig as `rotate <sensor> <ax> <ay> <az> <±rate>` (the sign carries the direction);
//! - known-angle stations (`kind = "turn"`, [`crate::known_angle`]): a turn through
//!   `angle_deg` (signed, clockwise positive) about `axis` at `rate_deg_s`, sent as `turn
//!   <sensor> <ax> <ay> <az> <angle_deg> <rate_deg_s>`; for the design its truth is the
//!   turn's mean rate `sign(angle)·rate·axis/|axis|` (the integrated row `M·θ + b·T`
//!   divided by `T = |angle|/rate`); `kind = "still"` is a static gyroscope station (truth
//!   0) in an optional pose.
//!
//! The check ([`Plan::check`]) is the solver's design analysis ([`crate::design::analyse`])
//! on the plan's truths and temperature set points: the same column scaling, condition
//! number, rank test and correlated-pair advice the solver reports on captured stations.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;
use core::fmt;

use crate::design::analyse;
use crate::diagnostics::{CorrelatedPair, Warning};
use crate::linalg::Vec3;
use crate::paramfile::Triad;
use crate::solve::SolveOptions;
use crate::station::Station;
use crate::truth::{gravity_truth, turntable_truth, Rotation};

mod unknown;

/// Default samples per station.
pub const DEFAULT_SAMPLES: u32 = 1000;
/// Fewest samples per station a plan may ask for (a covariance needs several).
pub const MIN_SAMPLES: u32 = 10;
/// Condition number above which the check warns (the solver's default warning level).
pub const CHECK_CONDITION_WARNING: f64 = 100.0;

/// Stillness: a station is captured only once the standard deviations over a window of
/// `window_s` seconds are below these thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stillness {
    /// Window length, s.
    pub window_s: f64,
    /// Accelerometer standard deviation threshold, m/s² (per axis).
    pub accel_std: f64,
    /// Gyroscope standard deviation threshold, deg/s (per axis), still stations.
    pub gyro_std: f64,
    /// Turntable stations: standard deviation of the rate, deg/s (per axis).
    pub rate_std: f64,
}

/// Where a station puts the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StationKind {
    /// Accelerometer: a rig pose, degrees (Table I convention; yaw does not change gravity).
    Pose {
        /// Pitch, degrees in [−90, 90].
        pitch_deg: f64,
        /// Roll, degrees in [−180, 180].
        roll_deg: f64,
        /// Yaw, degrees in [−180, 180].
        yaw_deg: f64,
    },
    /// Accelerometer: the gravity direction in the sensor frame (any non-zero length).
    Gravity {
        /// Direction.
        dir: Vec3,
    },
    /// Gyroscope: a turntable rotation.
    Turntable {
        /// Axis in the sensor frame (non-zero, normalised on use).
        axis: Vec3,
        /// Rate, deg/s (> 0).
        rate_deg_s: f64,
        /// Clockwise (+) or anticlockwise (−).
        direction: Rotation,
    },
    /// Gyroscope, known angle: a turn through `angle_deg` about `axis` at `rate_deg_s`.
    Turn {
        /// Axis in the sensor frame (non-zero, normalised on use).
        axis: Vec3,
        /// Signed angle, degrees (clockwise positive, non-zero).
        angle_deg: f64,
        /// Rate, deg/s (> 0).
        rate_deg_s: f64,
    },
    /// Gyroscope: a static station (truth 0) held still in a pose.
    Still {
        /// Pitch, degrees in [−90, 90].
        pitch_deg: f64,
        /// Roll, degrees in [−180, 180].
        roll_deg: f64,
        /// Yaw, degrees in [−180, 180].
        yaw_deg: f64,
    },
    /// Accelerometer, fixture-free (`kind = "unknown"`): a still pose whose orientation is
    /// not known; the solve uses only `|true| = g` ([`crate::fixture_free`]). The hint is
    /// for the rig instruction and the plan check only, never a truth (the station's
    /// [`StationKind::truth`] is zero).
    Unknown {
        /// Nominal pose, if the plan gives one.
        hint: Option<PoseHint>,
    },
}

/// The nominal pose of a [`StationKind::Unknown`] station, degrees (Table I convention, as
/// a tilt station's): what the rig or the driller is asked for, never a truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseHint {
    /// Pitch, degrees in [−90, 90].
    pub pitch_deg: f64,
    /// Roll, degrees in [−180, 180].
    pub roll_deg: f64,
    /// Yaw (tool face about gravity), degrees in [−180, 180].
    pub yaw_deg: f64,
}

/// One station of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanStation {
    /// Label (default `s<index>`).
    pub label: String,
    /// Where it puts the sensor.
    pub kind: StationKind,
}

/// What the rig must do for a station.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RigStep {
    /// Hold still in a pose, degrees.
    Pose {
        /// Pitch.
        pitch_deg: f64,
        /// Roll.
        roll_deg: f64,
        /// Yaw.
        yaw_deg: f64,
    },
    /// Turn at a signed rate (deg/s, clockwise positive) about an axis (sensor frame).
    Rotate {
        /// Axis.
        axis: Vec3,
        /// Signed rate.
        rate_deg_s: f64,
    },
    /// Turn through a signed angle (degrees, clockwise positive) at a rate, then stop.
    Turn {
        /// Axis.
        axis: Vec3,
        /// Signed angle, degrees.
        angle_deg: f64,
        /// Rate, deg/s (> 0).
        rate_deg_s: f64,
    },
    /// Fixture-free: stand the string in a new still pose, about the hinted one if given.
    Stand {
        /// The nominal pose.
        hint: Option<PoseHint>,
    },
}

impl RigStep {
    /// The node control socket lines for this step on `sensor` (`crates/node/src/control.rs`),
    /// preceded by `temp <sensor> <c>` when a temperature is set.
    pub fn control_lines(&self, sensor: &str, temp_c: Option<f64>) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(t) = temp_c {
            out.push(format!("temp {sensor} {t}"));
        }
        match *self {
            RigStep::Pose {
                pitch_deg,
                roll_deg,
                yaw_deg,
            } => {
                out.push(format!("still {sensor}"));
                out.push(format!("pose {sensor} {pitch_deg} {roll_deg} {yaw_deg}"));
            }
            RigStep::Rotate { axis, rate_deg_s } => out.push(format!(
                "rotate {sensor} {} {} {} {rate_deg_s}",
                axis[0], axis[1], axis[2]
            )),
            RigStep::Turn {
                axis,
                angle_deg,
                rate_deg_s,
            } => out.push(format!(
                "turn {sensor} {} {} {} {angle_deg} {rate_deg_s}",
                axis[0], axis[1], axis[2]
            )),
            RigStep::Stand { hint } => out.extend(unknown::stand_lines(sensor, hint)),
        }
        out
    }

    /// A sentence for an operator ("set the rig to pitch −10°, roll 0°").
    pub fn sentence(&self, temp_c: Option<f64>) -> String {
        let mut s = match *self {
            RigStep::Pose {
                pitch_deg,
                roll_deg,
                yaw_deg,
            } => {
                let mut s = format!(
                    "set the rig to pitch {}°, roll {}°",
                    signed(pitch_deg),
                    signed(roll_deg)
                );
                if yaw_deg != 0.0 {
                    s.push_str(&format!(", yaw {}°", signed(yaw_deg)));
                }
                s.push_str(" and hold it still");
                s
            }
            RigStep::Rotate { axis, rate_deg_s } => format!(
                "turn the turntable {} at {} °/s about axis ({}, {}, {})",
                if rate_deg_s >= 0.0 {
                    "clockwise"
                } else {
                    "anticlockwise"
                },
                fmt_num(rate_deg_s.abs()),
                fmt_num(axis[0]),
                fmt_num(axis[1]),
                fmt_num(axis[2])
            ),
            RigStep::Turn {
                axis,
                angle_deg,
                rate_deg_s,
            } => format!(
                "turn the sensor {}° {} about {} at {} °/s, then hold it still",
                fmt_num(angle_deg.abs()),
                if angle_deg >= 0.0 {
                    "clockwise"
                } else {
                    "anticlockwise"
                },
                axis_words(axis),
                fmt_num(rate_deg_s)
            ),
            RigStep::Stand { hint } => unknown::stand_sentence(hint),
        };
        if let Some(t) = temp_c {
            s.push_str(&format!(", at {} °C", signed(t)));
        }
        s
    }
}

/// `x`, `−y`, … for a coordinate axis, else `axis (a, b, c)`.
fn axis_words(axis: Vec3) -> String {
    let n = norm(axis);
    for (k, name) in ["x", "y", "z"].iter().enumerate() {
        let others = (0..3).filter(|&j| j != k).all(|j| axis[j] == 0.0);
        if others && axis[k] != 0.0 && n > 0.0 {
            return if axis[k] > 0.0 {
                String::from(*name)
            } else {
                format!("−{name}")
            };
        }
    }
    format!(
        "axis ({}, {}, {})",
        fmt_num(axis[0]),
        fmt_num(axis[1]),
        fmt_num(axis[2])
    )
}

fn fmt_num(v: f64) -> String {
    let r = libm::round(v * 1000.0) / 1000.0;
    let r = if r == 0.0 { 0.0 } else { r };
    format!("{r}")
}

/// A number with a typographic minus sign.
fn signed(v: f64) -> String {
    fmt_num(v).replace('-', "−")
}

/// A station ready for capture: the plan's station at one temperature set point.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedStation {
    /// Label (with `@<T>C` appended when the plan has temperature set points).
    pub label: String,
    /// Truth, m/s² (accelerometer) or deg/s (gyroscope).
    pub truth: Vec3,
    /// Temperature set point, °C.
    pub temp_c: Option<f64>,
    /// What the rig must do.
    pub rig: RigStep,
}

/// A calibration plan for one triad.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Name.
    pub name: String,
    /// Triad calibrated.
    pub triad: Triad,
    /// Samples per station (≥ [`MIN_SAMPLES`], default [`DEFAULT_SAMPLES`]).
    pub samples: u32,
    /// Time to wait after the rig moved before stillness is tested, s.
    pub settle_s: f64,
    /// Stillness thresholds.
    pub stillness: Stillness,
    /// Temperature set points, °C (the stations are repeated at each); empty for none.
    pub temperatures_c: Vec<f64>,
    /// Per-station timeout, s.
    pub station_timeout_s: Option<f64>,
    /// Local gravity, m/s² (default [`STANDARD_GRAVITY`]).
    pub gravity: f64,
    /// Accelerometer plans: the prior σ of each station's orientation error, degrees, for
    /// the solve's orientation refinement (key `orientation_prior_deg`, default
    /// [`crate::orient::DEFAULT_PRIOR_DEG`]; `0` turns the refinement off). `None` for
    /// gyroscope plans and when turned off.
    pub orientation_prior_deg: Option<f64>,
    /// The stations.
    pub stations: Vec<PlanStation>,
    /// Verification stations (the plan's `[[verify]]`, or [`default_verify`]).
    pub verify: Vec<PlanStation>,
}

/// Why a plan file was refused: the file, the station (index from 0 and label) and the key.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanError {
    /// File name (or what the text came from).
    pub file: String,
    /// `[[station]]` or `[[verify]]` and its index and label, when the error is in one.
    pub station: Option<(String, usize, String)>,
    /// Offending key (empty for syntax errors and whole-station errors).
    pub key: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "plan {}", self.file)?;
        if let Some((table, i, label)) = &self.station {
            write!(f, ", {table} {i} '{label}'")?;
        }
        if !self.key.is_empty() {
            write!(f, ", key '{}'", self.key)?;
        }
        write!(f, ": {}", self.reason)
    }
}

#[cfg(feature = "std")]
impl std::error::Error for PlanError {}

impl StationKind {
    /// Truth vector under gravity `g` (m/s²) or in deg/s.
    pub fn truth(&self, g: f64) -> Vec3 {
        match *self {
            StationKind::Pose {
                pitch_deg,
                roll_deg,
                ..
            } => gravity_truth(pitch_deg, roll_deg, g),
            StationKind::Gravity { dir } => {
                let n = norm(dir);
                dir.map(|d| d / n * g)
            }
            StationKind::Turntable {
                axis,
                rate_deg_s,
                direction,
            } => turntable_truth(axis, rate_deg_s, direction).unwrap_or([0.0; 3]),
            StationKind::Turn {
                axis,
                angle_deg,
                rate_deg_s,
            } => {
                let n = norm(axis);
                let r = if angle_deg < 0.0 {
                    -rate_deg_s
                } else {
                    rate_deg_s
                };
                axis.map(|a| a / n * r)
            }
            StationKind::Still { .. } | StationKind::Unknown { .. } => [0.0; 3],
        }
    }

    /// Known-angle stations: the rotation vector in degrees (`axis/|axis|·angle`; zero for
    /// a still station), `None` for the other kinds.
    pub fn angle_vector(&self) -> Option<Vec3> {
        match *self {
            StationKind::Turn {
                axis, angle_deg, ..
            } => {
                let n = norm(axis);
                Some(axis.map(|a| a / n * angle_deg))
            }
            StationKind::Still { .. } => Some([0.0; 3]),
            _ => None,
        }
    }

    /// The rig instruction.
    pub fn rig(&self) -> RigStep {
        match *self {
            StationKind::Pose {
                pitch_deg,
                roll_deg,
                yaw_deg,
            } => RigStep::Pose {
                pitch_deg,
                roll_deg,
                yaw_deg,
            },
            StationKind::Gravity { dir } => {
                let n = norm(dir);
                let p = libm::asin((dir[0] / n).clamp(-1.0, 1.0)).to_degrees();
                let r = libm::atan2(dir[1], dir[2]).to_degrees();
                RigStep::Pose {
                    pitch_deg: round_angle(p),
                    roll_deg: round_angle(r),
                    yaw_deg: 0.0,
                }
            }
            StationKind::Turntable {
                axis,
                rate_deg_s,
                direction,
            } => RigStep::Rotate {
                axis,
                rate_deg_s: match direction {
                    Rotation::Clockwise => rate_deg_s,
                    Rotation::Anticlockwise => -rate_deg_s,
                },
            },
            StationKind::Turn {
                axis,
                angle_deg,
                rate_deg_s,
            } => RigStep::Turn {
                axis,
                angle_deg,
                rate_deg_s,
            },
            StationKind::Still {
                pitch_deg,
                roll_deg,
                yaw_deg,
            } => RigStep::Pose {
                pitch_deg,
                roll_deg,
                yaw_deg,
            },
            StationKind::Unknown { hint } => RigStep::Stand { hint },
        }
    }

    #[cfg(feature = "std")]
    fn triad(&self) -> Triad {
        match self {
            StationKind::Turntable { .. }
            | StationKind::Turn { .. }
            | StationKind::Still { .. } => Triad::Gyro,
            _ => Triad::Accel,
        }
    }
}

/// Angles rounded to 1e-9° so that exact poses print exactly (asin(1) → 90).
fn round_angle(a: f64) -> f64 {
    libm::round(a * 1e9) / 1e9
}

fn norm(v: Vec3) -> f64 {
    libm::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}

/// The verification stations used when a plan has no `[[verify]]`: for the accelerometer
/// the eight tilts pitch ±30°, roll ±30° / ±150° (all three axes see gravity, none of them
/// is a six-position or cube-corner station); for the gyroscope ±100 °/s about the axes
/// (1, 1, 0), (0, 1, 1), (1, 0, 1), or for a known-angle plan (one with turns) turns by
/// ±360° about them at the rate of the plan's first turn. Candidates whose truth direction is within 1° of a plan
/// station are dropped so verification never repeats a calibration station.
pub fn default_verify(triad: Triad, stations: &[PlanStation], g: f64) -> Vec<PlanStation> {
    if unknown::all_unknown(stations) {
        return unknown::default_verify(stations);
    }
    let mut cand = Vec::new();
    match triad {
        Triad::Accel => {
            for (p, r) in [
                (30.0, 30.0),
                (-30.0, 30.0),
                (30.0, -30.0),
                (-30.0, -30.0),
                (30.0, 150.0),
                (-30.0, 150.0),
                (30.0, -150.0),
                (-30.0, -150.0),
            ] {
                cand.push(PlanStation {
                    label: format!("verify p{p} r{r}"),
                    kind: StationKind::Pose {
                        pitch_deg: p,
                        roll_deg: r,
                        yaw_deg: 0.0,
                    },
                });
            }
        }
        // A known-angle plan (no rate table): turns by ±360° about the same diagonals, at
        // the rate of the plan's first turn.
        Triad::Gyro if turn_rate(stations).is_some() => {
            let rate = turn_rate(stations).unwrap_or(90.0);
            for (name, axis) in [
                ("xy", [1.0, 1.0, 0.0]),
                ("yz", [0.0, 1.0, 1.0]),
                ("xz", [1.0, 0.0, 1.0]),
            ] {
                for (angle, dn) in [(360.0, "cw"), (-360.0, "acw")] {
                    cand.push(PlanStation {
                        label: format!("verify {name} {dn}"),
                        kind: StationKind::Turn {
                            axis,
                            angle_deg: angle,
                            rate_deg_s: rate,
                        },
                    });
                }
            }
        }
        Triad::Gyro => {
            for (name, axis) in [
                ("xy", [1.0, 1.0, 0.0]),
                ("yz", [0.0, 1.0, 1.0]),
                ("xz", [1.0, 0.0, 1.0]),
            ] {
                for (d, dn) in [
                    (Rotation::Clockwise, "cw"),
                    (Rotation::Anticlockwise, "acw"),
                ] {
                    cand.push(PlanStation {
                        label: format!("verify {name} {dn}"),
                        kind: StationKind::Turntable {
                            axis,
                            rate_deg_s: 100.0,
                            direction: d,
                        },
                    });
                }
            }
        }
    }
    let cos1 = libm::cos(1f64.to_radians());
    cand.retain(|c| {
        let t = c.kind.truth(g);
        !stations.iter().any(|s| {
            let u = s.kind.truth(g);
            let d = t[0] * u[0] + t[1] * u[1] + t[2] * u[2];
            d / (norm(t) * norm(u)) > cos1
        })
    });
    cand
}

/// The rate of the first known-angle turn among `stations`, if any.
fn turn_rate(stations: &[PlanStation]) -> Option<f64> {
    stations.iter().find_map(|s| match s.kind {
        StationKind::Turn { rate_deg_s, .. } => Some(rate_deg_s),
        _ => None,
    })
}

/// The verdict of [`Plan::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlanCheck {
    /// Reasons to refuse the plan (empty: it may be captured).
    pub errors: Vec<String>,
    /// Reasons to think again (poor conditioning, inseparable parameters).
    pub warnings: Vec<String>,
    /// Parameters the design determines: 12, 24 with temperature terms, 0 when refused.
    pub n_params: usize,
    /// Condition number of the column-scaled design (the solver's), when it could be formed.
    pub condition_number: Option<f64>,
    /// Strongly correlated parameter pairs, with the solver's advice.
    pub correlated: Vec<CorrelatedPair>,
}

impl PlanCheck {
    /// True if the plan must not be captured.
    pub fn refused(&self) -> bool {
        !self.errors.is_empty()
    }
}

impl Plan {
    /// The stations to capture, in order: every station at the first temperature set point,
    /// then every station at the next, and so on (one temperature change per set point).
    pub fn expanded(&self) -> Vec<PlannedStation> {
        expand(&self.stations, &self.temperatures_c, self.gravity)
    }

    /// The verification stations (no temperature set point: verified at ambient).
    pub fn verify_stations(&self) -> Vec<PlannedStation> {
        expand(&self.verify, &[], self.gravity)
    }

    /// A fixture-free plan: every station is [`StationKind::Unknown`] (a plan is either
    /// that or all known truths; the parser refuses a mix). Solved by
    /// [`crate::fixture_free::solve_accel_poses`] with [`Plan::gravity`].
    pub fn fixture_free(&self) -> bool {
        unknown::all_unknown(&self.stations)
    }

    /// Parameters the plan is meant to determine: 24 with temperature set points, else 12.
    pub fn target_params(&self) -> usize {
        if self.temperatures_c.is_empty() {
            crate::params::N_CONST
        } else {
            crate::params::N_TEMP
        }
    }

    /// The stations as the design analysis sees them: truth and temperature (mean = truth,
    /// an isotropic covariance of one unit² per sample over `samples` samples, so they can
    /// also be fed to the solver).
    pub fn design_stations(&self) -> Vec<Station> {
        self.noiseless_stations(1.0 / f64::from(self.samples.max(1)))
    }

    /// The expanded stations measured exactly (mean = truth), each with an isotropic sample
    /// covariance of `var` per axis over `samples` samples.
    fn noiseless_stations(&self, var: f64) -> Vec<Station> {
        let cov = [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, var]];
        self.expanded()
            .into_iter()
            .map(|s| {
                let st =
                    Station::from_summary(s.label, s.truth, s.truth, cov, self.samples as usize);
                match s.temp_c {
                    Some(t) => st.with_temp(t),
                    None => st,
                }
            })
            .collect()
    }

    /// The check before capture: refuse a design that cannot determine the
    /// [`Plan::target_params`] parameters, warn about a poor one (condition number above
    /// [`CHECK_CONDITION_WARNING`], correlated parameters with the solver's advice).
    pub fn check(&self) -> PlanCheck {
        if self.fixture_free() {
            return unknown::check(self);
        }
        let mut out = PlanCheck {
            errors: Vec::new(),
            warnings: Vec::new(),
            n_params: 0,
            condition_number: None,
            correlated: Vec::new(),
        };
        let opts = SolveOptions {
            condition_warning: CHECK_CONDITION_WARNING,
            ..SolveOptions::default()
        };
        let d = match analyse(&self.design_stations(), &opts) {
            Ok(d) => d,
            Err(e) => {
                out.errors.push(format!(
                    "the stations cannot determine the {} parameters: {e}",
                    crate::params::N_CONST
                ));
                return out;
            }
        };
        out.condition_number = Some(d.condition_number);
        out.correlated = d.correlated.clone();
        if self.target_params() == crate::params::N_TEMP && d.n_params != crate::params::N_TEMP {
            let why = d
                .warnings
                .iter()
                .find(|w| {
                    matches!(
                        w,
                        Warning::TemperatureNotIdentifiable { .. }
                            | Warning::TemperatureSpanTooSmall { .. }
                    )
                })
                .map(|w| w.to_string())
                .unwrap_or_else(|| String::from("temperature terms not fitted"));
            out.errors.push(format!(
                "the stations cannot determine the 24 parameters of the temperature model: {why}"
            ));
            return out;
        }
        out.n_params = d.n_params;
        for w in &d.warnings {
            if matches!(w, Warning::IllConditioned { .. } | Warning::Correlated(_)) {
                out.warnings.push(w.to_string());
            }
        }
        if let (Triad::Accel, Some(prior)) = (self.triad, self.orientation_prior_deg) {
            out.warnings.extend(self.orientation_check(prior));
        }
        // Known-angle plans: the turns' own design check (axes, both ways, static stations).
        if self
            .stations
            .iter()
            .any(|s| matches!(s.kind, StationKind::Turn { .. }))
        {
            let angles: Vec<Vec3> = self
                .stations
                .iter()
                .filter_map(|s| s.kind.angle_vector())
                .collect();
            match crate::known_angle::analyse_turns(&angles) {
                Ok(w) => out.warnings.extend(w),
                Err(e) => {
                    out.errors.push(e.to_string());
                    out.n_params = 0;
                }
            }
        }
        out
    }

    /// The stations whose orientation errors this design cannot tell apart from `M`, however
    /// quiet the sensor: the solve's orientation refinement run on the plan's truths measured
    /// with a negligible noise (σ of a station mean ≈ 10⁻⁶·g, so the data outweigh the
    /// prior ~10⁴ times wherever they inform an angle at all). A station still at more than
    /// [`crate::orient::IDENTIFIED_RATIO`] × the prior there is aliased by the design itself
    /// (six ±axis stations: a common rotation of an opposite pair is a rotated column of
    /// `M`), and every capture of this plan will report it as not identifiable.
    fn orientation_check(&self, prior_deg: f64) -> Option<String> {
        let per_sample = 1e-6 * self.gravity * libm::sqrt(f64::from(self.samples.max(1)));
        let stations = self.noiseless_stations(per_sample * per_sample);
        let opts = SolveOptions {
            orientation_prior_deg: Some(prior_deg),
            ..SolveOptions::default()
        };
        let o = crate::solve::solve(&stations, &opts).ok()?.orientation?;
        let count = o.stations.iter().filter(|s| !s.identifiable).count();
        if count == 0 {
            return None;
        }
        Some(format!(
            "orientation errors of {count} of {} stations cannot be determined by this design \
             however quiet the sensor ({}): the refinement will report them as mostly the \
             prior (orientation_prior_deg = {prior_deg}), and that uncertainty will be in the \
             errors of M and b; add stations in new orientations (tilts between the axes) to \
             determine them",
            o.stations.len(),
            crate::orient::unidentified_labels(&o, &stations, 4)
        ))
    }
}

fn expand(stations: &[PlanStation], temps: &[f64], g: f64) -> Vec<PlannedStation> {
    let mut out = Vec::new();
    let temps: Vec<Option<f64>> = if temps.is_empty() {
        alloc::vec![None]
    } else {
        temps.iter().map(|t| Some(*t)).collect()
    };
    for t in temps {
        for s in stations {
            out.push(PlannedStation {
                label: match t {
                    Some(t) => format!("{} @{}C", s.label, t),
                    None => s.label.clone(),
                },
                truth: s.kind.truth(g),
                temp_c: t,
                rig: s.kind.rig(),
            });
        }
    }
    out
}

/// Where validation errors point.
#[cfg(feature = "std")]
struct Ctx<'a> {
    file: &'a str,
}

#[cfg(feature = "std")]
impl Ctx<'_> {
    fn err(&self, key: &'static str, reason: impl Into<String>) -> PlanError {
        PlanError {
            file: self.file.to_string(),
            station: None,
            key,
            reason: reason.into(),
        }
    }
    fn serr(
        &self,
        table: &str,
        i: usize,
        label: &str,
        key: &'static str,
        reason: &str,
    ) -> PlanError {
        PlanError {
            file: self.file.to_string(),
            station: Some((table.to_string(), i, label.to_string())),
            key,
            reason: reason.to_string(),
        }
    }
    fn range(&self, key: &'static str, v: f64, lo: f64, hi: f64) -> Result<f64, PlanError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(key, format!("{v} is not a finite number in [{lo}, {hi}]")))
        }
    }
    fn positive(&self, key: &'static str, v: f64, hi: f64) -> Result<f64, PlanError> {
        if v.is_finite() && v > 0.0 && v <= hi {
            Ok(v)
        } else {
            Err(self.err(key, format!("{v} must be finite, > 0 and ≤ {hi}")))
        }
    }
}

#[cfg(feature = "std")]
mod file {
    //! The TOML form of a plan (`config/plans/*.toml`) and its validation.
    use super::*;
    use crate::truth::STANDARD_GRAVITY;
    use serde::Deserialize;

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub(super) struct RawPlan {
        name: String,
        triad: Triad,
        samples: Option<i64>,
        settle_s: f64,
        stillness: RawStillness,
        #[serde(default)]
        temperatures_c: Vec<f64>,
        station_timeout_s: Option<f64>,
        gravity: Option<f64>,
        /// The same as `gravity`, named with its unit (issue 12 item 4's fixture-free
        /// plans); either, not both.
        gravity_m_s2: Option<f64>,
        orientation_prior_deg: Option<f64>,
        #[serde(default)]
        station: Vec<RawStation>,
        #[serde(default)]
        verify: Option<Vec<RawStation>>,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct RawStillness {
        window_s: f64,
        accel_std: f64,
        gyro_std: f64,
        rate_std: Option<f64>,
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum RawAxis {
        Name(String),
        Vector([f64; 3]),
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct RawStation {
        label: Option<String>,
        pitch: Option<f64>,
        roll: Option<f64>,
        yaw: Option<f64>,
        gravity: Option<[f64; 3]>,
        axis: Option<RawAxis>,
        rate: Option<f64>,
        direction: Option<String>,
        kind: Option<String>,
        angle_deg: Option<f64>,
        rate_deg_s: Option<f64>,
    }

    fn axis_by_name(s: &str) -> Option<Vec3> {
        let (sign, rest) = match s.strip_prefix('-') {
            Some(r) => (-1.0, r),
            None => (1.0, s.strip_prefix('+').unwrap_or(s)),
        };
        let k = match rest {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return None,
        };
        let mut a = [0.0; 3];
        a[k] = sign;
        Some(a)
    }

    fn station(
        c: &Ctx<'_>,
        table: &str,
        i: usize,
        r: RawStation,
        triad: Triad,
    ) -> Result<PlanStation, PlanError> {
        let label = r.label.clone().unwrap_or_else(|| format!("s{i}"));
        let e = |key: &'static str, reason: &str| c.serr(table, i, &label, key, reason);
        let angle = |key: &'static str, v: f64, lim: f64| {
            if v.is_finite() && v.abs() <= lim {
                Ok(v)
            } else {
                Err(e(
                    key,
                    &format!("{v} is not a finite angle in [-{lim}, {lim}] degrees"),
                ))
            }
        };
        let parse_axis = |a: Option<RawAxis>| match a {
            Some(RawAxis::Name(n)) => axis_by_name(&n)
                .ok_or_else(|| e("axis", "must be x, y, z, -x, -y, -z or [ax, ay, az]")),
            Some(RawAxis::Vector(v)) => {
                let n = norm(v);
                if !v.iter().all(|x| x.is_finite()) || !n.is_finite() || n < 1e-9 {
                    return Err(e("axis", "must be a finite non-zero vector"));
                }
                Ok(v)
            }
            None => Err(e("axis", "missing")),
        };
        let tilt = r.pitch.is_some() || r.roll.is_some() || r.yaw.is_some();
        if let Some(kind) = r.kind.as_deref() {
            let kind = match kind {
                "turn" => {
                    if tilt || r.gravity.is_some() || r.rate.is_some() || r.direction.is_some() {
                        return Err(e(
                            "",
                            "a turn station takes axis, angle_deg and rate_deg_s only",
                        ));
                    }
                    let axis = parse_axis(r.axis)?;
                    let a = r.angle_deg.ok_or_else(|| e("angle_deg", "missing"))?;
                    if !(a.is_finite() && a != 0.0 && a.abs() <= 3600.0) {
                        return Err(e(
                            "angle_deg",
                            "must be finite, non-zero and within ±3600° (the sign is the \
                             direction, clockwise positive)",
                        ));
                    }
                    let rate = r.rate_deg_s.ok_or_else(|| e("rate_deg_s", "missing"))?;
                    if !(rate.is_finite() && rate > 0.0 && rate <= 10_000.0) {
                        return Err(e("rate_deg_s", "must be finite, > 0 and ≤ 10000 deg/s"));
                    }
                    StationKind::Turn {
                        axis,
                        angle_deg: a,
                        rate_deg_s: rate,
                    }
                }
                "still" => {
                    if r.gravity.is_some()
                        || r.axis.is_some()
                        || r.rate.is_some()
                        || r.direction.is_some()
                        || r.angle_deg.is_some()
                        || r.rate_deg_s.is_some()
                    {
                        return Err(e(
                            "",
                            "a still station takes an optional pitch, roll and yaw only",
                        ));
                    }
                    StationKind::Still {
                        pitch_deg: angle("pitch", r.pitch.unwrap_or(0.0), 90.0)?,
                        roll_deg: angle("roll", r.roll.unwrap_or(0.0), 180.0)?,
                        yaw_deg: angle("yaw", r.yaw.unwrap_or(0.0), 180.0)?,
                    }
                }
                "unknown" => {
                    if r.gravity.is_some()
                        || r.axis.is_some()
                        || r.rate.is_some()
                        || r.direction.is_some()
                        || r.angle_deg.is_some()
                        || r.rate_deg_s.is_some()
                    {
                        return Err(e(
                            "",
                            "an unknown-pose station takes an optional pitch, roll and yaw \
                             (the rig's hint, never a truth) only",
                        ));
                    }
                    let hint = match (r.pitch, r.roll) {
                        (None, None) if r.yaw.is_none() => None,
                        (Some(p), Some(ro)) => Some(PoseHint {
                            pitch_deg: angle("pitch", p, 90.0)?,
                            roll_deg: angle("roll", ro, 180.0)?,
                            yaw_deg: angle("yaw", r.yaw.unwrap_or(0.0), 180.0)?,
                        }),
                        (None, _) => return Err(e("pitch", "missing (roll or yaw given)")),
                        (Some(_), None) => return Err(e("roll", "missing (pitch given)")),
                    };
                    StationKind::Unknown { hint }
                }
                _ => return Err(e("kind", "must be \"turn\", \"still\" or \"unknown\"")),
            };
            if kind.triad() != triad {
                return Err(e(
                    "",
                    &format!(
                        "a {} station in a {} plan",
                        kind.triad().as_str(),
                        triad.as_str()
                    ),
                ));
            }
            return Ok(PlanStation { label, kind });
        }
        if r.angle_deg.is_some() || r.rate_deg_s.is_some() {
            return Err(e(
                "",
                "angle_deg and rate_deg_s belong to kind = \"turn\" stations",
            ));
        }
        let turn = r.axis.is_some() || r.rate.is_some() || r.direction.is_some();
        let kind = match (tilt, r.gravity, turn) {
            (true, None, false) => {
                let pitch = r.pitch.ok_or_else(|| e("pitch", "missing (roll given)"))?;
                let roll = r.roll.ok_or_else(|| e("roll", "missing (pitch given)"))?;
                StationKind::Pose {
                    pitch_deg: angle("pitch", pitch, 90.0)?,
                    roll_deg: angle("roll", roll, 180.0)?,
                    yaw_deg: angle("yaw", r.yaw.unwrap_or(0.0), 180.0)?,
                }
            }
            (false, Some(g), false) => {
                let n = norm(g);
                if !g.iter().all(|v| v.is_finite()) || !n.is_finite() || n < 1e-9 {
                    return Err(e("gravity", "must be a finite non-zero vector"));
                }
                StationKind::Gravity { dir: g }
            }
            (false, None, true) => {
                let axis = parse_axis(r.axis)?;
                let rate = r.rate.ok_or_else(|| e("rate", "missing"))?;
                if !(rate.is_finite() && rate > 0.0 && rate <= 10_000.0) {
                    return Err(e(
                        "rate",
                        "must be finite, > 0 and ≤ 10000 deg/s (direction gives the sign)",
                    ));
                }
                let direction = match r.direction.as_deref() {
                    Some("cw") => Rotation::Clockwise,
                    Some("acw") => Rotation::Anticlockwise,
                    Some(_) => return Err(e("direction", "must be \"cw\" or \"acw\"")),
                    None => return Err(e("direction", "missing (\"cw\" or \"acw\")")),
                };
                StationKind::Turntable {
                    axis,
                    rate_deg_s: rate,
                    direction,
                }
            }
            (false, None, false) => {
                return Err(e(
                    "",
                    "no station given: use pitch/roll[/yaw], gravity, or axis/rate/direction",
                ))
            }
            _ => {
                return Err(e(
                    "",
                    "give exactly one of pitch/roll[/yaw], gravity, or axis/rate/direction",
                ))
            }
        };
        if kind.triad() != triad {
            return Err(e(
                "",
                &format!(
                    "a {} station in a {} plan",
                    kind.triad().as_str(),
                    triad.as_str()
                ),
            ));
        }
        Ok(PlanStation { label, kind })
    }

    pub(super) fn build(c: &Ctx<'_>, r: RawPlan) -> Result<Plan, PlanError> {
        if r.name.trim().is_empty() {
            return Err(c.err("name", "must not be empty"));
        }
        let samples = match r.samples {
            None => DEFAULT_SAMPLES,
            Some(n) if n >= i64::from(MIN_SAMPLES) && n <= 10_000_000 => n as u32,
            Some(n) => {
                return Err(c.err(
                    "samples",
                    format!("{n} must be in [{MIN_SAMPLES}, 10000000]"),
                ))
            }
        };
        let settle_s = c.range("settle_s", r.settle_s, 0.0, 3600.0)?;
        let st = &r.stillness;
        let stillness = Stillness {
            window_s: c.positive("stillness.window_s", st.window_s, 3600.0)?,
            accel_std: c.positive("stillness.accel_std", st.accel_std, 100.0)?,
            gyro_std: c.positive("stillness.gyro_std", st.gyro_std, 1000.0)?,
            rate_std: c.positive(
                "stillness.rate_std",
                st.rate_std.unwrap_or(st.gyro_std),
                1000.0,
            )?,
        };
        for t in &r.temperatures_c {
            c.range("temperatures_c", *t, -60.0, 200.0)?;
        }
        for (i, t) in r.temperatures_c.iter().enumerate() {
            if r.temperatures_c[..i].contains(t) {
                return Err(c.err("temperatures_c", format!("{t} °C given twice")));
            }
        }
        let station_timeout_s = match r.station_timeout_s {
            Some(t) => Some(c.positive("station_timeout_s", t, 86_400.0)?),
            None => None,
        };
        if let Some(t) = station_timeout_s {
            if t <= settle_s {
                return Err(c.err(
                    "station_timeout_s",
                    format!("{t} s must be longer than settle_s = {settle_s} s"),
                ));
            }
        }
        let gravity = match (r.gravity, r.gravity_m_s2) {
            (Some(_), Some(_)) => {
                return Err(c.err(
                    "gravity_m_s2",
                    "give the local gravity once: gravity or gravity_m_s2, not both",
                ))
            }
            (None, Some(g)) => c.range("gravity_m_s2", g, 9.7, 9.9)?,
            (g, None) => c.range("gravity", g.unwrap_or(STANDARD_GRAVITY), 9.7, 9.9)?,
        };
        let orientation_prior_deg = match (r.triad, r.orientation_prior_deg) {
            (Triad::Gyro, Some(_)) => {
                return Err(c.err(
                    "orientation_prior_deg",
                    "is for accelerometer plans (gravity truths)",
                ))
            }
            (Triad::Gyro, None) => None,
            (Triad::Accel, None) => Some(crate::orient::DEFAULT_PRIOR_DEG),
            (Triad::Accel, Some(0.0)) => None,
            (Triad::Accel, Some(d)) => {
                Some(c.positive("orientation_prior_deg", d, crate::orient::MAX_PRIOR_DEG)?)
            }
        };
        if r.station.is_empty() {
            return Err(c.err("station", "a plan needs [[station]] entries"));
        }
        let mut stations = Vec::new();
        for (i, s) in r.station.into_iter().enumerate() {
            stations.push(station(c, "station", i, s, r.triad)?);
        }
        let fixture_free = unknown::all_unknown(&stations);
        unknown::check_file(c, &stations, fixture_free, &r.temperatures_c)?;
        if fixture_free && r.orientation_prior_deg.is_some_and(|d| d != 0.0) {
            return Err(c.err(
                "orientation_prior_deg",
                "a fixture-free plan has no truths whose orientation could be refined",
            ));
        }
        let orientation_prior_deg = if fixture_free {
            None
        } else {
            orientation_prior_deg
        };
        let verify = match r.verify {
            Some(v) => {
                let mut out = Vec::new();
                for (i, s) in v.into_iter().enumerate() {
                    let s = station(c, "verify", i, s, r.triad)?;
                    unknown::check_verify(c, i, &s, &stations, fixture_free)?;
                    let t = s.kind.truth(gravity);
                    if !fixture_free
                        && stations.iter().any(|p| {
                            let u = p.kind.truth(gravity);
                            (0..3).all(|k| (t[k] - u[k]).abs() < 1e-9 * (1.0 + norm(u)))
                        })
                    {
                        return Err(c.serr(
                            "verify",
                            i,
                            &s.label,
                            "",
                            "repeats a calibration station; verification needs new ones",
                        ));
                    }
                    out.push(s);
                }
                out
            }
            None => default_verify(r.triad, &stations, gravity),
        };
        Ok(Plan {
            name: r.name,
            triad: r.triad,
            samples,
            settle_s,
            stillness,
            temperatures_c: r.temperatures_c,
            station_timeout_s,
            gravity,
            orientation_prior_deg,
            stations,
            verify,
        })
    }
}

#[cfg(feature = "std")]
impl Plan {
    /// Parse and validate a plan from TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Plan, PlanError> {
        let c = Ctx { file };
        let raw: file::RawPlan = toml::from_str(text).map_err(|e| PlanError {
            file: file.to_string(),
            station: None,
            key: "",
            reason: e.message().to_string(),
        })?;
        file::build(&c, raw)
    }

    /// Read and parse a plan file.
    pub fn load(path: &std::path::Path) -> Result<Plan, PlanError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PlanError {
            file: name.clone(),
            station: None,
            key: "",
            reason: e.to_string(),
        })?;
        Plan::from_toml_str(&text, &name)
    }
}
