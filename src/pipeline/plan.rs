//! `coworker plan`: the open-loop receding-horizon planner replayed over
//! trials - a plan file and a solve-diagnostics file per trial.

use super::files::{
    write_json, Header, PlanSummary, PlanTrialRecord, PLAN_SUMMARY_FORMAT, PLAN_SUMMARY_SCHEMA,
};
use super::{Mode, ModelInputs, ModelRun, Outcome, Progress};
use crate::io::manifest::InputRef;
use crate::io::table::write_parquet;
use crate::plan::receding::Planner;
use crate::plan::replay::{replay, ReplayRun, ReplaySettings};
use crate::plan::solver::{Clock, Method, SolveOptions};
use crate::plan::Avoidance;
use anyhow::{bail, Context, Result};
use polars::prelude::Column;
use std::time::Instant;

/// Schema version of `coworker.plan` and `coworker.plan-solves` Parquet files.
const PLAN_SCHEMA: u32 = 1;

struct Wall(Instant);
impl Clock for Wall {
    fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

/// `plan`'s parameters.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The model, dataset and trials.
    pub run: ModelRun,
    /// Output directory: `<participant>/trial_NN.plan.parquet` and
    /// `.solves.parquet` per trial, plan-summary.json.
    pub out: std::path::PathBuf,
    /// How the worker's uncertainty enters the potential.
    pub avoidance: Avoidance,
    /// Override of the cell's w.
    pub w: Option<f64>,
    /// Solver.
    pub solver: Method,
    /// Iteration cap per solve.
    pub max_iterations: usize,
    /// Per-solve time budget, ms (results then depend on the machine).
    pub budget_ms: Option<f64>,
    /// Rollout mode of the worker prediction.
    pub mode: Mode,
    /// Interior potential points per link besides the elbow and end point.
    pub link_points: usize,
    /// Warm start only (no basin guard).
    pub no_basin_guard: bool,
    /// Write every N-th solve's trajectory to the plan file.
    pub table_stride: usize,
    /// Record wall time per solve in the solves file.
    pub timings: bool,
    /// Write every N-th solve's problem as JSON.
    pub dump_problems: Option<usize>,
    /// Replace existing plan files.
    pub force: bool,
}

/// Replays the open-loop planner over the selected trials.
pub fn run(a: &Plan, bar: Progress) -> Result<Outcome> {
    let inp = ModelInputs::load(&a.run)?;
    let avoidance = a.avoidance;
    let options = SolveOptions {
        method: a.solver,
        max_iterations: a.max_iterations,
        epsilon: inp.cell.params().planner.epsilon,
        ..SolveOptions::default()
    };
    if let Some(w) = a.w {
        if !(w.is_finite() && w >= 0.0) {
            bail!("--w must be finite and >= 0, got {w}");
        }
    }
    let mode = a.mode;
    let settings = ReplaySettings {
        table_stride: a.table_stride,
        budget_s: a.budget_ms.map(|ms| ms / 1e3),
        dump_every: a.dump_problems,
    };
    let clock = Wall(Instant::now());
    let timed = a.timings || a.budget_ms.is_some();
    let mut summary = Vec::new();
    let mut warned = false;
    for (i, t) in inp.trials.iter().enumerate() {
        let base = crate::io::untrusted::out_path(&a.out, &[&t.participant])?;
        let plan_path = base.join(format!("trial_{:02}.plan.parquet", t.index));
        let solves_path = base.join(format!("trial_{:02}.solves.parquet", t.index));
        for p in [&plan_path, &solves_path] {
            if p.exists() && !a.force {
                bail!("{} already exists; pass --force to replace it", p.display());
            }
        }
        let (track, w) = inp.track(&t.path)?;
        warned |= w;
        let mut planner = Planner::new(&inp.cell, avoidance, options, a.link_points);
        if let Some(w) = a.w {
            planner.set_w(w);
        }
        planner.set_basin_guard(!a.no_basin_guard);
        let mut f = super::forecaster(
            &inp.predictor,
            inp.model.calibration.as_ref(),
            mode,
            &inp.cell,
        )?;
        let r = replay(
            &inp.predictor,
            f.as_mut(),
            &track,
            &inp.cell,
            &mut planner,
            timed.then_some(&clock as &dyn Clock),
            &settings,
        )
        .with_context(|| format!("planning over {}", t.path))?;
        let prov = serde_json::json!({
            "command": "coworker plan",
            "model": InputRef::of(&a.run.model)?,
            "recording": InputRef { path: t.path.clone(), ..InputRef::of(&inp.root.join(&t.path))? },
            "participant": t.participant, "trial": t.index, "label": t.label,
            "avoidance": avoidance.name(), "solver": options.method.name(),
            "w": planner.cost_params().w, "rollout_mode": format!("{mode:?}"),
            "link_points": a.link_points, "basin_guard": !a.no_basin_guard, "max_iterations": a.max_iterations,
            "budget_ms": a.budget_ms, "planner": inp.cell.params().planner,
        })
        .to_string();
        write_parquet(
            &plan_path,
            plan_columns(&r),
            "coworker.plan",
            PLAN_SCHEMA,
            &prov,
        )?;
        write_parquet(
            &solves_path,
            solve_columns(&r, a.timings),
            "coworker.plan-solves",
            PLAN_SCHEMA,
            &prov,
        )?;
        if a.dump_problems.is_some() {
            for (k, (ts, spec)) in r.problems.iter().enumerate() {
                let p = base.join(format!("trial_{:02}.problem_{k:04}.json", t.index));
                let doc = serde_json::json!({"format": "coworker.plan-problem", "schema_version": 1, "written_by": crate::WRITTEN_BY, "t_s": ts, "problem": spec});
                crate::io::atomic::write_file(&p, serde_json::to_string(&doc)?.as_bytes())?;
            }
        }
        let s = &r.solves;
        let not_converged = s
            .termination
            .iter()
            .filter(|x| *x != "converged" && *x != "gradient")
            .count();
        warned |= not_converged > 0;
        let mut iters: Vec<u32> = s.iterations.clone();
        iters.sort_unstable();
        let mut walls: Vec<f64> = s.wall_s.iter().flatten().copied().collect();
        walls.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| {
            v.get(((v.len() as f64 - 1.0) * p).round() as usize)
                .copied()
        };
        let min_d = s
            .min_distance_m
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let row = PlanTrialRecord {
            participant: t.participant.clone(),
            trial: t.index,
            label: t.label,
            solves: s.t_s.len(),
            not_converged,
            iterations_median: iters.get(iters.len() / 2).copied(),
            iterations_max: iters.last().copied(),
            wall_ms_median: q(&walls, 0.5).map(|v| v * 1e3),
            wall_ms_p99: q(&walls, 0.99).map(|v| v * 1e3),
            min_planned_distance_m: min_d,
        };
        inp.lines.out(&format!(
            "{}/{:02} {:?}: {} solves, {} not converged, median {} iterations{}, planned end point >= {:.3} m from the predicted worker",
            t.participant,
            t.index,
            t.label,
            s.t_s.len(),
            not_converged,
            iters.get(iters.len() / 2).copied().unwrap_or(0),
            q(&walls, 0.5).map(|v| format!(", median {:.3} ms", v * 1e3)).unwrap_or_default(),
            min_d
        ));
        summary.push(row);
        bar.progress(i as u64 + 1, inp.trials.len() as u64, &t.path);
    }
    bar.finish();
    write_json(
        &a.out.join("plan-summary.json"),
        &PlanSummary {
            header: Header::new(PLAN_SUMMARY_FORMAT, PLAN_SUMMARY_SCHEMA),
            model: InputRef::of(&a.run.model)?,
            avoidance: avoidance.name().into(),
            solver: options.method.name().into(),
            trials: summary,
        },
    )?;
    Ok(Outcome::from_warned(warned))
}

