//! Solvers for [`Problem`]: the paper's fixed-step steepest descent (Alg. 3,
//! the reference) and a Riccati-structured semi-smooth Newton method (the
//! default).
//!
//! Every solve ends with a [`Termination`] saying which stop rule fired
//! (docs/model.md, reading 5). Time budgets come in through [`Budget`] so this module
//! never reads a clock itself.
//!
//! # The Newton method
//!
//! It works in joint accelerations a_k instead of torques: a_k = M^-1 (u_k -
//! C(x_k)) is a bijection with u_k at each state, so the optimum over a is the
//! optimum over u, but in a the Euler dynamics are linear (x_{k+1} = A x_k +
//! B a_k, a double integrator), the acceleration penalty is a hinge on the
//! decision variable itself, the speed penalty a hinge on a linear function of
//! it, and M^-1 no longer conditions the problem. Only the potential and phi
//! are nonlinear, through the kinematics.
//!
//! Each outer iteration builds a model of J around the current a: the
//! potential and phi by their exact second-order expansions (indefinite in
//! general), the hinges (speed, acceleration, joint position) *exactly*
//! (they are piecewise quadratic in a). The
//! model is minimised by an inner semi-smooth Newton loop: fix every hinge's
//! side (below, inside, above its limit), solve the resulting LQ problem by a
//! Riccati recursion (regularised by mu I on Q_aa, Levenberg-Marquardt
//! style), move each hinge to the side the solution lands on, repeat until no
//! side changes. The step is then taken along the straight line a + alpha
//! delta (the states follow exactly, the dynamics being linear) with an
//! Armijo backtracking search on the true J. Why the hinges exactly: the cost
//! has no control term, so a Gauss-Newton model that only sees the hinges
//! active at the current iterate proposes deadbeat steps far past the limits
//! and the line search cuts them to nothing.
//!
//! It stops when the directional derivative along the step (the Newton
//! decrement, about twice the gap to the local optimum) falls below
//! `tolerance` |J| (Converged), when near the optimum (decrement below
//! 1e-5 |J|) Alg. 3's rule holds on the torque gradient, sum_k |dJ/du_k|_1 <
//! epsilon (Gradient), at the iteration cap, on the budget, or when no step
//! decreases J (Stalled). One outer iteration costs one evaluation of
//! the potential's derivatives, one to a few Riccati passes and one to a few
//! cost evaluations, all O(N) with fixed-size 2 x 2 and 4 x 4 matrices;
//! nothing is allocated after the [`Workspace`] has been sized.

use super::{CostParts, Problem};
use crate::arm::{State, Trig};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// Tells a solver when to stop for time (the caller owns the clock).
pub trait Budget {
    /// True once the time is up.
    fn exhausted(&self) -> bool;
}

/// A monotonic clock, seconds (the caller's: `std::time::Instant` in the binary).
pub trait Clock {
    /// Seconds since an arbitrary origin.
    fn now_s(&self) -> f64;
}

/// A budget that runs out at a time on a [`Clock`].
pub struct Deadline<'a> {
    /// The clock.
    pub clock: &'a dyn Clock,
    /// When the budget is exhausted, on the clock's scale.
    pub until_s: f64,
}

impl Budget for Deadline<'_> {
    fn exhausted(&self) -> bool {
        self.clock.now_s() >= self.until_s
    }
}

/// No time limit.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unlimited;

impl Budget for Unlimited {
    fn exhausted(&self) -> bool {
        false
    }
}

/// Which stop rule ended a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// sum_k |dJ/du_k|_1 < epsilon (Alg. 3's rule).
    Gradient,
    /// Newton: decrement below tolerance * |J| (at a local optimum).
    Converged,
    /// Relative cost decrease of one iteration below the tolerance (steepest descent).
    RelativeDecrease,
    /// The iteration cap.
    IterationCap,
    /// The caller's time budget.
    TimeBudget,
    /// No step along the search direction decreases the cost (numerically at the optimum).
    Stalled,
}

impl Termination {
    /// Whether the solve ended at a (local) optimum by one of the convergence rules.
    pub fn converged(self) -> bool {
        matches!(self, Termination::Gradient | Termination::Converged)
    }

    /// Name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Termination::Gradient => "gradient",
            Termination::Converged => "converged",
            Termination::RelativeDecrease => "relative_decrease",
            Termination::IterationCap => "iteration_cap",
            Termination::TimeBudget => "time_budget",
            Termination::Stalled => "stalled",
        }
    }
}

/// Which solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The Riccati-structured semi-smooth Newton method (default).
    Newton,
    /// The paper's fixed-step steepest descent (Alg. 3).
    SteepestDescent,
}

impl Method {
    /// Name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Newton => "newton",
            Method::SteepestDescent => "steepest-descent",
        }
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveOptions {
    /// Which method.
    pub method: Method,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Alg. 3's gradient rule: stop when sum_k |dJ/du_k|_1 < epsilon.
    pub epsilon: f64,
    /// Newton: stop when the decrement < tolerance * |J|; steepest
    /// descent: stop when one step's relative decrease < tolerance.
    pub tolerance: f64,
    /// Steepest descent step c of eq. 40, (N m)^2 per unit cost; halved
    /// whenever a step would increase the cost.
    pub step: f64,
    /// Newton: evaluate the adjoint torque gradient at the returned controls
    /// for [`SolveStats::gradient_l1`] (one more backward pass with the
    /// dynamics' derivatives, about a tenth of a closed-loop step). Off, the
    /// field is NaN and the solution is unchanged; the closed loop, which
    /// never reads it, turns it off.
    #[serde(default = "yes")]
    pub final_gradient: bool,
}

fn yes() -> bool {
    true
}

