//! `audit` flags.

use clap::Args;
use std::path::PathBuf;

/// `coworker audit`.
#[derive(Debug, Args)]
pub struct AuditArgs {
    /// Datasets (directories with manifest.toml) and recordings (.mcap,
    /// rosbag2 directories, .db3, .bag).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Cell file (arm, [arm] joint_names, [ssm]); default: the dataset's cell.toml.
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Output directory: series/, findings/, deliveries/ (and abnormality/ with --model) as hive partitions, audit-summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// A learned model snapshot (model_trial_NN.json): its working positions place the worker (eq. 3; default: the cell's), and the worker's abnormality score and the safe stops the paper's rule would have made are audited.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Also write a Foxglove replay per recording: viz/<partition>/audit.viz.mcap (people with their S_p circles, the robot's links, findings and deliveries as events).
    #[arg(long)]
    pub viz: bool,
    /// Replace an audit already there (a shard: recompute it even if up to date).
    #[arg(long)]
    pub force: bool,
    /// Audit shard I of K (I from 0): whole participants (a bare recording
    /// on its own), balanced by recording count; writes its partitions and
    /// shards/audit-shard-I-of-K.json. `coworker report DIR` merges the
    /// shards into audit-summary.json once all are done.
    #[arg(long, value_name = "I/K")]
    pub shard: Option<coworker::pipeline::shard::ShardSpec>,
    /// Read bag data files that lie outside the bag directory; refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Who the people are.
    #[command(flatten)]
    pub who: super::WorkerArgs,
}
