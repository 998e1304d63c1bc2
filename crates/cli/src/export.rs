//! `borelink export --db FILE [--node N] --csv [--output FILE]`: stored samples as CSV (a
//! header row, one sample per row; units m/s², deg/s, °C; times in ms) for MATLAB or pandas.
//! With `--stations`, the captured calibration stations with their samples instead
//! (`borelink_gateway::store::STATIONS_EXPORT_HEADER`; docs/calibration.md, "Exporting
//! stations"). Opens the database read-only, so it is safe while the gateway runs (WAL).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use borelink_gateway::store::{ExportFilter, StationExportFilter, StoreReader};

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Gateway database file.
    #[arg(long)]
    db: PathBuf,
    /// Only samples (or calibration sessions) of this node.
    #[arg(long)]
    node: Option<u16>,
    /// Export the captured calibration stations with the samples each was computed from
    /// (labelled data: truth, label, temperature), not the whole sample table.
    #[arg(long)]
    stations: bool,
    /// With --stations: only this calibration session (its id).
    #[arg(long, requires = "stations")]
    session: Option<i64>,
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
    let stations = args.stations.then_some(StationExportFilter {
        node: args.node,
        session: args.session,
    });
    let export = |w: &mut dyn Write| match &stations {
        Some(f) => reader.export_stations_csv(f, w),
        None => reader.export_csv(&filter, w),
    };
    let rows = match &args.output {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            let n = export(&mut w)?;
            w.flush()
                .with_context(|| format!("writing {}", path.display()))?;
            let what = if stations.is_some() {
                "station samples"
            } else {
                "samples"
            };
            eprintln!("{n} {what} written to {}", path.display());
            n
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = std::io::BufWriter::new(stdout.lock());
            match export(&mut w) {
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
