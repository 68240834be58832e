//! Running a learned predictor causally over a trial, as it would run online:
//! at every grid step t it sees only observations up to t, estimates the task
//! (eq. 3), rolls out T_p steps, predicts the arrival at the next working
//! position (eq. 42) and scores the observation against the prediction made one
//! step earlier (abnormality, h = 1). Pure: returns columns for the
//! trajectory file and the per-trial metrics.

use super::arrival::predicted_arrival;
use super::gmr::Step;
use super::model::{Accuracy, Forecaster, Predictor};
use crate::cell::Cell;
use crate::track::Resampled;
use nalgebra::Vector2;
use serde::Serialize;

/// The trajectory table of one trial: one row per (anchor step, step ahead).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TrajectoryColumns {
    /// Anchor time, s from the recording's first sample.
    pub t_s: Vec<f64>,
    /// Steps ahead, 1..=T_p.
    pub step: Vec<u32>,
    /// Predicted mean x, m.
    pub mean_x: Vec<f64>,
    /// Predicted mean y, m.
    pub mean_y: Vec<f64>,
    /// Covariance xx, m^2.
    pub cov_xx: Vec<f64>,
    /// Covariance xy, m^2.
    pub cov_xy: Vec<f64>,
    /// Covariance yy, m^2.
    pub cov_yy: Vec<f64>,
    /// Observed x at the predicted time, where observed.
    pub truth_x: Vec<Option<f64>>,
    /// Observed y at the predicted time, where observed.
    pub truth_y: Vec<Option<f64>>,
    /// Task estimated at the anchor (working-position index), if any.
    pub task: Vec<Option<u32>>,
    /// Predicted arrival at the next working position, steps, if within T_p.
    pub t_a_steps: Vec<Option<u32>>,
    /// Abnormality at the anchor: D_M^2 of the observation under the
    /// prediction made one step earlier.
    pub abnormality_d2: Vec<Option<f64>>,
}

/// Task-detection counts against ground truth, per grid step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Detection {
    /// Estimated task equals the true task.
    pub true_positive: u64,
    /// A task estimated where the truth is another task or none.
    pub false_positive: u64,
    /// A true task not (or wrongly) estimated.
    pub false_negative: u64,
}

impl Detection {
    /// TP / (TP + FP).
    pub fn precision(&self) -> f64 {
        self.true_positive as f64 / (self.true_positive + self.false_positive).max(1) as f64
    }
    /// TP / (TP + FN).
    pub fn recall(&self) -> f64 {
        self.true_positive as f64 / (self.true_positive + self.false_negative).max(1) as f64
    }
}

/// What a causal run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineRun {
    /// Rows for the trajectory file (every `table_stride`-th anchor).
    pub table: TrajectoryColumns,
    /// Accuracy of the forecaster over all anchors.
    pub accuracy: Accuracy,
    /// Abnormality D_M^2 (h = 1) per scored step.
    pub abnormality: Vec<f64>,
    /// Task detection against the ground truth, if given.
    pub detection: Option<Detection>,
}

/// The predictor as it runs online, one grid step at a time: task estimation
/// (eq. 3) with the cycle bookkeeping (which working position comes next),
/// the T_p-step rollout from the observed history and the predicted arrival
/// at the next working position (eq. 42). Used by [`run`], the planner's
/// replay and the closed loop.
#[derive(Debug, Clone)]
pub struct OnlinePredictor {
    cycle: Vec<usize>,
    cycle_pos: usize,
    recent: Vec<Vector2<f64>>,
    out: Vec<Step>,
    need: usize,
    arrival: Option<usize>,
}

impl OnlinePredictor {
    /// A predictor at the start of a cycle, for a forecaster needing
    /// `history_len` positions.
    pub fn new(cell: &Cell, history_len: usize) -> Self {
        let need = history_len.max(2);
        Self {
            cycle: cell.cycle(),
            cycle_pos: 0,
            recent: vec![Vector2::zeros(); need],
            out: vec![Step::default(); cell.params().predictor.t_p_steps],
            need,
            arrival: None,
        }
    }

    /// Eq. 3 at step t of a segment's points (speed over the working model's
    /// window); advances the cycle when the worker reaches a later position.
    pub fn observe(&mut self, predictor: &Predictor, p: &[[f64; 2]], t: usize) -> Option<usize> {
        if t == 0 {
            return None;
        }
        let x = Vector2::from(p[t]);
        let k = predictor.working.speed_window().min(t);
        let task = predictor
            .working
            .estimate_over(&x, &Vector2::from(p[t - k]), k);
        if let Some(i) = task {
            if let Some(k) = self.cycle.iter().skip(self.cycle_pos).position(|&c| c == i) {
                self.cycle_pos += k;
            }
        }
        task
    }

