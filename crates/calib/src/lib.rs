//! borelink calibration math: the sensor model `measured = M·true + b` (with linear
//! temperature terms), the weighted least-squares solve of the seed paper's (6)–(11) with
//! diagnostics, truth helpers for tilt and turntable stations, the correction stage
//! `M⁻¹(measured − b)` a node's firmware runs, the parameter-set file type, and an
//! Allan-variance helper, calibration plans (stations, capture settings, the check
//! before capture), and the orientation refinement of accelerometer stations whose truth
//! direction is off nominal (`orient`, estimated jointly with `M` and `b`), the
//! known-angle gyroscope solve (`known_angle`: rates integrated over turns through known
//! angles, plus static stations), and the fixture-free calibration of a raw record
//! (`static_detect` finds its static intervals, `fixture_free` solves the accelerometer by
//! `|a| = g` and the gyroscope by the gravity direction across the rotations).
//!
//! Builds without `std` (`--no-default-features`): everything but TOML (de)serialisation
//! of [`ParamFile`] is available on a microcontroller with an allocator.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]
// Index loops mirror the matrix formulas; iterator chains would obscure them.
#![allow(clippy::needless_range_loop)]

extern crate alloc;

pub mod allan;
pub mod design;
pub mod diagnostics;
pub mod fixture_free;
#[cfg(feature = "std")]
#[doc(hidden)]
pub mod fuzz_entry;
pub mod known_angle;
pub mod linalg;
mod lm;
pub mod model;
pub mod orient;
mod outliers;
pub mod paramfile;
pub mod params;
pub mod plan;
pub mod report;
pub mod solve;
pub mod static_detect;
pub mod station;
pub mod truth;

pub use allan::{fit_noise, overlapping_adev, AllanPoint, NoiseFit};
pub use design::DesignAnalysis;
pub use diagnostics::{CorrelatedPair, StationResidual, Warning};
pub use known_angle::{
    analyse_turns, solve_known_angle, AngleIntegrator, KnownAngleError, KnownAngleSolution,
    TurnRecord, TurnResidual,
};
pub use linalg::{Mat3, Vec3};
pub use model::{condition_number, CorrectionError, Corrector, TriadParams, SINGULAR_CONDITION};
pub use orient::{Orientation, StationOrientation};
pub use paramfile::{ParamFile, ParamFileError, Provenance, Triad, PARAM_FORMAT};
pub use params::Param;
pub use plan::{
    Plan, PlanCheck, PlanError, PlanStation, PlannedStation, PoseHint, RigStep, StationKind,
    Stillness,
};
pub use report::{ReportCorrelation, ReportStation, SolveReport};
pub use solve::{solve, ParamStd, Solution, SolveError, SolveOptions, TemperatureModel, Weighting};
pub use station::{Station, StationBuilder};
pub use truth::{gravity_truth, turntable_truth, Rotation, STANDARD_GRAVITY};
