//! `borelink push` (being built).

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct PushArgs {}

pub fn run(_args: PushArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("push: not built yet")
}
