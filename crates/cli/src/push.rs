//! `borelink push`: send a parameter-set file (what `borelink solve --output` writes) to one
//! node through a gateway's HTTP API ([`crate::client`]), and with `--wait` follow the push
//! until the node acknowledges it or it fails. The file's format is checked here (errors
//! name the file); its values are the gateway's to judge: it refuses, before signing, a set
//! the node would refuse by content (HTTP 422 with the node's reason name). With
//! `--rollback-to VERSION` instead of a file, the gateway re-signs the set it signed as that
//! version (of the same node, sensor and triad) as the next version and pushes it.
//!
//! Exit codes: 0 applied (or, without `--wait`, accepted by the gateway); 1 other errors
//! (bad file or arguments); 3 rejected by the node; 4 failed (deadline passed without an
//! acknowledgement); 5 still pending when `--timeout` ran out; 6 gateway unreachable (while
//! waiting: unreachable for longer than `--reconnect-for`, e.g. not restarted);
//! 7 the gateway refused the request (unknown node, bad values, stale version, a rollback to a
//! version it never signed for that triad);
//! 8 the gateway refused the set by content, as the node would (HTTP 422; the reason is
//! printed, e.g. `ill_conditioned`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use borelink_api::{PushAccepted, PushRequest, RollbackRequest};
use borelink_calib::{ParamFile, ParamFileError, Triad as FileTriad, PARAM_FORMAT};
use borelink_proto::Triad;

use crate::client::{runtime, Client, ClientError, GatewayAccess, DEFAULT_TIMEOUT};

pub const EXIT_REJECTED: u8 = 3;
pub const EXIT_FAILED: u8 = 4;
pub const EXIT_TIMEOUT: u8 = 5;
pub const EXIT_UNREACHABLE: u8 = 6;
pub const EXIT_REFUSED: u8 = 7;
pub const EXIT_REFUSED_BY_CONTENT: u8 = 8;

#[derive(clap::Args)]
pub struct PushArgs {
    #[command(flatten)]
    access: GatewayAccess,
    /// Target node id.
    #[arg(long)]
    node: u16,
    /// Sensor index on that node.
    #[arg(long)]
    sensor: u8,
    /// Which triad the set corrects: `accel` or `gyro`.
    #[arg(long)]
    triad: Triad,
    /// Explicit version: must be the next one, highest known + 1 (default: the gateway picks
    /// it; another value is refused with the expected version named).
    #[arg(long, conflicts_with = "rollback_to")]
    version: Option<u64>,
    /// Push again the set the gateway signed as VERSION for this node, sensor and triad,
    /// re-signed as the next version (instead of FILE.toml).
    #[arg(long, value_name = "VERSION", conflicts_with = "file")]
    rollback_to: Option<u64>,
    /// Follow the push until applied, rejected or failed.
    #[arg(long)]
    wait: bool,
    /// With --wait: give up (exit 5) after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    timeout: f64,
    /// With --wait: keep polling through a gateway restart for up to this many seconds of
    /// unreachability (the gateway resumes pending pushes under the same id) before exit 6.
    #[arg(long, default_value_t = 60.0)]
    reconnect_for: f64,
    /// Parameter-set file (`format = "borelink-params/1"`, from `borelink solve --output`).
    #[arg(required_unless_present = "rollback_to", value_name = "FILE.toml")]
    file: Option<PathBuf>,
}

/// The exit code of a client error; `None` for the other errors (exit 1).
fn exit_code(e: &ClientError) -> Option<u8> {
    match e {
        ClientError::Unreachable { .. } => Some(EXIT_UNREACHABLE),
        ClientError::Status { .. } if e.refusal_reason().is_some() => Some(EXIT_REFUSED_BY_CONTENT),
        ClientError::Status { .. } => Some(EXIT_REFUSED),
        ClientError::Other(_) => None,
    }
}

