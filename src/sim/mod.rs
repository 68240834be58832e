//! The closed loop of Sec. V-B and VI (eq. 46-47, Fig. 6), pure: the worker
//! replayed from a recording, the predictor online on what the sensor has
//! seen, the planner re-solving every sensor period from the arm's *actual*
//! state, and the robot control system at 1 kHz driving the arm's dynamics.
//!
//! # Control (documented choices)
//!
//! - Reference (eq. 46-47): the latest plan's first two states q^(t),
//!   q^(t+1) are interpolated linearly over the sensor period, q_des = q^(t) +
//!   (q^(t+1) - q^(t)) t_FB / dt_s, and dtheta_ref = dtheta_des + Kp
//!   (theta_des - theta).
//! - Low-level servo (the paper's robot has one; it gives none): a computed-
//!   torque velocity servo, tau = M(theta) (a_ff + Kv (dtheta_ref - dtheta)) +
//!   C(theta, dtheta), with a_ff the plan's acceleration (dtheta^(t+1) -
//!   dtheta^(t)) / dt_s and Kv = `arm.servo_gain_1_s`, each torque clipped to
//!   its limit.
//! - Dynamics (eq. 44) integrated by classical RK4 at dt_FB. The joint limits
//!   act as hard stops: a joint reaching one is held there with its outward
//!   speed zeroed, and the event is counted, so they are never exceeded.
//! - The worker's position between sensor samples is interpolated linearly
//!   for the distances (the sensor, and so the predictor, sees only samples).
//!
//! # The robot's task (Sec. VI-A, docs/model.md, readings 12-13)
//!
//! Idle at home. When the worker, having been seen at a working position,
//! has *left* it (eq. 3 fails and the observed position is outside that
//! position's gate: a speed flicker while working does not count) and the
//! next working position in the cycle has a delivery not yet made, the robot
//! delivers to that position's eq. 43 target, T_o = T_a (eq. 42, floor/cap of
//! docs/model.md, reading 10), avoiding the worker. Once the worker has arrived, T_o is
//! the floor: they wait for the parts (the replayed worker may walk on
//! regardless). The delivery *movement* ends when the end point is within
//! `task.target_tolerance_m` of the target at an end-point speed below
//! `task.rest_speed_m_s`; the delivery is complete when, in addition, the
//! worker has been at the position for `task.dwell_s` (or arrived and has
//! already left). Then the robot returns home (still avoiding, T_o = T_p) and
//! idles until the next delivery is due; a new delivery pre-empts a return.
//! A delivery still open when the worker reaches a later position is closed
//! as *missed* (no waiting time), and the position the worker is at gets its
//! delivery at once.
//!
//! The soft potential (eq. 26-29) leaves the arm short of a target next to a
//! standing worker: with T_o at the floor the equilibrium is where the
//! potential's pull over the horizon balances the terminal cost, measured
//! 0.1-0.16 m short on the shipped cell, hence a 0.2 m tolerance.
//!
//! # Metrics, per delivery segment (Start -> Task 1, Task 1 -> Task 2, ...)
//!
//! - Waiting time (docs/model.md, reading 12): from the worker's arrival at the position
//!   (eq. 3 holds on the observed position) to the end of the robot's
//!   delivery movement; zero when the robot is there first.
//! - Minimum distance between the end point (also the elbow) and the worker's
//!   position during the delivery movement; time spent below
//!   `task.min_separation_m`; contacts (entries below `task.body_radius_m`).

pub mod viz;

use crate::arm::{Arm, State};
use crate::cell::Cell;
use crate::plan::receding::Planner;
use crate::plan::solver::Unlimited;
use crate::plan::PlanError;
use crate::predict::arrival::{delivery_target, optimisation_length};
use crate::predict::model::{Forecaster, Predictor};
use crate::predict::online::OnlinePredictor;
use crate::track::Resampled;
use nalgebra::{Vector2, Vector4};

/// What the robot is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotState {
    /// At (or holding near) home.
    Idle,
    /// Delivering to a working position (index) for a cycle step.
    Delivering {
        /// Working position.
        position: usize,
        /// Step of the cycle the delivery is for.
        cycle_index: usize,
    },
    /// Going back home.
    Returning,
}

impl RobotState {
    /// Name used in files.
    pub fn name(self) -> &'static str {
        match self {
            RobotState::Idle => "idle",
            RobotState::Delivering { .. } => "delivering",
            RobotState::Returning => "returning",
        }
    }
}

/// Safe stop (the paper's future work): brake to rest within the joint
/// acceleration limits when the abnormality score stays above its threshold
/// for `after_s`, or while the tracker has lost the worker; resume once the
/// score has been normal for `resume_s` (or the worker is tracked again).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeStopParams {
    /// Threshold on the one-step-ahead D_M^2 (a_th,2(alpha)).
    pub threshold_d2: f64,
    /// Time above the threshold before stopping, s.
    pub after_s: f64,
    /// Time back below it before resuming, s.
    pub resume_s: f64,
    /// Braking deceleration per joint, rad/s^2 (the planner's limits).
    pub max_acceleration: [f64; 2],
}

