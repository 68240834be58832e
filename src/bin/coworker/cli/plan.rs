//! `plan` flags.

use super::{AvoidanceArg, ModeArg, ModelRunArgs};
use clap::Args;
use std::path::PathBuf;

/// `coworker plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    #[command(flatten)]
    pub run: ModelRunArgs,
    /// Output directory: <participant>/trial_NN.plan.parquet and .solves.parquet per trial, plan-summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// How the worker's uncertainty enters the potential.
    #[arg(long, value_enum, default_value = "predicted")]
    pub avoidance: AvoidanceArg,
    /// Override the cell's w (weight of the potential).
    #[arg(long)]
    pub w: Option<f64>,
    /// Solver.
    #[arg(long, value_enum, default_value = "newton")]
    pub solver: SolverArg,
    /// Iteration cap per solve.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Per-solve time budget, ms (makes results depend on the machine).
    #[arg(long)]
    pub budget_ms: Option<f64>,
    /// Rollout mode of the worker prediction.
    #[arg(long, value_enum, default_value = "adaptive")]
    pub mode: ModeArg,
    /// Interior potential points per link besides the elbow and end point.
    #[arg(long, default_value_t = 0)]
    pub link_points: usize,
    /// Warm start only (default: also solve cold and keep the lower optimum).
    #[arg(long)]
    pub no_basin_guard: bool,
    /// Write every N-th solve's trajectory to the plan file (diagnostics: every solve).
    #[arg(long, default_value_t = 1)]
    pub table_stride: usize,
    /// Record wall time per solve in the solves file (output then differs run to run).
    #[arg(long)]
    pub timings: bool,
    /// Write every N-th solve's problem as JSON (for scripts/ipopt_reference.py).
    #[arg(long)]
    pub dump_problems: Option<usize>,
    /// Replace existing plan files.
    #[arg(long)]
    pub force: bool,
}

/// Solver flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverArg {
    /// Riccati-structured semi-smooth Newton (default).
    Newton,
    /// The paper's fixed-step steepest descent (Alg. 3).
    SteepestDescent,
}
