//! The stream-continuity rule every capture applies to an incoming sample, against the
//! last `(boot_epoch, seq)` it took: an older or repeated sample is ignored; a newer boot
//! epoch is a node restart and a skipped sequence number a gap, both of which break a
//! capture in progress ([`Recapture::Reboot`], [`Recapture::Gap`]). One rule for the
//! still-station and the turn captures.

use crate::station::{CaptureSample, Recapture};

/// What a sample is to a capture that last took `position`.
#[derive(Debug, PartialEq)]
pub(crate) enum Continuity {
    /// Older than or equal to what was taken (a resend, reordering): ignore it.
    Stale,
    /// The next sample to take; `Some` when it breaks the stream (restart or gap).
    Next(Option<Recapture>),
}

/// The continuity of `s` after `position` (`None`: nothing taken yet).
pub(crate) fn continuity(position: Option<(u32, u32)>, s: &CaptureSample) -> Continuity {
    match position {
        Some((epoch, seq)) if s.boot_epoch < epoch || (s.boot_epoch == epoch && s.seq <= seq) => {
            Continuity::Stale
        }
        Some((epoch, _)) if s.boot_epoch > epoch => Continuity::Next(Some(Recapture::Reboot {
            from: epoch,
            to: s.boot_epoch,
        })),
        Some((epoch, seq)) => Continuity::Next(match seq.checked_add(1) {
            Some(expected) if expected == s.seq => None,
            _ => Some(Recapture::Gap {
                boot_epoch: epoch,
                expected: seq.saturating_add(1),
                got: s.seq,
            }),
        }),
        None => Continuity::Next(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(boot_epoch: u32, seq: u32) -> CaptureSample {
        CaptureSample {
            measured_at: crate::Instant::ZERO,
            boot_epoch,
            seq,
            accel: [0.0, 0.0, 9.81],
            gyro: [0.0; 3],
            temp_c: 25.0,
        }
    }

    #[test]
    fn stale_next_gap_and_reboot() {
        assert_eq!(continuity(None, &at(1, 7)), Continuity::Next(None));
        assert_eq!(continuity(Some((1, 7)), &at(1, 8)), Continuity::Next(None));
        assert_eq!(continuity(Some((1, 7)), &at(1, 7)), Continuity::Stale);
        assert_eq!(continuity(Some((2, 0)), &at(1, 100)), Continuity::Stale);
        assert_eq!(
            continuity(Some((1, 7)), &at(1, 10)),
            Continuity::Next(Some(Recapture::Gap {
                boot_epoch: 1,
                expected: 8,
                got: 10
            }))
        );
        assert_eq!(
            continuity(Some((1, 7)), &at(2, 0)),
            Continuity::Next(Some(Recapture::Reboot { from: 1, to: 2 }))
        );
        // The last sequence number of an epoch: anything after it is a gap, never a wrap.
        assert_eq!(
            continuity(Some((1, u32::MAX)), &at(1, 0)),
            Continuity::Stale
        );
    }
}
