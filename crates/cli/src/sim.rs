//! `borelink sim`: run a scenario in the deterministic simulator and report.
//!
//! `borelink sim --scenario FILE.toml [--seed N] [--json]`. Exit code 0 when the accounting
//! checker passed, 2 when it failed (the report says why), 1 on a bad scenario.

use anyhow::Context;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct SimArgs {
    /// Scenario file (TOML; format in docs/simulation.md).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Seed of every random stream; overrides the scenario's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: SimArgs) -> anyhow::Result<ExitCode> {
    let scenario = borelink_sim::load(&args.scenario)
        .with_context(|| format!("loading {}", args.scenario.display()))?;
    let report = borelink_sim::run(&scenario, args.seed).context("running the simulation")?;
    if args.json {
        println!("{}", report.to_json());
    } else {
        print!("{}", report.to_text());
    }
    Ok(if report.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
