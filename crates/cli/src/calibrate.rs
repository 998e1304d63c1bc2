//! `borelink calibrate`: run one calibration session (one node, sensor and triad) at the
//! gateway's calibration service and follow it to its end: the plan check's warnings before
//! any capture, the rig (an operator at a `prompt` rig confirms each station with Enter; a
//! `tcp://` rig controller is moved by the gateway), a progress bar per station, then the
//! solver's report, the push and the verification. `--json` prints the session's
//! `CalibrationResult` (`GET /api/v1/calibrations/{id}/result`) as one object.
//!
//! Ctrl-C (SIGINT/SIGTERM) cancels the session at the gateway and exits 15, unless
//! `--detach-on-interrupt` is given: then the session keeps running and `--resume ID`
//! re-attaches to it. Exit codes (`docs/calibration.md`, "`borelink calibrate`"):
//!
//! | code | meaning |
//! |---|---|
//! | 0 | done (solved, and pushed and verified when asked) |
//! | 1 | other errors (bad arguments, unreadable plan file, unexpected answers) |
//! | 3 | push rejected by the node (as `borelink push`) |
//! | 4 | push failed: never acknowledged (as `borelink push`) |
//! | 5 | `--timeout` passed with the session still running (it keeps running) |
//! | 6 | gateway unreachable (for longer than `--reconnect-for`) |
//! | 7 | the gateway refused the request (unknown node, bad value, a session already active) |
//! | 10 | plan refused before any capture (it cannot determine the parameters) |
//! | 11 | capture failed (a station timed out, too many re-captures, a rig error) |
//! | 12 | solve refused (rank deficient, or the node would refuse the fit by content) |
//! | 13 | verification failed (could not be completed) |
//! | 14 | verification worse than before (`error_after > error_before`) |
//! | 15 | the session was cancelled (Ctrl-C, or by another client) |

pub mod display;
pub mod render;
pub mod session;

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use borelink_api::calibration::{failure, state};
use borelink_api::{CalibrationInfo, CalibrationRequest, CalibrationResult};
use borelink_calib::Plan;
use borelink_proto::Triad;

use crate::client::{runtime, ClientError, GatewayAccess, DEFAULT_TIMEOUT};
use crate::push::{self, EXIT_FAILED, EXIT_REJECTED, EXIT_TIMEOUT};
use display::{Display, Mode};
use session::{End, Follow};

pub const EXIT_PLAN_REFUSED: u8 = 10;
pub const EXIT_CAPTURE_FAILED: u8 = 11;
pub const EXIT_SOLVE_REFUSED: u8 = 12;
pub const EXIT_VERIFY_FAILED: u8 = 13;
pub const EXIT_VERIFY_WORSE: u8 = 14;
pub const EXIT_CANCELLED: u8 = 15;

const AFTER_HELP: &str = "\
Exit codes: 0 done; 1 other errors; 3 push rejected by the node; 4 push failed (never \
acknowledged); 5 --timeout passed (the session keeps running); 6 gateway unreachable; \
7 request refused by the gateway; 10 plan refused before any capture; 11 capture failed; \
12 solve refused; 13 verification failed; 14 verification worse than before \
(error_after > error_before); 15 session cancelled.

Ctrl-C cancels the session at the gateway (exit 15); with --detach-on-interrupt it keeps \
running and `borelink calibrate --resume ID` re-attaches to it.";

