//! `export` flags.

use clap::Args;
use std::path::PathBuf;

/// `coworker export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Recordings (.mcap files or rosbag2 directories).
    #[arg(required = true)]
    pub recordings: Vec<PathBuf>,
    /// A message path to export, e.g. `/people.people[:].position` (repeat for more).
    #[arg(long = "path", required = true)]
    pub paths: Vec<String>,
    /// Person-id path relative to each element of a path's last `[:]` (`.id`, `.name`).
    #[arg(long)]
    pub person_id: Option<String>,
    /// Divide integer ids by this.
    #[arg(long)]
    pub person_id_divisor: Option<i64>,
    /// Output directory: <out>/<recording>/<path>.csv and .parquet.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace existing files.
    #[arg(long)]
    pub force: bool,
    /// Read bag data files that lie outside the bag directory; refused by default.
    #[arg(long)]
    pub allow_outside_paths: bool,
}
