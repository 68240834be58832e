//! Deliveries from the log: when each person stood at a working position
//! (eq. 3 on the recorded track), when the recorded robot's end point came
//! to rest at that position's delivery target, and so the waiting time and
//! the missed deliveries, without any simulation. Pure.
//!
//! - A **visit** runs from the first to the last of a person's samples
//!   that eq. 3 places at one working position (stationary over the speed
//!   window and inside the position's Mahalanobis gate) before it places
//!   them at another; samples in between that eq. 3 places nowhere (a sway
//!   above v_th) do not end it, a gap in the track does. Visits shorter
//!   than `dwell_s` do not count.
//! - The robot is **at a target** while its end point is within
//!   `target_tolerance_m` of the target and its speed is below
//!   `rest_speed_m_s` (the simulation's own rule for a finished movement),
//!   judged at every joint sample; at a local minimum of the sampled speed
//!   the bend of the velocity between samples (its second difference / 8)
//!   is allowed for the sampling (a robot that touches rest at the target
//!   and turns back between two 125 Hz samples still counts; a monotone or
//!   hovering approach does not arrive early).
//!   Its **movement** to the target starts at the last such moment before
//!   it got there at which it was at rest elsewhere (or the first sample).
//! - A visit to a position with a delivery target is **served** by the
//!   first stay of the robot at that target overlapping the visit; the
//!   waiting time is the robot's arrival minus the person's, at least 0
//!   (the robot there first). A visit without one is **missed**; the
//!   robot's late arrival (after the person left, before the person's next
//!   visit ended) is kept with it.

use super::{Robot, Row};
use crate::predict::working::WorkingPositionModel;
use nalgebra::Vector2;

/// A person at a working position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Visit {
    /// Working position (the cell's order).
    pub position: usize,
    /// First sample there, ns.
    pub start_ns: i64,
    /// Last sample there, ns.
    pub end_ns: i64,
}

/// The person's visits, in time order: from the first to the last sample eq.
/// 3 places at one position until it places one at another, lasting at least
/// `min_dwell_ns`; samples more than `max_gap_ns` apart end a visit (and the
/// speed window restarts after a gap, as in the simulation).
pub fn visits(
    pts: &[(i64, [f64; 2])],
    working: &WorkingPositionModel,
    max_gap_ns: i64,
    min_dwell_ns: i64,
) -> Vec<Visit> {
    let mut out = Vec::new();
    let mut open: Option<Visit> = None;
    let mut seg_start = 0usize;
    let close = |v: Option<Visit>, out: &mut Vec<Visit>| {
        if let Some(v) = v.filter(|v| v.end_ns - v.start_ns >= min_dwell_ns) {
            out.push(v);
        }
    };
    for (k, &(t, xy)) in pts.iter().enumerate() {
        if k > 0 && t - pts[k - 1].0 > max_gap_ns {
            seg_start = k;
            close(open.take(), &mut out);
        }
        let i = k - seg_start;
        let task = if i == 0 {
            None
        } else {
            let back = working.speed_window().min(i);
            working.estimate_over(&Vector2::from(xy), &Vector2::from(pts[k - back].1), back)
        };
        // Samples eq. 3 does not place (a sway above v_th) do not end a
        // visit: the next position does.
        match (task, open.as_mut()) {
            (Some(p), Some(v)) if v.position == p => v.end_ns = t,
            (Some(p), _) => {
                close(open.take(), &mut out);
                open = Some(Visit {
                    position: p,
                    start_ns: t,
                    end_ns: t,
                });
            }
            (None, _) => {}
        }
    }
    close(open, &mut out);
    out
}

/// The robot at rest at a delivery target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stay {
    /// Working position whose target it is.
    pub position: usize,
    /// First joint sample there (the arrival), ns.
    pub start_ns: i64,
    /// Last joint sample there, ns.
    pub end_ns: i64,
    /// The movement there started, ns: the last sample at rest elsewhere
    /// before the arrival (or the first sample).
    pub moved_ns: i64,
}

