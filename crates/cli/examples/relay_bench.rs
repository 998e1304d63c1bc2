//! Relay throughput of one `borelink node` daemon on loopback UDP against a bare tokio UDP
//! forwarder, measured in the same run, and their ratio (target ≥ 0.5).
//!
//! ```text
//! cargo build --release -p borelink
//! cargo run --release -p borelink --example relay_bench -- [--bin PATH] [--secs 10]
//!     [--window 64] [--ack-interval-ms 20] [--backlog 6000]
//! ```
//!
//! 1. Bare forwarder: this binary re-executed as `--forwarder BIND TARGET...`, the loop of
//!    `crates/link/examples/udp_forwarder.rs` (one current-thread tokio runtime, `recv_from`
//!    then `send_to` per target) in its own process. The bench sends real 10-sample still
//!    batch frames to it and receives them from it in one thread, at most `--window`
//!    datagrams in flight (closed loop: saturation without loss). Measured with one target
//!    (the receiver) and with two (receiver + a sink), since the relay's UDP link sends
//!    every frame to both its peers (radio range = child and parent); then with two
//!    targets and datagrams of as many frames as fit in 1472 bytes (the like-for-like
//!    baseline for a packing relay).
//! 2. Relay: one `borelink node` daemon (id 1; peers: the bench gateway and the bench
//!    origin; link bit rate 1 Gbit/s; one 1 Hz simulated sensor) between a real
//!    `borelink_net::Node` machine (id 2, the origin; every frame one 10-sample batch;
//!    `--backlog` samples kept unacknowledged in its ring so the protocol sets the rate)
//!    and a real `borelink_net::Gateway` machine (link acks, end-to-end acks every
//!    `--ack-interval-ms`, or an eighth of it once 256 samples arrived), each on its own
//!    loopback socket and thread. Counted: deduplicated `Delivered` samples of the origin
//!    over `--secs` after a 2 s warm-up. Run twice: with every UDP link sending one frame
//!    per datagram (`pack_bytes = 0`, as the bare forwarder does), then with the default
//!    packing (frames ready together share a datagram of at most 1472 bytes; the bench's
//!    machines pack and split exactly as `borelink-link` does).
//!
//! Children are stopped on exit (SIGTERM, then kill). Figures: docs/PERFORMANCE.md.

mod loopback;
/// The bare baseline: exactly the loop of borelink-link's `udp_forwarder` example.
#[path = "../../link/examples/udp_forwarder.rs"]
mod udp_forwarder;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use loopback::*;

#[derive(Debug)]
struct Args {
    bin: Option<PathBuf>,
    secs: u64,
    window: usize,
    ack_interval_ms: u64,
    backlog: u64,
}

fn parse_args(args: &[String]) -> Result<Args, String> {
    let mut a = Args {
        bin: None,
        secs: 10,
        window: 64,
        ack_interval_ms: 20,
        backlog: 6000,
    };
    let mut it = args.iter();
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or(format!("{k} needs a value"));
        let num = |s: &String| s.parse::<u64>().map_err(|e| format!("{k} {s}: {e}"));
        match k.as_str() {
            "--bin" => a.bin = Some(PathBuf::from(v()?)),
            "--secs" => a.secs = num(v()?)?.clamp(1, 120),
            "--window" => a.window = num(v()?)?.clamp(1, 1024) as usize,
            "--ack-interval-ms" => a.ack_interval_ms = num(v()?)?.clamp(1, 10_000),
            "--backlog" => a.backlog = num(v()?)?.clamp(10, 11_000),
            _ => return Err(format!("unknown argument {k}")),
        }
    }
    Ok(a)
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    if argv.first().map(String::as_str) == Some("--forwarder") {
        return forwarder(&argv[1..]);
    }
    let result = parse_args(&argv).and_then(|a| run(&a));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("relay_bench: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(a: &Args) -> Result<(), String> {
    let bin = borelink_bin(a.bin.clone())?;
    println!(
        "machine: nproc {}, load average {} (before)",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        loadavg()
    );
    let frame_len = frame_bytes(StillSensor::new(2, 2).batch(0), 2, 1, 0).len();
    println!("frame: real 10-sample still batch, {frame_len} B on the wire");
    let bare1 = bare(1, 1, a)?;
    let bare2 = bare(2, 1, a)?;
    let full = DEFAULT_PACK_BYTES / frame_len;
    let bare2_packed = bare(2, full, a)?;
    let lean_unpacked = relay(&bin, a, Ends::Lean, 0)?;
    let lean_packed = relay(&bin, a, Ends::Lean, DEFAULT_PACK_BYTES)?;
    let unpacked = relay(&bin, a, Ends::Machines, 0)?;
    let packed = relay(&bin, a, Ends::Machines, DEFAULT_PACK_BYTES)?;
    let r = |relay: &Relay, b: &Bare| relay.samples_per_s / (b.frames_per_s * 10.0);
    for (ends, unpacked, packed) in [
        ("lean load", &lean_unpacked, &lean_packed),
        ("machines at both ends", &unpacked, &packed),
    ] {
        println!(
            "ratio ({ends}), one frame per datagram everywhere (like for like): {:.3} against 1 target, \
             {:.3} against 2 targets (target >= 0.5)",
            r(unpacked, &bare1),
            r(unpacked, &bare2)
        );
        println!(
            "ratio ({ends}), relay packing (default) / bare one frame per datagram: {:.3} against 1 target, \
             {:.3} against 2 targets; / bare datagrams of {full} frames: {:.3} against 2 targets",
            r(packed, &bare1),
            r(packed, &bare2),
            r(packed, &bare2_packed)
        );
    }
    println!("load average {} (after)", loadavg());
    Ok(())
}

