//! The receding-horizon planner of Sec. IV (eq. 25-41, Alg. 3), pure.
//!
//! # The discretised problem this module minimises
//!
//! Decision variables: torques u_0 .. u_{N-1} (N = T_o). States follow the
//! explicit Euler dynamics of eq. 36, x_{k+1} = x_k + f(x_k, u_k) dt, from the
//! fixed current state x_0 = q_cur (eq. 37). The cost (eq. 26) is
//!
//! ```text
//! J = phi(x_N) + sum_{k=1..N} [ L1(x_k, x_{k-1}) + L2_k(x_k) ]
//! phi(x)   = 1/2 (K(x) - x_target)^T R (K(x) - x_target)            (eq. 27)
//! L1       = 1/2 sum_j r_j [ B(dth_j^(k); dth_max,j) + B(ddth_j^(k); ddth_max,j) ]   (eq. 28, 30, 31)
//! ddth^(k) = (dth^(k) - dth^(k-1)) / dt  = M^-1 (u_{k-1} - C(x_{k-1}))  under Euler
//! B(v; m)  = max(|v| - m, 0)^2
//! (beyond the paper) + 1/2 sum_j r_j [max(th_j - th_max,j, 0)^2 + max(th_min,j - th_j, 0)^2]
//!            at states 1..N: the joint-position limits, which eq. 26 ignores
//! L2_k     = w sum_{points p} 1 / max(D_M(p(th^(k)); mu_k, Sigma_k), d_min)      (eq. 29, docs/model.md, reading 8)
//! ```
//!
//! K(x) is the end point's position and velocity, x_target the delivery
//! target with zero velocity (docs/model.md, reading 9). The k = 0 terms of eq. 26 do not
//! depend on u and are left out. N(mu_k, Sigma_k) is the worker prediction k
//! steps ahead. The points are the elbow and the end point (the base does not
//! move) plus optional points along the links. D_M is the Mahalanobis distance
//! (not squared); below d_min the potential is flat at w / d_min, which bounds
//! it where a point sits on the worker's mean.
//!
//! # Gradient
//!
//! The exact gradient of that J is the discrete adjoint (co-state) recursion
//! (docs/model.md, reading 4; eq. 38 and 40 as printed have sign slips):
//!
//! ```text
//! lambda_N = d l_N / d x_N
//! lambda_k = d l_k / d x_k + A_k^T lambda_{k+1},      A_k = I + dt df/dx (x_k, u_k)
//! dJ/du_k  = d l_k / d u_k + B_k^T lambda_{k+1},      B_k = dt df/du (x_k, u_k)
//! ```
//!
//! where l_k(x_k, u_k) collects the terms that depend on (x_k, u_k): the
//! acceleration penalty of step k+1 (a function of x_k and u_k), and for k >= 1
//! the speed penalty and potential of step k; l_N = phi + speed penalty +
//! potential at N. [`Problem::gradient`] is checked against central finite
//! differences in a property test.
//!
//! Solvers are in [`solver`]; the receding-horizon step in [`receding`].

pub mod receding;
pub mod replay;
pub mod solver;

use crate::arm::{AccelDerivs, Arm, LinkPoint, State, Trig};
use crate::cell::Cell;
use crate::predict::gmr::Step;
use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// Planner errors.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum PlanError {
    /// The target is outside the arm's annular workspace.
    #[error(
        "target ({x:.3}, {y:.3}) m is {dist:.3} m from the arm base, outside its reach \
         [{min_reach:.3}, {reach:.3}] m; move the working position or its delivery offset"
    )]
    OutOfReach {
        /// Target x, m.
        x: f64,
        /// Target y, m.
        y: f64,
        /// Distance from the base, m.
        dist: f64,
        /// Inner reach |l1 - l2|, m.
        min_reach: f64,
        /// Outer reach l1 + l2, m.
        reach: f64,
    },
    /// Fewer worker predictions than planning steps.
    #[error("horizon of {steps} steps needs as many worker predictions, got {predictions}")]
    ShortPrediction {
        /// Planning steps.
        steps: usize,
        /// Worker predictions given.
        predictions: usize,
    },
    /// A zero-length horizon.
    #[error("the optimisation length T_o must be at least 1 step")]
    EmptyHorizon,
    /// A non-finite or non-positive-definite input.
    #[error("{0}")]
    BadInput(String),
}

/// The weights and limits of eq. 26-31 (Table II).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CostParams {
    /// R = diag(R11..R44) on end-point position and velocity.
    pub r_terminal: [f64; 4],
    /// r_j on the speed and acceleration hinges.
    pub r_joint: [f64; 2],
    /// Weight of the Mahalanobis potential (0: no avoidance).
    pub w: f64,
    /// Max joint speeds, rad/s.
    pub max_velocity: [f64; 2],
    /// Max joint accelerations, rad/s^2.
    pub max_acceleration: [f64; 2],
    /// Lower bound on D_M in the potential.
    pub d_min: f64,
    /// Joint-position limits (min, max), rad: a squared hinge weighted r_j
    /// beyond them. Not in the paper, whose cost ignores joint limits; without
    /// it, plans swing through a limit the arm cannot pass (the closed loop's
    /// hard stop then holds the arm there). None: no limit term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_limits: Option<[[f64; 2]; 2]>,
    /// Minimum-separation constraint (beyond the paper, its future work):
    /// every potential point at least `distance_m` from the predicted worker
    /// mean, as a stiff squared hinge. None: off (the paper's soft cost only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub separation: Option<Separation>,
}

