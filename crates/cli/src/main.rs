//! `borelink`: the one binary. Each subcommand lives in its own module; this file only
//! parses the command line, sets up logging and dispatches.

use clap::{Parser, Subcommand};

mod allan;
mod calibrate;
mod client;
mod csvlines;
mod demo;
mod export;
mod gateway;
mod keygen;
mod logging;
mod node;
mod plot;
mod push;
mod signal;
mod sim;
mod solve;
mod status;
mod timeseries;

#[derive(Parser)]
#[command(
    name = "borelink",
    version,
    about = "Drill-string IMU telemetry, calibration and network tools"
)]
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
    /// Run the surface gateway daemon.
    Gateway(gateway::GatewayArgs),
    /// Run a node agent daemon.
    Node(node::NodeArgs),
    /// Create an Ed25519 key pair for signing parameter sets.
    Keygen(keygen::KeygenArgs),
    /// Calibrate one triad of one node through the gateway's calibration service: capture
    /// the plan's stations, solve, and optionally push and verify.
    Calibrate(calibrate::CalibrateArgs),
    /// Push a parameter-set file to one node's correction stage through a gateway.
    Push(push::PushArgs),
    /// Show the string as the gateway sees it, in depth order.
    Status(status::StatusArgs),
    /// Export stored samples from a gateway database.
    Export(export::ExportArgs),
    /// Start a gateway and N simulated node agents as processes on loopback and report.
    Demo(demo::DemoArgs),
    /// Allan deviation of a raw time series: noise density, bias instability, random walk
    /// (and Kalibr's imu.yaml keys).
    Allan(allan::AllanArgs),
    /// Lab plots (PNG or SVG): stations raw against corrected, residuals, Allan deviation.
    Plot(plot::PlotArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    logging::init(cli.log_format);
    let result = match cli.command {
        Command::Solve(args) => solve::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Gateway(args) => gateway::run(args),
        Command::Node(args) => node::run(args),
        Command::Keygen(args) => keygen::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Push(args) => push::run(args),
        Command::Status(args) => status::run(args),
        Command::Export(args) => export::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Allan(args) => allan::run(args),
        Command::Plot(args) => plot::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
