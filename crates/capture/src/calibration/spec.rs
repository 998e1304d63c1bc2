//! A calibration session's station specs from its plan: the one function
//! ([`station_spec`]) that turns a plan station (calibration or verification) into the
//! [`StationSpec`] a [`crate::StationCapture`] runs, and the rig instruction that goes with
//! it.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;

use borelink_calib::plan::MIN_SAMPLES;
use borelink_calib::{Plan, PlannedStation, RigStep, Triad};

use crate::spec::{StationSpec, TurnSpec, DEFAULT_TIMEOUT, MAX_WINDOW};
use crate::time::Duration;

use super::CalibrationError;

/// What the rig must do for a station, as the session hands it out in
/// [`super::Event::Instruct`] and [`super::CurrentStation`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Instruction {
    pub(crate) label: String,
    pub(crate) sentence: String,
    pub(crate) lines: Vec<String>,
}

impl Instruction {
    /// `sensor` is the sensor index; the lines name it as text (the control socket's
    /// `<sensor>` argument).
    pub(crate) fn new(station: &PlannedStation, sensor: u8) -> Self {
        Instruction {
            label: station.label.clone(),
            sentence: station.rig.sentence(station.temp_c),
            lines: station
                .rig
                .control_lines(&sensor.to_string(), station.temp_c),
        }
    }
}

fn invalid(msg: String) -> CalibrationError {
    CalibrationError::Invalid(msg)
}

fn secs(what: &str, s: f64) -> Result<Duration, CalibrationError> {
    if !(s.is_finite() && s >= 0.0) {
        return Err(invalid(format!(
            "{what}: {s} s is not a finite non-negative time"
        )));
    }
    Duration::try_from_secs_f64(s).map_err(|_| invalid(format!("{what}: {s} s is too long")))
}

/// The capture spec of `station` (one of `plan.expanded()` or `plan.verify_stations()`):
/// label, triad and truth from the station; samples (`samples` overriding `plan.samples`,
/// at least [`MIN_SAMPLES`]); settle time (`settle_s` overriding `plan.settle_s`); stillness
/// window `round(window_s · rate_hz)` samples clamped to `2..=MAX_WINDOW`; thresholds
/// (pose stations: `accel_std` and `gyro_std`; turntable stations: no accelerometer limit,
/// the gyroscope's is `rate_std`); timeout `station_timeout_s` or [`DEFAULT_TIMEOUT`]; the
/// capture defaults for the rest (silence, re-captures). Refused: a station of the other
/// triad, a bad override or rate, a spec that does not validate, and a station that cannot
/// be collected within its timeout at `rate_hz` (settle, window and samples).
pub fn station_spec(
    plan: &Plan,
    station: &PlannedStation,
    samples: Option<u32>,
    settle_s: Option<f64>,
    rate_hz: f64,
) -> Result<StationSpec, CalibrationError> {
    let label = &station.label;
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(invalid(format!(
            "sample rate {rate_hz} Hz must be finite and positive"
        )));
    }
    let (station_triad, accel_std, gyro_std) = match station.rig {
        // A gyroscope plan's still station (truth 0, `kind = "still"`): still in a pose.
        RigStep::Pose { .. } if plan.triad == Triad::Gyro && station.truth == [0.0; 3] => (
            Triad::Gyro,
            Some(plan.stillness.accel_std),
            plan.stillness.gyro_std,
        ),
        // A known-angle turn: the gyroscope's stillness before and after it.
        RigStep::Turn { .. } => (Triad::Gyro, None, plan.stillness.gyro_std),
        RigStep::Pose { .. } => (
            Triad::Accel,
            Some(plan.stillness.accel_std),
            plan.stillness.gyro_std,
        ),
        RigStep::Rotate { .. } => (Triad::Gyro, None, plan.stillness.rate_std),
        // A fixture-free plan's unknown pose: captured like any pose station.
        RigStep::Stand { .. } => (
            Triad::Accel,
            Some(plan.stillness.accel_std),
            plan.stillness.gyro_std,
        ),
    };
    if station_triad != plan.triad {
        return Err(invalid(format!(
            "station '{label}': a {} station in a {} plan",
            station_triad.as_str(),
            plan.triad.as_str()
        )));
    }
    let n = samples.unwrap_or(plan.samples);
    if n < MIN_SAMPLES {
        return Err(invalid(format!(
            "{n} samples per station; at least {MIN_SAMPLES} are needed"
        )));
    }
    let n = usize::try_from(n).map_err(|_| invalid(format!("{n} samples per station")))?;
    let settle = secs("settle time", settle_s.unwrap_or(plan.settle_s))?;
    let timeout = match plan.station_timeout_s {
        Some(t) => secs("station timeout", t)?,
        None => DEFAULT_TIMEOUT,
    };
    let window_s = plan.stillness.window_s;
    if !(window_s.is_finite() && window_s > 0.0) {
        return Err(invalid(format!(
            "stillness window {window_s} s must be finite and positive"
        )));
    }
    // Clamped in f64, so the cast is exact.
    let window = libm::round(window_s * rate_hz).clamp(2.0, MAX_WINDOW as f64) as usize;
    let mut spec = StationSpec::new(label.clone(), plan.triad, station.truth);
    spec.samples = n;
    spec.settle = settle;
    spec.window = window;
    spec.accel_std_max = accel_std;
    spec.gyro_std_max = Some(gyro_std);
    spec.timeout = timeout;
    if let RigStep::Turn {
        axis,
        angle_deg,
        rate_deg_s,
    } = station.rig
    {
        return turn_spec(spec, axis, angle_deg, rate_deg_s, rate_hz);
    }
    spec.validate().map_err(|e| invalid(e.to_string()))?;
    // n ≤ u32::MAX and window ≤ MAX_WINDOW: exact in f64.
    let needed = settle.as_secs_f64() + (window as f64 + n as f64) / rate_hz;
    if needed >= timeout.as_secs_f64() {
        return Err(invalid(format!(
            "station '{label}': settling ({:.1} s), a still window of {window} and {n} samples \
             at {rate_hz} Hz take {needed:.1} s, not less than the station timeout of {:.1} s",
            settle.as_secs_f64(),
            timeout.as_secs_f64()
        )));
    }
    Ok(spec)
}