struct Bare {
    frames_per_s: f64,
}

/// The bare forwarder process with `targets` targets, closed loop of `a.window` datagrams,
/// each carrying `per_datagram` frames (packed as `borelink-link` packs them).
fn bare(targets: usize, per_datagram: usize, a: &Args) -> Result<Bare, String> {
    let per_datagram = per_datagram.max(1);
    let io = |e: std::io::Error| e.to_string();
    let mut kids = Children::new("relaybench-fwd").map_err(io)?;
    let fwd = free_port().map_err(io)?;
    let (tx, rx, sink) = (
        bind_loopback().map_err(io)?,
        bind_loopback().map_err(io)?,
        bind_loopback().map_err(io)?,
    );
    let mut cmd = Command::new(std::env::current_exe().map_err(io)?);
    cmd.arg("--forwarder")
        .arg(fwd.to_string())
        .arg(rx.local_addr().map_err(io)?.to_string());
    if targets > 1 {
        cmd.arg(sink.local_addr().map_err(io)?.to_string());
    }
    let pid = kids.spawn("forwarder", cmd).map_err(io)?;
    let frames: Vec<Vec<u8>> = {
        let mut s = StillSensor::new(2, 7);
        let mut seq = 0u16;
        (0..256)
            .map(|_| {
                (0..per_datagram)
                    .map(|_| {
                        seq = seq.wrapping_add(1);
                        frame_bytes(s.batch(u64::from(seq)), 2, 1, seq)
                    })
                    .collect::<Vec<_>>()
                    .concat()
            })
            .collect()
    };
    rx.set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(io)?;
    let mut buf = vec![0u8; 65_536];
    // Until the forwarder is up.
    let up = wait_until(Duration::from_secs(5), || {
        let _ = tx.send_to(&frames[0], fwd);
        rx.recv(&mut buf).is_ok()
    });
    if !up {
        kids.check_alive()?;
        return Err("bare forwarder never forwarded".into());
    }
    while rx.recv(&mut buf).is_ok() {}
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(io)?;
    let start = Instant::now();
    let (warm_end, end) = (
        start + Duration::from_secs(1),
        start + Duration::from_secs(1 + a.secs),
    );
    let (mut sent, mut received, mut timeouts, mut inflight) = (0u64, 0u64, 0u64, 0usize);
    let mut at_warm: Option<(u64, Instant, Option<Duration>)> = None;
    let mut i = 0usize;
    loop {
        let now = Instant::now();
        if at_warm.is_none() && now >= warm_end {
            at_warm = Some((received, now, cpu_time(pid)));
        }
        if now >= end {
            break;
        }
        while inflight < a.window {
            if tx.send_to(&frames[i % frames.len()], fwd).is_ok() {
                sent += 1;
                inflight += 1;
            }
            i += 1;
        }
        match rx.recv(&mut buf) {
            Ok(_) => {
                received += 1;
                inflight -= 1;
            }
            Err(_) => {
                // Nothing for 200 ms: what is in flight is lost.
                timeouts += 1;
                inflight = 0;
            }
        }
    }
    let (r1, t1, cpu1) = (received, Instant::now(), cpu_time(pid));
    while rx.recv(&mut buf).is_ok() {
        received += 1;
    }
    let (r0, t0, cpu0) = at_warm.ok_or("no warm-up point")?;
    let dt = t1.duration_since(t0).as_secs_f64();
    let dps = (r1 - r0) as f64 / dt;
    let fps = dps * per_datagram as f64;
    let cpu = match (cpu0, cpu1) {
        (Some(c0), Some(c1)) => format!(
            "{:.1} µs CPU per datagram ({:.0} % of a core)",
            us(c1.saturating_sub(c0)) / (r1 - r0).max(1) as f64,
            100.0 * c1.saturating_sub(c0).as_secs_f64() / dt
        ),
        _ => "CPU n/a".into(),
    };
    println!(
        "bare forwarder, {targets} target(s), {per_datagram} frame(s) per datagram, window {}: \
         {dps:.0} datagrams/s = {:.0} frames/s = {:.0} samples/s over {:.1} s; \
         lost {} of {} (timeouts {}); forwarder {cpu}",
        a.window,
        fps,
        fps * 10.0,
        dt,
        sent - received,
        sent,
        timeouts
    );
    Ok(Bare { frames_per_s: fps })
}

