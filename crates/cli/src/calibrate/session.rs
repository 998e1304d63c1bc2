//! Following one calibration session at the gateway to its end (shared by `borelink
//! calibrate` and `borelink demo`): bounded polling of `GET /api/v1/calibrations/{id}`,
//! re-attaching through a gateway restart for a bounded time (said once), confirming
//! stations of a `prompt` rig when the [`Watcher`] says the operator has set them, and
//! reading the result (`/result`) once the session is finished.

use std::time::{Duration, Instant};

use borelink_api::calibration::{phase, state};
use borelink_api::{CalibrationInfo, CalibrationResult, ConfirmRequest, StationProgress};
use reqwest::StatusCode;

use crate::client::{Client, ClientError};

/// How a session is followed.
#[derive(Clone, Copy, Debug)]
pub struct Follow {
    /// Time between two reads of the session.
    pub poll: Duration,
    /// Overall bound: a session still running after this is [`End::TimedOut`].
    pub timeout: Duration,
    /// The gateway unreachable for this long without a break is an error.
    pub reconnect_for: Duration,
}

/// What the operator of a `prompt` rig has done about the current station.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Confirm {
    /// Not confirmed (yet).
    Waiting,
    /// The rig is set for this station.
    Confirmed,
    /// No confirmation can ever come (standard input closed).
    Impossible,
}

/// The display (and, for a `prompt` rig, the operator) of a followed session.
pub trait Watcher {
    /// Every answer of the gateway about the session, in order.
    fn update(&mut self, info: &CalibrationInfo);
    /// A line about the following itself (reachability, a refused confirm).
    fn note(&mut self, message: &str);
    /// A `prompt` rig awaits `station`: has the operator set it?
    fn confirm(&mut self, _station: &StationProgress) -> Confirm {
        Confirm::Waiting
    }
    /// Stop following (Ctrl-C, the demo ending).
    fn stop(&self) -> bool;
}

/// How following ended.
#[derive(Debug)]
pub enum End {
    /// The session is finished (`done`, `failed` or `cancelled`); its result when it was
    /// solved.
    Finished {
        info: CalibrationInfo,
        result: Option<Box<CalibrationResult>>,
    },
    /// `Follow::timeout` passed with the session still running.
    TimedOut(CalibrationInfo),
    /// The watcher asked to stop, or the operator can never confirm (the reason).
    Interrupted {
        info: CalibrationInfo,
        reason: String,
    },
}

/// Keeps calling through a gateway restart for a bounded time, saying so once per outage.
struct Reconnect {
    id: i64,
    patience: Duration,
    since: Option<Instant>,
}

impl Reconnect {
    /// A failed call: `Ok` to retry, `Err` to give up.
    fn failed(&mut self, e: ClientError, w: &mut dyn Watcher) -> Result<(), ClientError> {
        // Down, or up but its service not (yet) running: both pass with a restart.
        let transient = matches!(e, ClientError::Unreachable { .. })
            || e.status() == Some(StatusCode::SERVICE_UNAVAILABLE);
        if !transient {
            return Err(e);
        }
        let since = *self.since.get_or_insert_with(|| {
            w.note(&format!(
                "session {}: {e}; retrying for up to {:.0} s (a restarted gateway resumes the session)",
                self.id,
                self.patience.as_secs_f64()
            ));
            Instant::now()
        });
        if since.elapsed() >= self.patience {
            return Err(e);
        }
        Ok(())
    }

    fn answered(&mut self, w: &mut dyn Watcher, info: &CalibrationInfo) {
        if let Some(since) = self.since.take() {
            w.note(&format!(
                "session {}: gateway reachable again after {:.1} s; the session is {}",
                self.id,
                since.elapsed().as_secs_f64(),
                info.state
            ));
        }
    }
}

/// The station a `prompt` rig waits for, if the session waits for the operator.
fn awaiting_operator(info: &CalibrationInfo) -> Option<&StationProgress> {
    let st = info.station.as_ref()?;
    (info.rig == "prompt" && info.state == state::AWAITING_RIG && st.phase == phase::AWAITING_RIG)
        .then_some(st)
}

