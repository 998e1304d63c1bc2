//! End-to-end latency per hop on loopback UDP (median and p99): a chain
//! gateway ← relay 1 ← … ← relay r ← origin, r = 0..=`--max-relays`, where the relays are
//! real `borelink node` daemon processes and the origin and the gateway are real
//! `borelink_net::{Node, Gateway}` machines driven by this bench (one thread and one
//! loopback socket each), so one clock times every batch exactly: from the moment the
//! origin completes a 10-sample batch (`submit_samples`) to the gateway's `Delivered`
//! event for it. Light load: one batch every `--interval-ms`.
//!
//! ```text
//! cargo build --release -p borelink
//! cargo run --release -p borelink --example hop_latency -- [--bin PATH] [--secs 10]
//!     [--max-relays 3] [--interval-ms 10]
//! ```
//!
//! Every machine and daemon has link bit rate 1 Gbit/s (the machines pace nothing; the rate
//! only sizes timers); relays have one 1 Hz simulated sensor (the config needs one).
//! Radio range is one spacing: each member's peers are its two chain neighbours.
//! Children are stopped on exit (SIGTERM, then kill). Figures: docs/PERFORMANCE.md.

mod loopback;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use loopback::*;

#[derive(Debug)]
struct Args {
    bin: Option<PathBuf>,
    secs: u64,
    max_relays: usize,
    interval_ms: u64,
}

