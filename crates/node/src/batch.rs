//! Quantisation and batching of one sensor's samples into [`SampleBatch`]es.
//!
//! Each sample is quantised with `borelink_proto`'s quanta ([`QuantSample::from_physical`]);
//! a sample with a NaN field cannot be quantised: it is dropped before it gets a sequence
//! number (so the stream has no gap) and counted. Saturated fields are counted too.
//! A batch holds `samples_per_frame` consecutive samples; it is closed early when the
//! active parameter versions change (every batch names the versions its samples were
//! corrected with), when the output kind changes ([`Batcher::set_kind`]: one batch never
//! mixes raw and corrected samples), and on [`Batcher::flush`] (shutdown).

use borelink_imu::Sample;
use borelink_proto::{NodeId, PhysicalSample, QuantSample, SampleBatch, SampleKind, Samples};

/// Counters of one sensor's batcher.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchStats {
    pub samples: u64,
    pub batches: u64,
    /// Samples with at least one saturated field (sent with the field at its range end).
    pub saturated: u64,
    /// Samples dropped because a field was NaN.
    pub unquantisable: u64,
}

/// Builds the batches of one sensor stream.
#[derive(Clone, Debug)]
pub struct Batcher {
    origin: NodeId,
    sensor: u8,
    boot_epoch: u32,
    rate_hz: u16,
    kind: SampleKind,
    samples_per_frame: usize,
    next_seq: u32,
    pending: Vec<QuantSample>,
    first_seq: u32,
    first_timestamp_ms: u64,
    versions: (u64, u64),
    stats: BatchStats,
}

impl Batcher {
    /// A batcher for `sensor` of node `origin` in boot epoch `boot_epoch`; sequence numbers
    /// start at 0 in every epoch. `samples_per_frame` must be in
    /// `1..=borelink_proto::MAX_SAMPLES_PER_BATCH` (the config checks it; it is clamped here).
    pub fn new(
        origin: NodeId,
        sensor: u8,
        boot_epoch: u32,
        rate_hz: f64,
        kind: SampleKind,
        samples_per_frame: usize,
    ) -> Self {
        let samples_per_frame = samples_per_frame.clamp(1, borelink_proto::MAX_SAMPLES_PER_BATCH);
        Batcher {
            origin,
            sensor,
            boot_epoch,
            rate_hz: rate_hz.round().clamp(0.0, f64::from(u16::MAX)) as u16,
            kind,
            samples_per_frame,
            next_seq: 0,
            pending: Vec::with_capacity(samples_per_frame),
            first_seq: 0,
            first_timestamp_ms: 0,
            versions: (0, 0),
            stats: BatchStats::default(),
        }
    }

    /// Sequence number the next accepted sample gets.
    pub fn next_seq(&self) -> u32 {
        self.next_seq
    }

    pub fn stats(&self) -> BatchStats {
        self.stats
    }

    pub fn kind(&self) -> SampleKind {
        self.kind
    }

    /// Switches the output kind from the next sample on. The pending batch (samples of the
    /// old kind) is closed first and returned, so one batch never mixes kinds.
    pub fn set_kind(&mut self, kind: SampleKind) -> Option<SampleBatch> {
        if kind == self.kind {
            return None;
        }
        let closed = self.flush();
        self.kind = kind;
        closed
    }

    /// Adds one sample taken at `timestamp_ms` since boot, corrected (or not) with the
    /// accel/gyro parameter `versions`. Completed batches are appended to `out` (at most two:
    /// one closed by a version change, one by filling up).
    pub fn push(
        &mut self,
        sample: &Sample,
        timestamp_ms: u64,
        versions: (u64, u64),
        out: &mut Vec<SampleBatch>,
    ) {
        let physical = PhysicalSample {
            accel: sample.accel,
            gyro: sample.gyro,
            temp_c: sample.temp_c,
        };
        let Ok((q, saturated)) = QuantSample::from_physical(&physical) else {
            self.stats.unquantisable += 1;
            return;
        };
        if saturated {
            self.stats.saturated += 1;
        }
        if !self.pending.is_empty() && versions != self.versions {
            out.extend(self.flush());
        }
        if self.pending.is_empty() {
            self.first_seq = self.next_seq;
            self.first_timestamp_ms = timestamp_ms;
            self.versions = versions;
        }
        self.pending.push(q);
        self.next_seq = self.next_seq.wrapping_add(1);
        self.stats.samples += 1;
        if self.pending.len() >= self.samples_per_frame {
            out.extend(self.flush());
        }
    }

