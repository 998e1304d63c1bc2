//! `borelink demo [--nodes N] [--duration S] [--json]`: a whole string on one machine.
//!
//! Generates a work directory (key pair, `gateway.toml`, `node-<i>.toml`, free loopback
//! ports, a chain with radio range ±2, seeded sensor truths, mild link impairment), starts the
//! gateway and N node agents as separate processes of this same binary, calibrates every
//! node's accelerometer and gyroscope through the gateway's calibration service (the rig
//! moved through the node's control socket; solved, pushed and verified: no truth is ever
//! pushed, see [`calibrate`]), and reports the error before and after per node and triad and
//! what the gateway stored and lost. The run ends once every calibration has ended and
//! `--duration` has passed, at `--timeout`, or on SIGINT/SIGTERM; see `docs/demo.md`.

mod calibrate;
mod config;
mod procs;
mod summary;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use borelink_api::NodeInfo;
use borelink_proto::Triad;

use crate::client::BlockingClient;

use calibrate::TriadCalibration;
use config::{Impairment, Plan};
use procs::Children;
use summary::{metric_by_label, NodeSummary, ProcessSummary, Summary};

const HTTP_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the gateway may take to open its API.
const GATEWAY_START: Duration = Duration::from_secs(20);
/// Grace period between SIGTERM and SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(8);

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Number of node agents in the chain.
    #[arg(long, default_value_t = 5)]
    nodes: usize,
    /// Run at least this many seconds: the demo stops and reports once every calibration
    /// has ended and this has passed.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Calibrations still unfinished after this many seconds are cancelled and reported as
    /// problems (the run itself lasts at least --duration).
    #[arg(long, default_value_t = 165.0)]
    timeout: f64,
    /// Samples per calibration and verification station (overrides the plans' 1000).
    #[arg(long, default_value_t = 100)]
    samples: u32,
    /// Settle time after each rig move, s (overrides the plans').
    #[arg(long, default_value_t = 0.5)]
    settle: f64,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
    /// Use (and keep) this work directory instead of a temporary one.
    #[arg(long, value_name = "DIR")]
    keep_dir: Option<PathBuf>,
    /// Use fixed ports from here up (UDP base..=base+N, TCP base+N+1..=base+2N+1) instead of
    /// free ones picked at start.
    #[arg(long)]
    base_port: Option<u16>,
    /// Seed of the sensor truths and of the impairment.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frame loss probability on every link.
    #[arg(long, default_value_t = 0.02)]
    loss: f64,
    /// Fixed one-way delay per frame, ms.
    #[arg(long, default_value_t = 2.0)]
    delay_ms: f64,
    /// Extra uniform delay per frame, ms.
    #[arg(long, default_value_t = 5.0)]
    jitter_ms: f64,
    /// Sample rate of every simulated sensor, Hz.
    #[arg(long, default_value_t = 200)]
    rate_hz: u32,
    /// Only write the work directory (needs --keep-dir) and print how to start it by hand.
    #[arg(long, requires = "keep_dir")]
    setup_only: bool,
}

/// The work directory; removed on drop unless kept.
struct WorkDir {
    path: PathBuf,
    keep: bool,
}

