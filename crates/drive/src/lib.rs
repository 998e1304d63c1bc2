//! The daemons' loop (tokio), shared by `borelink-node` and `borelink-gateway`: a [`Driver`]
//! owns a sans-IO [`borelink_net::Machine`], the receiving side of a [`borelink_link::Link`]
//! and a transmitter task, and runs the machine by `borelink_net`'s driving contract.
//!
//! One loop shape for both daemons:
//! ```text
//! loop {
//!     driver.pump(&mut events);          // events out, transmitter refilled while free
//!     handle(events);                    // the daemon's own event handling (store, sensors)
//!     match driver.next(owner_input).await { .. }   // one input: frames, timer, send done, or the daemon's own
//! }
//! ```
//! The transmitter is a task of its own that sends one datagram at a time (the frames ready
//! together that fit one datagram of a packing UDP link, one frame otherwise), so a slow
//! serial write or a rate-limited link never stalls reception; the machine chooses the next
//! frame only when the transmitter is free. Frames already waiting after a receive are handled
//! before transmitting (up to [`RX_BURST`]), so a burst is acknowledged with one link ack.
//!
//! Owns no protocol logic and no daemon logic; arrows: `node`, `gateway` → `drive` →
//! `link`, `net`.
#![forbid(unsafe_code)]

use std::future::Future;

use borelink_link::{Link, LinkError, LinkSender, Packer};
use borelink_net::{pump, Host, Instant, Machine, Transmit};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

/// Most extra frames handled after one receive before the machine transmits.
pub const RX_BURST: usize = 32;

/// What [`Driver::next`] waited for.
#[derive(Debug)]
pub enum Input<T> {
    /// Frames were received and handed to the machine (how many).
    Received(u64),
    /// Receiving failed (the frame, if any, is lost; `Closed`: the stream ended).
    ReceiveError(LinkError),
    /// The machine's timer was due and was handled.
    Timer,
    /// The transmitter finished a datagram of `frames` frames (a failure leaves them to the
    /// protocol's retransmission).
    Sent {
        frames: u64,
        result: Result<(), LinkError>,
    },
    /// The transmitter task is gone (it panicked): nothing can be sent any more.
    TransmitterGone,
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
    /// Starts the transmitter task (must run inside a tokio runtime). The machine's clock
    /// (`Instant::ZERO`) is now.
    pub fn new(machine: M, link: Link) -> Self {
        let tx = Transmitter::spawn(link.sender());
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
    /// them), the machine's timer (handled), the transmitter finishing a datagram, or
    /// `owner` (the daemon's own inputs; dropped if something else comes first, so it must be
    /// cancel-safe).
    pub async fn next<T>(&mut self, owner: impl Future<Output = T>) -> Input<T> {
        let timer = self.machine.poll_timeout().map(|t| self.deadline(t));
        let tx_busy = !self.tx.free;
        tokio::select! {
            out = owner => Input::Owner(out),
            done = self.tx.done.recv(), if tx_busy => {
                self.tx.free = true;
                match done {
                    Some(result) => Input::Sent { frames: self.tx.in_flight, result },
                    None => Input::TransmitterGone,
                }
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
        let mut errors = Vec::new();
        loop {
            self.pump(events);
            if self.tx.free {
                return errors;
            }
            match self.tx.done.recv().await {
                Some(r) => {
                    self.tx.free = true;
                    if let Err(e) = r {
                        errors.push(e);
                    }
                }
                None => return errors,
            }
        }
    }

    /// Stops the transmitter after the datagram in flight (frames not yet taken stay in the
    /// machine) and returns the machine's remaining events.
    pub async fn close(&mut self) -> Vec<M::Event> {
        self.tx.batches = None;
        if let Some(task) = self.tx.task.take() {
            let _ = task.await;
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

/// The transmitter task's handle and the datagram being collected for it.
struct Transmitter {
    batches: Option<mpsc::Sender<Vec<Vec<u8>>>>,
    done: mpsc::Receiver<Result<(), LinkError>>,
    task: Option<JoinHandle<()>>,
    packer: Packer,
    /// The task is idle (nothing sent and not yet reported done).
    free: bool,
    /// Frames of the datagram in flight.
    in_flight: u64,
}

impl Transmitter {
    fn spawn(sender: LinkSender) -> Self {
        let (batches, batches_rx) = mpsc::channel::<Vec<Vec<u8>>>(1);
        let (done_tx, done) = mpsc::channel(1);
        let packer = Packer::new(sender.pack_budget());
        let task = tokio::spawn(transmit(sender, batches_rx, done_tx));
        Transmitter {
            batches: Some(batches),
            done,
            task: Some(task),
            packer,
            free: true,
            in_flight: 0,
        }
    }

    /// A frame the machine gave: the datagram goes when it is full.
    fn push(&mut self, frame: Vec<u8>) {
        if let Some(full) = self.packer.push(frame) {
            self.send(full);
        }
    }

    /// The datagram collected so far goes if the transmitter is free.
    fn send_ready(&mut self) {
        if self.free {
            if let Some(batch) = self.packer.take() {
                self.send(batch);
            }
        }
    }

    fn send(&mut self, batch: Vec<Vec<u8>>) {
        self.in_flight = batch.len() as u64;
        self.free = false;
        // The channel holds one batch and is empty while the task is free; if the task is
        // gone, `done` reports it (`Input::TransmitterGone`).
        if let Some(b) = &self.batches {
            let _ = b.try_send(batch);
        }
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
        self.tx.free
    }

    fn transmit(&mut self, _now: Instant, t: Transmit) {
        self.tx.push(t.bytes);
    }
}

async fn transmit(
    sender: LinkSender,
    mut batches: mpsc::Receiver<Vec<Vec<u8>>>,
    done: mpsc::Sender<Result<(), LinkError>>,
) {
    while let Some(batch) = batches.recv().await {
        let r = sender.send_batch(batch).await;
        if done.send(r).await.is_err() {
            break;
        }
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