fn plan_columns(r: &ReplayRun) -> Vec<Column> {
    let p = &r.plan;
    vec![
        Column::new("t_s".into(), &p.t_s),
        Column::new("step".into(), &p.step),
        Column::new("theta1_rad".into(), &p.theta1),
        Column::new("theta2_rad".into(), &p.theta2),
        Column::new("dtheta1_rad_s".into(), &p.dtheta1),
        Column::new("dtheta2_rad_s".into(), &p.dtheta2),
        Column::new("tau1_nm".into(), &p.tau1),
        Column::new("tau2_nm".into(), &p.tau2),
        Column::new("end_x_m".into(), &p.end_x),
        Column::new("end_y_m".into(), &p.end_y),
    ]
}

fn solve_columns(r: &ReplayRun, timings: bool) -> Vec<Column> {
    let s = &r.solves;
    let mut c = vec![
        Column::new("t_s".into(), &s.t_s),
        Column::new("task".into(), &s.task),
        Column::new("target_position".into(), &s.target_position),
        Column::new("target_x_m".into(), &s.target_x),
        Column::new("target_y_m".into(), &s.target_y),
        Column::new("t_a_steps".into(), &s.t_a_steps),
        Column::new("t_o_steps".into(), &s.t_o_steps),
        Column::new("warm".into(), &s.warm),
        Column::new("cold_won".into(), &s.cold_won),
        Column::new("iterations".into(), &s.iterations),
        Column::new("evaluations".into(), &s.evaluations),
        Column::new("termination".into(), &s.termination),
        Column::new("cost_initial".into(), &s.cost_initial),
        Column::new("cost_total".into(), &s.cost_total),
        Column::new("cost_terminal".into(), &s.cost_terminal),
        Column::new("cost_velocity".into(), &s.cost_velocity),
        Column::new("cost_acceleration".into(), &s.cost_acceleration),
        Column::new("cost_potential".into(), &s.cost_potential),
        Column::new("cost_joint_limit".into(), &s.cost_joint_limit),
        Column::new("gradient_l1".into(), &s.gradient_l1),
        Column::new("elbow_sign".into(), &s.elbow_sign),
        Column::new("end_error_m".into(), &s.end_error_m),
        Column::new("min_distance_m".into(), &s.min_distance_m),
    ];
    if timings {
        c.push(Column::new("wall_s".into(), &s.wall_s));
    }
    c
}
