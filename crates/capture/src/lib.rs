//! borelink calibration capture, sans-IO: turns a node's delivered raw sample stream into
//! calibration stations, without sockets, clocks or threads.
//!
//! - [`StationCapture`] captures one station: after the rig is in place it waits for the
//!   settle time, then for stillness (windowed standard deviations below the spec's
//!   thresholds), then collects N samples into a [`borelink_calib::Station`]. Motion during
//!   collection, a sequence gap, a node restart, a non-finite sample or silence make it
//!   re-capture the station; a station that never settles or never completes fails with a
//!   message after its timeout.
//! - [`SessionCapture`] sequences the stations of a plan: it says what the rig must do next
//!   ([`SessionEvent::Instruct`]), runs each station once the caller confirms the rig is
//!   ready, and ends with every captured station or a failure. It can be resumed at a station
//!   index with the stations already captured, and cancelled.
//!
//! - [`TurnCapture`] captures one known-angle turn: it integrates the gyroscope over a
//!   window that starts with samples measured before the rig was told to turn and ends
//!   with a still window after the turn's expected end, and re-does the turn on a gap, a
//!   restart, motion before it, a turn that never ends or an angle grossly off the plan's.
//!
//! - [`Calibration`] runs one calibration session end to end on top of them: the plan's
//!   stations from the raw output, the solve, the push (asked of the host), and
//!   verification from the raw and then the node's corrected output, with resume after a
//!   host restart ([`calibration`]).
//!
//! All follow the quinn-proto pattern of `borelink-net`: the caller feeds input with the
//! current monotonic time ([`Instant`]), calls `handle_timeout` when `poll_timeout` has
//! passed, and drains `poll_event`. The same code runs in the gateway daemon, the simulator
//! and (issue 16) node firmware: the crate builds without `std` (`--no-default-features`,
//! `alloc` only).
//!
//! Memory: a station keeps its stillness window (at most [`MAX_WINDOW`] samples of six
//! values) and O(1) running sums for the collected samples (Welford), never the N samples.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]
// Index loops mirror the per-axis formulas.
#![allow(clippy::needless_range_loop)]

extern crate alloc;

pub mod calibration;
pub mod clock;
mod continuity;
pub mod session;
pub mod spec;
pub mod station;
pub mod time;
pub mod turn;
pub mod verify;
mod window;

#[cfg(test)]
mod testutil;

pub use calibration::{
    station_spec, Calibration, CalibrationError, CalibrationSpec, CurrentStation, Event,
    FailureKind, PushOutcome, PushProgress, Resume, SampleKind, Solved, Stage, State, StreamSample,
    OUTPUT_SWITCH_RETRIES, OUTPUT_SWITCH_TIMEOUT,
};
pub use clock::MeasuredClock;
pub use session::{PlannedStation, SessionCapture, SessionError, SessionEvent, SessionPhase};
pub use spec::{SpecError, StationSpec, TurnSpec, MAX_WINDOW};
pub use station::{
    CaptureEvent, CaptureSample, CapturedStation, Exceedance, Failure, Phase, Recapture,
    SampleRange, StationCapture,
};
pub use time::{Duration, Instant};
pub use turn::TurnCapture;
pub use verify::{
    Agreement, AxisError, MagnitudeCheck, MagnitudeStation, VerifyError, VerifyReport,
    VerifyStation,
};
