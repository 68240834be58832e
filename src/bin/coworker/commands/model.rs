//! `predict`, `plan` and `simulate`: a model snapshot over a dataset's trials.

use crate::cli::{PlanArgs, PredictArgs, SimulateArgs, SolverArg};
use crate::progress::Bar;
use anyhow::Result;
use coworker::pipeline::{plan::Plan, predict::Predict, simulate::Simulate, Outcome};
use coworker::plan::solver::Method;

pub fn predict(a: PredictArgs) -> Result<Outcome> {
    coworker::pipeline::predict::run(&Predict {
        run: a.run.into(),
        out: a.out,
        mode: a.mode.into(),
        table_stride: a.table_stride,
    })
}

pub fn plan(a: PlanArgs) -> Result<Outcome> {
    let p = Plan {
        run: a.run.into(),
        out: a.out,
        avoidance: a.avoidance.into(),
        w: a.w,
        solver: match a.solver {
            SolverArg::Newton => Method::Newton,
            SolverArg::SteepestDescent => Method::SteepestDescent,
        },
        max_iterations: a.max_iterations,
        budget_ms: a.budget_ms,
        mode: a.mode.into(),
        link_points: a.link_points,
        no_basin_guard: a.no_basin_guard,
        table_stride: a.table_stride,
        timings: a.timings,
        dump_problems: a.dump_problems,
        force: a.force,
    };
    coworker::pipeline::plan::run(&p, &Bar::new("plan"))
}

pub fn simulate(a: SimulateArgs) -> Result<Outcome> {
    let p = Simulate {
        run: a.run.into(),
        out: a.out,
        avoidance: a.avoidance.into_iter().map(Into::into).collect(),
        w: a.w,
        mode: a.mode.into(),
        link_points: a.link_points,
        no_basin_guard: a.no_basin_guard,
        decimate: a.decimate,
        safe_stop: a.safe_stop,
        viz: a.viz,
        record_hz: a.record_hz,
        learn_online: a.learn_online,
        guard_every: a.guard_every,
        timings: a.timings,
        separation_m: a.separation_m,
        sigma_const_m: a.sigma_const_m,
        force: a.force,
    };
    coworker::pipeline::simulate::run(&p, &Bar::new("simulate"))
}
