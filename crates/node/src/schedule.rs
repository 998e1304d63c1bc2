//! A simulated sensor's rig schedule (`schedule = [...]` in a `[[sensor]]` table): steps that
//! move the rig at given sample times, optionally repeating every `repeat_s` seconds. It
//! drives demos and calibration captures without a control client; the control socket can
//! still override the rig between steps.
//!
//! Times are the simulated sensor's sample time (seconds since it started), so a schedule is
//! deterministic: the same config gives the same samples.

use borelink_imu::{Pose, Rotation, SimulatedImu};
use serde::{Deserialize, Serialize};

/// One step: at `at_s`, apply every given change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigStep {
    /// Seconds since the start of the schedule (of the current repetition).
    pub at_s: f64,
    /// New rig pose.
    #[serde(default)]
    pub pose: Option<Pose>,
    /// Start the turntable.
    #[serde(default)]
    pub rotation: Option<Rotation>,
    /// Stop the turntable.
    #[serde(default)]
    pub still: bool,
    /// Force the temperature (°C).
    #[serde(default)]
    pub temp_c: Option<f64>,
    /// Return to the configured temperature profile.
    #[serde(default)]
    pub temp_auto: bool,
}

/// Checks a schedule; errors name the key relative to the sensor table.
pub fn validate(steps: &[RigStep], repeat_s: Option<f64>) -> Result<(), (String, String)> {
    let mut last = 0.0;
    for (i, s) in steps.iter().enumerate() {
        let key = |k: &str| format!("schedule[{i}].{k}");
        if !(s.at_s.is_finite() && s.at_s >= 0.0) {
            return Err((key("at_s"), "must be a finite time >= 0".into()));
        }
        if s.at_s < last {
            return Err((key("at_s"), "steps must be in time order".into()));
        }
        last = s.at_s;
        if let Some(p) = &s.pose {
            if !(p.pitch_deg.is_finite() && p.roll_deg.is_finite() && p.yaw_deg.is_finite()) {
                return Err((key("pose"), "angles must be finite".into()));
            }
        }
        if let Some(r) = &s.rotation {
            let n = r.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
            if !(n.is_finite() && n > 1e-12 && r.rate_deg_s.is_finite()) {
                return Err((
                    key("rotation"),
                    "axis must be finite and non-zero, rate finite".into(),
                ));
            }
            if s.still {
                return Err((key("still"), "a step cannot both rotate and stop".into()));
            }
        }
        if let Some(t) = s.temp_c {
            if !t.is_finite() {
                return Err((key("temp_c"), "must be finite".into()));
            }
            if s.temp_auto {
                return Err((
                    key("temp_auto"),
                    "a step cannot both force and release".into(),
                ));
            }
        }
    }
    if let Some(r) = repeat_s {
        if !(r.is_finite() && r > last && r > 0.0) {
            return Err((
                "repeat_s".into(),
                "must be finite and after the last step's at_s".into(),
            ));
        }
    }
    Ok(())
}

/// Where a schedule stands.
#[derive(Clone, Debug)]
pub struct Schedule {
    steps: Vec<RigStep>,
    repeat_s: Option<f64>,
    next: usize,
    cycle_start: f64,
}

impl Schedule {
    /// A (validated) schedule.
    pub fn new(steps: Vec<RigStep>, repeat_s: Option<f64>) -> Self {
        Schedule {
            steps,
            repeat_s,
            next: 0,
            cycle_start: 0.0,
        }
    }

    /// Applies to `imu` every step due at or before its next sample time.
    pub fn apply_due(&mut self, imu: &mut SimulatedImu) {
        let t = imu.next_time();
        // Bounded: at most one pass over the steps per repetition elapsed, and repetitions
        // that passed entirely (t far ahead) are skipped arithmetically.
        loop {
            if let Some(step) = self.steps.get(self.next) {
                if self.cycle_start + step.at_s > t {
                    return;
                }
                apply(step, imu);
                self.next += 1;
                continue;
            }
            let Some(repeat) = self.repeat_s else { return };
            if self.cycle_start + repeat > t {
                return;
            }
            // Skip whole repetitions at once; the current one's due steps then apply in order.
            let cycles = ((t - self.cycle_start) / repeat).floor().max(1.0);
            self.cycle_start += cycles * repeat;
            self.next = 0;
            if self.steps.is_empty() {
                return;
            }
        }
    }
}