#[derive(clap::Args)]
#[command(after_help = AFTER_HELP)]
pub struct CalibrateArgs {
    #[command(flatten)]
    access: GatewayAccess,
    /// Target node id.
    #[arg(long, required_unless_present = "resume")]
    node: Option<u16>,
    /// Sensor index on that node.
    #[arg(long, required_unless_present = "resume")]
    sensor: Option<u8>,
    /// Which triad to calibrate: `accel` or `gyro` (must be the plan's).
    #[arg(long, required_unless_present = "resume")]
    triad: Option<Triad>,
    /// Calibration plan (`config/plans/*.toml`).
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    plan: Option<PathBuf>,
    /// `prompt` (an operator sets the rig and presses Enter for each station) or
    /// `tcp://HOST:PORT` (a rig controller the gateway moves, e.g. a simulated node's control
    /// socket).
    #[arg(long, default_value = "prompt", value_parser = parse_rig)]
    rig: String,
    /// Push the solution to the node (signed) and wait for its acknowledgement.
    #[arg(long)]
    push: bool,
    /// After the push, capture the verification stations from the node's raw and corrected
    /// output and report the error before and after (needs --push).
    #[arg(long, requires = "push")]
    verify: bool,
    /// Print the session's result (`/result`) as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Samples per station (default: the plan's).
    #[arg(long)]
    samples: Option<u32>,
    /// Settle time after the rig moved, s (default: the plan's).
    #[arg(long, value_name = "SECONDS")]
    settle: Option<f64>,
    /// Give up following (exit 5) after this many seconds; the session keeps running.
    #[arg(long, value_name = "SECONDS", default_value_t = 3600.0)]
    timeout: f64,
    /// Keep following through a gateway restart for up to this many seconds of
    /// unreachability (the gateway resumes the session) before exit 6.
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    reconnect_for: f64,
    /// Re-attach to a running session instead of starting one.
    #[arg(long, value_name = "ID", conflicts_with_all = ["plan", "samples", "settle", "push", "verify"])]
    resume: Option<i64>,
    /// On Ctrl-C, leave the session running at the gateway instead of cancelling it.
    #[arg(long)]
    detach_on_interrupt: bool,
}

/// `--rig`: `prompt` or `tcp://HOST:PORT` (the gateway resolves the host).
fn parse_rig(s: &str) -> Result<String, String> {
    if s == "prompt" {
        return Ok(s.to_string());
    }
    let addr = s
        .strip_prefix("tcp://")
        .ok_or_else(|| format!("expected `prompt` or `tcp://HOST:PORT`, got {s:?}"))?;
    match addr.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0) => {
            Ok(s.to_string())
        }
        _ => Err(format!(
            "expected tcp://HOST:PORT with a port in 1..=65535, got {s:?}"
        )),
    }
}

/// Reads the plan file and checks it parses and is for `triad` (errors name the file); the
/// request for `POST /api/v1/calibrations`.
fn request(args: &CalibrateArgs) -> anyhow::Result<Option<CalibrationRequest>> {
    let (Some(node), Some(sensor), Some(triad), Some(path)) =
        (args.node, args.sensor, args.triad, args.plan.as_ref())
    else {
        return Ok(None);
    };
    let shown = path.display();
    let text = std::fs::read_to_string(path).with_context(|| format!("reading plan {shown}"))?;
    let plan = Plan::from_toml_str(&text, &shown.to_string())?;
    anyhow::ensure!(
        plan.triad == triad,
        "plan {shown} is a {} plan, but --triad {triad} was given",
        plan.triad
    );
    if let Some(s) = args.settle {
        anyhow::ensure!(
            s.is_finite() && s >= 0.0,
            "--settle must be a non-negative number of seconds"
        );
    }
    let plan_name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    Ok(Some(CalibrationRequest {
        node,
        sensor,
        triad: triad.as_str().to_string(),
        plan: text,
        plan_name,
        rig: args.rig.clone(),
        push: args.push,
        verify: args.verify,
        samples: args.samples,
        settle_s: args.settle,
    }))
}

/// The exit code of a finished session.
pub fn finished_code(info: &CalibrationInfo, result: Option<&CalibrationResult>) -> u8 {
    match info.state.as_str() {
        state::DONE => {
            let worse = result
                .and_then(|r| r.verify.as_ref())
                .is_some_and(|v| v.error_after > v.error_before);
            if worse {
                EXIT_VERIFY_WORSE
            } else {
                0
            }
        }
        state::CANCELLED => EXIT_CANCELLED,
        _ => match info.failure.as_ref().map(|f| f.kind.as_str()) {
            Some(failure::PLAN_REFUSED) => EXIT_PLAN_REFUSED,
            Some(failure::CAPTURE_FAILED) => EXIT_CAPTURE_FAILED,
            Some(failure::SOLVE_REFUSED) => EXIT_SOLVE_REFUSED,
            Some(failure::PUSH_REJECTED) => EXIT_REJECTED,
            Some(failure::PUSH_FAILED) => EXIT_FAILED,
            Some(failure::VERIFY_FAILED) => EXIT_VERIFY_FAILED,
            _ => 1,
        },
    }
}

