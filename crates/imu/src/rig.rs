//! The calibration rig the simulated sensor is mounted on: a pose (pitch, roll, yaw) that sets
//! the gravity direction in the sensor frame by the seed paper's Table I convention
//! (`x = sin p`, `y = sin r·cos p`, `z = cos p·cos r`, times local g), and an optional
//! turntable rotation (axis in the sensor frame + rate in deg/s). While the turntable turns,
//! the gravity vector seen by the sensor rotates with it (`dv/dt = −ω × v`), so a rotation
//! about a vertical axis keeps gravity fixed and any other axis sweeps it. A **turn**
//! ([`Turn`], the control socket's `turn` line) rotates through a known angle at a rate and
//! then stops: the truth rate is the turn's for `angle/rate` seconds, zero after; the mean
//! rate over a sample interval ([`Rig::mean_gyro`]) is what a sample reports, so the
//! samples integrate to the angle exactly. Earth rate is not
//! modelled. This is the "known truth" a calibration run is checked against.

use serde::{Deserialize, Serialize};

use crate::config::ConfigError;

/// A rig orientation in degrees. Yaw does not change the gravity vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Pose {
    /// Pitch p, degrees.
    pub pitch_deg: f64,
    /// Roll r, degrees.
    pub roll_deg: f64,
    /// Yaw, degrees (kept for the record; gravity does not depend on it).
    pub yaw_deg: f64,
}

impl Pose {
    /// A pose from pitch and roll in degrees (yaw 0).
    pub fn new(pitch_deg: f64, roll_deg: f64) -> Self {
        Pose {
            pitch_deg,
            roll_deg,
            yaw_deg: 0.0,
        }
    }

    /// Unit gravity direction in the sensor frame (Table I): `[sin p, sin r·cos p, cos p·cos r]`.
    pub fn gravity_direction(&self) -> [f64; 3] {
        let p = self.pitch_deg.to_radians();
        let r = self.roll_deg.to_radians();
        [p.sin(), r.sin() * p.cos(), p.cos() * r.cos()]
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        if self.pitch_deg.is_finite() && self.roll_deg.is_finite() && self.yaw_deg.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                key: "pose".into(),
                reason: "angles must be finite".into(),
            })
        }
    }
}

/// A turntable rotation: `rate_deg_s` about `axis` (sensor frame; normalised on use).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rotation {
    /// Rotation axis in the sensor frame (any non-zero length).
    pub axis: [f64; 3],
    /// Rate in deg/s (negative: the other way round).
    pub rate_deg_s: f64,
}

impl Rotation {
    /// The angular-rate vector in deg/s, sensor frame.
    pub fn rate_vector(&self) -> [f64; 3] {
        let n = norm(self.axis);
        self.axis.map(|a| a / n * self.rate_deg_s)
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let n = norm(self.axis);
        if n.is_finite() && n > 1e-12 && self.rate_deg_s.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                key: "rotation".into(),
                reason: "axis must be a finite non-zero vector and rate finite".into(),
            })
        }
    }
}

/// A turn through a known angle: `angle_deg` (signed, clockwise positive like a rate)
/// about `axis` (sensor frame) at `rate_deg_s` (> 0), then still.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Turn {
    /// Rotation axis in the sensor frame (any non-zero length).
    pub axis: [f64; 3],
    /// Signed angle, degrees (non-zero).
    pub angle_deg: f64,
    /// Rate, deg/s (> 0).
    pub rate_deg_s: f64,
}

impl Turn {
    /// Seconds the turn takes, `|angle| / rate`.
    pub fn duration_s(&self) -> f64 {
        self.angle_deg.abs() / self.rate_deg_s
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let n = norm(self.axis);
        let ok = n.is_finite()
            && n > 1e-12
            && self.angle_deg.is_finite()
            && self.angle_deg != 0.0
            && self.angle_deg.abs() <= 36_000.0
            && self.rate_deg_s.is_finite()
            && self.rate_deg_s > 0.0
            && self.rate_deg_s <= 10_000.0;
        if ok {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                key: "turn".into(),
                reason: "axis must be a finite non-zero vector, the angle finite, non-zero and \
                         at most 36000°, the rate finite in (0, 10000] deg/s"
                    .into(),
            })
        }
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The rig state: gravity direction in the sensor frame and the turntable rate.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    gravity: f64,
    pose: Pose,
    dir: [f64; 3],
    rotation: Option<Rotation>,
    /// With a turn: the angle still to go, degrees (> 0); the turn's rotation is `rotation`.
    turn_left_deg: Option<f64>,
}

