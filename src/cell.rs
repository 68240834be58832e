//! The cell configuration: everything a collaborative assembly cell has that
//! the paper does not print, plus every parameter of its Tables I and II.
//!
//! User-written TOML is parsed into [`CellParams`] (unknown keys are errors),
//! then [`CellParams::check`] validates every value and returns the checked
//! [`Cell`] that algorithms take. Defaults are the paper's values where it gives
//! them and documented, plausible values where it does not (see the "Cell file"
//! section of docs/formats.md).

use crate::predict::gmr::GmrFrame;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A parameter that failed its check, named by its TOML key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CellError {
    /// A value is outside its allowed range or inconsistent with others.
    #[error("`{key}`: {reason}")]
    Invalid {
        /// Dotted TOML key, e.g. `predictor.alpha`.
        key: String,
        /// What is wrong and how to fix it.
        reason: String,
    },
    /// A delivery target cannot be reached by the arm.
    #[error("`{key}`: delivery target ({x:.3}, {y:.3}) m is {dist:.3} m from the arm base, outside the reach [{min_reach:.3}, {reach:.3}] m")]
    OutOfReach {
        /// Dotted TOML key of the working position.
        key: String,
        /// Target x in the cell frame, m.
        x: f64,
        /// Target y in the cell frame, m.
        y: f64,
        /// Distance from the base, m.
        dist: f64,
        /// Inner reach |l1 - l2|, m.
        min_reach: f64,
        /// Outer reach l1 + l2, m.
        reach: f64,
    },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> CellError {
    CellError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

/// Geometry message types accepted for the worker position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PositionType {
    /// `geometry_msgs/msg/PointStamped`.
    #[serde(rename = "geometry_msgs/msg/PointStamped")]
    PointStamped,
    /// `geometry_msgs/msg/PoseStamped` (position part).
    #[serde(rename = "geometry_msgs/msg/PoseStamped")]
    PoseStamped,
}

impl PositionType {
    /// The ROS 2 type name.
    pub fn ros_name(self) -> &'static str {
        match self {
            PositionType::PointStamped => "geometry_msgs/msg/PointStamped",
            PositionType::PoseStamped => "geometry_msgs/msg/PoseStamped",
        }
    }

    /// Parses a ROS 2 type name (also the ROS 1 style `geometry_msgs/PointStamped`).
    pub fn from_ros_name(name: &str) -> Option<Self> {
        match name {
            "geometry_msgs/msg/PointStamped" | "geometry_msgs/PointStamped" => {
                Some(PositionType::PointStamped)
            }
            "geometry_msgs/msg/PoseStamped" | "geometry_msgs/PoseStamped" => {
                Some(PositionType::PoseStamped)
            }
            _ => None,
        }
    }
}

/// Sensor and recording settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Sensor period Delta t_s, s (Table I: 0.03).
    pub dt_s: f64,
    /// Topic carrying the worker's position.
    pub worker_topic: String,
    /// Message type of the worker topic.
    pub worker_type: PositionType,
    /// Topic carrying the arm's `sensor_msgs/msg/JointState` (optional in recordings).
    pub joint_topic: String,
    /// A gap between samples longer than this many source periods is a tracking loss.
    pub max_gap_periods: f64,
    /// Largest MCAP record accepted, bytes (guards against corrupt length fields).
    pub record_length_limit_bytes: u64,
    /// The worker as a Foxglove message path (`/people.people[:].position`);
    /// when set it replaces `worker_topic` and `worker_type`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    /// Person-id path relative to each element of the worker path's last
    /// slice (`.id`, `.name`, `.track_id`): one track per person.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub person_id: Option<String>,
    /// Integer ids are divided by this (skeleton markers: body*100 + joint).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub person_id_divisor: Option<i64>,
    /// Which person is the worker: an id, or `auto` (the track that spends
    /// most time at the working positions; the default with `person_id`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub person: Option<String>,
    /// Most elements an array of a message may have.
    pub max_array_len: u64,
    /// The cell frame: positions recorded in other frames are transformed
    /// into it through the recording's `/tf` and `/tf_static` (unset:
    /// positions are taken as recorded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cell_frame: Option<String>,
    /// The floor plane's two axes of the cell frame, e.g. `xy` (default) or `xz`.
    pub floor_axes: String,
    /// Directories of `.msg` definitions (`DIR/<pkg>/msg/<Type>.msg`) for
    /// recordings that carry only type names (rosbag2 sqlite3 from Humble),
    /// besides the definitions coworker ships; relative to the cell file.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub msg_paths: Vec<std::path::PathBuf>,
}

