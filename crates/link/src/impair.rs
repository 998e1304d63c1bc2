//! The impairment model, sans-IO: given the current time (a `Duration` since any origin) and
//! a frame, [`Impairer::plan`] decides when the transmitter is done with it and which copies
//! arrive when. The tokio [`crate::Link`] executes the plan; a simulator can use it directly.
//!
//! Model, per frame, in this order:
//! 1. **Rate limit** (`rate_bps > 0`): the frame occupies the transmitter for
//!    `8·len / rate_bps` seconds, starting when the previous frame is done
//!    (`start = max(now, busy_until)`). Lost frames occupy it too (loss is in the channel).
//! 2. **Loss** with probability `loss`: no copy arrives.
//! 3. **Duplicate** with probability `duplicate`: two copies arrive.
//! 4. Each copy arrives at `tx_done + delay_ms + U(0, jitter_ms)` and independently, with
//!    probability `corrupt`, has exactly one uniformly chosen bit flipped.
//!
//! The RNG (ChaCha8, seeded from `Impairment::seed`) draws a fixed number of values per frame
//! whatever is enabled, so changing one probability does not reshuffle the others' decisions.

use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::Impairment;

/// Lowest non-zero rate limit, bit/s (below mud-pulse telemetry's ≈ 1 bit/s).
pub const MIN_RATE_BPS: f64 = 0.01;

/// Longest delay or jitter, ms (one hour).
pub const MAX_DELAY_MS: f64 = 3_600_000.0;

/// What the impairment did so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ImpairStats {
    /// Frames offered.
    pub frames: u64,
    /// Frames lost.
    pub lost: u64,
    /// Frames delivered twice.
    pub duplicated: u64,
    /// Copies with one bit flipped.
    pub corrupted: u64,
    /// Copies delivered later than the end of transmission (delay or jitter).
    pub delayed: u64,
    /// Total time frames waited for the transmitter (rate limit), ns.
    pub pacing_wait_ns: u64,
}

/// One arriving copy.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Delivery {
    /// Arrival time (same origin as `now`).
    pub at: Duration,
    /// The bytes that arrive.
    pub bytes: Vec<u8>,
}

/// The fate of one frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Plan {
    /// When the transmitter is done with the frame (the sender waits until then).
    pub tx_done: Duration,
    /// Copies that arrive, in the order drawn (0, 1 or 2).
    pub deliveries: Vec<Delivery>,
}

/// Seeded impairment state.
#[derive(Clone, Debug)]
pub struct Impairer {
    cfg: Impairment,
    rng: ChaCha8Rng,
    busy_until: Duration,
    stats: ImpairStats,
}

