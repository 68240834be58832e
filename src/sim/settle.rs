//! The paper's Fig. 10 setting as a controlled scenario: a worker standing at
//! a working position, the arm starting at rest at home and delivering to a
//! target `offset` in front of the worker (along the cell's own delivery
//! direction for that position), the potential on a Gaussian of a chosen
//! standard deviation at the worker. No prediction error, no walk, no
//! trigger: only the balance of the terminal cost (R) against the potential
//! (w) that the paper's Sec. VI-A discusses ("the coefficient R affects the
//! speed of convergence to the target position, whereas the coefficient w
//! affects the distance between the worker and the robot's endpoint").
//!
//! The planner runs as in the closed loop with the worker at the task
//! (T_o at its floor, `planner.t_o_floor_steps`), at the sensor period; the
//! arm follows each plan's next state exactly (perfect tracking: the 1 kHz
//! servo's lag is left out on purpose). After `duration_s` the end point's
//! distances to the worker and to the target are where the arm settled.

use crate::arm::State;
use crate::cell::Cell;
use crate::plan::receding::Planner;
use crate::plan::solver::{SolveOptions, Unlimited};
use crate::plan::{Avoidance, PlanError};
use crate::predict::gmr::Step;
use nalgebra::{Matrix2, Vector2};

/// One case of the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettleCase {
    /// Working position the worker stands at (index into the cell's).
    pub position: usize,
    /// Distance of the target from the worker, m.
    pub offset_m: f64,
    /// Weight of the potential.
    pub w: f64,
    /// Standard deviation of the worker Gaussian per axis, m.
    pub sigma_m: f64,
}

/// Where the arm settled in one case.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// The case.
    pub case: SettleCase,
    /// End point to worker at the end, m.
    pub end_worker_m: f64,
    /// End point to target at the end, m.
    pub end_target_m: f64,
    /// End-point speed at the end, m/s.
    pub end_speed_m_s: f64,
    /// First time the end point was within the cell's target tolerance at
    /// rest (the closed loop's end of the delivery movement), s.
    pub delivered_s: Option<f64>,
    /// Smallest end point to worker distance on the way, m.
    pub min_end_worker_m: f64,
}

/// Why a scenario cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SettleError {
    /// A parameter is out of its range.
    #[error("{0}")]
    Bad(String),
    /// The planner refused the problem.
    #[error(transparent)]
    Plan(#[from] PlanError),
}

/// Runs one case for `duration_s` (see the module docs).
pub fn settle(cell: &Cell, case: &SettleCase, duration_s: f64) -> Result<Settled, SettleError> {
    let pos = cell
        .positions()
        .get(case.position)
        .ok_or_else(|| SettleError::Bad(format!("no working position {}", case.position)))?;
    let dir = pos
        .delivery_offset
        .filter(|o| o.norm() > 0.0)
        .ok_or_else(|| {
            SettleError::Bad(format!(
                "working position {} has no delivery offset to give the direction",
                pos.name
            ))
        })?
        .normalize();
    let bad =
        |what: &str, v: f64| SettleError::Bad(format!("{what} must be >= 0 and finite, got {v}"));
    if !(case.offset_m.is_finite() && case.offset_m >= 0.0) {
        return Err(bad("the offset", case.offset_m));
    }
    if !(case.w.is_finite() && case.w >= 0.0) {
        return Err(bad("w", case.w));
    }
    if !(case.sigma_m.is_finite() && case.sigma_m > 0.0) {
        return Err(SettleError::Bad(format!(
            "sigma must be > 0 m and finite, got {}",
            case.sigma_m
        )));
    }
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(bad("the duration", duration_s));
    }
    let p = cell.params();
    let worker = pos.position;
    let target = worker + dir * case.offset_m;
    let mut planner = Planner::new(cell, Avoidance::Predicted, SolveOptions::closed_loop(), 0);
    planner.set_w(case.w);
    let arm = *planner.arm();
    let t_p = p.predictor.t_p_steps;
    let floor = p.planner.t_o_floor_steps.clamp(1, t_p);
    let prediction = vec![
        Step {
            mean: worker,
            cov: Matrix2::identity() * (case.sigma_m * case.sigma_m),
        };
        t_p
    ];
    let home = arm.home();
    let mut q = State::new(home.x, home.y, 0.0, 0.0);
    let dt = cell.dt_s();
    let steps = (duration_s / dt).ceil() as usize;
    let (tol, rest) = (p.task.target_tolerance_m, p.task.rest_speed_m_s);
    let speed = |q: &State| {
        let j = arm.jacobian(&Vector2::new(q[0], q[1]));
        (j * Vector2::new(q[2], q[3])).norm()
    };
    let mut delivered_s = None;
    let mut min_end_worker_m = f64::INFINITY;
    for k in 1..=steps {
        planner.step(&q, &target, floor, &prediction, &Unlimited)?;
        q = planner.states()[1];
        let end = arm.end_point_at(&q);
        min_end_worker_m = min_end_worker_m.min((end - worker).norm());
        if delivered_s.is_none() && (end - target).norm() < tol && speed(&q) < rest {
            delivered_s = Some(k as f64 * dt);
        }
    }
    let end = arm.end_point_at(&q);
    Ok(Settled {
        case: *case,
        end_worker_m: (end - worker).norm(),
        end_target_m: (end - target).norm(),
        end_speed_m_s: speed(&q),
        delivered_s,
        min_end_worker_m,
    })
}

