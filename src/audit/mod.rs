//! Auditing a recorded session: the recorded robot against every recorded
//! person. Pure: a joint track and person tracks in, a time series and
//! findings out.
//!
//! The robot is its two link segments (base-elbow, elbow-end point) from
//! the cell's forward kinematics, swept by the tool/tray radius (a capsule);
//! a person is a point with the body radius. Separation is the distance
//! from the person's point to the nearest point of either segment, minus
//! both radii (never a centre-to-centre shortcut).
//!
//! Speed and separation monitoring follows ISO/TS 15066:2016, 5.5.4: the
//! protective separation distance
//!
//! S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r
//!
//! with v_h the person's speed toward the robot (the standard's 1.6 m/s
//! when `ssm.human_speed = "iso"`), v_r the robot's speed toward the
//! person at its closest point (both clamped at 0 when moving apart), T_r
//! the reaction time, T_s the stopping time and S_s = v_r T_s / 2 the
//! stopping distance at constant deceleration (from `stop_time_s`, or
//! T_s = v_r / a with `stop_deceleration_m_s2`), C the intrusion distance,
//! Z_d and Z_r the person's and the robot's position uncertainties. Every
//! run of samples where the separation is below S_p is a finding.

use crate::arm::Arm;
use nalgebra::Vector2;

pub mod abnormal;
pub mod deliveries;

/// How the person's speed enters S_p.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HumanSpeed {
    /// The standard's 1.6 m/s, always (ISO 13855's walking speed).
    Iso,
    /// The measured speed toward the robot, clamped at 0.
    Measured,
}

/// The SSM constants (the cell's `[ssm]`, lengths m, times s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ssm {
    /// How v_h is taken.
    pub human_speed: HumanSpeed,
    /// T_r, s.
    pub reaction_time_s: f64,
    /// T_s when measured, s (else from the deceleration).
    pub stop_time_s: Option<f64>,
    /// The robot's stopping deceleration a, m/s^2.
    pub stop_deceleration_m_s2: f64,
    /// C, m.
    pub intrusion_m: f64,
    /// Z_d, m.
    pub human_uncertainty_m: f64,
    /// Z_r, m.
    pub robot_uncertainty_m: f64,
}

/// The standard's walking speed, m/s.
pub const ISO_HUMAN_SPEED_M_S: f64 = 1.6;

impl Ssm {
    /// S_p for a person approaching at `v_h` and a robot at `v_r` (m/s,
    /// toward each other; negative values count as 0).
    pub fn protective_distance(&self, v_h: f64, v_r: f64) -> f64 {
        let v_h = match self.human_speed {
            HumanSpeed::Iso => ISO_HUMAN_SPEED_M_S,
            HumanSpeed::Measured => v_h.max(0.0),
        };
        let v_r = v_r.max(0.0);
        let t_s = match self.stop_time_s {
            Some(t) => t,
            None => v_r / self.stop_deceleration_m_s2,
        };
        let s_s = v_r * t_s / 2.0;
        v_h * (self.reaction_time_s + t_s)
            + v_r * self.reaction_time_s
            + s_s
            + self.intrusion_m
            + self.human_uncertainty_m
            + self.robot_uncertainty_m
    }
}

/// The point of segment a-b nearest to p: (fraction along a-b in [0, 1], point).
pub fn closest_on_segment(
    p: Vector2<f64>,
    a: Vector2<f64>,
    b: Vector2<f64>,
) -> (f64, Vector2<f64>) {
    let d = b - a;
    let n = d.norm_squared();
    let s = if n > 0.0 {
        ((p - a).dot(&d) / n).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (s, a + d * s)
}

/// Recorded joint positions over time (stamps ns), with recorded
/// velocities where the messages carried them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Joints {
    /// Stamps, ns, increasing.
    pub t_ns: Vec<i64>,
    /// Joint angles (shoulder, elbow), rad.
    pub q: Vec<[f64; 2]>,
    /// Joint velocities, rad/s, when every message had them.
    pub qd: Option<Vec<[f64; 2]>>,
}

