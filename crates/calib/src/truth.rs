//! Truth vectors for calibration stations: gravity from a known pitch and roll (robot arm /
//! tilt table) and a known rate about a known axis (turntable).

use crate::linalg::Vec3;

/// Standard gravity, m/s² (the default local gravity).
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// Gravity as seen by the sensor at pitch `pitch_deg` and roll `roll_deg` (degrees), scaled
/// by `g` (use `1.0` for units of g, [`STANDARD_GRAVITY`] or the local value for m/s²).
///
/// Convention of the seed paper's Table I: `x = sin p`, `y = sin r · cos p`,
/// `z = cos p · cos r`, so the level position (0, 0) reads `(0, 0, g)`.
pub fn gravity_truth(pitch_deg: f64, roll_deg: f64, g: f64) -> Vec3 {
    let p = pitch_deg.to_radians();
    let r = roll_deg.to_radians();
    let (sp, cp) = (libm::sin(p), libm::cos(p));
    let (sr, cr) = (libm::sin(r), libm::cos(r));
    [g * sp, g * sr * cp, g * cp * cr]
}

/// Direction of a turntable rotation. The seed paper counts clockwise as positive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Rotation {
    /// Clockwise: truth = `+rate · axis`.
    Clockwise,
    /// Anticlockwise: truth = `−rate · axis`.
    Anticlockwise,
}

/// Truth rate vector for a turntable station: `±rate · axis/|axis|` (sign by `direction`),
/// in the units of `rate` (deg/s by convention). `None` if the axis is zero or not finite.
pub fn turntable_truth(axis: Vec3, rate: f64, direction: Rotation) -> Option<Vec3> {
    let n = libm::sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
    if n.is_nan() || n <= 0.0 || !n.is_finite() || !rate.is_finite() {
        return None;
    }
    let s = match direction {
        Rotation::Clockwise => rate / n,
        Rotation::Anticlockwise => -rate / n,
    };
    Some([axis[0] * s, axis[1] * s, axis[2] * s])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_positions_round_to_the_printed_values() {
        // (pitch, roll) -> printed (x, y, z) in g, Table I of the seed paper. The table
        // rounds loosely (sin 10° = 0.1736 is printed 0.176 and 0.18), hence 5e-3.
        let t = gravity_truth(0.0, 10.0, 1.0);
        assert!((t[0]).abs() < 1e-15);
        assert!((t[1] - 0.176).abs() < 5e-3);
        assert!((t[1] - 0.173_648).abs() < 1e-6);
        assert!((t[2] - 0.985).abs() < 5e-4);
        let t = gravity_truth(-10.0, 0.0, 1.0);
        assert!((t[0] + 0.1736).abs() < 1e-4);
        let t = gravity_truth(0.0, 0.0, STANDARD_GRAVITY);
        assert_eq!(t, [0.0, 0.0, STANDARD_GRAVITY]);
        let t = gravity_truth(37.0, -61.0, 1.0);
        assert!(((t[0] * t[0] + t[1] * t[1] + t[2] * t[2]) - 1.0).abs() < 1e-14);
    }

    #[test]
    fn turntable_sign_and_normalisation() {
        assert_eq!(
            turntable_truth([0.0, 0.0, 2.0], 200.0, Rotation::Clockwise),
            Some([0.0, 0.0, 200.0])
        );
        assert_eq!(
            turntable_truth([1.0, 0.0, 0.0], 200.0, Rotation::Anticlockwise),
            Some([-200.0, 0.0, 0.0])
        );
        assert_eq!(turntable_truth([0.0; 3], 1.0, Rotation::Clockwise), None);
    }
}
