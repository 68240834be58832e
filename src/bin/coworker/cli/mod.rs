//! Command-line interface (clap derive): one module per group of commands.

mod audit;
mod export;
mod learn;
mod plan;
mod recording;
mod run;
mod simulate;
mod worker;

pub use audit::AuditArgs;
pub use export::ExportArgs;
pub use learn::{LearnArgs, ModelRunArgs, PredictArgs};
pub use plan::{PlanArgs, SolverArg};
pub use recording::{CsvArgs, InspectArgs, SynthArgs};
pub use run::{ReportArgs, RunArgs, SettleArgs, TuneArgs};
pub use simulate::SimulateArgs;
pub use worker::WorkerArgs;

use clap::{Parser, Subcommand};

/// coworker: worker-motion models, uncertainty-aware robot plans, closed-loop
/// simulation and safety reports for human-robot collaborative assembly cells.
///
/// Exit codes: 0 ok, 1 error, 2 usage, 3 finished with warnings.
#[derive(Debug, Parser)]
#[command(name = "coworker", version, about, long_about)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect recordings: topics, types, counts, rates, duration, data quality.
    Inspect(InspectArgs),
    /// Message-path values of recordings as CSV and Parquet (raw values).
    Export(ExportArgs),
    /// The recorded robot against the recorded people: separation and
    /// ISO/TS 15066 speed-and-separation findings.
    Audit(AuditArgs),
    /// Generate a scenario dataset (rosbag2 + manifest) following the paper's protocol.
    Synth(SynthArgs),
    /// Incremental GMM/GMR training over trial logs, a model snapshot per trial.
    Learn(LearnArgs),
    /// Predictor rollouts against held-out trials, with accuracy and calibration metrics.
    Predict(PredictArgs),
    /// The open-loop receding-horizon planner at each timestep of a trial.
    Plan(PlanArgs),
    /// The closed loop with the arm's dynamics, worker replayed from a log.
    Simulate(SimulateArgs),
    /// Waiting-time, minimum-distance and abnormality tables and plots.
    Report(ReportArgs),
    /// The whole chain on a dataset: learn, predict, simulate, report.
    Run(RunArgs),
    /// The smallest w whose irregular trials keep a required separation.
    Tune(TuneArgs),
    /// The paper's Fig. 10 setting: where the arm settles beside a standing
    /// worker, per target offset, w and worker standard deviation.
    Settle(SettleArgs),
    /// Print shell completions.
    Completions {
        /// Shell to generate completions for.
        shell: clap_complete::Shell,
    },
}

/// Rollout mode flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Alg. 1 as printed (mean fed back).
    Paper,
    /// Covariance propagated through the rollout.
    MomentMatching,
    /// Moment matching with the model's per-horizon covariance calibration
    /// (schema-2 models; fitted on prequential rollouts of the learning
    /// trials). The default of predict: its ellipses are the closest to their
    /// nominal coverage on held-out trials.
    Calibrated,
    /// Moment matching with the covariances inflated by the recent one-step
    /// innovations (beyond the paper): the predicted variance grows while
    /// the worker moves unlike the learned motions. The default of simulate
    /// and plan: in the closed loop it keeps the widest berth.
    Adaptive,
}

/// Avoidance mode flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AvoidanceArg {
    /// The predicted covariance (the paper's method).
    Predicted,
    /// The predicted mean with Sigma_const (the paper's baseline).
    ConstantVariance,
    /// w = 0.
    None,
}
