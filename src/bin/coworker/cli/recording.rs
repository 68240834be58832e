//! `inspect` and `synth` flags.

use clap::Args;
use std::path::PathBuf;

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
    /// Who the worker is.
    #[command(flatten)]
    pub who: super::WorkerArgs,
    /// Print the message paths to positions in this topic's type (and the
    /// person-id fields beside each), what `--worker` and `--person-id` take.
    #[arg(long, value_name = "TOPIC")]
    pub schema: Option<String>,
    /// List only these topics (comma-separated; `*` matches any characters).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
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
