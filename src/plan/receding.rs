//! The receding-horizon step (Sec. IV-A, Fig. 6): given the worker's
//! predicted Gaussians, the target (eq. 43), T_o (eq. 42 with the rules of
//! docs/model.md, reading 10) and the arm's current state, solve for the optimal
//! trajectory, warm-started from the previous solve shifted by one step.
//!
//! Warm start: the previous solution's joint accelerations move one step
//! earlier (a_k <- a_{k+1}); the freed last step and any steps added because
//! T_o grew get zero acceleration (coasting; repeating the last torque instead
//! spun the arm up over long horizons), and the torques follow by inverse
//! dynamics along the rollout from the current state. A cold start (the first solve, or after [`Planner::reset`]) is
//! u = 0, Alg. 3's initialisation.

use super::solver::{solve, Budget, SolveOptions, SolveStats, Workspace};
use super::{
    potential_points, Avoidance, CostParams, PlanError, Problem, ProblemSpec, WorkerGauss,
};
use crate::arm::{Arm, LinkPoint, State};
use crate::cell::Cell;
use crate::predict::gmr::Step;
use nalgebra::Vector2;

/// The basin guard's period in sensor steps in `simulate` and `run` (0.3 s
/// at 33 Hz): every 10 steps gives the main job's deliveries, distances and
/// findings within the solver's noise band of every 5 (docs/findings.md, "How
/// much of the count is the solver's noise") at 15 % fewer instructions.
pub const DEFAULT_GUARD_EVERY: usize = 10;

/// Decrement tolerance (relative to |J|) of the basin guard's candidate
/// solves before the winner is polished.
const GUARD_TOLERANCE: f64 = 1e-6;

/// A planner that keeps its buffers and its last solution between steps.
#[derive(Debug, Clone)]
pub struct Planner {
    arm: Arm,
    cost: CostParams,
    dt: f64,
    points: Vec<LinkPoint>,
    options: SolveOptions,
    mode: Avoidance,
    sigma_const: f64,
    worker: Vec<WorkerGauss>,
    ws: Workspace,
    /// Second workspace for the cold start of the basin guard.
    ws_cold: Workspace,
    /// Also solve from a cold start when warm-starting and keep the lower cost.
    basin_guard: bool,
    /// Run the guard's extra starts every this many steps (1: every step).
    guard_every: usize,
    steps: usize,
    warm: bool,
    max_steps: usize,
    last_q0: State,
    last_target: Vector2<f64>,
}

/// What one receding-horizon step returns besides the trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The solver's statistics.
    pub stats: SolveStats,
    /// Horizon T_o used, steps.
    pub t_o: usize,
    /// Whether the solve was warm-started.
    pub warm: bool,
    /// With the basin guard: the cold start won (a lower local optimum).
    pub cold_won: bool,
    /// With the basin guard: J of the start that lost.
    pub other_cost: Option<f64>,
}

/// Joint accelerations (Euler steps of `dt`, one per element of `a`) of a
/// cubic Hermite path from the state `q` to rest at `goal`: a seed that
/// reaches an inverse-kinematics solution of the target.
fn hermite_accelerations(q: &State, goal: &Vector2<f64>, dt: f64, a: &mut [Vector2<f64>]) {
    let n = a.len();
    if n == 0 {
        return;
    }
    let t = n as f64 * dt;
    let (p0, v0) = (Vector2::new(q[0], q[1]), Vector2::new(q[2], q[3]));
    // p(s) = h00 p0 + h10 T v0 + h01 goal (end speed 0); v(s) = p'(s) / T.
    let vel = |s: f64| {
        let (d00, d10, d01) = (
            6.0 * s * s - 6.0 * s,
            3.0 * s * s - 4.0 * s + 1.0,
            -6.0 * s * s + 6.0 * s,
        );
        (p0 * d00 + v0 * (t * d10) + goal * d01) / t
    };
    for (k, ak) in a.iter_mut().enumerate() {
        let (s0, s1) = (k as f64 / n as f64, (k + 1) as f64 / n as f64);
        *ak = (vel(s1) - vel(s0)) / dt;
    }
}

