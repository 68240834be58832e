//! `simulate` flags.

use super::{AvoidanceArg, ModeArg, ModelRunArgs};
use clap::Args;
use coworker::pipeline::SigmaConst;
use std::path::PathBuf;

/// `coworker simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub run: ModelRunArgs,
    /// Output directory: <avoidance>_w<w>/<participant>/trial_NN.sim.parquet, segments.csv, simulate-summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Avoidance modes to run (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "predicted")]
    pub avoidance: Vec<AvoidanceArg>,
    /// Weights w of the potential to run, comma-separated (a sweep; default: the cell's).
    #[arg(long)]
    pub w: Option<String>,
    /// Rollout mode of the worker prediction.
    #[arg(long, value_enum, default_value = "adaptive")]
    pub mode: ModeArg,
    /// Interior potential points per link besides the elbow and end point.
    #[arg(long, default_value_t = 0)]
    pub link_points: usize,
    /// Warm start only (default: also solve cold and keep the lower optimum).
    #[arg(long)]
    pub no_basin_guard: bool,
    /// Control steps (1 ms) per row of the state file.
    #[arg(long, default_value_t = 10)]
    pub decimate: usize,
    /// Safe stop: brake when the abnormality score stays above a_th,2 (task.safe_stop_after_s) or the tracker loses the worker; resume when normal (task.safe_resume_after_s).
    #[arg(long)]
    pub safe_stop: bool,
    /// Also write trial_NN.viz.mcap: a Foxglove replay (worker, predicted ellipses, plan, arm, events).
    #[arg(long)]
    pub viz: bool,
    /// Update the models after each trial (one cycle), as the paper's system does; trials of a mode then run in order.
    #[arg(long)]
    pub learn_online: bool,
    /// Run the basin guard's extra starts every N sensor steps (and on a new target, a non-converged warm solve or an active joint limit).
    #[arg(long, default_value_t = coworker::plan::receding::DEFAULT_GUARD_EVERY)]
    pub guard_every: usize,
    /// Record solve wall times in simulate-summary.json (output then differs run to run).
    #[arg(long)]
    pub timings: bool,
    /// Minimum-separation constraint, m (beyond the paper): every potential point kept this far from the predicted worker mean (stiff hinge, weight 1e5).
    #[arg(long)]
    pub separation_m: Option<f64>,
    /// Sigma_const of the constant-variance baseline, std per axis: a value in m, or `matched` for the median predicted std of the rollout mode over the regular trials the snapshot learned (the paper's rule, "considering the predicted variance in regular cases"). Default: the cell's planner.sigma_const_m.
    #[arg(long, value_parser = parse_sigma_const)]
    pub sigma_const_m: Option<SigmaConst>,
    /// Also write each trial's closed loop as a rosbag2 recording (MCAP) at this rate, Hz: trial_NN.record/ with the worker as replayed, the arm's sensor_msgs/JointState and /tf; each mode and w directory gets a manifest.toml, a dataset `coworker audit` reads (e.g. 125).
    #[arg(long, value_name = "HZ")]
    pub record_hz: Option<f64>,
    /// Replace existing state files.
    #[arg(long)]
    pub force: bool,
}

fn parse_sigma_const(s: &str) -> Result<SigmaConst, String> {
    if s.trim() == "matched" {
        return Ok(SigmaConst::Matched);
    }
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(SigmaConst::Std)
        .ok_or_else(|| format!("{s:?} is neither a std > 0 m nor `matched`"))
}