struct Relay {
    samples_per_s: f64,
}

/// What drives the relay from both sides.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ends {
    /// Real `borelink_net::{Node, Gateway}` machines (e2e ARQ, congestion control, sample
    /// coding per batch, delivery in order).
    Machines,
    /// The lean origin and sink of `loopback::lean` (link layer only, pre-encoded bodies).
    Lean,
}

enum Running {
    Machines(
        std::thread::JoinHandle<borelink_net::GatewayStats>,
        std::thread::JoinHandle<OriginReport>,
    ),
    Lean(
        std::thread::JoinHandle<lean::LeanSinkReport>,
        std::thread::JoinHandle<lean::LeanOriginReport>,
    ),
}

/// The relay phase; every UDP link packs frames ready together into datagrams of at most
/// `pack_bytes` (0 = one frame per datagram, like the bare forwarder).
fn relay(bin: &std::path::Path, a: &Args, ends: Ends, pack_bytes: usize) -> Result<Relay, String> {
    let io = |e: std::io::Error| e.to_string();
    let mut kids = Children::new("relaybench-relay").map_err(io)?;
    let (gs, os) = (bind_loopback().map_err(io)?, bind_loopback().map_err(io)?);
    let (ga, oa) = (gs.local_addr().map_err(io)?, os.local_addr().map_err(io)?);
    let spec = RelaySpec {
        id: 1,
        bind: free_port().map_err(io)?,
        peers: vec![ga, oa],
        control: free_tcp_port().map_err(io)?,
        pack_bytes,
    };
    let pid = kids.spawn_relay(bin, &spec).map_err(io)?;
    let shared = Arc::new(Shared::default());
    let running = match ends {
        Ends::Machines => {
            let ack = Duration::from_millis(a.ack_interval_ms);
            let g = spawn_gateway(
                gs,
                vec![spec.bind],
                pack_bytes,
                gateway_config(ack),
                2,
                shared.clone(),
            );
            let load = Load::Saturate {
                backlog_samples: a.backlog,
            };
            let o = spawn_origin(
                os,
                vec![spec.bind],
                pack_bytes,
                origin_config(2),
                load,
                shared.clone(),
            );
            Running::Machines(g, o)
        }
        Ends::Lean => Running::Lean(
            lean::spawn_lean_sink(gs, spec.bind, shared.clone()),
            lean::spawn_lean_origin(os, spec.bind, pack_bytes, shared.clone()),
        ),
    };
    let stop = |shared: &Shared| shared.stop.store(true, Ordering::Relaxed);
    let joined = wait_until(Duration::from_secs(30), || {
        shared.delivered.load(Ordering::Relaxed) > 0 || kids.check_alive().is_err()
    });
    if let Err(e) = kids.check_alive() {
        stop(&shared);
        return Err(e);
    }
    if !joined {
        stop(&shared);
        return Err("no sample delivered through the relay within 30 s".into());
    }
    std::thread::sleep(Duration::from_secs(2));
    let me = std::process::id();
    let snap = |shared: &Shared| {
        (
            shared.delivered.load(Ordering::Relaxed),
            Instant::now(),
            cpu_time(pid),
            cpu_time(me),
        )
    };
    let (d0, t0, rc0, bc0) = snap(&shared);
    std::thread::sleep(Duration::from_secs(a.secs));
    let (d1, t1, rc1, bc1) = snap(&shared);
    let status = control(spec.control, "status").unwrap_or_else(|| "n/a".into());
    let alive = kids.check_alive();
    stop(&shared);
    let panicked = |_| "a bench thread panicked".to_string();
    let ends_report: Vec<String> = match running {
        Running::Machines(g, o) => {
            let (gstats, orep) = (g.join().map_err(panicked)?, o.join().map_err(panicked)?);
            let ostats = orep.stats;
            let mut lines = vec![format!(
                "  origin: frames sent {}, link retransmissions {}, e2e resends {}, drops {:?}",
                ostats.frames_sent, ostats.retransmissions, ostats.e2e_resends, ostats.dropped
            )];
            for n in &orep.neighbors {
                lines.push(format!(
                    "  origin -> neighbour {}: srtt {:?}, rto {:?}, link cost {} (ETX x16); e2e cwnd {:.1} batches, {} in the network",
                    n.id, n.srtt, n.rto, n.link_cost, orep.cwnd.0, orep.cwnd.1
                ));
            }
            lines.push(format!(
                "  gateway: samples delivered {}, duplicate samples {}, lost {:?}, e2e acks {}, link acks {}",
                gstats.samples_delivered,
                gstats.duplicate_samples,
                gstats.samples_lost,
                gstats.e2e_acks_sent,
                gstats.acks_sent
            ));
            lines.push(format!(
                "  other origins delivered: {} samples",
                shared.delivered_other.load(Ordering::Relaxed)
            ));
            lines
        }
        Running::Lean(g, o) => {
            let (sink, origin) = (g.join().map_err(panicked)?, o.join().map_err(panicked)?);
            vec![
                format!("  lean origin: {origin:?}"),
                format!("  lean sink: {sink:?}"),
            ]
        }
    };
    alive?;
    let dt = t1.duration_since(t0).as_secs_f64();
    let sps = (d1 - d0) as f64 / dt;
    let frames = (d1 - d0) / 10;
    let pct = |c0: Option<Duration>, c1: Option<Duration>| match (c0, c1) {
        (Some(c0), Some(c1)) => {
            let c = c1.saturating_sub(c0);
            format!(
                "{:.1} µs CPU per relayed frame ({:.0} % of a core)",
                us(c) / frames.max(1) as f64,
                100.0 * c.as_secs_f64() / dt
            )
        }
        _ => "CPU n/a".into(),
    };
    let (dgrams, frames_in) = (
        shared.datagrams_in.load(Ordering::Relaxed),
        shared.frames_in.load(Ordering::Relaxed),
    );
    println!(
        "relay daemon, {ends:?} at both ends, pack_bytes {pack_bytes}: {:.0} samples/s = {:.0} frames/s delivered over {:.1} s \
         ({:.2} frames per datagram into the gateway; link bit rate {} bit/s, gateway e2e ack \
         interval {} ms, origin backlog {} samples)",
        sps,
        sps / 10.0,
        dt,
        frames_in as f64 / dgrams.max(1) as f64,
        FAST_BPS,
        a.ack_interval_ms,
        a.backlog
    );
    println!(
        "  relay {}; bench (origin + gateway) {}",
        pct(rc0, rc1),
        pct(bc0, bc1)
    );
    for line in ends_report {
        println!("{line}");
    }
    println!("  relay status: {status}");
    Ok(Relay { samples_per_s: sps })
}

