//! Command-line interface (clap derive).

use crate::commands::Lines;
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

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
    /// Print shell completions.
    Completions {
        /// Shell to generate completions for.
        shell: clap_complete::Shell,
    },
}

/// `coworker run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Dataset directory (with manifest.toml and cell.toml).
    pub dataset: PathBuf,
    /// Run directory (default: reports/<dataset directory name>); a previous run there is replaced.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cell file (default: the dataset's cell.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Seed of the learning stage.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Weights w of the sweep besides the cell's (comma-separated).
    #[arg(long, default_value = "0,10,50,200")]
    pub sweep: String,
    /// Use --out even if it is not a run directory.
    #[arg(long)]
    pub force: bool,
    /// Also print every stage's detail lines (per trial, per run) to stderr;
    /// they are always in <out>/run.log.
    #[arg(short, long)]
    pub verbose: bool,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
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
    /// Where detail lines go (set by `run`).
    #[arg(skip)]
    pub lines: Lines,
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

/// CSV column layout flags.
#[derive(Debug, Args, Clone)]
pub struct CsvArgs {
    /// CSV: time column in seconds (default: auto-detect t_s, time_s, time, t, timestamp).
    #[arg(long)]
    pub csv_time: Option<String>,
    /// CSV: frame-number column, used when there is no time column.
    #[arg(long, default_value = "frame")]
    pub csv_frame: String,
    /// CSV: frame rate of frame numbers, Hz.
    #[arg(long, default_value_t = 29.97)]
    pub csv_fps: f64,
    /// CSV: x column, m.
    #[arg(long, default_value = "x")]
    pub csv_x: String,
    /// CSV: y column, m.
    #[arg(long, default_value = "y")]
    pub csv_y: String,
    /// CSV: person-id column ("" for none).
    #[arg(long, default_value = "id")]
    pub csv_id: String,
    /// CSV: person id to keep when a file holds several.
    #[arg(long)]
    pub csv_person: Option<String>,
}

/// `coworker inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Recordings (.mcap, rosbag2 directories, .csv) or dataset directories (with manifest.toml).
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Cell file (default: the dataset's cell.toml, else built-in defaults).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Worker-position topic (default: the cell's sensor.worker_topic).
    #[arg(long)]
    pub topic: Option<String>,
    /// Print JSON (an array of objects) instead of text.
    #[arg(long)]
    pub json: bool,
    /// Print the worker topic's messages as CSV (log_time_ns,stamp_ns,x,y,z).
    #[arg(long, conflicts_with = "json")]
    pub samples: bool,
    /// CSV layout.
    #[command(flatten)]
    pub csv: CsvArgs,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
}

/// `coworker synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Cell file (default: built-in defaults, written to OUT/cell.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Output dataset directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Participants.
    #[arg(long, default_value_t = 5)]
    pub participants: usize,
    /// Regular trials per participant (the last is the held-back test trial).
    #[arg(long, default_value_t = 10)]
    pub regular: usize,
    /// Irregular trials per participant.
    #[arg(long, default_value_t = 4)]
    pub irregular: usize,
    /// Tracker noise per axis, m.
    #[arg(long, default_value_t = 0.01)]
    pub noise_m: f64,
    /// Habituation: trial k's per-trial variation is 1 + N exp(-k / T) times
    /// a practised worker's (T = --habituation-trials). 0: none.
    #[arg(long, default_value_t = 0.0)]
    pub novice_spread: f64,
    /// Habituation: a novice's extra berth away from the arm, m, fading as
    /// exp(-k / T). 0: none.
    #[arg(long, default_value_t = 0.0)]
    pub novice_berth_m: f64,
    /// Habituation time constant T, trials.
    #[arg(long, default_value_t = 2.0)]
    pub habituation_trials: f64,
    /// Irregular patterns in trial order, comma-separated, cycled over the
    /// irregular trials: detour, stop_and_go, overshoot, other_side, reach_in.
    #[arg(
        long,
        value_delimiter = ',',
        default_values_t = coworker::synth::DEFAULT_PATTERNS.map(String::from)
    )]
    pub patterns: Vec<String>,
    /// Dataset name in the manifest (default: the cell's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Replace an existing dataset in OUT.
    #[arg(long)]
    pub force: bool,
}