impl SafeStopParams {
    /// The cell's parameters: threshold a_th,2(alpha), `task.safe_stop_after_s`,
    /// `task.safe_resume_after_s`, `planner.max_acceleration_rad_s2`.
    pub fn from_cell(cell: &Cell) -> Result<Self, crate::gauss::GaussError> {
        let p = cell.params();
        Ok(Self {
            threshold_d2: crate::gauss::chi2_threshold(2, p.predictor.alpha)?,
            after_s: p.task.safe_stop_after_s,
            resume_s: p.task.safe_resume_after_s,
            max_acceleration: p.planner.max_acceleration_rad_s2,
        })
    }
}

/// Why the robot stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The abnormality score stayed above its threshold.
    Abnormality,
    /// No observation of the worker (a gap in the track).
    TrackingLost,
}

impl StopReason {
    /// Name used in files.
    pub fn name(self) -> &'static str {
        match self {
            StopReason::Abnormality => "abnormality",
            StopReason::TrackingLost => "tracking_lost",
        }
    }
}

/// One safe stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeStopEvent {
    /// Why.
    pub reason: StopReason,
    /// Braking started, s.
    pub start_s: f64,
    /// Resumed, s (None: still stopped at the end of the recording).
    pub end_s: Option<f64>,
    /// Arm at rest (all joint speeds below 1e-3 rad/s), s.
    pub at_rest_s: Option<f64>,
    /// Largest score while stopped (NaN for tracking loss).
    pub max_score: f64,
}

/// Simulation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSettings {
    /// Control steps per output row (10: a row every 10 ms at dt_FB = 1 ms).
    pub decimate: usize,
    /// Safe stop, when enabled.
    pub safe_stop: Option<SafeStopParams>,
    /// Keep a replay frame per sensor step and the events (for viz.mcap).
    pub viz: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            decimate: 10,
            safe_stop: None,
            viz: false,
        }
    }
}

/// The state table, one row every `decimate` control steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimColumns {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Joint angles, rad.
    pub theta1: Vec<f64>,
    /// Joint angles, rad.
    pub theta2: Vec<f64>,
    /// Joint speeds, rad/s.
    pub dtheta1: Vec<f64>,
    /// Joint speeds, rad/s.
    pub dtheta2: Vec<f64>,
    /// Applied torques, N m.
    pub tau1: Vec<f64>,
    /// Applied torques, N m.
    pub tau2: Vec<f64>,
    /// End point, m.
    pub end_x: Vec<f64>,
    /// End point, m.
    pub end_y: Vec<f64>,
    /// Elbow, m.
    pub elbow_x: Vec<f64>,
    /// Elbow, m.
    pub elbow_y: Vec<f64>,
    /// Worker position (interpolated between samples), m.
    pub worker_x: Vec<f64>,
    /// Worker position, m.
    pub worker_y: Vec<f64>,
    /// One-step-ahead predicted worker mean, m (none before the history fills).
    pub pred_x: Vec<Option<f64>>,
    /// One-step-ahead predicted worker mean, m.
    pub pred_y: Vec<Option<f64>>,
    /// Largest predicted standard deviation over the horizon used, m.
    pub pred_sigma_max: Vec<Option<f64>>,
    /// Robot state.
    pub state: Vec<String>,
    /// Working position being delivered to.
    pub delivering_to: Vec<Option<u32>>,
    /// Safe stop active (braking or held).
    pub safe_stop: Vec<bool>,
    /// One-step-ahead abnormality score D_M^2 of the last observation.
    pub abnormality_d2: Vec<Option<f64>>,
    /// End point to worker distance, m.
    pub dist_end_m: Vec<f64>,
    /// Elbow to worker distance, m.
    pub dist_elbow_m: Vec<f64>,
}

/// Metrics of one delivery (a segment of the cycle).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SegmentMetrics {
    /// Working position the worker came from.
    pub from: usize,
    /// Working position delivered to.
    pub to: usize,
    /// Delivery started, s.
    pub started_s: f64,
    /// Worker's arrival at `to` (eq. 3), s.
    pub worker_arrived_s: Option<f64>,
    /// End of the robot's delivery movement, s.
    pub robot_reached_s: Option<f64>,
    /// Waiting time, s (docs/model.md, reading 12); None if the delivery never finished.
    pub waiting_s: Option<f64>,
    /// Minimum end-point distance to the worker during the delivery movement, m.
    pub min_distance_end_m: f64,
    /// The same minimum over the part of the delivery movement before the
    /// worker's arrival at `to` (eq. 3), i.e. while the worker was still on
    /// the way, m; infinite when the worker was there before the delivery
    /// started. With the handover after the arrival it makes up
    /// `min_distance_end_m` (the smaller of the two phases).
    pub min_distance_end_walking_m: f64,
    /// Minimum elbow distance to the worker during the delivery movement, m.
    pub min_distance_elbow_m: f64,
    /// Minimum distance of points along the links (1/3 and 2/3 of each) to
    /// the worker during the delivery movement, m.
    pub min_distance_links_m: f64,
    /// Time the end point or elbow spent below the required separation, s.
    pub time_below_separation_s: f64,
    /// Entries of the end point or elbow into the worker's body radius.
    pub contacts: u32,
    /// The worker left (or went past) the position before the delivery was
    /// complete: no waiting time.
    pub missed: bool,
}

