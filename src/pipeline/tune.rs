//! `coworker tune`: tuning by requirement (the paper's Sec. VI-B-3): the
//! smallest w of a run's sweep whose irregular test trials all keep the
//! required minimum end-point distance, the waiting time that costs, and a
//! cell file with that w.

use super::report::{load, sweep};
use super::{Lines, Outcome};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// `tune`'s parameters.
#[derive(Debug, Clone)]
pub struct Tune {
    /// Run directory written by `run` (its w sweep is searched).
    pub run_dir: PathBuf,
    /// Required minimum end-point distance on every irregular trial, m
    /// (default: the cell's task.min_separation_m).
    pub require_min_distance: Option<f64>,
    /// Cell file to write with the chosen w.
    pub out: PathBuf,
    /// Replace an existing `out`.
    pub force: bool,
    /// Where the sweep table and the choice go.
    pub lines: Lines,
}

/// Chooses the smallest w of the run's sweep that keeps the required
/// distance and writes a cell file with it.
pub fn run(a: &Tune) -> Result<Outcome> {
    let run = load(&a.run_dir)?;
    let req = a
        .require_min_distance
        .unwrap_or(run.cell.params().task.min_separation_m);
    if !(req.is_finite() && req > 0.0) {
        bail!("--require-min-distance must be a distance > 0 m, got {req}");
    }
    // The run's own files and the cell it was run with are inputs.
    let source_cell = Some(PathBuf::from(&run.doc.cell.path)).filter(|p| !p.as_os_str().is_empty());
    let (run_cell, run_json) = (a.run_dir.join("cell.toml"), a.run_dir.join("run.json"));
    let mut inputs: Vec<&Path> = vec![&run_cell, &run_json];
    if let Some(c) = source_cell.as_deref() {
        inputs.push(c);
    }
    crate::io::atomic::refuse_inputs(&a.out, inputs)?;
    if a.out.exists() && !a.force {
        bail!(
            "{} already exists; pass --force to replace it",
            a.out.display()
        );
    }
    let points = sweep(&run);
    let ws: Vec<f64> = points.iter().map(|p| p.w).collect();
    a.lines
        .out("w  min_distance_irregular_m  mean_waiting_regular_s");
    let mut chosen = None;
    for p in &points {
        let dmin = p.min_dist.unwrap_or(f64::INFINITY);
        a.lines.out(&format!(
            "{}  {dmin:.4}  {}",
            p.w,
            p.mean_wait
                .map(|v| format!("{v:.3}"))
                .unwrap_or_else(|| "-".into())
        ));
        if chosen.is_none() && dmin >= req {
            chosen = Some((p.w, dmin, p.mean_wait));
        }
    }
    let Some((w, dmin, wait)) = chosen else {
        bail!(
            "no w of the run's sweep ({ws:?}) keeps every irregular trial >= {req} m from the worker; extend the sweep (coworker run --sweep)"
        );
    };
    let mut params = run.cell.params().clone();
    params.planner.w = w;
    params.clone().check().context("the tuned cell")?;
    let text = format!(
        "# Written by {} (coworker tune {}): the smallest w of the run's sweep whose irregular\n# test trials all keep >= {req} m (measured {dmin:.4} m); mean regular waiting {} s.\n{}",
        crate::WRITTEN_BY,
        a.run_dir.display(),
        wait.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into()),
        toml::to_string(&params)?
    );
    crate::io::atomic::write_file(&a.out, text.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    a.lines.out(&format!(
        "chosen w = {w}: irregular trials keep >= {dmin:.4} m (required {req} m); cell written to {}",
        a.out.display()
    ));
    Ok(Outcome::Ok)
}
