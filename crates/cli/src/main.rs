//! `borelink`: the one binary. Each subcommand lives in its own module; this file only
//! parses the command line, sets up logging and dispatches.

use clap::{Parser, Subcommand};

mod logging;
mod sim;
mod solve;

#[derive(Parser)]
#[command(name = "borelink", version, about = "Drill-string IMU telemetry, calibration and network tools")]
struct Cli {
    /// Log output format.
    #[arg(long, global = true, value_enum, default_value_t = logging::LogFormat::Text)]
    log_format: logging::LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve M and b of one triad by weighted least squares from a CSV of stations.
    Solve(solve::SolveArgs),
    /// Run a deterministic simulation of a whole drill string from a scenario file.
    Sim(sim::SimArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    logging::init(cli.log_format);
    let result = match cli.command {
        Command::Solve(args) => solve::run(args),
        Command::Sim(args) => sim::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