/// `xy` -> [0, 1]: the floor plane's axes (two distinct of x, y, z).
pub fn floor_axes(s: &str) -> Option<[usize; 2]> {
    let ix = |c: char| match c {
        'x' => Some(0),
        'y' => Some(1),
        'z' => Some(2),
        _ => None,
    };
    let mut it = s.trim().chars().filter(|c| *c != ',');
    let (a, b) = (ix(it.next()?)?, ix(it.next()?)?);
    (it.next().is_none() && a != b).then_some([a, b])
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            dt_s: 0.03,
            worker_topic: "/worker/position".into(),
            worker_type: PositionType::PointStamped,
            joint_topic: "/arm/joint_states".into(),
            max_gap_periods: 5.0,
            record_length_limit_bytes: 64 << 20,
            worker: None,
            person_id: None,
            person_id_divisor: None,
            person: None,
            max_array_len: 100_000,
            cell_frame: None,
            floor_axes: "xy".into(),
            msg_paths: Vec::new(),
        }
    }
}

/// One working position of the cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkingPositionParams {
    /// Name, e.g. `Start`, `Task 1`.
    pub name: String,
    /// Scheduled position in the cell frame, m.
    pub position_m: [f64; 2],
    /// Delivery offset x_offset,i of eq. 43, m (target = task mean + offset).
    /// Absent for positions the robot delivers nothing to (Start).
    #[serde(default)]
    pub delivery_offset_m: Option<[f64; 2]>,
}

/// The two-link planar arm (horizontal plane, no gravity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmParams {
    /// Base (shoulder joint) position in the cell frame, m.
    pub base_m: [f64; 2],
    /// Link lengths l1, l2, m.
    pub link_lengths_m: [f64; 2],
    /// Link masses (link 2 includes the parts tray), kg.
    pub link_masses_kg: [f64; 2],
    /// Distance from each link's proximal joint to its centre of mass, m.
    pub com_distances_m: [f64; 2],
    /// Each link's moment of inertia about its centre of mass, kg m^2.
    pub link_inertias_kgm2: [f64; 2],
    /// Lower joint limits, rad.
    pub joint_min_rad: [f64; 2],
    /// Upper joint limits, rad.
    pub joint_max_rad: [f64; 2],
    /// Home pose, rad.
    pub home_rad: [f64; 2],
    /// Motor torque limits, N m.
    pub torque_limit_nm: [f64; 2],
    /// Gain Kv of the low-level velocity servo, 1/s (not in the paper).
    pub servo_gain_1_s: f64,
    /// The recorded robot's `sensor_msgs/JointState` names of the shoulder
    /// and the elbow joint (`audit`).
    #[serde(
        default = "default_joint_names",
        skip_serializing_if = "is_default_joint_names"
    )]
    pub joint_names: [String; 2],
}

fn default_joint_names() -> [String; 2] {
    ["shoulder".into(), "elbow".into()]
}

fn is_default_joint_names(n: &[String; 2]) -> bool {
    *n == default_joint_names()
}

/// Speed and separation monitoring of a recorded session (ISO/TS
/// 15066:2016, 5.5.4; `audit`). Lengths m, times s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SsmParams {
    /// v_h: `iso` (1.6 m/s always, the standard's default) or `measured`
    /// (the tracked speed toward the robot).
    pub human_speed: crate::audit::HumanSpeed,
    /// T_r: the robot system's reaction time (sensing, processing, the
    /// stop command), s.
    pub reaction_time_s: f64,
    /// T_s: the robot's measured stopping time, s; unset, it is v_r / a
    /// with `stop_deceleration_m_s2`.
    pub stop_time_s: Option<f64>,
    /// a: the robot's stopping deceleration, m/s^2.
    pub stop_deceleration_m_s2: f64,
    /// C: the intrusion distance (how far a body part reaches past the
    /// tracked point toward the robot), m.
    pub intrusion_m: f64,
    /// Z_d: the person tracker's position uncertainty, m.
    pub human_uncertainty_m: f64,
    /// Z_r: the robot's position uncertainty, m.
    pub robot_uncertainty_m: f64,
    /// The tool / parts tray swept along the links as a radius, m.
    pub tool_radius_m: f64,
    /// A longer gap between robot (or person) samples breaks the audited series, s.
    pub max_gap_s: f64,
    /// Header stamps and log times that disagree by more than this on a
    /// topic are reported, s.
    pub max_clock_skew_s: f64,
}

impl Default for SsmParams {
    fn default() -> Self {
        Self {
            human_speed: crate::audit::HumanSpeed::Iso,
            reaction_time_s: 0.1,
            stop_time_s: None,
            stop_deceleration_m_s2: 2.0,
            intrusion_m: 0.0,
            human_uncertainty_m: 0.05,
            robot_uncertainty_m: 0.01,
            tool_radius_m: 0.1,
            max_gap_s: 0.25,
            max_clock_skew_s: 0.5,
        }
    }
}

impl SsmParams {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The constants of S_p.
    pub fn ssm(&self) -> crate::audit::Ssm {
        crate::audit::Ssm {
            human_speed: self.human_speed,
            reaction_time_s: self.reaction_time_s,
            stop_time_s: self.stop_time_s,
            stop_deceleration_m_s2: self.stop_deceleration_m_s2,
            intrusion_m: self.intrusion_m,
            human_uncertainty_m: self.human_uncertainty_m,
            robot_uncertainty_m: self.robot_uncertainty_m,
        }
    }
}

