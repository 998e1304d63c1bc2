//! The simulator's performance targets, measured (not a timed test):
//!
//! `cargo run --release -p borelink-sim --example targets [-- speed|goodput|latency|push|memory|all] [--quick]`
//!
//! Prints one line per target with the figure and whether it is met; the figures go into
//! the sim section of docs/PERFORMANCE.md.

use borelink_proto::{Frame, Message, SampleBatch, SampleKind, Samples, PROTOCOL_VERSION};
use borelink_sim::{Report, Scenario};
use std::path::PathBuf;
use std::time::Instant;

fn scenarios_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios")
}

fn load(name: &str) -> Scenario {
    borelink_sim::load(&scenarios_dir().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "MET"
    } else {
        "MISSED"
    }
}

fn run(sc: &Scenario, seed: Option<u64>) -> Report {
    borelink_sim::run(sc, seed).expect("scenario runs")
}

fn speed(quick: bool) {
    let mut sc = load("soak.toml");
    if quick {
        sc.duration_s = 3600.0;
    }
    let t = Instant::now();
    let r = run(&sc, None);
    let wall = t.elapsed().as_secs_f64();
    println!(
        "speed: soak.toml {:.0} simulated s, {} nodes at the end, in {wall:.1} s wall; {} events, {:.0} events/s; checker {}; target <= 300 s for 86400 s: {}",
        r.sim_seconds,
        r.hops.len() - 1,
        r.events,
        r.events as f64 / wall,
        if r.passed { "passed" } else { "FAILED" },
        if quick { "n/a (quick)" } else { verdict(wall <= 300.0) }
    );
    println!(
        "  soak: generated {}, delivered {}, lost {:?}, in flight {}, unaccounted {}, dup {}, corrupted detected {} undetected {}, pushes {:?}, latency p50 {:?} p99 {:?} ms, checker ranges {}",
        r.samples_generated,
        r.samples_delivered,
        r.samples_lost,
        r.samples_in_flight,
        r.samples_unaccounted,
        r.duplicates_delivered,
        r.frames_corrupted_detected,
        r.frames_corrupted_undetected,
        r.pushes,
        r.latency_ms.p50,
        r.latency_ms.p99,
        r.checker_ranges
    );
    if !r.passed {
        println!("  failures: {:?}", r.failures);
    }
}

fn goodput() {
    let sc = load("overload.toml");
    let r = run(&sc, None);
    let g = &r.goodput;
    println!(
        "goodput: overload.toml offered payload {:.2}x the top link; saturated {} s of {:.0}; goodput while saturated {}; target >= 0.80: {}",
        g.offered_payload_ratio,
        g.saturated_seconds,
        r.sim_seconds,
        g.ratio_while_saturated.map(|v| format!("{v:.3}")).unwrap_or_else(|| "n/a".into()),
        verdict(g.ratio_while_saturated.is_some_and(|v| v >= 0.8))
    );
    println!(
        "fairness: Jain over per-origin delivery ratios under overload = {}; target >= 0.95: {}",
        r.fairness_jain
            .map(|v| format!("{v:.3}"))
            .unwrap_or_else(|| "n/a".into()),
        verdict(r.fairness_jain.is_some_and(|v| v >= 0.95))
    );
    println!(
        "  overload: samples/s sustained while saturated {:?}; drops nodes {:?} gateway {:?}; lost {:?}; checker {}",
        g.samples_per_s_while_saturated,
        r.drops_node,
        r.drops_gateway,
        r.samples_lost,
        if r.passed { "passed" } else { "FAILED" }
    );
    memory_from(&r);
}

fn memory_from(r: &Report) {
    let max_unacked = r
        .hops
        .iter()
        .filter_map(|h| h.unacked_samples)
        .max()
        .unwrap_or(0);
    let queue_full = r.drops_node.get("queue_full").copied().unwrap_or(0);
    let ring = r.samples_lost.get("ring_overflow").copied().unwrap_or(0);
    println!(
        "memory: under overload the largest resend ring holds {max_unacked} samples (cap {}), {queue_full} frames dropped queue_full, {ring} samples lost ring_overflow, unaccounted {}: {}",
        borelink_net::NodeConfig::new(1).ring_capacity_samples,
        r.samples_unaccounted,
        verdict(max_unacked as usize <= borelink_net::NodeConfig::new(1).ring_capacity_samples && r.samples_unaccounted == 0)
    );
}

