//! One way to drive a machine: the [`Machine`] trait (the driving contract of the crate
//! docs, implemented by [`Node`] and [`Gateway`]) and [`pump`], the sans-IO step every driver
//! runs after each input (the simulator on its virtual clock, the daemons through
//! `borelink-drive`'s tokio loop).

use crate::{Gateway, GatewayEvent, Instant, Node, NodeEvent, Transmit};

/// A protocol machine: fed frames heard on the medium and the time, it hands back frames to
/// transmit, its next timer and events.
pub trait Machine {
    /// What the machine tells its owner ([`NodeEvent`], [`GatewayEvent`]).
    type Event;

    /// A frame heard on the medium (one encoded frame, framing included). Corrupt frames are
    /// counted, never a panic.
    fn handle_frame(&mut self, now: Instant, bytes: &[u8]);

    /// Call when `now >= poll_timeout()`.
    fn handle_timeout(&mut self, now: Instant);

    /// The next frame to put on the medium; call whenever the transmitter is free.
    fn poll_transmit(&mut self, now: Instant) -> Option<Transmit>;

    /// When `handle_timeout` is next due (`None`: nothing scheduled).
    fn poll_timeout(&self) -> Option<Instant>;

    /// The next event; call until `None` after every call above.
    fn poll_event(&mut self) -> Option<Self::Event>;
}

/// `Machine` for a machine type whose inherent methods are the contract.
macro_rules! inherent_machine {
    ($machine:ty, $event:ty) => {
        impl Machine for $machine {
            type Event = $event;

            fn handle_frame(&mut self, now: Instant, bytes: &[u8]) {
                <$machine>::handle_frame(self, now, bytes)
            }

            fn handle_timeout(&mut self, now: Instant) {
                <$machine>::handle_timeout(self, now)
            }

            fn poll_transmit(&mut self, now: Instant) -> Option<Transmit> {
                <$machine>::poll_transmit(self, now)
            }

            fn poll_timeout(&self) -> Option<Instant> {
                <$machine>::poll_timeout(self)
            }

            fn poll_event(&mut self) -> Option<$event> {
                <$machine>::poll_event(self)
            }
        }
    };
}

inherent_machine!(Node, NodeEvent);
inherent_machine!(Gateway, GatewayEvent);

/// The driver's side of [`pump`]: where the machine lives, what is done with its events and
/// transmits, and whether the transmitter is free.
pub trait Host {
    /// The machine driven.
    type M: Machine + ?Sized;

    /// The machine, or `None` while it is down (then `pump` does nothing).
    fn machine(&mut self) -> Option<&mut Self::M>;

    /// One event of the machine (may call back into the machine, e.g. `param_result`).
    fn on_event(&mut self, now: Instant, event: <Self::M as Machine>::Event);

    /// Whether the transmitter can take a frame now.
    fn transmitter_free(&self) -> bool;

    /// A frame to put on the medium (the transmitter is busy until the host says it is
    /// free again).
    fn transmit(&mut self, now: Instant, transmit: Transmit);
}

/// After an input: drain the machine's events (handing each to the host), give the
/// transmitter a frame while it is free, and repeat until neither made progress. Returns the
/// machine's next timer, or `None` if the machine is down or has none; `events` is a reusable
/// buffer (left empty).
pub fn pump<H: Host>(
    host: &mut H,
    now: Instant,
    events: &mut Vec<<H::M as Machine>::Event>,
) -> Option<Instant> {
    loop {
        let machine = host.machine()?;
        events.extend(core::iter::from_fn(|| machine.poll_event()));
        let mut progressed = !events.is_empty();
        for e in events.drain(..) {
            host.on_event(now, e);
        }
        if host.transmitter_free() {
            if let Some(t) = host.machine()?.poll_transmit(now) {
                host.transmit(now, t);
                progressed = true;
            }
        }
        if !progressed {
            break;
        }
    }
    host.machine()?.poll_timeout()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Duration, GatewayConfig, NodeConfig};

    /// A host that records what `pump` did, over a real gateway.
    struct Rec {
        gw: Option<Gateway>,
        free: bool,
        sent: usize,
    }

    impl Host for Rec {
        type M = Gateway;
        fn machine(&mut self) -> Option<&mut Gateway> {
            self.gw.as_mut()
        }
        fn on_event(&mut self, _: Instant, _: GatewayEvent) {}
        fn transmitter_free(&self) -> bool {
            self.free
        }
        fn transmit(&mut self, _: Instant, _: Transmit) {
            self.sent += 1;
            // One frame at a time: busy until the medium says done.
            self.free = false;
        }
    }

    #[test]
    fn pump_sends_one_frame_per_free_transmitter_and_returns_the_timer() {
        let mut h = Rec {
            gw: Some(Gateway::new(GatewayConfig::default(), Instant::ZERO)),
            free: true,
            sent: 0,
        };
        let mut buf = Vec::new();
        let mut now = Instant::ZERO;
        let mut timer = pump(&mut h, now, &mut buf);
        // Run the timers until the gateway beacons.
        for _ in 0..100 {
            if h.sent > 0 {
                break;
            }
            now = timer.expect("the gateway always has a timer");
            if let Some(g) = h.gw.as_mut() {
                g.handle_timeout(now);
            }
            timer = pump(&mut h, now, &mut buf);
        }
        assert_eq!(h.sent, 1, "one frame, then the transmitter is busy");
        assert_eq!(timer, h.gw.as_ref().and_then(Gateway::poll_timeout));
        // Busy: nothing more is taken, even once its timer passed.
        let later = now + Duration::from_secs(30);
        if let Some(g) = h.gw.as_mut() {
            g.handle_timeout(later);
        }
        assert!(pump(&mut h, later, &mut buf).is_some());
        assert_eq!(h.sent, 1);
        h.free = true;
        pump(&mut h, later, &mut buf);
        assert_eq!(h.sent, 2, "free again: the next frame goes");
        h.gw = None;
        assert_eq!(pump(&mut h, later, &mut buf), None);
        assert!(buf.is_empty());
    }

    #[test]
    fn both_machines_drive_through_the_trait() {
        fn first_timer<M: Machine>(m: &mut M) -> Option<Instant> {
            m.handle_timeout(Instant::ZERO);
            while m.poll_event().is_some() {}
            m.poll_timeout()
        }
        let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
        let mut n = Node::new(NodeConfig::new(2), 1, Instant::ZERO);
        assert!(first_timer(&mut g).is_some());
        assert!(first_timer(&mut n).is_some());
    }
}
