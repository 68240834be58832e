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
//!
//! With `walk_m` > 0 the worker first walks in: from `walk_m` before the
//! position on the line from the previous working position, at
//! [`WALK_SPEED_M_S`], then stands. The arm starts when the walk does (the
//! closed loop's delivery starts when the worker leaves the previous
//! position); the forecast is the worker's true future positions with the
//! case's standard deviation (a perfect mean), and T_o is the true remaining
//! walk (eq. 42's T_a with a perfect forecast, never below the floor), then
//! the floor. That is the regular case of Fig. 10: the waiting time after the
//! arrival and the minimum distance on the way.

use crate::arm::State;
use crate::cell::Cell;
use crate::plan::receding::Planner;
use crate::plan::solver::{SolveOptions, Unlimited};
use crate::plan::{Avoidance, PlanError};
use crate::predict::gmr::Step;
use nalgebra::Matrix2;

/// Walking speed of the walk-in, m/s.
pub const WALK_SPEED_M_S: f64 = 1.0;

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
    /// Length of the walk-in before the worker stands, m (0: standing
    /// from the start).
    pub walk_m: f64,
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
    /// When the worker arrived (the end of the walk-in), s.
    pub arrived_s: f64,
    /// Waiting: from the arrival to `delivered_s`, 0 if the arm was first, s.
    pub waiting_s: Option<f64>,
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
    if !(case.walk_m.is_finite() && case.walk_m >= 0.0) {
        return Err(bad("the walk-in", case.walk_m));
    }
    let p = cell.params();
    let worker = pos.position;
    let target = worker + dir * case.offset_m;
    let dt = cell.dt_s();
    // The walk-in, along the line from the previous working position.
    let from = case
        .position
        .checked_sub(1)
        .and_then(|i| cell.positions().get(i))
        .map(|q| q.position)
        .filter(|q| (q - worker).norm() > 0.0)
        .unwrap_or(worker - dir);
    let u = (worker - from).normalize();
    let n_walk = (case.walk_m / (WALK_SPEED_M_S * dt)).ceil() as usize;
    let worker_at = |k: usize| {
        if k >= n_walk {
            worker
        } else {
            worker - u * (case.walk_m - WALK_SPEED_M_S * dt * k as f64)
        }
    };
    let mut planner = Planner::new(cell, Avoidance::Predicted, SolveOptions::closed_loop(), 0);
    planner.set_w(case.w);
    let arm = *planner.arm();
    let t_p = p.predictor.t_p_steps;
    let floor = p.planner.t_o_floor_steps.clamp(1, t_p);
    let cov = Matrix2::identity() * (case.sigma_m * case.sigma_m);
    let mut prediction = vec![Step { mean: worker, cov }; t_p];
    let home = arm.home();
    let mut q = State::new(home.x, home.y, 0.0, 0.0);
    let steps = n_walk + (duration_s / dt).ceil() as usize;
    let (tol, rest) = (p.task.target_tolerance_m, p.task.rest_speed_m_s);
    let mut delivered_s = None;
    let mut min_end_worker_m = f64::INFINITY;
    for k in 1..=steps {
        // Step k plans from the state at k - 1 with the worker seen there.
        for (j, s) in prediction.iter_mut().enumerate() {
            s.mean = worker_at(k + j);
        }
        let t_o = n_walk.saturating_sub(k - 1).clamp(floor, t_p);
        planner.step(&q, &target, t_o, &prediction, &Unlimited)?;
        q = planner.states()[1];
        let end = arm.end_point_at(&q);
        min_end_worker_m = min_end_worker_m.min((end - worker_at(k)).norm());
        if delivered_s.is_none() && (end - target).norm() < tol && arm.end_speed_at(&q) < rest {
            delivered_s = Some(k as f64 * dt);
        }
    }
    let end = arm.end_point_at(&q);
    let arrived_s = n_walk as f64 * dt;
    Ok(Settled {
        case: *case,
        end_worker_m: (end - worker).norm(),
        end_target_m: (end - target).norm(),
        end_speed_m_s: arm.end_speed_at(&q),
        delivered_s,
        min_end_worker_m,
        arrived_s,
        waiting_s: delivered_s.map(|t| (t - arrived_s).max(0.0)),
    })
}

/// The axes of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepAxes {
    /// Walk-in lengths, m.
    pub walks_m: Vec<f64>,
    /// Worker standard deviations, m.
    pub sigmas_m: Vec<f64>,
    /// Target distances from the worker, m.
    pub offsets_m: Vec<f64>,
    /// Weights of the potential.
    pub ws: Vec<f64>,
}

/// Every combination of the axes at `position`, nested in the order of
/// [`SweepAxes`]' fields (walk outermost, w innermost).
pub fn sweep(
    cell: &Cell,
    position: usize,
    axes: &SweepAxes,
    duration_s: f64,
) -> Result<Vec<Settled>, SettleError> {
    let mut out = Vec::new();
    for &walk_m in &axes.walks_m {
        for &sigma_m in &axes.sigmas_m {
            for &offset_m in &axes.offsets_m {
                for &w in &axes.ws {
                    let case = SettleCase {
                        position,
                        offset_m,
                        w,
                        sigma_m,
                        walk_m,
                    };
                    out.push(settle(cell, &case, duration_s)?);
                }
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
            walk_m: 0.0,
        }
    }

    #[test]
    fn a_walk_in_delays_the_arrival_and_w_trades_waiting_for_distance() {
        let c = cell();
        let walk = |w| {
            let k = SettleCase {
                walk_m: 1.5,
                ..case(0.45, w, 0.1)
            };
            settle(&c, &k, 4.0).expect("settle")
        };
        let (a, b) = (walk(0.0), walk(100.0));
        // 1.5 m at 1 m/s in 30 ms steps.
        assert!((a.arrived_s - 1.5).abs() < 0.031, "{a:?}");
        assert!(a.waiting_s.is_some(), "{a:?}");
        // Fig. 10's trade: w keeps the arm farther away on the way.
        assert!(
            b.min_end_worker_m > a.min_end_worker_m + 0.01,
            "{a:?} {b:?}"
        );
        let s = settle(&c, &case(0.45, 0.0, 0.1), 4.0).expect("standing");
        assert_eq!(s.arrived_s, 0.0);
        assert_eq!(s.waiting_s, s.delivered_s);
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
