//! The optional local control socket (`control = "127.0.0.1:7901"` in the node config): a
//! TCP line protocol for demos and calibration captures. One command per line, one reply
//! line per command: `ok` or `ok <json>` on success, `err <message>` otherwise.
//!
//! | command | effect |
//! |---|---|
//! | `pose <sensor> <pitch_deg> <roll_deg> [<yaw_deg>]` | move a simulated sensor's rig |
//! | `rotate <sensor> <ax> <ay> <az> <rate_deg_s>` | start the turntable about axis `a` |
//! | `turn <sensor> <ax> <ay> <az> <angle_deg> <rate_deg_s>` | turn through a known angle (signed) at a rate (> 0) about axis `a`, then stop; `ok` when the turn starts |
//! | `still <sensor>` | stop the turntable (or a turn) |
//! | `temp <sensor> <celsius>` / `temp <sensor> auto` | force / release the sensor temperature |
//! | `read <sensor>` | latest raw and corrected reading, as JSON |
//! | `status` | node state (boot epoch, versions, each sensor's output kind `outputs`, counters), as JSON |
//! | `help` | the command list |
//!
//! Lines are limited to [`MAX_LINE`] bytes; at most [`MAX_CLIENTS`] connections at once.
//! Bind it to loopback: it has no authentication.

use std::net::SocketAddr;
use std::sync::Arc;

use borelink_imu::{Pose, Rotation, Turn};
use borelink_proto::{CommandOutcome, ParamOutcome};
use serde_json::json;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{oneshot, Semaphore};

use crate::runtime::NodeHandle;
use crate::sensors::RigCommand;

/// Longest command line accepted.
pub const MAX_LINE: usize = 256;
/// Most simultaneous control connections.
pub const MAX_CLIENTS: usize = 8;

const HELP: &str = "commands: pose <s> <pitch> <roll> [<yaw>] | rotate <s> <ax> <ay> <az> <rate_deg_s> | turn <s> <ax> <ay> <az> <angle_deg> <rate_deg_s> | still <s> | temp <s> <celsius>|auto | read <s> | status | help";