impl Impairer {
    /// A new impairer. `cfg` should have passed [`Impairment::validate`]; values it would
    /// reject are clamped here (probabilities into [0, 1], NaN and negatives to 0, delays to
    /// at most one hour, a positive rate to at least [`MIN_RATE_BPS`]) so planning never panics.
    pub fn new(cfg: Impairment) -> Self {
        let prob = |p: f64| if p.is_nan() { 0.0 } else { p.clamp(0.0, 1.0) };
        let ms = |v: f64| {
            if v.is_nan() {
                0.0
            } else {
                v.clamp(0.0, MAX_DELAY_MS)
            }
        };
        let cfg = Impairment {
            loss: prob(cfg.loss),
            corrupt: prob(cfg.corrupt),
            duplicate: prob(cfg.duplicate),
            delay_ms: ms(cfg.delay_ms),
            jitter_ms: ms(cfg.jitter_ms),
            rate_bps: if cfg.rate_bps.is_nan() || cfg.rate_bps <= 0.0 {
                0.0
            } else {
                cfg.rate_bps.max(MIN_RATE_BPS)
            },
            seed: cfg.seed,
        };
        Impairer {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            cfg,
            busy_until: Duration::ZERO,
            stats: ImpairStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Impairment {
        &self.cfg
    }

    /// Counters so far.
    pub fn stats(&self) -> ImpairStats {
        self.stats
    }

    /// Time to serialise `len` bytes at the configured rate (zero when unlimited).
    pub fn serialisation_time(&self, len: usize) -> Duration {
        if self.cfg.rate_bps > 0.0 {
            Duration::from_secs_f64(len as f64 * 8.0 / self.cfg.rate_bps)
        } else {
            Duration::ZERO
        }
    }

    /// Decide the fate of `frame` offered at `now`.
    pub fn plan(&mut self, now: Duration, frame: &[u8]) -> Plan {
        self.stats.frames += 1;
        let start = now.max(self.busy_until);
        self.stats.pacing_wait_ns += (start - now).as_nanos() as u64;
        let tx_done = start.saturating_add(self.serialisation_time(frame.len()));
        self.busy_until = tx_done;

        // Fixed draw order and count per frame.
        let u_loss: f64 = self.rng.gen();
        let u_dup: f64 = self.rng.gen();
        let copies: [(f64, f64, u64); 2] = [
            (self.rng.gen(), self.rng.gen(), self.rng.gen()),
            (self.rng.gen(), self.rng.gen(), self.rng.gen()),
        ];

        let mut deliveries = Vec::new();
        if u_loss < self.cfg.loss {
            self.stats.lost += 1;
            return Plan {
                tx_done,
                deliveries,
            };
        }
        let n = if u_dup < self.cfg.duplicate {
            self.stats.duplicated += 1;
            2
        } else {
            1
        };
        let delay = Duration::from_secs_f64(self.cfg.delay_ms / 1e3);
        for &(u_jit, u_cor, bit) in &copies[..n] {
            let jitter = Duration::from_secs_f64(self.cfg.jitter_ms / 1e3 * u_jit);
            let at = tx_done.saturating_add(delay).saturating_add(jitter);
            if at > tx_done {
                self.stats.delayed += 1;
            }
            let mut bytes = frame.to_vec();
            if u_cor < self.cfg.corrupt && !bytes.is_empty() {
                let bit = (bit % (bytes.len() as u64 * 8)) as usize;
                bytes[bit / 8] ^= 1 << (bit % 8);
                self.stats.corrupted += 1;
            }
            deliveries.push(Delivery { at, bytes });
        }
        Plan {
            tx_done,
            deliveries,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imp(f: impl FnOnce(&mut Impairment)) -> Impairer {
        let mut c = Impairment {
            seed: 42,
            ..Default::default()
        };
        f(&mut c);
        c.validate().unwrap();
        Impairer::new(c)
    }

    #[test]
    fn none_passes_everything_at_once() {
        let mut i = imp(|_| {});
        let p = i.plan(Duration::from_secs(3), b"abc");
        assert_eq!(p.tx_done, Duration::from_secs(3));
        assert_eq!(
            p.deliveries,
            vec![Delivery {
                at: Duration::from_secs(3),
                bytes: b"abc".to_vec()
            }]
        );
    }

    #[test]
    fn loss_rate_matches_and_is_reproducible() {
        let run = || {
            let mut i = imp(|c| c.loss = 0.2);
            (0..10_000)
                .map(|_| i.plan(Duration::ZERO, b"x").deliveries.is_empty())
                .collect::<Vec<_>>()
        };
        let a = run();
        assert_eq!(a, run());
        let lost = a.iter().filter(|l| **l).count();
        // Binomial sd = sqrt(10000·0.2·0.8) = 40; allow 5 sd.
        assert!((lost as i64 - 2000).abs() < 200, "lost {lost}");
    }

    #[test]
    fn corruption_flips_exactly_one_bit() {
        let mut i = imp(|c| c.corrupt = 1.0);
        let frame: Vec<u8> = (0..200u8).collect();
        let mut positions = std::collections::HashSet::new();
        for _ in 0..500 {
            let p = i.plan(Duration::ZERO, &frame);
            let got = &p.deliveries[0].bytes;
            let diff: u32 = got
                .iter()
                .zip(&frame)
                .map(|(a, b)| (a ^ b).count_ones())
                .sum();
            assert_eq!(diff, 1);
            positions.insert(got.iter().zip(&frame).position(|(a, b)| a != b).unwrap());
        }
        assert!(positions.len() > 100, "bit positions spread over the frame");
        assert_eq!(i.stats().corrupted, 500);
    }

    #[test]
    fn duplicates_and_delay_jitter_bounds() {
        let mut i = imp(|c| {
            c.duplicate = 1.0;
            c.delay_ms = 50.0;
            c.jitter_ms = 10.0;
        });
        let now = Duration::from_millis(1000);
        for _ in 0..200 {
            let p = i.plan(now, b"hello");
            assert_eq!(p.deliveries.len(), 2);
            for d in &p.deliveries {
                assert!(d.at >= Duration::from_millis(1050) && d.at <= Duration::from_millis(1060));
                assert_eq!(d.bytes, b"hello");
            }
        }
        assert_eq!(i.stats().duplicated, 200);
    }

    #[test]
    fn rate_limit_paces_back_to_back_frames() {
        // 100 bytes at 8000 bit/s = 100 ms each.
        let mut i = imp(|c| c.rate_bps = 8000.0);
        let frame = [7u8; 100];
        let mut last = Duration::ZERO;
        for k in 1..=10u64 {
            let p = i.plan(Duration::ZERO, &frame);
            assert_eq!(p.tx_done, Duration::from_millis(100 * k));
            assert_eq!(p.deliveries[0].at, p.tx_done);
            last = p.tx_done;
        }
        assert_eq!(last, Duration::from_secs(1));
        // An idle gap resets the queue: a frame at t = 5 s is done at 5.1 s.
        let p = i.plan(Duration::from_secs(5), &frame);
        assert_eq!(p.tx_done, Duration::from_millis(5100));
        assert!(i.stats().pacing_wait_ns > 0);
    }

    #[test]
    fn unvalidated_values_are_clamped_not_panicking() {
        let mut i = Impairer::new(Impairment {
            loss: f64::NAN,
            corrupt: 7.0,
            duplicate: -1.0,
            delay_ms: f64::INFINITY,
            jitter_ms: -5.0,
            rate_bps: 1e-300,
            seed: 1,
        });
        let p = i.plan(Duration::ZERO, &[1u8; 100]);
        assert_eq!(i.config().rate_bps, MIN_RATE_BPS);
        assert_eq!(p.deliveries.len(), 1);
        assert_eq!(i.stats().corrupted, 1);
        assert_eq!(p.tx_done, Duration::from_secs(80_000));
        assert_eq!(p.deliveries[0].at, p.tx_done + Duration::from_secs(3600));
    }

    #[test]
    fn decisions_do_not_shift_when_other_knobs_change() {
        let lost = |corrupt: f64| {
            let mut i = imp(|c| {
                c.loss = 0.3;
                c.corrupt = corrupt;
            });
            (0..1000)
                .map(|_| i.plan(Duration::ZERO, b"abc").deliveries.is_empty())
                .collect::<Vec<_>>()
        };
        assert_eq!(lost(0.0), lost(0.9));
    }
}
