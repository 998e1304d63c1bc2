//! Sensor tasks: each configured sensor runs as one tokio task feeding `(sensor, Sample)`
//! into the daemon loop's channel.
//!
//! - simulated (`borelink_imu::SimulatedImu`): produces samples at its rate on the tokio
//!   clock (missed ticks are caught up in a burst, so the sample count follows time), follows
//!   its rig [`Schedule`] and takes [`RigCommand`]s at runtime (pose, turntable rotation,
//!   temperature override);
//! - VN-100 (`borelink_imu::source::VectornavSource`): reads the serial port; if it cannot be
//!   opened or fails, the error is logged and the port reopened after a backoff (1 s doubling
//!   to 30 s), so an unplugged device does not stop the node.

use std::time::Duration;

use borelink_imu::{Pose, Rotation, Sample, SensorConfig, SimulatedImu, Turn};
use tokio::sync::{mpsc, oneshot};

use crate::schedule::Schedule;

/// A change of a simulated sensor's rig, from the control socket.
#[derive(Debug)]
pub enum RigCommand {
    SetPose(Pose, oneshot::Sender<Result<(), String>>),
    SetRotation(Option<Rotation>, oneshot::Sender<Result<(), String>>),
    /// Turn through a known angle, then stop (the reply comes when the turn starts).
    StartTurn(Turn, oneshot::Sender<Result<(), String>>),
    SetTemperature(Option<f64>, oneshot::Sender<Result<(), String>>),
}

/// A sample from sensor `.0`.
pub type SensorSample = (u8, Sample);

/// Nominal rate of a sensor config (for the batch header): the simulated rate, or 0 for a
/// device whose rate is set on the device.
pub fn nominal_rate_hz(cfg: &SensorConfig) -> f64 {
    match cfg {
        SensorConfig::Simulated(s) => s.rate_hz,
        SensorConfig::Vectornav(_) => 0.0,
    }
}

/// Error starting a sensor task.
#[derive(Debug, thiserror::Error)]
#[error("sensor[{index}]: {reason}")]
pub struct SensorError {
    pub index: usize,
    pub reason: String,
}

/// Spawns the task of sensor `index`; returns the rig-command sender for simulated sensors.
pub fn spawn(
    index: u8,
    cfg: &SensorConfig,
    schedule: Schedule,
    out: mpsc::Sender<SensorSample>,
) -> Result<Option<mpsc::Sender<RigCommand>>, SensorError> {
    match cfg {
        SensorConfig::Simulated(sim) => {
            let imu = SimulatedImu::new(sim).map_err(|e| SensorError {
                index: usize::from(index),
                reason: e.to_string(),
            })?;
            let (tx, rx) = mpsc::channel(16);
            tokio::spawn(run_simulated(index, imu, schedule, rx, out));
            Ok(Some(tx))
        }
        SensorConfig::Vectornav(vn) => {
            tokio::spawn(run_vectornav(index, vn.clone(), out));
            Ok(None)
        }
    }
}

async fn run_simulated(
    index: u8,
    mut imu: SimulatedImu,
    mut schedule: Schedule,
    mut commands: mpsc::Receiver<RigCommand>,
    out: mpsc::Sender<SensorSample>,
) {
    let period = Duration::from_secs_f64(1.0 / imu.rate_hz());
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut commands_open = true;
    loop {
        tokio::select! {
            _ = tick.tick() => {
                schedule.apply_due(&mut imu);
                if out.send((index, imu.next_sample())).await.is_err() {
                    return; // the daemon loop has ended
                }
            }
            cmd = commands.recv(), if commands_open => match cmd {
                None => commands_open = false, // nobody controls the rig; keep producing
                Some(RigCommand::SetPose(pose, reply)) => {
                    imu.set_pose(pose);
                    let _ = reply.send(Ok(()));
                }
                Some(RigCommand::SetRotation(rot, reply)) => {
                    let _ = reply.send(imu.set_rotation(rot).map_err(|e| e.to_string()));
                }
                Some(RigCommand::StartTurn(turn, reply)) => {
                    let _ = reply.send(imu.start_turn(turn).map_err(|e| e.to_string()));
                }
                Some(RigCommand::SetTemperature(t, reply)) => {
                    imu.set_temperature(t);
                    let _ = reply.send(Ok(()));
                }
            },
        }
    }
}

async fn run_vectornav(
    index: u8,
    cfg: borelink_imu::config::VectornavConfig,
    out: mpsc::Sender<SensorSample>,
) {
    use borelink_imu::source::VectornavSource;
    let mut backoff = Duration::from_secs(1);
    loop {
        match VectornavSource::open(&cfg) {
            Ok(mut src) => {
                tracing::info!(sensor = index, port = %cfg.port, "VN-100 opened");
                backoff = Duration::from_secs(1);
                loop {
                    match src.next_sample().await {
                        Ok(s) => {
                            if out.send((index, s)).await.is_err() {
                                return;
                            }
                        }
                        Err(e) => {
                            tracing::warn!(sensor = index, port = %cfg.port, error = %e, "VN-100 read failed; reopening");
                            break;
                        }
                    }
                }
            }
            Err(e) => {
                tracing::warn!(sensor = index, error = %e, retry_s = backoff.as_secs(), "VN-100 not available");
            }
        }
        if out.is_closed() {
            return;
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}