impl SolveOptions {
    /// The defaults for the closed loop: no final gradient (nothing in the
    /// loop reads it) and the Newton decrement to 1e-6 |J| (the basin
    /// guard's first pass already stopped there), otherwise
    /// [`SolveOptions::default`]. A re-plan every sensor period starts from
    /// the last plan, so digits beyond 1e-6 |J| (sub-millimetre changes of
    /// a plan the 1 kHz loop follows only for one period, against a tracker
    /// noise of 1 cm) are recomputed 30 ms later anyway; they cost 17 % of
    /// the closed loop's instructions. The main job's figures moved within
    /// the band that any perturbation of the solver moves them
    /// (docs/findings.md, "How much of the count is the solver's noise").
    pub fn closed_loop() -> Self {
        Self {
            final_gradient: false,
            tolerance: 1e-6,
            ..Self::default()
        }
    }
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            method: Method::Newton,
            max_iterations: 100,
            epsilon: 1e-3,
            tolerance: 1e-9,
            step: 1e-3,
            final_gradient: true,
        }
    }
}

/// The result of one solve; the trajectory lives in the [`Workspace`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    /// J by part at the returned controls.
    pub cost: CostParts,
    /// J at the initial guess.
    pub initial_cost: f64,
    /// Iterations taken.
    pub iterations: usize,
    /// Cost evaluations (rollouts) taken.
    pub evaluations: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// sum_k |dJ/du_k|_1 at the returned controls (NaN from Newton when
    /// [`SolveOptions::final_gradient`] is off).
    pub gradient_l1: f64,
}

/// Buffers sized for the longest horizon; reused across solves.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// Controls u_0..u_{N-1} (input: initial guess; output: solution).
    pub u: Vec<Vector2<f64>>,
    /// States x_0..x_N of the solution.
    pub x: Vec<State>,
    u_new: Vec<Vector2<f64>>,
    x_new: Vec<State>,
    a: Vec<Vector2<f64>>,
    a_new: Vec<Vector2<f64>>,
    g: Vec<Vector2<f64>>,
    da: Vec<Vector2<f64>>,
    dx: Vec<State>,
    kff: Vec<Vector2<f64>>,
    kfb: Vec<Matrix2x4<f64>>,
    sx: Vec<Vector4<f64>>,
    sxx: Vec<Matrix4<f64>>,
    /// Hinge sides (-1, 0, 1) of the accelerations a_k and speeds at x_k.
    side_a: Vec<[i8; 2]>,
    side_v: Vec<[i8; 2]>,
    /// Sides of the joint-position limits at x_k.
    side_p: Vec<[i8; 2]>,
    /// The sides (a, v, p) before each LQ solve of one Newton iteration's
    /// inner loop, one after the other, for its cycle check.
    side_hist: Vec<[i8; 2]>,
    /// The trigonometry of x_k (and of x_new): the line search's cost
    /// evaluation of the accepted step leaves it for the next derivatives.
    trig: Vec<Trig>,
    trig_new: Vec<Trig>,
}

impl Workspace {
    /// Buffers for horizons up to `capacity` steps.
    pub fn new(capacity: usize) -> Self {
        Self {
            u: Vec::with_capacity(capacity),
            x: Vec::with_capacity(capacity + 1),
            u_new: Vec::with_capacity(capacity),
            x_new: Vec::with_capacity(capacity + 1),
            a: Vec::with_capacity(capacity),
            a_new: Vec::with_capacity(capacity),
            g: Vec::with_capacity(capacity),
            da: Vec::with_capacity(capacity),
            dx: Vec::with_capacity(capacity + 1),
            kff: Vec::with_capacity(capacity),
            kfb: Vec::with_capacity(capacity),
            sx: Vec::with_capacity(capacity + 1),
            sxx: Vec::with_capacity(capacity + 1),
            side_a: Vec::with_capacity(capacity),
            side_v: Vec::with_capacity(capacity + 1),
            side_p: Vec::with_capacity(capacity + 1),
            side_hist: Vec::with_capacity(INNER_SOLVES * (3 * capacity + 2)),
            trig: Vec::with_capacity(capacity + 1),
            trig_new: Vec::with_capacity(capacity + 1),
        }
    }

    /// Sets the horizon to `n`, keeping `u[..n]` and padding with zeros.
    pub fn resize(&mut self, n: usize) {
        self.u.resize(n, Vector2::zeros());
        self.x.resize(n + 1, State::zeros());
        self.u_new.resize(n, Vector2::zeros());
        self.x_new.resize(n + 1, State::zeros());
        self.a.resize(n, Vector2::zeros());
        self.a_new.resize(n, Vector2::zeros());
        self.g.resize(n, Vector2::zeros());
        self.da.resize(n, Vector2::zeros());
        self.dx.resize(n + 1, State::zeros());
        self.kff.resize(n, Vector2::zeros());
        self.kfb.resize(n, Matrix2x4::zeros());
        self.sx.resize(n + 1, Vector4::zeros());
        self.sxx.resize(n + 1, Matrix4::zeros());
        self.side_a.resize(n, [0; 2]);
        self.side_v.resize(n + 1, [0; 2]);
        self.side_p.resize(n + 1, [0; 2]);
        self.trig.resize(n + 1, Trig::default());
        self.trig_new.resize(n + 1, Trig::default());
    }

    /// Warm start for the next receding-horizon step: the accelerations of the
    /// last solution shifted one step earlier, zero-padded to `n` steps.
    /// Call [`Self::torques_from_accelerations`] once the new problem is known.
    pub fn shift_accelerations(&mut self, n: usize) {
        if !self.a.is_empty() {
            self.a.rotate_left(1);
            let last = self.a.len() - 1;
            self.a[last] = Vector2::zeros();
        }
        let old = self.a.len();
        self.resize(n);
        for a in self.a.iter_mut().skip(old) {
            *a = Vector2::zeros();
        }
    }

    /// The joint accelerations of the guess (set them, then call
    /// [`Self::torques_from_accelerations`]).
    pub fn accelerations_mut(&mut self) -> &mut [Vector2<f64>] {
        &mut self.a
    }

    /// Sets `u` to the torques that realise `a` from the problem's q0.
    pub fn torques_from_accelerations(&mut self, p: &Problem) {
        p.rollout_acc(&self.a, &mut self.x);
        for k in 0..self.a.len() {
            self.u[k] = p.arm.inverse_dynamics(&self.x[k], &self.a[k]);
        }
    }

