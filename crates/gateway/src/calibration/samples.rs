//! Delivered batches for the calibration service: the driver loop's cheap tap
//! ([`SampleTap`]: is a session running for this (origin, sensor)? then hand the batch over
//! a bounded channel, counting what does not fit) and the conversion of a batch to the
//! capture's samples in physical units (the protocol's quantisation, `crate::units`),
//! each with the time it was measured on the service's clock (the node's batch timestamp
//! and rate mapped through a [`MeasuredClock`], so samples a slow link delivers late are
//! never taken for the new pose's).
//!
//! A batch the channel cannot take is dropped for calibration only (the store still gets
//! it), counted and logged; the session's capture sees the missing sequence numbers as a
//! gap and re-captures the station, so nothing is lost silently.

use std::collections::HashSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

use borelink_capture::{CaptureSample, Duration, Instant, MeasuredClock};
use borelink_proto::{NodeId, SampleBatch, Triad};
use tokio::sync::mpsc;

/// Batches the channel to the service holds.
pub const TAP_CAPACITY: usize = 256;

/// The driver's side of the sample channel.
#[derive(Clone, Debug)]
pub struct SampleTap {
    wanted: Arc<RwLock<HashSet<(NodeId, u8)>>>,
    tx: mpsc::Sender<SampleBatch>,
    dropped: Arc<AtomicU64>,
}

/// The service's side: the receiver and what it registers.
#[derive(Debug)]
pub struct TapReceiver {
    wanted: Arc<RwLock<HashSet<(NodeId, u8)>>>,
    pub rx: mpsc::Receiver<SampleBatch>,
    dropped: Arc<AtomicU64>,
}

/// A connected tap and receiver.
pub fn tap(capacity: usize) -> (SampleTap, TapReceiver) {
    let wanted = Arc::new(RwLock::new(HashSet::new()));
    let dropped = Arc::new(AtomicU64::new(0));
    let (tx, rx) = mpsc::channel(capacity.max(1));
    (
        SampleTap {
            wanted: wanted.clone(),
            tx,
            dropped: dropped.clone(),
        },
        TapReceiver {
            wanted,
            rx,
            dropped,
        },
    )
}

impl SampleTap {
    /// Whether a session wants batches of (`origin`, `sensor`).
    pub fn wants(&self, origin: NodeId, sensor: u8) -> bool {
        self.wanted
            .read()
            .map(|w| !w.is_empty() && w.contains(&(origin, sensor)))
            .unwrap_or(false)
    }

    /// Hands `batch` to the service if one of its sessions wants it; never waits.
    pub fn offer(&self, batch: &SampleBatch) {
        if !self.wants(batch.origin, batch.sensor) {
            return;
        }
        match self.tx.try_send(batch.clone()) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(b)) => {
                let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::warn!(
                    origin = b.origin,
                    sensor = b.sensor,
                    first_seq = b.first_seq,
                    dropped = n,
                    "calibration service busy: batch dropped for calibration (the station re-captures)"
                );
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }
}

impl TapReceiver {
    /// Sessions now want (`origin`, `sensor`) exactly for the pairs in `pairs`.
    pub fn set_wanted(&self, pairs: impl IntoIterator<Item = (NodeId, u8)>) {
        if let Ok(mut w) = self.wanted.write() {
            w.clear();
            w.extend(pairs);
        }
    }

    /// Batches dropped because the channel was full, since the start.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The parameter-set version of `triad` the batch's samples were taken with.
pub fn params_version(batch: &SampleBatch, triad: Triad) -> u64 {
    match triad {
        Triad::Accel => batch.accel_params_version,
        Triad::Gyro => batch.gyro_params_version,
    }
}

/// The node's time of sample `i` of `batch`: `timestamp_ms + i·1000/rate_hz` (a batch with
/// `rate_hz = 0` stamps all its samples with the batch time); saturates, never wraps.
pub fn sample_node_time(batch: &SampleBatch, i: u32) -> Duration {
    let base = Duration::from_millis(batch.timestamp_ms);
    if batch.rate_hz == 0 {
        return base;
    }
    let offset_us = u64::from(i).saturating_mul(1_000_000) / u64::from(batch.rate_hz);
    base.saturating_add(Duration::from_micros(offset_us))
}

/// The batch's samples in physical units with their (boot epoch, seq) and measurement time
/// (`clock` fed the node time of each and `now`, the batch's arrival); a sample whose seq
/// would pass `u32::MAX` is not produced (the stream must restart to continue). The clock
/// sees the batch's last sample first: it was measured closest to the arrival, so it bounds
/// the offset tightest for all of them.
pub fn capture_samples<'a>(
    batch: &'a SampleBatch,
    clock: &'a mut MeasuredClock,
    now: Instant,
) -> impl Iterator<Item = CaptureSample> + 'a {
    let last = batch.samples.0.len().checked_sub(1);
    if let Some(last) = last.and_then(|l| u32::try_from(l).ok()) {
        clock.observe(batch.boot_epoch, sample_node_time(batch, last), now);
    }
    batch.samples.0.iter().enumerate().map_while(move |(i, q)| {
        let i = u32::try_from(i).ok()?;
        let seq = batch.first_seq.checked_add(i)?;
        let p = crate::units::dequantise(q);
        let measured_at = clock.observe(batch.boot_epoch, sample_node_time(batch, i), now);
        Some(CaptureSample {
            boot_epoch: batch.boot_epoch,
            seq,
            measured_at,
            accel: p.accel,
            gyro: p.gyro,
            temp_c: p.temp_c,
        })
    })
}
