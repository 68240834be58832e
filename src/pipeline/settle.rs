//! `coworker settle`: the paper's Fig. 10 setting as a controlled scenario
//! (`sim::settle`): where the arm settles beside a standing worker, per
//! target offset, w and worker standard deviation; a CSV and a short table.

use super::{load_cell, Lines, Outcome};
use crate::sim::settle::{sweep, SweepAxes};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

/// `settle`'s parameters.
#[derive(Debug, Clone)]
pub struct Settle {
    /// Cell file (None: the built-in defaults).
    pub cell: Option<PathBuf>,
    /// Working position the worker stands at, by name (None: the cell's
    /// first position with a delivery offset).
    pub position: Option<String>,
    /// Walk-in lengths, m (0: standing from the start).
    pub walks_m: Vec<f64>,
    /// Target distances from the worker, m.
    pub offsets_m: Vec<f64>,
    /// Weights of the potential.
    pub ws: Vec<f64>,
    /// Worker standard deviations, m (None: the ridge's, as the predictor
    /// gives a standing worker, and the cell's Sigma_const).
    pub sigmas_m: Option<Vec<f64>>,
    /// Simulated time per case, s.
    pub duration_s: f64,
    /// CSV to write.
    pub out: PathBuf,
    /// Replace an existing `out`.
    pub force: bool,
    /// Where the table goes.
    pub lines: Lines,
}

/// Runs the sweep and writes `out` (columns in docs/formats.md).
pub fn run(a: &Settle) -> Result<Outcome> {
    let cell = load_cell(a.cell.as_deref())?;
    if a.out.exists() && !a.force {
        bail!(
            "{} already exists; pass --force to replace it",
            a.out.display()
        );
    }
    if let Some(c) = a.cell.as_deref() {
        crate::io::atomic::refuse_inputs(&a.out, [c])?;
    }
    let positions = cell.positions();
    let position = match &a.position {
        Some(n) => positions
            .iter()
            .position(|p| &p.name == n)
            .with_context(|| {
                let names: Vec<&str> = positions.iter().map(|p| p.name.as_str()).collect();
                format!("--position {n:?}: the cell has {}", names.join(", "))
            })?,
        None => positions
            .iter()
            .position(|p| p.delivery_offset.is_some())
            .context("the cell delivers to no working position")?,
    };
    let p = cell.params();
    let sigmas = a
        .sigmas_m
        .clone()
        .unwrap_or_else(|| vec![p.predictor.ridge_m2.sqrt(), p.planner.sigma_const_m]);
    if a.offsets_m.is_empty() || a.ws.is_empty() || sigmas.is_empty() || a.walks_m.is_empty() {
        bail!("--walk, --offsets, --w and --sigma each need at least one value");
    }
    let axes = SweepAxes {
        walks_m: a.walks_m.clone(),
        sigmas_m: sigmas,
        offsets_m: a.offsets_m.clone(),
        ws: a.ws.clone(),
    };
    let rows = sweep(&cell, position, &axes, a.duration_s)?;
    let f = |v: f64| format!("{v:.4}");
    let csv: Vec<Vec<String>> = rows
        .iter()
        .map(|s| {
            vec![
                positions[position].name.clone(),
                f(s.case.walk_m),
                f(s.case.sigma_m),
                f(s.case.offset_m),
                format!("{}", s.case.w),
                f(s.end_worker_m),
                f(s.end_target_m),
                f(s.end_speed_m_s),
                s.delivered_s.map(|t| format!("{t:.3}")).unwrap_or_default(),
                f(s.min_end_worker_m),
                format!("{:.3}", s.arrived_s),
                s.waiting_s.map(|t| format!("{t:.3}")).unwrap_or_default(),
            ]
        })
        .collect();
    crate::io::table::write_csv(
        &a.out,
        &[
            "position",
            "walk_m",
            "sigma_m",
            "offset_m",
            "w",
            "settled_end_worker_m",
            "settled_end_target_m",
            "end_speed_m_s",
            "delivered_s",
            "min_end_worker_m",
            "arrived_s",
            "waiting_s",
        ],
        &csv,
    )?;
    a.lines.out(&format!(
        "worker at {} (walking in at 1 m/s, then standing); arm from home; T_o the remaining walk, then its floor ({} steps); {} s after the arrival per case; tolerance {} m",
        positions[position].name, p.planner.t_o_floor_steps, a.duration_s, p.task.target_tolerance_m
    ));
    a.lines.out(
        "walk_m  sigma_m  offset_m  w  settled_end_worker_m  settled_end_target_m  waiting_s  min_end_worker_m",
    );
    for s in &rows {
        a.lines.out(&format!(
            "{:.2}  {:.3}  {:.2}  {}  {:.3}  {:.3}  {}  {:.3}",
            s.case.walk_m,
            s.case.sigma_m,
            s.case.offset_m,
            s.case.w,
            s.end_worker_m,
            s.end_target_m,
            s.waiting_s.map_or("-".into(), |t| format!("{t:.2}")),
            s.min_end_worker_m
        ));
    }
    a.lines.out(&format!("written: {}", a.out.display()));
    Ok(Outcome::Ok)
}
