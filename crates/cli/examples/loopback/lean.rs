//! Lean load for measuring one relay daemon, in the spirit of RFC 2544 (the tester must not
//! be the bottleneck): an origin and a sink that speak only what a relay needs, with the
//! real link layer and nothing above it.
//!
//! - [`spawn_lean_origin`]: node 2. Pre-encoded 10-sample batch bodies framed to node 1 under
//!   a real hop-by-hop ARQ sender (`borelink_net::internals::TxLink`: 32-frame window, RTO,
//!   selective acks, fast retransmit); it reads only the relay's `LinkAck`s (every other
//!   frame it hears is dropped after the header). No resend ring and no sample coding per
//!   frame; instead of congestion control a closed loop like the bare forwarder's: at most
//!   [`LEAN_E2E_WINDOW`] frames sent and not yet counted by the sink (without it the
//!   origin would offer more than the relay forwards, and the relay would spend its time
//!   receiving, acknowledging and dropping the excess).
//! - [`spawn_lean_sink`]: the gateway (node 0). Gateway beacons every second so the relay
//!   joins, a real receive filter (`borelink_net::internals::RxLink`) with link acks when due
//!   (every 4 frames, on a duplicate, or after the 2 ms fast-link ack delay), and a count of
//!   the new frames the relay sends it, checked by header (COBS, CRC-32C, version) but not
//!   parsed further. That count includes the relay's own sensor and status frames (about
//!   0.2 frames/s in the bench).
//!
//! Both pack what is ready together when `pack_bytes > 0`, like the daemons' UDP link.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use borelink_net::internals::wire;
use borelink_net::internals::{LinkTiming, ACK_DELAY_FLOOR};
use borelink_net::internals::{RttEstimator, RxLink, TxLink};
use borelink_net::Transmit;
use borelink_proto::{Beacon, Message, NodeId, GATEWAY_ID};

use super::{
    each_frame, machine_now, recv_burst, transmit_all, wait_for, Shared, StillSensor, FAST_BPS,
    SAMPLES_PER_BATCH,
};

/// The lean origin's node id and the relay's.
pub const LEAN_ORIGIN: NodeId = 2;
pub const RELAY: NodeId = 1;

/// Most frames the lean origin has sent that the sink has not counted yet (the closed loop;
/// the machines' end-to-end window settles at 150–400 batches in the same bench).
pub const LEAN_E2E_WINDOW: u64 = 256;

/// Longest encoded `LinkAck` frame (header with 3-byte varints, 3 + 5 bytes of ack, CRC,
/// COBS overhead and delimiter), checked by a test.
pub const MAX_LINK_ACK_FRAME: usize = 26;

/// Distinct batch bodies the lean origin cycles through.
const BODIES: usize = 256;

/// What the lean origin reports when it stops.
#[derive(Debug, Default)]
pub struct LeanOriginReport {
    pub frames_sent: u64,
    pub retransmissions: u64,
    pub acks_received: u64,
    pub given_up: u64,
    /// Times the closed loop found nothing counted for 200 ms with its window full and
    /// wrote the outstanding frames off (frames the relay dropped would otherwise hold
    /// the window shut).
    pub stalls: u64,
    pub written_off: u64,
}

/// Runs the lean origin on `sock` until `shared.stop`.
pub fn spawn_lean_origin(
    sock: UdpSocket,
    relay: SocketAddr,
    pack_bytes: usize,
    shared: Arc<Shared>,
) -> JoinHandle<LeanOriginReport> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        // 768 B: the machines' largest frame (at 1 Gbit/s the timer floors decide anyway).
        let timing = LinkTiming::from_bit_rate(FAST_BPS, 768);
        let rtt = RttEstimator::new(timing.initial_rto, timing.min_rto, timing.max_rto);
        let mut tx: TxLink<()> = TxLink::new(1, rtt);
        let mut sensor = StillSensor::new(LEAN_ORIGIN, 2);
        let bodies: Vec<Vec<u8>> = (0..BODIES)
            .map(|i| {
                let b = sensor.batch(i as u64);
                wire::encode_message(&Message::Samples(borelink_proto::CompactBatch::standalone(
                    &b,
                )))
                .expect("a 10-sample batch encodes")
            })
            .collect();
        let peers = [relay];
        let _ = sock.set_nonblocking(true);
        let mut buf = vec![0u8; 65_536];
        let mut report = LeanOriginReport::default();
        let mut next = 0usize;
        let (mut last_delivered, mut progress_at) = (0u64, Instant::now());
        while !shared.stop.load(Ordering::Relaxed) {
            let now = machine_now(t0);
            let delivered = shared.delivered.load(Ordering::Relaxed) / SAMPLES_PER_BATCH as u64;
            let outstanding = report.frames_sent - report.written_off;
            if delivered != last_delivered {
                (last_delivered, progress_at) = (delivered, Instant::now());
            } else if outstanding >= delivered + LEAN_E2E_WINDOW
                && progress_at.elapsed() > Duration::from_millis(200)
            {
                report.stalls += 1;
                report.written_off += outstanding.saturating_sub(delivered);
                progress_at = Instant::now();
            }
            transmit_all(&sock, &peers, pack_bytes, || {
                if let Some(bytes) = tx.take_retransmit(now) {
                    report.retransmissions += 1;
                    return Some(Transmit { bytes });
                }
                let outstanding = report.frames_sent - report.written_off;
                if !tx.can_send_new() || outstanding >= delivered + LEAN_E2E_WINDOW {
                    return None;
                }
                let seq = tx.peek_seq();
                let bytes =
                    wire::encode_with_body(LEAN_ORIGIN, Some(RELAY), seq, &bodies[next % BODIES])
                        .expect("fits");
                next += 1;
                tx.sent_new(now, (), bytes.clone());
                report.frames_sent += 1;
                shared
                    .submitted
                    .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                Some(Transmit { bytes })
            });
            let wait = wait_for(tx.next_deadline(), machine_now(t0));
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                each_frame(d, |f| {
                    // A LinkAck frame is at most 26 bytes; anything longer is data the
                    // origin overhears (the relay's forwards) and is skipped unread.
                    if f.len() > MAX_LINK_ACK_FRAME {
                        return;
                    }
                    let Ok(h) = wire::decode_header(f) else {
                        return;
                    };
                    if h.sender != RELAY || h.receiver != Some(LEAN_ORIGIN) {
                        return;
                    }
                    if let Ok(frame) = wire::decode(f) {
                        if let Message::LinkAck(ack) = frame.message {
                            report.acks_received += 1;
                            let _ = tx.on_ack(machine_now(t0), ack);
                        }
                    }
                })
            });
            let now = machine_now(t0);
            if tx.next_deadline().is_some_and(|t| t <= now) {
                report.given_up += tx.on_timeout(now, 6).len() as u64;
            }
        }
        report
    })
}

