//! The open-loop planner over a recorded trial (`coworker plan`): the
//! predictor runs online on the worker track and the planner re-solves at
//! every sensor step, the arm assumed to follow the previous plan exactly
//! (its next state is the plan's x_1). Pure: returns columns for the plan and
//! solve files.
//!
//! Which target (the robot's task of Sec. VI-A, open loop; `simulate` adds
//! the delivery state machine): while the worker is at a working position
//! with a delivery (Task i), the target is that task's eq. 43 target and
//! T_o is the floor (docs/model.md, reading 10); otherwise the target is the next
//! working position's target, with T_o = T_a (eq. 42; T_p when no arrival is
//! predicted). Where the next position has no delivery (the Goal), the arm
//! plans back to its home pose over T_p. Targets use the learned task means
//! plus the cell's offsets. At a tracking gap (a new track segment) the warm
//! start is dropped and no plan is made until the history refills.

use super::receding::Planner;
use super::solver::{Budget, Clock, Deadline, Unlimited};
use super::{PlanError, ProblemSpec};
use crate::arm::State;
use crate::cell::Cell;
use crate::predict::arrival::{delivery_target, optimisation_length};
use crate::predict::model::{Forecaster, Predictor};
use crate::predict::online::OnlinePredictor;
use crate::track::Resampled;

/// Replay settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplaySettings {
    /// Write every n-th solve's trajectory to the plan table (diagnostics: every solve).
    pub table_stride: usize,
    /// Per-solve time budget, s (needs a clock).
    pub budget_s: Option<f64>,
    /// Record every n-th solve's problem for peers.
    pub dump_every: Option<usize>,
}

impl Default for ReplaySettings {
    fn default() -> Self {
        Self {
            table_stride: 1,
            budget_s: None,
            dump_every: None,
        }
    }
}

/// The plan table: one row per (solve, horizon step 0..=T_o).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlanColumns {
    /// Solve time, s from the recording's first sample.
    pub t_s: Vec<f64>,
    /// Horizon step k (0 = the current state).
    pub step: Vec<u32>,
    /// theta1, rad.
    pub theta1: Vec<f64>,
    /// theta2, rad.
    pub theta2: Vec<f64>,
    /// dtheta1, rad/s.
    pub dtheta1: Vec<f64>,
    /// dtheta2, rad/s.
    pub dtheta2: Vec<f64>,
    /// tau1 applied over step k, N m (none at k = T_o).
    pub tau1: Vec<Option<f64>>,
    /// tau2, N m.
    pub tau2: Vec<Option<f64>>,
    /// End point x, m.
    pub end_x: Vec<f64>,
    /// End point y, m.
    pub end_y: Vec<f64>,
}

/// The per-solve diagnostics table.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SolveColumns {
    /// Solve time, s.
    pub t_s: Vec<f64>,
    /// Task estimated at the solve (eq. 3), working-position index.
    pub task: Vec<Option<u32>>,
    /// Working position whose target is planned to (None: home).
    pub target_position: Vec<Option<u32>>,
    /// Target x, m.
    pub target_x: Vec<f64>,
    /// Target y, m.
    pub target_y: Vec<f64>,
    /// Predicted arrival T_a at the next position, steps.
    pub t_a_steps: Vec<Option<u32>>,
    /// Optimisation length T_o, steps.
    pub t_o_steps: Vec<u32>,
    /// Warm-started.
    pub warm: Vec<bool>,
    /// The basin guard's cold start won.
    pub cold_won: Vec<bool>,
    /// Solver iterations.
    pub iterations: Vec<u32>,
    /// Cost evaluations.
    pub evaluations: Vec<u32>,
    /// Termination reason.
    pub termination: Vec<String>,
    /// J at the initial guess.
    pub cost_initial: Vec<f64>,
    /// J.
    pub cost_total: Vec<f64>,
    /// phi.
    pub cost_terminal: Vec<f64>,
    /// Speed hinges.
    pub cost_velocity: Vec<f64>,
    /// Acceleration hinges.
    pub cost_acceleration: Vec<f64>,
    /// Potential.
    pub cost_potential: Vec<f64>,
    /// Joint-position limit hinges.
    pub cost_joint_limit: Vec<f64>,
    /// sum |dJ/du|_1 at the solution.
    pub gradient_l1: Vec<f64>,
    /// Basin: sign of theta2 at the end of the plan (+1 elbow left, -1 right).
    pub elbow_sign: Vec<i32>,
    /// Distance of the planned end point at T_o from the target, m.
    pub end_error_m: Vec<f64>,
    /// Smallest distance over the horizon between the planned end point and the predicted worker mean, m.
    pub min_distance_m: Vec<f64>,
    /// Wall time of the solve, s (only with a clock).
    pub wall_s: Vec<Option<f64>>,
}

