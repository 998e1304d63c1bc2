//! Fixture-free plans (`kind = "unknown"` stations, issue 12 item 4): the rig's lines and
//! the operator's sentence for an unknown still pose, the rule that a plan is either all
//! unknown poses or all known truths, the derived verification poses, and the plan check
//! of such a plan (pose count, and what the pose hints predict about the parameters).
//!
//! A hint (`pitch`, `roll`, `yaw`) is only ever the instruction and the check's
//! prediction: the solve ([`crate::fixture_free::solve_accel_poses`]) never sees it.

use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;

use super::{signed, Plan, PlanCheck, PlanStation, PoseHint, StationKind};
use crate::fixture_free::{
    solve_accel_poses, FixtureFreeOptions, FixtureFreeWarning, MIN_INTERVALS, RECOMMENDED_INTERVALS,
};
use crate::linalg::Vec3;
use crate::station::Station;
use crate::truth::gravity_truth;

/// A hinted pose "sees gravity" along an axis when its unit gravity component there is at
/// least this (30° from horizontal).
pub const BOTH_WAYS_COMPONENT: f64 = 0.5;
/// The hinted gravity directions are "nearly coplanar" when the smallest eigenvalue of
/// their mean outer product is below this ((sin 10°)²: every direction within about 10°
/// of one plane).
pub const COPLANAR_EIGENVALUE: f64 = 0.030_153_689_607_045_8;

/// True if there are stations and all are [`StationKind::Unknown`].
pub(super) fn all_unknown(stations: &[PlanStation]) -> bool {
    !stations.is_empty()
        && stations
            .iter()
            .all(|s| matches!(s.kind, StationKind::Unknown { .. }))
}

fn hint_of(s: &PlanStation) -> Option<PoseHint> {
    match s.kind {
        StationKind::Unknown { hint } => hint,
        _ => None,
    }
}

fn hint_dir(h: &PoseHint) -> Vec3 {
    gravity_truth(h.pitch_deg, h.roll_deg, 1.0)
}

/// The control socket lines: with a hint the rig is set to it (`still`, `pose`), without
/// one only `still` (a real string is stood by hand).
pub(super) fn stand_lines(sensor: &str, hint: Option<PoseHint>) -> Vec<String> {
    let mut out = alloc::vec![format!("still {sensor}")];
    if let Some(h) = hint {
        out.push(format!(
            "pose {sensor} {} {} {}",
            h.pitch_deg, h.roll_deg, h.yaw_deg
        ));
    }
    out
}

/// The operator's sentence.
pub(super) fn stand_sentence(hint: Option<PoseHint>) -> String {
    match hint {
        Some(h) => {
            let mut s = format!(
                "stand the string at about pitch {}°, roll {}°",
                signed(h.pitch_deg),
                signed(h.roll_deg)
            );
            if h.yaw_deg != 0.0 {
                s.push_str(&format!(", yaw {}°", signed(h.yaw_deg)));
            }
            s.push_str(" and hold it still");
            s
        }
        None => String::from(
            "stand the string at a new angle, unlike the ones before, and hold it still",
        ),
    }
}

/// The derived verification poses of a fixture-free plan: the eight tilts of
/// [`super::default_verify`] as unknown poses with those hints, less any within 1° of a
/// plan station's hint.
pub(super) fn default_verify(stations: &[PlanStation]) -> Vec<PlanStation> {
    let cos1 = libm::cos(1f64.to_radians());
    let mut out = Vec::new();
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
        let h = PoseHint {
            pitch_deg: p,
            roll_deg: r,
            yaw_deg: 0.0,
        };
        let d = hint_dir(&h);
        let near = stations.iter().filter_map(hint_of).any(|o| {
            let u = hint_dir(&o);
            d[0] * u[0] + d[1] * u[1] + d[2] * u[2] > cos1
        });
        if !near {
            out.push(PlanStation {
                label: format!("verify p{p} r{r}"),
                kind: StationKind::Unknown { hint: Some(h) },
            });
        }
    }
    out
}