/// What counts as arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// End point within this distance of the target, m.
    pub tolerance_m: f64,
    /// End-point speed below this, m/s.
    pub rest_speed_m_s: f64,
}

/// The robot's stays at the `targets` ((position, target point)), in time
/// order, judged at every joint sample (those across a gap longer than
/// `max_gap_ns` skipped).
///
/// Rest is judged at the sampling's resolution: a sample whose end-point
/// speed is below `rest_speed_m_s`, or a local minimum of the sampled speeds
/// below it plus |v(k+1) - 2 v(k) + v(k-1)| / 8, how far the velocity's
/// parabola through the three samples bends away from them between samples
/// (a movement that touches rest at the target and turns back between two
/// 125 Hz samples, as the simulated robot does when the worker has already
/// waited, reaches rest between them). A monotone or slowly hovering
/// approach is judged by its samples alone.
pub fn stays(
    robot: &Robot<'_>,
    targets: &[(usize, Vector2<f64>)],
    rule: Arrival,
    max_gap_ns: i64,
) -> Vec<Stay> {
    let states: Vec<(i64, Vector2<f64>, Vector2<f64>)> = robot
        .times()
        .iter()
        .filter_map(|&t| {
            let (end, v) = robot.at(t, max_gap_ns)?.end();
            Some((t, end, v))
        })
        .collect();
    let mut out: Vec<Stay> = Vec::new();
    let mut last_rest: Option<i64> = states.first().map(|s| s.0);
    let mut open: Option<Stay> = None;
    for (k, &(t, end, v)) in states.iter().enumerate() {
        let speed = v.norm();
        let near = |j: usize| {
            states
                .get(j)
                .filter(|s| (s.0 - t).abs() <= max_gap_ns)
                .map(|s| s.2)
        };
        let (prev, next) = (k.checked_sub(1).and_then(near), near(k + 1));
        let dip = match (prev, next) {
            (Some(p), Some(n)) if speed <= p.norm() && speed <= n.norm() => {
                (n - 2.0 * v + p).norm() / 8.0
            }
            _ => 0.0,
        };
        let at_rest = speed < rule.rest_speed_m_s + dip;
        let at = at_rest
            .then(|| {
                targets
                    .iter()
                    .find(|(_, g)| (end - g).norm() < rule.tolerance_m)
                    .map(|(p, _)| *p)
            })
            .flatten();
        match (at, open.as_mut()) {
            (Some(p), Some(s)) if s.position == p => s.end_ns = t,
            (Some(p), _) => {
                if let Some(s) = open.take() {
                    out.push(s);
                }
                open = Some(Stay {
                    position: p,
                    start_ns: t,
                    end_ns: t,
                    moved_ns: last_rest.unwrap_or(t),
                });
            }
            (None, _) => {
                if let Some(s) = open.take() {
                    out.push(s);
                }
            }
        }
        // Rest anywhere, a target included, is where the next movement starts.
        if at_rest {
            last_rest = Some(t);
        }
    }
    out.extend(open);
    out
}

/// One delivery as the log shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// The person served.
    pub person: String,
    /// The working position the person came from (None for the first visit).
    pub from: Option<usize>,
    /// The working position delivered to.
    pub to: usize,
    /// The person's arrival there (eq. 3), ns.
    pub worker_arrived_ns: i64,
    /// The person's last sample there, ns.
    pub worker_left_ns: i64,
    /// The robot's movement to the target started, ns.
    pub robot_moved_ns: Option<i64>,
    /// The robot's arrival at rest at the target, ns (for a missed
    /// delivery: its late arrival after the person left, if it came before
    /// the person's next visit ended).
    pub robot_reached_ns: Option<i64>,
    /// Robot arrival - person arrival, at least 0, s (None when missed).
    pub waiting_s: Option<f64>,
    /// The person left before the robot arrived.
    pub missed: bool,
    /// The smallest separation (link segments, radii off) from the robot's
    /// movement start (the person's arrival when missed) to its arrival
    /// (the person's departure when missed), m; None without audited samples.
    pub min_separation_m: Option<f64>,
    /// The smallest end-point-to-person distance over the same span, m.
    pub min_end_distance_m: Option<f64>,
}