impl Planner {
    /// A planner for a checked cell, an avoidance mode and solver options.
    pub fn new(cell: &Cell, mode: Avoidance, options: SolveOptions, link_points: usize) -> Self {
        let arm = Arm::from_cell(cell);
        let mut cost = CostParams::from_cell(cell);
        if mode == Avoidance::None {
            cost.w = 0.0;
        }
        let t_p = cell.params().predictor.t_p_steps;
        Self {
            points: potential_points(&arm, link_points),
            arm,
            cost,
            dt: cell.dt_s(),
            options,
            mode,
            sigma_const: cell.params().planner.sigma_const_m,
            worker: Vec::with_capacity(t_p),
            ws: Workspace::new(t_p),
            ws_cold: Workspace::new(t_p),
            basin_guard: true,
            guard_every: 1,
            steps: 0,
            warm: false,
            max_steps: t_p,
            last_q0: State::zeros(),
            last_target: Vector2::zeros(),
        }
    }

    /// Overrides w (for sweeps); w = 0 disables avoidance.
    pub fn set_w(&mut self, w: f64) {
        self.cost.w = if self.mode == Avoidance::None { 0.0 } else { w };
    }

    /// Sets Sigma_const's std per axis, m (the constant-variance baseline;
    /// the cell's `planner.sigma_const_m` until set). The caller checks it
    /// is finite and > 0.
    pub fn set_sigma_const(&mut self, sigma_m: f64) {
        self.sigma_const = sigma_m;
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The cost weights in force.
    pub fn cost_params(&self) -> &CostParams {
        &self.cost
    }

    /// The avoidance mode.
    pub fn mode(&self) -> Avoidance {
        self.mode
    }

    /// Runs the basin guard's extra starts only every `n` steps (and on a new
    /// target, a non-converged warm solve or an active joint-limit hinge).
    pub fn set_guard_every(&mut self, n: usize) {
        self.guard_every = n.max(1);
    }

    /// The minimum-separation constraint (beyond the paper; off by default).
    pub fn set_separation(&mut self, sep: Option<super::Separation>) {
        self.cost.separation = sep;
    }

    /// The basin guard (default on): when warm-starting, also solve from a
    /// cold start and keep the lower local optimum. The problem is
    /// non-convex; on 33 problems from the shipped dataset the warm start
    /// alone reached IPOPT's best optimum within 1e-4 on 28, cold alone on
    /// 29, the better of the two on 32. It about doubles the solve time.
    pub fn set_basin_guard(&mut self, on: bool) {
        self.basin_guard = on;
    }

    /// Forgets the previous solution: the next solve starts cold.
    pub fn reset(&mut self) {
        self.warm = false;
    }

    /// Plans from `q` to `target` over `t_o` steps against `prediction`
    /// (element k-1 is the worker k steps ahead; at least `t_o` of them).
    pub fn step(
        &mut self,
        q: &State,
        target: &Vector2<f64>,
        t_o: usize,
        prediction: &[Step],
        budget: &dyn Budget,
    ) -> Result<StepReport, PlanError> {
        self.step_recording(q, target, t_o, prediction, budget, None)
    }

    /// [`Self::step`], also copying the initial guess into `guess`.
    pub fn step_recording(
        &mut self,
        q: &State,
        target: &Vector2<f64>,
        t_o: usize,
        prediction: &[Step],
        budget: &dyn Budget,
        guess: Option<&mut Vec<[f64; 2]>>,
    ) -> Result<StepReport, PlanError> {
        let t_o = t_o.min(self.max_steps.max(1));
        if prediction.len() < t_o {
            return Err(PlanError::ShortPrediction {
                steps: t_o,
                predictions: prediction.len(),
            });
        }
        self.worker.clear();
        for (k, s) in prediction.iter().take(t_o).enumerate() {
            let g = WorkerGauss::from_step(s, self.mode, self.sigma_const).ok_or_else(|| {
                PlanError::BadInput(format!(
                    "worker prediction {} steps ahead has no positive-definite covariance",
                    k + 1
                ))
            })?;
            self.worker.push(g);
        }
        let warm = self.warm && !self.ws.is_empty();
        if warm {
            // Shift in joint accelerations (what the Newton method works in),
            // pad with zero acceleration, and map back to torques along the
            // rollout from the current state.
            self.ws.shift_accelerations(t_o);
        } else {
            self.ws.resize(t_o);
            self.ws.u.iter_mut().for_each(|u| *u = Vector2::zeros());
        }
        let p = Problem {
            arm: &self.arm,
            cost: &self.cost,
            dt: self.dt,
            q0: *q,
            target: *target,
            worker: &self.worker,
            points: &self.points,
        };
        p.check(t_o)?;
        if warm {
            self.ws.torques_from_accelerations(&p);
        }
        let new_target = (self.last_target - *target).norm() > 1e-9;
        self.last_q0 = *q;
        self.last_target = *target;
        if let Some(g) = guess {
            g.clear();
            g.extend(self.ws.u.iter().map(|u| [u.x, u.y]));
        }
        let mut stats = solve(&p, &mut self.ws, &self.options, budget);
        let (mut cold_won, mut other_cost) = (false, None);
        self.steps += 1;
        // The guard's extra starts every `guard_every` steps, and whenever
        // the target changed, the warm solve did not converge or it leans on
        // a joint limit (where a local method can stay stuck).
        let guard_now = self.steps.is_multiple_of(self.guard_every.max(1))
            || new_target
            || !stats.termination.converged()
            || stats.cost.joint_limit > 0.0;
        if warm && self.basin_guard && guard_now && !budget.exhausted() {
            self.ws_cold.resize(t_o);
            self.ws_cold
                .u
                .iter_mut()
                .for_each(|u| *u = Vector2::zeros());
            // Candidates besides the warm start: the cold start (zero
            // acceleration) and a smooth joint-space path to each inverse-
            // kinematics solution of the target within the joint limits (the
            // problem is non-convex; the hinge on the joint limits alone can
            // leave a local method pushing into a hard stop).
            let ik = self.arm.ik_within_limits(target);
            for seed in [None]
                .into_iter()
                .chain(ik.as_slice().iter().copied().map(Some))
            {
                if budget.exhausted() {
                    break;
                }
                self.ws_cold.resize(t_o);
                match seed {
                    None => self
                        .ws_cold
                        .u
                        .iter_mut()
                        .for_each(|u| *u = Vector2::zeros()),
                    Some(goal) => {
                        hermite_accelerations(q, &goal, self.dt, self.ws_cold.accelerations_mut());
                        self.ws_cold.torques_from_accelerations(&p);
                    }
                }
                // A candidate is solved to a looser decrement first (its
                // optimum to ~1e-6 |J|); only one that then beats the best so
                // far is polished to the full tolerance and compared again.
                let loose = SolveOptions {
                    tolerance: self.options.tolerance.max(GUARD_TOLERANCE),
                    ..self.options
                };
                let mut cold = solve(&p, &mut self.ws_cold, &loose, budget);
                if cold.cost.total() < stats.cost.total() * (1.0 - 1e-6)
                    && loose.tolerance > self.options.tolerance
                {
                    let initial = cold.initial_cost;
                    let polished = solve(&p, &mut self.ws_cold, &self.options, budget);
                    cold = SolveStats {
                        initial_cost: initial,
                        iterations: cold.iterations + polished.iterations,
                        evaluations: cold.evaluations + polished.evaluations,
                        ..polished
                    };
                }
                // Only a clearly lower optimum replaces the best so far (continuity).
                if cold.cost.total() < stats.cost.total() * (1.0 - 1e-6) {
                    other_cost = Some(stats.cost.total());
                    std::mem::swap(&mut self.ws, &mut self.ws_cold);
                    stats = cold;
                    cold_won = true;
                } else if other_cost.is_none_or(|c| cold.cost.total() < c) {
                    other_cost = Some(cold.cost.total());
                }
            }
        }
        self.warm = stats.cost.total().is_finite();
        if !self.warm {
            self.ws.u.iter_mut().for_each(|u| *u = Vector2::zeros());
        }
        Ok(StepReport {
            stats,
            t_o,
            warm,
            cold_won,
            other_cost,
        })
    }

    /// The last solve's problem as a [`ProblemSpec`] (for the IPOPT reference).
    pub fn last_spec(&self) -> ProblemSpec {
        let p = Problem {
            arm: &self.arm,
            cost: &self.cost,
            dt: self.dt,
            q0: self.last_q0,
            target: self.last_target,
            worker: &self.worker,
            points: &self.points,
        };
        p.spec(self.worker.len())
    }

    /// The potential's points.
    pub fn points(&self) -> &[LinkPoint] {
        &self.points
    }

    /// States x_0..x_{T_o} of the last solve.
    pub fn states(&self) -> &[State] {
        &self.ws.x
    }

    /// Torques u_0..u_{T_o - 1} of the last solve.
    pub fn torques(&self) -> &[Vector2<f64>] {
        &self.ws.u
    }
}

#[cfg(test)]
mod tests {
    use super::super::solver::Unlimited;
    use super::*;
    use crate::cell::CellParams;
    use nalgebra::Matrix2;

