//! The medium access control between a machine and a shared radio channel, sans-IO. [`pump`]
//! hands the machine's next frame to the [`Mac`] instead of the transmitter and the MAC holds
//! it until it may go; the time it waits for is a timer that [`pump`] returns with the
//! machine's own. Two kinds:
//! - `csma`: unslotted CSMA/CA with binary exponential backoff (IEEE 802.15.4's scheme): a
//!   random backoff, then the host's carrier sense ([`Host::carrier_busy`]): idle → send,
//!   busy → widen the window and back off again.
//! - `schedule`: the chain's air reused every `period` hops: a station `h` hops from the
//!   gateway transmits only in phase `h mod period` of a cycle of `period` phases (a frame
//!   starts only if it ends inside the phase), sensing the carrier inside it. Stations
//!   `period` hops apart share a phase; with `period` = radio range in hops + 2 no two of them
//!   conflict at any receiver (`docs/protocol-net.md` "Shared-channel goodput"). A station
//!   with no route yet (hops unknown) uses CSMA. The phases assume one clock for the string
//!   (the simulator's virtual time).
//!
//! Without a MAC (the default, and what the daemons run: on UDP the carrier is whatever the
//! impairment wrapper makes it, idle) the pump is unchanged. `docs/protocol-net.md`
//! "Medium access" gives the choice and figures.
//!
//! [`pump`]: crate::pump
//! [`Host::carrier_busy`]: crate::Host::carrier_busy

use crate::{Duration, Instant, Transmit};

/// Which MAC a station runs (config key `mac`: `"none"`, `"csma"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MacKind {
    /// Transmit as soon as the transmitter is free (a collision-free medium, UDP, serial).
    #[default]
    None,
    /// Carrier sense with random backoff before every frame.
    Csma,
    /// Phases by hop count, reused every `period` hops.
    Schedule,
}

impl MacKind {
    /// The stable name (config files, reports).
    pub fn as_str(self) -> &'static str {
        match self {
            MacKind::None => "none",
            MacKind::Csma => "csma",
            MacKind::Schedule => "schedule",
        }
    }

    /// The kind of a stable name.
    pub fn from_name(name: &str) -> Option<MacKind> {
        match name {
            "none" => Some(MacKind::None),
            "csma" => Some(MacKind::Csma),
            "schedule" => Some(MacKind::Schedule),
            _ => None,
        }
    }
}

/// The MAC's tunables.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MacConfig {
    pub kind: MacKind,
    /// The link rate (a frame's air time, for the schedule).
    pub bit_rate_bps: u32,
    /// Schedule: phases per cycle (the reuse distance in hops), at least 1.
    pub period: u8,
    /// Schedule: the length of one phase.
    pub phase: Duration,
    /// One backoff unit.
    pub slot: Duration,
    /// The first backoff is drawn from `0..2^min_exponent` units.
    pub min_exponent: u8,
    /// Each busy carrier doubles the window up to `0..2^max_exponent` units.
    pub max_exponent: u8,
    /// After this many busy carriers in a row the frame goes anyway (the link ARQ above
    /// recovers it if it collides): a frame never waits unboundedly for the air.
    pub max_backoffs: u8,
}

/// Largest `max_exponent` (a window of 2^15 units).
pub const MAX_MAC_EXPONENT: u8 = 15;

impl MacConfig {
    /// Defaults of `kind` for a link of `bit_rate_bps`: the CSMA unit is a tenth of a
    /// 72-byte frame's air time (1 ms at 57.6 kbit/s, at least 20 µs), windows of 8 to 64
    /// units, 6 backoffs; the schedule's period 3 (a radio range of one hop) and phases of
    /// 1000 bytes' air time (139 ms at 57.6 kbit/s).
    pub fn new(kind: MacKind, bit_rate_bps: u32) -> MacConfig {
        let rate = u64::from(bit_rate_bps.max(1));
        let frame_us = 72u64 * 8 * 1_000_000 / rate;
        MacConfig {
            kind,
            bit_rate_bps: bit_rate_bps.max(1),
            period: 3,
            phase: Duration::from_micros((1000 * 8 * 1_000_000u64).div_ceil(rate)),
            slot: Duration::from_micros((frame_us / 10).max(20)),
            min_exponent: 3,
            max_exponent: 6,
            max_backoffs: 6,
        }
    }
}

