//! `coworker settle`: the paper's Fig. 10 setting as a controlled scenario
//! (`sim::settle`): where the arm settles beside a standing worker, per
//! target offset, w and worker standard deviation; a CSV and a short table.

use super::{load_cell, Lines, Outcome};
use crate::sim::settle::sweep;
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
    if a.offsets_m.is_empty() || a.ws.is_empty() || sigmas.is_empty() {
        bail!("--offsets, --w and --sigma each need at least one value");
    }
    let rows = sweep(&cell, position, &a.offsets_m, &a.ws, &sigmas, a.duration_s)?;
    let f = |v: f64| format!("{v:.4}");
    let csv: Vec<Vec<String>> = rows
        .iter()
        .map(|s| {
            vec![
                positions[position].name.clone(),
                f(s.case.sigma_m),
                f(s.case.offset_m),
                format!("{}", s.case.w),
                f(s.end_worker_m),
                f(s.end_target_m),
                f(s.end_speed_m_s),
                s.delivered_s.map(|t| format!("{t:.3}")).unwrap_or_default(),
                f(s.min_end_worker_m),
            ]
        })
        .collect();
    crate::io::table::write_csv(
        &a.out,
        &[
            "position",
            "sigma_m",
            "offset_m",
            "w",
            "settled_end_worker_m",
            "settled_end_target_m",
            "end_speed_m_s",
            "delivered_s",
            "min_end_worker_m",
        ],
        &csv,
    )?;
    a.lines.out(&format!(
        "worker standing at {}; arm from home; T_o at its floor ({} steps); {} s per case; tolerance {} m",
        positions[position].name, p.planner.t_o_floor_steps, a.duration_s, p.task.target_tolerance_m
    ));
    a.lines
        .out("sigma_m  offset_m  w  settled_end_worker_m  settled_end_target_m  delivered_s");
    for s in &rows {
        a.lines.out(&format!(
            "{:.3}  {:.2}  {}  {:.3}  {:.3}  {}",
            s.case.sigma_m,
            s.case.offset_m,
            s.case.w,
            s.end_worker_m,
            s.end_target_m,
            s.delivered_s.map_or("-".into(), |t| format!("{t:.2}"))
        ));
    }
    a.lines.out(&format!("written: {}", a.out.display()));
    Ok(Outcome::Ok)
}
