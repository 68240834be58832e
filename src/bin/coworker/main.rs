//! The `coworker` command-line tool: thin handlers over the library.

mod cli;
mod commands;
mod progress;

use clap::Parser;
use std::process::ExitCode;

/// How a command finished (mapped to exit codes 0 and 3; errors are 1, usage 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything as expected.
    Ok,
    /// Finished, but something was skipped, salvaged or did not converge.
    Warnings,
}

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match commands::run(cli) {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::Warnings) => ExitCode::from(3),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
