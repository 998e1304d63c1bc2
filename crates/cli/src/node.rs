//! `borelink node` (being built).

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct NodeArgs {}

pub fn run(_args: NodeArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("node: not built yet")
}