/// A turn station's spec: the rotation vector `axis/|axis| · angle`, the rig's rate, and
/// `samples` the expected count (the turn, a still window before and one after it; for
/// progress only). Refused when the turn and its two windows cannot fit in the timeout.
fn turn_spec(
    mut spec: StationSpec,
    axis: borelink_calib::Vec3,
    angle_deg: f64,
    rate_deg_s: f64,
    rate_hz: f64,
) -> Result<StationSpec, CalibrationError> {
    let label = spec.label.clone();
    let n = libm::sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
    if !(n.is_finite() && n > 0.0) {
        return Err(invalid(format!(
            "station '{label}': the turn's axis is zero"
        )));
    }
    spec.turn = Some(TurnSpec {
        angle_deg: core::array::from_fn(|k| axis[k] / n * angle_deg),
        rate_deg_s,
    });
    let turn_s = angle_deg.abs() / rate_deg_s;
    // Window ≤ MAX_WINDOW and the plan bounds angle and rate: finite, far below u32::MAX
    // at any sane rate; the cast saturates otherwise.
    let expected = libm::ceil(turn_s * rate_hz) + 2.0 * spec.window as f64;
    spec.samples = (expected as usize).max(MIN_SAMPLES as usize);
    spec.validate().map_err(|e| invalid(e.to_string()))?;
    let needed = turn_s + 2.0 * spec.window as f64 / rate_hz;
    if needed >= spec.timeout.as_secs_f64() {
        return Err(invalid(format!(
            "station '{label}': a {turn_s:.1} s turn with a still window of {} samples on \
             each side at {rate_hz} Hz takes {needed:.1} s, not less than the station \
             timeout of {:.1} s",
            spec.window,
            spec.timeout.as_secs_f64()
        )));
    }
    Ok(spec)
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    /// Known-angle plans: a still gyroscope station is captured like any still station
    /// (truth 0, both stillness limits); a turn gets a turn spec (rotation vector, rate,
    /// the gyroscope limit only).
    #[test]
    fn known_angle_stations() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/plans/gyro-known-angle.toml");
        let plan = Plan::load(&path).unwrap();
        let st = plan.expanded();
        let still = station_spec(&plan, &st[0], None, None, 100.0).unwrap();
        assert_eq!(still.truth, [0.0; 3]);
        assert_eq!(still.accel_std_max, Some(plan.stillness.accel_std));
        assert_eq!(still.gyro_std_max, Some(plan.stillness.gyro_std));
        let turn = station_spec(&plan, &st[2], None, None, 100.0).unwrap();
        let t = turn.turn.unwrap();
        assert_eq!(t.angle_deg, [-360.0, 0.0, 0.0]);
        assert_eq!(t.rate_deg_s, 90.0);
        assert_eq!(turn.accel_std_max, None);
        assert_eq!(turn.gyro_std_max, Some(plan.stillness.gyro_std));
        // 4 s at 100 Hz and a 1 s window either side.
        assert_eq!(turn.samples, 600);
        // A turn that cannot end within the timeout is refused by name.
        let mut slow = plan.clone();
        slow.station_timeout_s = Some(5.0);
        let e = station_spec(&slow, &st[1], None, None, 100.0).unwrap_err();
        assert!(e.to_string().contains("'+x'"), "{e}");
    }
}
