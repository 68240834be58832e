//! Who the worker is in a recording and which part to read: flags shared by
//! every command that reads recordings (the worker flags override the
//! cell's `[sensor]` keys of their names).

use clap::Args;

/// `--worker`, `--person-id`, `--person-id-divisor`, `--person`, `--start`, `--end`.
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
    /// Read from this time: seconds from the recording's first message
    /// (`12.5`) or an RFC 3339 time (`2026-01-05T09:00:30Z`).
    #[arg(long)]
    pub start: Option<String>,
    /// Read up to this time, the same way.
    #[arg(long)]
    pub end: Option<String>,
}