/// The check of a fixture-free plan ([`Plan::check`] for it): fewer than
/// [`MIN_INTERVALS`] poses refused (nine parameters and one degree of freedom), fewer than
/// [`RECOMMENDED_INTERVALS`] warned; with a hint on every station, the hints' prediction:
/// an axis that never sees gravity both ways, nearly coplanar directions, and the
/// fixture-free fit run on the hinted poses measured exactly (its ill-conditioning and
/// correlated-pair warnings, or its refusal, as a warning: the real poses differ from the
/// hints).
pub(super) fn check(plan: &Plan) -> PlanCheck {
    let mut out = PlanCheck {
        errors: Vec::new(),
        warnings: Vec::new(),
        n_params: 0,
        condition_number: None,
        correlated: Vec::new(),
    };
    let n = plan.expanded().len();
    if n < MIN_INTERVALS {
        out.errors.push(format!(
            "a fixture-free plan needs at least {MIN_INTERVALS} poses (9 parameters: b and \
             the lower-triangular M, and one degree of freedom for their errors); it has {n}"
        ));
        return out;
    }
    out.n_params = 9;
    if n < RECOMMENDED_INTERVALS {
        out.warnings.push(format!(
            "only {n} poses: {RECOMMENDED_INTERVALS} or more in different orientations are \
             recommended"
        ));
    }
    let hints: Vec<PoseHint> = plan.stations.iter().filter_map(hint_of).collect();
    if hints.len() != plan.stations.len() {
        out.warnings.push(format!(
            "{} of {} poses have no hint (pitch, roll): the check cannot predict whether the \
             poses determine the parameters; stand the string at widely different angles \
             (inclinations from 0° to 180°, several tool faces)",
            plan.stations.len() - hints.len(),
            plan.stations.len()
        ));
        return out;
    }
    let dirs: Vec<Vec3> = hints.iter().map(hint_dir).collect();
    let one_way: Vec<&str> = (0..3)
        .filter(|&k| {
            let up = dirs.iter().any(|d| d[k] >= BOTH_WAYS_COMPONENT);
            let down = dirs.iter().any(|d| d[k] <= -BOTH_WAYS_COMPONENT);
            !(up && down)
        })
        .map(|k| ["x", "y", "z"][k])
        .collect();
    if !one_way.is_empty() {
        out.warnings.push(format!(
            "the pose hints never point the {} axis at least 30° towards gravity both ways \
             (up and down): its bias and scale are poorly separated; add poses with it up and \
             with it down",
            one_way.join(", ")
        ));
    }
    if smallest_eigenvalue(&dirs) < COPLANAR_EIGENVALUE {
        out.warnings.push(String::from(
            "the pose hints are nearly coplanar (every gravity direction within about 10° of \
             one plane): the axis normal to it is hardly excited; tilt the string out of that \
             plane",
        ));
    }
    // The fit on the hinted poses measured exactly (isotropic noise: the condition number
    // and correlations do not depend on its size).
    let g = plan.gravity;
    let samples = plan.samples.max(2) as usize;
    let var = (1e-3 * g) * (1e-3 * g);
    let cov = [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, var]];
    let poses: Vec<Station> = plan
        .stations
        .iter()
        .zip(&dirs)
        .map(|(s, d)| {
            Station::from_summary(
                s.label.clone(),
                [0.0; 3],
                [g * d[0], g * d[1], g * d[2]],
                cov,
                samples,
            )
        })
        .collect();
    let opts = FixtureFreeOptions {
        gravity: g,
        ..FixtureFreeOptions::default()
    };
    match solve_accel_poses(&poses, &opts) {
        Ok((fit, _, warnings)) => {
            out.condition_number = Some(fit.condition_number);
            for w in warnings {
                if matches!(
                    w,
                    FixtureFreeWarning::IllConditioned { .. }
                        | FixtureFreeWarning::Correlated { .. }
                ) {
                    out.warnings.push(format!("at the hinted poses: {w}"));
                }
            }
        }
        Err(e) => out.warnings.push(format!(
            "the hinted poses would not determine the parameters ({e}); stand the string at \
             more varied angles"
        )),
    }
    out
}

/// Smallest eigenvalue of the mean outer product of unit vectors.
fn smallest_eigenvalue(dirs: &[Vec3]) -> f64 {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for d in dirs {
        let v = nalgebra::Vector3::new(d[0], d[1], d[2]);
        m += v * v.transpose();
    }
    m /= dirs.len().max(1) as f64;
    m.symmetric_eigenvalues().min()
}

#[cfg(feature = "std")]
pub(super) use file::{check_file, check_verify};

#[cfg(feature = "std")]
mod file {
    use super::*;
    use crate::plan::Ctx;
    use crate::plan::PlanError;

    /// A plan is either fixture-free (every station unknown) or of known truths; a
    /// fixture-free plan has no temperature set points (its model is constant).
    pub(in crate::plan) fn check_file(
        c: &Ctx<'_>,
        stations: &[PlanStation],
        fixture_free: bool,
        temps: &[f64],
    ) -> Result<(), PlanError> {
        let any_unknown = stations
            .iter()
            .any(|s| matches!(s.kind, StationKind::Unknown { .. }));
        if any_unknown && !fixture_free {
            let (i, s) = stations
                .iter()
                .enumerate()
                .find(|(_, s)| !matches!(s.kind, StationKind::Unknown { .. }))
                .unwrap_or((0, &stations[0]));
            return Err(c.serr(
                "station",
                i,
                &s.label,
                "kind",
                "a plan is either fixture-free (every station kind = \"unknown\") or of known \
                 truths: mixing is refused (known truths would fix the frame that the \
                 fixture-free solve fixes by its convention)",
            ));
        }
        if fixture_free && !temps.is_empty() {
            return Err(c.err(
                "temperatures_c",
                "a fixture-free plan fits the constant model only (no temperature terms)",
            ));
        }
        Ok(())
    }

    /// A fixture-free plan verifies at unknown poses, a plan of known truths at known
    /// ones; an unknown verification pose must not repeat a plan station's hint.
    pub(in crate::plan) fn check_verify(
        c: &Ctx<'_>,
        i: usize,
        s: &PlanStation,
        stations: &[PlanStation],
        fixture_free: bool,
    ) -> Result<(), PlanError> {
        let unknown = matches!(s.kind, StationKind::Unknown { .. });
        let reason = match (fixture_free, unknown) {
            (true, false) => "a fixture-free plan verifies at unknown poses (kind = \"unknown\")",
            (false, true) => "unknown-pose verification needs a fixture-free plan",
            _ => "",
        };
        if !reason.is_empty() {
            return Err(c.serr("verify", i, &s.label, "kind", reason));
        }
        if let Some(h) = hint_of(s) {
            if stations.iter().filter_map(hint_of).any(|o| o == h) {
                return Err(c.serr(
                    "verify",
                    i,
                    &s.label,
                    "",
                    "repeats a calibration station's pose; verification needs new ones",
                ));
            }
        }
        Ok(())
    }
}