impl Rig {
    /// A still rig in `pose` under local gravity `gravity` (m/s²).
    pub fn new(gravity: f64, pose: Pose) -> Self {
        Rig {
            gravity,
            pose,
            dir: pose.gravity_direction(),
            rotation: None,
            turn_left_deg: None,
        }
    }

    /// Move the rig to a new pose (resets the gravity direction to the pose's). A pose with
    /// a non-finite angle is refused and the rig stays where it was.
    pub fn try_set_pose(&mut self, pose: Pose) -> Result<(), ConfigError> {
        pose.validate()?;
        self.pose = pose;
        self.dir = pose.gravity_direction();
        Ok(())
    }

    /// [`Self::try_set_pose`], ignoring a refused (non-finite) pose.
    pub fn set_pose(&mut self, pose: Pose) {
        let _ = self.try_set_pose(pose);
    }

    /// The last pose set.
    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// Start (Some) or stop (None) the turntable. An invalid rotation (zero axis, non-finite)
    /// is refused with an error and the rig keeps its previous state.
    pub fn set_rotation(&mut self, rotation: Option<Rotation>) -> Result<(), ConfigError> {
        if let Some(r) = &rotation {
            r.validate()?;
        }
        self.rotation = rotation;
        self.turn_left_deg = None;
        Ok(())
    }

    /// Start a turn through a known angle (replacing any rotation or turn); the rig stops
    /// by itself once the angle is done. An invalid turn is refused and the rig keeps its
    /// previous state.
    pub fn start_turn(&mut self, turn: Turn) -> Result<(), ConfigError> {
        turn.validate()?;
        self.rotation = Some(Rotation {
            axis: turn.axis,
            rate_deg_s: turn.rate_deg_s.copysign(turn.angle_deg),
        });
        self.turn_left_deg = Some(turn.angle_deg.abs());
        Ok(())
    }

    /// A turn is in progress.
    pub fn turning(&self) -> bool {
        self.turn_left_deg.is_some()
    }

    /// The mean true angular rate over the next `dt` seconds, deg/s: the rate, or for a turn
    /// ending within `dt` the rate times the share of `dt` it still turns.
    pub fn mean_gyro(&self, dt: f64) -> [f64; 3] {
        let w = self.true_gyro();
        match (self.turn_left_deg, self.rotation) {
            (Some(left), Some(r)) if dt > 0.0 => {
                let share = (left / (r.rate_deg_s.abs() * dt)).min(1.0);
                w.map(|x| x * share)
            }
            _ => w,
        }
    }

    /// The current turntable rotation.
    pub fn rotation(&self) -> Option<Rotation> {
        self.rotation
    }

    /// True specific force in the sensor frame, m/s².
    pub fn true_accel(&self) -> [f64; 3] {
        self.dir.map(|d| d * self.gravity)
    }

    /// True angular rate in the sensor frame, deg/s.
    pub fn true_gyro(&self) -> [f64; 3] {
        self.rotation.map_or([0.0; 3], |r| r.rate_vector())
    }