    /// Closes the pending batch, if any.
    pub fn flush(&mut self) -> Option<SampleBatch> {
        if self.pending.is_empty() {
            return None;
        }
        self.stats.batches += 1;
        let samples = std::mem::replace(
            &mut self.pending,
            Vec::with_capacity(self.samples_per_frame),
        );
        Some(SampleBatch {
            origin: self.origin,
            sensor: self.sensor,
            boot_epoch: self.boot_epoch,
            first_seq: self.first_seq,
            timestamp_ms: self.first_timestamp_ms,
            rate_hz: self.rate_hz,
            kind: self.kind,
            accel_params_version: self.versions.0,
            gyro_params_version: self.versions.1,
            retained_span: None,
            samples: Samples(samples),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(i: u32) -> Sample {
        Sample {
            t: f64::from(i) * 0.05,
            accel: [0.01 * f64::from(i), -9.80665, 0.12345],
            gyro: [0.5, -0.25, 1000.0],
            temp_c: 25.0 + f64::from(i) * 0.01,
        }
    }

    #[test]
    fn batches_are_full_consecutive_and_quantised() {
        let mut b = Batcher::new(3, 1, 7, 20.0, SampleKind::Raw, 4);
        let mut out = Vec::new();
        for i in 0..10 {
            b.push(&sample(i), 1000 + u64::from(i) * 50, (0, 0), &mut out);
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].first_seq, 0);
        assert_eq!(out[1].first_seq, 4);
        assert_eq!(out[1].timestamp_ms, 1200);
        assert_eq!(out[0].samples.0.len(), 4);
        assert_eq!(
            (
                out[0].origin,
                out[0].sensor,
                out[0].boot_epoch,
                out[0].rate_hz
            ),
            (3, 1, 7, 20)
        );
        // Quantisation round trip within half a quantum.
        let q = out[1].samples.0[1]; // sample 5
        let p = q.to_physical();
        let s = sample(5);
        for k in 0..3 {
            assert!((p.accel[k] - s.accel[k]).abs() <= borelink_proto::ACCEL.quantum / 2.0 + 1e-12);
            assert!((p.gyro[k] - s.gyro[k]).abs() <= borelink_proto::GYRO.quantum / 2.0 + 1e-12);
        }
        assert!((p.temp_c - s.temp_c).abs() <= borelink_proto::TEMP.quantum / 2.0 + 1e-12);
        let last = b.flush().unwrap();
        assert_eq!((last.first_seq, last.samples.0.len()), (8, 2));
        assert!(b.flush().is_none());
        assert_eq!(b.next_seq(), 10);
        assert_eq!(b.stats().batches, 3);
    }

    #[test]
    fn version_change_closes_the_batch() {
        let mut b = Batcher::new(1, 0, 1, 20.0, SampleKind::Corrected, 8);
        let mut out = Vec::new();
        for i in 0..3 {
            b.push(&sample(i), u64::from(i), (1, 0), &mut out);
        }
        assert!(out.is_empty());
        b.push(&sample(3), 3, (2, 0), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].samples.0.len(), 3);
        assert_eq!(out[0].accel_params_version, 1);
        assert_eq!(out[0].kind, SampleKind::Corrected);
        let next = b.flush().unwrap();
        assert_eq!((next.first_seq, next.accel_params_version), (3, 2));
    }

    #[test]
    fn switching_the_kind_closes_the_batch_of_the_old_kind() {
        let mut b = Batcher::new(1, 0, 1, 20.0, SampleKind::Raw, 8);
        let mut out = Vec::new();
        for i in 0..3 {
            b.push(&sample(i), u64::from(i), (0, 0), &mut out);
        }
        assert!(b.set_kind(SampleKind::Raw).is_none(), "no change, no flush");
        let closed = b.set_kind(SampleKind::Corrected).unwrap();
        assert_eq!((closed.kind, closed.samples.0.len()), (SampleKind::Raw, 3));
        assert_eq!(b.kind(), SampleKind::Corrected);
        for i in 3..5 {
            b.push(&sample(i), u64::from(i), (0, 0), &mut out);
        }
        let next = b.flush().unwrap();
        assert_eq!((next.kind, next.first_seq), (SampleKind::Corrected, 3));
        assert!(b.set_kind(SampleKind::Raw).is_none(), "nothing pending");
    }

    #[test]
    fn nan_dropped_without_gap_and_saturation_counted() {
        let mut b = Batcher::new(1, 0, 1, 20.0, SampleKind::Raw, 2);
        let mut out = Vec::new();
        let mut bad = sample(0);
        bad.gyro[1] = f64::NAN;
        b.push(&sample(0), 0, (0, 0), &mut out);
        b.push(&bad, 1, (0, 0), &mut out);
        let mut sat = sample(2);
        sat.accel[0] = 1e9;
        b.push(&sat, 2, (0, 0), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].samples.0.len(), 2);
        assert_eq!(
            out[0].samples.0[1].accel[0],
            borelink_proto::ACCEL.max_counts
        );
        let s = b.stats();
        assert_eq!((s.samples, s.unquantisable, s.saturated), (2, 1, 1));
    }
}