    /// Current horizon.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// True for a zero horizon.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }
}

fn l1(g: &[Vector2<f64>]) -> f64 {
    g.iter().map(|v| v.x.abs() + v.y.abs()).sum()
}

/// Solves `p` over the horizon `ws.len()` from the initial guess in `ws.u`.
pub fn solve(p: &Problem, ws: &mut Workspace, o: &SolveOptions, budget: &dyn Budget) -> SolveStats {
    match o.method {
        Method::Newton => newton(p, ws, o, budget),
        Method::SteepestDescent => steepest_descent(p, ws, o, budget),
    }
}

/// Alg. 3 with a fixed step: u <- u - c dJ/du (the sign of eq. 40 corrected),
/// the step halved only when it would increase J.
pub fn steepest_descent(
    p: &Problem,
    ws: &mut Workspace,
    o: &SolveOptions,
    budget: &dyn Budget,
) -> SolveStats {
    let n = ws.len();
    p.rollout(&ws.u, &mut ws.x);
    let mut parts = p.gradient(&ws.u, &ws.x, &mut ws.g);
    let initial = parts.total();
    let mut j = initial;
    let mut c = o.step;
    let mut evaluations = 1;
    let mut it = 0;
    let termination = loop {
        if l1(&ws.g) < o.epsilon {
            break Termination::Gradient;
        }
        if it >= o.max_iterations {
            break Termination::IterationCap;
        }
        if budget.exhausted() {
            break Termination::TimeBudget;
        }
        it += 1;
        let mut accepted = None;
        for _ in 0..40 {
            for k in 0..n {
                ws.u_new[k] = ws.u[k] - c * ws.g[k];
            }
            let cand = p.cost(&ws.u_new, &mut ws.x_new);
            evaluations += 1;
            if cand.total() <= j {
                accepted = Some(cand);
                break;
            }
            c *= 0.5;
        }
        let Some(cand) = accepted else {
            break Termination::Stalled;
        };
        std::mem::swap(&mut ws.u, &mut ws.u_new);
        std::mem::swap(&mut ws.x, &mut ws.x_new);
        let jn = cand.total();
        parts = p.gradient(&ws.u, &ws.x, &mut ws.g);
        let rel = (j - jn) / j.abs().max(1e-300);
        j = jn;
        if rel < o.tolerance {
            break Termination::RelativeDecrease;
        }
    };
    for k in 0..n {
        ws.a[k] = p.arm.acceleration(&ws.x[k], &ws.u[k]);
    }
    SolveStats {
        cost: parts,
        initial_cost: initial,
        iterations: it,
        evaluations,
        termination,
        gradient_l1: l1(&ws.g),
    }
}

/// 2 x 2 SPD solve by Cholesky; None if not positive definite.
/// Step lengths the Newton line search tries: 1, 1/2, ..., 1/256. A step
/// that needs a shorter one is rejected and the regularisation mu raised
/// instead (the LQ model is poor along it; the regularised step is shorter
/// and turned towards the gradient), as in iLQR/DDP practice (Tassa, Erez
/// and Todorov 2012 stop at 1e-3). Halving on to 2^-29 as before accepted
/// ~250 steps of length ~1e-7 in one trial's closed loop, each after ~23
/// cost evaluations and each followed by the raise anyway; stopping at
/// 1/256 cut 9 % of the closed loop's instructions; over the main job's
/// 816 simulated deliveries the mean waiting (1.805 s) and the count of
/// missed ones (180) stayed as they were.
const LINE_SEARCH_TRIALS: usize = 9;

/// A full Newton step whose J exceeds this multiple of the current J is not
/// searched along at all: the LQ model is far off there (every such step
/// seen had J(1) 1e3 to 1e9 times J, and a third of the closed loop's cost
/// evaluations were the halvings after it, nearly all ending in the raise
/// of mu anyway), so mu is raised at once. 7 % fewer closed-loop
/// instructions (2026-12-22); the figures moved within the solver-noise band
/// (docs/findings.md).
const FAIL_FAST_FACTOR: f64 = 10.0;

fn chol2_inv(m: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let a = m[(0, 0)];
    let b = 0.5 * (m[(0, 1)] + m[(1, 0)]);
    let c = m[(1, 1)];
    if a.is_nan() || a <= 0.0 {
        return None;
    }
    let det = a * c - b * b;
    if det.is_nan() || det <= 1e-14 * a * c.abs().max(1e-300) || !det.is_finite() {
        return None;
    }
    Some(Matrix2::new(c, -b, -b, a) / det)
}

/// The side of a hinge max(|v| - m, 0)^2 that v is on: -1, 0 or 1.
/// (Branch-free: the sides flip unpredictably in the inner loop.)
#[inline]
fn side(v: f64, m: f64) -> i8 {
    i8::from(v > m) - i8::from(v < -m)
}

/// The side of the joint-position limit interval [lo, hi] that v is on.
#[inline]
fn limit_side(v: f64, lo: f64, hi: f64) -> i8 {
    i8::from(v > hi) - i8::from(v < lo)
}