/// The separation constraint ||p_j - mu_k|| >= distance_m, imposed by the
/// penalty 0.5 weight max(0, distance_m - ||p_j - mu_k||)^2 per point and step
/// (a stiff hinge: the violation left is about gradient / weight).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Separation {
    /// Required distance, m.
    pub distance_m: f64,
    /// Penalty weight, 1/m^2.
    pub weight: f64,
}

impl CostParams {
    /// Table II values from a checked cell.
    pub fn from_cell(cell: &Cell) -> Self {
        let p = &cell.params().planner;
        Self {
            r_terminal: p.r_terminal,
            r_joint: p.r_joint,
            w: p.w,
            max_velocity: p.max_velocity_rad_s,
            max_acceleration: p.max_acceleration_rad_s2,
            d_min: p.d_min,
            joint_limits: Some([
                cell.params().arm.joint_min_rad,
                cell.params().arm.joint_max_rad,
            ]),
            separation: None,
        }
    }
}

/// How the worker's predicted uncertainty enters the potential.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Avoidance {
    /// The predicted covariance of every step (the paper's method).
    Predicted,
    /// The predicted mean with Sigma_const (the paper's baseline, docs/model.md, reading 11).
    ConstantVariance,
    /// w = 0: no avoidance.
    None,
}

impl Avoidance {
    /// Name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Avoidance::Predicted => "predicted",
            Avoidance::ConstantVariance => "constant-variance",
            Avoidance::None => "none",
        }
    }
}

/// One step's worker Gaussian as the potential uses it: the mean and the
/// inverse covariance (information matrix).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkerGauss {
    /// Mean, m.
    pub mean: Vector2<f64>,
    /// Sigma^-1, 1/m^2.
    pub info: Matrix2<f64>,
}

impl Default for WorkerGauss {
    fn default() -> Self {
        Self {
            mean: Vector2::zeros(),
            info: Matrix2::identity(),
        }
    }
}

impl WorkerGauss {
    /// From a predicted step under an avoidance mode; None where the
    /// covariance is not positive definite.
    pub fn from_step(s: &Step, mode: Avoidance, sigma_const: f64) -> Option<Self> {
        let cov = match mode {
            Avoidance::ConstantVariance | Avoidance::None => {
                Matrix2::identity() * (sigma_const * sigma_const)
            }
            Avoidance::Predicted => s.cov,
        };
        let det = cov[(0, 0)] * cov[(1, 1)] - cov[(0, 1)] * cov[(1, 0)];
        if !(det > 0.0
            && cov[(0, 0)] > 0.0
            && det.is_finite()
            && s.mean.iter().all(|v| v.is_finite()))
        {
            return None;
        }
        let info = Matrix2::new(cov[(1, 1)], -cov[(0, 1)], -cov[(1, 0)], cov[(0, 0)]) / det;
        Some(Self { mean: s.mean, info })
    }
}

/// The cost of one trajectory, by part.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CostParts {
    /// phi(x_N), eq. 27.
    pub terminal: f64,
    /// Speed hinges of eq. 28/30.
    pub velocity: f64,
    /// Acceleration hinges of eq. 28/31.
    pub acceleration: f64,
    /// Mahalanobis potential of eq. 29.
    pub potential: f64,
    /// Joint-position limit hinges (beyond the paper; 0 without limits).
    #[serde(default)]
    pub joint_limit: f64,
    /// Separation-constraint penalty (beyond the paper; 0 when off).
    #[serde(default)]
    pub separation: f64,
}

impl CostParts {
    /// J.
    pub fn total(&self) -> f64 {
        self.terminal
            + self.velocity
            + self.acceleration
            + self.potential
            + self.joint_limit
            + self.separation
    }
    fn add(&mut self, o: &CostParts) {
        self.terminal += o.terminal;
        self.velocity += o.velocity;
        self.acceleration += o.acceleration;
        self.potential += o.potential;
        self.joint_limit += o.joint_limit;
        self.separation += o.separation;
    }
}

/// One planning problem: everything the cost needs, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// The arm.
    pub arm: &'a Arm,
    /// Weights and limits.
    pub cost: &'a CostParams,
    /// Step Delta t_s, s.
    pub dt: f64,
    /// Current state q_cur.
    pub q0: State,
    /// Delivery target (end-point position), m.
    pub target: Vector2<f64>,
    /// Worker Gaussians: element k-1 is the prediction k steps ahead; at least N.
    pub worker: &'a [WorkerGauss],
    /// Points in the potential (elbow and end point, plus link points).
    pub points: &'a [LinkPoint],
}