    /// Rolls out from the history ending at step t and predicts the arrival
    /// at the next working position; false (nothing forecast) until the
    /// segment has enough history. The result is in [`Self::rollout`].
    pub fn forecast(
        &mut self,
        predictor: &Predictor,
        f: &mut dyn Forecaster,
        p: &[[f64; 2]],
        t: usize,
    ) -> bool {
        if t + 1 < self.need {
            self.arrival = None;
            return false;
        }
        for (k, r) in self.recent.iter_mut().enumerate() {
            *r = Vector2::from(p[t - k]);
        }
        f.forecast(&self.recent, &mut self.out);
        let x = Vector2::from(p[t]);
        self.arrival = self
            .next_position()
            .and_then(|n| predicted_arrival(&predictor.working, n, &x, &self.out));
        true
    }

    /// The last rollout (T_p steps; element k-1 is k steps ahead).
    pub fn rollout(&self) -> &[Step] {
        &self.out
    }

    /// The working position after the last one reached, if the cycle goes on.
    pub fn next_position(&self) -> Option<usize> {
        self.cycle.get(self.cycle_pos + 1).copied()
    }

    /// Steps of the cycle completed so far (0 at Start).
    pub fn cycle_index(&self) -> usize {
        self.cycle_pos
    }

    /// The working position at step `c` of the cycle.
    pub fn cycle_position(&self, c: usize) -> Option<usize> {
        self.cycle.get(c).copied()
    }

    /// The last working position reached (Start before the first).
    pub fn last_position(&self) -> usize {
        self.cycle[self.cycle_pos]
    }

    /// T_a of the last forecast, steps.
    pub fn arrival(&self) -> Option<usize> {
        self.arrival
    }
}

/// Runs `f` causally over `track`. `truth_task(t_s)` gives the true working
/// position at a time (None: walking); pass None when there is no ground truth.
pub fn run(
    predictor: &Predictor,
    f: &mut dyn Forecaster,
    track: &Resampled,
    cell: &Cell,
    truth_task: Option<&dyn Fn(f64) -> Option<usize>>,
    table_stride: usize,
) -> OnlineRun {
    let t_p = cell.params().predictor.t_p_steps;
    let mut acc = Accuracy::new(t_p, track.dt_s).with_regions(f.regions());
    let mut table = TrajectoryColumns::default();
    let mut op = OnlinePredictor::new(cell, f.history_len());
    let mut abnormality = Vec::new();
    let mut det = Detection::default();
    for seg in &track.segments {
        let p = &seg.points;
        let mut prev_pred: Option<(Step, f64)> = None;
        for t in 0..p.len() {
            let t_s = seg.t0_s + t as f64 * track.dt_s;
            let x = Vector2::from(p[t]);
            let task = op.observe(predictor, p, t);
            if let Some(tt) = truth_task {
                match (task, tt(t_s)) {
                    (Some(a), Some(b)) if a == b => det.true_positive += 1,
                    (Some(_), Some(_)) => {
                        det.false_positive += 1;
                        det.false_negative += 1;
                    }
                    (Some(_), None) => det.false_positive += 1,
                    (None, Some(_)) => det.false_negative += 1,
                    (None, None) => {}
                }
            }
            // Under the forecaster's own covariance, without an adaptive
            // inflation (which would absorb the very motion it scores).
            let abn = prev_pred.and_then(|(s, lambda): (Step, f64)| {
                let e = x - s.mean;
                s.cov
                    .try_inverse()
                    .map(|inv| (e.transpose() * inv * e)[0] * lambda)
            });
            if let Some(a) = abn {
                abnormality.push(a);
            }
            if !op.forecast(predictor, f, p, t) {
                prev_pred = None;
                continue;
            }
            let out = op.rollout();
            prev_pred = Some((out[0], f.inflation()));
            let horizon = t_p.min(p.len() - 1 - t);
            for h in 1..=horizon {
                acc.add(h, &out[h - 1], &Vector2::from(p[t + h]));
            }
            let t_a = op.arrival();
            if t % table_stride.max(1) == 0 {
                for (h, s) in out.iter().enumerate() {
                    table.t_s.push(t_s);
                    table.step.push(h as u32 + 1);
                    table.mean_x.push(s.mean.x);
                    table.mean_y.push(s.mean.y);
                    table.cov_xx.push(s.cov[(0, 0)]);
                    table.cov_xy.push(s.cov[(0, 1)]);
                    table.cov_yy.push(s.cov[(1, 1)]);
                    let tr = p.get(t + h + 1);
                    table.truth_x.push(tr.map(|v| v[0]));
                    table.truth_y.push(tr.map(|v| v[1]));
                    table.task.push(task.map(|i| i as u32));
                    table.t_a_steps.push(t_a.map(|k| k as u32));
                    table.abnormality_d2.push(abn);
                }
            }
        }
    }
    OnlineRun {
        table,
        accuracy: acc,
        abnormality,
        detection: truth_task.map(|_| det),
    }
}