/// What the lean sink reports when it stops.
#[derive(Debug, Default)]
pub struct LeanSinkReport {
    pub frames: u64,
    pub duplicates: u64,
    pub acks_sent: u64,
    pub beacons_sent: u64,
}

/// Runs the lean sink (gateway side) on `sock` until `shared.stop`; every new frame from
/// the relay adds `SAMPLES_PER_BATCH` to `shared.delivered`.
pub fn spawn_lean_sink(
    sock: UdpSocket,
    relay: SocketAddr,
    shared: Arc<Shared>,
) -> JoinHandle<LeanSinkReport> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut rx = RxLink::default();
        let peers = [relay];
        let _ = sock.set_nonblocking(true);
        let mut buf = vec![0u8; 65_536];
        let mut report = LeanSinkReport::default();
        let mut beacon_seq = 0u16;
        let mut next_beacon = t0;
        while !shared.stop.load(Ordering::Relaxed) {
            if Instant::now() >= next_beacon {
                let b = Beacon {
                    rank: 0,
                    hops: 0,
                    parent: None,
                    seq: beacon_seq,
                    boot_epoch: 1,
                    route_seq: 0,
                };
                let frame = wire::frame(GATEWAY_ID, None, 0, Message::Beacon(b));
                if let Ok(bytes) = wire::encode(&frame) {
                    let _ = sock.send_to(&bytes, relay);
                    report.beacons_sent += 1;
                }
                beacon_seq = beacon_seq.wrapping_add(1);
                next_beacon += Duration::from_secs(1);
            }
            let now = machine_now(t0);
            if rx.ack_due(now, ACK_DELAY_FLOOR) {
                let ack = rx.take_ack();
                let frame = wire::frame(GATEWAY_ID, Some(RELAY), 0, Message::LinkAck(ack));
                if let Ok(bytes) = wire::encode(&frame) {
                    let _ = sock.send_to(&bytes, relay);
                    report.acks_sent += 1;
                }
            }
            let deadline = rx.ack_deadline(ACK_DELAY_FLOOR);
            let wait =
                wait_for(deadline, now).min(next_beacon.saturating_duration_since(Instant::now()));
            recv_burst(&sock, &peers, &mut buf, wait, |d| {
                shared.datagrams_in.fetch_add(1, Ordering::Relaxed);
                each_frame(d, |f| {
                    shared.frames_in.fetch_add(1, Ordering::Relaxed);
                    let Ok(h) = wire::decode_header(f) else {
                        return;
                    };
                    if h.sender != RELAY || h.receiver != Some(GATEWAY_ID) {
                        return;
                    }
                    if rx.on_frame(machine_now(t0), h.link_seq) {
                        report.frames += 1;
                        shared
                            .delivered
                            .fetch_add(SAMPLES_PER_BATCH as u64, Ordering::Relaxed);
                    } else {
                        report.duplicates += 1;
                    }
                })
            });
        }
        report
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_proto::LinkAck;

    #[test]
    fn the_longest_link_ack_frame_fits_the_origins_filter_and_a_batch_does_not() {
        let ack = Message::LinkAck(LinkAck {
            cumulative: u16::MAX,
            selective: u32::MAX,
        });
        let f = wire::frame(u16::MAX, Some(u16::MAX), u16::MAX, ack);
        let n = wire::encode(&f).unwrap().len();
        assert!(n <= MAX_LINK_ACK_FRAME, "{n}");
        let batch = StillSensor::new(2, 2).batch(0);
        let data = super::super::frame_bytes(batch, 2, 1, 0);
        assert!(data.len() > MAX_LINK_ACK_FRAME);
    }
}