/// The Riccati-structured semi-smooth Newton method of the module docs.
/// Torques in and out through `ws.u`.
pub fn newton(
    p: &Problem,
    ws: &mut Workspace,
    o: &SolveOptions,
    budget: &dyn Budget,
) -> SolveStats {
    let n = ws.len();
    let c = p.cost;
    // Torques -> states and accelerations.
    p.rollout(&ws.u, &mut ws.x);
    for k in 0..n {
        ws.a[k] = p.arm.acceleration(&ws.x[k], &ws.u[k]);
    }
    let mut parts = p.cost_of_acc_trig(&ws.a, &ws.x, Some(&mut ws.trig));
    let initial = parts.total();
    let mut evaluations = 1;
    let mu_max = 1e12;
    // A floor on the regularisation: with mu = 0, a Q_aa that only the
    // potential's (indefinite) curvature bends can be near singular and send
    // the step astronomically far. 1e-4 is ~0.3 % of dt^2 R33 (the natural
    // scale of Q_aa); measured against 0, 1e-5 and 1e-3 it needed the fewest
    // evaluations cold and warm.
    let mu_min: f64 = 1e-4;
    let mut mu = mu_min;
    let mut it = 0;
    let mut fresh = true;
    let termination = loop {
        if it >= o.max_iterations {
            break Termination::IterationCap;
        }
        if budget.exhausted() {
            break Termination::TimeBudget;
        }
        it += 1;
        let j = parts.total();
        // (The loops zip the buffers, all of length n or n + 1, so that they
        // index without bounds checks.)
        if fresh {
            let states = ws.x.iter().zip(&ws.trig).enumerate();
            for ((k, (x, t)), (sx, sxx)) in states.zip(ws.sx.iter_mut().zip(ws.sxx.iter_mut())) {
                let d = p.smooth_derivs(k, n, x, t);
                *sx = d.lx;
                *sxx = d.lxx;
            }
            fresh = false;
        }
        for (s, a) in ws.side_a.iter_mut().zip(&ws.a) {
            *s = [
                side(a.x, c.max_acceleration[0]),
                side(a.y, c.max_acceleration[1]),
            ];
        }
        for ((sv, sp), x) in ws.side_v.iter_mut().zip(ws.side_p.iter_mut()).zip(&ws.x) {
            *sv = [side(x[2], c.max_velocity[0]), side(x[3], c.max_velocity[1])];
            *sp = match c.joint_limits {
                Some([lo, hi]) => [
                    limit_side(x[0], lo[0], hi[0]),
                    limit_side(x[1], lo[1], hi[1]),
                ],
                None => [0; 2],
            };
        }
        // Inner loop: LQ solve at fixed hinge sides until the sides settle.
        let mut solved = false;
        ws.side_hist.clear();
        save_sides(ws);
        for solves in 1..=INNER_SOLVES {
            if !lq_step(p, ws, mu) {
                break;
            }
            solved = true;
            let mut changed = false;
            for ((side_a, a), da) in ws.side_a.iter_mut().zip(&ws.a).zip(&ws.da) {
                let s = [
                    side(a.x + da.x, c.max_acceleration[0]),
                    side(a.y + da.y, c.max_acceleration[1]),
                ];
                changed |= (s[0] != side_a[0]) | (s[1] != side_a[1]);
                *side_a = s;
            }
            let sides = ws.side_v.iter_mut().zip(ws.side_p.iter_mut());
            for ((side_v, side_p), (x, dx)) in sides.zip(ws.x.iter().zip(&ws.dx)).skip(1) {
                let s = [
                    side(x[2] + dx[2], c.max_velocity[0]),
                    side(x[3] + dx[3], c.max_velocity[1]),
                ];
                changed |= (s[0] != side_v[0]) | (s[1] != side_v[1]);
                *side_v = s;
                if let Some([lo, hi]) = c.joint_limits {
                    let sp = [
                        limit_side(x[0] + dx[0], lo[0], hi[0]),
                        limit_side(x[1] + dx[1], lo[1], hi[1]),
                    ];
                    changed |= (sp[0] != side_p[0]) | (sp[1] != side_p[1]);
                    *side_p = sp;
                }
            }
            if !changed || solves == INNER_SOLVES {
                break;
            }
            // Sides that repeat an earlier set (not the last) cycle from
            // here on: the loop's last solve, INNER_SOLVES - solves solves
            // on, would use a set already seen. Solve at that set at once
            // (the same step, bit for bit) instead of going round.
            let m = ws.side_hist.len() / solves;
            save_sides(ws);
            let (seen, now) = ws.side_hist.split_at(solves * m);
            if let Some(j) = (0..solves - 1).find(|&j| seen[j * m..(j + 1) * m] == *now) {
                let last = j + (INNER_SOLVES - 1 - j) % (solves - j);
                if last != solves - 1 {
                    restore_sides(ws, last);
                    let again = lq_step(p, ws, mu);
                    debug_assert!(again, "the same LQ problem solved before");
                }
                break;
            }
        }
        if !solved {
            mu = (mu * 10.0).max(1e-6);
            if mu > mu_max {
                break Termination::Stalled;
            }
            continue;
        }
        // Directional derivative of the true J along the step.
        let mut dd = 0.0;
        for (a, da) in ws.a.iter().zip(&ws.da) {
            for i in 0..2 {
                dd += 0.5 * c.r_joint[i] * super::hinge(a[i], c.max_acceleration[i]).1 * da[i];
            }
        }
        for ((x, dx), sx) in ws.x.iter().zip(&ws.dx).zip(&ws.sx).skip(1) {
            dd += p.state_gradient(x, sx).dot(dx);
        }
        if dd.is_nan() || dd >= 0.0 {
            // Not a descent direction (sides cycled or the model is poor):
            // regularise harder.
            mu = (mu * 10.0).max(1e-6);
            if mu > mu_max {
                break Termination::Stalled;
            }
            continue;
        }
        if -dd <= o.tolerance * j.abs().max(1e-12) {
            break Termination::Converged;
        }
        // Near the optimum, also Alg. 3's rule on the torque gradient.
        if -dd <= 1e-5 * j.abs().max(1e-12) {
            for k in 0..n {
                ws.u[k] = p.arm.inverse_dynamics(&ws.x[k], &ws.a[k]);
            }
            p.gradient_from_smooth(&ws.u, &ws.x, &ws.sx, &mut ws.g);
            if l1(&ws.g) < o.epsilon {
                break Termination::Gradient;
            }
        }
        let mut alpha = 1.0;
        let mut accepted = None;
        for trial in 0..LINE_SEARCH_TRIALS {
            for ((a_new, a), da) in ws.a_new.iter_mut().zip(&ws.a).zip(&ws.da) {
                *a_new = a + alpha * da;
            }
            p.rollout_acc(&ws.a_new, &mut ws.x_new);
            let armijo = j + 1e-4 * alpha * dd;
            // The full step is summed up to FAIL_FAST_FACTOR |J| (the
            // bounded sum stops there): beyond it the search gives up at once.
            let bound = if trial == 0 {
                FAIL_FAST_FACTOR * j.abs()
            } else {
                armijo
            };
            let cand = p.cost_of_acc_below(&ws.a_new, &ws.x_new, Some(&mut ws.trig_new), bound);
            evaluations += 1;
            let Some(cand) = cand.filter(|c| c.total().is_finite()) else {
                if trial == 0 {
                    break;
                }
                alpha *= 0.5;
                continue;
            };
            if cand.total() <= armijo {
                accepted = Some(cand);
                break;
            }
            alpha *= 0.5;
        }
        match accepted {
            Some(cand) => {
                std::mem::swap(&mut ws.a, &mut ws.a_new);
                std::mem::swap(&mut ws.x, &mut ws.x_new);
                std::mem::swap(&mut ws.trig, &mut ws.trig_new);
                parts = cand;
                fresh = true;
                if alpha == 1.0 {
                    mu = (mu / 10.0).max(mu_min);
                } else if alpha < 0.1 {
                    mu = (mu * 10.0).max(1e-6);
                }
            }
            None => {
                mu = (mu * 10.0).max(1e-6);
                if mu > mu_max {
                    break Termination::Stalled;
                }
            }
        }
    };
    // Accelerations -> torques (inverse dynamics along the final states).
    for k in 0..n {
        ws.u[k] = p.arm.inverse_dynamics(&ws.x[k], &ws.a[k]);
    }
    let gradient_l1 = if o.final_gradient {
        p.gradient(&ws.u, &ws.x, &mut ws.g);
        l1(&ws.g)
    } else {
        f64::NAN
    };
    SolveStats {
        cost: parts,
        initial_cost: initial,
        iterations: it,
        evaluations,
        termination,
        gradient_l1,
    }
}

