//! One handler per subcommand: flags -> the library's parameters -> one
//! library call -> a short summary.

mod data;
mod model;
mod run;

use crate::cli::{AvoidanceArg, Cli, Command, ModeArg};
use anyhow::Result;
use clap::CommandFactory;
use coworker::pipeline::{Mode, ModelRun, Outcome};
use coworker::plan::Avoidance;

/// Dispatches a parsed command line.
pub fn run(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Inspect(a) => data::inspect(a),
        Command::Synth(a) => data::synth(a),
        Command::Export(a) => data::export(a),
        Command::Audit(a) => data::audit(a),
        Command::Learn(a) => data::learn(a),
        Command::Predict(a) => model::predict(a),
        Command::Plan(a) => model::plan(a),
        Command::Simulate(a) => model::simulate(a),
        Command::Report(a) => run::report(a),
        Command::Run(a) => run::run(a),
        Command::Tune(a) => run::tune(a),
        Command::Settle(a) => run::settle(a),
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

impl From<AvoidanceArg> for Avoidance {
    fn from(a: AvoidanceArg) -> Self {
        match a {
            AvoidanceArg::Predicted => Avoidance::Predicted,
            AvoidanceArg::ConstantVariance => Avoidance::ConstantVariance,
            AvoidanceArg::None => Avoidance::None,
        }
    }
}

impl From<ModeArg> for Mode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Paper => Mode::Paper,
            ModeArg::MomentMatching => Mode::MomentMatching,
            ModeArg::Calibrated => Mode::Calibrated,
            ModeArg::Adaptive => Mode::Adaptive,
        }
    }
}

impl From<crate::cli::ModelRunArgs> for ModelRun {
    fn from(a: crate::cli::ModelRunArgs) -> Self {
        Self {
            model: a.model,
            dataset: a.dataset,
            trials: a.trials,
            cell: a.cell,
            allow_outside_paths: a.allow_outside_paths,
            worker: a.who.into(),
            lines: Default::default(),
        }
    }
}

impl From<crate::cli::WorkerArgs> for coworker::pipeline::WorkerFlags {
    fn from(a: crate::cli::WorkerArgs) -> Self {
        Self {
            worker: a.worker,
            person_id: a.person_id,
            person_id_divisor: a.person_id_divisor,
            person: a.person,
            start: a.start,
            end: a.end,
        }
    }
}