impl Joints {
    /// The joints at `t_ns`, linearly interpolated between the bracketing
    /// samples, and their velocities (recorded and interpolated; else the
    /// difference over the samples around the bracket, i-1 to i+2, a
    /// four-sample span that smooths quantisation). None outside the
    /// recorded span or across a gap longer than `max_gap_ns`.
    pub fn at(&self, t_ns: i64, max_gap_ns: i64) -> Option<([f64; 2], [f64; 2])> {
        let n = self.t_ns.len();
        if n < 2 || t_ns < self.t_ns[0] || t_ns > self.t_ns[n - 1] {
            return None;
        }
        let j = self.t_ns.partition_point(|&t| t <= t_ns).clamp(1, n - 1);
        let i = j - 1;
        let (t0, t1) = (self.t_ns[i], self.t_ns[j]);
        if t1 - t0 > max_gap_ns || t1 <= t0 {
            return None;
        }
        let w = (t_ns - t0) as f64 / (t1 - t0) as f64;
        let lerp = |a: [f64; 2], b: [f64; 2]| [a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])];
        let q = lerp(self.q[i], self.q[j]);
        let qd = match &self.qd {
            Some(v) => lerp(v[i], v[j]),
            None => {
                let (a, b) = (i.saturating_sub(1), (j + 1).min(n - 1));
                let dt = (self.t_ns[b] - self.t_ns[a]) as f64 * 1e-9;
                if self.t_ns[b] - self.t_ns[a] > 3 * max_gap_ns {
                    let dt = (t1 - t0) as f64 * 1e-9;
                    [
                        (self.q[j][0] - self.q[i][0]) / dt,
                        (self.q[j][1] - self.q[i][1]) / dt,
                    ]
                } else {
                    [
                        (self.q[b][0] - self.q[a][0]) / dt,
                        (self.q[b][1] - self.q[a][1]) / dt,
                    ]
                }
            }
        };
        Some((q, qd))
    }
}

/// The robot at one time: the origins of its joints from base to tool (the
/// cell frame) and their velocities; the links are the segments between
/// consecutive origins.
#[derive(Debug, Clone, PartialEq)]
pub struct Links {
    /// Joint origins, base first, tool (end point) last.
    pub points: Vec<Vector2<f64>>,
    /// Their velocities, m/s.
    pub velocities: Vec<Vector2<f64>>,
}

impl Links {
    /// The two-link arm at joints `q` with velocities `qd`: base, elbow, end point.
    pub fn of_arm(arm: &Arm, q: [f64; 2], qd: [f64; 2]) -> Self {
        let th = Vector2::new(q[0], q[1]);
        let [l1, l2] = arm.lengths();
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let v_elbow = Vector2::new(-s1, c1) * (l1 * qd[0]);
        let v_end = v_elbow + Vector2::new(-s12, c12) * (l2 * (qd[0] + qd[1]));
        Self {
            points: vec![arm.base(), arm.elbow(&th), arm.end_point(&th)],
            velocities: vec![Vector2::zeros(), v_elbow, v_end],
        }
    }

    /// The end point (the last origin) and its velocity.
    pub fn end(&self) -> (Vector2<f64>, Vector2<f64>) {
        let n = self.points.len() - 1;
        (self.points[n], self.velocities[n])
    }
}

/// Recorded joint origins over time (from TF), stamps ns.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameTrack {
    /// Stamps, ns, increasing.
    pub t_ns: Vec<i64>,
    /// Per stamp, the origins base to tool, m.
    pub points: Vec<Vec<[f64; 2]>>,
}

