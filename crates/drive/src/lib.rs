//! The daemons' loop (tokio), shared by `borelink-node` and `borelink-gateway`: a [`Driver`]
//! owns a sans-IO [`borelink_net::Machine`], a [`borelink_link::Link`] and its transmitter,
//! and runs the machine by `borelink_net`'s driving contract.
//!
//! One loop shape for both daemons:
//! ```text
//! loop {
//!     driver.pump(&mut events);          // events out, transmitter refilled while free
//!     handle(events);                    // the daemon's own event handling (store, sensors)
//!     match driver.next(owner_input).await { .. }   // one input: frames, timer, send done, or the daemon's own
//! }
//! ```
//! The transmitter sends one datagram at a time (the frames ready together that fit one
//! datagram of a packing UDP link, one frame otherwise). Each send is polled once at once:
//! on a fast medium (a UDP socket with room) it completes there and then, with no task hop
//! or channel per datagram, and the machine is asked for the next frame straight away; a send
//! that has to wait (a full socket, a slow serial write, a rate-limited link) is kept and
//! polled by [`Driver::next`] beside reception, so it never stalls reception, and the machine
//! chooses the next frame only when the transmitter is free again. Frames already waiting
//! after a receive are handled before transmitting (up to [`RX_BURST`]), so a burst is
//! acknowledged with one link ack.
//!
//! Owns no protocol logic and no daemon logic; arrows: `node`, `gateway` → `drive` →
//! `link`, `net`.
#![forbid(unsafe_code)]

use std::future::Future;
use std::pin::Pin;

use borelink_link::{Link, LinkError, LinkSender, Packer};
use borelink_net::{pump, Host, Instant, Machine, Transmit};

/// Most extra frames handled after one receive before the machine transmits.
pub const RX_BURST: usize = 32;

/// Most send failures kept for one report (more are counted in the link's `tx_errors`).
pub const MAX_KEPT_ERRORS: usize = 16;

/// What [`Driver::next`] waited for.
#[derive(Debug)]
pub enum Input<T> {
    /// Frames were received and handed to the machine (how many).
    Received(u64),
    /// Receiving failed (the frame, if any, is lost; `Closed`: the stream ended).
    ReceiveError(LinkError),
    /// The machine's timer was due and was handled.
    Timer,
    /// The transmitter finished datagrams carrying `frames` frames since the last report
    /// (a failure leaves its frames to the protocol's retransmission).
    Sent {
        frames: u64,
        result: Result<(), LinkError>,
    },
    /// The daemon's own input completed first.
    Owner(T),
}

/// A machine driven over a link in a tokio runtime.
pub struct Driver<M: Machine> {
    machine: M,
    origin: tokio::time::Instant,
    link: Link,
    tx: Transmitter,
    scratch: Vec<M::Event>,
}

impl<M: Machine> Driver<M> {
    /// A driver for `machine` over `link` (must run inside a tokio runtime). The machine's
    /// clock (`Instant::ZERO`) is now.
    pub fn new(machine: M, link: Link) -> Self {
        let tx = Transmitter::new(link.sender());
        Driver {
            machine,
            origin: tokio::time::Instant::now(),
            link,
            tx,
            scratch: Vec::new(),
        }
    }

    /// The machine (for the daemon's own calls: submit samples, push parameters, ...).
    pub fn machine(&mut self) -> &mut M {
        &mut self.machine
    }

    /// The machine, read-only.
    pub fn machine_ref(&self) -> &M {
        &self.machine
    }

    /// The link (addresses, counters).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// The machine's clock now.
    pub fn now(&self) -> Instant {
        Instant::from_micros(self.origin.elapsed().as_micros() as u64)
    }

    /// The tokio time of machine time `t`.
    pub fn deadline(&self, t: Instant) -> tokio::time::Instant {
        self.origin + std::time::Duration::from_micros(t.as_micros())
    }

    /// The sans-IO step ([`borelink_net::pump`]): appends the machine's events to `events`
    /// and gives the transmitter the next datagram while it is free. Call after every input
    /// and after handling events that called into the machine.
    pub fn pump(&mut self, events: &mut Vec<M::Event>) {
        let now = self.now();
        let mut host = PumpHost {
            machine: &mut self.machine,
            tx: &mut self.tx,
            events,
        };
        let _ = pump(&mut host, now, &mut self.scratch);
        self.tx.send_ready();
    }

    /// Waits for one input: frames heard (handed to the machine, a waiting burst with
    /// them), the machine's timer (handled), the transmitter finishing datagrams (reported
    /// first, without waiting, when sends completed at once), or `owner` (the daemon's own
    /// inputs; dropped if something else comes first, so it must be cancel-safe).
    pub async fn next<T>(&mut self, owner: impl Future<Output = T>) -> Input<T> {
        if let Some(report) = self.tx.take_report() {
            return report;
        }
        let timer = self.machine.poll_timeout().map(|t| self.deadline(t));
        tokio::select! {
            out = owner => Input::Owner(out),
            result = wait_sending(&mut self.tx.sending) => {
                self.tx.finished(result);
                self.tx.take_report().unwrap_or(Input::Sent { frames: 0, result: Ok(()) })
            }
            received = self.link.recv() => match received {
                Ok(bytes) => {
                    let now = self.now();
                    self.machine.handle_frame(now, &bytes);
                    let mut n = 1;
                    for _ in 0..RX_BURST {
                        let Some(Ok(bytes)) = ready_now(self.link.recv()) else {
                            break;
                        };
                        let now = self.now();
                        self.machine.handle_frame(now, &bytes);
                        n += 1;
                    }
                    Input::Received(n)
                }
                Err(e) => Input::ReceiveError(e),
            },
            () = sleep_until(timer) => {
                let now = self.now();
                self.machine.handle_timeout(now);
                Input::Timer
            }
        }
    }