/// Test track: stand at Start for `stand` steps, walk to Task 1 at 1 m/s,
/// stand there for 60 steps.
#[cfg(test)]
pub(crate) fn walk_to_task_1(cell: &Cell, stand: usize) -> Resampled {
    let (a, b) = (cell.positions()[0].position, cell.positions()[1].position);
    let dt = cell.dt_s();
    let n_walk = ((b - a).norm() / dt).round() as usize;
    let mut pts = vec![[a.x, a.y]; stand];
    for k in 1..=n_walk {
        let q = a + (b - a) * (k as f64 / n_walk as f64);
        pts.push([q.x, q.y]);
    }
    pts.extend(std::iter::repeat_n([b.x, b.y], 60));
    Resampled {
        dt_s: dt,
        segments: vec![crate::track::Segment {
            t0_s: 0.0,
            points: pts,
        }],
    }
}

/// Test setup: the default cell, [`walk_to_task_1`], a predictor learned on
/// it (4 initial units) and its moment-matching forecaster.
#[cfg(test)]
pub(crate) fn walk_fixture(
    stand: usize,
) -> (Cell, Resampled, Predictor, super::model::GmrForecaster) {
    let cell = crate::cell::CellParams::default().check().expect("cell");
    let tr = walk_to_task_1(&cell, stand);
    let settings = super::model::LearnSettings {
        init_components: 4,
        ..super::model::LearnSettings::default()
    };
    let (pred, _) = Predictor::learn(None, &tr, &cell, &settings).expect("learn");
    let f = super::model::GmrForecaster {
        compiled: pred.gmr.compile(1e-9).expect("compile"),
        mode: super::gmr::RolloutMode::MomentMatching,
    };
    (cell, tr, pred, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::model::ConstantVelocity;

    #[test]
    fn causal_run_detects_tasks_and_fills_the_table() {
        let (cell, tr, pred, mut f) = walk_fixture(60);
        let n = tr.segments[0].points.len();
        let walk_end = (n - 60) as f64 * cell.dt_s();
        let truth = |t: f64| -> Option<usize> {
            if t < 60.0 * 0.03 - 1e-9 {
                Some(0)
            } else if t >= walk_end - 1e-9 {
                Some(1)
            } else {
                None
            }
        };
        let r = run(&pred, &mut f, &tr, &cell, Some(&truth), 10);
        let d = r.detection.expect("detection");
        assert!(d.precision() > 0.95 && d.recall() > 0.9, "{d:?}");
        // Rows: every 10th anchor from t = 1 (history of 2) x 70 steps.
        let anchors = (1..n).filter(|t| t % 10 == 0).count();
        assert_eq!(r.table.t_s.len(), anchors * 70);
        assert!(
            r.table.truth_x.iter().any(|v| v.is_none()),
            "the last anchors run past the end"
        );
        // While walking towards Task 1, an arrival is predicted within T_p.
        let walking_rows = r
            .table
            .t_s
            .iter()
            .zip(&r.table.t_a_steps)
            .filter(|(t, a)| **t > 60.0 * 0.03 + 0.3 && **t < walk_end - 0.3 && a.is_some())
            .count();
        assert!(walking_rows > 0);
        assert_eq!(
            r.abnormality.len(),
            n - 3,
            "scored from t = 3: the first forecast needs d - 1 = 3 positions (t = 2)"
        );
        // A constant-velocity forecaster never decelerates, so it never predicts an arrival while walking.
        let mut cv = ConstantVelocity::fit(&[&tr], 70);
        let r = run(&pred, &mut cv, &tr, &cell, None, 10);
        assert!(r.detection.is_none());
        let walking = r
            .table
            .t_s
            .iter()
            .zip(&r.table.t_a_steps)
            .filter(|(t, a)| **t > 60.0 * 0.03 + 0.3 && **t < walk_end - 0.3 && a.is_some())
            .count();
        assert_eq!(walking, 0);
    }
}
