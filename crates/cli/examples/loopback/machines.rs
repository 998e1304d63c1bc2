//! Real `borelink_net::{Node, Gateway}` machines in bench threads on loopback UDP (the
//! origin and the gateway; each wake-up handles every datagram waiting before transmitting),
//! their configs and the state they share with the bench's main thread.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use borelink_net::{Gateway, GatewayConfig, GatewayEvent, GatewayStats, Node, NodeConfig};
use borelink_net::{NeighborInfo, NodeStats};
use borelink_proto::NodeId;

use super::{each_frame, recv_burst, transmit_all, LatencyBook, StillSensor, SAMPLES_PER_BATCH};

/// Link bit rate given to every machine and daemon: 1 Gbit/s, so that no bit-rate-derived
/// timer or queue bound (ack delay, RTO floor, queue air-time cap) is the limit.
pub const FAST_BPS: u32 = 1_000_000_000;

/// State shared between the bench's machine threads and its main thread.
#[derive(Default)]
pub struct Shared {
    pub stop: AtomicBool,
    /// Samples of the tracked origin delivered by the gateway (deduplicated, in order).
    pub delivered: AtomicU64,
    /// Samples of every other origin (the relays' own minimal sensors).
    pub delivered_other: AtomicU64,
    /// Samples the origin has submitted to its machine so far.
    pub submitted: AtomicU64,
    /// The origin's end-to-end congestion window (batches), as last seen.
    pub cwnd: AtomicU64,
    /// Datagrams the gateway received from its peers, and the frames they carried.
    pub datagrams_in: AtomicU64,
    pub frames_in: AtomicU64,
    pub latency: Mutex<LatencyBook>,
}

/// How the bench origin offers load.
#[derive(Clone, Copy, Debug)]
pub enum Load {
    /// Keep this many own samples unacknowledged in the origin's ring (far more than the
    /// congestion window lets into the network): the protocol decides the rate.
    Saturate { backlog_samples: u64 },
    /// One batch every `interval`, each timed from completion to delivery.
    Periodic { interval: Duration },
}

pub(super) fn machine_now(t0: Instant) -> borelink_net::Instant {
    borelink_net::Instant::from_micros(t0.elapsed().as_micros() as u64)
}

pub(super) fn wait_for(
    deadline: Option<borelink_net::Instant>,
    now: borelink_net::Instant,
) -> Duration {
    let cap = Duration::from_millis(5);
    match deadline {
        Some(d) => Duration::from_micros(d.as_micros().saturating_sub(now.as_micros())).min(cap),
        None => cap,
    }
}

/// Runs a string-node machine (the bench's origin) on `sock` until `shared.stop`.
pub fn spawn_origin(
    sock: UdpSocket,
    peers: Vec<SocketAddr>,
    pack_bytes: usize,
    cfg: NodeConfig,
    load: Load,
    shared: Arc<Shared>,
) -> JoinHandle<OriginReport> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut sensor = StillSensor::new(cfg.id, u64::from(cfg.id));
        let mut node = Node::new(cfg, 1, machine_now(t0));
        // Waits are `ppoll`s; reads never block (a burst is drained per wake-up).
        let _ = sock.set_nonblocking(true);
        let mut next_submit = Instant::now();
        let mut buf = vec![0u8; 65_536];
        while !shared.stop.load(Ordering::Relaxed) {
            let joined = node.parent().is_some();
            match load {
                Load::Saturate { backlog_samples } if joined => {
                    while node.unacked_samples() + SAMPLES_PER_BATCH as u64 <= backlog_samples {
                        let now = machine_now(t0);
                        node.submit_samples(now, sensor.batch(now.as_micros() / 1000));
                        shared
                            .submitted
                            .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                    }
                }
                Load::Periodic { interval } if joined && Instant::now() >= next_submit => {
                    let now = machine_now(t0);
                    let b = sensor.batch(now.as_micros() / 1000);
                    if let Ok(mut book) = shared.latency.lock() {
                        book.submitted(b.first_seq, Instant::now());
                    }
                    node.submit_samples(now, b);
                    shared
                        .submitted
                        .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                    next_submit += interval;
                    if next_submit < Instant::now() {
                        next_submit = Instant::now() + interval;
                    }
                }
                _ => {}
            }
            let now = machine_now(t0);
            transmit_all(&sock, &peers, pack_bytes, || node.poll_transmit(now));
            while node.poll_event().is_some() {}
            shared
                .cwnd
                .store(node.e2e_window().0 as u64, Ordering::Relaxed);
            let mut wait = wait_for(node.poll_timeout(), machine_now(t0));
            if let Load::Periodic { .. } = load {
                wait = wait.min(next_submit.saturating_duration_since(Instant::now()));
            }
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                each_frame(d, |f| node.handle_frame(machine_now(t0), f));
            });
            let now = machine_now(t0);
            if node.poll_timeout().is_some_and(|t| t <= now) {
                node.handle_timeout(now);
            }
        }
        OriginReport {
            stats: node.stats(),
            neighbors: node.neighbors(),
            cwnd: node.e2e_window(),
        }
    })
}