    /// Sends everything the machine has ready, waiting for each datagram (shutdown). Events
    /// are appended to `events`; send failures are returned (the frames are lost).
    pub async fn flush(&mut self, events: &mut Vec<M::Event>) -> Vec<LinkError> {
        loop {
            self.pump(events);
            if self.tx.sending.is_none() {
                return std::mem::take(&mut self.tx.errors);
            }
            let result = wait_sending(&mut self.tx.sending).await;
            self.tx.finished(result);
        }
    }

    /// Lets the datagram in flight finish (frames not yet taken stay in the machine) and
    /// returns the machine's remaining events.
    pub async fn close(&mut self) -> Vec<M::Event> {
        if self.tx.sending.is_some() {
            let result = wait_sending(&mut self.tx.sending).await;
            self.tx.finished(result);
        }
        std::iter::from_fn(|| self.machine.poll_event()).collect()
    }
}

/// The driver stands for its machine: the daemon's own calls (`submit_samples`,
/// `push_params`, ...) go straight through.
impl<M: Machine> std::ops::Deref for Driver<M> {
    type Target = M;
    fn deref(&self) -> &M {
        &self.machine
    }
}

impl<M: Machine> std::ops::DerefMut for Driver<M> {
    fn deref_mut(&mut self) -> &mut M {
        &mut self.machine
    }
}

/// A send that had to wait, with the number of frames its datagram carries.
type Sending = (
    Pin<Box<dyn Future<Output = Result<(), LinkError>> + Send>>,
    u64,
);

/// The datagram being collected, the send in flight, and what finished since the last
/// report.
struct Transmitter {
    sender: LinkSender,
    packer: Packer,
    /// A send that did not complete when first polled (the transmitter is busy).
    sending: Option<Sending>,
    /// Frames of datagrams sent since the last report.
    sent_frames: u64,
    /// Send failures since the last report (at most [`MAX_KEPT_ERRORS`]).
    errors: Vec<LinkError>,
}

impl Transmitter {
    fn new(sender: LinkSender) -> Self {
        let packer = Packer::new(sender.pack_budget());
        Transmitter {
            sender,
            packer,
            sending: None,
            sent_frames: 0,
            errors: Vec::new(),
        }
    }

    /// The transmitter is free (no send waiting).
    fn free(&self) -> bool {
        self.sending.is_none()
    }

    /// A frame the machine gave: the datagram goes when it is full.
    fn push(&mut self, frame: Vec<u8>) {
        if let Some(full) = self.packer.push(frame) {
            self.send(full);
        }
    }

    /// The datagram collected so far goes if the transmitter is free.
    fn send_ready(&mut self) {
        if self.free() {
            if let Some(batch) = self.packer.take() {
                self.send(batch);
            }
        }
    }

    /// Starts sending `batch` and polls it once: a send that completes at once is recorded,
    /// one that has to wait is kept for [`Driver::next`] to finish.
    fn send(&mut self, batch: Vec<Vec<u8>>) {
        let frames = batch.len() as u64;
        let sender = self.sender.clone();
        let mut fut: Pin<Box<dyn Future<Output = Result<(), LinkError>> + Send>> =
            Box::pin(async move { sender.send_batch(batch).await });
        match ready_now(fut.as_mut()) {
            Some(result) => self.finished((frames, result)),
            None => self.sending = Some((fut, frames)),
        }
    }

    /// Records a finished send.
    fn finished(&mut self, (frames, result): (u64, Result<(), LinkError>)) {
        match result {
            Ok(()) => self.sent_frames += frames,
            Err(e) => {
                if self.errors.len() < MAX_KEPT_ERRORS {
                    self.errors.push(e);
                }
            }
        }
    }

    /// What finished since the last report, one input at a time (failures first).
    fn take_report<T>(&mut self) -> Option<Input<T>> {
        if let Some(e) = self.errors.pop() {
            return Some(Input::Sent {
                frames: 0,
                result: Err(e),
            });
        }
        if self.sent_frames > 0 {
            let frames = std::mem::take(&mut self.sent_frames);
            return Some(Input::Sent {
                frames,
                result: Ok(()),
            });
        }
        None
    }
}

/// Finishes the send in flight (pending forever when there is none), clearing the slot.
async fn wait_sending(sending: &mut Option<Sending>) -> (u64, Result<(), LinkError>) {
    match sending {
        Some((fut, frames)) => {
            let result = fut.as_mut().await;
            let frames = *frames;
            *sending = None;
            (frames, result)
        }
        None => std::future::pending().await,
    }
}

/// The borrowed pieces [`pump`] works on.
struct PumpHost<'a, M: Machine> {
    machine: &'a mut M,
    tx: &'a mut Transmitter,
    events: &'a mut Vec<M::Event>,
}

impl<M: Machine> Host for PumpHost<'_, M> {
    type M = M;

    fn machine(&mut self) -> Option<&mut M> {
        Some(self.machine)
    }

    fn on_event(&mut self, _now: Instant, event: M::Event) {
        self.events.push(event);
    }

    fn transmitter_free(&self) -> bool {
        self.tx.free()
    }

    fn transmit(&mut self, _now: Instant, t: Transmit) {
        self.tx.push(t.bytes);
    }
}

/// Polls `f` once: its output if it is ready right now (cancel-safe futures only).
fn ready_now<F: Future>(f: F) -> Option<F::Output> {
    let mut f = std::pin::pin!(f);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match f.as_mut().poll(&mut cx) {
        std::task::Poll::Ready(v) => Some(v),
        std::task::Poll::Pending => None,
    }
}

/// Sleeps until `t`, or forever if `None`.
async fn sleep_until(t: Option<tokio::time::Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests;
