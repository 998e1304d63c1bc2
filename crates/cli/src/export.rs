//! `borelink export --db FILE [--node N] --csv [--output FILE]`: stored samples as CSV (a
//! header row, one sample per row; units m/s², deg/s, °C; times in ms) for MATLAB or pandas.
//! Opens the database read-only, so it is safe while the gateway runs (WAL).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use borelink_gateway::store::{ExportFilter, StoreReader};

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Gateway database file.
    #[arg(long)]
    db: PathBuf,
    /// Only samples of this node.
    #[arg(long)]
    node: Option<u16>,
    /// Write CSV (the one format; required so later formats stay explicit).
    #[arg(long, required = true)]
    csv: bool,
    /// Write to this file instead of stdout (replaced if it exists).
    #[arg(long)]
    output: Option<PathBuf>,
}

pub fn run(args: ExportArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.csv, "choose an output format: --csv");
    anyhow::ensure!(args.db.exists(), "{}: no such database", args.db.display());
    let reader = StoreReader::open(&args.db)?;
    let filter = ExportFilter { node: args.node };
    let rows = match &args.output {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            let n = reader.export_csv(&filter, &mut w)?;
            w.flush()
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("{n} samples written to {}", path.display());
            n
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = std::io::BufWriter::new(stdout.lock());
            match reader.export_csv(&filter, &mut w) {
                Ok(n) => n,
                // A closed pipe (`| head`) is not an error worth a message.
                Err(borelink_gateway::store::StoreError::Io(e))
                    if e.kind() == std::io::ErrorKind::BrokenPipe =>
                {
                    return Ok(ExitCode::SUCCESS)
                }
                Err(e) => return Err(e.into()),
            }
        }
    };
    if rows == 0 {
        eprintln!("warning: no samples matched");
    }
    Ok(ExitCode::SUCCESS)
}