/// The deliveries to `person`'s `visits` of positions that have a target,
/// served by the robot's `stays`, with the minimum distances from the
/// person's audit `rows` (time order).
pub fn deliveries(
    person: &str,
    visits: &[Visit],
    stays: &[Stay],
    has_target: &dyn Fn(usize) -> bool,
    rows: &[&Row],
) -> Vec<Delivery> {
    let mut out = Vec::new();
    for (k, v) in visits.iter().enumerate() {
        if !has_target(v.position) {
            continue;
        }
        let stay = stays
            .iter()
            .find(|s| s.position == v.position && s.start_ns <= v.end_ns && s.end_ns >= v.start_ns);
        // Missed: the robot may still have come, after the person left and
        // before the person's next visit ended.
        let until = visits.get(k + 1).map_or(i64::MAX, |n| n.end_ns);
        let late = stay.is_none().then(|| {
            stays
                .iter()
                .find(|s| s.position == v.position && s.start_ns > v.end_ns && s.start_ns <= until)
        });
        let (from_ns, to_ns) = match stay {
            Some(s) => (s.moved_ns.min(v.start_ns), s.start_ns),
            None => (v.start_ns, v.end_ns),
        };
        let span: Vec<&&Row> = rows
            .iter()
            .filter(|r| r.t_ns >= from_ns && r.t_ns <= to_ns)
            .collect();
        let min = |g: fn(&Row) -> f64| span.iter().map(|r| g(r)).min_by(f64::total_cmp);
        out.push(Delivery {
            person: person.to_string(),
            from: k.checked_sub(1).map(|j| visits[j].position),
            to: v.position,
            worker_arrived_ns: v.start_ns,
            worker_left_ns: v.end_ns,
            robot_moved_ns: stay.or(late.flatten()).map(|s| s.moved_ns),
            robot_reached_ns: stay.or(late.flatten()).map(|s| s.start_ns),
            waiting_s: stay.map(|s| ((s.start_ns - v.start_ns) as f64 * 1e-9).max(0.0)),
            missed: stay.is_none(),
            min_separation_m: min(|r| r.separation_m),
            min_end_distance_m: min(|r| r.end_distance_m),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::Arm;
    use crate::audit::Joints;
    use crate::cell::CellParams;

    fn cell() -> crate::cell::Cell {
        CellParams::default().check().expect("cell")
    }

    /// A person at 33 Hz: 1 s at Start, a walk, 2 s at the first task,
    /// 0.05 s at the second (too short), gone.
    #[test]
    fn visits_by_hand() {
        let c = cell();
        let w = WorkingPositionModel::from_cell(&c).expect("model");
        let pos: Vec<[f64; 2]> = c
            .positions()
            .iter()
            .map(|p| [p.position.x, p.position.y])
            .collect();
        let dt = 30_000_000i64;
        let mut pts: Vec<(i64, [f64; 2])> = Vec::new();
        let put = |p: [f64; 2], n: usize, pts: &mut Vec<(i64, [f64; 2])>| {
            for _ in 0..n {
                let t = pts.last().map_or(0, |l| l.0 + dt);
                pts.push((t, p));
            }
        };
        put(pos[0], 34, &mut pts);
        // A straight walk at 1 m/s to the first task.
        let (a, b) = (Vector2::from(pos[0]), Vector2::from(pos[1]));
        let n = ((b - a).norm() / 0.03).ceil() as usize;
        for k in 1..n {
            let p = a + (b - a) * (k as f64 / n as f64);
            put([p.x, p.y], 1, &mut pts);
        }
        let task_start = pts.last().map_or(0, |l| l.0 + dt);
        put(pos[1], 67, &mut pts);
        let t = pts.last().map_or(0, |l| l.0 + dt);
        let v = visits(&pts, &w, 150_000_000, 100_000_000);
        assert_eq!(v.len(), 2, "{v:?}");
        assert_eq!(
            (v[0].position, v[0].start_ns),
            (0, dt),
            "sample 0 has no speed"
        );
        assert_eq!(v[1].position, 1);
        // Stationary over the speed window once the walk has ended.
        let k = w.speed_window() as i64;
        assert!(
            v[1].start_ns > task_start && v[1].start_ns <= task_start + k * dt,
            "{v:?}"
        );
        assert_eq!(v[1].end_ns, t - dt);
    }

    /// An arm swinging to a target and resting there: one stay, its
    /// movement start the last rest before.
    #[test]
    fn stays_and_deliveries_by_hand() {
        let c = cell();
        let arm = Arm::from_cell(&c);
        // Joint 1 from 0 to 1 rad over 1 s (smoothstep), at 125 Hz; held
        // 0.5 s before and 1 s after.
        let mut j = Joints::default();
        let mut qd = Vec::new();
        for k in 0..=313 {
            let t = k as f64 * 0.008;
            let s = ((t - 0.5) / 1.0).clamp(0.0, 1.0);
            let q1 = s * s * (3.0 - 2.0 * s);
            let dq1 = if (0.0..1.0).contains(&s) {
                6.0 * s * (1.0 - s)
            } else {
                0.0
            };
            j.t_ns.push(k * 8_000_000);
            j.q.push([q1, 0.5]);
            qd.push([dq1, 0.0]);
        }
        j.qd = Some(qd);
        let goal = arm.end_point(&Vector2::new(1.0, 0.5));
        let rule = Arrival {
            tolerance_m: 0.05,
            rest_speed_m_s: 0.02,
        };
        let s = stays(&Robot::Arm(&arm, &j), &[(2, goal)], rule, 100_000_000);
        assert_eq!(s.len(), 1, "{s:?}");
        assert_eq!(s[0].position, 2);
        // At rest before 0.5 s: the last rest sample is 0.496 s (k = 62)
        // or, the speed being below 0.02 m/s just after the start, a little
        // later; arrival once the speed is below 0.02 m/s within 5 cm.
        assert!(
            s[0].moved_ns >= 496_000_000 && s[0].moved_ns < 560_000_000,
            "{s:?}"
        );
        assert!(
            s[0].start_ns > 1_300_000_000 && s[0].start_ns <= 1_504_000_000,
            "{s:?}"
        );
        assert_eq!(s[0].end_ns, 313 * 8_000_000);
        // The person at position 2 from 1.0 s: waiting = arrival - 1.0 s.
        let v = [
            Visit {
                position: 0,
                start_ns: 0,
                end_ns: 400_000_000,
            },
            Visit {
                position: 2,
                start_ns: 1_000_000_000,
                end_ns: 2_400_000_000,
            },
            Visit {
                position: 3,
                start_ns: 2_450_000_000,
                end_ns: 2_500_000_000,
            },
        ];
        let has = |p: usize| p >= 1;
        let d = deliveries("w", &v, &s, &has, &[]);
        assert_eq!(d.len(), 2, "{d:?}");
        assert_eq!((d[0].from, d[0].to, d[0].missed), (Some(0), 2, false));
        let wait = (s[0].start_ns - 1_000_000_000) as f64 * 1e-9;
        assert!((d[0].waiting_s.expect("served") - wait).abs() < 1e-12);
        assert!(d[1].missed && d[1].waiting_s.is_none() && d[1].robot_reached_ns.is_none());
        // The robot arriving after the person left: missed, the late
        // arrival kept.
        let gone = [Visit {
            position: 2,
            start_ns: 300_000_000,
            end_ns: 900_000_000,
        }];
        let l = deliveries("w", &gone, &s, &has, &[]);
        assert!(l[0].missed && l[0].waiting_s.is_none());
        assert_eq!(l[0].robot_reached_ns, Some(s[0].start_ns));
        assert_eq!(d[1].min_separation_m, None);
        // The robot there before the person: waiting 0.
        let late = [Visit {
            position: 2,
            start_ns: 2_000_000_000,
            end_ns: 2_400_000_000,
        }];
        assert_eq!(
            deliveries("w", &late, &s, &has, &[])[0].waiting_s,
            Some(0.0)
        );
    }
}
