//! `borelink gateway --config FILE`: run the surface gateway daemon until SIGINT or SIGTERM,
//! then stop the API, flush the store and exit 0.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use borelink_gateway::GatewayFileConfig;

#[derive(clap::Args)]
pub struct GatewayArgs {
    /// Gateway configuration (TOML; see config/examples/gateway.toml and docs/operations.md).
    #[arg(long)]
    config: PathBuf,
}

pub fn run(args: GatewayArgs) -> anyhow::Result<ExitCode> {
    let config = GatewayFileConfig::load(&args.config)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let gw = borelink_gateway::start(&config).await?;
        eprintln!(
            "borelink gateway: HTTP API on http://{}, link {}, database {}, boot epoch {}",
            gw.http_addr(),
            gw.link_addr()
                .map(|a| a.to_string())
                .unwrap_or_else(|| "serial".into()),
            config.db.display(),
            gw.boot_epoch()
        );
        let stop = gw.stopper();
        let signal = tokio::spawn(async move {
            let name = shutdown_signal().await;
            tracing::info!(signal = name, "shutting down");
            eprintln!("borelink gateway: {name}, shutting down");
            let _ = stop.send(true);
        });
        let summary = gw.wait().await;
        signal.abort();
        let summary = summary?;
        eprintln!(
            "borelink gateway: stopped; {} samples stored ({} duplicates), {} frames in, {} out",
            summary.samples_stored,
            summary.duplicates,
            summary.frames_received,
            summary.frames_transmitted
        );
        Ok(ExitCode::SUCCESS)
    })
}

/// Waits for SIGINT or SIGTERM and names it.
async fn shutdown_signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = match signal(SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
                return "SIGINT";
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => "SIGINT",
            _ = term.recv() => "SIGTERM",
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "interrupt"
    }
}
