//! The caller's monotonic clock: [`Instant`] in microseconds since an origin the caller
//! chooses (wall clock in the gateway, virtual time in the simulator, a tick counter on a
//! node), and [`Duration`] (`core::time::Duration`). All arithmetic saturates.

/// A point in time, microseconds since the caller's origin.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
)]
pub struct Instant(pub u64);

/// A span of time.
pub type Duration = core::time::Duration;

impl Instant {
    /// The origin.
    pub const ZERO: Instant = Instant(0);

    /// From microseconds since the origin.
    pub fn from_micros(us: u64) -> Self {
        Instant(us)
    }

    /// From milliseconds since the origin (saturating).
    pub fn from_millis(ms: u64) -> Self {
        Instant(ms.saturating_mul(1000))
    }

    /// Microseconds since the origin.
    pub fn as_micros(self) -> u64 {
        self.0
    }

    /// Time since `earlier`, zero if `earlier` is later.
    pub fn saturating_duration_since(self, earlier: Instant) -> Duration {
        Duration::from_micros(self.0.saturating_sub(earlier.0))
    }
}

impl core::ops::Add<Duration> for Instant {
    type Output = Instant;
    fn add(self, d: Duration) -> Instant {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        Instant(self.0.saturating_add(us))
    }
}

impl core::ops::Sub<Instant> for Instant {
    type Output = Duration;
    fn sub(self, earlier: Instant) -> Duration {
        self.saturating_duration_since(earlier)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic_saturates() {
        assert_eq!(
            Instant(u64::MAX - 1) + Duration::from_secs(1),
            Instant(u64::MAX)
        );
        assert_eq!(Instant(5) - Instant(9), Duration::ZERO);
        assert_eq!(Instant(9) - Instant(5), Duration::from_micros(4));
        assert_eq!(Instant::from_millis(3), Instant(3000));
        assert_eq!(Instant::from_millis(u64::MAX), Instant(u64::MAX));
        assert_eq!(Instant::ZERO + Duration::MAX, Instant(u64::MAX));
    }
}
