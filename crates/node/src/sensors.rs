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
    imu: SimulatedImu,
    schedule: Schedule,
    commands: mpsc::Receiver<RigCommand>,
    out: mpsc::Sender<SensorSample>,
) {
    let start = tokio::time::Instant::now();
    run_simulated_from(start, index, imu, schedule, commands, out).await
}

/// [`run_simulated`] with its first sample due at `start`.
async fn run_simulated_from(
    start: tokio::time::Instant,
    index: u8,
    mut imu: SimulatedImu,
    mut schedule: Schedule,
    mut commands: mpsc::Receiver<RigCommand>,
    out: mpsc::Sender<SensorSample>,
) {
    let period = Duration::from_secs_f64(1.0 / imu.rate_hz());
    // The sample clock: sample k is due at `start + k·period`. A late task produces the
    // samples it owes in a burst, and a rig command first catches up on every sample due
    // before it arrived, so a turn never shows in samples measured before the command
    // (under load the task can be tens of ms behind; applying the command mid-backlog put
    // the turn's start into samples stamped before the calibration's instruction).
    let mut next_at = start;
    let mut commands_open = true;
    loop {
        tokio::select! {
            biased;
            cmd = commands.recv(), if commands_open => {
                if !catch_up(index, &mut imu, &mut schedule, &mut next_at, period, &out).await {
                    return;
                }
                match cmd {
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
                }
            }
            _ = tokio::time::sleep_until(next_at) => {
                if !catch_up(index, &mut imu, &mut schedule, &mut next_at, period, &out).await {
                    return;
                }
            }
        }
    }
}

/// Produce every sample due by now (a late task pays what it owes in a burst, as a
/// `Burst` interval would); `false` once the daemon loop has ended. Bounded: each round
/// moves `next_at` one period towards `now`.
async fn catch_up(
    index: u8,
    imu: &mut SimulatedImu,
    schedule: &mut Schedule,
    next_at: &mut tokio::time::Instant,
    period: Duration,
    out: &mpsc::Sender<SensorSample>,
) -> bool {
    let now = tokio::time::Instant::now();
    while *next_at <= now {
        schedule.apply_due(imu);
        if out.send((index, imu.next_sample())).await.is_err() {
            return false; // the daemon loop has ended
        }
        *next_at += period;
    }
    true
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

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_imu::config::SimulatedConfig;

    #[tokio::test]
    async fn a_rig_command_waits_for_every_sample_due_before_it() {
        let imu = SimulatedImu::new(&SimulatedConfig {
            rate_hz: 100.0,
            ..SimulatedConfig::default()
        })
        .unwrap();
        let (cmd_tx, cmd_rx) = mpsc::channel(4);
        let (out_tx, mut out_rx) = mpsc::channel(1000);
        let (reply, replied) = oneshot::channel();
        let turn = Turn {
            axis: [0.0, 0.0, 1.0],
            angle_deg: 90.0,
            rate_deg_s: 180.0,
        };
        cmd_tx
            .send(RigCommand::StartTurn(turn, reply))
            .await
            .unwrap();
        // The task is 50 ms late when it first runs, with the command already waiting:
        // samples 0..=5 (t = 0 .. 50 ms) were due before it and must not show the turn.
        let start = tokio::time::Instant::now() - Duration::from_millis(50);
        let schedule = Schedule::new(Vec::new(), None);
        let task = tokio::spawn(run_simulated_from(start, 0, imu, schedule, cmd_rx, out_tx));
        replied.await.unwrap().unwrap();
        let mut samples = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        while samples.len() < 12 && tokio::time::Instant::now() < deadline {
            if let Ok(Some((_, s))) =
                tokio::time::timeout(Duration::from_secs(1), out_rx.recv()).await
            {
                samples.push(s);
            }
        }
        task.abort();
        assert!(samples.len() >= 12, "{} samples", samples.len());
        let owed = samples.iter().filter(|s| s.t <= 0.050 + 1e-9).count();
        assert!(owed >= 6, "{owed} samples were due before the command");
        for s in &samples[..owed] {
            assert!(s.gyro[2].abs() < 20.0, "turn before the command: {s:?}");
        }
        assert!(
            samples[owed..].iter().any(|s| s.gyro[2] > 150.0),
            "the turn never started: {samples:?}"
        );
    }
}