impl FrameTrack {
    /// The origins at `t_ns`, linearly interpolated between the bracketing
    /// samples, and their velocities: at each sample the central difference
    /// of its neighbours (one-sided at an end or a gap), interpolated the
    /// same way. None outside the recorded span or across a gap longer than
    /// `max_gap_ns`.
    pub fn at(&self, t_ns: i64, max_gap_ns: i64) -> Option<Links> {
        let n = self.t_ns.len();
        if n < 2 || t_ns < self.t_ns[0] || t_ns > self.t_ns[n - 1] {
            return None;
        }
        let j = self.t_ns.partition_point(|&t| t <= t_ns).clamp(1, n - 1);
        let i = j - 1;
        let (t0, t1) = (self.t_ns[i], self.t_ns[j]);
        if t1 - t0 > max_gap_ns || t1 <= t0 {
            return None;
        }
        let w = (t_ns - t0) as f64 / (t1 - t0) as f64;
        let v2 = |p: [f64; 2]| Vector2::new(p[0], p[1]);
        let points = self.points[i]
            .iter()
            .zip(&self.points[j])
            .map(|(p, q)| v2(*p) + (v2(*q) - v2(*p)) * w)
            .collect();
        // The velocity at a sample: the central difference of its
        // neighbours (one-sided at an end or next to a gap).
        let at_sample = |k: usize| -> Vec<Vector2<f64>> {
            let near = |x: usize, y: usize| self.t_ns[y] - self.t_ns[x] <= max_gap_ns;
            let a = if k > 0 && near(k - 1, k) { k - 1 } else { k };
            let b = if k + 1 < n && near(k, k + 1) {
                k + 1
            } else {
                k
            };
            let dt = (self.t_ns[b] - self.t_ns[a]).max(1) as f64 * 1e-9;
            self.points[a]
                .iter()
                .zip(&self.points[b])
                .map(|(p, q)| (v2(*q) - v2(*p)) / dt)
                .collect()
        };
        let (va, vb) = (at_sample(i), at_sample(j));
        let velocities = va.iter().zip(&vb).map(|(a, b)| a + (b - a) * w).collect();
        Some(Links { points, velocities })
    }
}

/// The recorded robot: joints through the arm model, or joint origins from TF.
#[derive(Debug, Clone, Copy)]
pub enum Robot<'a> {
    /// JointState through the cell's two-link forward kinematics.
    Arm(&'a Arm, &'a Joints),
    /// TF frames' origins.
    Frames(&'a FrameTrack),
}

impl Robot<'_> {
    /// The robot at `t_ns` (None outside its span or in a gap).
    pub fn at(&self, t_ns: i64, max_gap_ns: i64) -> Option<Links> {
        match self {
            Self::Arm(arm, j) => j
                .at(t_ns, max_gap_ns)
                .map(|(q, qd)| Links::of_arm(arm, q, qd)),
            Self::Frames(f) => f.at(t_ns, max_gap_ns),
        }
    }

    /// The stamps of its samples.
    pub fn times(&self) -> &[i64] {
        match self {
            Self::Arm(_, j) => &j.t_ns,
            Self::Frames(f) => &f.t_ns,
        }
    }
}

/// The robot's nearest point to a person: separation and speeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Distance from the person's point to the nearest link point, m (no radii).
    pub distance_m: f64,
    /// Which link (1: base-elbow, 2: elbow-end point; k: origin k-1 to k).
    pub link: u8,
    /// The nearest point, cell frame.
    pub point: Vector2<f64>,
    /// That point's velocity, m/s.
    pub velocity: Vector2<f64>,
}

/// The nearest point of the robot at joints `q` (velocities `qd`) to `p`.
pub fn nearest(arm: &Arm, q: [f64; 2], qd: [f64; 2], p: Vector2<f64>) -> Nearest {
    nearest_links(&Links::of_arm(arm, q, qd), p)
}

/// The nearest point of the links to `p` (a rigid link's velocity field is
/// affine along it, so the point's velocity interpolates its ends').
pub fn nearest_links(l: &Links, p: Vector2<f64>) -> Nearest {
    let mut best = Nearest {
        distance_m: f64::INFINITY,
        link: 0,
        point: l.points[0],
        velocity: l.velocities[0],
    };
    for k in 1..l.points.len() {
        let (s, c) = closest_on_segment(p, l.points[k - 1], l.points[k]);
        let d = (p - c).norm();
        if d < best.distance_m {
            best = Nearest {
                distance_m: d,
                link: k as u8,
                point: c,
                velocity: l.velocities[k - 1] * (1.0 - s) + l.velocities[k] * s,
            };
        }
    }
    best
}