/// Derivatives of one stage's terms: always the gradient; the state Hessian
/// of the smooth terms (potential, phi) only when `hessian` is set (the
/// adjoint gradient needs first derivatives only).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct StageDerivs {
    pub lx: Vector4<f64>,
    pub lu: Vector2<f64>,
    pub lxx: Matrix4<f64>,
    pub hessian: bool,
}

/// How far v lies outside [lo, hi] and the sign of d excess / dv (0 inside).
pub(crate) fn limit_excess(v: f64, lo: f64, hi: f64) -> (f64, f64) {
    if v > hi {
        (v - hi, 1.0)
    } else if v < lo {
        (lo - v, -1.0)
    } else {
        (0.0, 0.0)
    }
}

fn hinge(v: f64, m: f64) -> (f64, f64) {
    // B(v) = max(|v| - m, 0)^2 and dB/dv.
    let e = v.abs() - m;
    if e > 0.0 {
        (e * e, 2.0 * e * v.signum())
    } else {
        (0.0, 0.0)
    }
}

impl<'a> Problem<'a> {
    /// Checks the inputs for a horizon of `n` steps.
    pub fn check(&self, n: usize) -> Result<(), PlanError> {
        if n == 0 {
            return Err(PlanError::EmptyHorizon);
        }
        if self.worker.len() < n {
            return Err(PlanError::ShortPrediction {
                steps: n,
                predictions: self.worker.len(),
            });
        }
        let (reach, min_reach) = self.arm.reach();
        let dist = (self.target - self.arm.base()).norm();
        if !self.target.iter().all(|v| v.is_finite()) {
            return Err(PlanError::BadInput(format!(
                "target ({}, {}) is not finite",
                self.target.x, self.target.y
            )));
        }
        if !self.arm.reachable(&self.target) {
            return Err(PlanError::OutOfReach {
                x: self.target.x,
                y: self.target.y,
                dist,
                min_reach,
                reach,
            });
        }
        if !self.q0.iter().all(|v| v.is_finite()) {
            return Err(PlanError::BadInput(format!(
                "arm state {:?} is not finite",
                self.q0.as_slice()
            )));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(PlanError::BadInput(format!("dt {} must be > 0", self.dt)));
        }
        Ok(())
    }

    /// Rolls the Euler dynamics out from q0 under `u` into `x` (len u.len() + 1).
    pub fn rollout(&self, u: &[Vector2<f64>], x: &mut [State]) {
        x[0] = self.q0;
        for k in 0..u.len() {
            x[k + 1] = x[k] + self.dt * self.arm.f(&x[k], &u[k]);
        }
    }

    /// The cost of a rolled-out trajectory, by part.
    pub fn cost_of(&self, u: &[Vector2<f64>], x: &[State]) -> CostParts {
        let n = u.len();
        let mut parts = CostParts::default();
        for k in 0..n {
            let ad = self.arm.accel_derivs(&x[k], &u[k]);
            parts.acceleration += self.accel_terms(&ad, None);
            if k >= 1 {
                parts.add(&self.state_terms(k, &x[k], &self.trig(&x[k]), None));
            }
        }
        parts.add(&self.state_terms(n, &x[n], &self.trig(&x[n]), None));
        parts.terminal = self.terminal(&x[n], None);
        parts
    }

    /// Rolls out and evaluates J.
    pub fn cost(&self, u: &[Vector2<f64>], x: &mut [State]) -> CostParts {
        self.rollout(u, x);
        self.cost_of(u, x)
    }

    /// Rolls out joint accelerations `a` (the equivalent parameterisation the
    /// iLQR solver works in: under Euler, x_{k+1} = x_k + dt (dth_k, a_k) is
    /// linear, and a_k = M^-1 (u_k - C) is a bijection with u_k given x_k).
    pub fn rollout_acc(&self, a: &[Vector2<f64>], x: &mut [State]) {
        x[0] = self.q0;
        for k in 0..a.len() {
            let q = x[k];
            x[k + 1] = q + self.dt * Vector4::new(q[2], q[3], a[k].x, a[k].y);
        }
    }

    /// J by part for accelerations `a` with states `x` (their rollout).
    pub fn cost_of_acc(&self, a: &[Vector2<f64>], x: &[State]) -> CostParts {
        self.cost_of_acc_trig(a, x, None)
    }

    /// The trigonometry of state `x` when a term of J needs it (the
    /// potential or the separation); zeros otherwise.
    #[inline]
    pub(crate) fn trig(&self, x: &State) -> Trig {
        if self.cost.w > 0.0 || self.cost.separation.is_some() {
            Trig::new(&Vector2::new(x[0], x[1]))
        } else {
            Trig::default()
        }
    }

    /// [`Self::cost_of_acc`], also keeping each state's [`Trig`] in `trig`
    /// (len x.len()) for the derivatives at the same states.
    pub(crate) fn cost_of_acc_trig(
        &self,
        a: &[Vector2<f64>],
        x: &[State],
        trig: Option<&mut [Trig]>,
    ) -> CostParts {
        self.cost_of_acc_below(a, x, trig, f64::INFINITY)
            .expect("no bound")
    }