fn apply(step: &RigStep, imu: &mut SimulatedImu) {
    if let Some(p) = step.pose {
        imu.set_pose(p);
    }
    if step.still {
        let _ = imu.set_rotation(None);
    }
    if let Some(r) = step.rotation {
        if let Err(e) = imu.set_rotation(Some(r)) {
            tracing::warn!(error = %e, "schedule rotation refused");
        }
    }
    if let Some(t) = step.temp_c {
        imu.set_temperature(Some(t));
    }
    if step.temp_auto {
        imu.set_temperature(None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_imu::SimulatedConfig;

    fn step(at_s: f64) -> RigStep {
        RigStep {
            at_s,
            pose: None,
            rotation: None,
            still: false,
            temp_c: None,
            temp_auto: false,
        }
    }

    #[test]
    fn steps_apply_at_sample_time_and_repeat() {
        let mut imu = SimulatedImu::new(&SimulatedConfig {
            rate_hz: 10.0,
            ..SimulatedConfig::default()
        })
        .unwrap();
        let steps = vec![
            RigStep {
                pose: Some(Pose::new(90.0, 0.0)),
                ..step(0.5)
            },
            RigStep {
                rotation: Some(Rotation {
                    axis: [0.0, 0.0, 1.0],
                    rate_deg_s: 20.0,
                }),
                temp_c: Some(50.0),
                ..step(1.0)
            },
            RigStep {
                pose: Some(Pose::new(0.0, 0.0)),
                still: true,
                temp_auto: true,
                ..step(1.5)
            },
        ];
        validate(&steps, Some(2.0)).unwrap();
        let mut sched = Schedule::new(steps, Some(2.0));
        let mut log = Vec::new();
        for _ in 0..45 {
            sched.apply_due(&mut imu);
            let truth = imu.truth();
            log.push((imu.next_time(), truth));
            imu.next_sample();
        }
        let at = |t: f64| log.iter().find(|(x, _)| (x - t).abs() < 1e-9).unwrap().1;
        assert!(at(0.4).accel[2] > 9.0);
        assert!(at(0.5).accel[0] > 9.0);
        assert_eq!(at(1.0).gyro, [0.0, 0.0, 20.0]);
        assert_eq!(at(1.0).temp_c, 50.0);
        assert_eq!(at(1.6).gyro, [0.0; 3]);
        assert!(at(1.6).accel[2] > 9.0);
        assert_eq!(at(1.6).temp_c, 25.0);
        // Second repetition.
        assert!(at(2.4).accel[2] > 9.0);
        assert!(at(2.5).accel[0] > 9.0);
        assert_eq!(at(3.0).gyro, [0.0, 0.0, 20.0]);
        // Third repetition starts at 4.0; its first step (4.5) is still pending.
        assert!(at(4.0).accel[2] > 9.0 && at(4.4).accel[2] > 9.0);
    }

    #[test]
    fn invalid_schedules_name_the_key() {
        let e = validate(&[step(1.0), step(0.5)], None).unwrap_err();
        assert_eq!(e.0, "schedule[1].at_s");
        let e = validate(&[step(f64::NAN)], None).unwrap_err();
        assert_eq!(e.0, "schedule[0].at_s");
        let bad_rot = RigStep {
            rotation: Some(Rotation {
                axis: [0.0; 3],
                rate_deg_s: 1.0,
            }),
            ..step(0.0)
        };
        assert_eq!(
            validate(&[bad_rot], None).unwrap_err().0,
            "schedule[0].rotation"
        );
        assert_eq!(validate(&[step(3.0)], Some(2.0)).unwrap_err().0, "repeat_s");
        let both = RigStep {
            temp_c: Some(1.0),
            temp_auto: true,
            ..step(0.0)
        };
        assert_eq!(
            validate(&[both], None).unwrap_err().0,
            "schedule[0].temp_auto"
        );
    }
}