    #[test]
    fn constant_variance_replaces_the_covariance_and_none_disables_the_potential() {
        let cell = CellParams::default().check().expect("cell");
        let pred: Vec<Step> = (0..70)
            .map(|k| Step {
                mean: Vector2::new(-0.8 + 0.03 * k as f64, 0.95),
                cov: Matrix2::identity() * 0.09,
            })
            .collect();
        let q = State::new(
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            0.0,
            0.0,
        );
        let target = Vector2::new(0.6, 0.45);
        let mut out = Vec::new();
        for mode in [
            Avoidance::Predicted,
            Avoidance::ConstantVariance,
            Avoidance::None,
        ] {
            let mut p = Planner::new(&cell, mode, SolveOptions::default(), 0);
            let r = p.step(&q, &target, 40, &pred, &Unlimited).expect("plan");
            out.push(r.stats.cost);
            assert!(!r.warm);
            let r2 = p
                .step(&p.states()[1].clone(), &target, 39, &pred[1..], &Unlimited)
                .expect("plan");
            assert!(r2.warm);
        }
        assert_eq!(out[2].potential, 0.0, "no avoidance");
        // Predicted sigma 0.3 m vs constant 0.1 m: the wider Gaussian costs more.
        assert!(out[0].potential > out[1].potential, "{:?}", out);
        // Too few predictions is an error, not a panic.
        let mut p = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
        assert!(p.step(&q, &target, 40, &pred[..10], &Unlimited).is_err());
    }