    /// [`Self::cost_of_acc_trig`], or None as soon as J is known to exceed
    /// `bound` (the line search's Armijo threshold: a candidate above it is
    /// rejected whatever the rest of the horizon adds; the check runs per
    /// step, so Some may still be above `bound`). Exact: with every
    /// weight non-negative each term is, and a floating-point sum of
    /// non-negative terms never decreases, so a partial total above `bound`
    /// means the whole one is; a J at or below `bound` is summed in the same
    /// order as without the bound, to the same bits. `trig` is then only
    /// partly filled.
    pub(crate) fn cost_of_acc_below(
        &self,
        a: &[Vector2<f64>],
        x: &[State],
        mut trig: Option<&mut [Trig]>,
        bound: f64,
    ) -> Option<CostParts> {
        let n = a.len();
        let c = self.cost;
        let bound = if c.w >= 0.0
            && c.r_joint.iter().chain(&c.r_terminal).all(|r| *r >= 0.0)
            && c.separation.is_none_or(|s| s.weight >= 0.0)
        {
            bound
        } else {
            f64::INFINITY
        };
        let mut parts = CostParts::default();
        let mut states = |k: usize, parts: &mut CostParts| {
            let t = self.trig(&x[k]);
            if let Some(tr) = trig.as_deref_mut() {
                tr[k] = t;
            }
            parts.add(&self.state_terms(k, &x[k], &t, None));
        };
        for (k, ak) in a.iter().enumerate() {
            for j in 0..2 {
                parts.acceleration += 0.5 * c.r_joint[j] * hinge(ak[j], c.max_acceleration[j]).0;
            }
            if k >= 1 {
                states(k, &mut parts);
            }
            if parts.total() > bound {
                return None;
            }
        }
        states(n, &mut parts);
        parts.terminal = self.terminal(&x[n], None);
        Some(parts)
    }

    /// Acceleration penalty of the step after (x_k, u_k), with derivatives.
    fn accel_terms(&self, ad: &AccelDerivs, d: Option<&mut StageDerivs>) -> f64 {
        let c = self.cost;
        let mut v = 0.0;
        let mut d = d;
        for j in 0..2 {
            let (b, db) = hinge(ad.acc[j], c.max_acceleration[j]);
            v += 0.5 * c.r_joint[j] * b;
            if let Some(d) = d.as_deref_mut() {
                if db != 0.0 {
                    let s = 0.5 * c.r_joint[j] * db;
                    d.lx += s * ad.d_q.row(j).transpose();
                    d.lu += s * ad.d_u.row(j).transpose();
                }
            }
        }
        v
    }

    /// Speed penalty and potential at state k (1..=N), with derivatives.
    fn state_terms(&self, k: usize, x: &State, t: &Trig, d: Option<&mut StageDerivs>) -> CostParts {
        let c = self.cost;
        let mut parts = CostParts::default();
        let mut d = d;
        for j in 0..2 {
            let (b, db) = hinge(x[2 + j], c.max_velocity[j]);
            parts.velocity += 0.5 * c.r_joint[j] * b;
            if let Some(d) = d.as_deref_mut() {
                d.lx[2 + j] += 0.5 * c.r_joint[j] * db;
            }
        }
        if let Some([lo, hi]) = c.joint_limits {
            for j in 0..2 {
                let (e, slope) = limit_excess(x[j], lo[j], hi[j]);
                parts.joint_limit += 0.5 * c.r_joint[j] * e * e;
                if let Some(d) = d.as_deref_mut() {
                    d.lx[j] += c.r_joint[j] * e * slope;
                }
            }
        }
        parts.separation += self.separation_terms(k, t, d.as_deref_mut());
        parts.potential += self.potential_terms(k, t, d);
        parts
    }

    /// The separation penalty at state k (1..=N) with its gradient and
    /// Gauss-Newton Hessian (J^T J of the distance residual, PSD).
    fn separation_terms(&self, k: usize, t: &Trig, d: Option<&mut StageDerivs>) -> f64 {
        let Some(sep) = self.cost.separation else {
            return 0.0;
        };
        let mut d = d;
        let g = &self.worker[k - 1];
        let mut v = 0.0;
        for p in self.points {
            let e = self.arm.point_at(t, *p) - g.mean;
            let dist = e.norm();
            let r = sep.distance_m - dist;
            if r <= 0.0 || dist < 1e-12 {
                continue;
            }
            v += 0.5 * sep.weight * r * r;
            if let Some(d) = d.as_deref_mut() {
                // dr/dtheta = -(e / |e|)^T J_p.
                let jp = self.arm.point_jacobian_at(t, *p);
                let dr = -(jp.transpose() * (e / dist));
                d.lx[0] += sep.weight * r * dr.x;
                d.lx[1] += sep.weight * r * dr.y;
                if d.hessian {
                    let mut blk = d.lxx.fixed_view_mut::<2, 2>(0, 0);
                    blk += sep.weight * dr * dr.transpose();
                }
            }
        }
        v
    }