/// One person sample of the audit.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Person id as printed (`worker` for a single-track source).
    pub person: String,
    /// Stamp, ns.
    pub t_ns: i64,
    /// Person position, m.
    pub xy: [f64; 2],
    /// Separation, m: point to link minus body and tool radii.
    pub separation_m: f64,
    /// The nearest link (1 or 2).
    pub link: u8,
    /// The person's speed toward the robot, m/s (clamped at 0).
    pub v_h_m_s: f64,
    /// The robot's speed toward the person at the nearest point, m/s (clamped at 0).
    pub v_r_m_s: f64,
    /// The nearest point's speed, m/s.
    pub robot_speed_m_s: f64,
    /// S_p, m.
    pub s_p_m: f64,
    /// Distance from the person's point to the end point, m (no radii).
    pub end_distance_m: f64,
}

impl Row {
    /// Separation minus S_p, m: negative is a violation.
    pub fn margin_m(&self) -> f64 {
        self.separation_m - self.s_p_m
    }
}

/// A person's samples: (stamp ns, x, y).
pub type PersonTrack<'a> = (&'a str, &'a [(i64, [f64; 2])]);

/// What the audit needs besides the tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setup {
    /// SSM constants.
    pub ssm: Ssm,
    /// Person body radius, m.
    pub body_radius_m: f64,
    /// Tool/tray radius swept along the links, m.
    pub tool_radius_m: f64,
    /// Longer gaps between samples (robot or person) break the series, ns.
    pub max_gap_ns: i64,
}

/// The audit series: one row per person sample where the robot is known
/// (rows in person order, then time).
pub fn series(robot: &Robot<'_>, people: &[PersonTrack<'_>], s: &Setup) -> Vec<Row> {
    let mut out = Vec::new();
    for (id, pts) in people {
        for (k, &(t, xy)) in pts.iter().enumerate() {
            let Some(links) = robot.at(t, s.max_gap_ns) else {
                continue;
            };
            let p = Vector2::new(xy[0], xy[1]);
            let n = nearest_links(&links, p);
            let toward = if n.distance_m > 0.0 {
                (n.point - p) / n.distance_m
            } else {
                Vector2::zeros()
            };
            let v_p = person_velocity(pts, k, s.max_gap_ns);
            let v_h = v_p.dot(&toward).max(0.0);
            let v_r = (-n.velocity.dot(&toward)).max(0.0);
            out.push(Row {
                person: id.to_string(),
                t_ns: t,
                xy,
                separation_m: n.distance_m - s.body_radius_m - s.tool_radius_m,
                link: n.link,
                v_h_m_s: v_h,
                v_r_m_s: v_r,
                robot_speed_m_s: n.velocity.norm(),
                s_p_m: s.ssm.protective_distance(v_h, v_r),
                end_distance_m: (links.end().0 - p).norm(),
            });
        }
    }
    out
}

/// A person's velocity at sample k: central difference of its neighbours,
/// one-sided next to a gap, zero for an isolated sample.
fn person_velocity(pts: &[(i64, [f64; 2])], k: usize, max_gap_ns: i64) -> Vector2<f64> {
    let near = |a: usize, b: usize| pts[b].0 - pts[a].0 <= max_gap_ns && pts[b].0 > pts[a].0;
    let a = if k > 0 && near(k - 1, k) { k - 1 } else { k };
    let b = if k + 1 < pts.len() && near(k, k + 1) {
        k + 1
    } else {
        k
    };
    if a == b {
        return Vector2::zeros();
    }
    let dt = (pts[b].0 - pts[a].0) as f64 * 1e-9;
    Vector2::new(
        (pts[b].1[0] - pts[a].1[0]) / dt,
        (pts[b].1[1] - pts[a].1[1]) / dt,
    )
}

/// A run of samples of one person with separation below S_p.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// The person.
    pub person: String,
    /// First and last violating stamps, ns.
    pub start_ns: i64,
    /// Last violating stamp, ns.
    pub end_ns: i64,
    /// The most negative margin (separation - S_p), m.
    pub worst_margin_m: f64,
    /// Separation there, m.
    pub separation_m: f64,
    /// S_p there, m.
    pub s_p_m: f64,
    /// The robot's speed there (nearest point), m/s.
    pub robot_speed_m_s: f64,
}

