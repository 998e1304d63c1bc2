//! The calibration service's performance figures (issue 10, docs/PERFORMANCE.md,
//! "Calibration service"), measured on real `borelink gateway` and `borelink node` daemon
//! processes on loopback UDP, every node a direct peer of the gateway (a star), each with one
//! simulated raw sensor and the `tcp://<control socket>` rig:
//!
//! 1. **Capture time** per `--rates` entry: one gateway and one node at that rate, one
//!    session (`POST /api/v1/calibrations`, push and verify off: pure capture) with the plan
//!    (default the shipped `config/plans/recommended-accel.toml`, its own samples per
//!    station, settle and stillness unless `--samples` / `--settle` override them), followed
//!    by bounded polling of `GET /api/v1/calibrations/{id}` to `done`. Printed: wall time
//!    from creation to done (the bench's clock, and the gateway's `updated_ms − created_ms`),
//!    the per-station mean, and the lower bound stations × (settle + (window + N)/rate), so
//!    the overhead is visible. `--push-verify` adds a run per rate with push and verify.
//! 2. **Gateway CPU under load**: one gateway and `--nodes` nodes at `--load-rate` Hz. The
//!    gateway's CPU (user + sys from `/proc/<pid>/stat`) over wall time, as % of one core,
//!    first with every node streaming and no session (`--baseline-secs`), then while every
//!    node runs a session at once (from the first creation to the last session's end). Also
//!    the nodes' CPU, the whole machine's busy share (`/proc/stat`), the samples stored per
//!    second against nodes × rate (does the star keep real time?), sessions done, and
//!    stations re-captured.
//!
//! ```text
//! cargo build --release -p borelink
//! cargo run --release -p borelink --example calibration_load -- [--bin PATH]
//!     [--rates 20,100] [--nodes 50] [--load-rate 100] [--samples N] [--settle S]
//!     [--plan FILE] [--baseline-secs 30] [--push-verify] [--only capture|load] [--json]
//! ```
//!
//! Every wait has a deadline; children are stopped on exit and on failure (SIGTERM, then
//! kill; `BENCH_KEEP=1` keeps their configs and logs).

mod loopback;

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use borelink_api::calibration::state;
use borelink_api::{CalibrationInfo, CalibrationList, CalibrationRequest, NodeList};
use loopback::http::{get_json, http};
use loopback::*;
use serde_json::{json, Value};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Part {
    Capture,
    Load,
}

#[derive(Debug)]
struct Args {
    bin: Option<PathBuf>,
    plan: PathBuf,
    rates: Vec<u32>,
    nodes: usize,
    load_rate: u32,
    samples: Option<u32>,
    settle: Option<f64>,
    baseline_secs: u64,
    push_verify: bool,
    only: Option<Part>,
    json: bool,
}

