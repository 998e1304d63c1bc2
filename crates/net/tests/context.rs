//! Header compression end to end through the machines (`docs/protocol.md`, "Stream
//! context"): a batch carries its stream context until the gateway's ack covers one that
//! did, and on every resend; a gateway without the context drops the batch unacknowledged
//! (`no_context`) and the resend settles it; clock steps re-anchor; a new boot epoch starts
//! a new context; the delivered batches are exactly what the origin submitted.

mod harness;

use borelink_net::{Gateway, GatewayConfig, GatewayEvent, Instant, Node, NodeConfig};
use borelink_proto::{
    decode_datagram, encode_frame, CompactBatch, Frame, Message, QuantSample, SampleBatch,
    SampleKind, Samples, PROTOCOL_VERSION,
};
use harness::{ms, secs, World};

/// The samples batches node `from` sent, in order (decoded wire form).
fn sent_batches(w: &World, from: u16) -> Vec<CompactBatch> {
    w.recorded
        .iter()
        .filter(|(s, _)| *s == from)
        .filter_map(|(_, bytes)| match decode_datagram(bytes).ok()?.message {
            Message::Samples(b) => Some(b),
            _ => None,
        })
        .collect()
}

fn delivered(w: &World, origin: u16) -> Vec<SampleBatch> {
    w.gw_events
        .iter()
        .filter_map(|e| match e {
            GatewayEvent::Delivered(b) if b.origin == origin => Some(b.clone()),
            _ => None,
        })
        .collect()
}

/// Every delivered sample is timed exactly as the harness source stamped it (10 samples
/// every 100 ms at 100 Hz: sample `s` was taken at the source's start + 10·s ms).
fn assert_times(w: &World, origin: u16, start_ms: u64) {
    let got = delivered(w, origin);
    assert!(!got.is_empty());
    for b in got {
        assert_eq!(
            b.timestamp_ms,
            start_ms + 10 * u64::from(b.first_seq),
            "{b:?}"
        );
        assert_eq!((b.rate_hz, b.kind), (100, SampleKind::Raw));
    }
}

#[test]
fn the_context_goes_until_acknowledged_then_batches_are_lean() {
    let mut w = World::chain(57_600, 0.0, 11, 2, 1);
    w.record = true;
    w.run_for(secs(10));
    w.set_source(2, ms(100), 10, secs(40));
    w.run_for(secs(40));
    let sent = sent_batches(&w, 2);
    assert!(sent.len() > 200, "{}", sent.len());
    let with: Vec<bool> = sent.iter().map(|b| b.context.is_some()).collect();
    // The first batches carry it, then none do: the stream never re-anchors.
    assert!(with[0]);
    let first_lean = with.iter().position(|c| !c).expect("lean batches");
    assert!(first_lean < 40, "{first_lean}");
    assert!(with[first_lean..].iter().all(|c| !c), "{with:?}");
    assert!(sent.iter().all(|b| b.timestamp_ms.is_none()));
    // The relay forwards the bytes unchanged: node 1 sends the same lean batches.
    let relayed = sent_batches(&w, 1);
    assert_eq!(relayed.len(), sent.len());
    assert_eq!(w.gateway.stats().dropped.no_context, 0);
    assert_eq!(w.delivered(2), u64::from(w.generated(2)));
    assert_times(&w, 2, 10_000);
    w.assert_in_order(2);
}

#[test]
fn a_restarted_gateway_recovers_the_context_at_the_first_resend() {
    let mut w = World::chain(57_600, 0.0, 12, 1, 1);
    w.record = true;
    w.run_for(secs(10));
    w.set_source(1, ms(100), 10, secs(60));
    w.run_for(secs(20));
    let before = delivered(&w, 1).len();
    // The gateway machine restarts empty (its daemon's database aside): it holds no context.
    let config = GatewayConfig {
        link_bit_rate_bps: w.bps,
        boot_epoch: 2,
        ..GatewayConfig::default()
    };
    w.gateway = Gateway::new(config, w.now);
    let mark = w.recorded.len();
    w.run_for(secs(50));
    let stats = w.gateway.stats();
    assert!(stats.dropped.no_context > 0, "lean batches were refused");
    // ... and settled by resends carrying the context: nothing is lost or missing.
    let resent_with_context = w.recorded[mark..]
        .iter()
        .filter(|(s, _)| *s == 1)
        .filter_map(|(_, b)| match decode_datagram(b).ok()?.message {
            Message::Samples(b) => b.context,
            _ => None,
        })
        .count();
    assert!(resent_with_context > 0);
    // Every sample the origin still held at the restart and every later one is delivered
    // (the fresh machine counts what was acknowledged before as lost: the origin's status
    // says it no longer holds it; the daemon's database has it).
    assert!(delivered(&w, 1).len() > before);
    assert_eq!(w.node(1).unacked_samples(), 0);
    let seqs: std::collections::BTreeSet<u32> = delivered(&w, 1)[before..]
        .iter()
        .flat_map(|b| b.first_seq..b.first_seq + b.samples.0.len() as u32)
        .collect();
    let (lo, hi) = (*seqs.first().unwrap(), *seqs.last().unwrap());
    assert_eq!(hi + 1, w.generated(1));
    assert_eq!(seqs.len() as u32, hi + 1 - lo, "no hole after the restart");
    assert!(lo <= 2_000, "{lo}");
    assert_times(&w, 1, 10_000);
}