/// Solver statistics over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolverSummary {
    /// Solves.
    pub solves: u64,
    /// Solves that ended by a convergence rule.
    pub converged: u64,
    /// Total iterations.
    pub iterations: u64,
    /// Most iterations of one solve.
    pub max_iterations: u32,
    /// Solves the basin guard's cold start won.
    pub cold_won: u64,
    /// Wall time of all solves, s (machine-dependent: written only on request).
    pub wall_total_s: f64,
    /// Longest solve, s.
    pub wall_max_s: f64,
}

impl SimColumns {
    /// Appends one row: the arm state and torque, [end point, elbow,
    /// worker], (one-step prediction, largest predicted sigma), the robot
    /// state, (end, elbow) distances to the worker, (safe stop, score).
    #[allow(clippy::too_many_arguments)]
    fn push_row(
        &mut self,
        t_s: f64,
        q: &State,
        tau: &Vector2<f64>,
        points: [Vector2<f64>; 3],
        pred: (Option<Vector2<f64>>, Option<f64>),
        state: RobotState,
        dist: (f64, f64),
        stop: (bool, Option<f64>),
    ) {
        let [end, elbow, worker] = points;
        self.t_s.push(t_s);
        self.theta1.push(q[0]);
        self.theta2.push(q[1]);
        self.dtheta1.push(q[2]);
        self.dtheta2.push(q[3]);
        self.tau1.push(tau.x);
        self.tau2.push(tau.y);
        self.end_x.push(end.x);
        self.end_y.push(end.y);
        self.elbow_x.push(elbow.x);
        self.elbow_y.push(elbow.y);
        self.worker_x.push(worker.x);
        self.worker_y.push(worker.y);
        self.pred_x.push(pred.0.map(|v| v.x));
        self.pred_y.push(pred.0.map(|v| v.y));
        self.pred_sigma_max.push(pred.1);
        self.state.push(state.name().to_string());
        self.delivering_to.push(match state {
            RobotState::Delivering { position, .. } => Some(position as u32),
            _ => None,
        });
        self.dist_end_m.push(dist.0);
        self.dist_elbow_m.push(dist.1);
        self.safe_stop.push(stop.0);
        self.abnormality_d2.push(stop.1);
    }
}

/// What a simulation produced.
#[derive(Debug, Clone, Default)]
pub struct SimRun {
    /// State rows.
    pub table: SimColumns,
    /// One entry per delivery.
    pub segments: Vec<SegmentMetrics>,
    /// Solver statistics.
    pub solver: SolverSummary,
    /// Control steps a joint spent held at a limit.
    pub joint_limit_steps: u64,
    /// Control steps with a torque at its limit.
    pub torque_limit_steps: u64,
    /// Safe stops, in time order.
    pub safe_stops: Vec<SafeStopEvent>,
    /// Replay frames (with [`SimSettings::viz`]).
    pub viz: Vec<viz::VizFrame>,
    /// Events for the replay's log (with [`SimSettings::viz`]).
    pub events: Vec<viz::VizEvent>,
}

/// Per-delivery bookkeeping during the run.
#[derive(Debug, Clone, Copy)]
struct Live {
    m: SegmentMetrics,
    target: Vector2<f64>,
    worker_since: Option<f64>,
    in_contact: bool,
    moving: bool,
}

