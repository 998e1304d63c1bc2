//! Network figures on the test harness's deterministic medium (not timed: virtual time).
//! `cargo bench -p borelink-net --bench figures` prints goodput and fairness under
//! saturation, light-load latency against the serialisation bound, and push completion
//! times to the deepest node of a 50-node string at 5 % loss per hop.

#[path = "../tests/harness/mod.rs"]
mod harness;

use borelink_net::{GatewayEvent, PushState};
use borelink_proto::{encode_frame, Frame, Message, PROTOCOL_VERSION};
use harness::{ms, secs, World};

fn jain(x: &[f64]) -> f64 {
    let s: f64 = x.iter().sum();
    let s2: f64 = x.iter().map(|v| v * v).sum();
    s * s / (x.len() as f64 * s2)
}

fn frame_len(b: &borelink_proto::SampleBatch) -> usize {
    let f = Frame {
        version: PROTOCOL_VERSION,
        sender: b.origin,
        receiver: Some(b.origin),
        link_seq: 1000,
        message: Message::Samples(borelink_proto::CompactBatch::standalone(b)),
    };
    encode_frame(&f).map_or(0, |v| v.len())
}

fn saturation(bps: u32, n: u16, period_ms: u64, batch: usize) {
    let mut w = World::chain(bps, 0.0, 41, n, 1);
    w.run_for(secs(10));
    for id in 1..=n {
        w.set_source(id, ms(period_ms), batch, secs(1000));
    }
    w.run_for(secs(60));
    let mark = w.gw_events.len();
    let top0 = w.bytes_sent.get(&1).copied().unwrap_or(0);
    let span = 300u64;
    w.run_for(secs(span));
    let mut per = vec![0f64; usize::from(n)];
    let mut useful_bytes = 0usize;
    let mut samples = 0usize;
    for e in &w.gw_events[mark..] {
        if let GatewayEvent::Delivered(b) = e {
            per[usize::from(b.origin - 1)] += b.samples.0.len() as f64;
            samples += b.samples.0.len();
            useful_bytes += frame_len(b);
        }
    }
    let cap = f64::from(bps) / 8.0 * span as f64;
    let top = (w.bytes_sent[&1] - top0) as f64;
    println!(
        "saturation bps={bps} nodes={n}: goodput {:.1} % of raw (frames carrying new samples), \
         top-link busy {:.1} %, {:.0} samples/s, Jain {:.3}",
        100.0 * useful_bytes as f64 / cap,
        100.0 * top / cap,
        samples as f64 / span as f64,
        jain(&per)
    );
}

fn latency(bps: u32, n: u16) {
    let mut w = World::chain(bps, 0.0, 42, n, 1);
    w.track_latency = true;
    w.run_for(secs(10));
    for id in 1..=n {
        w.set_source(id, ms(1000 + u64::from(id) * 37), 10, secs(120));
    }
    w.run_for(secs(140));
    let lat = w.latencies();
    let mut ratios: Vec<f64> = Vec::new();
    for id in 1..=n {
        let mut l: Vec<f64> = lat
            .iter()
            .filter(|(o, _)| *o == id)
            .map(|(_, d)| d.as_secs_f64())
            .collect();
        l.sort_by(|a, b| a.total_cmp(b));
        if l.is_empty() {
            continue;
        }
        let median = l[l.len() / 2];
        let sample_frame = w
            .gw_events
            .iter()
            .find_map(|e| match e {
                GatewayEvent::Delivered(b) if b.origin == id => Some(frame_len(b)),
                _ => None,
            })
            .unwrap_or(0);
        let per_hop =
            sample_frame as f64 * 8.0 / f64::from(bps) + harness::PROPAGATION.as_secs_f64();
        ratios.push(median / (per_hop * f64::from(id)));
    }
    ratios.sort_by(|a, b| a.total_cmp(b));
    println!(
        "light load bps={bps} nodes={n}: median latency / (hops × (serialisation + propagation)): \
         min {:.2}, median {:.2}, max {:.2}",
        ratios[0],
        ratios[ratios.len() / 2],
        ratios[ratios.len() - 1]
    );
}

fn pushes(seeds: u64) {
    let mut times = Vec::new();
    let mut failed = 0;
    for seed in 0..seeds {
        let mut w = World::chain(57_600, 0.05, 1000 + seed, 50, 1);
        w.run_for(secs(30));
        for id in 1..=50 {
            w.set_source(id, ms(1000), 10, secs(200));
        }
        w.run_for(secs(5));
        let id = w.push(50, 1);
        let t0 = w.now;
        let ok = w.run_until(secs(120), |w| {
            matches!(w.gateway.push_state(id), Some(PushState::Acknowledged(_)))
        });
        if ok {
            times.push(w.now.saturating_duration_since(t0).as_secs_f64());
        } else {
            failed += 1;
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let within = times.iter().filter(|t| **t <= 60.0).count();
    println!(
        "push to node 50 of 50 at 5 % loss/hop, {seeds} seeds: applied within 60 s in {within}/{seeds}; \
         median {:.1} s, max {:.1} s, not acknowledged in 120 s: {failed}",
        times.get(times.len() / 2).copied().unwrap_or(f64::NAN),
        times.last().copied().unwrap_or(f64::NAN)
    );
}

fn cost() {
    let mut w = World::chain(57_600, 0.01, 43, 50, 1);
    for id in 1..=50 {
        w.set_source(id, ms(1000), 10, secs(10_000));
    }
    let t0 = std::time::Instant::now();
    w.run_for(secs(600));
    let wall = t0.elapsed().as_secs_f64();
    let frames: u64 = (1..=50).map(|id| w.node(id).stats().frames_sent).sum();
    println!(
        "cost: 50-node string, 10 samples/s per node, 1 % loss, 600 s virtual: {wall:.2} s wall \
         ({:.1} µs per frame sent, harness included), {} samples delivered",
        wall * 1e6 / frames as f64,
        w.gateway.stats().samples_delivered
    );
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    cost();
    saturation(57_600, 8, 200, 64);
    saturation(57_600, 20, 500, 64);
    latency(57_600, 10);
    pushes(
        std::env::var("PUSH_SEEDS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(20),
    );
}