/// One station's MAC state: the frame held (at most one), its backoff end, the window.
#[derive(Debug)]
pub struct Mac {
    config: MacConfig,
    rng: u64,
    exponent: u8,
    backoffs: u8,
    held: Option<Transmit>,
    until: Instant,
    /// Hops to the gateway (the schedule's phase), from the machine.
    hops: Option<u8>,
    /// Busy carriers seen at a backoff's end (each a deferral).
    deferrals: u64,
    /// Frames sent after `max_backoffs` busy carriers.
    forced: u64,
}

impl Mac {
    /// A MAC with its own random stream (`seed`: distinct per station, e.g. from its id).
    pub fn new(config: MacConfig, seed: u64) -> Mac {
        let max = config.max_exponent.min(MAX_MAC_EXPONENT);
        let config = MacConfig {
            max_exponent: max,
            min_exponent: config.min_exponent.min(max),
            period: config.period.max(1),
            phase: config.phase.max(Duration::from_micros(1)),
            bit_rate_bps: config.bit_rate_bps.max(1),
            ..config
        };
        Mac {
            exponent: config.min_exponent,
            config,
            rng: seed ^ 0x9E37_79B9_7F4A_7C15,
            backoffs: 0,
            held: None,
            until: Instant::ZERO,
            hops: None,
            deferrals: 0,
            forced: 0,
        }
    }

    /// Whether a frame waits in the MAC (then the machine is not asked for another).
    pub fn holding(&self) -> bool {
        self.held.is_some()
    }

    /// The station's hops to the gateway (`None`: no route), the schedule's phase.
    pub fn set_hops(&mut self, hops: Option<u8>) {
        self.hops = hops;
    }

    /// The machine's next frame: held through a random backoff of `0..2^min_exponent`
    /// units (CSMA, or a schedule without hops) or until its phase (schedule).
    pub fn offer(&mut self, now: Instant, t: Transmit) {
        self.exponent = self.config.min_exponent;
        self.backoffs = 0;
        self.until = match (self.config.kind, self.hops) {
            (MacKind::Schedule, Some(_)) => now,
            _ => now + self.draw(),
        };
        self.held = Some(t);
    }

    /// The held frame if it may go now (`busy`: the carrier the host senses now). CSMA: its
    /// backoff is over and the carrier idle (busy: the window doubles, a new backoff).
    /// Schedule: inside its phase, it ends before the phase does and the carrier is idle.
    pub fn poll(&mut self, now: Instant, busy: bool) -> Option<Transmit> {
        if self.held.is_none() || now < self.until {
            return None;
        }
        if self.config.kind == MacKind::Schedule {
            if let Some(h) = self.hops {
                return self.poll_phase(now, busy, h);
            }
        }
        if busy && self.backoffs < self.config.max_backoffs {
            self.backoffs += 1;
            self.deferrals += 1;
            self.exponent = (self.exponent + 1).min(self.config.max_exponent);
            self.until = now + self.draw();
            return None;
        }
        if busy {
            self.forced += 1;
        }
        self.held.take()
    }

    /// Schedule: the held frame goes if `now` is inside phase `hops mod period` with room
    /// for it (a frame longer than a phase goes only at a phase's start) on an idle carrier;
    /// otherwise it waits for its next phase (busy inside it: one CSMA unit).
    fn poll_phase(&mut self, now: Instant, busy: bool, hops: u8) -> Option<Transmit> {
        let len = self.held.as_ref().map_or(0, |t| t.bytes.len());
        let air = (len as u64)
            .saturating_mul(8_000_000)
            .div_ceil(u64::from(self.config.bit_rate_bps));
        // At most 2^56 µs, so `period` (≤ 255) phases never overflow.
        let phase = u64::try_from(self.config.phase.as_micros())
            .unwrap_or(u64::MAX)
            .min(u64::MAX / 256);
        let period = u64::from(self.config.period);
        let cycle = phase.saturating_mul(period);
        let t = now.as_micros();
        let pos = t % cycle;
        // Phase −hops: a parent's phase follows its child's, so a frame climbs one hop a
        // phase.
        let start = ((period - u64::from(hops) % period) % period) * phase;
        let end = start + phase;
        let fits = pos.saturating_add(air) <= end
            || (air > phase && pos < start.saturating_add(self.slot_us()));
        if pos >= start && pos < end && fits {
            if !busy {
                return self.held.take();
            }
            self.deferrals += 1;
            self.until = now + self.config.slot;
            return None;
        }
        let next = if pos < start {
            (t - pos).saturating_add(start)
        } else {
            (t - pos).saturating_add(cycle).saturating_add(start)
        };
        self.until = Instant::from_micros(next);
        None
    }