/// Runs the closed loop over `track`.
pub fn simulate(
    predictor: &Predictor,
    f: &mut dyn Forecaster,
    track: &Resampled,
    cell: &Cell,
    planner: &mut Planner,
    settings: &SimSettings,
) -> Result<SimRun, PlanError> {
    let params = cell.params();
    let (t_p, floor) = (params.predictor.t_p_steps, params.planner.t_o_floor_steps);
    let task_p = &params.task;
    let dt = track.dt_s;
    let dt_fb = params.planner.dt_fb_s;
    let sub = ((dt / dt_fb).round() as usize).max(1);
    let h = dt / sub as f64;
    let kp = params.planner.kp;
    let kv = params.arm.servo_gain_1_s;
    let arm: Arm = *planner.arm();
    let (jmin, jmax) = arm.joint_limits();
    let tau_max = arm.torque_limit();
    let home = arm.home();
    let home_end = arm.end_point(&home);
    let mut q = State::new(home.x, home.y, 0.0, 0.0);
    let mut op = OnlinePredictor::new(cell, f.history_len());
    let mut run = SimRun::default();
    let mut state = RobotState::Idle;
    let mut delivered_upto: Option<usize> = None;
    let mut live: Option<Live> = None;
    let mut last_position = 0usize;
    // No delivery starts before the worker has been seen at a working position.
    let mut seen_position = false;
    let mut step_count = 0usize;
    let end_speed =
        |q: &State| (arm.jacobian(&Vector2::new(q[0], q[1])) * Vector2::new(q[2], q[3])).norm();
    let ss = settings.safe_stop;
    let amax = ss.map_or([f64::INFINITY; 2], |s| s.max_acceleration);
    let (mut above_since, mut below_since): (Option<f64>, Option<f64>) = (None, None);
    let mut stopped: Option<SafeStopEvent> = None;
    let mut prev_end: Option<f64> = None;
    for seg in &track.segments {
        planner.reset();
        let p = &seg.points;
        // A gap in the track: the tracker lost the worker. With safe stop the
        // arm brakes to rest and holds until the worker is seen again.
        if let (Some(ss), Some(t_end)) = (ss, prev_end) {
            let n = ((seg.t0_s - t_end) / h).round().max(0.0) as usize;
            if n > 1 {
                if let Some(mut ev) = stopped.take() {
                    ev.end_s = Some(t_end);
                    run.safe_stops.push(ev);
                }
                if settings.viz {
                    run.events.push(viz::VizEvent {
                        t_s: t_end,
                        level: 3,
                        message: format!(
                            "safe stop: tracker lost the worker for {:.2} s",
                            seg.t0_s - t_end
                        ),
                    });
                }
                let mut ev = SafeStopEvent {
                    reason: StopReason::TrackingLost,
                    start_s: t_end,
                    end_s: Some(seg.t0_s),
                    at_rest_s: None,
                    max_score: f64::NAN,
                };
                for i in 1..n {
                    let acc = brake_acc(&q, kv, &ss.max_acceleration);
                    let mut tau = arm.inverse_dynamics(&q, &acc);
                    for j in 0..2 {
                        tau[j] = tau[j].clamp(-tau_max[j], tau_max[j]);
                    }
                    q = arm.rk4_step(&q, &tau, h);
                    for j in 0..2 {
                        q[j] = q[j].clamp(jmin[j], jmax[j]);
                    }
                    let ts = t_end + i as f64 * h;
                    if ev.at_rest_s.is_none() && q[2].abs().max(q[3].abs()) < 1e-3 {
                        ev.at_rest_s = Some(ts);
                    }
                    step_count += 1;
                    if step_count % settings.decimate.max(1) == 0 {
                        let end = arm.end_point_at(&q);
                        let elbow = arm.elbow(&Vector2::new(q[0], q[1]));
                        let nan = Vector2::new(f64::NAN, f64::NAN);
                        run.table.push_row(
                            ts,
                            &q,
                            &tau,
                            [end, elbow, nan],
                            (None, None),
                            state,
                            (f64::NAN, f64::NAN),
                            (true, None),
                        );
                    }
                }
                run.safe_stops.push(ev);
                (above_since, below_since) = (None, None);
            }
        }
        prev_end = Some(seg.t0_s + p.len().saturating_sub(1) as f64 * dt);
        let mut have_prev = false;
        for t in 0..p.len() {
            let t_s = seg.t0_s + t as f64 * dt;
            // Abnormality: the observation under the previous step's one-step
            // prediction (before this step's forecast replaces it).
            let score = (have_prev && t > 0)
                .then(|| {
                    let s0 = op.rollout()[0];
                    let d = Vector2::from(p[t]) - s0.mean;
                    // Without an adaptive inflation (Forecaster::inflation).
                    s0.cov
                        .try_inverse()
                        .map(|ci| (d.transpose() * ci * d)[(0, 0)] * f.inflation())
                })
                .flatten();
            if let Some(ss) = ss {
                match score {
                    Some(d2) if d2 > ss.threshold_d2 => {
                        below_since = None;
                        let since = *above_since.get_or_insert(t_s);
                        if let Some(ev) = stopped.as_mut() {
                            ev.max_score = ev.max_score.max(d2);
                        } else if t_s - since >= ss.after_s {
                            if settings.viz {
                                run.events.push(viz::VizEvent { t_s, level: 3, message: format!("safe stop: abnormality D_M^2 = {d2:.1} above {:.2} for {:.2} s", ss.threshold_d2, t_s - since) });
                            }
                            stopped = Some(SafeStopEvent {
                                reason: StopReason::Abnormality,
                                start_s: t_s,
                                end_s: None,
                                at_rest_s: None,
                                max_score: d2,
                            });
                        }
                    }
                    _ => {
                        above_since = None;
                        if stopped.is_some() {
                            let since = *below_since.get_or_insert(t_s);
                            if t_s - since >= ss.resume_s {
                                if let Some(mut ev) = stopped.take() {
                                    ev.end_s = Some(t_s);
                                    run.safe_stops.push(ev);
                                    if settings.viz {
                                        run.events.push(viz::VizEvent {
                                            t_s,
                                            level: 2,
                                            message: "safe stop ended: abnormality normal again"
                                                .into(),
                                        });
                                    }
                                }
                                below_since = None;
                                planner.reset();
                            }
                        }
                    }
                }
            }
            let braking = stopped.is_some();
            let task = op.observe(predictor, p, t);
            if let Some(i) = task {
                last_position = i;
                seen_position = true;
            }
            let have = op.forecast(predictor, f, p, t);
            have_prev = have;
            let with_delivery = |i: usize| cell.positions()[i].delivery_offset.is_some();
            // Robot task logic at the sensor rate.
            let next = op.next_position();
            // The worker has *left* the last position: eq. 3 fails and the
            // observed position is outside that position's gate (a speed
            // flicker while working at a task does not count as leaving).
            let x_now = Vector2::from(p[t]);
            let departed =
                task.is_none() && predictor.working.nearest_within(&x_now) != Some(last_position);
            // A delivery still open when the worker reaches a *later* position
            // is closed as missed (no waiting time) and the next one is due.
            if let (RobotState::Delivering { cycle_index, .. }, Some(l)) = (state, live) {
                if op.cycle_index() > cycle_index {
                    let mut m = l.m;
                    m.missed = true;
                    if settings.viz {
                        run.events.push(viz::VizEvent {
                            t_s,
                            level: 3,
                            message: format!(
                                "delivery to {} missed: the worker reached a later position",
                                cell.positions()[m.to].name
                            ),
                        });
                    }
                    run.segments.push(m);
                    delivered_upto = Some(cycle_index);
                    live = None;
                    state = RobotState::Returning;
                }
            }
            let cidx = op.cycle_index() + 1;
            let undelivered = |c: usize| delivered_upto.is_none_or(|d| d < c);
            let cur = op.cycle_index();
            // Due: the next position's delivery once the worker has left; or,
            // when a delivery was missed, the one of the position the worker
            // is already at (waiting from now).
            let due = match task {
                Some(i)
                    if cur > 0
                        && i == op.last_position()
                        && with_delivery(i)
                        && undelivered(cur) =>
                {
                    Some((i, cur))
                }
                _ => next
                    .filter(|&n| with_delivery(n) && undelivered(cidx) && departed)
                    .map(|n| (n, cidx)),
            };
            if let (Some((n, c)), true) = (due, seen_position) {
                if !matches!(state, RobotState::Delivering { .. }) {
                    state = RobotState::Delivering {
                        position: n,
                        cycle_index: c,
                    };
                    if settings.viz {
                        run.events.push(viz::VizEvent {
                            t_s,
                            level: 2,
                            message: format!("delivery to {} started", cell.positions()[n].name),
                        });
                    }
                    let target = delivery_target(&predictor.working, cell, n).unwrap_or(home_end);
                    live = Some(Live {
                        m: SegmentMetrics {
                            from: op.cycle_position(c - 1).unwrap_or(last_position),
                            to: n,
                            started_s: t_s,
                            min_distance_end_m: f64::INFINITY,
                            min_distance_end_walking_m: f64::INFINITY,
                            min_distance_elbow_m: f64::INFINITY,
                            min_distance_links_m: f64::INFINITY,
                            ..SegmentMetrics::default()
                        },
                        target,
                        worker_since: None,
                        in_contact: false,
                        moving: true,
                    });
                }
            }
            if let (RobotState::Delivering { position, .. }, Some(l)) = (state, live.as_mut()) {
                if task == Some(position) {
                    let since = *l.worker_since.get_or_insert(t_s);
                    l.m.worker_arrived_s.get_or_insert(since);
                } else {
                    l.worker_since = None;
                }
            }
            // Plan (or hold) for this sensor period.
            let (x0, x1) = match (state, have && !braking) {
                (RobotState::Idle, _) | (_, false) => (q, State::new(q[0], q[1], 0.0, 0.0)),
                (RobotState::Delivering { position, .. }, true) => {
                    let target = live.map_or(home_end, |l| l.target);
                    // Once the worker has arrived, they wait for the parts
                    // (the replayed worker may walk on): the floor horizon.
                    let at = task == Some(position)
                        || live.is_some_and(|l| l.m.worker_arrived_s.is_some());
                    let arrival = if at { None } else { op.arrival() };
                    let t_o = optimisation_length(arrival, at, floor, t_p);
                    solve(planner, &q, &target, t_o, op.rollout(), &mut run.solver)?
                }
                (RobotState::Returning, true) => {
                    solve(planner, &q, &home_end, t_p, op.rollout(), &mut run.solver)?
                }
            };
            if settings.viz {
                let th = Vector2::new(q[0], q[1]);
                let solved = have && !braking && !matches!(state, RobotState::Idle);
                run.viz.push(viz::VizFrame {
                    t_s,
                    worker: Vector2::from(p[t]),
                    prediction: if have {
                        op.rollout()
                            .iter()
                            .step_by(5)
                            .map(|s| (s.mean, s.cov))
                            .collect()
                    } else {
                        Vec::new()
                    },
                    plan: if solved {
                        planner
                            .states()
                            .iter()
                            .map(|x| arm.end_point_at(x))
                            .collect()
                    } else {
                        Vec::new()
                    },
                    arm: [arm.base(), arm.elbow(&th), arm.end_point(&th)],
                    target: match state {
                        RobotState::Delivering { .. } => live.map(|l| l.target),
                        RobotState::Returning => Some(home_end),
                        RobotState::Idle => None,
                    },
                    state: state.name(),
                    safe_stop: braking,
                });
            }
            let pred = have.then(|| op.rollout()[0].mean);
            let sigma = have.then(|| {
                op.rollout()
                    .iter()
                    .map(|s| s.cov.symmetric_eigenvalues().max().max(0.0).sqrt())
                    .fold(0.0, f64::max)
            });
            let w0 = Vector2::from(p[t]);
            let w1 = p.get(t + 1).map_or(w0, |v| Vector2::from(*v));
            let a_ff = (Vector2::new(x1[2], x1[3]) - Vector2::new(x0[2], x0[3])) / dt;
            for i in 0..sub {
                let frac = i as f64 / sub as f64;
                let des: Vector4<f64> = x0 + (x1 - x0) * frac;
                let th = Vector2::new(q[0], q[1]);
                let dth = Vector2::new(q[2], q[3]);
                let dth_ref =
                    Vector2::new(des[2], des[3]) + kp * (Vector2::new(des[0], des[1]) - th);
                let acc = if braking {
                    brake_acc(&q, kv, &amax)
                } else {
                    a_ff + kv * (dth_ref - dth)
                };
                let mut tau = arm.inverse_dynamics(&q, &acc);
                let mut clipped = false;
                for j in 0..2 {
                    if tau[j].abs() > tau_max[j] {
                        tau[j] = tau[j].clamp(-tau_max[j], tau_max[j]);
                        clipped = true;
                    }
                }
                run.torque_limit_steps += u64::from(clipped);
                q = arm.rk4_step(&q, &tau, h);
                let mut held = false;
                for j in 0..2 {
                    if q[j] < jmin[j] {
                        q[j] = jmin[j];
                        q[2 + j] = q[2 + j].max(0.0);
                        held = true;
                    } else if q[j] > jmax[j] {
                        q[j] = jmax[j];
                        q[2 + j] = q[2 + j].min(0.0);
                        held = true;
                    }
                }
                run.joint_limit_steps += u64::from(held);
                let ts = t_s + (i + 1) as f64 * h;
                if let Some(ev) = stopped.as_mut().filter(|e| e.at_rest_s.is_none()) {
                    if q[2].abs().max(q[3].abs()) < 1e-3 {
                        ev.at_rest_s = Some(ts);
                    }
                }
                let worker = w0 + (w1 - w0) * ((i + 1) as f64 / sub as f64);
                let end = arm.end_point_at(&q);
                let elbow = arm.elbow(&Vector2::new(q[0], q[1]));
                let (de, dl) = ((end - worker).norm(), (elbow - worker).norm());
                if let (RobotState::Delivering { .. }, Some(l)) = (state, live.as_mut()) {
                    if l.moving {
                        l.m.min_distance_end_m = l.m.min_distance_end_m.min(de);
                        if l.m.worker_arrived_s.is_none() {
                            l.m.min_distance_end_walking_m = l.m.min_distance_end_walking_m.min(de);
                        }
                        l.m.min_distance_elbow_m = l.m.min_distance_elbow_m.min(dl);
                        let base = arm.base();
                        for fr in [1.0 / 3.0, 2.0 / 3.0] {
                            for pt in [base + (elbow - base) * fr, elbow + (end - elbow) * fr] {
                                l.m.min_distance_links_m =
                                    l.m.min_distance_links_m.min((pt - worker).norm());
                            }
                        }
                        if de.min(dl) < task_p.min_separation_m {
                            l.m.time_below_separation_s += h;
                        }
                        let inside = de.min(dl) < task_p.body_radius_m;
                        if inside && !l.in_contact {
                            l.m.contacts += 1;
                        }
                        l.in_contact = inside;
                        if (end - l.target).norm() < task_p.target_tolerance_m
                            && end_speed(&q) < task_p.rest_speed_m_s
                        {
                            l.moving = false;
                            l.m.robot_reached_s = Some(ts);
                        }
                    }
                }
                step_count += 1;
                if step_count % settings.decimate.max(1) == 0 {
                    run.table.push_row(
                        ts,
                        &q,
                        &tau,
                        [end, elbow, worker],
                        (pred, sigma),
                        state,
                        (de, dl),
                        (braking, score),
                    );
                }
            }
            // Delivery complete: the movement ended and the worker has dwelt.
            if let (RobotState::Delivering { cycle_index, .. }, Some(l)) = (state, live) {
                let dwelt = l
                    .worker_since
                    .is_some_and(|s| t_s + dt - s >= task_p.dwell_s);
                // The replayed worker may have left while waiting: then the
                // delivery completes when the movement ends.
                let left = l.worker_since.is_none() && l.m.worker_arrived_s.is_some();
                if !l.moving && (dwelt || left) {
                    let mut m = l.m;
                    m.waiting_s = match (m.worker_arrived_s, m.robot_reached_s) {
                        (Some(a), Some(r)) => Some((r - a).max(0.0)),
                        _ => None,
                    };
                    if settings.viz {
                        run.events.push(viz::VizEvent {
                            t_s,
                            level: 2,
                            message: format!(
                                "delivery to {} complete, waiting {} s",
                                cell.positions()[m.to].name,
                                m.waiting_s.map_or("-".to_string(), |w| format!("{w:.2}"))
                            ),
                        });
                    }
                    run.segments.push(m);
                    delivered_upto = Some(cycle_index);
                    live = None;
                    state = RobotState::Returning;
                }
            }
            if state == RobotState::Returning
                && (arm.end_point_at(&q) - home_end).norm() < task_p.target_tolerance_m
                && end_speed(&q) < task_p.rest_speed_m_s
            {
                state = RobotState::Idle;
            }
        }
    }
    if let Some(ev) = stopped.take() {
        run.safe_stops.push(ev);
    }
    // A delivery still open at the end of the recording is reported unfinished.
    if let Some(l) = live {
        run.segments.push(l.m);
    }
    Ok(run)
}

