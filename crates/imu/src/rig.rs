//! The calibration rig the simulated sensor is mounted on: a pose (pitch, roll, yaw) that sets
//! the gravity direction in the sensor frame by the seed paper's Table I convention
//! (`x = sin p`, `y = sin r·cos p`, `z = cos p·cos r`, times local g), and an optional
//! turntable rotation (axis in the sensor frame + rate in deg/s). While the turntable turns,
//! the gravity vector seen by the sensor rotates with it (`dv/dt = −ω × v`), so a rotation
//! about a vertical axis keeps gravity fixed and any other axis sweeps it. Earth rate is not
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
}

impl Rig {
    /// A still rig in `pose` under local gravity `gravity` (m/s²).
    pub fn new(gravity: f64, pose: Pose) -> Self {
        Rig {
            gravity,
            pose,
            dir: pose.gravity_direction(),
            rotation: None,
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
        Ok(())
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
        // A world-fixed vector seen from the rotating body turns by −ω·dt.
        let theta = -(rot.rate_deg_s * dt).to_radians();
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
}
