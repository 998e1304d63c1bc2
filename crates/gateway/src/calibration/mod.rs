//! The gateway's calibration service (issue 10, `docs/calibration.md`, "The service"):
//! sessions of one node, sensor and triad, each run by the sans-IO session machine
//! `borelink_capture::Calibration`, fed the node's delivered samples ([`samples`]), its rig
//! driven by [`rig`], persisted in SQLite (`crate::store::calibrations`) and resumed after a
//! restart ([`service`]), served over the HTTP API (`crate::api::calibration`).
//!
//! This module owns the service's interface to the API: the requests ([`Request`], sent
//! through a [`CalibrationHandle`] with oneshot replies), their refusals ([`Refusal`]), and
//! the one conversion of a session (stored or live) into the contract's
//! [`CalibrationInfo`] and [`CalibrationResult`].

use borelink_api::calibration::{phase, state};
use borelink_api::{
    CalibrationInfo, CalibrationResult, ConfirmRequest, PushSummary, StationProgress,
};
use borelink_calib::Plan;
use tokio::sync::{mpsc, oneshot};

use crate::store::calibrations::{NewSession, SessionProgress, SessionRow, StoredPush};

pub mod rig;
pub mod samples;
pub mod service;

pub use rig::Rig;
pub use service::{start, ServiceConfig};

/// Log lines a session keeps (the API shows at most 50).
pub const LOG_LINES: usize = 50;

/// Why the service refused a request (the API maps each to its status code).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// 400.
    BadRequest(String),
    /// 404: no such live session (the API then looks in the store).
    NotFound,
    /// 409.
    Conflict(String),
    /// 422 `plan_refused`: the plan check's errors.
    PlanRefused {
        message: String,
        errors: Vec<String>,
    },
    /// 503: the service stopped.
    Unavailable,
}

/// A validated creation: the session to store, its parsed plan and rig.
#[derive(Debug)]
pub struct Create {
    pub session: NewSession,
    pub plan: Plan,
    pub rig: Rig,
}

/// A request to the service task.
#[derive(Debug)]
pub enum Request {
    Create {
        create: Box<Create>,
        reply: oneshot::Sender<Result<CalibrationInfo, Refusal>>,
    },
    /// A live session (`None`: not held by the service; read the store).
    Get {
        id: i64,
        reply: oneshot::Sender<Option<CalibrationInfo>>,
    },
    /// Every session the service holds.
    List {
        reply: oneshot::Sender<Vec<CalibrationInfo>>,
    },
    Confirm {
        id: i64,
        confirm: ConfirmRequest,
        reply: oneshot::Sender<Result<CalibrationInfo, Refusal>>,
    },
    Cancel {
        id: i64,
        reply: oneshot::Sender<Result<CalibrationInfo, Refusal>>,
    },
    /// A live session's result (`None`: not held by the service).
    Result {
        id: i64,
        reply: oneshot::Sender<Option<Result<CalibrationResult, Refusal>>>,
    },
}

/// The API's handle on the service.
#[derive(Clone, Debug)]
pub struct CalibrationHandle {
    tx: mpsc::Sender<Request>,
}

impl CalibrationHandle {
    pub(crate) fn new(tx: mpsc::Sender<Request>) -> Self {
        CalibrationHandle { tx }
    }

    /// Sends the request `make` builds around a reply channel and waits for the answer.
    pub async fn ask<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<T>) -> Request,
    ) -> Result<T, Refusal> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(make(tx))
            .await
            .map_err(|_| Refusal::Unavailable)?;
        rx.await.map_err(|_| Refusal::Unavailable)
    }
}

/// The push summary of a stored push step (none before a push id exists).
fn push_summary(p: &Option<StoredPush>) -> Option<PushSummary> {
    let p = p.as_ref()?;
    Some(PushSummary {
        id: p.id?,
        version: p.version?,
        state: p
            .outcome
            .clone()
            .unwrap_or_else(|| borelink_net::PushState::PENDING.to_string()),
    })
}

/// The contract's view of a session: stored fields, plus the live `station` when the
/// service runs it.
pub fn info(
    id: i64,
    s: &NewSession,
    p: &SessionProgress,
    station: Option<StationProgress>,
) -> CalibrationInfo {
    CalibrationInfo {
        id,
        node: s.node,
        sensor: s.sensor,
        triad: s.triad.as_str().to_string(),
        plan: s.plan_name.clone(),
        rig: s.rig.clone(),
        push: s.push,
        verify: s.verify,
        state: p.state.clone(),
        station,
        stations_done: p.stations_done,
        stations_total: p.stations_total,
        warnings: p.warnings.clone(),
        log: p.log.clone(),
        failure: p.failure.clone(),
        push_info: push_summary(&p.push),
        created_ms: s.created_ms,
        updated_ms: p.updated_ms,
    }
}

/// A stored session's info (not run by the service: finished, or not resumed yet).
pub fn stored_info(row: &SessionRow) -> CalibrationInfo {
    info(row.id, &row.session, &row.progress, None)
}

/// The result of a session: 409 before the solve.
pub fn result(id: i64, s: &NewSession, p: &SessionProgress) -> Result<CalibrationResult, Refusal> {
    let Some(report) = p.report.clone() else {
        return Err(Refusal::Conflict(format!(
            "calibration {id} has no result yet (state {})",
            p.state
        )));
    };
    Ok(CalibrationResult {
        session: id,
        node: s.node,
        sensor: s.sensor,
        triad: s.triad.as_str().to_string(),
        state: p.state.clone(),
        report,
        push: push_summary(&p.push),
        verify: p.verify.clone(),
        failure: p.failure.clone(),
    })
}

/// Whether a state name is final.
pub fn is_finished(state_name: &str) -> bool {
    state::FINISHED.contains(&state_name)
}

/// The API's phase name of a station in a session state: waiting for the rig, or the
/// capture's phase.
pub fn phase_name(awaiting_rig: bool, p: borelink_capture::Phase) -> &'static str {
    use borelink_capture::Phase;
    if awaiting_rig {
        return phase::AWAITING_RIG;
    }
    match p {
        Phase::Idle => phase::AWAITING_RIG,
        Phase::Settling => phase::SETTLING,
        Phase::WaitingForStillness => phase::WAITING_FOR_STILLNESS,
        Phase::Collecting | Phase::Done | Phase::Failed => phase::COLLECTING,
    }
}

#[cfg(test)]
mod tests;