/// Joint accelerations that brake `q` to rest within `amax` (a velocity
/// servo towards zero, each joint clipped to its limit).
fn brake_acc(q: &State, kv: f64, amax: &[f64; 2]) -> Vector2<f64> {
    Vector2::new(
        (-kv * q[2]).clamp(-amax[0], amax[0]),
        (-kv * q[3]).clamp(-amax[1], amax[1]),
    )
}

/// One planner step; returns the plan's first two states.
fn solve(
    planner: &mut Planner,
    q: &State,
    target: &Vector2<f64>,
    t_o: usize,
    rollout: &[crate::predict::gmr::Step],
    s: &mut SolverSummary,
) -> Result<(State, State), PlanError> {
    let t0 = std::time::Instant::now();
    let rep = planner.step(q, target, t_o, rollout, &Unlimited)?;
    let el = t0.elapsed().as_secs_f64();
    s.wall_total_s += el;
    s.wall_max_s = s.wall_max_s.max(el);
    s.solves += 1;
    s.converged += u64::from(rep.stats.termination.converged());
    s.iterations += rep.stats.iterations as u64;
    s.max_iterations = s.max_iterations.max(rep.stats.iterations as u32);
    s.cold_won += u64::from(rep.cold_won);
    let xs = planner.states();
    Ok((xs[0], xs[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::solver::SolveOptions;
    use crate::plan::Avoidance;

    #[test]
    fn delivers_to_task_1_and_measures_waiting_and_distance() {
        let (cell, tr, pred, mut f) = crate::predict::online::walk_fixture(40);
        let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
        let run = simulate(
            &pred,
            &mut f,
            &tr,
            &cell,
            &mut planner,
            &SimSettings::default(),
        )
        .expect("simulate");
        assert_eq!(run.segments.len(), 1, "{:?}", run.segments);
        let s = run.segments[0];
        assert_eq!((s.from, s.to), (0, 1));
        assert!(
            s.worker_arrived_s.is_some() && s.robot_reached_s.is_some(),
            "{s:?}"
        );
        let w = s.waiting_s.expect("finished");
        assert!((0.0..2.0).contains(&w), "waiting {w}");
        assert!(
            s.min_distance_end_m.is_finite() && s.min_distance_end_m > 0.2,
            "{s:?}"
        );
        // The walk phase is part of the movement, so its minimum is never
        // below the whole movement's; here (the worker walks from Start to
        // the task the arm delivers to) it is strictly above: the arm is
        // farther from the worker on the way than at the handover.
        assert!(
            s.min_distance_end_walking_m.is_finite()
                && s.min_distance_end_walking_m > s.min_distance_end_m,
            "{s:?}"
        );
        let arrived = s.worker_arrived_s.expect("arrived");
        let before = run
            .table
            .t_s
            .iter()
            .zip(&run.table.dist_end_m)
            .filter(|(t, _)| (s.started_s..arrived).contains(*t))
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min);
        // The state table is decimated (every 10 ms): its minimum over the
        // walk is the 1 kHz one to within 10 ms of arm motion.
        assert!(
            before >= s.min_distance_end_walking_m - 1e-12
                && before - s.min_distance_end_walking_m < 0.02,
            "table {before} vs {}",
            s.min_distance_end_walking_m
        );
        assert!(run.solver.solves > 50 && run.solver.converged * 100 >= run.solver.solves * 95);
        // Rows every 10 ms; joint limits never exceeded.
        assert!(run.table.t_s.len() > 300);
        let (lo, hi) = planner.arm().joint_limits();
        for (a, b) in run.table.theta1.iter().zip(&run.table.theta2) {
            assert!(*a >= lo[0] && *a <= hi[0] && *b >= lo[1] && *b <= hi[1]);
        }
        // The arm ends near the target or on its way home.
        assert!(run.table.state.iter().any(|s| s == "delivering"));
    }

    /// The walk of the fixture with the worker's track displaced sideways
    /// mid-walk (an irregular swerve the model has never seen), or cut by a
    /// tracking gap.
    fn altered(tr: &Resampled, swerve: bool) -> Resampled {
        let mut tr = tr.clone();
        let pts = tr.segments[0].points.clone();
        let n = pts.len();
        let mid = 40 + (n - 100) / 2;
        if swerve {
            for (k, p) in tr.segments[0]
                .points
                .iter_mut()
                .enumerate()
                .skip(mid)
                .take(25)
            {
                p[1] -= 0.4 * ((k - mid) as f64 / 25.0 * std::f64::consts::PI).sin();
            }
        } else {
            // 1 s without observations (33 samples) mid-walk.
            let dt = tr.dt_s;
            let (a, b) = (pts[..mid].to_vec(), pts[mid + 33..].to_vec());
            tr.segments = vec![
                crate::track::Segment {
                    t0_s: 0.0,
                    points: a,
                },
                crate::track::Segment {
                    t0_s: (mid + 33) as f64 * dt,
                    points: b,
                },
            ];
        }
        tr
    }

    #[test]
    fn safe_stop_brakes_within_limits_on_abnormal_motion_and_on_tracking_loss() {
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(40);
        let ss = SafeStopParams::from_cell(&cell).expect("params");
        let settings = SimSettings {
            safe_stop: Some(ss),
            ..SimSettings::default()
        };
        let sim = |tr: &Resampled, settings: &SimSettings| {
            let mut f = crate::predict::model::GmrForecaster {
                compiled: pred.gmr.compile(1e-9).expect("compile"),
                mode: crate::predict::gmr::RolloutMode::MomentMatching,
            };
            let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
            simulate(&pred, &mut f, tr, &cell, &mut planner, settings).expect("simulate")
        };
        // The regular walk the model learned: no stop.
        assert!(sim(&tr, &settings).safe_stops.is_empty());
        // A swerve: the score exceeds a_th,2 long enough, the arm brakes to
        // rest within the acceleration limits, then resumes.
        let swerve = altered(&tr, true);
        let run = sim(&swerve, &settings);
        assert_eq!(run.safe_stops.len(), 1, "{:?}", run.safe_stops);
        let e = run.safe_stops[0];
        assert_eq!(e.reason, StopReason::Abnormality);
        assert!(e.max_score > ss.threshold_d2);
        let (start, end) = (e.start_s, e.end_s.expect("resumed"));
        assert!(e.at_rest_s.is_some_and(|r| r > start && r <= end), "{e:?}");
        let c = &run.table;
        let amax = cell.params().planner.max_acceleration_rad_s2;
        for k in 1..c.t_s.len() {
            if c.safe_stop[k] && c.safe_stop[k - 1] {
                let dt = c.t_s[k] - c.t_s[k - 1];
                let a1 = (c.dtheta1[k] - c.dtheta1[k - 1]) / dt;
                let a2 = (c.dtheta2[k] - c.dtheta2[k - 1]) / dt;
                // Torque held over each 1 ms RK4 step: the realised deceleration is within 1 %.
                assert!(
                    a1.abs() <= amax[0] * 1.01 && a2.abs() <= amax[1] * 1.01,
                    "t {} a {a1} {a2}",
                    c.t_s[k]
                );
            }
        }
        assert!(c.safe_stop.iter().any(|&b| b) && !c.safe_stop.last().copied().unwrap_or(true));
        // Without safe stop the same swerve runs through.
        assert!(sim(&swerve, &SimSettings::default()).safe_stops.is_empty());
        // A tracking gap: one stop for the gap, the arm held, no panic.
        let gap = altered(&tr, false);
        let run = sim(&gap, &settings);
        let lost: Vec<_> = run
            .safe_stops
            .iter()
            .filter(|e| e.reason == StopReason::TrackingLost)
            .collect();
        assert_eq!(lost.len(), 1, "{:?}", run.safe_stops);
        assert!((lost[0].end_s.expect("end") - lost[0].start_s - 34.0 * cell.dt_s()).abs() < 1e-9);
        assert!(
            run.table.worker_x.iter().any(|x| x.is_nan()),
            "gap rows carry no worker"
        );
    }

    #[test]
    fn a_worker_standing_at_a_task_is_served_and_one_who_never_arrives_is_unfinished() {
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(40);
        let sim = |tr: &Resampled| {
            let mut f = crate::predict::model::GmrForecaster {
                compiled: pred.gmr.compile(1e-9).expect("compile"),
                mode: crate::predict::gmr::RolloutMode::MomentMatching,
            };
            let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
            simulate(
                &pred,
                &mut f,
                tr,
                &cell,
                &mut planner,
                &SimSettings::default(),
            )
            .expect("simulate")
        };
        let dt = tr.dt_s;
        let at = |p: Vector2<f64>, n: usize| Resampled {
            dt_s: dt,
            segments: vec![crate::track::Segment {
                t0_s: 0.0,
                points: vec![[p.x, p.y]; n],
            }],
        };
        // Standing at Task 1 from the first sample for 6 s: the delivery is
        // due at once, the waiting time counts from the first detection.
        let t1 = cell.positions()[1].position;
        let run = sim(&at(t1, 200));
        assert_eq!(run.segments.len(), 1, "{:?}", run.segments);
        let s = run.segments[0];
        assert_eq!(s.to, 1);
        // The worker was there before the delivery started: no walk phase.
        assert_eq!(s.min_distance_end_walking_m, f64::INFINITY, "{s:?}");
        let w = s.waiting_s.expect("delivered");
        assert!(
            s.worker_arrived_s.is_some_and(|a| a < 0.5) && w > 0.0,
            "{s:?}"
        );
        // Standing at Start all along: nothing is due, the arm never moves.
        let run = sim(&at(cell.positions()[0].position, 200));
        assert!(run.segments.is_empty());
        assert!(run.table.state.iter().all(|s| s == "idle"));
        // Leaving Start away from every working position and standing there
        // for good: the delivery to Task 1 starts, never completes, and is
        // reported unfinished. (Half way to Task 1 would be Task 3 here.)
        let s0 = cell.positions()[0].position;
        let away = s0 + Vector2::new(0.0, 0.6);
        let mut pts = vec![[s0.x, s0.y]; 40];
        for k in 1..=20 {
            let q = s0 + (away - s0) * (k as f64 / 20.0);
            pts.push([q.x, q.y]);
        }
        pts.extend(std::iter::repeat_n([away.x, away.y], 150));
        let run = sim(&Resampled {
            dt_s: dt,
            segments: vec![crate::track::Segment {
                t0_s: 0.0,
                points: pts,
            }],
        });
        assert_eq!(run.segments.len(), 1, "{:?}", run.segments);
        let s = run.segments[0];
        assert!(
            s.worker_arrived_s.is_none() && s.waiting_s.is_none() && !s.missed,
            "{s:?}"
        );
        assert!(run.table.end_x.iter().all(|v| v.is_finite()));
    }
}