impl Default for ArmParams {
    fn default() -> Self {
        let l = [0.6, 0.5];
        let m = [5.0, 3.0];
        Self {
            base_m: [0.0, 0.0],
            link_lengths_m: l,
            link_masses_kg: m,
            com_distances_m: [l[0] / 2.0, l[1] / 2.0],
            link_inertias_kgm2: [m[0] * l[0] * l[0] / 12.0, m[1] * l[1] * l[1] / 12.0],
            joint_min_rad: [-PI, -2.6],
            joint_max_rad: [PI, 2.6],
            home_rad: [-PI / 2.0, PI / 2.0],
            torque_limit_nm: [40.0, 20.0],
            servo_gain_1_s: 50.0,
            joint_names: default_joint_names(),
        }
    }
}

/// Worker motion predictor, Table I plus what the paper leaves unsaid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorParams {
    /// Max prediction length T_p, steps (Table I: 70).
    pub t_p_steps: usize,
    /// Initial standard deviation of each working-position Gaussian, m (Table I: 0.1).
    pub sigma_ini_m: f64,
    /// Velocity threshold for task estimation v_th, m/s (Table I: 0.2).
    pub v_th_m_s: f64,
    /// Autoregression order d: positions in the joint vector (d-1 past + current).
    pub d: usize,
    /// Samples over which eq. 3's speed is measured on observed tracks (1 = the
    /// paper's consecutive difference; tracker noise needs more).
    pub speed_window_steps: usize,
    /// Upper significance probability alpha (Table I: 0.05).
    pub alpha: f64,
    /// Forgetting-factor exponent beta, eta(k) = (k+2)^-beta (Table I: 0.8).
    pub beta: f64,
    /// Mixture weight of a newly added GMR unit, pi_ini (not in the paper).
    pub pi_ini: f64,
    /// Standard deviation of a newly added GMR unit per coordinate, m (not in the paper).
    pub gmr_sigma_ini_m: f64,
    /// Unit deletion of Alg. 2: remove a GMR unit no sample of a trial comes
    /// near. Right for a repeated cycle; it forgets motions absent from a trial.
    pub gmr_unit_deletion: bool,
    /// Ridge added to every covariance diagonal, m^2: keeps it SPD and floors
    /// each coordinate's variance. Default (2 cm)^2, about the tracker noise plus
    /// standing sway; on the shipped data it cut held-out ADE@1 s from 0.16 m
    /// (ridge 1e-6) to 0.10 m.
    pub ridge_m2: f64,
    /// What the trajectory GMR's joint vector holds: `absolute` positions
    /// (the paper) or per-step displacements, `velocity` (translation
    /// invariant, beyond the paper; for open floors such as CITR).
    pub gmr_frame: GmrFrame,
    /// Input smoothing window of the trajectory GMR, samples (1: none, the
    /// paper): each position of its joint vector, learned and in every
    /// forecast's history, is the value at its own time of the
    /// least-squares line through it and the positions before it. Averages
    /// the tracker noise out of the displacements the velocity frame is
    /// made of (on real walking: docs/findings.md); 1..=67, or 0: the
    /// window the fair constant velocity (`cv_window`) chooses on the first
    /// learned trial by its own rule, kept for every later trial.
    pub input_smoothing_steps: usize,
}

impl Default for PredictorParams {
    fn default() -> Self {
        Self {
            t_p_steps: 70,
            sigma_ini_m: 0.1,
            v_th_m_s: 0.2,
            d: 4,
            speed_window_steps: 5,
            alpha: 0.05,
            beta: 0.8,
            pi_ini: 0.05,
            gmr_sigma_ini_m: 0.05,
            gmr_unit_deletion: true,
            ridge_m2: 4e-4,
            gmr_frame: GmrFrame::Absolute,
            input_smoothing_steps: 1,
        }
    }
}

/// Online trajectory generator and robot control system, Table II plus
/// what the paper leaves unsaid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerParams {
    /// Control period Delta t_FB, s (Table II: 0.001).
    pub dt_fb_s: f64,
    /// Terminal weights R = diag(R11, R22, R33, R44) on end-point position and velocity.
    pub r_terminal: [f64; 4],
    /// Joint-limit penalty weights r_j (Table II: 1000, 1000).
    pub r_joint: [f64; 2],
    /// Weight w of the Mahalanobis potential (Table II: 100).
    pub w: f64,
    /// Max joint speeds, rad/s (Table II: pi, pi).
    pub max_velocity_rad_s: [f64; 2],
    /// Max joint accelerations, rad/s^2 (Table II: pi, pi).
    pub max_acceleration_rad_s2: [f64; 2],
    /// Gradient-norm stop rule epsilon (Table II: 0.001).
    pub epsilon: f64,
    /// Constant-variance baseline: standard deviation per axis, m (docs/model.md, reading 11).
    pub sigma_const_m: f64,
    /// Lower bound on D_M in the potential 1/max(D_M, d_min) (docs/model.md, reading 8).
    pub d_min: f64,
    /// Floor on the optimisation length T_o when the worker is at the task, steps.
    pub t_o_floor_steps: usize,
    /// Proportional gain of the velocity reference (eq. 47), 1/s.
    pub kp: f64,
}