    /// When the held frame's backoff ends (`None`: nothing held).
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.held.as_ref().map(|_| self.until)
    }

    /// Drops the held frame (the station lost power).
    pub fn reset(&mut self) {
        self.held = None;
        self.backoffs = 0;
        self.exponent = self.config.min_exponent;
    }

    /// Busy carriers seen at the end of a backoff.
    pub fn deferrals(&self) -> u64 {
        self.deferrals
    }

    /// Frames sent on a busy carrier after `max_backoffs` deferrals.
    pub fn forced(&self) -> u64 {
        self.forced
    }

    /// The longest a frame can wait in the MAC: the sum of every window's largest draw.
    pub fn max_wait(&self) -> Duration {
        let mut units = 0u64;
        let mut e = self.config.min_exponent;
        for _ in 0..=self.config.max_backoffs {
            units += (1u64 << e) - 1;
            e = (e + 1).min(self.config.max_exponent);
        }
        Duration::from_micros(self.slot_us().saturating_mul(units))
    }

    fn slot_us(&self) -> u64 {
        u64::try_from(self.config.slot.as_micros()).unwrap_or(u64::MAX)
    }

    /// A backoff of `0..2^exponent` units (splitmix64).
    fn draw(&mut self) -> Duration {
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let units = z & ((1u64 << self.exponent) - 1);
        Duration::from_micros(self.slot_us().saturating_mul(units))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: u8) -> Transmit {
        Transmit { bytes: vec![n; 4] }
    }

    fn cfg() -> MacConfig {
        MacConfig::new(MacKind::Csma, 57_600)
    }

    #[test]
    fn names_round_trip() {
        for k in [MacKind::None, MacKind::Csma] {
            assert_eq!(MacKind::from_name(k.as_str()), Some(k));
        }
        assert_eq!(MacKind::from_name("aloha"), None);
        assert_eq!(cfg().slot, Duration::from_micros(1000));
    }

    #[test]
    fn idle_carrier_sends_after_the_backoff_and_not_before() {
        let mut m = Mac::new(cfg(), 7);
        let t0 = Instant::from_micros(1_000_000);
        m.offer(t0, frame(1));
        assert!(m.holding());
        let until = m.poll_timeout().expect("a held frame has a timer");
        assert!(until >= t0 && until < t0 + Duration::from_micros(8_000));
        if until > t0 {
            assert!(m.poll(t0, false).is_none(), "still backing off");
        }
        assert_eq!(m.poll(until, false).map(|t| t.bytes), Some(vec![1; 4]));
        assert!(!m.holding());
        assert_eq!(m.poll_timeout(), None);
        assert!(m.poll(until, false).is_none(), "nothing held");
    }

    #[test]
    fn busy_carrier_defers_with_a_growing_window_then_sends_bounded() {
        let c = cfg();
        let mut m = Mac::new(c, 3);
        let mut now = Instant::ZERO;
        m.offer(now, frame(2));
        let mut waits = 0;
        let sent = loop {
            waits += 1;
            assert!(waits <= 100, "bounded");
            now = m.poll_timeout().expect("held");
            if let Some(t) = m.poll(now, true) {
                break t;
            }
        };
        assert_eq!(sent.bytes, vec![2; 4]);
        assert_eq!(m.deferrals(), u64::from(c.max_backoffs));
        assert_eq!(m.forced(), 1);
        assert!(
            now <= Instant::ZERO + m.max_wait(),
            "{now:?} > {:?}",
            m.max_wait()
        );
        // 7 + 15 + 31 + 63 × 4 units of 1 ms.
        assert_eq!(m.max_wait(), Duration::from_micros(305_000));
    }

    #[test]
    fn seeded_backoffs_are_reproducible_and_differ_between_stations() {
        let draws = |seed: u64| {
            let mut m = Mac::new(cfg(), seed);
            (0..32)
                .map(|i| {
                    let now = Instant::from_micros(i * 100_000);
                    m.offer(now, frame(0));
                    let at = m.poll_timeout().expect("held");
                    m.reset();
                    at.as_micros() - now.as_micros()
                })
                .collect::<Vec<u64>>()
        };
        assert_eq!(draws(11), draws(11));
        assert_ne!(draws(11), draws(12));
        let d = draws(11);
        assert!(d.iter().all(|&u| u < 8_000 && u % 1000 == 0));
        assert!(d.iter().any(|&u| u != d[0]), "random: {d:?}");
    }

    #[test]
    fn the_schedule_sends_only_inside_its_phase_with_room_for_the_frame() {
        let c = MacConfig {
            period: 3,
            phase: Duration::from_micros(100_000),
            slot: Duration::from_micros(1000),
            ..MacConfig::new(MacKind::Schedule, 80_000)
        };
        // 100 bytes = 10 ms of air at 80 kbit/s.
        let f = Transmit {
            bytes: vec![0; 100],
        };
        let mut m = Mac::new(c, 1);
        m.set_hops(Some(5)); // phase -5 mod 3 = 1: [100, 200) ms of every 300 ms cycle
        m.offer(Instant::from_micros(20_000), f.clone());
        assert!(m.poll(Instant::from_micros(20_000), false).is_none());
        assert_eq!(m.poll_timeout(), Some(Instant::from_micros(100_000)));
        // Busy inside the phase: one unit later.
        assert!(m.poll(Instant::from_micros(100_000), true).is_none());
        assert_eq!(m.poll_timeout(), Some(Instant::from_micros(101_000)));
        assert!(m.poll(Instant::from_micros(101_000), false).is_some());
        // Too late in the phase for 10 ms: the next cycle's phase.
        m.offer(Instant::from_micros(195_000), f.clone());
        assert!(m.poll(Instant::from_micros(195_000), false).is_none());
        assert_eq!(m.poll_timeout(), Some(Instant::from_micros(400_000)));
        assert!(m.poll(Instant::from_micros(400_000), false).is_some());
        // Exactly fitting at the end goes.
        m.offer(Instant::from_micros(490_000), f.clone());
        assert!(m.poll(Instant::from_micros(490_000), false).is_some());
        // A frame longer than a phase goes only at a phase's start.
        let big = Transmit {
            bytes: vec![0; 2000],
        };
        m.offer(Instant::from_micros(410_000), big);
        assert!(m.poll(Instant::from_micros(410_000), false).is_none());
        assert_eq!(m.poll_timeout(), Some(Instant::from_micros(700_000)));
        assert!(m.poll(Instant::from_micros(700_000), false).is_some());
        // No route: CSMA backoff (within the first window of 8 units).
        m.set_hops(None);
        m.offer(Instant::from_micros(0), f.clone());
        let at = m.poll_timeout().expect("held");
        assert!(at < Instant::from_micros(8_000));
        assert!(m.poll(at, false).is_some());
        // Stations a period apart share the phase; neighbours do not.
        let phase_of = |hops: u8| {
            let mut m = Mac::new(c, 2);
            m.set_hops(Some(hops));
            m.offer(Instant::ZERO, f.clone());
            let _ = m.poll(Instant::ZERO, false);
            m.poll_timeout().map_or(0, |t| t.as_micros() / 100_000)
        };
        assert_eq!(phase_of(1), phase_of(4));
        // Extreme settings saturate, never wrap.
        let huge = MacConfig {
            period: u8::MAX,
            phase: Duration::from_secs(u64::MAX / 4),
            ..c
        };
        let mut m = Mac::new(huge, 3);
        m.set_hops(Some(1));
        let late = Instant::from_micros(u64::MAX - 5);
        m.offer(late, f.clone());
        let _ = m.poll(late, false);
        assert!(m.holding() || m.poll_timeout().is_none());
        assert_ne!(phase_of(1), phase_of(2));
        assert_ne!(phase_of(2), phase_of(3));
    }

    #[test]
    fn a_reset_drops_the_held_frame() {
        let mut m = Mac::new(cfg(), 1);
        m.offer(Instant::ZERO, frame(3));
        m.reset();
        assert!(!m.holding());
        assert!(m.poll(Instant::from_micros(1_000_000), false).is_none());
    }
}