/// Every combination of `offsets` x `ws` x `sigmas` at `position`, in that
/// nesting order (sigma outermost).
pub fn sweep(
    cell: &Cell,
    position: usize,
    offsets: &[f64],
    ws: &[f64],
    sigmas: &[f64],
    duration_s: f64,
) -> Result<Vec<Settled>, SettleError> {
    let mut out = Vec::with_capacity(offsets.len() * ws.len() * sigmas.len());
    for &sigma_m in sigmas {
        for &offset_m in offsets {
            for &w in ws {
                out.push(settle(
                    cell,
                    &SettleCase {
                        position,
                        offset_m,
                        w,
                        sigma_m,
                    },
                    duration_s,
                )?);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> Cell {
        crate::cell::CellParams::default().check().expect("cell")
    }

    fn case(offset_m: f64, w: f64, sigma_m: f64) -> SettleCase {
        SettleCase {
            position: 1,
            offset_m,
            w,
            sigma_m,
        }
    }

    #[test]
    fn without_the_potential_the_arm_reaches_its_target() {
        let s = settle(&cell(), &case(0.45, 0.0, 0.1), 4.0).expect("settle");
        assert!(s.end_target_m < 0.01, "{s:?}");
        assert!(s.delivered_s.is_some_and(|t| t < 3.0), "{s:?}");
        assert!((s.end_worker_m - 0.45).abs() < 0.01, "{s:?}");
    }

    #[test]
    fn a_larger_w_or_sigma_settles_farther_from_the_worker() {
        let c = cell();
        let at = |w, sigma| {
            settle(&c, &case(0.3, w, sigma), 4.0)
                .expect("settle")
                .end_worker_m
        };
        let ws = [0.0, 50.0, 100.0, 200.0];
        let d: Vec<f64> = ws.iter().map(|&w| at(w, 0.1)).collect();
        for p in d.windows(2) {
            assert!(p[1] >= p[0] - 1e-3, "not monotone in w: {d:?}");
        }
        assert!(d[3] > d[0] + 0.05, "w does not move the arm: {d:?}");
        assert!(at(100.0, 0.1) > at(100.0, 0.02) - 1e-3);
    }

    #[test]
    fn bad_cases_are_errors() {
        let c = cell();
        assert!(settle(&c, &case(-0.1, 100.0, 0.1), 1.0).is_err());
        assert!(settle(&c, &case(0.3, f64::NAN, 0.1), 1.0).is_err());
        assert!(settle(&c, &case(0.3, 100.0, 0.0), 1.0).is_err());
        let start = SettleCase {
            position: 0,
            ..case(0.3, 100.0, 0.1)
        };
        let e = settle(&c, &start, 1.0).expect_err("Start has no offset");
        assert!(e.to_string().contains("Start"), "{e}");
    }
}