    /// The potential at state k (1..=N), with its exact gradient and Hessian
    /// in theta (the Hessian is indefinite in general).
    fn potential_terms(&self, k: usize, t: &Trig, d: Option<&mut StageDerivs>) -> f64 {
        let c = self.cost;
        let mut d = d;
        let mut v = 0.0;
        if c.w > 0.0 {
            let g = &self.worker[k - 1];
            for p in self.points {
                let pos = self.arm.point_at(t, *p);
                let e = pos - g.mean;
                let le = g.info * e;
                let d2 = e.dot(&le).max(0.0);
                let dm = d2.sqrt();
                if dm <= c.d_min {
                    v += c.w / c.d_min;
                    continue;
                }
                v += c.w / dm;
                if let Some(d) = d.as_deref_mut() {
                    let jp = self.arm.point_jacobian_at(t, *p);
                    let d3 = dm * d2;
                    let grad_p = -c.w * le / d3;
                    let gth = jp.transpose() * grad_p;
                    d.lx[0] += gth.x;
                    d.lx[1] += gth.y;
                    if d.hessian {
                        let hess_p = c.w * (3.0 * le * le.transpose() / (d3 * d2) - g.info / d3);
                        let (hx, hy) = self.arm.point_hessians_at(t, *p);
                        let hth = jp.transpose() * hess_p * jp + grad_p.x * hx + grad_p.y * hy;
                        let mut blk = d.lxx.fixed_view_mut::<2, 2>(0, 0);
                        blk += hth;
                    }
                }
            }
        }
        v
    }

    /// Derivatives of the smooth terms at step k: the potential (k >= 1) and
    /// phi (k == n), exact second derivatives.
    /// `t` is the state's [`Trig`] (from [`Self::trig`]).
    pub(crate) fn smooth_derivs(&self, k: usize, n: usize, x: &State, t: &Trig) -> StageDerivs {
        let mut d = StageDerivs {
            hessian: true,
            ..StageDerivs::default()
        };
        if k >= 1 {
            self.potential_terms(k, t, Some(&mut d));
            self.separation_terms(k, t, Some(&mut d));
        }
        if k == n {
            self.terminal(x, Some(&mut d));
        }
        d
    }

    /// phi(x_N) with its gradient and exact Hessian.
    fn terminal(&self, x: &State, d: Option<&mut StageDerivs>) -> f64 {
        let (k, dk) = self.arm.end_state(x);
        let e = k - Vector4::new(self.target.x, self.target.y, 0.0, 0.0);
        let r = Vector4::from(self.cost.r_terminal);
        let re = r.component_mul(&e);
        if let Some(d) = d {
            d.lx += dk.transpose() * re;
            if d.hessian {
                d.lxx += dk.transpose() * Matrix4::from_diagonal(&r) * dk;
                for (i, h) in self.arm.end_state_hessians(x).iter().enumerate() {
                    d.lxx += re[i] * h;
                }
            }
        }
        0.5 * e.dot(&re)
    }

    /// Gradient of l_k (k < N: stage with control; k == N: terminal) and
    /// its value by part.
    fn stage_derivs(
        &self,
        k: usize,
        n: usize,
        x: &State,
        ad: Option<&AccelDerivs>,
    ) -> (StageDerivs, CostParts) {
        let mut d = StageDerivs::default();
        let mut parts = CostParts::default();
        if let Some(ad) = ad {
            parts.acceleration += self.accel_terms(ad, Some(&mut d));
        }
        if k >= 1 {
            parts.add(&self.state_terms(k, x, &self.trig(x), Some(&mut d)));
        }
        if k == n {
            parts.terminal += self.terminal(x, Some(&mut d));
        }
        (d, parts)
    }

    /// Exact gradient dJ/du by the discrete adjoint; `x` must hold the
    /// rollout of `u`. Returns J by part (summed in the same pass).
    pub fn gradient(&self, u: &[Vector2<f64>], x: &[State], g: &mut [Vector2<f64>]) -> CostParts {
        let n = u.len();
        let (d, mut parts) = self.stage_derivs(n, n, &x[n], None);
        let mut lam = d.lx;
        for k in (0..n).rev() {
            let (_, a, b, ad) = self.arm.euler_step(&x[k], &u[k], self.dt);
            let (d, p) = self.stage_derivs(k, n, &x[k], Some(&ad));
            parts.add(&p);
            g[k] = d.lu + b.transpose() * lam;
            lam = d.lx + a.transpose() * lam;
        }
        parts
    }

    /// [`Self::gradient`] from the smooth terms' state gradients `sx` (those
    /// of [`Self::smooth_derivs`] at `x`, which the Newton method already
    /// holds): only the hinges and the dynamics are evaluated again, not the
    /// potential, the separation or the terminal cost. The gradient alone,
    /// for Alg. 3's rule near the optimum.
    pub(crate) fn gradient_from_smooth(
        &self,
        u: &[Vector2<f64>],
        x: &[State],
        sx: &[Vector4<f64>],
        g: &mut [Vector2<f64>],
    ) {
        let n = u.len();
        let mut lam = self.state_gradient(&x[n], &sx[n]);
        for k in (0..n).rev() {
            let (_, a, b, ad) = self.arm.euler_step(&x[k], &u[k], self.dt);
            let mut d = StageDerivs::default();
            self.accel_terms(&ad, Some(&mut d));
            g[k] = d.lu + b.transpose() * lam;
            let lx = if k >= 1 {
                d.lx + self.state_gradient(&x[k], &sx[k])
            } else {
                d.lx
            };
            lam = lx + a.transpose() * lam;
        }
    }