/// LQ solves per Newton iteration at most while the hinge sides settle.
const INNER_SOLVES: usize = 12;

/// Appends the current hinge sides (a, v, p) to `ws.side_hist`.
fn save_sides(ws: &mut Workspace) {
    ws.side_hist.extend_from_slice(&ws.side_a);
    ws.side_hist.extend_from_slice(&ws.side_v);
    ws.side_hist.extend_from_slice(&ws.side_p);
}

/// Sets the hinge sides to the `slot`-th set in `ws.side_hist`.
fn restore_sides(ws: &mut Workspace, slot: usize) {
    let (na, nv) = (ws.side_a.len(), ws.side_v.len());
    let m = na + 2 * nv;
    let h = &ws.side_hist[slot * m..(slot + 1) * m];
    ws.side_a.copy_from_slice(&h[..na]);
    ws.side_v.copy_from_slice(&h[na..na + nv]);
    ws.side_p.copy_from_slice(&h[na + nv..]);
}

/// One LQ solve of the Newton model at the current hinge sides: Riccati
/// backward pass, then the forward pass filling `ws.da` and `ws.dx`. False
/// when some Q_aa + mu I is not positive definite.
fn lq_step(p: &Problem, ws: &mut Workspace, mu: f64) -> bool {
    let n = ws.len();
    let dt = p.dt;
    let c = p.cost;
    // The buffers as slices of their exact lengths, so that the loops below
    // index them without bounds checks.
    let Workspace {
        x,
        a,
        sx,
        sxx,
        side_a,
        side_v,
        side_p,
        kff: kff_all,
        kfb: kfb_all,
        da: da_all,
        dx: dx_all,
        ..
    } = ws;
    let (x, a, sx, sxx) = (&x[..=n], &a[..n], &sx[..=n], &sxx[..=n]);
    let (side_a, side_v, side_p) = (&side_a[..n], &side_v[..=n], &side_p[..=n]);
    let (kff_all, kfb_all) = (&mut kff_all[..n], &mut kfb_all[..n]);
    let (da_all, dx_all) = (&mut da_all[..n], &mut dx_all[..=n]);
    // State terms at k: smooth part plus the hinges on their sides.
    let state_q = |k: usize| -> (Vector4<f64>, Matrix4<f64>) {
        let (mut q, mut qq) = (sx[k], sxx[k]);
        if k >= 1 {
            active_state_hinges(c, &x[k], side_v[k], side_p[k], |i, g, h| {
                q[i] += g;
                qq[(i, i)] += h;
            });
        }
        (q, qq)
    };
    // The backward pass in scalars (V as a symmetric 4x4 array): the same
    // operations in the same order as the matrix form kept in the tests
    // (`lq_backward_reference`), so the same bits, at about half the
    // instructions of nalgebra's generic small-matrix code.
    let (lx, lxx) = state_q(n);
    let mut vx: [f64; 4] = lx.into();
    let mut vxx: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| lxx[(i, j)]));
    for k in (0..n).rev() {
        // A = [[I, dt I], [0, I]], B = [0; dt I], written out.
        // V A: columns 2, 3 gain dt * columns 0, 1.
        let mut va = vxx;
        for r in 0..4 {
            va[r][2] += dt * vxx[r][0];
            va[r][3] += dt * vxx[r][1];
        }
        let mut qa = [dt * vx[2], dt * vx[3]];
        let dt2 = dt * dt;
        let mut qaa = [
            [dt2 * vxx[2][2], dt2 * vxx[2][3]],
            [dt2 * vxx[3][2], dt2 * vxx[3][3]],
        ];
        for i in 0..2 {
            qaa[i][i] += mu;
            let s = side_a[k][i];
            if s != 0 {
                qa[i] += c.r_joint[i] * (a[k][i] - f64::from(s) * c.max_acceleration[i]);
                qaa[i][i] += c.r_joint[i];
            }
        }
        let qax: [[f64; 4]; 2] = [
            [dt * va[2][0], dt * va[2][1], dt * va[2][2], dt * va[2][3]],
            [dt * va[3][0], dt * va[3][1], dt * va[3][2], dt * va[3][3]],
        ];
        let Some(inv) = chol2_inv(&Matrix2::new(qaa[0][0], qaa[0][1], qaa[1][0], qaa[1][1])) else {
            return false;
        };
        let ni = [[-inv[(0, 0)], -inv[(0, 1)]], [-inv[(1, 0)], -inv[(1, 1)]]];
        let kff = [
            ni[0][0] * qa[0] + ni[0][1] * qa[1],
            ni[1][0] * qa[0] + ni[1][1] * qa[1],
        ];
        let kfb: [[f64; 4]; 2] = std::array::from_fn(|i| {
            std::array::from_fn(|j| ni[i][0] * qax[0][j] + ni[i][1] * qax[1][j])
        });
        kff_all[k] = Vector2::new(kff[0], kff[1]);
        kfb_all[k] = Matrix2x4::new(
            kfb[0][0], kfb[0][1], kfb[0][2], kfb[0][3], //
            kfb[1][0], kfb[1][1], kfb[1][2], kfb[1][3],
        );
        // The state terms at k: the smooth part plus the hinges on their
        // sides (speed and joint limits, from step 1).
        let mut lx: [f64; 4] = sx[k].into();
        let mut ld = [
            sxx[k][(0, 0)],
            sxx[k][(1, 1)],
            sxx[k][(2, 2)],
            sxx[k][(3, 3)],
        ];
        if k >= 1 {
            active_state_hinges(c, &x[k], side_v[k], side_p[k], |i, g, h| {
                lx[i] += g;
                ld[i] += h;
            });
        }
        let atv = [vx[0], vx[1], dt * vx[0] + vx[2], dt * vx[1] + vx[3]];
        vx = std::array::from_fn(|i| lx[i] + atv[i] + (qax[0][i] * kff[0] + qax[1][i] * kff[1]));
        // V <- l_xx + A^T V A + Q_ax^T K_fb, symmetric: the upper triangle,
        // mirrored (A^T V A: rows 2, 3 of V A gain dt * rows 0, 1).
        let sk = &sxx[k];
        let entry = |i: usize, j: usize| {
            let mut ava = va[i][j];
            if i >= 2 {
                ava += dt * va[i - 2][j];
            }
            let l = if i == j { ld[i] } else { sk[(i, j)] };
            l + ava + (qax[0][i] * kfb[0][j] + qax[1][i] * kfb[1][j])
        };
        let (e00, e01, e02, e03) = (entry(0, 0), entry(0, 1), entry(0, 2), entry(0, 3));
        let (e11, e12, e13) = (entry(1, 1), entry(1, 2), entry(1, 3));
        let (e22, e23, e33) = (entry(2, 2), entry(2, 3), entry(3, 3));
        vxx = [
            [e00, e01, e02, e03],
            [e01, e11, e12, e13],
            [e02, e12, e22, e23],
            [e03, e13, e23, e33],
        ];
    }
    lq_forward(dt, kff_all, kfb_all, da_all, dx_all);
    true
}