/// Follows session `id` until it is finished, the watcher stops, or the timeout passes.
pub async fn follow(
    client: &Client,
    id: i64,
    opts: &Follow,
    w: &mut dyn Watcher,
) -> Result<End, ClientError> {
    let start = Instant::now();
    let mut link = Reconnect {
        id,
        patience: opts.reconnect_for,
        since: None,
    };
    // The station the operator confirmed and the gateway has not yet moved past, and
    // whether the gateway took the confirm (sent again after an outage, which may have
    // lost it).
    let mut confirmed: Option<((String, usize), bool)> = None;
    let mut last: Option<CalibrationInfo> = None;
    // Bounded: every pass sleeps `poll` (or gives up after `timeout`).
    loop {
        match client.calibration(id).await {
            Ok(info) => {
                if link.since.is_some() {
                    if let Some(c) = confirmed.as_mut() {
                        c.1 = false;
                    }
                }
                link.answered(w, &info);
                w.update(&info);
                if state::FINISHED.contains(&info.state.as_str()) {
                    let result = result(client, id, &mut link, w, opts).await?;
                    return Ok(End::Finished { info, result });
                }
                match awaiting_operator(&info) {
                    Some(st) => {
                        let key = (st.stage.clone(), st.index);
                        if confirmed.as_ref().map(|c| &c.0) != Some(&key) {
                            confirmed = None;
                            match w.confirm(st) {
                                Confirm::Waiting => {}
                                Confirm::Confirmed => confirmed = Some((key, false)),
                                Confirm::Impossible => {
                                    return Ok(End::Interrupted {
                                        info,
                                        reason: "standard input closed: nobody can confirm the prompt rig's stations".into(),
                                    })
                                }
                            }
                        }
                        if let Some(((stage, index), sent)) = confirmed.as_mut() {
                            if !*sent {
                                let req = ConfirmRequest {
                                    stage: stage.clone(),
                                    index: *index,
                                };
                                match client.confirm_station(id, &req).await {
                                    Ok(_) => *sent = true,
                                    Err(e) if e.status() == Some(StatusCode::CONFLICT) => {
                                        w.note(&format!("confirm not taken: {e}"));
                                        confirmed = None;
                                    }
                                    Err(e) => link.failed(e, w)?,
                                }
                            }
                        }
                    }
                    // The gateway moved on from the confirmed station (or never waited).
                    None => confirmed = None,
                }
                last = Some(info);
            }
            Err(e) => link.failed(e, w)?,
        }
        if let Some(info) = &last {
            if w.stop() {
                return Ok(End::Interrupted {
                    info: info.clone(),
                    reason: "interrupted".into(),
                });
            }
            if start.elapsed() >= opts.timeout {
                return Ok(End::TimedOut(info.clone()));
            }
        } else if w.stop() || start.elapsed() >= opts.timeout {
            // Never answered: the reconnect patience decides (below), unless stopped.
            return Err(ClientError::Unreachable {
                base: client.base().to_string(),
                message: "no answer about the session".into(),
            });
        }
        tokio::time::sleep(opts.poll).await;
    }
}

/// `GET .../result` of a finished session: `None` when it was never solved (409).
async fn result(
    client: &Client,
    id: i64,
    link: &mut Reconnect,
    w: &mut dyn Watcher,
    opts: &Follow,
) -> Result<Option<Box<CalibrationResult>>, ClientError> {
    let start = Instant::now();
    loop {
        match client.calibration_result(id).await {
            Ok(r) => return Ok(Some(Box::new(r))),
            Err(e) if e.status() == Some(StatusCode::CONFLICT) => return Ok(None),
            Err(e) => {
                link.failed(e, w)?;
                if start.elapsed() >= opts.reconnect_for {
                    return Err(ClientError::Unreachable {
                        base: client.base().to_string(),
                        message: "no answer for the session's result".into(),
                    });
                }
            }
        }
        tokio::time::sleep(opts.poll).await;
    }
}