/// What to print for a client error.
fn message(e: &ClientError) -> String {
    match (e, e.refusal_reason()) {
        (ClientError::Status { body, .. }, Some(reason)) => format!(
            "the gateway refused the parameter set ({reason}), as the node would: {}",
            body.error
        ),
        _ => e.to_string(),
    }
}

/// Maps a client error to its exit code, printing the message.
pub fn exit_for(e: ClientError) -> anyhow::Result<ExitCode> {
    match exit_code(&e) {
        Some(code) => {
            eprintln!("error: {}", message(&e));
            Ok(ExitCode::from(code))
        }
        None => Err(anyhow::anyhow!(e.to_string())),
    }
}

/// Reads the file and checks its format (not its values: the gateway judges those); the
/// request for `POST /api/v1/nodes/{id}/params`.
fn request_body(args: &PushArgs, file: &std::path::Path) -> anyhow::Result<PushRequest> {
    let path = file.display();
    let text = std::fs::read_to_string(file).with_context(|| format!("reading {path}"))?;
    let file = ParamFile::from_toml_str(&text).with_context(|| format!("{path}"))?;
    if file.format != PARAM_FORMAT {
        let e = ParamFileError::Format {
            found: file.format.clone(),
        };
        return Err(anyhow::Error::new(e).context(format!("{path}")));
    }
    // JSON cannot carry NaN or infinities: a file holding one is malformed for the request.
    anyhow::ensure!(
        file.params().is_finite(),
        "{path}: m, b, m_per_c, b_per_c and ref_temp_c must be finite numbers"
    );
    if let Some(t) = file.triad {
        let file_triad = match t {
            FileTriad::Accel => Triad::Accel,
            FileTriad::Gyro => Triad::Gyro,
        };
        anyhow::ensure!(
            file_triad == args.triad,
            "{path} is a {file_triad} parameter set, but --triad {} was given",
            args.triad
        );
    }
    Ok(PushRequest {
        version: args.version,
        m_per_c: file.m_per_c,
        b_per_c: file.b_per_c,
        ref_temp_c: file.ref_temp_c,
        ..PushRequest::new(args.sensor, args.triad, file.m, file.b)
    })
}

pub fn run(args: PushArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.timeout.is_finite() && args.timeout > 0.0,
        "--timeout must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.reconnect_for.is_finite() && args.reconnect_for >= 0.0,
        "--reconnect-for must be a non-negative number of seconds"
    );
    /// What is sent: a file's set, or a rollback to an earlier version.
    enum Send {
        Set(Box<PushRequest>),
        Rollback(RollbackRequest),
    }
    let send = match (&args.file, args.rollback_to) {
        (Some(file), None) => Send::Set(Box::new(request_body(&args, file)?)),
        (None, Some(to_version)) => Send::Rollback(RollbackRequest {
            sensor: args.sensor,
            triad: args.triad.as_str().to_string(),
            to_version,
        }),
        // clap refuses both and neither.
        _ => anyhow::bail!("give either FILE.toml or --rollback-to VERSION"),
    };
    let client = args.access.client(DEFAULT_TIMEOUT)?;
    runtime()?.block_on(async move {
        let answer = match &send {
            Send::Set(body) => client.push_params(args.node, body).await,
            Send::Rollback(body) => client.rollback_params(args.node, body).await,
        };
        let accepted = match answer {
            Ok(v) => v,
            Err(e) => return exit_for(e),
        };
        let id = accepted.push_id;
        println!("{}", accepted_line(&accepted));
        if !args.wait {
            return Ok(ExitCode::SUCCESS);
        }
        let patience = Patience {
            timeout: Duration::from_secs_f64(args.timeout),
            reconnect_for: Duration::from_secs_f64(args.reconnect_for),
        };
        wait(&client, id, patience).await
    })
}