fn parse_args(args: &[String]) -> Result<Args, String> {
    let mut a = Args {
        bin: None,
        plan: Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/plans/recommended-accel.toml"),
        rates: vec![20, 100],
        nodes: 50,
        load_rate: 100,
        samples: None,
        settle: None,
        baseline_secs: 30,
        push_verify: false,
        only: None,
        json: false,
    };
    let mut it = args.iter();
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or(format!("{k} needs a value"));
        let num = |s: &String| s.parse::<u64>().map_err(|e| format!("{k} {s}: {e}"));
        match k.as_str() {
            "--bin" => a.bin = Some(PathBuf::from(v()?)),
            "--plan" => a.plan = PathBuf::from(v()?),
            "--rates" => {
                a.rates = v()?
                    .split(',')
                    .map(|r| {
                        r.trim()
                            .parse::<u32>()
                            .map_err(|e| format!("--rates {r}: {e}"))
                    })
                    .collect::<Result<_, _>>()?;
                if a.rates.is_empty() || a.rates.iter().any(|r| !(1..=1000).contains(r)) {
                    return Err("--rates: each rate in 1..=1000 Hz".into());
                }
            }
            "--nodes" => a.nodes = num(v()?)?.clamp(1, 200) as usize,
            "--load-rate" => a.load_rate = num(v()?)?.clamp(1, 1000) as u32,
            "--samples" => a.samples = Some(num(v()?)?.clamp(10, 100_000) as u32),
            "--settle" => {
                let s = v()?;
                let x: f64 = s.parse().map_err(|e| format!("--settle {s}: {e}"))?;
                if !(x.is_finite() && (0.0..=60.0).contains(&x)) {
                    return Err(format!("--settle {s}: in 0..=60 s"));
                }
                a.settle = Some(x);
            }
            "--baseline-secs" => a.baseline_secs = num(v()?)?.clamp(5, 600),
            "--push-verify" => a.push_verify = true,
            "--only" => {
                a.only = Some(match v()?.as_str() {
                    "capture" => Part::Capture,
                    "load" => Part::Load,
                    o => return Err(format!("--only {o}: capture or load")),
                })
            }
            "--json" => a.json = true,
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
            eprintln!("calibration_load: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The plan's capture settings at one rate, with the overrides applied.
#[derive(Clone, Debug)]
struct Capture {
    text: String,
    name: String,
    stations: usize,
    samples: u32,
    settle_s: f64,
    window_s: f64,
}

impl Capture {
    fn load(a: &Args) -> Result<Capture, String> {
        let text = std::fs::read_to_string(&a.plan)
            .map_err(|e| format!("plan {}: {e}", a.plan.display()))?;
        let name = a
            .plan
            .file_name()
            .map_or("plan".into(), |n| n.to_string_lossy().into_owned());
        let plan = borelink_calib::Plan::from_toml_str(&text, &name).map_err(|e| e.to_string())?;
        Ok(Capture {
            stations: plan.expanded().len(),
            samples: a.samples.unwrap_or(plan.samples),
            settle_s: a.settle.unwrap_or(plan.settle_s),
            window_s: plan.stillness.window_s,
            text,
            name,
        })
    }

    /// Stillness window in samples at `rate` (the session machine's `station_spec`).
    fn window(&self, rate: u32) -> u64 {
        ((self.window_s * f64::from(rate)).round() as u64).clamp(2, 10_000)
    }

    /// settle + (window + N)/rate: the least one station can take.
    fn station_bound(&self, rate: u32) -> Duration {
        Duration::from_secs_f64(
            self.settle_s + (self.window(rate) + u64::from(self.samples)) as f64 / f64::from(rate),
        )
    }

    fn request(&self, node: u16, control: SocketAddr, push_verify: bool, a: &Args) -> String {
        let req = CalibrationRequest {
            node,
            sensor: 0,
            triad: "accel".into(),
            plan: self.text.clone(),
            plan_name: Some(self.name.clone()),
            rig: format!("tcp://{control}"),
            push: push_verify,
            verify: push_verify,
            samples: a.samples,
            settle_s: a.settle,
        };
        serde_json::to_string(&req).unwrap_or_default()
    }
}

fn machine_line() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    format!(
        "machine: nproc {}, {model}, load average {}",
        nproc(),
        loadavg()
    )
}

fn nproc() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn run(a: &Args) -> Result<(), String> {
    let bin = borelink_bin(a.bin.clone())?;
    let cap = Capture::load(a)?;
    println!("{} (before)", machine_line());
    println!(
        "plan {}: {} stations, N = {} samples/station{}, settle {} s{}, stillness window {} s",
        cap.name,
        cap.stations,
        cap.samples,
        if a.samples.is_some() {
            " (override)"
        } else {
            " (plan)"
        },
        cap.settle_s,
        if a.settle.is_some() {
            " (override)"
        } else {
            " (plan)"
        },
        cap.window_s
    );
    let mut out = json!({ "plan": cap.name, "stations": cap.stations, "samples": cap.samples,
        "settle_s": cap.settle_s, "window_s": cap.window_s, "nproc": nproc() });
    if a.only != Some(Part::Load) {
        let mut rows = Vec::new();
        for &rate in &a.rates {
            let modes: &[bool] = if a.push_verify {
                &[false, true]
            } else {
                &[false]
            };
            for &pv in modes {
                let row = capture_run(&bin, &cap, rate, pv, a)?;
                row.print(&cap);
                rows.push(row.json(&cap));
            }
        }
        out["capture"] = Value::Array(rows);
    }
    if a.only != Some(Part::Capture) {
        let row = load_run(&bin, &cap, a)?;
        row.print(&cap, a);
        out["load"] = row.json(&cap, a);
    }
    println!("load average {} (after)", loadavg());
    if a.json {
        println!("{out}");
    }
    Ok(())
}

/// Waits until the gateway has stored samples of every node in `ids` (bounded).
fn wait_streaming(
    http_addr: SocketAddr,
    ids: &[u16],
    kids: &mut Children,
    limit: Duration,
) -> Result<Duration, String> {
    let t = Instant::now();
    let mut missing = ids.len();
    while t.elapsed() < limit {
        kids.check_alive()?;
        if let Ok(list) = get_json::<NodeList>(http_addr, "/api/v1/nodes") {
            let have: BTreeSet<u16> = list
                .nodes
                .iter()
                .filter(|n| n.samples_stored > 0)
                .map(|n| n.id)
                .collect();
            missing = ids.iter().filter(|i| !have.contains(i)).count();
            if missing == 0 {
                return Ok(t.elapsed());
            }
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    Err(format!(
        "{missing} of {} nodes had no stored samples after {limit:?}",
        ids.len()
    ))
}

/// Samples stored at the gateway, all nodes.
fn samples_stored(http_addr: SocketAddr) -> Result<u64, String> {
    let list: NodeList = get_json(http_addr, "/api/v1/nodes")?;
    Ok(list.nodes.iter().map(|n| n.samples_stored).sum())
}

/// `POST /api/v1/calibrations`, retried while the gateway answers 404/409 (node or its
/// samples not known yet), at most until `deadline`.
fn create(http_addr: SocketAddr, body: &str, deadline: Instant) -> Result<CalibrationInfo, String> {
    loop {
        let r = http(http_addr, "POST", "/api/v1/calibrations", Some(body))?;
        match r.status {
            201 => return serde_json::from_str(&r.body).map_err(|e| format!("{e}: {}", r.body)),
            404 | 409 if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(250))
            }
            s => return Err(format!("creating a session: {s} {}", r.body)),
        }
    }
}

/// Re-captures seen in sessions' logs ("... re-captured (k): reason"), each line once.
#[derive(Default)]
struct Recaptures {
    seen: BTreeSet<(i64, i64, String)>,
    dropped_notes: usize,
}

impl Recaptures {
    fn note(&mut self, info: &CalibrationInfo) {
        for l in &info.log {
            let is_recapture = l.message.contains(" re-captured (");
            let is_drop = l.message.contains("dropped for calibration");
            if !(is_recapture || is_drop) {
                continue;
            }
            if self.seen.insert((info.id, l.at_ms, l.message.clone())) && is_drop {
                self.dropped_notes += 1;
            }
        }
    }

    fn count(&self) -> usize {
        self.seen.len() - self.dropped_notes
    }

    fn examples(&self, n: usize) -> Vec<String> {
        self.seen
            .iter()
            .filter(|(_, _, m)| m.contains(" re-captured ("))
            .take(n)
            .map(|(id, _, m)| format!("session {id}: {m}"))
            .collect()
    }
}

struct CaptureRow {
    rate: u32,
    push_verify: bool,
    state: String,
    failure: Option<String>,
    /// Bench clock: POST sent → first poll that saw the session finished.
    wall: Duration,
    /// Gateway clock: `updated_ms − created_ms` of the finished session.
    gateway_ms: i64,
    /// When each station was first seen done (bench clock from the POST), poll resolution.
    station_done_at: Vec<Duration>,
    stations_total: usize,
    recaptures: usize,
    examples: Vec<String>,
    gateway_cpu: Duration,
    node_cpu: Duration,
}

impl CaptureRow {
    fn print(&self, cap: &Capture) {
        let total = self.stations_total.max(1);
        let bound = cap.station_bound(self.rate).as_secs_f64();
        let lower = bound * total as f64;
        let wall = self.gateway_ms as f64 / 1000.0;
        println!(
            "capture {} Hz{}: {} in {:.2} s (bench clock {:.2} s), {} of {} stations, \
             {:.2} s/station; bound {} × ({} + ({} + {})/{}) = {:.1} s ({:.2} s/station); \
             overhead {:.2} s/station ({:+.1} %); re-captures {}; CPU gateway {:.2} s, node {:.2} s",
            self.rate,
            if self.push_verify { " push+verify" } else { "" },
            self.state,
            wall,
            self.wall.as_secs_f64(),
            self.station_done_at.len(),
            self.stations_total,
            wall / total as f64,
            total,
            cap.settle_s,
            cap.window(self.rate),
            cap.samples,
            self.rate,
            lower,
            bound,
            (wall - lower) / total as f64,
            100.0 * (wall / lower - 1.0),
            self.recaptures,
            self.gateway_cpu.as_secs_f64(),
            self.node_cpu.as_secs_f64(),
        );
        let gaps: Vec<String> = self
            .station_done_at
            .iter()
            .scan(Duration::ZERO, |prev, t| {
                let d = t.saturating_sub(*prev);
                *prev = *t;
                Some(format!("{:.1}", d.as_secs_f64()))
            })
            .collect();
        println!(
            "  station times s (bench clock, 0.1 s polls): {}",
            gaps.join(" ")
        );
        if let Some(f) = &self.failure {
            println!("  failure: {f}");
        }
        for e in &self.examples {
            println!("  {e}");
        }
    }

    fn json(&self, cap: &Capture) -> Value {
        json!({
            "rate_hz": self.rate, "push_verify": self.push_verify, "state": self.state,
            "failure": self.failure, "wall_s": self.wall.as_secs_f64(),
            "gateway_wall_s": self.gateway_ms as f64 / 1000.0,
            "station_done_at_s": self.station_done_at.iter().map(Duration::as_secs_f64).collect::<Vec<_>>(),
            "stations_total": self.stations_total,
            "bound_s": cap.station_bound(self.rate).as_secs_f64() * self.stations_total as f64,
            "recaptures": self.recaptures,
            "gateway_cpu_s": self.gateway_cpu.as_secs_f64(), "node_cpu_s": self.node_cpu.as_secs_f64(),
        })
    }
}

/// One gateway, one node at `rate`, one session to its end.
fn capture_run(
    bin: &Path,
    cap: &Capture,
    rate: u32,
    push_verify: bool,
    a: &Args,
) -> Result<CaptureRow, String> {
    let io = |e: std::io::Error| e.to_string();
    let mut kids = Children::new(&format!("calibload-capture-{rate}")).map_err(io)?;
    let star = Star::new(1, rate).map_err(io)?;
    let (gw, pids) = star.start(&mut kids, bin).map_err(io)?;
    let (id, _, control) = star.nodes[0];
    let joined = wait_streaming(star.gateway_http, &[id], &mut kids, Duration::from_secs(60))?;
    eprintln!(
        "capture {rate} Hz: node streaming after {:.1} s; session starts",
        joined.as_secs_f64()
    );
    let body = cap.request(id, control, push_verify, a);
    let cpu0 = (cpu_time(gw), cpu_time(pids[0]));
    let t0 = Instant::now();
    let info = create(star.gateway_http, &body, t0 + Duration::from_secs(30))?;
    // Bounded: three times the capture bound (verification doubles the stations and more),
    // plus two minutes.
    let factor = if push_verify { 6 } else { 3 };
    let limit = cap.station_bound(rate) * (factor * cap.stations as u32) + Duration::from_secs(120);
    let path = format!("/api/v1/calibrations/{}", info.id);
    let mut rec = Recaptures::default();
    let mut done_at = Vec::new();
    let mut last = info;
    let mut last_report = Instant::now();
    loop {
        kids.check_alive()?;
        if let Ok(i) = get_json::<CalibrationInfo>(star.gateway_http, &path) {
            rec.note(&i);
            while done_at.len() < i.stations_done {
                done_at.push(t0.elapsed());
            }
            last = i;
        }
        if state::FINISHED.contains(&last.state.as_str()) {
            break;
        }
        if t0.elapsed() > limit {
            let _ = http(
                star.gateway_http,
                "POST",
                &format!("{path}/cancel"),
                Some("{}"),
            );
            return Err(format!(
                "capture {rate} Hz: session {} still {} after {limit:?} ({} of {} stations)",
                last.id, last.state, last.stations_done, last.stations_total
            ));
        }
        if last_report.elapsed() > Duration::from_secs(30) {
            last_report = Instant::now();
            eprintln!(
                "  {:.0} s: {} {}/{} stations",
                t0.elapsed().as_secs_f64(),
                last.state,
                last.stations_done,
                last.stations_total
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let wall = t0.elapsed();
    let cpu1 = (cpu_time(gw), cpu_time(pids[0]));
    let diff = |a: Option<Duration>, b: Option<Duration>| match (a, b) {
        (Some(a), Some(b)) => b.saturating_sub(a),
        _ => Duration::ZERO,
    };
    Ok(CaptureRow {
        rate,
        push_verify,
        state: last.state.clone(),
        failure: last
            .failure
            .as_ref()
            .map(|f| format!("{}: {}", f.kind, f.message)),
        wall,
        gateway_ms: last.updated_ms - last.created_ms,
        station_done_at: done_at,
        stations_total: last.stations_total,
        recaptures: rec.count(),
        examples: rec.examples(3),
        gateway_cpu: diff(cpu0.0, cpu1.0),
        node_cpu: diff(cpu0.1, cpu1.1),
    })
}

/// CPU and clocks at one instant of the load run.
#[derive(Clone, Copy)]
struct Sample {
    at: Instant,
    gateway: Duration,
    nodes: Duration,
    machine: (u64, u64),
    stored: u64,
}

fn sample(http_addr: SocketAddr, gw: u32, pids: &[u32]) -> Result<Sample, String> {
    let stored = samples_stored(http_addr)?;
    Ok(Sample {
        at: Instant::now(),
        gateway: cpu_time(gw).ok_or("gateway /proc/<pid>/stat unreadable")?,
        nodes: pids.iter().filter_map(|&p| cpu_time(p)).sum(),
        machine: machine_ticks().unwrap_or((0, 0)),
        stored,
    })
}

/// Figures of one interval between two samples.
#[derive(Clone, Copy, Debug)]
struct Interval {
    secs: f64,
    gateway_pct: f64,
    nodes_pct: f64,
    machine_pct: f64,
    stored_per_s: f64,
}

fn interval(a: &Sample, b: &Sample) -> Interval {
    let secs = b.at.duration_since(a.at).as_secs_f64().max(1e-9);
    let (busy, total) = (
        b.machine.0.saturating_sub(a.machine.0),
        b.machine.1.saturating_sub(a.machine.1),
    );
    Interval {
        secs,
        gateway_pct: 100.0 * b.gateway.saturating_sub(a.gateway).as_secs_f64() / secs,
        nodes_pct: 100.0 * b.nodes.saturating_sub(a.nodes).as_secs_f64() / secs,
        // Of all cores (100 % = every core busy).
        machine_pct: if total > 0 {
            100.0 * busy as f64 / total as f64
        } else {
            f64::NAN
        },
        stored_per_s: b.stored.saturating_sub(a.stored) as f64 / secs,
    }
}

struct LoadRow {
    nodes: usize,
    rate: u32,
    joined: Duration,
    baseline: Interval,
    capture: Interval,
    created: usize,
    states: BTreeMap<String, usize>,
    /// Gateway clock durations (created → finished) of the finished sessions, s.
    durations: Vec<f64>,
    recaptures: usize,
    dropped_notes: usize,
    examples: Vec<String>,
    failures: Vec<String>,
    load_after: String,
}

impl LoadRow {
    fn print(&self, cap: &Capture, a: &Args) {
        let expected = (self.nodes as f64) * f64::from(self.rate);
        let line = |what: &str, i: &Interval| {
            println!(
                "  {what}: {:.0} s, gateway CPU {:.1} % of one core, nodes {:.1} % (all {}), \
                 machine busy {:.0} % of {} cores, stored {:.0} samples/s of {:.0} expected ({:.1} %)",
                i.secs,
                i.gateway_pct,
                i.nodes_pct,
                self.nodes,
                i.machine_pct,
                nproc(),
                i.stored_per_s,
                expected,
                100.0 * i.stored_per_s / expected
            )
        };
        println!(
            "load: {} nodes at {} Hz (all streaming after {:.1} s), {} sessions at once{}",
            self.nodes,
            self.rate,
            self.joined.as_secs_f64(),
            self.created,
            if a.samples.is_some() || a.settle.is_some() {
                " (overrides as above)"
            } else {
                ""
            }
        );
        line("baseline, no session", &self.baseline);
        line("all sessions capturing", &self.capture);
        println!(
            "  calibration service's own cost: {:+.1} % of one core ({:.2} % per session)",
            self.capture.gateway_pct - self.baseline.gateway_pct,
            (self.capture.gateway_pct - self.baseline.gateway_pct) / self.created.max(1) as f64
        );
        let states: Vec<String> = self
            .states
            .iter()
            .map(|(s, n)| format!("{n} {s}"))
            .collect();
        let (mean, max) = if self.durations.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            (
                self.durations.iter().sum::<f64>() / self.durations.len() as f64,
                self.durations.iter().cloned().fold(f64::MIN, f64::max),
            )
        };
        let bound = cap.station_bound(self.rate).as_secs_f64() * cap.stations as f64;
        println!(
            "  sessions: {}; duration mean {:.1} s, max {:.1} s (bound {:.1} s); stations \
             re-captured {}; batch-drop notes {}; load average after {}",
            states.join(", "),
            mean,
            max,
            bound,
            self.recaptures,
            self.dropped_notes,
            self.load_after
        );
        for e in self.examples.iter().chain(&self.failures) {
            println!("  {e}");
        }
    }

    fn json(&self, cap: &Capture, _a: &Args) -> Value {
        let iv = |i: &Interval| {
            json!({"secs": i.secs, "gateway_pct": i.gateway_pct, "nodes_pct": i.nodes_pct,
                "machine_pct": i.machine_pct, "stored_per_s": i.stored_per_s})
        };
        json!({
            "nodes": self.nodes, "rate_hz": self.rate, "sessions": self.created,
            "baseline": iv(&self.baseline), "capture": iv(&self.capture),
            "states": self.states, "durations_s": self.durations,
            "bound_s": cap.station_bound(self.rate).as_secs_f64() * cap.stations as f64,
            "recaptures": self.recaptures, "batch_drop_notes": self.dropped_notes,
            "failures": self.failures,
        })
    }
}

/// The gateway and `--nodes` nodes: a quiet baseline, then every node's session at once.
fn load_run(bin: &Path, cap: &Capture, a: &Args) -> Result<LoadRow, String> {
    let io = |e: std::io::Error| e.to_string();
    let (n, rate) = (a.nodes, a.load_rate);
    let mut kids = Children::new("calibload-load").map_err(io)?;
    let star = Star::new(n, rate).map_err(io)?;
    let (gw, pids) = star.start(&mut kids, bin).map_err(io)?;
    let ids: Vec<u16> = star.nodes.iter().map(|x| x.0).collect();
    let http_addr = star.gateway_http;
    let joined = wait_streaming(
        http_addr,
        &ids,
        &mut kids,
        Duration::from_secs(60 + 2 * n as u64),
    )?;
    eprintln!(
        "load: {n} nodes streaming after {:.1} s; 5 s warm-up, then {} s baseline",
        joined.as_secs_f64(),
        a.baseline_secs
    );
    std::thread::sleep(Duration::from_secs(5));
    // The same polling in both phases (the list, every 2 s), so its cost is in both.
    let poll = Duration::from_secs(2);
    let list = || get_json::<CalibrationList>(http_addr, "/api/v1/calibrations");
    let b0 = sample(http_addr, gw, &pids)?;
    let end = Instant::now() + Duration::from_secs(a.baseline_secs);
    while Instant::now() < end {
        kids.check_alive()?;
        let _ = list();
        std::thread::sleep(poll.min(end.saturating_duration_since(Instant::now())));
    }
    let b1 = sample(http_addr, gw, &pids)?;
    eprintln!("load: baseline done; creating {n} sessions");
    let c0 = sample(http_addr, gw, &pids)?;
    let mut ours = BTreeSet::new();
    let create_deadline = Instant::now() + Duration::from_secs(60);
    for &(id, _, control) in &star.nodes {
        let info = create(
            http_addr,
            &cap.request(id, control, false, a),
            create_deadline,
        )?;
        ours.insert(info.id);
    }
    eprintln!(
        "load: {} sessions created in {:.1} s",
        ours.len(),
        c0.at.elapsed().as_secs_f64()
    );
    let limit = cap.station_bound(rate) * (3 * cap.stations as u32) + Duration::from_secs(180);
    let mut rec = Recaptures::default();
    let mut finished: BTreeMap<i64, CalibrationInfo> = BTreeMap::new();
    let mut last_report = Instant::now();
    let mut running = ours.len();
    while finished.len() < ours.len() {
        kids.check_alive()?;
        if c0.at.elapsed() > limit {
            eprintln!("load: {running} sessions unfinished after {limit:?}; cancelling them");
            break;
        }
        if let Ok(l) = list() {
            running = 0;
            for s in l.sessions.iter().filter(|s| ours.contains(&s.id)) {
                rec.note(s);
                if state::FINISHED.contains(&s.state.as_str()) {
                    finished.entry(s.id).or_insert_with(|| s.clone());
                } else {
                    running += 1;
                }
            }
        }
        if last_report.elapsed() > Duration::from_secs(30) {
            last_report = Instant::now();
            eprintln!(
                "  {:.0} s: {} of {} sessions finished",
                c0.at.elapsed().as_secs_f64(),
                finished.len(),
                ours.len()
            );
        }
        if finished.len() < ours.len() {
            std::thread::sleep(poll);
        }
    }
    let c1 = sample(http_addr, gw, &pids)?;
    let mut states = BTreeMap::new();
    let mut durations = Vec::new();
    let mut failures = Vec::new();
    if let Ok(l) = list() {
        for s in l.sessions.iter().filter(|s| ours.contains(&s.id)) {
            rec.note(s);
            *states.entry(s.state.clone()).or_insert(0) += 1;
            if !state::FINISHED.contains(&s.state.as_str()) {
                let _ = http(
                    http_addr,
                    "POST",
                    &format!("/api/v1/calibrations/{}/cancel", s.id),
                    Some("{}"),
                );
            }
        }
    }
    for s in finished.values() {
        if s.state == state::DONE {
            durations.push((s.updated_ms - s.created_ms) as f64 / 1000.0);
        } else if let Some(f) = &s.failure {
            if failures.len() < 5 {
                failures.push(format!(
                    "session {} (node {}): {}: {}",
                    s.id, s.node, f.kind, f.message
                ));
            }
        }
    }
    Ok(LoadRow {
        nodes: n,
        rate,
        joined,
        baseline: interval(&b0, &b1),
        capture: interval(&c0, &c1),
        created: ours.len(),
        states,
        durations,
        recaptures: rec.count(),
        dropped_notes: rec.dropped_notes,
        examples: rec.examples(3),
        failures,
        load_after: loadavg(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn arguments_parse_and_bad_ones_are_named() {
        let a = parse_args(&s(&[])).unwrap();
        assert_eq!(
            (a.rates.clone(), a.nodes, a.load_rate),
            (vec![20, 100], 50, 100)
        );
        let a = parse_args(&s(&[
            "--rates",
            "50",
            "--nodes",
            "3",
            "--samples",
            "200",
            "--only",
            "load",
        ]))
        .unwrap();
        assert_eq!(
            (a.rates, a.nodes, a.samples, a.only),
            (vec![50], 3, Some(200), Some(Part::Load))
        );
        assert!(parse_args(&s(&["--bogus"]))
            .unwrap_err()
            .contains("--bogus"));
        assert!(parse_args(&s(&["--rates", "0"])).is_err());
        assert!(parse_args(&s(&["--settle", "-1"]))
            .unwrap_err()
            .contains("-1"));
    }

    #[test]
    fn the_bound_follows_the_shipped_plan() {
        let a = parse_args(&s(&[])).unwrap();
        let c = Capture::load(&a).unwrap();
        assert_eq!(
            (c.stations, c.samples, c.settle_s, c.window_s),
            (14, 1000, 2.0, 1.0)
        );
        assert_eq!(c.window(20), 20);
        // 2 + (20 + 1000)/20 = 53 s a station at 20 Hz, 2 + 1100/100 = 13 s at 100 Hz.
        assert!((c.station_bound(20).as_secs_f64() - 53.0).abs() < 1e-9);
        assert!((c.station_bound(100).as_secs_f64() - 13.0).abs() < 1e-9);
        let body: Value =
            serde_json::from_str(&c.request(3, "127.0.0.1:9".parse().unwrap(), false, &a)).unwrap();
        assert_eq!(body["rig"], "tcp://127.0.0.1:9");
        assert_eq!(
            (body["push"].as_bool(), body.get("samples")),
            (Some(false), None)
        );
    }

    #[test]
    fn intervals_are_per_second_of_wall_time() {
        let t = Instant::now();
        let a = Sample {
            at: t,
            gateway: Duration::ZERO,
            nodes: Duration::ZERO,
            machine: (0, 0),
            stored: 0,
        };
        let b = Sample {
            at: t + Duration::from_secs(10),
            gateway: Duration::from_secs(1),
            nodes: Duration::from_secs(5),
            machine: (500, 2000),
            stored: 1000,
        };
        let i = interval(&a, &b);
        assert!((i.gateway_pct - 10.0).abs() < 1e-9 && (i.nodes_pct - 50.0).abs() < 1e-9);
        assert!((i.machine_pct - 25.0).abs() < 1e-9 && (i.stored_per_s - 100.0).abs() < 1e-9);
    }
}
