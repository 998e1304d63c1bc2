//! `borelink status` (being built).

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct StatusArgs {}

pub fn run(_args: StatusArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("status: not built yet")
}
