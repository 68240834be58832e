//! One module per subcommand; each `run` is arguments -> checked parameters ->
//! one library call -> outputs -> a short summary.

mod inspect;
mod learn;
mod predict;
mod synth;

use crate::cli::{Cli, Command, CsvArgs};
use crate::Outcome;
use anyhow::{Context, Result};
use clap::CommandFactory;
use coworker::cell::Cell;
use std::path::{Path, PathBuf};

/// Dispatches a parsed command line.
pub fn run(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Inspect(a) => inspect::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Learn(a) => learn::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Plan(_) => pending("plan"),
        Command::Simulate(_) => pending("simulate"),
        Command::Report(_) => pending("report"),
        Command::Completions { shell } => {
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "coworker",
                &mut std::io::stdout(),
            );
            Ok(Outcome::Ok)
        }
    }
}

fn pending(name: &str) -> Result<Outcome> {
    anyhow::bail!(
        "`coworker {name}` is not built yet (see the project's open issues); nothing was written"
    )
}

/// Loads a cell file, or the built-in defaults when `path` is None.
pub fn load_cell(path: Option<&Path>) -> Result<Cell> {
    match path {
        Some(p) => {
            coworker::io::cell_file::load(p).with_context(|| "loading the cell file".to_string())
        }
        None => Ok(coworker::cell::CellParams::default().check()?),
    }
}

/// The cell of a dataset directory: `--cell`, else `<dataset>/cell.toml` if present.
pub fn dataset_cell(explicit: Option<&Path>, dataset: Option<&Path>) -> Option<PathBuf> {
    explicit
        .map(Path::to_owned)
        .or_else(|| dataset.map(|d| d.join("cell.toml")).filter(|p| p.is_file()))
}

impl CsvArgs {
    /// The library's CSV layout.
    pub fn spec(&self) -> coworker::io::csv_track::CsvSpec {
        coworker::io::csv_track::CsvSpec {
            time_column: self.csv_time.clone(),
            frame_column: self.csv_frame.clone(),
            frame_rate_hz: self.csv_fps,
            x_column: self.csv_x.clone(),
            y_column: self.csv_y.clone(),
            id_column: (!self.csv_id.is_empty()).then(|| self.csv_id.clone()),
            person: self.csv_person.clone(),
            delimiter: b',',
        }
    }
}