/// `coworker learn`.
#[derive(Debug, Args)]
pub struct LearnArgs {
    /// Dataset directory (with manifest.toml and cell.toml).
    pub dataset: PathBuf,
    /// Participant (default: every participant, each learned separately).
    #[arg(long)]
    pub participant: Option<String>,
    /// Trial indices, e.g. 1-9 (default: the manifest's learning trials).
    #[arg(long)]
    pub trials: Option<String>,
    /// Output directory: <out>/<participant>/model_trial_NN.json and learning_curve.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// Cell file (default: the dataset's cell.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Seed of the first trial's k-means++ initialisation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Units of the first trial's mixture.
    #[arg(long, default_value_t = 12)]
    pub init_components: usize,
    /// Fit one model of all the selected trials at once (k-means++ and batch
    /// EM over every trial's samples; beyond the paper) instead of trial by
    /// trial: <out>/<participant>/model_batch.json, calibrated by 4-fold
    /// cross-validation over the trials. For pooled recordings of different
    /// people, where Alg. 2 trial by trial does poorly.
    #[arg(long)]
    pub batch: bool,
    /// Replace existing snapshots.
    #[arg(long)]
    pub force: bool,
    /// Where detail lines go (set by `run`).
    #[arg(skip)]
    pub lines: Lines,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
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

/// Solver flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverArg {
    /// Riccati-structured semi-smooth Newton (default).
    Newton,
    /// The paper's fixed-step steepest descent (Alg. 3).
    SteepestDescent,
}

/// What `predict` and `plan` run on.
#[derive(Debug, Args)]
pub struct ModelRunArgs {
    /// Model snapshot written by `coworker learn`.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset the trials come from (manifest, cell, ground truth).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Trial indices of the model's participant (default: its test trials).
    #[arg(long)]
    pub trials: Option<String>,
    /// Cell file (default: the dataset's cell.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Where detail lines go (set by `run`).
    #[arg(skip)]
    pub lines: Lines,
}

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
    #[arg(long, default_value_t = 5)]
    pub guard_every: usize,
    /// Record solve wall times in simulate-summary.json (output then differs run to run).
    #[arg(long)]
    pub timings: bool,
    /// Minimum-separation constraint, m (beyond the paper): every potential point kept this far from the predicted worker mean (stiff hinge, weight 1e5).
    #[arg(long)]
    pub separation_m: Option<f64>,
    /// Sigma_const of the constant-variance baseline, std per axis: a value in m, or `matched` for the median predicted std of the rollout mode over the regular trials the snapshot learned (the paper's rule, "considering the predicted variance in regular cases"). Default: the cell's planner.sigma_const_m.
    #[arg(long, value_parser = parse_sigma_const)]
    pub sigma_const_m: Option<SigmaConstArg>,
    /// Replace existing state files.
    #[arg(long)]
    pub force: bool,
}

/// `coworker predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    #[command(flatten)]
    pub run: ModelRunArgs,
    /// Output directory: trajectory Parquet per trial, metrics.csv and metrics.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Rollout mode of the written trajectories.
    #[arg(long, value_enum, default_value = "calibrated")]
    pub mode: ModeArg,
    /// Write every N-th anchor's rollout to the trajectory file (metrics use every anchor).
    #[arg(long, default_value_t = 1)]
    pub table_stride: usize,
}

/// `--sigma-const-m`: a standard deviation in m, or `matched`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SigmaConstArg {
    /// This std per axis, m.
    Std(f64),
    /// The predictor's median predicted std on the regular trials it learned.
    Matched,
}

fn parse_sigma_const(s: &str) -> Result<SigmaConstArg, String> {
    if s.trim() == "matched" {
        return Ok(SigmaConstArg::Matched);
    }
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(SigmaConstArg::Std)
        .ok_or_else(|| format!("{s:?} is neither a std > 0 m nor `matched`"))
}