/// A refused creation: the plan check's errors (422 `plan_refused`), else as `push`.
fn creation_refused(e: ClientError) -> anyhow::Result<ExitCode> {
    if e.refusal_reason() == Some(failure::PLAN_REFUSED) {
        if let ClientError::Status { body, .. } = &e {
            eprintln!("error: plan refused before any capture: {}", body.error);
            for d in &body.details {
                eprintln!("  - {d}");
            }
        }
        return Ok(ExitCode::from(EXIT_PLAN_REFUSED));
    }
    push::exit_for(e)
}

fn check_resumed(args: &CalibrateArgs, info: &CalibrationInfo) -> anyhow::Result<()> {
    let id = info.id;
    if let Some(n) = args.node {
        anyhow::ensure!(
            n == info.node,
            "session {id} is for node {}, not --node {n}",
            info.node
        );
    }
    if let Some(s) = args.sensor {
        anyhow::ensure!(
            s == info.sensor,
            "session {id} is for sensor {}, not --sensor {s}",
            info.sensor
        );
    }
    if let Some(t) = args.triad {
        anyhow::ensure!(
            t.as_str() == info.triad,
            "session {id} calibrates {}, not --triad {t}",
            info.triad
        );
    }
    Ok(())
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    for (name, v) in [
        ("--timeout", args.timeout),
        ("--reconnect-for", args.reconnect_for),
    ] {
        anyhow::ensure!(
            (0.0..=1e7).contains(&v),
            "{name} must be a non-negative number of seconds"
        );
    }
    let req = request(&args)?;
    let opts = Follow {
        poll: Duration::from_millis(150),
        timeout: Duration::from_secs_f64(args.timeout),
        reconnect_for: Duration::from_secs_f64(args.reconnect_for),
    };
    let client = args.access.client(DEFAULT_TIMEOUT)?;
    crate::signal::install_stop_handler()?;
    let mode = if std::io::stderr().is_terminal() {
        Mode::Bars
    } else {
        Mode::Lines
    };
    runtime()?.block_on(async move {
        let first = match (&req, args.resume) {
            (Some(req), _) => client.create_calibration(req).await,
            (None, Some(id)) => client.calibration(id).await,
            (None, None) => anyhow::bail!("give --node, --sensor, --triad and --plan, or --resume ID"),
        };
        let info = match first {
            Ok(i) => i,
            Err(e) if req.is_some() => return creation_refused(e),
            Err(e) => return push::exit_for(e),
        };
        check_resumed(&args, &info)?;
        let id = info.id;
        let prompt = info.rig == "prompt";
        let mut display = Display::new(mode, prompt, Box::new(crate::signal::stop_requested));
        display.say(&format!(
            "session {id}: node {} sensor {} {} with plan {} ({} stations to capture), rig {}",
            info.node, info.sensor, info.triad, info.plan, info.stations_total, info.rig
        ));
        use session::Watcher as _;
        display.update(&info);
        let end = match session::follow(&client, id, &opts, &mut display).await {
            Ok(end) => end,
            Err(e) => {
                drop(display);
                eprintln!("session {id}: {e}");
                return push::exit_for(e);
            }
        };
        drop(display);
        match end {
            End::Finished { info, result } => {
                let code = finished_code(&info, result.as_deref());
                print_end(args.json, &info, result.as_deref())?;
                Ok(ExitCode::from(code))
            }
            End::TimedOut(info) => {
                eprintln!(
                    "session {id}: still {} after {:.0} s; it keeps running at the gateway (re-attach with --resume {id})",
                    info.state,
                    opts.timeout.as_secs_f64()
                );
                Ok(ExitCode::from(EXIT_TIMEOUT))
            }
            End::Interrupted { info, reason } => {
                if args.detach_on_interrupt {
                    eprintln!(
                        "session {id}: {reason}; left {} at the gateway (re-attach with --resume {id})",
                        info.state
                    );
                    return Ok(ExitCode::from(EXIT_CANCELLED));
                }
                eprintln!("session {id}: {reason}; cancelling it");
                match client.cancel_calibration(id).await {
                    Ok(i) => eprintln!("session {id}: {}", i.state),
                    Err(e) => {
                        eprintln!("session {id}: cancelling failed: {e}");
                        return push::exit_for(e);
                    }
                }
                Ok(ExitCode::from(EXIT_CANCELLED))
            }
        }
    })
}