fn parse_args(args: &[String]) -> Result<Args, String> {
    let mut a = Args {
        bin: None,
        secs: 10,
        max_relays: 3,
        interval_ms: 10,
    };
    let mut it = args.iter();
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or(format!("{k} needs a value"));
        let num = |s: &String| s.parse::<u64>().map_err(|e| format!("{k} {s}: {e}"));
        match k.as_str() {
            "--bin" => a.bin = Some(PathBuf::from(v()?)),
            "--secs" => a.secs = num(v()?)?.clamp(1, 120),
            "--max-relays" => a.max_relays = num(v()?)?.clamp(0, 8) as usize,
            "--interval-ms" => a.interval_ms = num(v()?)?.clamp(1, 1000),
            _ => return Err(format!("unknown argument {k}")),
        }
    }
    Ok(a)
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    match parse_args(&argv).and_then(|a| run(&a)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hop_latency: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(a: &Args) -> Result<(), String> {
    let bin = if a.max_relays > 0 {
        Some(borelink_bin(a.bin.clone())?)
    } else {
        None
    };
    println!(
        "machine: nproc {}, load average {} (before); one 10-sample batch every {} ms, {} s per chain",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        loadavg(),
        a.interval_ms,
        a.secs
    );
    println!(
        "{:>6} {:>4} {:>6} {:>10} {:>10} {:>10} {:>10} {:>12} {:>12} {:>6} {:>7} {:>5} {:>5} {:>5}",
        "relays",
        "hops",
        "n",
        "min µs",
        "median µs",
        "p99 µs",
        "max µs",
        "median/hop",
        "p99/hop",
        "undel",
        "warm s",
        "cwnd",
        "oretx",
        "gdup"
    );
    for r in 0..=a.max_relays {
        let row = chain(bin.as_deref(), r, a)?;
        let hops = (r + 1) as f64;
        let q = |x: f64| quantile(&row.latencies, x).map_or(f64::NAN, us);
        println!(
            "{:>6} {:>4} {:>6} {:>10.0} {:>10.0} {:>10.0} {:>10.0} {:>12.0} {:>12.0} {:>6} {:>7.1} {:>5} {:>5} {:>5}",
            r,
            r + 1,
            row.latencies.len(),
            q(0.0),
            q(0.5),
            q(0.99),
            q(1.0),
            q(0.5) / hops,
            q(0.99) / hops,
            row.undelivered,
            row.warmup.as_secs_f64(),
            row.cwnd,
            row.origin_retx,
            row.gateway_dups
        );
    }
    println!("load average {} (after)", loadavg());
    Ok(())
}

struct Row {
    latencies: Vec<Duration>,
    undelivered: usize,
    warmup: Duration,
    cwnd: u64,
    /// Link retransmissions by the origin, duplicate frames dropped by the gateway.
    origin_retx: u64,
    gateway_dups: u64,
}

/// One chain with `r` relay daemons; the origin is node `r + 1`.
fn chain(bin: Option<&Path>, r: usize, a: &Args) -> Result<Row, String> {
    let io = |e: std::io::Error| e.to_string();
    let mut kids = Children::new("hoplatency").map_err(io)?;
    let (gs, os) = (bind_loopback().map_err(io)?, bind_loopback().map_err(io)?);
    // Chain positions: 0 = gateway, 1..=r relays, r + 1 = origin.
    let mut addrs: Vec<SocketAddr> = vec![gs.local_addr().map_err(io)?];
    for _ in 0..r {
        addrs.push(free_port().map_err(io)?);
    }
    addrs.push(os.local_addr().map_err(io)?);
    for i in 1..=r {
        let spec = RelaySpec {
            id: i as u16,
            bind: addrs[i],
            peers: vec![addrs[i - 1], addrs[i + 1]],
            control: free_tcp_port().map_err(io)?,
            pack_bytes: DEFAULT_PACK_BYTES,
        };
        let bin = bin.ok_or("relays need the borelink binary")?;
        kids.spawn_relay(bin, &spec).map_err(io)?;
    }
    let origin = (r + 1) as u16;
    let shared = Arc::new(Shared::default());
    let g = spawn_gateway(
        gs,
        vec![addrs[1]],
        DEFAULT_PACK_BYTES,
        gateway_config(Duration::from_secs(2)),
        origin,
        shared.clone(),
    );
    let load = Load::Periodic {
        interval: Duration::from_millis(a.interval_ms),
    };
    let o = spawn_origin(
        os,
        vec![addrs[r]],
        DEFAULT_PACK_BYTES,
        origin_config(origin),
        load,
        shared.clone(),
    );
    let joined = wait_until(Duration::from_secs(30), || {
        shared.delivered.load(Ordering::Relaxed) > 0 || kids.check_alive().is_err()
    });
    let warmup = std::cell::Cell::new(Duration::ZERO);
    let outcome = (|| {
        kids.check_alive()?;
        if !joined {
            return Err(format!("{r} relays: nothing delivered within 30 s"));
        }
        // Warm-up: at least 2 s, and until the origin's backlog is gone (the end-to-end
        // window starts at 8 batches and grows per ack round; until then batches wait in
        // the origin's ring), held for 1 s.
        let t = std::time::Instant::now();
        let mut calm_since = None;
        let settled = wait_until(Duration::from_secs(40), || {
            let backlog =
                shared.submitted.load(Ordering::Relaxed) - shared.delivered.load(Ordering::Relaxed);
            if backlog > 2 * SAMPLES_PER_BATCH as u64 {
                calm_since = None;
            } else if calm_since.is_none() {
                calm_since = Some(std::time::Instant::now());
            }
            t.elapsed() >= Duration::from_secs(2)
                && calm_since.is_some_and(|c| c.elapsed() >= Duration::from_secs(1))
        });
        if !settled {
            return Err(format!("{r} relays: origin backlog did not drain in 40 s"));
        }
        warmup.set(t.elapsed());
        set_recording(&shared, true);
        std::thread::sleep(Duration::from_secs(a.secs));
        set_recording(&shared, false);
        // Let the last timed batches arrive.
        std::thread::sleep(Duration::from_millis(500));
        kids.check_alive()
    })();
    shared.stop.store(true, Ordering::Relaxed);
    let gstats = g.join().map_err(|_| "gateway thread panicked")?;
    let orep = o.join().map_err(|_| "origin thread panicked")?;
    outcome?;
    let book = shared.latency.lock().map_err(|_| "latency book poisoned")?;
    Ok(Row {
        latencies: book.samples.clone(),
        undelivered: book.undelivered(),
        warmup: warmup.get(),
        cwnd: shared.cwnd.load(Ordering::Relaxed),
        origin_retx: orep.stats.retransmissions,
        gateway_dups: gstats.dropped.duplicate,
    })
}

fn set_recording(shared: &Shared, on: bool) {
    if let Ok(mut b) = shared.latency.lock() {
        b.recording = on;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_parse_and_bad_ones_are_named() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let a = parse_args(&s(&["--max-relays", "1", "--interval-ms", "20"])).unwrap();
        assert_eq!((a.max_relays, a.interval_ms, a.secs), (1, 20, 10));
        assert!(parse_args(&s(&["--bogus"]))
            .unwrap_err()
            .contains("--bogus"));
        assert!(parse_args(&s(&["--secs", "-1"]))
            .unwrap_err()
            .contains("-1"));
    }

    /// The zero-relay chain runs without any daemon and times batches end to end.
    #[test]
    fn direct_chain_times_batches() {
        let a = Args {
            bin: None,
            secs: 1,
            max_relays: 0,
            interval_ms: 5,
        };
        let row = chain(None, 0, &a).unwrap();
        assert!(row.latencies.len() >= 50, "{} timed", row.latencies.len());
        assert!(quantile(&row.latencies, 0.5).unwrap() < Duration::from_millis(500));
    }
}
