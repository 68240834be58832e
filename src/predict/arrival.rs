//! Predicted arrival T_a at the next working position (eq. 42), the delivery
//! target (eq. 43) and the optimisation length T_o (docs/model.md, reading 10), pure.

use super::gmr::Step;
use super::working::WorkingPositionModel;
use crate::cell::Cell;
use nalgebra::Vector2;

/// Eq. 42: the first step k in 1..=T_p whose predicted mean satisfies the
/// arrival condition of working position `task`: D_M^2(mu_k; mu_task,
/// Sigma_task) < a_th,2(alpha) (a_M, docs/model.md, reading 10) and the predicted speed
/// |mu_k - mu_{k-1}| / dt < v_th, with mu_0 the current observed position.
pub fn predicted_arrival(
    working: &WorkingPositionModel,
    task: usize,
    current: &Vector2<f64>,
    rollout: &[Step],
) -> Option<usize> {
    let c = working.components().get(task)?;
    let mut prev = *current;
    for (k, s) in rollout.iter().enumerate() {
        if c.gauss.mahalanobis2(&s.mean) < working.threshold()
            && working.is_stationary(&s.mean, &prev)
        {
            return Some(k + 1);
        }
        prev = s.mean;
    }
    None
}

/// Eq. 43: x_target,i = mu_task,i (learned) + x_offset,i; None where the cell
/// delivers nothing (Start).
pub fn delivery_target(
    working: &WorkingPositionModel,
    cell: &Cell,
    task: usize,
) -> Option<Vector2<f64>> {
    let offset = cell.positions().get(task)?.delivery_offset?;
    Some(working.components().get(task)?.gauss.mean() + offset)
}

/// T_o (docs/model.md, reading 10): T_a when an arrival is predicted, never below the
/// floor; the floor when the worker is already at the task; T_p when no arrival
/// is predicted within the horizon.
pub fn optimisation_length(
    arrival: Option<usize>,
    at_task: bool,
    floor: usize,
    t_p: usize,
) -> usize {
    if at_task {
        return floor.min(t_p);
    }
    match arrival {
        Some(k) => k.clamp(floor.min(t_p), t_p),
        None => t_p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::CellParams;
    use nalgebra::Matrix2;

    #[test]
    fn arrival_by_hand_on_a_decelerating_walk() {
        let cell = CellParams::default().check().expect("cell");
        let w = WorkingPositionModel::from_cell(&cell).expect("model");
        let t1 = cell.positions()[1].position;
        // Walk towards Task 1 along x: 0.6 m away, 3 cm/step (1 m/s) for 15 steps,
        // then stand 5 mm short of the position.
        let start = t1 - Vector2::new(0.6, 0.0);
        let mut steps = Vec::new();
        for k in 1..=30 {
            let x = if k <= 15 {
                start.x + 0.03 * k as f64
            } else {
                t1.x - 0.005
            };
            steps.push(Step {
                mean: Vector2::new(x, t1.y),
                cov: Matrix2::identity() * 1e-4,
            });
        }
        // sigma_ini 0.1 m: D^2 < 5.99 within 0.245 m, but the walk is at 1 m/s > v_th
        // until it stops: step 16 still jumps 0.145 m, step 17 moves 0.
        assert_eq!(predicted_arrival(&w, 1, &start, &steps), Some(17));
        assert_eq!(
            predicted_arrival(&w, 2, &start, &steps),
            None,
            "never near Task 2"
        );
        let target = delivery_target(&w, &cell, 1).expect("target");
        assert!((target - Vector2::new(0.6, 0.45)).norm() < 1e-12);
        assert_eq!(
            delivery_target(&w, &cell, 0),
            None,
            "nothing delivered at Start"
        );
    }

    #[test]
    fn optimisation_length_rules() {
        assert_eq!(optimisation_length(Some(30), false, 5, 70), 30);
        assert_eq!(optimisation_length(Some(2), false, 5, 70), 5);
        assert_eq!(optimisation_length(None, false, 5, 70), 70);
        assert_eq!(optimisation_length(Some(30), true, 5, 70), 5);
    }
}