impl Default for PlannerParams {
    fn default() -> Self {
        Self {
            dt_fb_s: 0.001,
            r_terminal: [400.0, 400.0, 30.0, 30.0],
            r_joint: [1000.0, 1000.0],
            w: 100.0,
            max_velocity_rad_s: [PI, PI],
            max_acceleration_rad_s2: [PI, PI],
            epsilon: 0.001,
            sigma_const_m: 0.1,
            d_min: 0.1,
            t_o_floor_steps: 5,
            kp: 20.0,
        }
    }
}

/// The robot's delivery task (Sec. VI-A, docs/model.md, readings 12-13).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskParams {
    /// End point within this distance of the target counts as delivered, m.
    /// The potential is a soft cost, so with the worker standing 0.45 m from
    /// the target the arm settles short of it: 0.1-0.16 m at w = 100 on the
    /// default cell (measured in the closed loop); 0.2 m accepts that.
    pub target_tolerance_m: f64,
    /// End-point speed below this counts as at rest, m/s.
    pub rest_speed_m_s: f64,
    /// Time the worker must be at a working position before the delivery counts, s.
    pub dwell_s: f64,
    /// Required minimum separation between robot and worker, m (safety review).
    pub min_separation_m: f64,
    /// Radius of the worker's body for contact counting, m.
    pub body_radius_m: f64,
    /// Longest acceptable waiting time per delivery, s (safety review's
    /// work-efficiency requirement; the report's pass/fail).
    pub max_waiting_s: f64,
    /// Safe stop (simulate --safe-stop): time the abnormality score must stay
    /// above a_th,2(alpha) before the arm brakes, s.
    pub safe_stop_after_s: f64,
    /// Time the score must be back below the threshold before resuming, s.
    pub safe_resume_after_s: f64,
}

impl Default for TaskParams {
    fn default() -> Self {
        Self {
            target_tolerance_m: 0.2,
            rest_speed_m_s: 0.02,
            dwell_s: 0.1,
            min_separation_m: 0.3,
            body_radius_m: 0.2,
            max_waiting_s: 2.0,
            safe_stop_after_s: 0.15,
            safe_resume_after_s: 0.5,
        }
    }
}

/// The cell file as written by a user: every section optional, defaults shown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CellParams {
    /// Cell name.
    pub name: String,
    /// Sensor settings.
    pub sensor: SensorParams,
    /// Working positions in cycle order: Start, Task 1..n.
    pub working_position: Vec<WorkingPositionParams>,
    /// Name of the working position the cycle ends at (the Goal).
    pub goal: String,
    /// The arm.
    pub arm: ArmParams,
    /// Table I and the predictor's undocumented parameters.
    pub predictor: PredictorParams,
    /// Table II and the planner's undocumented parameters.
    pub planner: PlannerParams,
    /// The delivery task.
    pub task: TaskParams,
    /// Speed and separation monitoring (`audit`).
    #[serde(skip_serializing_if = "SsmParams::is_default")]
    pub ssm: SsmParams,
    /// The recorded robot's links from TF (`audit`).
    #[serde(skip_serializing_if = "RobotParams::is_default")]
    pub robot: RobotParams,
}

/// `[robot]`: where `audit` finds the recorded robot besides JointState.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotParams {
    /// TF frames whose origins are the robot's joints from base to tool
    /// (e.g. `["arm_base", "forearm", "tool"]`): the robot is the segments
    /// between consecutive origins, chained to the people's frame through
    /// `/tf` and `/tf_static`. Empty (the default): the joints on
    /// `sensor.joint_topic` through the arm model.
    pub link_frames: Vec<String>,
}

impl RobotParams {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl Default for CellParams {
    fn default() -> Self {
        let wp = |name: &str, p: [f64; 2], off: Option<[f64; 2]>| WorkingPositionParams {
            name: name.into(),
            position_m: p,
            delivery_offset_m: off,
        };
        Self {
            name: "paper-cell".into(),
            sensor: SensorParams::default(),
            working_position: vec![
                wp("Start", [-1.4, 1.1], None),
                wp("Task 1", [0.6, 0.9], Some([0.0, -0.45])),
                wp("Task 2", [-0.7, 0.9], Some([0.0, -0.45])),
                wp("Task 3", [-0.3, 0.9], Some([0.0, -0.45])),
            ],
            goal: "Start".into(),
            arm: ArmParams::default(),
            predictor: PredictorParams::default(),
            planner: PlannerParams::default(),
            task: TaskParams::default(),
            ssm: SsmParams::default(),
            robot: RobotParams::default(),
        }
    }
}

/// A checked working position.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkingPosition {
    /// Name.
    pub name: String,
    /// Scheduled position, m.
    pub position: Vector2<f64>,
    /// Delivery target of eq. 43 at the scheduled position, if the robot delivers here.
    pub delivery_offset: Option<Vector2<f64>>,
}

