//! The demo's calibration loop: for every simulated node (in parallel, one thread each),
//! the accelerometer with the shipped `recommended-accel.toml`, then the gyroscope with
//! `turntable-200.toml`, each a calibration session at the gateway (the rig moved through
//! the node's control socket, `tcp://<control addr>`) that is solved, pushed and verified.
//! No truth is ever pushed: every parameter set comes from captured stations. The plans are
//! embedded, so the demo needs no checkout. Sessions are created and followed with
//! `borelink calibrate`'s own code ([`crate::calibrate::session`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use borelink_api::calibration::state;
use borelink_api::{CalibrationInfo, CalibrationRequest, CalibrationResult};
use borelink_proto::Triad;
use reqwest::StatusCode;
use serde::Serialize;

use crate::calibrate::display::{Display, Mode};
use crate::calibrate::session::{self, End, Follow};
use crate::client::{runtime, Client, ClientError};

use super::config::NodePlan;
use super::summary::figure;

/// The shipped plans, embedded: (file name, text).
pub const ACCEL_PLAN: (&str, &str) = (
    "recommended-accel.toml",
    include_str!("../../../../config/plans/recommended-accel.toml"),
);
pub const GYRO_PLAN: (&str, &str) = (
    "turntable-200.toml",
    include_str!("../../../../config/plans/turntable-200.toml"),
);

/// How long a node may take to be known to the gateway with samples (creation refused with
/// 404/409 until then).
const CREATE_PATIENCE: Duration = Duration::from_secs(40);
const HTTP_TIMEOUT: Duration = Duration::from_secs(5);

/// Capture settings the demo asks for (overriding the plans').
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub samples: u32,
    pub settle_s: f64,
}

/// One node and triad's calibration in the summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TriadCalibration {
    pub node: u16,
    pub sensor: u8,
    pub triad: String,
    pub plan: String,
    pub session: Option<i64>,
    /// Session state at the end (`done`, `failed`, `cancelled`, or a running state when
    /// the demo stopped first).
    pub state: String,
    /// The pushed parameter-set version.
    pub version: Option<u64>,
    pub push_id: Option<i64>,
    pub push_state: Option<String>,
    pub condition_number: Option<f64>,
    /// RMS error of the raw output at the verification stations (`unit`).
    pub error_before: Option<f64>,
    /// RMS error of the node's corrected output there.
    pub error_after: Option<f64>,
    /// RMS standard error of the corrected station means.
    pub noise_floor: Option<f64>,
    /// `m/s^2` or `deg/s`.
    pub unit: Option<String>,
    /// `kind: message` of a failed session, or why it did not finish.
    pub failure: Option<String>,
}

impl TriadCalibration {
    fn fill(&mut self, info: &CalibrationInfo, result: Option<&CalibrationResult>) {
        self.session = Some(info.id);
        self.state.clone_from(&info.state);
        if let Some(p) = &info.push_info {
            self.version = Some(p.version);
            self.push_id = Some(p.id);
            self.push_state = Some(p.state.clone());
        }
        if let Some(f) = &info.failure {
            self.failure = Some(format!("{}: {}", f.kind, f.message));
        }
        let Some(r) = result else { return };
        self.condition_number = r.report.condition_number;
        if let Some(p) = &r.push {
            self.version = Some(p.version);
            self.push_id = Some(p.id);
            self.push_state = Some(p.state.clone());
        }
        if let Some(v) = &r.verify {
            self.error_before = Some(v.error_before);
            self.error_after = Some(v.error_after);
            self.noise_floor = Some(v.noise_floor);
            self.unit = Some(v.unit.clone());
        }
    }

    /// `node 3 accel: done (session 4, v1): error 52.3100 mg -> 0.2100 mg, noise floor 0.2000 mg`.
    pub fn line(&self) -> String {
        let mut s = format!(
            "node {} {}: {} (session {}",
            self.node,
            self.triad,
            self.state,
            self.session.map_or("-".into(), |v| v.to_string())
        );
        if let Some(v) = self.version {
            s.push_str(&format!(", v{v}"));
        }
        s.push(')');
        let unit = self.unit.as_deref();
        if self.error_after.is_some() {
            s.push_str(&format!(
                ": error {} -> {}, noise floor {}",
                figure(self.error_before, unit),
                figure(self.error_after, unit),
                figure(self.noise_floor, unit)
            ));
        }
        if let Some(f) = &self.failure {
            s.push_str(&format!(": {f}"));
        }
        s
    }

    /// Why this calibration does not meet the demo's target, if it does not.
    pub fn problem(&self) -> Option<String> {
        let what = format!("node {} {} calibration", self.node, self.triad);
        if self.state != state::DONE {
            return Some(format!(
                "{what} (session {}) ended {}: {}",
                self.session.map_or("-".into(), |s| s.to_string()),
                self.state,
                self.failure.as_deref().unwrap_or("no reason given")
            ));
        }
        let (Some(before), Some(after), Some(floor)) =
            (self.error_before, self.error_after, self.noise_floor)
        else {
            return Some(format!("{what}: no verification report"));
        };
        let unit = self.unit.as_deref().unwrap_or("");
        if after >= before {
            return Some(format!(
                "{what}: error after {after:.3e} {unit} is not below the error before {before:.3e}"
            ));
        }
        if after > 2.0 * floor {
            return Some(format!(
                "{what}: error after {after:.3e} {unit} is above twice the noise floor {floor:.3e}"
            ));
        }
        None
    }
}

