//! The fixture-free path of a calibration session (a plan of `kind = "unknown"` stations,
//! issue 12 item 4): the solve of the captured still poses by the gravity magnitude
//! ([`borelink_calib::fixture_free::solve_accel_poses`], the stations' means weighted by
//! their covariances, the plan's `gravity`) into the same [`Solved`] the push path signs,
//! and the verification by the gravity magnitude at fresh unknown poses
//! ([`VerifyReport::from_magnitudes`]). The stations are captured exactly like pose
//! stations; only these two steps differ.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;

use borelink_calib::fixture_free::{poses_report, solve_accel_poses, FixtureFreeOptions};
use borelink_calib::{Plan, SolveReport, Station};

use super::Solved;
use crate::verify::{VerifyError, VerifyReport};

/// Solve the captured poses; the fit's warnings go into the report's `warnings`. The
/// error is the message of a refused fit (too few poses, rank deficient...).
pub(super) fn solve(plan: &Plan, stations: &[Station]) -> Result<Solved, String> {
    let opts = FixtureFreeOptions {
        gravity: plan.gravity,
        ..FixtureFreeOptions::default()
    };
    let (fit, fits, warnings) = solve_accel_poses(stations, &opts).map_err(|e| e.to_string())?;
    let warnings: Vec<String> = warnings.iter().map(|w| format!("{w}")).collect();
    let report: SolveReport = poses_report(&fit, &fits, stations, plan.gravity, warnings);
    Ok(Solved {
        report,
        params: fit.params,
    })
}

/// The verification report by the gravity magnitude.
pub(super) fn verify(
    plan: &Plan,
    raw: &[Station],
    corrected: &[Station],
    version: u64,
) -> Result<VerifyReport, VerifyError> {
    VerifyReport::from_magnitudes(raw, corrected, plan.gravity, version)
}
