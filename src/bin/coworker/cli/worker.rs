//! Who the worker is in a recording: flags shared by every command that
//! reads recordings (each overrides the cell's `[sensor]` key of its name).

use clap::Args;

/// `--worker`, `--person-id`, `--person-id-divisor`, `--person`.
#[derive(Debug, Args, Clone, Default)]
pub struct WorkerArgs {
    /// The worker's position as a Foxglove message path, e.g.
    /// `/people.people[:].position` (sensor.worker; replaces the worker topic).
    #[arg(long)]
    pub worker: Option<String>,
    /// Person-id path relative to each element of the path's last `[:]`
    /// (`.id`, `.name`, `.track_id`): one track per person (sensor.person_id).
    #[arg(long)]
    pub person_id: Option<String>,
    /// Divide integer ids by this (skeleton markers with ids body*100 + joint: 100).
    #[arg(long)]
    pub person_id_divisor: Option<i64>,
    /// Which person is the worker: an id, or `auto` (most time at the
    /// working positions; the default).
    #[arg(long)]
    pub person: Option<String>,
}