/// The line printed when the gateway accepted a push: what, and who made it.
fn accepted_line(a: &PushAccepted) -> String {
    let rollback = a
        .rollback_of
        .map(|v| format!(" (rollback to version {v})"))
        .unwrap_or_default();
    let by = a
        .pushed_by
        .as_deref()
        .map(|b| format!(", pushed by {b}"))
        .unwrap_or_default();
    format!(
        "push {}: node {} sensor {} {} version {}{rollback} accepted by the gateway{by}",
        a.push_id, a.node, a.sensor, a.triad, a.version
    )
}

/// How long `--wait` keeps going.
#[derive(Clone, Copy, Debug)]
struct Patience {
    /// Overall: still pending after this is exit 5.
    timeout: Duration,
    /// Gateway unreachable for this long without a break is exit 6.
    reconnect_for: Duration,
}

/// Polls the push until it is final or the patience runs out.
async fn wait(client: &Client, id: i64, patience: Patience) -> anyhow::Result<ExitCode> {
    let timeout = patience.timeout;
    let start = Instant::now();
    let mut last: (String, u32) = (String::new(), u32::MAX);
    let mut unreachable_since: Option<Instant> = None;
    loop {
        let p = match client.push(id).await {
            Ok(p) => {
                if unreachable_since.take().is_some() {
                    println!("push {id}: gateway reachable again");
                }
                p
            }
            Err(e @ ClientError::Unreachable { .. }) => {
                let since = *unreachable_since.get_or_insert_with(|| {
                    eprintln!(
                        "push {id}: {e}; retrying for up to {:.0} s (a restarted gateway resumes the push)",
                        patience.reconnect_for.as_secs_f64()
                    );
                    Instant::now()
                });
                if since.elapsed() >= patience.reconnect_for || start.elapsed() >= timeout {
                    return exit_for(e);
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
                continue;
            }
            Err(e) => return exit_for(e),
        };
        let state = p.state;
        let attempts = p.attempts;
        if (state.as_str(), attempts) != (last.0.as_str(), last.1) {
            println!(
                "push {id}: {state} (attempts {attempts}, {:.1} s)",
                start.elapsed().as_secs_f64()
            );
            last = (state.clone(), attempts);
        }
        let reason = p.reason.as_deref().unwrap_or("no reason given");
        match state.as_str() {
            "applied" => return Ok(ExitCode::SUCCESS),
            "rejected" => {
                eprintln!("push {id}: rejected by the node: {reason}");
                return Ok(ExitCode::from(EXIT_REJECTED));
            }
            "failed" => {
                eprintln!("push {id}: failed: {reason}");
                return Ok(ExitCode::from(EXIT_FAILED));
            }
            _ => {}
        }
        if start.elapsed() >= timeout {
            eprintln!("push {id}: still {state} after {:.0} s; giving up waiting (the gateway keeps trying)", timeout.as_secs_f64());
            return Ok(ExitCode::from(EXIT_TIMEOUT));
        }
        tokio::time::sleep(Duration::from_millis(250).min(timeout.saturating_sub(start.elapsed())))
            .await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::status_error;
    use reqwest::StatusCode;

    #[test]
    fn a_refusal_by_content_has_its_own_exit_code_and_names_the_reason() {
        let e = status_error(
            "POST /api/v1/nodes/3/params",
            StatusCode::UNPROCESSABLE_ENTITY,
            r#"{"error": "M is ill-conditioned", "reason": "ill_conditioned"}"#,
        );
        assert_eq!(exit_code(&e), Some(EXIT_REFUSED_BY_CONTENT));
        let m = message(&e);
        assert!(
            m.contains("ill_conditioned") && m.contains("M is ill-conditioned"),
            "{m}"
        );
        let e = status_error(
            "POST /api/v1/nodes/42/params",
            StatusCode::NOT_FOUND,
            r#"{"error": "unknown node 42: never heard by this gateway"}"#,
        );
        assert_eq!(exit_code(&e), Some(EXIT_REFUSED));
        assert!(message(&e).contains("unknown node 42"));
        let e = ClientError::Unreachable {
            base: "http://127.0.0.1:1".into(),
            message: "connection refused".into(),
        };
        assert_eq!(exit_code(&e), Some(EXIT_UNREACHABLE));
        assert_eq!(exit_code(&ClientError::Other("x".into())), None);
    }

    fn args(file: PathBuf) -> PushArgs {
        PushArgs {
            access: GatewayAccess {
                gateway: crate::client::DEFAULT_GATEWAY.into(),
                token_file: None,
            },
            node: 3,
            sensor: 0,
            triad: Triad::Accel,
            version: Some(4),
            rollback_to: None,
            wait: false,
            timeout: 600.0,
            reconnect_for: 60.0,
            file: Some(file),
        }
    }

    /// The file's format is checked here, its values are not: an `M0` with condition
    /// number 1e6 (refused by the old local limit of 100) goes to the gateway as it is.
    #[test]
    fn the_file_format_is_checked_locally_but_not_the_conditioning() {
        let dir = std::env::temp_dir().join(format!("borelink-push-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let ill = file(
            "ill.toml",
            "format = \"borelink-params/1\"\ntriad = \"accel\"\n\
             m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-6]]\nb = [0.0, 0.0, 0.0]\n",
        );
        let req = request_body(&args(ill.clone()), &ill).unwrap();
        assert_eq!(req.m[2][2], 1e-6);
        assert_eq!(
            (req.sensor, req.triad(), req.version),
            (0, Some(Triad::Accel), Some(4))
        );
        let wrong = file("wrong.toml", "format = \"borelink-params/9\"\nm = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nb = [0.0, 0.0, 0.0]\n");
        let e = format!(
            "{:#}",
            request_body(&args(wrong.clone()), &wrong).unwrap_err()
        );
        assert!(
            e.contains("wrong.toml") && e.contains("borelink-params/9"),
            "{e}"
        );
        let gyro = file("gyro.toml", "format = \"borelink-params/1\"\ntriad = \"gyro\"\nm = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nb = [0.0, 0.0, 0.0]\n");
        let e = request_body(&args(gyro.clone()), &gyro)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("gyro parameter set") && e.contains("--triad accel"),
            "{e}"
        );
        let nan = file("nan.toml", "format = \"borelink-params/1\"\nm = [[nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nb = [0.0, 0.0, 0.0]\n");
        let e = request_body(&args(nan.clone()), &nan)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nan.toml") && e.contains("finite"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[cfg(test)]
mod arg_tests {
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        push: super::PushArgs,
    }

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        let base = ["push", "--node", "3", "--sensor", "0", "--triad", "accel"];
        Cli::try_parse_from(base.iter().chain(args))
    }

    #[test]
    fn a_file_or_rollback_to_but_not_both_nor_neither() {
        let c = parse(&["p.toml"]).unwrap();
        assert_eq!(c.push.file.as_deref(), Some(std::path::Path::new("p.toml")));
        let c = parse(&["--rollback-to", "2", "--wait"]).unwrap();
        assert_eq!((c.push.rollback_to, c.push.file), (Some(2), None));
        for bad in [
            &["p.toml", "--rollback-to", "2"][..],
            &[][..],
            &["--rollback-to", "2", "--version", "3"][..],
            &["--rollback-to", "two"][..],
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_accepted_line_says_who_and_what_was_rolled_back() {
        let mut a = borelink_api::PushAccepted {
            push_id: 9,
            node: 3,
            sensor: 0,
            triad: borelink_proto::Triad::Accel,
            version: 5,
            key_id: "00".into(),
            state: "pending".into(),
            pushed_by: Some("alice".into()),
            rollback_of: Some(2),
        };
        let l = super::accepted_line(&a);
        assert_eq!(
            l,
            "push 9: node 3 sensor 0 accel version 5 (rollback to version 2) accepted by the gateway, pushed by alice"
        );
        a.rollback_of = None;
        a.pushed_by = None;
        assert_eq!(
            super::accepted_line(&a),
            "push 9: node 3 sensor 0 accel version 5 accepted by the gateway"
        );
    }
}
