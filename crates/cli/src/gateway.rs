//! `borelink gateway` (being built).

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct GatewayArgs {}

pub fn run(_args: GatewayArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("gateway: not built yet")
}