/// What a replay produced.
#[derive(Debug, Clone, Default)]
pub struct ReplayRun {
    /// Plan rows.
    pub plan: PlanColumns,
    /// One row per solve.
    pub solves: SolveColumns,
    /// Recorded problems (time, spec) when asked for.
    pub problems: Vec<(f64, ProblemSpec)>,
}

/// Replays `track`: predicts online with `f`, plans at every step with `planner`.
pub fn replay(
    predictor: &Predictor,
    f: &mut dyn Forecaster,
    track: &Resampled,
    cell: &Cell,
    planner: &mut Planner,
    clock: Option<&dyn Clock>,
    settings: &ReplaySettings,
) -> Result<ReplayRun, PlanError> {
    let params = cell.params();
    let (t_p, floor) = (params.predictor.t_p_steps, params.planner.t_o_floor_steps);
    let arm = *planner.arm();
    let home = arm.home();
    let home_end = arm.end_point(&home);
    let mut q = State::new(home.x, home.y, 0.0, 0.0);
    let mut op = OnlinePredictor::new(cell, f.history_len());
    let mut run = ReplayRun::default();
    let mut guess = Vec::with_capacity(t_p);
    let mut solves = 0usize;
    for seg in &track.segments {
        planner.reset();
        let p = &seg.points;
        for t in 0..p.len() {
            let t_s = seg.t0_s + t as f64 * track.dt_s;
            let task = op.observe(predictor, p, t);
            if !op.forecast(predictor, f, p, t) {
                continue;
            }
            let with_delivery = |i: usize| cell.positions()[i].delivery_offset.is_some();
            let (target_pos, at_task) = match task {
                Some(i) if with_delivery(i) => (Some(i), true),
                _ => (op.next_position().filter(|&n| with_delivery(n)), false),
            };
            let (target, t_o) = match target_pos {
                Some(i) => {
                    let tgt = delivery_target(&predictor.working, cell, i).unwrap_or(home_end);
                    let arrival = if at_task { None } else { op.arrival() };
                    (tgt, optimisation_length(arrival, at_task, floor, t_p))
                }
                None => (home_end, t_p),
            };
            let start = clock.map(|c| c.now_s());
            let deadline = match (clock, start, settings.budget_s) {
                (Some(c), Some(s0), Some(b)) => Some(Deadline {
                    clock: c,
                    until_s: s0 + b,
                }),
                _ => None,
            };
            let budget: &dyn Budget = match &deadline {
                Some(d) => d,
                None => &Unlimited,
            };
            let record = settings
                .dump_every
                .is_some_and(|n| solves.is_multiple_of(n.max(1)));
            let rep = planner
                .step_recording(
                    &q,
                    &target,
                    t_o,
                    op.rollout(),
                    budget,
                    record.then_some(&mut guess),
                )
                .map_err(|e| PlanError::BadInput(format!("at t = {t_s:.3} s: {e}")))?;
            let wall = match (clock, start) {
                (Some(c), Some(s0)) => Some(c.now_s() - s0),
                _ => None,
            };
            if record {
                let mut spec = planner.last_spec();
                spec.guess = Some(guess.clone());
                run.problems.push((t_s, spec));
            }
            let xs = planner.states();
            let us = planner.torques();
            let s = &rep.stats;
            let c = &mut run.solves;
            c.t_s.push(t_s);
            c.task.push(task.map(|i| i as u32));
            c.target_position.push(target_pos.map(|i| i as u32));
            c.target_x.push(target.x);
            c.target_y.push(target.y);
            c.t_a_steps.push(op.arrival().map(|k| k as u32));
            c.t_o_steps.push(rep.t_o as u32);
            c.warm.push(rep.warm);
            c.cold_won.push(rep.cold_won);
            c.iterations.push(s.iterations as u32);
            c.evaluations.push(s.evaluations as u32);
            c.termination.push(s.termination.name().to_string());
            c.cost_initial.push(s.initial_cost);
            c.cost_total.push(s.cost.total());
            c.cost_terminal.push(s.cost.terminal);
            c.cost_velocity.push(s.cost.velocity);
            c.cost_acceleration.push(s.cost.acceleration);
            c.cost_potential.push(s.cost.potential);
            c.cost_joint_limit.push(s.cost.joint_limit);
            c.gradient_l1.push(s.gradient_l1);
            let last = xs[xs.len() - 1];
            c.elbow_sign.push(if last[1] >= 0.0 { 1 } else { -1 });
            c.end_error_m
                .push((arm.end_point_at(&last) - target).norm());
            let min_d = xs
                .iter()
                .skip(1)
                .zip(op.rollout())
                .map(|(x, w)| (arm.end_point_at(x) - w.mean).norm())
                .fold(f64::INFINITY, f64::min);
            c.min_distance_m.push(min_d);
            c.wall_s.push(wall);
            if solves.is_multiple_of(settings.table_stride.max(1)) {
                let pc = &mut run.plan;
                for (k, x) in xs.iter().enumerate() {
                    let e = arm.end_point_at(x);
                    pc.t_s.push(t_s);
                    pc.step.push(k as u32);
                    pc.theta1.push(x[0]);
                    pc.theta2.push(x[1]);
                    pc.dtheta1.push(x[2]);
                    pc.dtheta2.push(x[3]);
                    pc.tau1.push(us.get(k).map(|u| u.x));
                    pc.tau2.push(us.get(k).map(|u| u.y));
                    pc.end_x.push(e.x);
                    pc.end_y.push(e.y);
                }
            }
            solves += 1;
            // Open loop: the arm follows the plan for one step.
            q = xs[1];
        }
    }
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::super::solver::SolveOptions;
    use super::super::Avoidance;
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn replay_plans_towards_task_1_and_arrives() {
        let (cell, tr, pred, mut f) = crate::predict::online::walk_fixture(40);
        let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
        let run = replay(
            &pred,
            &mut f,
            &tr,
            &cell,
            &mut planner,
            None,
            &ReplaySettings::default(),
        )
        .expect("replay");
        let s = &run.solves;
        let n = s.t_s.len();
        assert!(n > 100, "{n} solves");
        assert!(
            s.termination
                .iter()
                .all(|t| t == "converged" || t == "gradient"),
            "{:?}",
            s.termination
        );
        // Every solve targets Task 1 (index 1): walking towards it, then at it.
        assert!(s.target_position.iter().all(|p| *p == Some(1)));
        // At the end the worker stands at Task 1: T_o is the floor and the arm is
        // near the target (the potential keeps it a little off, eq. 29 is soft).
        assert_eq!(
            s.t_o_steps[n - 1],
            cell.params().planner.t_o_floor_steps as u32
        );
        let last_t = s.t_s[n - 1];
        let rows: Vec<usize> = (0..run.plan.t_s.len())
            .filter(|&i| run.plan.t_s[i] == last_t)
            .collect();
        let e = Vector2::new(run.plan.end_x[rows[0]], run.plan.end_y[rows[0]]);
        let tgt = Vector2::new(s.target_x[n - 1], s.target_y[n - 1]);
        assert!((e - tgt).norm() < 0.15, "end {e} target {tgt}");
        // The plan table has T_o + 1 rows per solve; torques are absent on the last.
        let per: usize = s.t_o_steps.iter().map(|&t| t as usize + 1).sum();
        assert_eq!(run.plan.t_s.len(), per);
        assert!(run.plan.tau1[rows[rows.len() - 1]].is_none());
        assert!(run.problems.is_empty());
    }
}