    /// Advance the rig by `dt` seconds: rotate the gravity direction by the turntable.
    pub fn step(&mut self, dt: f64) {
        let Some(rot) = self.rotation else { return };
        let n = norm(rot.axis);
        let k = rot.axis.map(|a| a / n);
        // A turn turns only through the angle it has left, then stops.
        let mut turned_dt = dt;
        if let Some(left) = self.turn_left_deg {
            let step_deg = rot.rate_deg_s.abs() * dt;
            if step_deg >= left {
                turned_dt = left / rot.rate_deg_s.abs();
                self.rotation = None;
                self.turn_left_deg = None;
            } else {
                self.turn_left_deg = Some(left - step_deg);
            }
        }
        // A world-fixed vector seen from the rotating body turns by −ω·dt.
        let theta = -(rot.rate_deg_s * turned_dt).to_radians();
        let (s, c) = theta.sin_cos();
        let v = self.dir;
        let kxv = [
            k[1] * v[2] - k[2] * v[1],
            k[2] * v[0] - k[0] * v[2],
            k[0] * v[1] - k[1] * v[0],
        ];
        let kdv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
        let mut out = [0.0; 3];
        for i in 0..3 {
            out[i] = v[i] * c + kxv[i] * s + k[i] * kdv * (1.0 - c);
        }
        // Renormalise so rounding never drifts the magnitude.
        let n = norm(out);
        self.dir = out.map(|x| x / n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_one_convention() {
        let d = Pose::new(10.0, 0.0).gravity_direction();
        assert!((d[0] - 0.1736).abs() < 1e-4 && d[1].abs() < 1e-12 && (d[2] - 0.9848).abs() < 1e-4);
        let d = Pose::new(0.0, -10.0).gravity_direction();
        assert!(d[0].abs() < 1e-12 && (d[1] + 0.1736).abs() < 1e-4);
        let d = Pose::new(10.0, 10.0).gravity_direction();
        assert!((d[1] - 0.1710).abs() < 1e-4 && (d[2] - 0.9698).abs() < 1e-4);
        // Unit length for any pitch/roll.
        let d = Pose::new(37.0, -122.0).gravity_direction();
        assert!(((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn vertical_turntable_keeps_gravity_horizontal_one_sweeps_it() {
        let mut rig = Rig::new(9.8, Pose::default());
        rig.set_rotation(Some(Rotation {
            axis: [0.0, 0.0, 2.0],
            rate_deg_s: 90.0,
        }))
        .unwrap();
        assert_eq!(rig.true_gyro(), [0.0, 0.0, 90.0]);
        rig.step(0.5);
        assert!((rig.true_accel()[2] - 9.8).abs() < 1e-12);
        // About x at 90 deg/s for 1 s: gravity (0,0,1) -> (0,1,0) seen from the body.
        rig.set_rotation(Some(Rotation {
            axis: [1.0, 0.0, 0.0],
            rate_deg_s: 90.0,
        }))
        .unwrap();
        for _ in 0..100 {
            rig.step(0.01);
        }
        let a = rig.true_accel();
        assert!(
            a[0].abs() < 1e-9 && (a[1] - 9.8).abs() < 1e-9 && a[2].abs() < 1e-9,
            "{a:?}"
        );
        assert!(rig
            .set_rotation(Some(Rotation {
                axis: [0.0; 3],
                rate_deg_s: 1.0
            }))
            .is_err());
    }

    #[test]
    fn a_turn_goes_through_its_angle_and_stops() {
        let mut rig = Rig::new(9.8, Pose::default());
        // 90° about x at 40 °/s: 2.25 s, not a whole number of 0.1 s steps.
        rig.start_turn(Turn {
            axis: [2.0, 0.0, 0.0],
            angle_deg: -90.0,
            rate_deg_s: 40.0,
        })
        .unwrap();
        assert!(rig.turning());
        let dt = 0.1;
        let mut angle = 0.0;
        for _ in 0..30 {
            angle += rig.mean_gyro(dt)[0] * dt;
            rig.step(dt);
        }
        assert!(!rig.turning());
        assert_eq!(rig.true_gyro(), [0.0; 3]);
        assert!((angle + 90.0).abs() < 1e-9, "{angle}");
        // Gravity (0,0,1) turned −90° about x: seen from the body it is (0,−1,0).
        let a = rig.true_accel();
        assert!(
            a[0].abs() < 1e-9 && (a[1] + 9.8).abs() < 1e-9 && a[2].abs() < 1e-9,
            "{a:?}"
        );
        for bad in [
            Turn {
                axis: [0.0; 3],
                angle_deg: 90.0,
                rate_deg_s: 10.0,
            },
            Turn {
                axis: [1.0, 0.0, 0.0],
                angle_deg: 0.0,
                rate_deg_s: 10.0,
            },
            Turn {
                axis: [1.0, 0.0, 0.0],
                angle_deg: 90.0,
                rate_deg_s: -10.0,
            },
            Turn {
                axis: [1.0, 0.0, 0.0],
                angle_deg: f64::NAN,
                rate_deg_s: 10.0,
            },
        ] {
            assert!(rig.start_turn(bad).is_err(), "{bad:?}");
        }
        // `still` (no rotation) ends a turn.
        rig.start_turn(Turn {
            axis: [0.0, 0.0, 1.0],
            angle_deg: 360.0,
            rate_deg_s: 90.0,
        })
        .unwrap();
        rig.set_rotation(None).unwrap();
        assert!(!rig.turning());
    }
}