/// What the origin machine reports when it stops.
pub struct OriginReport {
    pub stats: NodeStats,
    pub neighbors: Vec<NeighborInfo>,
    /// End-to-end congestion window (batches) and batches in the network.
    pub cwnd: (f64, usize),
}

/// Runs the gateway machine on `sock` until `shared.stop`, counting the samples of `track`.
pub fn spawn_gateway(
    sock: UdpSocket,
    peers: Vec<SocketAddr>,
    pack_bytes: usize,
    cfg: GatewayConfig,
    track: NodeId,
    shared: Arc<Shared>,
) -> JoinHandle<GatewayStats> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut gw = Gateway::new(cfg, machine_now(t0));
        let _ = sock.set_nonblocking(true);
        let mut buf = vec![0u8; 65_536];
        while !shared.stop.load(Ordering::Relaxed) {
            let now = machine_now(t0);
            transmit_all(&sock, &peers, pack_bytes, || gw.poll_transmit(now));
            let wait = wait_for(gw.poll_timeout(), machine_now(t0));
            let mut heard = false;
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                heard = true;
                shared.datagrams_in.fetch_add(1, Ordering::Relaxed);
                each_frame(d, |f| {
                    shared.frames_in.fetch_add(1, Ordering::Relaxed);
                    gw.handle_frame(machine_now(t0), f);
                });
            });
            if heard {
                gateway_events(&mut gw, track, &shared);
            }
            let now = machine_now(t0);
            if gw.poll_timeout().is_some_and(|t| t <= now) {
                gw.handle_timeout(now);
                gateway_events(&mut gw, track, &shared);
            }
        }
        gw.stats()
    })
}

/// Counts delivered samples and times the tracked origin's batches (delivery instant: now,
/// right after the machine call that produced the events).
fn gateway_events(gw: &mut Gateway, track: NodeId, shared: &Shared) {
    let at = Instant::now();
    while let Some(ev) = gw.poll_event() {
        let GatewayEvent::Delivered(b) = ev else {
            continue;
        };
        let n = b.samples.0.len() as u32;
        if b.origin != track {
            shared
                .delivered_other
                .fetch_add(u64::from(n), Ordering::Relaxed);
            continue;
        }
        shared.delivered.fetch_add(u64::from(n), Ordering::Relaxed);
        if let Ok(mut book) = shared.latency.lock() {
            book.delivered(b.first_seq, n, at);
        }
    }
}

/// Machine config of the bench origin: fast link, every frame one 10-sample batch.
pub fn origin_config(id: NodeId) -> NodeConfig {
    let mut c = NodeConfig::new(id);
    c.link_bit_rate_bps = FAST_BPS;
    c.beacon_interval = borelink_net::Duration::from_secs(1);
    c.max_batch_samples = SAMPLES_PER_BATCH;
    c
}

/// Machine config of the bench gateway: fast link, 1 s beacons, `ack_interval` end-to-end
/// ack period (an ack goes out after an eighth of it once 256 new samples arrived).
pub fn gateway_config(ack_interval: Duration) -> GatewayConfig {
    GatewayConfig {
        link_bit_rate_bps: FAST_BPS,
        beacon_interval: borelink_net::Duration::from_secs(1),
        e2e_ack_interval: borelink_net::Duration::from_micros(ack_interval.as_micros() as u64),
        ..GatewayConfig::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loopback::{bind_loopback, quantile, wait_until, DEFAULT_PACK_BYTES};

    /// The origin and gateway machines on loopback, directly in range (no daemon): the
    /// origin joins, delivers in order and every timed batch is matched.
    #[test]
    fn origin_and_gateway_machines_deliver_on_loopback() {
        let shared = Arc::new(Shared::default());
        shared.latency.lock().unwrap().recording = true;
        let (gs, os) = (bind_loopback().unwrap(), bind_loopback().unwrap());
        let (ga, oa) = (gs.local_addr().unwrap(), os.local_addr().unwrap());
        let g = spawn_gateway(
            gs,
            vec![oa],
            DEFAULT_PACK_BYTES,
            gateway_config(Duration::from_millis(20)),
            1,
            shared.clone(),
        );
        let load = Load::Periodic {
            interval: Duration::from_millis(5),
        };
        let o = spawn_origin(
            os,
            vec![ga],
            DEFAULT_PACK_BYTES,
            origin_config(1),
            load,
            shared.clone(),
        );
        let ok = wait_until(Duration::from_secs(10), || {
            shared.delivered.load(Ordering::Relaxed) >= 100
        });
        shared.stop.store(true, Ordering::Relaxed);
        let (gstats, ostats) = (g.join().unwrap(), o.join().unwrap().stats);
        assert!(ok, "delivered {}", shared.delivered.load(Ordering::Relaxed));
        assert!(gstats.samples_delivered >= 100);
        assert!(ostats.frames_sent >= 10);
        let book = shared.latency.lock().unwrap();
        assert!(book.samples.len() >= 10, "{} timed", book.samples.len());
        assert!(quantile(&book.samples, 0.5).unwrap() < Duration::from_secs(1));
    }
}
