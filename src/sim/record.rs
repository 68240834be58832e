//! The closed loop as a real cell records it (`simulate --record`): the
//! worker topic as replayed, the simulated arm's `sensor_msgs/JointState`
//! at the recording rate and its links on `/tf`, all CDR as ROS 2 writes
//! them. Pure: a simulation in, the topics and time-ordered messages out
//! (the caller writes them as a rosbag2 bag).
//!
//! The TF tree: `<cell frame>` -> `arm_base` (static, at `arm.base_m`) ->
//! `upper_arm` (rotation theta1 about z) -> `forearm` (translation l1 along
//! x, rotation theta2) -> `tool` (translation l2 along x). The origins of
//! `arm_base`, `forearm` and `tool` are the base, the elbow and the end
//! point: [`LINK_FRAMES`], what `[robot] link_frames` names to audit the
//! links from TF.

use super::ArmSample;
use crate::cell::Cell;
use crate::io::cdr::{self, Header, JointState, PointStamped, Writer};
use crate::track::Resampled;

/// The frames whose origins are the base, the elbow and the end point.
pub const LINK_FRAMES: [&str; 3] = ["arm_base", "forearm", "tool"];
/// The frame rotated by the shoulder joint (origin at the base).
pub const UPPER_ARM_FRAME: &str = "upper_arm";
/// The frame of the worker's positions when the cell names none.
pub const DEFAULT_CELL_FRAME: &str = "cell";

/// One transform of a `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tf {
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Translation, m.
    pub t: [f64; 3],
    /// Rotation (x, y, z, w).
    pub q: [f64; 4],
}

/// A rotation by `a` rad about z as (x, y, z, w).
fn about_z(a: f64) -> [f64; 4] {
    let (s, c) = (a / 2.0).sin_cos();
    [0.0, 0.0, s, c]
}

/// Encodes a `tf2_msgs/msg/TFMessage` stamped at `ns`.
pub fn encode_tf_message(ns: i64, tfs: &[Tf]) -> Vec<u8> {
    let (sec, nanosec) = cdr::ns_to_time(ns);
    let mut w = Writer::new();
    w.u32(tfs.len() as u32);
    for t in tfs {
        w.header(&Header {
            sec,
            nanosec,
            frame_id: t.parent.clone(),
        })
        .string(&t.child);
        for v in t.t {
            w.f64(v);
        }
        for v in t.q {
            w.f64(v);
        }
    }
    w.finish()
}