/// Creates the session, retrying while the gateway does not know the node or its samples
/// yet (404/409), for a bounded time.
async fn create(
    client: &Client,
    req: &CalibrationRequest,
    stop: &dyn Fn() -> bool,
) -> Result<CalibrationInfo, ClientError> {
    let start = Instant::now();
    loop {
        match client.create_calibration(req).await {
            Ok(info) => return Ok(info),
            Err(e)
                if matches!(
                    e.status(),
                    Some(StatusCode::NOT_FOUND | StatusCode::CONFLICT)
                ) && start.elapsed() < CREATE_PATIENCE
                    && !stop() =>
            {
                tracing::debug!(node = req.node, error = %e, "session not created yet; retrying");
            }
            Err(e) => return Err(e),
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// One triad's session, start to end (cancelled if the demo stops first).
async fn one(
    client: &Client,
    node: &NodePlan,
    triad: Triad,
    (plan_name, plan): (&str, &str),
    settings: Settings,
    deadline: Instant,
    stop: Arc<AtomicBool>,
) -> TriadCalibration {
    let mut out = TriadCalibration {
        node: node.id,
        sensor: 0,
        triad: triad.as_str().to_string(),
        plan: plan_name.to_string(),
        state: "not started".into(),
        ..Default::default()
    };
    let req = CalibrationRequest {
        node: node.id,
        sensor: 0,
        triad: triad.as_str().to_string(),
        plan: plan.to_string(),
        plan_name: Some(plan_name.to_string()),
        rig: format!("tcp://{}", node.control),
        push: true,
        verify: true,
        samples: Some(settings.samples),
        settle_s: Some(settings.settle_s),
    };
    let stopper = stop.clone();
    let stopped = move || stopper.load(Ordering::SeqCst) || crate::signal::stop_requested();
    let info = match create(client, &req, &stopped).await {
        Ok(i) => i,
        Err(e) => {
            out.failure = Some(format!("not started: {e}"));
            return out;
        }
    };
    out.fill(&info, None);
    let opts = Follow {
        poll: Duration::from_millis(200),
        timeout: deadline.saturating_duration_since(Instant::now()),
        reconnect_for: Duration::from_secs(10),
    };
    let mut display = Display::new(Mode::Quiet, false, Box::new(stopped));
    match session::follow(client, info.id, &opts, &mut display).await {
        Ok(End::Finished { info, result }) => out.fill(&info, result.as_deref()),
        Ok(End::TimedOut(info)) | Ok(End::Interrupted { info, .. }) => {
            out.fill(&info, None);
            out.failure = Some(format!("unfinished when the demo stopped ({})", info.state));
            if let Err(e) = client.cancel_calibration(info.id).await {
                tracing::warn!(node = node.id, session = info.id, error = %e, "cancelling");
            }
        }
        Err(e) => out.failure = Some(format!("following the session: {e}")),
    }
    out
}

/// Starts the node's calibration thread: accel, then gyro (the gyro only after a done
/// accel session). The thread ends by `deadline` or soon after `stop` is set; with `say`
/// it prints a line on stderr as each session ends.
pub fn spawn(
    api: String,
    node: NodePlan,
    settings: Settings,
    deadline: Instant,
    stop: Arc<AtomicBool>,
    say: bool,
) -> JoinHandle<Vec<TriadCalibration>> {
    std::thread::spawn(move || {
        let failed = |why: String| {
            vec![TriadCalibration {
                node: node.id,
                triad: Triad::Accel.as_str().into(),
                state: "not started".into(),
                failure: Some(why),
                ..Default::default()
            }]
        };
        let (rt, client) = match (runtime(), Client::new(&api, HTTP_TIMEOUT)) {
            (Ok(rt), Ok(c)) => (rt, c),
            (Err(e), _) | (_, Err(e)) => return failed(format!("{e:#}")),
        };
        rt.block_on(async {
            let mut out = Vec::new();
            for (triad, plan) in [(Triad::Accel, ACCEL_PLAN), (Triad::Gyro, GYRO_PLAN)] {
                let r = one(&client, &node, triad, plan, settings, deadline, stop.clone()).await;
                let go_on = r.state == state::DONE;
                tracing::info!(node = node.id, triad = %triad, state = %r.state, "calibration ended");
                if say {
                    eprintln!("{}", r.line());
                }
                out.push(r);
                if !go_on {
                    break;
                }
            }
            out
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_plans_are_the_shipped_ones_and_pass_the_check() {
        for ((name, text), triad) in [(ACCEL_PLAN, Triad::Accel), (GYRO_PLAN, Triad::Gyro)] {
            let plan = borelink_calib::Plan::from_toml_str(text, name).unwrap();
            assert_eq!(plan.triad, triad, "{name}");
            let check = plan.check();
            assert!(
                check.errors.is_empty() && check.warnings.is_empty(),
                "{name}: {check:?}"
            );
        }
    }

    #[test]
    fn a_calibration_meets_the_target_only_within_twice_the_noise_floor() {
        let mut c = TriadCalibration {
            node: 2,
            triad: "gyro".into(),
            state: state::DONE.into(),
            error_before: Some(1.0),
            error_after: Some(0.019),
            noise_floor: Some(0.01),
            unit: Some("deg/s".into()),
            ..Default::default()
        };
        assert_eq!(c.problem(), None);
        c.error_after = Some(0.021);
        assert!(c.problem().unwrap().contains("twice the noise floor"));
        c.error_after = Some(1.5);
        assert!(c.problem().unwrap().contains("not below"));
        c.state = state::FAILED.into();
        c.failure = Some("capture_failed: station 3 timed out".into());
        let p = c.problem().unwrap();
        assert!(
            p.contains("failed") && p.contains("station 3 timed out"),
            "{p}"
        );
    }
}
