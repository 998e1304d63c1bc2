//! `borelink node --config FILE`: runs a node agent daemon until SIGINT/SIGTERM (exit 0
//! after persisting its state). `--check` only loads and validates the config and the
//! gateway key, then exits.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use borelink_node::{NodeConfig, NodeRuntime};

#[derive(clap::Args)]
pub struct NodeArgs {
    /// Node config file (TOML; see docs/operations.md and config/examples/node-*.toml).
    #[arg(long, short)]
    config: PathBuf,
    /// Validate the config and the gateway public key, then exit.
    #[arg(long)]
    check: bool,
}

pub fn run(args: NodeArgs) -> anyhow::Result<ExitCode> {
    let cfg = NodeConfig::load(&args.config)?;
    if args.check {
        borelink_keys::read_verifying_key(&cfg.gateway_public_key).context("gateway_public_key")?;
        println!(
            "{}: node {} with {} sensor(s): ok",
            args.config.display(),
            cfg.id,
            cfg.sensors.len()
        );
        return Ok(ExitCode::SUCCESS);
    }
    // One thread: the daemon loop is one task, and on a multi-thread runtime `block_on`'s
    // thread is woken by a worker for every datagram (two context switches per wake-up).
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(async move {
        let node = NodeRuntime::start(cfg)
            .await
            .with_context(|| format!("starting node from {}", args.config.display()))?;
        tracing::info!(
            link = ?node.local_addr(),
            control = ?node.control_addr(),
            boot_epoch = node.boot_epoch(),
            "node running"
        );
        node.run(borelink_node::shutdown_signal()).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}