/// Binds the control socket and serves it in a background task; returns the bound address.
pub async fn spawn(addr: SocketAddr, handle: NodeHandle) -> std::io::Result<SocketAddr> {
    let listener = TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    tracing::info!(addr = %local, "control socket listening");
    let slots = Arc::new(Semaphore::new(MAX_CLIENTS));
    tokio::spawn(async move {
        loop {
            let (stream, peer) = match listener.accept().await {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!(error = %e, "control accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            };
            let Ok(permit) = slots.clone().try_acquire_owned() else {
                tracing::warn!(%peer, "control connection refused: too many clients");
                continue;
            };
            let handle = handle.clone();
            tokio::spawn(async move {
                if let Err(e) = serve(stream, handle).await {
                    tracing::debug!(%peer, error = %e, "control connection ended");
                }
                drop(permit);
            });
        }
    });
    Ok(local)
}

async fn serve(stream: TcpStream, handle: NodeHandle) -> std::io::Result<()> {
    let (rd, mut wr) = stream.into_split();
    let mut rd = BufReader::new(rd);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        let n = (&mut rd)
            .take(MAX_LINE as u64 + 1)
            .read_until(b'\n', &mut buf)
            .await?;
        if n == 0 {
            return Ok(());
        }
        let reply = if buf.len() > MAX_LINE && !buf.ends_with(b"\n") {
            // Discard the rest of the over-long line.
            let mut rest = Vec::new();
            (&mut rd)
                .take(64 * 1024)
                .read_until(b'\n', &mut rest)
                .await?;
            format!("err line longer than {MAX_LINE} bytes")
        } else {
            match std::str::from_utf8(&buf) {
                Ok(line) => match execute(line.trim(), &handle).await {
                    Ok(Some(v)) => format!("ok {v}"),
                    Ok(None) => "ok".to_string(),
                    Err(e) => format!("err {e}"),
                },
                Err(_) => "err not UTF-8".to_string(),
            }
        };
        wr.write_all(reply.as_bytes()).await?;
        wr.write_all(b"\n").await?;
    }
}

fn num(word: Option<&str>, what: &str) -> Result<f64, String> {
    let w = word.ok_or_else(|| format!("missing {what}"))?;
    let v: f64 = w
        .parse()
        .map_err(|_| format!("{what}: not a number: {w:?}"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{what}: must be finite"))
    }
}

fn sensor(word: Option<&str>, handle: &NodeHandle) -> Result<usize, String> {
    let w = word.ok_or("missing sensor index")?;
    let i: usize = w
        .parse()
        .map_err(|_| format!("sensor: not an index: {w:?}"))?;
    if i >= handle.sensor_count() {
        return Err(format!(
            "no sensor {i} (node has {})",
            handle.sensor_count()
        ));
    }
    Ok(i)
}

async fn rig(
    handle: &NodeHandle,
    i: usize,
    make: impl FnOnce(oneshot::Sender<Result<(), String>>) -> RigCommand,
) -> Result<Option<serde_json::Value>, String> {
    let tx = handle
        .rig(i)
        .ok_or_else(|| format!("sensor {i} is not simulated"))?;
    let (reply, rx) = oneshot::channel();
    tx.send(make(reply))
        .await
        .map_err(|_| "sensor task stopped".to_string())?;
    rx.await.map_err(|_| "sensor task stopped".to_string())??;
    Ok(None)
}

/// Executes one command line.
pub async fn execute(line: &str, handle: &NodeHandle) -> Result<Option<serde_json::Value>, String> {
    let all: Vec<&str> = line.split_whitespace().collect();
    let cmd = all.first().copied().unwrap_or("");
    let arity = match cmd {
        "pose" => 4..=5,
        "rotate" => 6..=6,
        "turn" => 7..=7,
        "still" | "read" => 2..=2,
        "temp" => 3..=3,
        "status" => 1..=1,
        _ => 0..=usize::MAX,
    };
    if !arity.contains(&all.len()) {
        return Err(format!("wrong number of arguments for {cmd}; {HELP}"));
    }
    let mut words = all.into_iter().skip(1);
    let result = match cmd {
        "help" | "" => return Ok(Some(json!(HELP))),
        "pose" => {
            let i = sensor(words.next(), handle)?;
            let pitch = num(words.next(), "pitch_deg")?;
            let roll = num(words.next(), "roll_deg")?;
            let yaw = match words.next() {
                Some(w) => num(Some(w), "yaw_deg")?,
                None => 0.0,
            };
            let pose = Pose {
                pitch_deg: pitch,
                roll_deg: roll,
                yaw_deg: yaw,
            };
            rig(handle, i, |r| RigCommand::SetPose(pose, r)).await
        }
        "rotate" => {
            let i = sensor(words.next(), handle)?;
            let axis = [
                num(words.next(), "ax")?,
                num(words.next(), "ay")?,
                num(words.next(), "az")?,
            ];
            let rate = num(words.next(), "rate_deg_s")?;
            let rot = Rotation {
                axis,
                rate_deg_s: rate,
            };
            rig(handle, i, |r| RigCommand::SetRotation(Some(rot), r)).await
        }
        "turn" => {
            let i = sensor(words.next(), handle)?;
            let axis = [
                num(words.next(), "ax")?,
                num(words.next(), "ay")?,
                num(words.next(), "az")?,
            ];
            let angle = num(words.next(), "angle_deg")?;
            let rate = num(words.next(), "rate_deg_s")?;
            let turn = Turn {
                axis,
                angle_deg: angle,
                rate_deg_s: rate,
            };
            rig(handle, i, |r| RigCommand::StartTurn(turn, r)).await
        }
        "still" => {
            let i = sensor(words.next(), handle)?;
            rig(handle, i, |r| RigCommand::SetRotation(None, r)).await
        }
        "temp" => {
            let i = sensor(words.next(), handle)?;
            let t = match words.next() {
                Some("auto") => None,
                w => Some(num(w, "celsius")?),
            };
            rig(handle, i, |r| RigCommand::SetTemperature(t, r)).await
        }
        "read" => {
            let i = sensor(words.next(), handle)?;
            let snap = handle.snapshot();
            let r = snap
                .sensors
                .get(i)
                .copied()
                .flatten()
                .ok_or_else(|| format!("sensor {i} has produced no sample yet"))?;
            Ok(Some(json!({
                "sensor": i,
                "t": r.raw.t,
                "next_seq": r.next_seq,
                "raw": { "accel": r.raw.accel, "gyro": r.raw.gyro, "temp_c": r.raw.temp_c },
                "corrected": { "accel": r.corrected.accel, "gyro": r.corrected.gyro, "temp_c": r.corrected.temp_c },
                "accel_params_version": r.accel_params_version,
                "gyro_params_version": r.gyro_params_version,
            })))
        }
        "status" => {
            let s = handle.snapshot();
            Ok(Some(json!({
                "node": s.node,
                "boot_epoch": s.boot_epoch,
                "uptime_s": s.uptime_s,
                "parent": s.parent,
                "params_versions": s.versions.iter().map(|(a, g)| json!({"accel": a, "gyro": g})).collect::<Vec<_>>(),
                "params_applied": s.params_applied,
                "params_rejected": s.params_rejected,
                "last_ack": s.last_ack.as_ref().map(|a| json!({
                    "sensor": a.sensor,
                    "triad": a.triad.as_str(),
                    "version": a.version,
                    "digest": borelink_keys::hex(&a.digest),
                    "outcome": match a.outcome {
                        ParamOutcome::Applied => "applied",
                        ParamOutcome::Rejected(_) => "rejected",
                    },
                    "reason": match a.outcome {
                        ParamOutcome::Applied => None,
                        ParamOutcome::Rejected(r) => Some(r.as_str()),
                    },
                })),
                "outputs": s.outputs.iter().map(|k| k.as_str()).collect::<Vec<_>>(),
                "commands_applied": s.commands_applied,
                "commands_rejected": s.commands_rejected,
                "last_command": s.last_command_ack.as_ref().map(|a| json!({
                    "seq": a.seq,
                    "outcome": a.outcome.as_str(),
                    "reason": match a.outcome {
                        CommandOutcome::Applied => None,
                        CommandOutcome::Rejected(r) => Some(r.as_str()),
                    },
                })),
                "samples_lost": s.samples_lost,
                "frames_dropped": s.frames_dropped,
                "frames_dropped_by_reason": borelink_net::DropReason::ALL
                    .iter()
                    .map(|r| (r.as_str(), s.frames_dropped_by_reason.get(r.as_str()).copied().unwrap_or(0)))
                    .collect::<std::collections::BTreeMap<_, _>>(),
                "correction_fallbacks": s.correction_fallbacks,
            })))
        }
        other => Err(format!("unknown command {other:?}; {HELP}")),
    };
    result
}