/// A node machine alone, its frames fed to a gateway by hand.
fn pair() -> (Node, Gateway, Instant) {
    let mut n = Node::new(NodeConfig::new(1), 1, Instant::ZERO);
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let t = Instant(1_000);
    let beacon = g.poll_transmit(t).unwrap();
    n.handle_frame(t, &beacon.bytes);
    assert_eq!(n.parent(), Some(0));
    (n, g, t)
}

fn batch(epoch: u32, first_seq: u32, timestamp_ms: u64) -> SampleBatch {
    SampleBatch {
        origin: 1,
        sensor: 0,
        boot_epoch: epoch,
        first_seq,
        timestamp_ms,
        rate_hz: 100,
        kind: SampleKind::Raw,
        accel_params_version: 3,
        gyro_params_version: 0,
        retained_span: None,
        samples: Samples(vec![QuantSample::default(); 10]),
    }
}

/// The batches the node transmits now (link acks from the gateway are not simulated: each
/// frame is new to the gateway's link state only once, so they are fed once).
fn transmit(n: &mut Node, t: Instant) -> Vec<(Vec<u8>, CompactBatch)> {
    let mut out = Vec::new();
    for _ in 0..64 {
        let Some(tx) = n.poll_transmit(t) else {
            break;
        };
        if let Ok(Frame {
            message: Message::Samples(b),
            ..
        }) = decode_datagram(&tx.bytes)
        {
            out.push((tx.bytes, b));
        }
    }
    out
}

fn deliver(g: &mut Gateway, n: &mut Node, t: Instant, frames: &[(Vec<u8>, CompactBatch)]) {
    for (bytes, _) in frames {
        g.handle_frame(t, bytes);
    }
    let later = Instant(t.0 + 2_000_000);
    g.handle_timeout(later);
    for _ in 0..64 {
        let Some(tx) = g.poll_transmit(later) else {
            break;
        };
        n.handle_frame(later, &tx.bytes);
    }
}

fn delivered_of(g: &mut Gateway) -> Vec<SampleBatch> {
    std::iter::from_fn(|| g.poll_event())
        .filter_map(|e| match e {
            GatewayEvent::Delivered(b) => Some(b),
            _ => None,
        })
        .collect()
}

/// Submit `b`, send it (alone: nothing else is unsent) and deliver it; returns its wire form.
fn step(n: &mut Node, g: &mut Gateway, t: &mut Instant, b: SampleBatch) -> CompactBatch {
    *t = Instant(t.0 + 3_000_000);
    n.submit_samples(*t, b);
    let f = transmit(n, *t);
    assert_eq!(f.len(), 1);
    deliver(g, n, *t, &f);
    f[0].1.clone()
}

#[test]
fn a_clock_step_re_anchors_and_a_one_off_carries_its_timestamp() {
    let (mut n, mut g, mut t) = pair();
    let w = step(&mut n, &mut g, &mut t, batch(1, 0, 500));
    assert!(w.context.is_some());
    // Steady: derived (500 + 100 ms), no context, no timestamp.
    let w = step(&mut n, &mut g, &mut t, batch(1, 10, 600));
    assert_eq!((w.context, w.timestamp_ms), (None, None));
    // Within the tolerance (2 ms): delivered with the derived time.
    let w = step(&mut n, &mut g, &mut t, batch(1, 20, 701));
    assert_eq!((w.context, w.timestamp_ms), (None, None));
    // A one-off late stamp: same context, explicit timestamp.
    let w = step(&mut n, &mut g, &mut t, batch(1, 30, 850));
    assert_eq!(
        (w.context, w.timestamp_ms, w.context_gen),
        (None, Some(850), 0)
    );
    // Back on time: lean again.
    let w = step(&mut n, &mut g, &mut t, batch(1, 40, 900));
    assert_eq!((w.context, w.timestamp_ms), (None, None));
    // The clock stepped by 40 ms: the first such batch carries its time...
    let w = step(&mut n, &mut g, &mut t, batch(1, 50, 1_040));
    assert_eq!((w.context, w.timestamp_ms), (None, Some(1_040)));
    // ... and once it runs steadily from there, the stream re-anchors (generation 1).
    let w = step(&mut n, &mut g, &mut t, batch(1, 60, 1_140));
    assert_eq!(
        (
            w.context.map(|c| c.anchor_seq),
            w.timestamp_ms,
            w.context_gen
        ),
        (Some(60), None, 1)
    );
    // Acknowledged: lean under the new anchor.
    let w = step(&mut n, &mut g, &mut t, batch(1, 70, 1_240));
    assert_eq!((w.context, w.timestamp_ms, w.context_gen), (None, None, 1));
    let got = delivered_of(&mut g);
    let times: Vec<(u32, u64)> = got.iter().map(|b| (b.first_seq, b.timestamp_ms)).collect();
    assert_eq!(
        times,
        [
            (0, 500),
            (10, 600),
            (20, 700),
            (30, 850),
            (40, 900),
            (50, 1_040),
            (60, 1_140),
            (70, 1_240)
        ]
    );
    assert_eq!(g.stats().dropped.no_context, 0);
    assert!(got.iter().all(|b| b.accel_params_version == 3));
}