/// The violation runs of a series (consecutive samples of a person no
/// further apart than `max_gap_ns`).
pub fn findings(rows: &[Row], max_gap_ns: i64) -> Vec<Finding> {
    let mut out: Vec<Finding> = Vec::new();
    let mut prev: Option<&Row> = None;
    for r in rows {
        let bad = r.margin_m() < 0.0;
        let joined = prev.is_some_and(|p| {
            p.person == r.person && p.margin_m() < 0.0 && r.t_ns - p.t_ns <= max_gap_ns
        });
        if bad {
            match out.last_mut() {
                Some(f) if joined => {
                    f.end_ns = r.t_ns;
                    if r.margin_m() < f.worst_margin_m {
                        f.worst_margin_m = r.margin_m();
                        f.separation_m = r.separation_m;
                        f.s_p_m = r.s_p_m;
                        f.robot_speed_m_s = r.robot_speed_m_s;
                    }
                }
                _ => out.push(Finding {
                    person: r.person.clone(),
                    start_ns: r.t_ns,
                    end_ns: r.t_ns,
                    worst_margin_m: r.margin_m(),
                    separation_m: r.separation_m,
                    s_p_m: r.s_p_m,
                    robot_speed_m_s: r.robot_speed_m_s,
                }),
            }
        }
        prev = Some(r);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ssm(human: HumanSpeed) -> Ssm {
        Ssm {
            human_speed: human,
            reaction_time_s: 0.1,
            stop_time_s: None,
            stop_deceleration_m_s2: 2.0,
            intrusion_m: 0.2,
            human_uncertainty_m: 0.05,
            robot_uncertainty_m: 0.01,
        }
    }

    /// Worked by hand. v_h = 1 m/s, v_r = 0.5 m/s, a = 2 m/s^2:
    /// T_s = 0.25 s, S_s = 0.5 * 0.25 / 2 = 0.0625 m;
    /// S_p = 1 * (0.1 + 0.25) + 0.5 * 0.1 + 0.0625 + 0.2 + 0.05 + 0.01 = 0.7225 m.
    /// With "iso": 1.6 * 0.35 + 0.05 + 0.0625 + 0.26 = 0.9325 m. With a
    /// measured T_s = 0.4 s: 1 * 0.5 + 0.05 + 0.5 * 0.4 / 2 + 0.26 = 0.91 m.
    /// Moving apart (negative speeds): only C + Z_d + Z_r = 0.26 m.
    #[test]
    fn protective_distance_worked_by_hand() {
        let m = ssm(HumanSpeed::Measured);
        assert!((m.protective_distance(1.0, 0.5) - 0.7225).abs() < 1e-12);
        assert!((ssm(HumanSpeed::Iso).protective_distance(1.0, 0.5) - 0.9325).abs() < 1e-12);
        let t = Ssm {
            stop_time_s: Some(0.4),
            ..m
        };
        assert!((t.protective_distance(1.0, 0.5) - 0.91).abs() < 1e-12);
        assert!((m.protective_distance(-1.0, -0.5) - 0.26).abs() < 1e-12);
        // "iso" keeps 1.6 m/s even moving apart: 1.6 * 0.1 + 0.26.
        assert!((ssm(HumanSpeed::Iso).protective_distance(-1.0, -0.5) - 0.42).abs() < 1e-12);
    }

    proptest! {
        /// The closest point beats 200 points spread along the segment.
        #[test]
        fn closest_point_against_brute_force(
            px in -3.0..3.0f64, py in -3.0..3.0f64,
            ax in -2.0..2.0f64, ay in -2.0..2.0f64,
            bx in -2.0..2.0f64, by in -2.0..2.0f64,
        ) {
            let (p, a, b) = (Vector2::new(px, py), Vector2::new(ax, ay), Vector2::new(bx, by));
            let (_, c) = closest_on_segment(p, a, b);
            let best = (0..=200)
                .map(|k| (p - (a + (b - a) * (k as f64 / 200.0))).norm())
                .fold(f64::INFINITY, f64::min);
            prop_assert!((p - c).norm() <= best + 1e-12);
            prop_assert!(best - (p - c).norm() <= (b - a).norm() / 200.0 + 1e-12);
        }
    }

    fn arm() -> Arm {
        Arm::from_constants(Vector2::zeros(), [0.6, 0.5], [1.0, 0.1, 0.1])
    }

    /// The nearest point's velocity against a finite difference of the
    /// forward kinematics, on both links.
    #[test]
    fn nearest_point_velocity_against_finite_differences() {
        let a = arm();
        for (q, qd, p) in [
            ([0.3, 0.8], [0.5, -1.2], Vector2::new(0.2, 0.5)),
            ([0.3, 0.8], [0.5, -1.2], Vector2::new(0.9, 1.2)),
            ([-1.0, 1.5], [-0.7, 0.4], Vector2::new(0.6, -0.2)),
        ] {
            let n = nearest(&a, q, qd, p);
            let h = 1e-6;
            let q2 = [q[0] + h * qd[0], q[1] + h * qd[1]];
            // The same material point: the same link and fraction.
            let at = |q: [f64; 2]| {
                let th = Vector2::new(q[0], q[1]);
                let (b, e, t) = (a.base(), a.elbow(&th), a.end_point(&th));
                let (s, _) = if n.link == 1 {
                    closest_on_segment(p, b, e)
                } else {
                    closest_on_segment(p, e, t)
                };
                (s, b, e, t)
            };
            let (s, b, e, t) = at(q);
            let point = |b: Vector2<f64>, e: Vector2<f64>, t: Vector2<f64>| {
                if n.link == 1 {
                    b + (e - b) * s
                } else {
                    e + (t - e) * s
                }
            };
            let th2 = Vector2::new(q2[0], q2[1]);
            let fd = (point(a.base(), a.elbow(&th2), a.end_point(&th2)) - point(b, e, t)) / h;
            assert!((fd - n.velocity).norm() < 1e-5, "{fd} vs {}", n.velocity);
        }
    }

    /// A person walking at 1 m/s straight at a still arm stretched along x
    /// (end point at 1.1 m): separation, S_p and the one finding by hand.
    #[test]
    fn a_walk_toward_a_still_arm_by_hand() {
        let a = arm();
        // Still, recorded at 125 Hz for 3 s.
        let joints = Joints {
            t_ns: (0..=375).map(|k| k * 8_000_000).collect(),
            q: vec![[0.0, 0.0]; 376],
            qd: Some(vec![[0.0, 0.0]; 376]),
        };
        // x from 3.1 m down to 1.3 m, 0.1 m every 0.1 s, then standing.
        let mut pts: Vec<(i64, [f64; 2])> = (0..=18)
            .map(|k| (k * 100_000_000, [3.1 - 0.1 * k as f64, 0.0]))
            .collect();
        pts.extend((19..=25).map(|k| (k * 100_000_000, [1.3, 0.0])));
        let s = Setup {
            ssm: ssm(HumanSpeed::Measured),
            body_radius_m: 0.2,
            tool_radius_m: 0.1,
            max_gap_ns: 500_000_000,
        };
        let rows = series(&Robot::Arm(&a, &joints), &[("w", &pts)], &s);
        assert_eq!(rows.len(), pts.len());
        // At x: separation x - 1.1 - 0.3; walking, v_h = 1, v_r = 0, so
        // S_p = 1 * 0.1 + 0.26 = 0.36 m: a violation once x - 1.4 < 0.36,
        // x < 1.76, i.e. from x = 1.7 (k = 14) on. At k = 18 (x = 1.3, the
        // first standing sample) the central difference is (1.3 - 1.4) / 0.2
        // = -0.5 m/s: v_h 0.5, S_p 0.31, margin -0.1 - 0.31 = -0.41, the
        // worst; from k = 19 on v_h = 0, S_p 0.26, margin -0.36.
        for r in &rows[..14] {
            assert!(r.margin_m() >= 0.0, "{r:?}");
        }
        assert!((rows[14].separation_m - (1.7 - 1.4)).abs() < 1e-12);
        assert!((rows[14].v_h_m_s - 1.0).abs() < 1e-9);
        assert!((rows[14].s_p_m - 0.36).abs() < 1e-9);
        let f = findings(&rows, s.max_gap_ns);
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!((f[0].start_ns, f[0].end_ns), (1_400_000_000, 2_500_000_000));
        assert!((f[0].worst_margin_m + 0.41).abs() < 1e-9, "{f:?}");
        assert!((f[0].separation_m + 0.1).abs() < 1e-9, "{f:?}");
        assert_eq!(f[0].robot_speed_m_s, 0.0);
    }

    /// Velocities differentiated from positions when the messages have none;
    /// no value outside the recorded span or across a gap.
    #[test]
    fn joints_interpolate_and_differentiate() {
        let j = Joints {
            t_ns: vec![0, 10, 20, 30, 1000],
            q: vec![[0.0, 0.0], [1.0, 2.0], [2.0, 4.0], [3.0, 6.0], [4.0, 8.0]],
            qd: None,
        };
        let (q, qd) = j.at(15, 100).expect("inside");
        assert!((q[0] - 1.5).abs() < 1e-12 && (q[1] - 3.0).abs() < 1e-12);
        assert!(
            (qd[0] - 1e8).abs() < 1e-3 && (qd[1] - 2e8).abs() < 1e-3,
            "{qd:?}"
        );
        assert!(j.at(-1, 100).is_none());
        assert!(j.at(500, 100).is_none(), "across the gap 30..1000");
        assert!(j.at(1001, 100).is_none());
    }

    /// Joint origins from TF (a FrameTrack of the forward kinematics of a
    /// swinging arm at 125 Hz) give the arm model's points exactly at the
    /// samples, linear interpolation between them, and velocities within
    /// the finite-difference error; the nearest point over N links is the
    /// two-link one.
    #[test]
    fn frame_track_matches_the_arm_model() {
        let a = arm();
        let q = |t: f64| [0.8 * (2.0 * t).sin(), 0.5 + 0.3 * t];
        let qd = |t: f64| [1.6 * (2.0 * t).cos(), 0.3];
        let mut f = FrameTrack::default();
        for k in 0..250 {
            let t = k as f64 * 0.008;
            let l = Links::of_arm(&a, q(t), qd(t));
            f.t_ns.push(k * 8_000_000);
            f.points.push(l.points.iter().map(|p| [p.x, p.y]).collect());
        }
        let gap = 100_000_000;
        let at = f.at(800_000_000, gap).expect("inside");
        let model = Links::of_arm(&a, q(0.8), qd(0.8));
        for (p, m) in at.points.iter().zip(&model.points) {
            assert!((p - m).norm() < 1e-12, "{p} vs {m}");
        }
        // Central difference over 16 ms: the error is |x'''| h^2 / 6 with
        // h = 8 ms, well under 1 mm/s for this motion.
        for (v, m) in at.velocities.iter().zip(&model.velocities) {
            assert!((v - m).norm() < 1e-3, "{v} vs {m}");
        }
        for p in [
            Vector2::new(0.3, 0.9),
            Vector2::new(-0.4, 0.1),
            Vector2::new(1.2, 0.4),
        ] {
            let (n1, n2) = (nearest(&a, q(0.8), qd(0.8), p), nearest_links(&at, p));
            assert_eq!(n1.link, n2.link);
            assert!((n1.distance_m - n2.distance_m).abs() < 1e-9);
            assert!((n1.velocity - n2.velocity).norm() < 1e-3);
        }
        assert!(f.at(-1, gap).is_none() && f.at(2_000_000_000, gap).is_none());
        // Three links: the nearest is found on the third.
        let l = Links {
            points: vec![
                Vector2::zeros(),
                Vector2::new(1.0, 0.0),
                Vector2::new(1.0, 1.0),
                Vector2::new(2.0, 1.0),
            ],
            velocities: vec![Vector2::zeros(); 4],
        };
        let n = nearest_links(&l, Vector2::new(1.5, 1.2));
        assert_eq!(n.link, 3);
        assert!((n.distance_m - 0.2).abs() < 1e-12);
    }
}
