//! `borelink sim`: run a scenario in the deterministic simulator and report.

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct SimArgs {}

pub fn run(_args: SimArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("sim: not built yet")
}