#[test]
fn an_unresolvable_batch_is_dropped_counted_and_resolved_by_the_resend() {
    let (mut n, mut g, t) = pair();
    n.submit_samples(t, batch(1, 0, 500));
    let first = transmit(&mut n, t);
    deliver(&mut g, &mut n, t, &first);
    assert_eq!(delivered_of(&mut g).len(), 1);
    // A fresh gateway: the node's lean batch cannot be resolved there.
    let config = GatewayConfig {
        boot_epoch: 2,
        ..GatewayConfig::default()
    };
    let mut g = Gateway::new(config, t);
    let t = Instant(t.0 + 3_000_000);
    let beacon = g.poll_transmit(t).unwrap();
    n.handle_frame(t, &beacon.bytes);
    n.submit_samples(t, batch(1, 10, 600));
    let lean = transmit(&mut n, t);
    assert!(lean[0].1.context.is_none());
    deliver(&mut g, &mut n, t, &lean);
    assert_eq!(g.stats().dropped.no_context, 1);
    assert!(delivered_of(&mut g).is_empty());
    assert_eq!(n.unacked_samples(), 10, "not acknowledged");
    // The end-to-end timer fires: the resend carries the context, and is delivered.
    let mut later = t;
    let mut resent = Vec::new();
    for _ in 0..200 {
        later = Instant(later.0 + 1_000_000);
        n.handle_timeout(later);
        resent = transmit(&mut n, later);
        if !resent.is_empty() {
            break;
        }
    }
    assert!(
        resent[0].1.context.is_some(),
        "a resend carries its context"
    );
    deliver(&mut g, &mut n, later, &resent);
    assert_eq!(g.stats().dropped.no_context, 1);
    // Resolved: held in order behind the gap the fresh gateway sees below it (until the
    // origin's status says it holds nothing there), and acknowledged by a SACK.
    let info = g.stream(1, 0).unwrap();
    assert_eq!((info.buffered, info.next_expected), (10, 0));
    assert_eq!(n.unacked_samples(), 0);
}

#[test]
fn a_new_boot_epoch_starts_a_new_context() {
    let (mut n, mut g, t) = pair();
    n.submit_samples(t, batch(1, 0, 500));
    let f = transmit(&mut n, t);
    deliver(&mut g, &mut n, t, &f);
    let t = Instant(t.0 + 3_000_000);
    n.submit_samples(t, batch(1, 10, 600));
    let f = transmit(&mut n, t);
    assert!(f[0].1.context.is_none());
    deliver(&mut g, &mut n, t, &f);
    // The origin restarted (a new machine, a new epoch): its first batch carries a context
    // again, and the gateway resolves it under that, not the old epoch's.
    let mut n2 = Node::new(NodeConfig::new(1), 2, t);
    let mut t = t;
    for _ in 0..100 {
        t = Instant(t.0 + 1_000_000);
        g.handle_timeout(t);
        while let Some(tx) = g.poll_transmit(t) {
            n2.handle_frame(t, &tx.bytes);
        }
        if n2.parent().is_some() {
            break;
        }
    }
    assert_eq!(n2.parent(), Some(0));
    n2.submit_samples(t, batch(2, 0, 20));
    let f = transmit(&mut n2, t);
    assert!(f[0].1.context.is_some());
    assert_eq!(f[0].1.context_gen, 0);
    deliver(&mut g, &mut n2, t, &f);
    let got = delivered_of(&mut g);
    assert_eq!(got.last(), Some(&batch(2, 0, 20)));
    assert_eq!(g.stats().dropped.no_context, 0);
}

#[test]
fn a_lean_batch_of_an_unknown_generation_is_refused_not_misapplied() {
    let mut g = Gateway::new(GatewayConfig::default(), Instant::ZERO);
    let t = Instant(1_000);
    let up = |seq: u16, c: CompactBatch| {
        encode_frame(&Frame {
            version: PROTOCOL_VERSION,
            sender: 1,
            receiver: Some(0),
            link_seq: seq,
            message: Message::Samples(c),
        })
        .unwrap()
    };
    let b0 = batch(1, 0, 500);
    g.handle_frame(t, &up(1, CompactBatch::standalone(&b0)));
    // Generation 1 was never heard (its first batch lost): a lean batch of it is refused.
    let b1 = batch(1, 10, 900);
    let ctx1 = borelink_proto::StreamContext::of(&b1);
    let lean = CompactBatch::compress(&batch(1, 20, 1_000), &ctx1, 1, false);
    assert_eq!((lean.context, lean.timestamp_ms), (None, None));
    g.handle_frame(t, &up(2, lean));
    assert_eq!(g.stats().dropped.no_context, 1);
    let got = delivered_of(&mut g);
    assert_eq!(got, vec![b0]);
}