impl WorkDir {
    fn new(keep_dir: Option<&Path>) -> anyhow::Result<WorkDir> {
        if let Some(dir) = keep_dir {
            if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
                bail!(
                    "--keep-dir {}: directory exists and is not empty",
                    dir.display()
                );
            }
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let path = dir.canonicalize()?;
            return Ok(WorkDir { path, keep: true });
        }
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let path =
            std::env::temp_dir().join(format!("borelink-demo-{}-{nanos:08x}", std::process::id()));
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(WorkDir { path, keep: false })
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// `gateway.toml` for the plan (paths relative to the work directory).
fn gateway_toml(plan: &Plan) -> String {
    let peers: Vec<String> = plan
        .gateway_peers
        .iter()
        .map(|a| format!("\"{a}\""))
        .collect();
    let mut s = format!(
        "# Generated by `borelink demo` (seed {seed}).\n\
         db = \"gateway.db\"\n\
         signing_key = \"keys/gateway.key\"\n\
         http_bind = \"{http}\"\n\
         \n[link]\nkind = \"udp\"\nbind = \"{udp}\"\npeers = [{peers}]\n",
        seed = plan.seed,
        http = plan.gateway_http,
        udp = plan.gateway_udp,
        peers = peers.join(", "),
    );
    let i = plan.impairment;
    if i.loss > 0.0 || i.delay_ms > 0.0 || i.jitter_ms > 0.0 {
        s.push_str(&format!(
            "\n[link.impairment]\nloss = {:?}\ndelay_ms = {:?}\njitter_ms = {:?}\nseed = {}\n",
            i.loss, i.delay_ms, i.jitter_ms, plan.seed
        ));
    }
    s.push_str("\n[protocol]\nbeacon_interval_s = 1\ne2e_ack_interval_s = 1\npush_retry_interval_s = 2\npush_deadline_s = 60\n");
    s.push_str(&format!("\n[expect]\nsample_rate_hz = {}\n", plan.rate_hz));
    // Frame authentication on (docs/security.md): every node's keys derive from this master.
    s.push_str("\n[auth]\nmaster_key = \"keys/auth-master.key\"\n");
    s
}

/// Writes keys and configs into `dir`.
fn write_world(dir: &Path, plan: &Plan) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir.join("keys"))?;
    std::fs::create_dir_all(dir.join("data"))?;
    let key = borelink_keys::generate();
    borelink_keys::write_signing_key(&dir.join("keys/gateway.key"), &key, false)
        .context("writing keys/gateway.key")?;
    borelink_keys::write_verifying_key(&dir.join("keys/gateway.pub"), &key.verifying_key(), false)
        .context("writing keys/gateway.pub")?;
    let master = borelink_keys::generate_auth_master();
    borelink_keys::write_auth_master(&dir.join("keys/auth-master.key"), &master, false)
        .context("writing keys/auth-master.key")?;
    for n in &plan.nodes {
        let path = dir.join(format!("keys/node-{}.key", n.id));
        borelink_keys::write_node_keys(&path, &master.node_keys(n.id), false)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    std::fs::write(dir.join("gateway.toml"), gateway_toml(plan))?;
    for n in &plan.nodes {
        std::fs::write(dir.join(format!("node-{}.toml", n.id)), plan.node_toml(n))?;
    }
    Ok(())
}

fn api_nodes(api: &BlockingClient) -> anyhow::Result<BTreeMap<u16, NodeInfo>> {
    let list = api.nodes()?;
    Ok(list.nodes.into_iter().map(|n| (n.id, n)).collect())
}

pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 86_400.0) {
        bail!("--duration must be in (0, 86400] seconds");
    }
    if !(0.0..1.0).contains(&args.loss) {
        bail!("--loss must be in [0, 1)");
    }
    if !(args.delay_ms >= 0.0 && args.jitter_ms >= 0.0) {
        bail!("--delay-ms and --jitter-ms must be >= 0");
    }
    if !(1..=1000).contains(&args.rate_hz) {
        bail!("--rate-hz must be in 1..=1000");
    }
    if !(args.timeout.is_finite() && args.timeout > 2.0 && args.timeout <= 86_400.0) {
        bail!("--timeout must be in (2, 86400] seconds");
    }
    if !(args.settle.is_finite() && args.settle >= 0.0) {
        bail!("--settle must be a non-negative number of seconds");
    }
    let impairment = Impairment {
        loss: args.loss,
        delay_ms: args.delay_ms,
        jitter_ms: args.jitter_ms,
    };
    let plan = Plan::new(
        args.nodes,
        args.seed,
        args.base_port,
        impairment,
        args.rate_hz,
    )?;
    let work = WorkDir::new(args.keep_dir.as_deref())?;
    write_world(&work.path, &plan)?;
    let exe = std::env::current_exe().context("finding the borelink binary")?;
    if args.setup_only {
        println!("work dir: {}", work.path.display());
        println!("  cd {}", work.path.display());
        println!("  {} gateway --config gateway.toml", exe.display());
        for n in &plan.nodes {
            println!("  {} node --config node-{}.toml", exe.display(), n.id);
        }
        println!("  gateway API: http://{}", plan.gateway_http);
        return Ok(ExitCode::SUCCESS);
    }
    crate::signal::install_stop_handler()?;
    if !args.json {
        eprintln!(
            "borelink demo: gateway + {} nodes in {} (API http://{}); calibrating every node's accelerometer, then its gyroscope (about two minutes)",
            plan.nodes.len(),
            work.path.display(),
            plan.gateway_http
        );
    }
    let mut kids = Children::default();
    let summary = supervise(&args, &plan, &work, &exe, &mut kids);
    let mut summary = match summary {
        Ok(s) => s,
        Err(e) => {
            drop(kids);
            let mut work = work;
            work.keep = true;
            return Err(e.context(format!("demo failed; logs kept in {}", work.path.display())));
        }
    };
    let stopped = kids.stop(|_| true, STOP_GRACE);
    for (name, pid, st) in stopped {
        let log = work.path.join(format!("{name}.log"));
        if summary.ended_by != "child exited" && st.code() != Some(0) {
            summary.problems.push(format!(
                "{name} (pid {pid}) did not exit cleanly ({st}); see {}",
                log.display()
            ));
        }
        summary.processes.push(ProcessSummary {
            name,
            pid,
            exit_code: st.code(),
            log: log.display().to_string(),
        });
    }
    summary.ok = summary.problems.is_empty();
    if !summary.ok && !work.keep {
        // Keep the logs of a failed run: they are what the problems point to.
        summary.work_dir_kept = true;
    }
    let mut work = work;
    work.keep = summary.work_dir_kept;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary.text());
    }
    Ok(if summary.ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Starts the children, runs until the duration ends, a signal arrives or a child exits, and
/// gathers the figures (children still running).
fn supervise(
    args: &DemoArgs,
    plan: &Plan,
    work: &WorkDir,
    exe: &Path,
    kids: &mut Children,
) -> anyhow::Result<Summary> {
    let started = Instant::now();
    let min_end = started + Duration::from_secs_f64(args.duration);
    let deadline = started + Duration::from_secs_f64(args.timeout);
    let dir = &work.path;
    let gw_log = dir.join("gateway.log");
    kids.spawn(
        "gateway",
        exe,
        &["gateway", "--config", "gateway.toml"],
        dir,
        &gw_log,
    )?;
    let mut problems = Vec::new();
    let ended_by;
    let api = BlockingClient::new(&format!("http://{}", plan.gateway_http), HTTP_TIMEOUT)?;
    // Wait for the API.
    let api_deadline = Instant::now() + GATEWAY_START;
    loop {
        if let Some((name, st, log)) = kids.first_exited() {
            bail!(
                "{name} exited during start-up ({st}); log {}:\n{}",
                log.display(),
                procs::log_tail(log, 20)
            );
        }
        if api.nodes().is_ok() {
            break;
        }
        if Instant::now() > api_deadline || crate::signal::stop_requested() {
            bail!(
                "the gateway API did not answer on {} within {:?}; log {}:\n{}",
                plan.gateway_http,
                GATEWAY_START,
                gw_log.display(),
                procs::log_tail(&gw_log, 20)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    for n in &plan.nodes {
        let name = format!("node-{}", n.id);
        let cfg = format!("{name}.toml");
        let log = dir.join(format!("{name}.log"));
        kids.spawn(&name, exe, &["node", "--config", &cfg], dir, &log)?;
    }
    // One calibration thread per node (nodes in parallel, a node's triads in sequence).
    let stop = Arc::new(AtomicBool::new(false));
    let settings = calibrate::Settings {
        samples: args.samples,
        settle_s: args.settle,
    };
    let mut threads: Vec<_> = plan
        .nodes
        .iter()
        .map(|n| {
            let api = format!("http://{}", plan.gateway_http);
            // Sessions end a little before the demo's deadline, so they are cancelled in
            // order rather than cut off.
            let by = deadline
                .checked_sub(Duration::from_secs(2))
                .unwrap_or(deadline);
            (
                n.id,
                Some(calibrate::spawn(
                    api,
                    n.clone(),
                    settings,
                    by,
                    stop.clone(),
                    !args.json,
                )),
            )
        })
        .collect();
    let mut seen: BTreeMap<u16, bool> = plan.nodes.iter().map(|n| (n.id, false)).collect();
    let mut last_poll = Instant::now() - Duration::from_secs(10);
    loop {
        if crate::signal::stop_requested() {
            ended_by = "signal";
            break;
        }
        if let Some((name, st, log)) = kids.first_exited() {
            problems.push(format!(
                "{name} exited early ({st}); log {}:\n{}",
                log.display(),
                procs::log_tail(log, 10)
            ));
            ended_by = "child exited";
            break;
        }
        let now = Instant::now();
        let calibrated = threads
            .iter()
            .all(|(_, t)| t.as_ref().is_none_or(|t| t.is_finished()));
        if calibrated && now >= min_end {
            ended_by = "calibrated";
            break;
        }
        if now >= deadline.max(min_end) {
            ended_by = if calibrated { "duration" } else { "timeout" };
            break;
        }
        if last_poll.elapsed() >= Duration::from_millis(500) {
            last_poll = Instant::now();
            match api_nodes(&api) {
                Ok(heard) => {
                    for (id, s) in seen.iter_mut() {
                        *s |= heard.contains_key(id);
                    }
                }
                Err(e) => tracing::warn!(error = %e, "gateway API"),
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // Unfinished sessions are cancelled by their threads; gather every result.
    stop.store(true, Ordering::SeqCst);
    let mut calibrations: BTreeMap<u16, Vec<TriadCalibration>> = BTreeMap::new();
    for (id, t) in threads.iter_mut() {
        let list = match t.take().map(|t| t.join()) {
            Some(Ok(list)) => list,
            _ => vec![TriadCalibration {
                node: *id,
                triad: Triad::Accel.as_str().into(),
                state: "not started".into(),
                failure: Some("the calibration thread panicked".into()),
                ..Default::default()
            }],
        };
        calibrations.insert(*id, list);
    }
    // Final figures, with every child still running.
    let nodes = api_nodes(&api).context("final GET /api/v1/nodes")?;
    let metrics = api.metrics().unwrap_or_default();
    let mut s = Summary {
        nodes_expected: plan.nodes.len(),
        duration_s: started.elapsed().as_secs_f64(),
        ended_by: ended_by.to_string(),
        work_dir: dir.display().to_string(),
        work_dir_kept: work.keep,
        link_impairment: format!(
            "UDP on loopback, every hop: {:.1} % loss, {} ms delay + up to {} ms jitter; radio range ±{}",
            plan.impairment.loss * 100.0,
            plan.impairment.delay_ms,
            plan.impairment.jitter_ms,
            config::RADIO_RANGE
        ),
        losses_by_reason: metric_by_label(&metrics, "borelink_samples_lost_total", "reason"),
        frames_dropped_by_reason: metric_by_label(&metrics, "borelink_frames_dropped_total", "reason"),
        ..Default::default()
    };
    for n in &plan.nodes {
        let cals = calibrations.remove(&n.id).unwrap_or_default();
        let accel = cals.iter().find(|c| c.triad == Triad::Accel.as_str());
        let mg = |v: Option<f64>| v.map(|x| x / crate::calibrate::render::MG);
        let row = nodes.get(&n.id);
        let ns = NodeSummary {
            id: n.id,
            seen: seen.get(&n.id).copied().unwrap_or(false) || row.is_some(),
            parent: row.and_then(|r| r.parent).map(u64::from),
            hops: row.and_then(|r| r.hops).map(u64::from),
            samples_stored: row.map_or(0, |r| r.samples_stored),
            samples_lost: row.map_or(0, |r| r.samples_lost),
            gaps: row.map_or(0, |r| r.gaps),
            duplicates: row.map_or(0, |r| r.duplicates),
            frames_dropped: row.and_then(|r| r.frames_dropped).map_or(0, u64::from),
            push_id: accel.and_then(|c| c.push_id),
            push_state: accel.and_then(|c| c.push_state.clone()),
            push_reason: accel
                .filter(|c| c.push_state.as_deref() != Some("applied"))
                .and_then(|c| c.failure.clone()),
            push_version: accel.and_then(|c| c.version),
            active_accel_version: row.and_then(|r| r.active_version(0, Triad::Accel)),
            accel_error_before_mg: mg(accel.and_then(|c| c.error_before)),
            accel_error_after_mg: mg(accel.and_then(|c| c.error_after)),
        };
        if !ns.seen {
            problems.push(format!("node {} was never heard by the gateway", n.id));
        }
        for c in &cals {
            match c.push_state.as_deref() {
                Some("applied") => s.pushes_applied += 1,
                Some("rejected") | Some("failed") => s.pushes_failed += 1,
                Some(_) => s.pushes_pending += 1,
                None => {}
            }
        }
        for triad in [Triad::Accel, Triad::Gyro] {
            match cals.iter().find(|c| c.triad == triad.as_str()) {
                Some(c) => problems.extend(c.problem()),
                None => problems.push(format!(
                    "node {} {triad} calibration never started (an earlier one did not finish)",
                    n.id
                )),
            }
        }
        s.samples_stored += ns.samples_stored;
        s.samples_lost += ns.samples_lost;
        s.duplicates += ns.duplicates;
        s.frames_dropped_at_nodes += ns.frames_dropped;
        s.nodes_seen += usize::from(ns.seen);
        if let Some(e) = ns.accel_error_after_mg {
            s.max_accel_error_after_mg = Some(s.max_accel_error_after_mg.map_or(e, |m| m.max(e)));
        }
        s.nodes.push(ns);
        s.calibration.extend(cals);
    }
    s.problems = problems;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_world_loads() {
        let dir = std::env::temp_dir().join(format!("borelink-demo-world-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let imp = Impairment {
            loss: 0.02,
            delay_ms: 2.0,
            jitter_ms: 5.0,
        };
        let plan = Plan::new(3, 4, None, imp, 10).unwrap();
        let work = WorkDir::new(Some(&dir)).unwrap();
        write_world(&work.path, &plan).unwrap();
        let gw = borelink_gateway::config::GatewayFileConfig::load(&dir.join("gateway.toml"))
            .unwrap_or_else(|e| panic!("{e}\n{}", gateway_toml(&plan)));
        assert_eq!(gw.http_bind, plan.gateway_http);
        let key = borelink_keys::read_signing_key(&dir.join("keys/gateway.key")).unwrap();
        let public = borelink_keys::read_verifying_key(&dir.join("keys/gateway.pub")).unwrap();
        assert_eq!(key.verifying_key(), public);
        for n in &plan.nodes {
            let cfg =
                borelink_node::NodeConfig::load(&dir.join(format!("node-{}.toml", n.id))).unwrap();
            assert_eq!(cfg.id, n.id);
            let auth = cfg
                .auth
                .expect("the demo runs with frame authentication on");
            let keys = borelink_keys::read_node_keys(&dir.join(&auth.key)).unwrap();
            assert_eq!(keys.node, n.id);
        }
        let master = gw.auth.expect("the gateway has [auth]").master_key;
        let master = borelink_keys::read_auth_master(&dir.join(master)).unwrap();
        assert_eq!(
            master.node_keys(1),
            borelink_keys::read_node_keys(&dir.join("keys/node-1.key")).unwrap()
        );
        // A kept directory must be empty.
        assert!(WorkDir::new(Some(&dir)).is_err());
        drop(work);
        assert!(dir.exists(), "--keep-dir is kept");
        std::fs::remove_dir_all(&dir).unwrap();
        let tmp = WorkDir::new(None).unwrap();
        let p = tmp.path.clone();
        assert!(p.exists());
        drop(tmp);
        assert!(!p.exists(), "temporary work dir removed");
    }
}
