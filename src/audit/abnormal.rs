//! With a learned model (`audit --model`): the abnormality score of the
//! recorded worker over time, and the moments the paper's future-work
//! safe-stop rule would have stopped the robot. Pure.
//!
//! The score at a grid step is the squared Mahalanobis distance D_M^2 of the
//! observed position under the one-step-ahead prediction made from the
//! history up to the step before (scaled by the forecaster's inflation, as
//! the simulation's safe stop scores it). The rule is the simulation's: stop
//! once the score has stayed above a_th,2(alpha) for `after_s`, resume once
//! it has been back below for `resume_s`.

use crate::predict::gmr::Step;
use crate::predict::model::Forecaster;
use crate::track::Resampled;
use nalgebra::Vector2;

/// The one-step scores of a track: (time s, D_M^2), in time order. Steps
/// without a full history (the start of each segment) have none.
pub fn scores(f: &mut dyn Forecaster, track: &Resampled) -> Vec<(f64, f64)> {
    let need = f.history_len().max(2);
    let mut out = [Step::default()];
    let mut recent = vec![Vector2::zeros(); need];
    let mut v = Vec::new();
    for s in &track.segments {
        let p = &s.points;
        for t in need..p.len() {
            for (k, r) in recent.iter_mut().enumerate() {
                *r = Vector2::from(p[t - 1 - k]);
            }
            f.forecast(&recent, &mut out);
            let e = Vector2::from(p[t]) - out[0].mean;
            if let Some(inv) = out[0].cov.try_inverse() {
                let d2 = (e.transpose() * inv * e)[(0, 0)] * f.inflation();
                v.push((s.t0_s + t as f64 * track.dt_s, d2));
            }
        }
    }
    v
}

/// A safe stop the rule would have made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    /// The robot would have started braking, s.
    pub start_s: f64,
    /// It would have resumed, s (None: still stopped at the end).
    pub end_s: Option<f64>,
    /// The largest score while stopped.
    pub max_d2: f64,
}

/// The rule over `scores` (time order): a step more than `max_step_s` after
/// the previous one counts as a normal step in between (no score).
pub fn safe_stops(
    scores: &[(f64, f64)],
    threshold: f64,
    after_s: f64,
    resume_s: f64,
    max_step_s: f64,
) -> Vec<Stop> {
    let mut out = Vec::new();
    let (mut above, mut below): (Option<f64>, Option<f64>) = (None, None);
    let mut stopped: Option<Stop> = None;
    let mut prev: Option<f64> = None;
    for &(t, d2) in scores {
        if prev.is_some_and(|p| t - p > max_step_s) {
            above = None;
        }
        prev = Some(t);
        if d2 > threshold {
            below = None;
            let since = *above.get_or_insert(t);
            match stopped.as_mut() {
                Some(s) => s.max_d2 = s.max_d2.max(d2),
                None if t - since >= after_s => {
                    stopped = Some(Stop {
                        start_s: t,
                        end_s: None,
                        max_d2: d2,
                    })
                }
                None => {}
            }
        } else {
            above = None;
            if let Some(mut s) = stopped {
                let since = *below.get_or_insert(t);
                if t - since >= resume_s {
                    s.end_s = Some(t);
                    out.push(s);
                    stopped = None;
                    below = None;
                }
            }
        }
    }
    out.extend(stopped);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand at 1/32 s steps (exact in binary), threshold 5.99,
    /// after 0.15 s, resume 0.5 s: above from step 10 (0.3125 s), so the
    /// stop comes 5 steps (0.15625 s) later at 0.46875 s; below from step
    /// 30 (0.9375 s), resumed 16 steps (0.5 s) later at 1.4375 s.
    #[test]
    fn safe_stop_rule_by_hand() {
        let dt = 1.0 / 32.0;
        let s: Vec<(f64, f64)> = (0..100)
            .map(|k| {
                let t = k as f64 * dt;
                (
                    t,
                    if (10..30).contains(&k) {
                        20.0 + k as f64
                    } else {
                        1.0
                    },
                )
            })
            .collect();
        let st = safe_stops(&s, 5.99, 0.15, 0.5, 0.1);
        assert_eq!(st.len(), 1, "{st:?}");
        assert_eq!(st[0].start_s, 0.46875, "{st:?}");
        assert_eq!(st[0].end_s, Some(1.4375), "{st:?}");
        assert_eq!(st[0].max_d2, 49.0);
        // A gap longer than max_step_s restarts the count.
        let gap: Vec<(f64, f64)> = s
            .iter()
            .map(|&(t, d)| (if t > 0.4 { t + 1.0 } else { t }, d))
            .collect();
        let st = safe_stops(&gap, 5.99, 0.15, 0.5, 0.1);
        assert_eq!(st[0].start_s, 1.0 + 18.0 * dt, "{st:?}");
        // A short excursion (0.09 s) never stops.
        let short: Vec<(f64, f64)> = (0..20)
            .map(|k| (k as f64 * dt, if (5..8).contains(&k) { 50.0 } else { 0.0 }))
            .collect();
        assert!(safe_stops(&short, 5.99, 0.15, 0.5, 0.1).is_empty());
        // Still above at the end: an open stop.
        let open: Vec<(f64, f64)> = (0..20).map(|k| (k as f64 * dt, 50.0)).collect();
        let st = safe_stops(&open, 5.99, 0.15, 0.5, 0.1);
        assert_eq!((st.len(), st[0].end_s), (1, None));
    }
}