/// `--forwarder BIND TARGET...`: the loop of `crates/link/examples/udp_forwarder.rs`.
fn forwarder(args: &[String]) -> ExitCode {
    let parse = |s: &String| s.parse::<SocketAddr>();
    let (Some(bind), Ok(targets)) = (
        args.first().and_then(|s| parse(s).ok()),
        args.iter()
            .skip(1)
            .map(parse)
            .collect::<Result<Vec<_>, _>>(),
    ) else {
        eprintln!("usage: relay_bench --forwarder BIND TARGET [TARGET...]");
        return ExitCode::from(2);
    };
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(udp_forwarder::forward(bind, targets)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("forwarder: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_parse_and_bad_ones_are_named() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let a = parse_args(&s(&["--secs", "3", "--window", "8"])).unwrap();
        assert_eq!((a.secs, a.window, a.ack_interval_ms), (3, 8, 20));
        assert!(parse_args(&s(&["--secs"])).unwrap_err().contains("--secs"));
        assert!(parse_args(&s(&["--frobnicate"]))
            .unwrap_err()
            .contains("--frobnicate"));
        assert!(parse_args(&s(&["--window", "x"]))
            .unwrap_err()
            .contains("x"));
    }

    /// The forwarder loop in-process: every datagram reaches every target unchanged.
    #[test]
    fn forwarder_sends_every_datagram_to_every_target() {
        let fwd = free_port().unwrap();
        let (a, b) = (bind_loopback().unwrap(), bind_loopback().unwrap());
        let targets = vec![a.local_addr().unwrap(), b.local_addr().unwrap()];
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            let _ = rt.block_on(udp_forwarder::forward(fwd, targets));
        });
        let tx = bind_loopback().unwrap();
        a.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        b.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        let mut buf = [0u8; 256];
        assert!(wait_until(Duration::from_secs(5), || {
            tx.send_to(b"probe", fwd).unwrap();
            a.recv(&mut buf).is_ok()
        }));
        while a.recv(&mut buf).is_ok() {}
        while b.recv(&mut buf).is_ok_and(|n| &buf[..n] == b"probe") {}
        let frame = frame_bytes(StillSensor::new(2, 1).batch(0), 2, 1, 0);
        tx.send_to(&frame, fwd).unwrap();
        for s in [&a, &b] {
            s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        }
        for s in [&a, &b] {
            let n = s.recv(&mut buf).unwrap();
            assert_eq!(&buf[..n], &frame[..]);
        }
    }
}