    /// The gradient of J's terms at state x_k (k >= 1) given the smooth
    /// terms' part `sx` (of [`Self::smooth_derivs`]): `sx` plus the speed
    /// hinges and the joint-limit penalty, as [`Self::state_terms`] adds them.
    pub(crate) fn state_gradient(&self, x: &State, sx: &Vector4<f64>) -> Vector4<f64> {
        let c = self.cost;
        let mut g = *sx;
        for j in 0..2 {
            g[2 + j] += 0.5 * c.r_joint[j] * hinge(x[2 + j], c.max_velocity[j]).1;
            if let Some([lo, hi]) = c.joint_limits {
                let (e, slope) = limit_excess(x[j], lo[j], hi[j]);
                g[j] += c.r_joint[j] * e * slope;
            }
        }
        g
    }
}

/// A self-contained description of one problem, for peers (the CasADi +
/// IPOPT reference script) and fixtures: the arm by its inertia constants and
/// lengths, the weights, the worker Gaussians (mean, information matrix) and
/// the potential's points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProblemSpec {
    /// Step, s.
    pub dt: f64,
    /// Horizon N.
    pub n: usize,
    /// q_cur.
    pub q0: [f64; 4],
    /// Target, m.
    pub target: [f64; 2],
    /// Arm base, m.
    pub base: [f64; 2],
    /// Link lengths, m.
    pub lengths: [f64; 2],
    /// Inertia constants (a, b, d), kg m^2.
    pub inertia: [f64; 3],
    /// Weights and limits.
    pub cost: CostParams,
    /// Worker means, one per step 1..=N.
    pub worker_mean: Vec<[f64; 2]>,
    /// Worker information matrices, row-major.
    pub worker_info: Vec<[f64; 4]>,
    /// Potential points as (link, distance along it).
    pub points: Vec<(usize, f64)>,
    /// The initial guess the solver started from (torques per step), if recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guess: Option<Vec<[f64; 2]>>,
}

impl<'a> Problem<'a> {
    /// The problem over `n` steps as a [`ProblemSpec`].
    pub fn spec(&self, n: usize) -> ProblemSpec {
        let (a, b, d) = self.arm.inertia_constants();
        ProblemSpec {
            dt: self.dt,
            n,
            q0: [self.q0[0], self.q0[1], self.q0[2], self.q0[3]],
            target: [self.target.x, self.target.y],
            base: [self.arm.base().x, self.arm.base().y],
            lengths: self.arm.lengths(),
            inertia: [a, b, d],
            cost: *self.cost,
            worker_mean: self.worker[..n]
                .iter()
                .map(|g| [g.mean.x, g.mean.y])
                .collect(),
            worker_info: self.worker[..n]
                .iter()
                .map(|g| {
                    [
                        g.info[(0, 0)],
                        g.info[(0, 1)],
                        g.info[(1, 0)],
                        g.info[(1, 1)],
                    ]
                })
                .collect(),
            points: self.points.iter().map(|p| (p.link, p.along_m)).collect(),
            guess: None,
        }
    }
}

/// A [`ProblemSpec`] unpacked into what a [`Problem`] borrows.
#[derive(Debug, Clone)]
pub struct OwnedProblem {
    /// The arm.
    pub arm: Arm,
    /// Weights.
    pub cost: CostParams,
    /// Step, s.
    pub dt: f64,
    /// Horizon.
    pub n: usize,
    /// q_cur.
    pub q0: State,
    /// Target.
    pub target: Vector2<f64>,
    /// Worker Gaussians.
    pub worker: Vec<WorkerGauss>,
    /// Potential points.
    pub points: Vec<LinkPoint>,
    /// Initial guess, if the spec had one.
    pub guess: Option<Vec<Vector2<f64>>>,
}

impl OwnedProblem {
    /// The borrowed view.
    pub fn problem(&self) -> Problem<'_> {
        Problem {
            arm: &self.arm,
            cost: &self.cost,
            dt: self.dt,
            q0: self.q0,
            target: self.target,
            worker: &self.worker,
            points: &self.points,
        }
    }
}