/// The joint-speed and joint-limit hinges active on their fixed sides at a
/// state (k >= 1): `add(index, gradient, curvature)` for each, the speed
/// hinge of joint i (index 2 + i) before its limit (index i).
#[inline]
fn active_state_hinges(
    c: &super::CostParams,
    x: &State,
    side_v: [i8; 2],
    side_p: [i8; 2],
    mut add: impl FnMut(usize, f64, f64),
) {
    for i in 0..2 {
        let s = side_v[i];
        if s != 0 {
            let m = c.max_velocity[i];
            add(
                2 + i,
                c.r_joint[i] * (x[2 + i] - f64::from(s) * m),
                c.r_joint[i],
            );
        }
        if let (Some([lo, hi]), sp) = (c.joint_limits, side_p[i]) {
            if sp != 0 {
                let bound = if sp > 0 { hi[i] } else { lo[i] };
                add(i, c.r_joint[i] * (x[i] - bound), c.r_joint[i]);
            }
        }
    }
}

/// The LQ forward pass from the gains: `da` and `dx` from dx_0 = 0.
fn lq_forward(
    dt: f64,
    kff: &[Vector2<f64>],
    kfb: &[Matrix2x4<f64>],
    da: &mut [Vector2<f64>],
    dx: &mut [State],
) {
    dx[0] = State::zeros();
    for k in 0..kff.len() {
        let d = dx[k];
        let a = kff[k] + kfb[k] * d;
        da[k] = a;
        dx[k + 1] = d + dt * Vector4::new(d[2], d[3], a.x, a.y);
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{setup, uniform, walking_worker};
    use super::*;

    fn home(arm: &crate::arm::Arm) -> State {
        State::new(arm.home().x, arm.home().y, 0.0, 0.0)
    }

    /// The LQ step in nalgebra's matrix form (the form the scalar one was
    /// written from), for the bit-for-bit comparison below.
    fn lq_backward_reference(p: &Problem, ws: &mut Workspace, mu: f64) -> bool {
        let n = ws.len();
        let dt = p.dt;
        let c = p.cost;
        let (a, side_a) = (&ws.a, &ws.side_a);
        let state_q = |k: usize| -> (Vector4<f64>, Matrix4<f64>) {
            let (mut q, mut qq) = (ws.sx[k], ws.sxx[k]);
            if k >= 1 {
                active_state_hinges(c, &ws.x[k], ws.side_v[k], ws.side_p[k], |i, g, h| {
                    q[i] += g;
                    qq[(i, i)] += h;
                });
            }
            (q, qq)
        };
        let (mut kff_all, mut kfb_all) = (vec![Vector2::zeros(); n], vec![Matrix2x4::zeros(); n]);
        let (mut vx, mut vxx) = state_q(n);
        for k in (0..n).rev() {
            // A = [[I, dt I], [0, I]], B = [0; dt I], written out.
            let mut va = vxx; // V A: columns 2, 3 gain dt * columns 0, 1.
            for r in 0..4 {
                va[(r, 2)] += dt * vxx[(r, 0)];
                va[(r, 3)] += dt * vxx[(r, 1)];
            }
            let mut qa = dt * Vector2::new(vx[2], vx[3]);
            let mut qaa: Matrix2<f64> = dt * dt * vxx.fixed_view::<2, 2>(2, 2).into_owned();
            for i in 0..2 {
                qaa[(i, i)] += mu;
                let s = side_a[k][i];
                if s != 0 {
                    qa[i] += c.r_joint[i] * (a[k][i] - f64::from(s) * c.max_acceleration[i]);
                    qaa[(i, i)] += c.r_joint[i];
                }
            }
            let qax: Matrix2x4<f64> = dt * va.fixed_view::<2, 4>(2, 0).into_owned();
            let Some(inv) = chol2_inv(&qaa) else {
                return false;
            };
            let kff = -inv * qa;
            let kfb = -inv * qax;
            kff_all[k] = kff;
            kfb_all[k] = kfb;
            let (lx, lxx) = state_q(k);
            let atv = Vector4::new(vx[0], vx[1], dt * vx[0] + vx[2], dt * vx[1] + vx[3]);
            vx = lx + atv + qax.transpose() * kff;
            // V <- l_xx + A^T V A + Q_ax^T K_fb, symmetric: the upper triangle,
            // mirrored (A^T V A: rows 2, 3 of V A gain dt * rows 0, 1).
            // Written out over the ten (i, j) with constant indices (a loop
            // kept its bounds checks).
            let entry = |i: usize, j: usize| {
                let mut ava = va[(i, j)];
                if i >= 2 {
                    ava += dt * va[(i - 2, j)];
                }
                lxx[(i, j)] + ava + (qax[(0, i)] * kfb[(0, j)] + qax[(1, i)] * kfb[(1, j)])
            };
            let (e00, e01, e02, e03) = (entry(0, 0), entry(0, 1), entry(0, 2), entry(0, 3));
            let (e11, e12, e13) = (entry(1, 1), entry(1, 2), entry(1, 3));
            let (e22, e23, e33) = (entry(2, 2), entry(2, 3), entry(3, 3));
            vxx = Matrix4::new(
                e00, e01, e02, e03, //
                e01, e11, e12, e13, //
                e02, e12, e22, e23, //
                e03, e13, e23, e33,
            );
        }
        ws.kff[..n].copy_from_slice(&kff_all);
        ws.kfb[..n].copy_from_slice(&kfb_all);
        lq_forward(dt, &kff_all, &kfb_all, &mut ws.da[..n], &mut ws.dx[..=n]);
        true
    }

    proptest::proptest! {
        /// The scalar Riccati pass gives the matrix form's gains and step
        /// to the bit, on random states, derivatives, sides and mu.
        #[test]
        fn the_scalar_lq_step_equals_the_matrix_form(
            seed in 0u64..u64::MAX,
            n in 1usize..30,
            mu in 1e-6f64..10.0,
        ) {
            let (arm, cost, pts) = setup();
            let worker = walking_worker(n, 0.03);
            let p = Problem {
                arm: &arm,
                cost: &cost,
                dt: 0.03,
                q0: home(&arm),
                target: Vector2::new(0.6, 0.45),
                worker: &worker,
                points: &pts,
            };
            let mut u = uniform(seed);
            let mut ws = Workspace::new(n);
            ws.resize(n);
            for k in 0..=n {
                ws.x[k] = State::from_fn(|_, _| u());
                ws.sx[k] = Vector4::from_fn(|_, _| u());
                // A positive-definite Hessian (so the pass goes through).
                let m = Matrix4::from_fn(|_, _| u());
                ws.sxx[k] = m * m.transpose() + Matrix4::identity() * 0.1;
                ws.side_v[k] = [(u() * 1.5) as i8, (u() * 1.5) as i8];
                ws.side_p[k] = [(u() * 1.5) as i8, (u() * 1.5) as i8];
            }
            for k in 0..n {
                ws.a[k] = Vector2::new(u() * 5.0, u() * 5.0);
                ws.side_a[k] = [(u() * 1.5) as i8, (u() * 1.5) as i8];
            }
            let mut reference = ws.clone();
            let ok = lq_step(&p, &mut ws, mu);
            let ok_ref = lq_backward_reference(&p, &mut reference, mu);
            proptest::prop_assert_eq!(ok, ok_ref);
            proptest::prop_assert!(ok);
            let bits = |w: &Workspace| -> Vec<u64> {
                w.kff.iter().flat_map(|v| v.iter().copied())
                    .chain(w.kfb.iter().flat_map(|m| m.iter().copied()))
                    .chain(w.da.iter().flat_map(|v| v.iter().copied()))
                    .chain(w.dx.iter().flat_map(|v| v.iter().copied()))
                    .map(f64::to_bits)
                    .collect()
            };
            proptest::prop_assert_eq!(bits(&ws), bits(&reference));
        }
    }

    #[test]
    fn newton_reaches_a_stationary_point_and_beats_steepest_descent() {
        let n = 40;
        let (arm, cost, pts) = setup();
        let worker = walking_worker(n, 0.03);
        let target = Vector2::new(0.6, 0.45);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0: home(&arm),
            target,
            worker: &worker,
            points: &pts,
        };
        p.check(n).expect("valid");
        let mut ws = Workspace::new(70);
        ws.resize(n);
        let o = SolveOptions::default();
        let s = newton(&p, &mut ws, &o, &Unlimited);
        assert!(s.termination.converged(), "{:?}", s);
        assert!(s.iterations < 60, "{s:?}");
        // Stationary: the torque gradient (by the adjoint) is tiny against its start.
        let mut ws0 = Workspace::new(70);
        ws0.resize(n);
        p.rollout(&ws0.u, &mut ws0.x);
        let mut g0 = vec![Vector2::zeros(); n];
        p.gradient(&ws0.u, &ws0.x, &mut g0);
        assert!(
            s.gradient_l1 < 1e-5 * l1(&g0),
            "grad {} vs {}",
            s.gradient_l1,
            l1(&g0)
        );
        // The returned torques reproduce the returned cost through the torque dynamics.
        let mut x = vec![State::zeros(); n + 1];
        let j = p.cost(&ws.u, &mut x).total();
        assert!(
            (j - s.cost.total()).abs() < 1e-9 * j,
            "{j} vs {}",
            s.cost.total()
        );
        // Steepest descent with 100x the iterations stays well above.
        let sd = steepest_descent(
            &p,
            &mut ws0,
            &SolveOptions {
                method: Method::SteepestDescent,
                max_iterations: 100 * s.iterations,
                tolerance: 0.0,
                ..o
            },
            &Unlimited,
        );
        assert!(
            sd.cost.total() < sd.initial_cost,
            "steepest descent descends"
        );
        assert!(
            sd.cost.total() > s.cost.total() + 1e-3 * s.cost.total(),
            "sd {} newton {}",
            sd.cost.total(),
            s.cost.total()
        );
    }

    #[test]
    fn final_gradient_off_changes_nothing_but_the_statistic() {
        let n = 40;
        let (arm, cost, pts) = setup();
        let worker = walking_worker(n, 0.03);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0: home(&arm),
            target: Vector2::new(0.6, 0.45),
            worker: &worker,
            points: &pts,
        };
        let mut with = Workspace::new(70);
        with.resize(n);
        let mut without = with.clone();
        let s1 = newton(&p, &mut with, &SolveOptions::default(), &Unlimited);
        let off = SolveOptions {
            final_gradient: false,
            ..SolveOptions::default()
        };
        assert_eq!(
            SolveOptions::closed_loop(),
            SolveOptions {
                tolerance: 1e-6,
                ..off
            }
        );
        let s2 = newton(&p, &mut without, &off, &Unlimited);
        assert!(s1.gradient_l1.is_finite() && s1.gradient_l1 >= 0.0);
        assert!(s2.gradient_l1.is_nan());
        assert_eq!(with.u, without.u, "same torques, bit for bit");
        assert_eq!(with.x, without.x);
        assert_eq!(s1.cost, s2.cost);
        assert_eq!(
            (s1.iterations, s1.evaluations, s1.termination),
            (s2.iterations, s2.evaluations, s2.termination)
        );
    }

    #[test]
    fn warm_start_finds_the_same_optimum() {
        let n = 40;
        let (arm, cost, pts) = setup();
        let worker = walking_worker(n + 1, 0.03);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0: home(&arm),
            target: Vector2::new(0.6, 0.45),
            worker: &worker,
            points: &pts,
        };
        let mut ws = Workspace::new(70);
        ws.resize(n);
        let o = SolveOptions::default();
        newton(&p, &mut ws, &o, &Unlimited);
        // Next step: the arm moved along the plan, the prediction shifted.
        let p1 = Problem {
            q0: ws.x[1],
            worker: &worker[1..],
            ..p
        };
        let mut warm = ws.clone();
        warm.u.rotate_left(1);
        warm.u[n - 1] = warm.u[n - 2];
        let s_warm = newton(&p1, &mut warm, &o, &Unlimited);
        let mut fresh = Workspace::new(70);
        fresh.resize(n);
        let s_cold = newton(&p1, &mut fresh, &o, &Unlimited);
        assert!(s_warm.termination.converged(), "{:?}", s_warm);
        assert!(s_cold.termination.converged(), "{:?}", s_cold);
        let rel = (s_warm.cost.total() - s_cold.cost.total()).abs() / s_cold.cost.total();
        assert!(rel < 1e-7, "same basin: {rel}");
    }

    #[test]
    fn limits_are_respected_at_the_optimum_without_avoidance() {
        // A far target with w = 0: the hinges bind, the terminal error is what
        // the limits leave; speeds and accelerations exceed them only slightly.
        let n = 40;
        let (arm, mut cost, pts) = setup();
        cost.w = 0.0;
        let worker = walking_worker(n, 0.03);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0: home(&arm),
            target: Vector2::new(-0.6, 0.45),
            worker: &worker,
            points: &pts,
        };
        let mut ws = Workspace::new(70);
        ws.resize(n);
        let s = newton(&p, &mut ws, &SolveOptions::default(), &Unlimited);
        assert!(s.termination.converged(), "{:?}", s);
        let vmax =
            ws.x.iter()
                .map(|q| q[2].abs().max(q[3].abs()))
                .fold(0.0, f64::max);
        let amax =
            ws.a.iter()
                .map(|a| a.x.abs().max(a.y.abs()))
                .fold(0.0, f64::max);
        assert!(vmax < std::f64::consts::PI * 1.05, "speed {vmax}");
        assert!(amax < std::f64::consts::PI * 1.2, "acceleration {amax}");
        assert!(
            s.cost.velocity + s.cost.acceleration > 0.0,
            "the limits bind"
        );
    }

    #[test]
    fn joint_limits_keep_the_plan_from_wrapping_through_them() {
        // Target just past theta1 = -pi from theta1 = 3.0: the short way crosses
        // the +-pi limit, the long way is 6 rad.
        let n = 70;
        let (arm, cost, pts) = setup();
        let worker = walking_worker(n, 0.03);
        let q0 = State::new(3.0, 0.5, 0.0, 0.0);
        let target = arm.end_point(&Vector2::new(-3.0, 0.5));
        let max_th1 = |cost: &super::super::CostParams| {
            let p = Problem {
                arm: &arm,
                cost,
                dt: 0.03,
                q0,
                target,
                worker: &worker,
                points: &pts,
            };
            let mut ws = Workspace::new(n);
            ws.resize(n);
            let s = newton(&p, &mut ws, &SolveOptions::default(), &Unlimited);
            assert!(s.termination.converged(), "{s:?}");
            (
                ws.x.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max),
                s.cost.joint_limit,
            )
        };
        let (with, part) = max_th1(&cost);
        assert!(with < std::f64::consts::PI + 0.02, "theta1 up to {with}");
        let free = super::super::CostParams {
            joint_limits: None,
            ..cost
        };
        let (without, none_part) = max_th1(&free);
        assert!(
            without > std::f64::consts::PI + 0.1,
            "without limits the plan wraps: {without}"
        );
        assert_eq!(none_part, 0.0);
        assert!(part >= 0.0);
    }
}