/// The arm's dynamic transforms at joint angles (theta1, theta2).
pub fn arm_transforms(lengths: [f64; 2], theta: [f64; 2]) -> [Tf; 3] {
    let tf = |parent: &str, child: &str, t: [f64; 3], q: [f64; 4]| Tf {
        parent: parent.into(),
        child: child.into(),
        t,
        q,
    };
    [
        tf(LINK_FRAMES[0], UPPER_ARM_FRAME, [0.0; 3], about_z(theta[0])),
        tf(
            UPPER_ARM_FRAME,
            LINK_FRAMES[1],
            [lengths[0], 0.0, 0.0],
            about_z(theta[1]),
        ),
        tf(
            LINK_FRAMES[1],
            LINK_FRAMES[2],
            [lengths[1], 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ),
    ]
}

/// A recording's topics, in the order [`messages`] indexes them: the
/// worker (PointStamped), the joints, `/tf`, `/tf_static`.
#[derive(Debug, Clone, PartialEq)]
pub struct Topics {
    /// The worker topic (the cell's `sensor.worker_topic`).
    pub worker: String,
    /// The joint topic (the cell's `sensor.joint_topic`).
    pub joints: String,
}

/// Index of each topic in [`messages`]' output.
pub const WORKER: usize = 0;
/// Index of the joint topic.
pub const JOINTS: usize = 1;
/// Index of `/tf`.
pub const TF: usize = 2;
/// Index of `/tf_static`.
pub const TF_STATIC: usize = 3;

/// The recording of a closed loop over `track` whose arm samples are
/// `arm`, time 0 at `origin_ns`: (topic index, log time ns, CDR payload),
/// in log-time order (the worker first at equal times). Header stamps
/// equal log times. The static transform is stamped at the first message.
pub fn messages(
    cell: &Cell,
    track: &Resampled,
    arm: &[ArmSample],
    origin_ns: i64,
) -> Vec<(usize, u64, Vec<u8>)> {
    let p = cell.params();
    let frame = p
        .sensor
        .cell_frame
        .clone()
        .unwrap_or_else(|| DEFAULT_CELL_FRAME.into());
    let ns = |t_s: f64| origin_ns + (t_s * 1e9).round() as i64;
    let header = |n: i64, frame_id: &str| {
        let (sec, nanosec) = cdr::ns_to_time(n);
        Header {
            sec,
            nanosec,
            frame_id: frame_id.into(),
        }
    };
    let mut out: Vec<(usize, u64, Vec<u8>)> = Vec::new();
    for seg in &track.segments {
        for (k, xy) in seg.points.iter().enumerate() {
            let n = ns(seg.t0_s + k as f64 * track.dt_s);
            let m = PointStamped {
                header: header(n, &frame),
                point: [xy[0], xy[1], 0.0],
            };
            out.push((WORKER, n as u64, cdr::encode_point_stamped(&m)));
        }
    }
    let names = p.arm.joint_names.clone();
    for s in arm {
        let n = ns(s.t_s);
        let m = JointState {
            header: header(n, ""),
            name: names.to_vec(),
            position: vec![s.q[0], s.q[1]],
            velocity: vec![s.q[2], s.q[3]],
            effort: s.tau.to_vec(),
        };
        out.push((JOINTS, n as u64, cdr::encode_joint_state(&m)));
        let tfs = arm_transforms(p.arm.link_lengths_m, [s.q[0], s.q[1]]);
        out.push((TF, n as u64, encode_tf_message(n, &tfs)));
    }
    // Stable: at equal times the worker, then the joints, then /tf.
    out.sort_by_key(|m| m.1);
    let first = out.first().map_or(origin_ns, |m| m.1 as i64);
    let base = p.arm.base_m;
    let fixed = Tf {
        parent: frame,
        child: LINK_FRAMES[0].into(),
        t: [base[0], base[1], 0.0],
        q: [0.0, 0.0, 0.0, 1.0],
    };
    out.insert(
        0,
        (
            TF_STATIC,
            first as u64,
            encode_tf_message(first, std::slice::from_ref(&fixed)),
        ),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::tf::Transform;

    /// The TF chain's origins are the forward kinematics' base, elbow and
    /// end point.
    #[test]
    fn link_frames_are_the_forward_kinematics() {
        let cell = crate::cell::CellParams::default().check().expect("cell");
        let arm = crate::arm::Arm::from_cell(&cell);
        let p = cell.params();
        for theta in [[0.3, 0.8], [-1.9, 2.4], [3.0, -2.5]] {
            let [a, b, c] = arm_transforms(p.arm.link_lengths_m, theta);
            let to = |t: &Tf| Transform::new(t.t, t.q);
            let base = Transform::new(
                [p.arm.base_m[0], p.arm.base_m[1], 0.0],
                [0.0, 0.0, 0.0, 1.0],
            );
            let elbow = base.then(&to(&a)).then(&to(&b));
            let end = elbow.then(&to(&c));
            let th = nalgebra::Vector2::new(theta[0], theta[1]);
            let (e, t) = (arm.elbow(&th), arm.end_point(&th));
            assert!((elbow.t[0] - e.x).abs() < 1e-12 && (elbow.t[1] - e.y).abs() < 1e-12);
            assert!((end.t[0] - t.x).abs() < 1e-12 && (end.t[1] - t.y).abs() < 1e-12);
        }
    }

    /// Messages are in log-time order, the static transform first, and
    /// the joint message decodes to the sample.
    #[test]
    fn messages_in_time_order_and_decodable() {
        let cell = crate::cell::CellParams::default().check().expect("cell");
        let track = Resampled {
            dt_s: 0.03,
            segments: vec![crate::track::Segment {
                t0_s: 0.0,
                points: vec![[1.0, 1.0], [1.0, 1.03], [1.0, 1.06]],
            }],
        };
        let arm: Vec<ArmSample> = (1..=8)
            .map(|k| ArmSample {
                t_s: k as f64 * 0.008,
                q: [0.1 * k as f64, 0.2, 1.0, -1.0],
                tau: [3.0, -2.0],
            })
            .collect();
        let m = messages(&cell, &track, &arm, 1_000_000_000);
        assert_eq!(m.len(), 1 + 3 + 2 * 8);
        assert_eq!((m[0].0, m[0].1), (TF_STATIC, 1_000_000_000));
        assert!(m.windows(2).all(|w| w[0].1 <= w[1].1));
        let j = m.iter().find(|x| x.0 == JOINTS).expect("joints");
        let d = cdr::decode_joint_state(&j.2).expect("decodes");
        assert_eq!(d.position, vec![0.1, 0.2]);
        assert_eq!(d.velocity, vec![1.0, -1.0]);
        assert_eq!(d.effort, vec![3.0, -2.0]);
        assert_eq!(d.header.stamp_ns(), 1_008_000_000);
    }
}
