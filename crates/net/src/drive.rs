//! One way to drive a machine: the [`Machine`] trait (the driving contract of the crate
//! docs, implemented by [`Node`] and [`Gateway`]) and [`pump`], the sans-IO step every driver
//! runs after each input (the simulator on its virtual clock, the daemons through
//! `borelink-drive`'s tokio loop).

use crate::{Gateway, GatewayEvent, Instant, Mac, Node, NodeEvent, Transmit};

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

    /// Hops to the gateway (`None`: no route yet), for a schedule MAC's phase. The gateway
    /// is 0 hops from itself.
    fn hops_to_gateway(&self) -> Option<u8> {
        None
    }
}

/// `Machine` for a machine type whose inherent methods are the contract.
macro_rules! inherent_machine {
    ($machine:ty, $event:ty, $hops:expr) => {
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

            fn hops_to_gateway(&self) -> Option<u8> {
                let hops: fn(&$machine) -> Option<u8> = $hops;
                hops(self)
            }
        }
    };
}

inherent_machine!(Node, NodeEvent, |n| (n.hops() != u8::MAX).then(|| n.hops()));
inherent_machine!(Gateway, GatewayEvent, |_| Some(0));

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

    /// The station's MAC on a shared channel (`None`, the default: frames go as soon as the
    /// transmitter is free). [`pump`] hands it the machine's frames and returns its timer.
    fn mac(&mut self) -> Option<&mut Mac> {
        None
    }

    /// Whether the receiver hears the air busy now (carrier sense, asked by the MAC only;
    /// the default, idle, is what UDP and serial links give).
    fn carrier_busy(&self) -> bool {
        false
    }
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
            if host.mac().is_some() {
                progressed |= through_mac(host, now)?;
            } else if let Some(t) = host.machine()?.poll_transmit(now) {
                host.transmit(now, t);
                progressed = true;
            }
        }
        if !progressed {
            break;
        }
    }
    let timer = host.machine()?.poll_timeout();
    match host.mac().and_then(|m| m.poll_timeout()) {
        Some(backoff) => Some(timer.map_or(backoff, |t| t.min(backoff))),
        None => timer,
    }
}

/// The transmitter is free and a MAC runs: the machine's next frame goes to the MAC unless
/// it holds one; the MAC's frame goes out once its backoff is over on an idle carrier.
/// Returns whether a frame was taken from the machine or transmitted (`None`: the machine
/// is down).
fn through_mac<H: Host>(host: &mut H, now: Instant) -> Option<bool> {
    let mut progressed = false;
    let hops = host.machine()?.hops_to_gateway();
    if let Some(m) = host.mac() {
        m.set_hops(hops);
    }
    if !host.mac().is_some_and(|m| m.holding()) {
        if let Some(t) = host.machine()?.poll_transmit(now) {
            if let Some(m) = host.mac() {
                m.offer(now, t);
                progressed = true;
            }
        }
    }
    let busy = host.carrier_busy();
    if let Some(t) = host.mac().and_then(|m| m.poll(now, busy)) {
        host.transmit(now, t);
        progressed = true;
    }
    Some(progressed)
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

    /// A host with a MAC over a real gateway: carrier busy or idle as told.
    struct MacHost {
        gw: Gateway,
        mac: crate::Mac,
        busy: bool,
        free: bool,
        sent: Vec<Instant>,
    }

    impl Host for MacHost {
        type M = Gateway;
        fn machine(&mut self) -> Option<&mut Gateway> {
            Some(&mut self.gw)
        }
        fn on_event(&mut self, _: Instant, _: GatewayEvent) {}
        fn transmitter_free(&self) -> bool {
            self.free
        }
        fn transmit(&mut self, now: Instant, _: Transmit) {
            self.sent.push(now);
            self.free = false;
        }
        fn mac(&mut self) -> Option<&mut crate::Mac> {
            Some(&mut self.mac)
        }
        fn carrier_busy(&self) -> bool {
            self.busy
        }
    }

    #[test]
    fn pump_with_a_mac_defers_on_a_busy_carrier_and_returns_the_backoff_timer() {
        let cfg = crate::MacConfig::new(crate::MacKind::Csma, 57_600);
        let mut h = MacHost {
            gw: Gateway::new(GatewayConfig::default(), Instant::ZERO),
            mac: crate::Mac::new(cfg, 5),
            busy: true,
            free: true,
            sent: Vec::new(),
        };
        let mut buf = Vec::new();
        let mut now = Instant::ZERO;
        let mut timer = pump(&mut h, now, &mut buf);
        // Busy air: the gateway's beacon waits in the MAC through every backoff, then
        // goes (bounded: the MAC's max_wait after it was taken).
        let mut taken_at = None;
        for _ in 0..1000 {
            if !h.sent.is_empty() {
                break;
            }
            now = timer.expect("a timer while a frame waits");
            h.gw.handle_timeout(now);
            timer = pump(&mut h, now, &mut buf);
            if h.mac.holding() {
                taken_at.get_or_insert(now);
                let backoff = h.mac.poll_timeout().expect("held");
                assert!(timer.is_some_and(|t| t <= backoff));
            }
        }
        assert_eq!(h.sent.len(), 1);
        assert!(h.mac.deferrals() > 0 && h.mac.forced() == 1);
        let taken = taken_at.expect("the beacon waited in the MAC");
        assert!(h.sent[0] <= taken + h.mac.max_wait(), "bounded wait");
        // Idle air: the next frame goes within the first window (8 units of 1 ms).
        h.busy = false;
        h.free = true;
        let t0 = now + Duration::from_secs(30);
        h.gw.handle_timeout(t0);
        let mut t = t0;
        timer = pump(&mut h, t, &mut buf);
        for _ in 0..100 {
            if h.sent.len() == 2 {
                break;
            }
            t = timer.expect("timer");
            h.gw.handle_timeout(t);
            timer = pump(&mut h, t, &mut buf);
        }
        assert_eq!(h.sent.len(), 2);
        assert!(
            h.sent[1] < t0 + Duration::from_micros(8_000),
            "{:?}",
            h.sent[1]
        );
        assert_eq!(h.mac.forced(), 1, "no new forced send on idle air");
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