/// A checked cell: algorithms take only this.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    params: CellParams,
    positions: Vec<WorkingPosition>,
    goal_index: usize,
}

fn finite_pos(key: &str, v: f64) -> Result<(), CellError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("must be a positive finite number, got {v}"),
        ))
    }
}

fn nonneg(key: &str, v: f64) -> Result<(), CellError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be finite and >= 0, got {v}")))
    }
}

fn finite(key: &str, v: f64) -> Result<(), CellError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, format!("must be finite, got {v}")))
    }
}

impl CellParams {
    /// Validates every parameter and returns the checked cell.
    pub fn check(self) -> Result<Cell, CellError> {
        let s = &self.sensor;
        finite_pos("sensor.dt_s", s.dt_s)?;
        if s.dt_s > 1.0 {
            return Err(invalid(
                "sensor.dt_s",
                "a sensor period above 1 s is not a tracker; give seconds, e.g. 0.03",
            ));
        }
        if let Some(w) = &s.worker {
            let src =
                crate::io::people::Source::parse(w).map_err(|e| invalid("sensor.worker", e))?;
            if matches!(src, crate::io::people::Source::Tf { .. }) && s.person_id.is_some() {
                return Err(invalid(
                    "sensor.person_id",
                    "a TF source (tf:body_*) takes the person id from the frame name",
                ));
            }
        }
        if floor_axes(&s.floor_axes).is_none() {
            return Err(invalid(
                "sensor.floor_axes",
                "must name two distinct axes of x, y, z, e.g. \"xy\"",
            ));
        }
        if let Some(p) = &s.person_id {
            crate::io::msg::path::parse_relative(p)
                .map_err(|e| invalid("sensor.person_id", &e.message))?;
            if s.worker.is_none() {
                return Err(invalid(
                    "sensor.person_id",
                    "needs sensor.worker (a message path)",
                ));
            }
        }
        if let Some(d) = s.person_id_divisor {
            if d < 1 || s.person_id.is_none() {
                return Err(invalid(
                    "sensor.person_id_divisor",
                    "must be an integer >= 1, with sensor.person_id",
                ));
            }
        }
        let tf_source = s.worker.as_deref().is_some_and(|w| w.starts_with("tf:"));
        if s.person.is_some() && s.person_id.is_none() && !tf_source {
            return Err(invalid(
                "sensor.person",
                "needs sensor.person_id (or a tf: worker)",
            ));
        }
        if s.max_array_len == 0 {
            return Err(invalid("sensor.max_array_len", "must be at least 1"));
        }
        if s.worker_topic.is_empty() {
            return Err(invalid("sensor.worker_topic", "must not be empty"));
        }
        finite_pos("sensor.max_gap_periods", s.max_gap_periods)?;
        if s.max_gap_periods < 1.5 {
            return Err(invalid(
                "sensor.max_gap_periods",
                "must be at least 1.5 source periods",
            ));
        }
        if s.record_length_limit_bytes < 1024 {
            return Err(invalid(
                "sensor.record_length_limit_bytes",
                "must be at least 1024",
            ));
        }

        let a = &self.arm;
        for i in 0..2 {
            finite(&format!("arm.base_m[{i}]"), a.base_m[i])?;
            finite_pos(&format!("arm.link_lengths_m[{i}]"), a.link_lengths_m[i])?;
            finite_pos(&format!("arm.link_masses_kg[{i}]"), a.link_masses_kg[i])?;
            finite(&format!("arm.com_distances_m[{i}]"), a.com_distances_m[i])?;
            if a.com_distances_m[i] < 0.0 || a.com_distances_m[i] > a.link_lengths_m[i] {
                return Err(invalid(
                    format!("arm.com_distances_m[{i}]"),
                    "must lie on the link (0 <= c <= l)",
                ));
            }
            finite_pos(
                &format!("arm.link_inertias_kgm2[{i}]"),
                a.link_inertias_kgm2[i],
            )?;
            finite(&format!("arm.joint_min_rad[{i}]"), a.joint_min_rad[i])?;
            finite(&format!("arm.joint_max_rad[{i}]"), a.joint_max_rad[i])?;
            if a.joint_min_rad[i] >= a.joint_max_rad[i] {
                return Err(invalid(
                    format!("arm.joint_min_rad[{i}]"),
                    "must be below arm.joint_max_rad",
                ));
            }
            finite(&format!("arm.home_rad[{i}]"), a.home_rad[i])?;
            if a.home_rad[i] < a.joint_min_rad[i] || a.home_rad[i] > a.joint_max_rad[i] {
                return Err(invalid(
                    format!("arm.home_rad[{i}]"),
                    "home pose is outside the joint limits",
                ));
            }
            finite_pos(&format!("arm.torque_limit_nm[{i}]"), a.torque_limit_nm[i])?;
        }
        finite_pos("arm.servo_gain_1_s", a.servo_gain_1_s)?;

        let p = &self.predictor;
        if p.t_p_steps == 0 || p.t_p_steps > 10_000 {
            return Err(invalid("predictor.t_p_steps", "must be in 1..=10000"));
        }
        finite_pos("predictor.sigma_ini_m", p.sigma_ini_m)?;
        finite_pos("predictor.v_th_m_s", p.v_th_m_s)?;
        if !(2..=6).contains(&p.d) {
            return Err(invalid(
                "predictor.d",
                "autoregression order must be in 2..=6 (d-1 past positions + current)",
            ));
        }
        if p.input_smoothing_steps > crate::predict::gmr::MAX_SMOOTHING {
            return Err(invalid(
                "predictor.input_smoothing_steps",
                format!(
                    "must be in 0..={} samples (1: no smoothing; 0: the fair constant velocity's window on the first learned trial)",
                    crate::predict::gmr::MAX_SMOOTHING
                ),
            ));
        }
        if !(1..=100).contains(&p.speed_window_steps) {
            return Err(invalid(
                "predictor.speed_window_steps",
                "must be in 1..=100",
            ));
        }
        if !(p.alpha > 0.0 && p.alpha < 1.0) {
            return Err(invalid("predictor.alpha", "must be in (0, 1), e.g. 0.05"));
        }
        if !(p.beta > 0.5 && p.beta <= 1.0) {
            return Err(invalid(
                "predictor.beta",
                "must satisfy 0.5 < beta <= 1 for online EM to converge",
            ));
        }
        if !(p.pi_ini > 0.0 && p.pi_ini < 1.0) {
            return Err(invalid("predictor.pi_ini", "must be in (0, 1)"));
        }
        finite_pos("predictor.gmr_sigma_ini_m", p.gmr_sigma_ini_m)?;
        finite_pos("predictor.ridge_m2", p.ridge_m2)?;

        let q = &self.planner;
        finite_pos("planner.dt_fb_s", q.dt_fb_s)?;
        if q.dt_fb_s > s.dt_s {
            return Err(invalid(
                "planner.dt_fb_s",
                "control period must not exceed sensor.dt_s",
            ));
        }
        for (i, r) in q.r_terminal.iter().enumerate() {
            if !(r.is_finite() && *r >= 0.0) {
                return Err(invalid(
                    format!("planner.r_terminal[{i}]"),
                    "must be finite and >= 0",
                ));
            }
        }
        for i in 0..2 {
            if !(q.r_joint[i].is_finite() && q.r_joint[i] >= 0.0) {
                return Err(invalid(
                    format!("planner.r_joint[{i}]"),
                    "must be finite and >= 0",
                ));
            }
            finite_pos(
                &format!("planner.max_velocity_rad_s[{i}]"),
                q.max_velocity_rad_s[i],
            )?;
            finite_pos(
                &format!("planner.max_acceleration_rad_s2[{i}]"),
                q.max_acceleration_rad_s2[i],
            )?;
        }
        if !(q.w.is_finite() && q.w >= 0.0) {
            return Err(invalid(
                "planner.w",
                "must be finite and >= 0 (0 disables avoidance)",
            ));
        }
        finite_pos("planner.epsilon", q.epsilon)?;
        finite_pos("planner.sigma_const_m", q.sigma_const_m)?;
        finite_pos("planner.d_min", q.d_min)?;
        if q.t_o_floor_steps == 0 || q.t_o_floor_steps > p.t_p_steps {
            return Err(invalid(
                "planner.t_o_floor_steps",
                "must be in 1..=predictor.t_p_steps",
            ));
        }
        finite_pos("planner.kp", q.kp)?;

        let t = &self.task;
        finite_pos("task.target_tolerance_m", t.target_tolerance_m)?;
        finite_pos("task.rest_speed_m_s", t.rest_speed_m_s)?;
        if !(t.dwell_s.is_finite() && t.dwell_s >= 0.0) {
            return Err(invalid("task.dwell_s", "must be finite and >= 0"));
        }
        finite_pos("task.min_separation_m", t.min_separation_m)?;
        // 0 is a point (the audit's bare distance; no contacts in simulate).
        nonneg("task.body_radius_m", t.body_radius_m)?;
        finite_pos("task.max_waiting_s", t.max_waiting_s)?;
        finite_pos("task.safe_stop_after_s", t.safe_stop_after_s)?;
        finite_pos("task.safe_resume_after_s", t.safe_resume_after_s)?;

        let lf = &self.robot.link_frames;
        if !lf.is_empty() {
            if lf.len() < 2 {
                return Err(invalid(
                    "robot.link_frames",
                    "needs at least two frames (base and tool), e.g. [\"arm_base\", \"forearm\", \"tool\"]",
                ));
            }
            if let Some(f) = lf.iter().find(|f| f.trim_start_matches('/').is_empty()) {
                return Err(invalid(
                    "robot.link_frames",
                    format!("{f:?} is not a frame name"),
                ));
            }
            for (i, f) in lf.iter().enumerate() {
                if lf[..i].contains(f) {
                    return Err(invalid("robot.link_frames", format!("{f:?} appears twice")));
                }
            }
        }
        let m = &self.ssm;
        nonneg("ssm.reaction_time_s", m.reaction_time_s)?;
        if let Some(t) = m.stop_time_s {
            nonneg("ssm.stop_time_s", t)?;
        }
        finite_pos("ssm.stop_deceleration_m_s2", m.stop_deceleration_m_s2)?;
        nonneg("ssm.intrusion_m", m.intrusion_m)?;
        nonneg("ssm.human_uncertainty_m", m.human_uncertainty_m)?;
        nonneg("ssm.robot_uncertainty_m", m.robot_uncertainty_m)?;
        nonneg("ssm.tool_radius_m", m.tool_radius_m)?;
        finite_pos("ssm.max_gap_s", m.max_gap_s)?;
        finite_pos("ssm.max_clock_skew_s", m.max_clock_skew_s)?;
        if self.arm.joint_names.iter().any(|n| n.trim().is_empty())
            || self.arm.joint_names[0] == self.arm.joint_names[1]
        {
            return Err(invalid(
                "arm.joint_names",
                "needs two distinct, non-empty joint names (shoulder, elbow)",
            ));
        }

        if self.working_position.len() < 2 {
            return Err(invalid(
                "working_position",
                "need at least two working positions (Start and one task)",
            ));
        }
        let base = Vector2::from(a.base_m);
        let reach = a.link_lengths_m[0] + a.link_lengths_m[1];
        let min_reach = (a.link_lengths_m[0] - a.link_lengths_m[1]).abs();
        let mut positions = Vec::with_capacity(self.working_position.len());
        for (i, w) in self.working_position.iter().enumerate() {
            let key = format!("working_position[{i}]");
            if w.name.trim().is_empty() {
                return Err(invalid(format!("{key}.name"), "must not be empty"));
            }
            if positions.iter().any(|p: &WorkingPosition| p.name == w.name) {
                return Err(invalid(
                    format!("{key}.name"),
                    format!("duplicate name {:?}", w.name),
                ));
            }
            finite(&format!("{key}.position_m[0]"), w.position_m[0])?;
            finite(&format!("{key}.position_m[1]"), w.position_m[1])?;
            let position = Vector2::from(w.position_m);
            let delivery_offset = match w.delivery_offset_m {
                Some(o) => {
                    finite(&format!("{key}.delivery_offset_m[0]"), o[0])?;
                    finite(&format!("{key}.delivery_offset_m[1]"), o[1])?;
                    let target = position + Vector2::from(o);
                    let dist = (target - base).norm();
                    // A small margin keeps targets off the singular workspace boundary.
                    if dist > reach - 1e-3 || dist < min_reach + 1e-3 {
                        return Err(CellError::OutOfReach {
                            key,
                            x: target.x,
                            y: target.y,
                            dist,
                            min_reach,
                            reach,
                        });
                    }
                    Some(Vector2::from(o))
                }
                None => None,
            };
            if i > 0 && delivery_offset.is_none() {
                return Err(invalid(
                    format!("{key}.delivery_offset_m"),
                    "every task after Start needs a delivery offset (eq. 43)",
                ));
            }
            positions.push(WorkingPosition {
                name: w.name.clone(),
                position,
                delivery_offset,
            });
        }
        let goal_index = positions
            .iter()
            .position(|p| p.name == self.goal)
            .ok_or_else(|| {
                invalid(
                    "goal",
                    format!("{:?} is not the name of a working position", self.goal),
                )
            })?;
        Ok(Cell {
            params: self,
            positions,
            goal_index,
        })
    }
}