impl ProblemSpec {
    /// Unpacks the spec; errors when its parts disagree in length.
    pub fn unpack(&self) -> Result<OwnedProblem, PlanError> {
        if self.worker_mean.len() < self.n || self.worker_info.len() < self.n {
            return Err(PlanError::ShortPrediction {
                steps: self.n,
                predictions: self.worker_mean.len().min(self.worker_info.len()),
            });
        }
        let worker = self
            .worker_mean
            .iter()
            .zip(&self.worker_info)
            .map(|(m, i)| WorkerGauss {
                mean: Vector2::from(*m),
                info: Matrix2::new(i[0], i[1], i[2], i[3]),
            })
            .collect();
        let owned = OwnedProblem {
            arm: Arm::from_constants(Vector2::from(self.base), self.lengths, self.inertia),
            cost: self.cost,
            dt: self.dt,
            n: self.n,
            q0: State::from(self.q0),
            target: Vector2::from(self.target),
            worker,
            points: self
                .points
                .iter()
                .map(|&(link, along_m)| LinkPoint { link, along_m })
                .collect(),
            guess: self
                .guess
                .as_ref()
                .map(|g| g.iter().map(|u| Vector2::from(*u)).collect()),
        };
        owned.problem().check(self.n)?;
        Ok(owned)
    }
}

