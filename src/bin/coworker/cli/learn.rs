//! `learn` and `predict` flags, and what every model command runs on.

use super::ModeArg;
use clap::Args;
use std::path::PathBuf;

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
    /// The online learner after the first trial: `paper` (Alg. 2: a unit
    /// per far sample, the forgetting blend, deletion) or `robust` (stepwise
    /// EM on sufficient statistics, units born from a buffer of outliers
    /// with a minimum support, merging, a unit budget; docs/model.md).
    #[arg(long, value_enum, default_value = "robust")]
    pub learner: LearnerArg,
    /// Replace existing snapshots.
    #[arg(long)]
    pub force: bool,
    /// Read trial paths (manifest) and bag data files that lie outside the
    /// dataset or bag directory (`..`, absolute paths, symlinks leaving it);
    /// refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Who the worker is.
    #[command(flatten)]
    pub who: super::WorkerArgs,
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
    /// Who the worker is.
    #[command(flatten)]
    pub who: super::WorkerArgs,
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

/// `--learner`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum LearnerArg {
    /// The paper's Alg. 2.
    Paper,
    /// The robust online learner.
    Robust,
}

impl From<LearnerArg> for coworker::predict::model::Learner {
    fn from(a: LearnerArg) -> Self {
        match a {
            LearnerArg::Paper => Self::Paper,
            LearnerArg::Robust => Self::Robust,
        }
    }
}