impl Cell {
    /// The parameters this cell was checked from.
    pub fn params(&self) -> &CellParams {
        &self.params
    }
    /// Sensor period, s.
    pub fn dt_s(&self) -> f64 {
        self.params.sensor.dt_s
    }
    /// Working positions in cycle order (Start first).
    pub fn positions(&self) -> &[WorkingPosition] {
        &self.positions
    }
    /// Index of the Goal in [`Self::positions`].
    pub fn goal_index(&self) -> usize {
        self.goal_index
    }
    /// The visiting order of one cycle as indices: Start, Task 1..n, Goal.
    pub fn cycle(&self) -> Vec<usize> {
        let mut c: Vec<usize> = (0..self.positions.len()).collect();
        c.push(self.goal_index);
        c
    }
    /// Delivery target of eq. 43 for position `i` at its scheduled place.
    pub fn delivery_target(&self, i: usize) -> Option<Vector2<f64>> {
        let p = self.positions.get(i)?;
        p.delivery_offset.map(|o| p.position + o)
    }
    /// Arm base in the cell frame, m.
    pub fn arm_base(&self) -> Vector2<f64> {
        Vector2::from(self.params.arm.base_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key_of(e: CellError) -> String {
        match e {
            CellError::Invalid { key, .. } | CellError::OutOfReach { key, .. } => key,
        }
    }

    #[test]
    fn default_cell_is_valid_and_plausible() {
        let cell = CellParams::default().check().expect("default cell checks");
        let p = cell.positions();
        let d = |a: usize, b: usize| (p[a].position - p[b].position).norm();
        assert!(d(0, 1) >= 1.2, "Start->Task 1 is a long walk");
        assert!(d(1, 2) >= 1.2, "Task 1->Task 2 is a long walk");
        assert!((d(2, 3) - 0.4).abs() < 0.05, "Task 2->Task 3 about 0.4 m");
        let reach: f64 = cell.params().arm.link_lengths_m.iter().sum();
        for i in 1..p.len() {
            let t = cell.delivery_target(i).expect("task has a target");
            assert!((t - cell.arm_base()).norm() < reach);
        }
        assert_eq!(cell.cycle(), vec![0, 1, 2, 3, 0]);
        // Table I / II defaults.
        let c = cell.params();
        assert_eq!(c.predictor.t_p_steps, 70);
        assert_eq!(c.predictor.d, 4);
        assert_eq!(c.planner.r_terminal, [400.0, 400.0, 30.0, 30.0]);
        assert_eq!(c.planner.w, 100.0);
    }

    #[test]
    fn each_invalid_parameter_is_named() {
        type Mutation = Box<dyn Fn(&mut CellParams)>;
        let cases: Vec<(&str, Mutation)> = vec![
            ("sensor.dt_s", Box::new(|c| c.sensor.dt_s = 0.0)),
            ("sensor.dt_s", Box::new(|c| c.sensor.dt_s = f64::NAN)),
            (
                "sensor.worker_topic",
                Box::new(|c| c.sensor.worker_topic.clear()),
            ),
            (
                "sensor.max_gap_periods",
                Box::new(|c| c.sensor.max_gap_periods = 1.0),
            ),
            (
                "arm.link_lengths_m[1]",
                Box::new(|c| c.arm.link_lengths_m[1] = -0.5),
            ),
            (
                "arm.joint_min_rad[0]",
                Box::new(|c| c.arm.joint_min_rad[0] = 4.0),
            ),
            ("arm.home_rad[1]", Box::new(|c| c.arm.home_rad[1] = 3.0)),
            (
                "arm.servo_gain_1_s",
                Box::new(|c| c.arm.servo_gain_1_s = 0.0),
            ),
            ("predictor.alpha", Box::new(|c| c.predictor.alpha = 1.5)),
            ("predictor.beta", Box::new(|c| c.predictor.beta = 0.5)),
            ("predictor.d", Box::new(|c| c.predictor.d = 1)),
            (
                "predictor.t_p_steps",
                Box::new(|c| c.predictor.t_p_steps = 0),
            ),
            ("planner.w", Box::new(|c| c.planner.w = -1.0)),
            ("planner.dt_fb_s", Box::new(|c| c.planner.dt_fb_s = 0.5)),
            (
                "planner.t_o_floor_steps",
                Box::new(|c| c.planner.t_o_floor_steps = 0),
            ),
            (
                "task.min_separation_m",
                Box::new(|c| c.task.min_separation_m = 0.0),
            ),
            ("goal", Box::new(|c| c.goal = "Nowhere".into())),
            (
                "working_position[2].name",
                Box::new(|c| c.working_position[2].name = "Task 1".into()),
            ),
            (
                "working_position[1].delivery_offset_m",
                Box::new(|c| c.working_position[1].delivery_offset_m = None),
            ),
            (
                "working_position[1]",
                Box::new(|c| c.working_position[1].position_m = [3.0, 3.0]),
            ),
        ];
        for (key, mutate) in cases {
            let mut c = CellParams::default();
            mutate(&mut c);
            let e = c.check().expect_err(key);
            assert_eq!(key_of(e), key);
        }
    }

    #[test]
    fn out_of_reach_names_target_and_reach() {
        let mut c = CellParams::default();
        c.working_position[1].position_m = [3.0, 3.0];
        let msg = c.check().expect_err("out of reach").to_string();
        assert!(msg.contains("outside the reach"), "{msg}");
        assert!(msg.contains("1.100"), "{msg}");
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let e = toml::from_str::<CellParams>("[predictor]\nalpah = 0.1\n").expect_err("typo");
        assert!(e.to_string().contains("alpah"), "{e}");
    }

    #[test]
    fn shipped_cell_file_equals_the_defaults() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/paper-cell/cell.toml");
        let text = std::fs::read_to_string(path).expect("shipped cell file");
        let c: CellParams = toml::from_str(&text).expect("parses");
        assert_eq!(c, CellParams::default());
    }

    #[test]
    fn toml_round_trip_of_defaults() {
        let text = toml::to_string(&CellParams::default()).expect("serialise");
        let back: CellParams = toml::from_str(&text).expect("parse");
        assert_eq!(back, CellParams::default());
    }
}