/// The final report on stdout: text, or the one JSON object.
fn print_end(
    json: bool,
    info: &CalibrationInfo,
    result: Option<&CalibrationResult>,
) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut w = stdout.lock();
    if json {
        match result {
            Some(r) => serde_json::to_writer(&mut w, r)?,
            None => serde_json::to_writer(&mut w, &render::unsolved_json(info))?,
        }
        writeln!(w)?;
    } else {
        render::text(&mut w, info, result)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_api::CalibrationFailure;

    fn info(state: &str, failure: Option<&str>) -> CalibrationInfo {
        CalibrationInfo {
            id: 4,
            node: 3,
            sensor: 0,
            triad: "accel".into(),
            plan: "six-position.toml".into(),
            rig: "prompt".into(),
            push: true,
            verify: true,
            state: state.into(),
            station: None,
            stations_done: 6,
            stations_total: 22,
            warnings: Vec::new(),
            log: Vec::new(),
            failure: failure.map(|k| CalibrationFailure {
                kind: k.into(),
                message: "m".into(),
            }),
            push_info: None,
            created_ms: 0,
            updated_ms: 0,
        }
    }

    #[test]
    fn every_outcome_has_its_own_exit_code() {
        assert_eq!(finished_code(&info(state::DONE, None), None), 0);
        assert_eq!(
            finished_code(&info(state::CANCELLED, None), None),
            EXIT_CANCELLED
        );
        let kinds = [
            (failure::PLAN_REFUSED, EXIT_PLAN_REFUSED),
            (failure::CAPTURE_FAILED, EXIT_CAPTURE_FAILED),
            (failure::SOLVE_REFUSED, EXIT_SOLVE_REFUSED),
            (failure::PUSH_REJECTED, EXIT_REJECTED),
            (failure::PUSH_FAILED, EXIT_FAILED),
            (failure::VERIFY_FAILED, EXIT_VERIFY_FAILED),
        ];
        let mut codes: Vec<u8> = kinds.iter().map(|(_, c)| *c).collect();
        for (kind, code) in kinds {
            assert_eq!(
                finished_code(&info(state::FAILED, Some(kind)), None),
                code,
                "{kind}"
            );
        }
        // Distinct from each other and from the generic and push codes they do not share.
        codes.extend([
            EXIT_VERIFY_WORSE,
            EXIT_CANCELLED,
            1,
            push::EXIT_TIMEOUT,
            push::EXIT_UNREACHABLE,
            push::EXIT_REFUSED,
            push::EXIT_REFUSED_BY_CONTENT,
        ]);
        let n = codes.len();
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), n, "{codes:?}");
    }

    #[test]
    fn rig_strings() {
        assert_eq!(parse_rig("prompt").unwrap(), "prompt");
        assert_eq!(
            parse_rig("tcp://127.0.0.1:7901").unwrap(),
            "tcp://127.0.0.1:7901"
        );
        assert_eq!(parse_rig("tcp://rig.lab:80").unwrap(), "tcp://rig.lab:80");
        for bad in [
            "",
            "tcp://",
            "tcp://host",
            "tcp://:80",
            "tcp://h:0",
            "tcp://h:99999",
            "udp://h:1",
            "Prompt",
        ] {
            assert!(parse_rig(bad).is_err(), "{bad}");
        }
    }
}