    #[test]
    fn separation_constraint_keeps_the_plan_away_where_the_soft_cost_does_not() {
        // A worker standing between the arm and the target; no potential (w = 0).
        let cell = crate::cell::CellParams::default().check().expect("cell");
        let worker = crate::predict::gmr::Step {
            mean: Vector2::new(0.55, 0.25),
            cov: nalgebra::Matrix2::identity() * 0.03f64.powi(2),
        };
        let pred = vec![worker; 40];
        let home = Arm::from_cell(&cell).home();
        let q = State::new(home.x, home.y, 0.0, 0.0);
        let target = Vector2::new(0.6, 0.45);
        let min_dist = |sep: Option<super::super::Separation>| {
            let mut p = Planner::new(&cell, Avoidance::None, SolveOptions::default(), 1);
            p.set_separation(sep);
            let r = p
                .step(&q, &target, 40, &pred, &crate::plan::solver::Unlimited)
                .expect("step");
            assert!(r.stats.cost.total().is_finite());
            let arm = *p.arm();
            p.states()
                .iter()
                .flat_map(|x| {
                    p.points().iter().map(move |lp| {
                        (arm.point(&Vector2::new(x[0], x[1]), *lp) - worker.mean).norm()
                    })
                })
                .fold(f64::INFINITY, f64::min)
        };
        let free = min_dist(None);
        let sep = super::super::Separation {
            distance_m: 0.3,
            weight: 1e5,
        };
        let kept = min_dist(Some(sep));
        assert!(
            free < 0.25,
            "without the constraint the plan passes close: {free}"
        );
        assert!(
            kept > 0.3 - 0.01,
            "with it every point keeps ~0.3 m: {kept}"
        );
    }
}
