//! `run`, `report` and `tune` flags.

use clap::Args;
use std::path::PathBuf;

/// `coworker run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Dataset directory (with manifest.toml and cell.toml).
    pub dataset: PathBuf,
    /// Run directory (default: reports/<dataset directory name>). A rerun of the same run
    /// skips the stages that are up to date (and resumes a run killed part-way); a run of
    /// another dataset, cell or seed replaces the one there.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cell file (default: the dataset's cell.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Seed of the learning stage.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The online learner after each participant's first trial: `paper`
    /// (Alg. 2, the default here) or `robust` (the default of `learn`; see
    /// `learn --help`). On the shipped cell the robust learner predicts
    /// better but its closed loop has separation findings Alg. 2's has not
    /// (docs/findings.md), so the safety evaluation keeps Alg. 2 for now.
    #[arg(long, value_enum, default_value = "paper")]
    pub learner: super::learn::LearnerArg,
    /// Weights w of the sweep besides the cell's (comma-separated).
    #[arg(long, default_value = "0,10,50,200")]
    pub sweep: String,
    /// Recompute every stage, even those whose inputs, parameters and code
    /// are unchanged; also use --out if it is not a run directory or holds
    /// another run's shards.
    #[arg(long)]
    pub force: bool,
    /// Run shard I of K (I from 0): the participants a deterministic
    /// partition of the manifest gives it, balanced by recording count.
    /// `coworker report DIR` merges the shards once all are done.
    #[arg(long, value_name = "I/K")]
    pub shard: Option<coworker::pipeline::shard::ShardSpec>,
    /// Also print every stage's detail lines (per trial, per run) to stderr;
    /// they are always in <out>/run.log.
    #[arg(short, long)]
    pub verbose: bool,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Who the worker is.
    #[command(flatten)]
    pub who: super::WorkerArgs,
}

/// `coworker report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Run directory written by `coworker run`.
    pub run_dir: PathBuf,
    /// Output directory (default: <run_dir>/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A second run directory to compare against, side by side.
    #[arg(long)]
    pub compare: Option<PathBuf>,
}

/// `coworker tune`.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Run directory written by `coworker run` (its w sweep is searched).
    pub run_dir: PathBuf,
    /// Required minimum end-point distance on every irregular trial, m (default: the cell's task.min_separation_m).
    #[arg(long)]
    pub require_min_distance: Option<f64>,
    /// Cell file to write with the chosen w.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing --out.
    #[arg(long)]
    pub force: bool,
}

/// `coworker settle`.
#[derive(Debug, clap::Args)]
pub struct SettleArgs {
    /// Cell file (default: the built-in cell).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Working position the worker stands at (default: the first one delivered to).
    #[arg(long)]
    pub position: Option<String>,
    /// Walk-in lengths, m: the worker walks this far in at 1 m/s from the
    /// previous working position's side, then stands (0: standing throughout).
    #[arg(long, value_delimiter = ',', default_value = "0,1.5")]
    pub walk: Vec<f64>,
    /// Target distances from the worker, m, along the cell's delivery direction.
    #[arg(long, value_delimiter = ',', default_value = "0.15,0.3,0.45,0.6")]
    pub offsets: Vec<f64>,
    /// Weights of the potential.
    #[arg(long, value_delimiter = ',', default_value = "0,10,50,100,200")]
    pub w: Vec<f64>,
    /// Worker standard deviations, m (default: the ridge's, as a standing
    /// worker is predicted, and the cell's Sigma_const).
    #[arg(long, value_delimiter = ',')]
    pub sigma: Option<Vec<f64>>,
    /// Simulated time per case, s.
    #[arg(long, default_value_t = 4.0)]
    pub duration_s: f64,
    /// CSV to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing --out.
    #[arg(long)]
    pub force: bool,
}