/// The potential's points: elbow and end point, plus `per_link` evenly spaced
/// interior points on each link.
pub fn potential_points(arm: &Arm, per_link: usize) -> Vec<LinkPoint> {
    let l = arm.lengths();
    let mut pts = Vec::with_capacity(2 + 2 * per_link);
    for (link, len) in l.iter().enumerate() {
        for i in 1..=per_link {
            pts.push(LinkPoint {
                link,
                along_m: len * i as f64 / (per_link + 1) as f64,
            });
        }
    }
    pts.push(arm.elbow_link_point());
    pts.push(arm.end_link_point());
    pts
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::cell::CellParams;
    use proptest::prelude::*;

    pub(crate) fn setup() -> (Arm, CostParams, Vec<LinkPoint>) {
        let cell = CellParams::default().check().expect("cell");
        let arm = Arm::from_cell(&cell);
        let cost = CostParams::from_cell(&cell);
        let pts = potential_points(&arm, 1);
        (arm, cost, pts)
    }

    /// A worker walking past the arm at 1 m/s with growing uncertainty.
    pub(crate) fn walking_worker(n: usize, dt: f64) -> Vec<WorkerGauss> {
        (0..n)
            .map(|k| {
                let t = (k + 1) as f64 * dt;
                let s = 0.05 + 0.1 * t;
                WorkerGauss {
                    mean: Vector2::new(-0.8 + t, 0.95),
                    info: Matrix2::new(1.0 / (s * s), 0.0, 0.0, 1.0 / (0.5 * s * s)),
                }
            })
            .collect()
    }

    #[test]
    fn cost_parts_by_hand_at_rest_on_target() {
        let (arm, mut cost, pts) = setup();
        cost.w = 0.0;
        let q0 = State::new(0.3, 0.8, 0.0, 0.0);
        let target = arm.end_point(&Vector2::new(0.3, 0.8));
        let worker = walking_worker(10, 0.03);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0,
            target,
            worker: &worker,
            points: &pts,
        };
        let u = vec![Vector2::zeros(); 10];
        let mut x = vec![State::zeros(); 11];
        let c = p.cost(&u, &mut x);
        assert_eq!(
            c,
            CostParts::default(),
            "at rest on the target nothing costs"
        );
        // Torque that accelerates joint 1 at 2*pi rad/s^2 for one step: the
        // acceleration hinge is 1/2 * 1000 * (2pi - pi)^2.
        let mut u2 = u.clone();
        u2[0] = arm.inverse_dynamics(&q0, &Vector2::new(2.0 * std::f64::consts::PI, 0.0));
        let c = p.cost(&u2, &mut x);
        let want = 0.5 * 1000.0 * std::f64::consts::PI.powi(2);
        assert!(
            (c.acceleration - want).abs() < 1e-6 * want,
            "{} vs {want}",
            c.acceleration
        );
        assert!(c.terminal > 0.0);
        // Potential: one point at D_M = 2 from a unit-information worker, w = 10.
        cost.w = 10.0;
        let one = [arm.end_link_point()];
        let g = vec![
            WorkerGauss {
                mean: target + Vector2::new(2.0, 0.0),
                info: Matrix2::identity()
            };
            10
        ];
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0,
            target,
            worker: &g,
            points: &one,
        };
        let c = p.cost(&u, &mut x);
        assert!(
            (c.potential - 10.0 * 10.0 / 2.0).abs() < 1e-9,
            "{}",
            c.potential
        );
        // Bounded below d_min.
        let g = vec![
            WorkerGauss {
                mean: target,
                info: Matrix2::identity()
            };
            10
        ];
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0,
            target,
            worker: &g,
            points: &one,
        };
        let c = p.cost(&u, &mut x);
        assert!((c.potential - 10.0 * 10.0 / cost.d_min).abs() < 1e-9);
    }

    #[test]
    fn out_of_reach_target_is_an_error() {
        let (arm, cost, pts) = setup();
        let worker = walking_worker(5, 0.03);
        let p = Problem {
            arm: &arm,
            cost: &cost,
            dt: 0.03,
            q0: State::zeros(),
            target: Vector2::new(1.5, 0.0),
            worker: &worker,
            points: &pts,
        };
        let e = p.check(5).expect_err("out of reach");
        assert!(e.to_string().contains("outside its reach"), "{e}");
        assert!(p.check(6).is_err());
    }

    /// Uniform numbers in [-1, 1) from a 64-bit LCG seeded with `seed` (the
    /// property tests' controls, reproducible from the case's seed).
    pub(crate) fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The line search's bounded J: None only when the whole J is above
        /// the bound, and otherwise the unbounded J to the bit.
        #[test]
        fn bounded_cost_is_exact(
            t1 in -2.5..2.5f64, t2 in 0.3..2.4f64, seed in 0u64..1000, n in 1usize..25,
            w in prop_oneof![Just(0.0), Just(100.0)], sep in any::<bool>(),
            factor in prop_oneof![Just(0.0), Just(1.0), 0.01..2.0f64],
        ) {
            let (arm, mut cost, pts) = setup();
            cost.w = w;
            cost.separation = sep.then_some(Separation { distance_m: 0.9, weight: 1e3 });
            let dt = 0.03;
            let worker = walking_worker(n, dt);
            let p = Problem { arm: &arm, cost: &cost, dt, q0: State::new(t1, t2, 0.0, 0.0),
                target: Vector2::new(0.6, 0.45), worker: &worker, points: &pts };
            let mut rnd = uniform(seed);
            let a: Vec<Vector2<f64>> = (0..n).map(|_| Vector2::new(8.0 * rnd(), 8.0 * rnd())).collect();
            let mut x = vec![State::zeros(); n + 1];
            p.rollout_acc(&a, &mut x);
            let mut t_full = vec![Trig::default(); n + 1];
            let full = p.cost_of_acc_trig(&a, &x, Some(&mut t_full));
            let bound = factor * full.total();
            let mut t_b = vec![Trig::default(); n + 1];
            match p.cost_of_acc_below(&a, &x, Some(&mut t_b), bound) {
                // (Not cut does not mean below: the terminal cost is added
                // after the last check; the caller compares the total.)
                Some(b) => {
                    prop_assert_eq!(b, full);
                    prop_assert_eq!(&t_b, &t_full);
                }
                None => prop_assert!(full.total() > bound, "{} <= {bound} but cut", full.total()),
            }
            // A bound at the whole J itself never cuts.
            prop_assert_eq!(p.cost_of_acc_below(&a, &x, None, full.total()), Some(full));
        }

        #[test]
        fn adjoint_gradient_matches_central_differences(
            t1 in -2.5..2.5f64, t2 in 0.3..2.4f64, d1 in -2.0..2.0f64, d2 in -2.0..2.0f64,
            seed in 0u64..1000, n in 2usize..25, w in prop_oneof![Just(0.0), Just(100.0)],
            sep in any::<bool>(),
        ) {
            let (arm, mut cost, pts) = setup();
            cost.w = w;
            // A separation large enough to be active for the walking worker.
            cost.separation = sep.then_some(Separation { distance_m: 0.9, weight: 1e3 });
            let dt = 0.03;
            let worker = walking_worker(n, dt);
            let p = Problem { arm: &arm, cost: &cost, dt, q0: State::new(t1, t2, d1, d2),
                target: Vector2::new(0.6, 0.45), worker: &worker, points: &pts };
            // Torques large enough to make the speed and acceleration hinges active.
            let mut rnd = uniform(seed);
            let u: Vec<Vector2<f64>> = (0..n).map(|_| Vector2::new(6.0 * rnd(), 3.0 * rnd())).collect();
            let mut x = vec![State::zeros(); n + 1];
            p.rollout(&u, &mut x);
            let mut g = vec![Vector2::zeros(); n];
            let parts = p.gradient(&u, &x, &mut g);
            prop_assert!((parts.total() - p.cost(&u, &mut x).total()).abs() < 1e-9 * (1.0 + parts.total()));
            let scale = g.iter().map(|v| v.abs().max()).fold(1.0, f64::max);
            // The same gradient from the smooth terms' cached state gradients.
            let sx: Vec<Vector4<f64>> = (0..=n)
                .map(|k| p.smooth_derivs(k, n, &x[k], &p.trig(&x[k])).lx)
                .collect();
            let mut g2 = vec![Vector2::zeros(); n];
            p.gradient_from_smooth(&u, &x, &sx, &mut g2);
            for k in 0..n {
                prop_assert!((g[k] - g2[k]).abs().max() < 1e-12 * scale,
                    "k {k}: {:?} vs {:?}", g[k], g2[k]);
            }
            for k in 0..n {
                for j in 0..2 {
                    let h = 1e-6;
                    let mut up = u.clone(); up[k][j] += h;
                    let mut um = u.clone(); um[k][j] -= h;
                    let fd = (p.cost(&up, &mut x).total() - p.cost(&um, &mut x).total()) / (2.0 * h);
                    prop_assert!((g[k][j] - fd).abs() < 1e-5 * scale,
                        "k {k} j {j}: adjoint {} vs FD {fd} (scale {scale})", g[k][j]);
                }
            }
        }
    }
}
