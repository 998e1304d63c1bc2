//! `borelink solve`: CSV of stations in, calibration report / JSON / parameter file out.

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct SolveArgs {}

pub fn run(_args: SolveArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("solve: not built yet")
}
