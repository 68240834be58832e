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
    /// Output directory: series/ and findings/ (hive partitions), audit-summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an audit already there.
    #[arg(long)]
    pub force: bool,
    /// Read bag data files that lie outside the bag directory; refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Who the people are.
    #[command(flatten)]
    pub who: super::WorkerArgs,
}