/// Encoded size of a batch frame of `spf` samples, as the machines would send it.
fn batch_frame_bytes(spf: u32) -> usize {
    let samples: Vec<_> = (0..spf)
        .map(|i| borelink_sim::traffic::sample(1, 5, 1, 0, i))
        .collect();
    let batch = SampleBatch {
        origin: 5,
        sensor: 0,
        boot_epoch: 1,
        first_seq: 1000,
        timestamp_ms: 60_000,
        rate_hz: 1,
        kind: SampleKind::Raw,
        accel_params_version: 0,
        gyro_params_version: 0,
        retained_span: None,
        samples: Samples(samples),
    };
    let f = Frame {
        version: PROTOCOL_VERSION,
        sender: 5,
        receiver: Some(4),
        link_seq: 100,
        // Steady state: the gateway holds the stream's context, the time is derived.
        message: Message::Samples(borelink_proto::CompactBatch::compress(
            &batch,
            &borelink_proto::StreamContext {
                anchor_seq: 940,
                anchor_ms: 0,
                ..borelink_proto::StreamContext::of(&batch)
            },
            0,
            false,
        )),
    };
    borelink_proto::encode_frame(&f)
        .map(|b| b.len())
        .unwrap_or(0)
}

fn latency() {
    let text = r#"
name = "light-load"
duration_s = 300
[string]
nodes = 10
spacing_m = 30
radio_range_m = 65
[link]
loss = 0.0
[traffic]
sample_rate_hz = 1
samples_per_frame = 1
status_interval_s = 0
"#;
    let sc = Scenario::from_toml(text).unwrap();
    let r = run(&sc, Some(1));
    let bytes = batch_frame_bytes(1);
    let ser_ms = bytes as f64 * 8.0 / f64::from(sc.link.bit_rate_bps) * 1000.0;
    let per_hop = ser_ms + sc.link.latency_ms;
    let reach = (sc.string.radio_range_m / sc.string.spacing_m).floor() as usize;
    let mut worst: f64 = 0.0;
    for h in r.hops.iter().filter(|h| h.node != 0) {
        let hops = h.slot.div_ceil(reach);
        let bound = hops as f64 * per_hop;
        if let Some(p50) = h.latency_p50_ms {
            worst = worst.max(p50 / bound);
            println!("  latency node {} (slot {}, >= {hops} hops): p50 {p50:.1} ms, sum over hops {bound:.1} ms, ratio {:.2}", h.node, h.slot, p50 / bound);
        }
    }
    println!(
        "latency: light load (10 nodes, 1 Hz, {bytes} B frames, {per_hop:.1} ms per hop), worst per-origin median / (hops x (serialisation + propagation)) = {worst:.2}; target <= 1.5: {}",
        verdict(worst > 0.0 && worst <= 1.5)
    );
}

fn push(quick: bool) {
    let text = r#"
name = "push-deepest"
duration_s = 150
[string]
nodes = 50
spacing_m = 30
radio_range_m = 65
[link]
loss = 0.05
[traffic]
sample_rate_hz = 1
samples_per_frame = 10
status_interval_s = 60
[[push]]
at_s = 60
node = 50
"#;
    let sc = Scenario::from_toml(text).unwrap();
    let seeds = if quick { 20 } else { 100 };
    let mut ok = 0;
    let mut lats = Vec::new();
    for seed in 0..seeds {
        let r = run(&sc, Some(seed));
        if let Some(l) = r.pushes.max_latency_s {
            lats.push(l);
            if l <= 60.0 && r.pushes.applied == 1 {
                ok += 1;
            }
        }
    }
    lats.sort_by(f64::total_cmp);
    println!(
        "push: deepest node of 50 at 5 % loss, applied within 60 s in {ok}/{seeds} seeds (latency median {:.1} s, max {:.1} s); target >= 99 %: {}",
        lats.get(lats.len() / 2).copied().unwrap_or(f64::NAN),
        lats.last().copied().unwrap_or(f64::NAN),
        verdict(ok as f64 >= 0.99 * seeds as f64)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let what: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let all = what.is_empty() || what.contains(&"all");
    let want = |w: &str| all || what.contains(&w);
    println!(
        "machine: {} cores, {}",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0),
        std::env::consts::ARCH
    );
    if want("latency") {
        latency();
    }
    if want("push") {
        push(quick);
    }
    if want("goodput") || want("memory") {
        goodput();
    }
    if want("speed") {
        speed(quick);
    }
}
