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

pub mod cause;
pub mod record;
pub mod settle;
pub mod viz;

use crate::arm::{Arm, State};
use crate::cell::{Cell, TaskParams};
use crate::plan::receding::Planner;
use crate::plan::solver::Unlimited;
use crate::plan::{CostParts, PlanError};
use crate::predict::arrival::{delivery_target, optimisation_length};
use crate::predict::model::{Forecaster, Predictor};
use crate::predict::online::OnlinePredictor;
use crate::track::{Resampled, Segment};
use cause::{Cause, DeliveryDiag, Ending};
use nalgebra::{Vector2, Vector4};

/// The largest standard deviation of a forecast: the square root of the
/// largest eigenvalue over its steps' covariances (nalgebra's symmetric
/// eigenvalues, floored at 0). The closed form of a 2x2 eigenvalue picks the
/// steps that can hold the largest (within 1e-9 of the covariances' scale,
/// far beyond either method's rounding); only those are decomposed, so the
/// result is the same to the bit as decomposing every step.
pub fn largest_std(forecast: &[crate::predict::gmr::Step]) -> f64 {
    let exact = |c: &nalgebra::Matrix2<f64>| c.symmetric_eigenvalues().max().max(0.0).sqrt();
    let closed = |c: &nalgebra::Matrix2<f64>| {
        let (a, d, b) = (c[(0, 0)], c[(1, 1)], c[(1, 0)]);
        let h = 0.5 * (a - d);
        0.5 * (a + d) + (h * h + b * b).sqrt()
    };
    let top = forecast
        .iter()
        .map(|s| closed(&s.cov))
        .fold(f64::NEG_INFINITY, f64::max);
    let scale = forecast.iter().map(|s| s.cov.amax()).fold(0.0, f64::max);
    if !(top.is_finite() && scale.is_finite()) {
        return forecast.iter().map(|s| exact(&s.cov)).fold(0.0, f64::max);
    }
    let floor = top - 1e-9 * scale;
    forecast
        .iter()
        // (A NaN step is kept: decomposed, it adds 0 as before.)
        .filter(|s| {
            let v = closed(&s.cov);
            v.is_nan() || v >= floor
        })
        .map(|s| exact(&s.cov))
        .fold(0.0, f64::max)
}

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
    /// Keep the arm's state every this many control steps for a recording
    /// of the closed loop (`simulate --record`; 8 is 125 Hz at dt_FB = 1
    /// ms); 0 keeps none.
    pub record_every: usize,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            decimate: 10,
            safe_stop: None,
            viz: false,
            record_every: 0,
        }
    }
}

/// The arm's state at one control step, for a recording of the closed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    /// Time, s.
    pub t_s: f64,
    /// Joint angles and speeds (theta1, theta2, dtheta1, dtheta2), rad, rad/s.
    pub q: [f64; 4],
    /// Applied torques, N m.
    pub tau: [f64; 2],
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
    /// Why the delivery did not finish (None when it did).
    pub cause: Option<Cause>,
    /// The time-optimal movement from the arm's state when the delivery
    /// started to rest at the target, under the planner's joint speed and
    /// acceleration limits ([`Arm::min_motion_to`]), s: a lower bound of the
    /// delivery movement.
    pub min_motion_s: f64,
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
    /// The arm every [`SimSettings::record_every`] control steps.
    pub arm: Vec<ArmSample>,
}

/// Per-delivery bookkeeping during the run.
#[derive(Debug, Clone, Copy)]
struct Live {
    m: SegmentMetrics,
    target: Vector2<f64>,
    worker_since: Option<f64>,
    in_contact: bool,
    moving: bool,
    /// What [`cause::classify`] needs if the delivery does not finish.
    diag: DeliveryDiag,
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
    let mut lp = Loop::new(predictor, f, cell, planner, settings, track.dt_s);
    for seg in &track.segments {
        lp.segment(seg)?;
    }
    Ok(lp.finish())
}

/// One sensor period as the stages of [`Loop`] see it.
#[derive(Debug, Clone, Copy)]
struct Period {
    /// Time of the sensor sample, s.
    t_s: f64,
    /// Eq. 3 on the observed position: the working position the worker is at.
    task: Option<usize>,
    /// This step's forecast exists (the segment's history is full).
    have: bool,
    /// Safe stop active (braking or held) for this period.
    braking: bool,
    /// One-step-ahead abnormality score D_M^2 of this observation.
    score: Option<f64>,
    /// The worker at this sample, m.
    w0: Vector2<f64>,
    /// The worker at the next sample (this one at a segment's end), m.
    w1: Vector2<f64>,
}

/// The closed loop of [`simulate`]: its fixed parameters, the per-step state,
/// and the [`SimRun`] being built. Each stage of a sensor period is a method.
struct Loop<'a> {
    /// The learned predictor (working positions, eq. 3).
    predictor: &'a Predictor,
    /// The forecaster the online predictor rolls out.
    f: &'a mut dyn Forecaster,
    /// The cell (positions, parameters).
    cell: &'a Cell,
    /// The receding-horizon planner.
    planner: &'a mut Planner,
    /// Simulation settings.
    settings: &'a SimSettings,
    /// The cell's task parameters.
    task_p: &'a TaskParams,
    /// The arm.
    arm: Arm,
    /// Prediction horizon T_p, steps.
    t_p: usize,
    /// Floor of the optimisation length T_o, steps.
    floor: usize,
    /// Sensor period, s.
    dt: f64,
    /// Control sub-steps per sensor period.
    sub: usize,
    /// Control step, s (dt / sub).
    h: f64,
    /// Reference gain Kp of eq. 47, 1/s.
    kp: f64,
    /// Servo gain Kv, 1/s.
    kv: f64,
    /// Lower joint limits, rad.
    jmin: [f64; 2],
    /// Upper joint limits, rad.
    jmax: [f64; 2],
    /// Torque limits, N m.
    tau_max: Vector2<f64>,
    /// End point at home, m.
    home_end: Vector2<f64>,
    /// Safe stop parameters, when enabled.
    ss: Option<SafeStopParams>,
    /// Braking deceleration limits (infinite without safe stop), rad/s^2.
    amax: [f64; 2],
    /// Arm state (theta, dtheta).
    q: State,
    /// The online predictor on what the sensor has seen.
    op: OnlinePredictor,
    /// What the robot is doing.
    state: RobotState,
    /// Last cycle step whose delivery was made (or missed).
    delivered_upto: Option<usize>,
    /// The open delivery's bookkeeping.
    live: Option<Live>,
    /// The last working position the worker was seen at.
    last_position: usize,
    /// No delivery starts before the worker has been seen at a working position.
    seen_position: bool,
    /// Control steps so far (for the decimation of the table).
    step_count: usize,
    /// The score above its threshold since, s.
    above_since: Option<f64>,
    /// The score back below its threshold since (while stopped), s.
    below_since: Option<f64>,
    /// The safe stop in progress.
    stopped: Option<SafeStopEvent>,
    /// Time of the previous segment's last sample, s.
    prev_end: Option<f64>,
    /// What the run has produced so far.
    run: SimRun,
}

impl<'a> Loop<'a> {
    /// The loop at its start: the arm at rest at home, idle, at a sensor
    /// period of `dt` s.
    fn new(
        predictor: &'a Predictor,
        f: &'a mut dyn Forecaster,
        cell: &'a Cell,
        planner: &'a mut Planner,
        settings: &'a SimSettings,
        dt: f64,
    ) -> Self {
        let params = cell.params();
        let dt_fb = params.planner.dt_fb_s;
        let sub = ((dt / dt_fb).round() as usize).max(1);
        let arm: Arm = *planner.arm();
        let (jmin, jmax) = arm.joint_limits();
        let home = arm.home();
        let op = OnlinePredictor::new(cell, f.history_len());
        let ss = settings.safe_stop;
        Self {
            predictor,
            f,
            cell,
            planner,
            settings,
            task_p: &params.task,
            arm,
            t_p: params.predictor.t_p_steps,
            floor: params.planner.t_o_floor_steps,
            dt,
            sub,
            h: dt / sub as f64,
            kp: params.planner.kp,
            kv: params.arm.servo_gain_1_s,
            jmin,
            jmax,
            tau_max: arm.torque_limit(),
            home_end: arm.end_point(&home),
            ss,
            amax: ss.map_or([f64::INFINITY; 2], |s| s.max_acceleration),
            q: State::new(home.x, home.y, 0.0, 0.0),
            op,
            state: RobotState::Idle,
            delivered_upto: None,
            live: None,
            last_position: 0,
            seen_position: false,
            step_count: 0,
            above_since: None,
            below_since: None,
            stopped: None,
            prev_end: None,
            run: SimRun::default(),
        }
    }

    /// One segment of the track: braking through the gap before it, then
    /// its sensor periods.
    fn segment(&mut self, seg: &Segment) -> Result<(), PlanError> {
        self.planner.reset();
        let p = &seg.points;
        self.brake_through_gap(seg.t0_s);
        self.prev_end = Some(seg.t0_s + p.len().saturating_sub(1) as f64 * self.dt);
        let mut have_prev = false;
        for t in 0..p.len() {
            have_prev = self.sensor_step(seg.t0_s, p, t, have_prev)?;
        }
        Ok(())
    }

    /// One sensor period at step `t` of a segment starting at `t0_s`, the
    /// previous step having forecast (`have_prev`): the stages in order.
    /// Returns whether this step forecast.
    fn sensor_step(
        &mut self,
        t0_s: f64,
        p: &[[f64; 2]],
        t: usize,
        have_prev: bool,
    ) -> Result<bool, PlanError> {
        let t_s = t0_s + t as f64 * self.dt;
        let score = self.abnormality(p, t, have_prev);
        self.safe_stop_update(t_s, score);
        let braking = self.stopped.is_some();
        let task = self.op.observe(self.predictor, p, t);
        if let Some(i) = task {
            self.last_position = i;
            self.seen_position = true;
        }
        let have = self.op.forecast(self.predictor, &mut *self.f, p, t);
        let w0 = Vector2::from(p[t]);
        let per = Period {
            t_s,
            task,
            have,
            braking,
            score,
            w0,
            w1: p.get(t + 1).map_or(w0, |v| Vector2::from(*v)),
        };
        self.task_logic(&per);
        let (x0, x1) = self.plan(&per)?;
        if self.settings.viz {
            self.viz_frame(&per);
        }
        self.control(&per, &x0, &x1);
        self.finish_delivery(t_s);
        self.return_home();
        Ok(have)
    }

    /// A gap in the track before a segment starting at `t0_s`: the tracker
    /// lost the worker. With safe stop the arm brakes to rest within the
    /// acceleration limits and holds until the worker is seen again.
    fn brake_through_gap(&mut self, t0_s: f64) {
        let (Some(ss), Some(t_end)) = (self.ss, self.prev_end) else {
            return;
        };
        let n = ((t0_s - t_end) / self.h).round().max(0.0) as usize;
        if n <= 1 {
            return;
        }
        if let Some(mut ev) = self.stopped.take() {
            ev.end_s = Some(t_end);
            self.run.safe_stops.push(ev);
        }
        if self.settings.viz {
            self.run.events.push(viz::VizEvent {
                t_s: t_end,
                level: 3,
                message: format!(
                    "safe stop: tracker lost the worker for {:.2} s",
                    t0_s - t_end
                ),
            });
        }
        if let (RobotState::Delivering { .. }, Some(l)) = (self.state, self.live.as_mut()) {
            l.diag.braked_s += t0_s - t_end;
        }
        let mut ev = SafeStopEvent {
            reason: StopReason::TrackingLost,
            start_s: t_end,
            end_s: Some(t0_s),
            at_rest_s: None,
            max_score: f64::NAN,
        };
        let arm = self.arm;
        for i in 1..n {
            let acc = brake_acc(&self.q, self.kv, &ss.max_acceleration);
            let mut tau = arm.inverse_dynamics(&self.q, &acc);
            for j in 0..2 {
                tau[j] = tau[j].clamp(-self.tau_max[j], self.tau_max[j]);
            }
            self.q = arm.rk4_step(&self.q, &tau, self.h);
            for j in 0..2 {
                self.q[j] = self.q[j].clamp(self.jmin[j], self.jmax[j]);
            }
            let q = self.q;
            let ts = t_end + i as f64 * self.h;
            if ev.at_rest_s.is_none() && q[2].abs().max(q[3].abs()) < 1e-3 {
                ev.at_rest_s = Some(ts);
            }
            self.step_count += 1;
            self.record_arm(ts, &tau);
            if self
                .step_count
                .is_multiple_of(self.settings.decimate.max(1))
            {
                let end = arm.end_point_at(&q);
                let elbow = arm.elbow(&Vector2::new(q[0], q[1]));
                let nan = Vector2::new(f64::NAN, f64::NAN);
                self.run.table.push_row(
                    ts,
                    &q,
                    &tau,
                    [end, elbow, nan],
                    (None, None),
                    self.state,
                    (f64::NAN, f64::NAN),
                    (true, None),
                );
            }
        }
        self.run.safe_stops.push(ev);
        (self.above_since, self.below_since) = (None, None);
    }

    /// Abnormality: the observation at step `t` under the previous step's
    /// one-step prediction (before this step's forecast replaces it); none
    /// when the previous step did not forecast.
    fn abnormality(&self, p: &[[f64; 2]], t: usize, have_prev: bool) -> Option<f64> {
        (have_prev && t > 0)
            .then(|| {
                let s0 = self.op.rollout()[0];
                let d = Vector2::from(p[t]) - s0.mean;
                // Without an adaptive inflation (Forecaster::inflation).
                s0.cov
                    .try_inverse()
                    .map(|ci| (d.transpose() * ci * d)[(0, 0)] * self.f.inflation())
            })
            .flatten()
    }

    /// Safe stop on the score at `t_s`: stop once it has stayed above its
    /// threshold for `after_s`, resume once it has been normal for
    /// `resume_s` (then the planner restarts cold).
    fn safe_stop_update(&mut self, t_s: f64, score: Option<f64>) {
        let Some(ss) = self.ss else {
            return;
        };
        match score {
            Some(d2) if d2 > ss.threshold_d2 => {
                self.below_since = None;
                let since = *self.above_since.get_or_insert(t_s);
                if let Some(ev) = self.stopped.as_mut() {
                    ev.max_score = ev.max_score.max(d2);
                } else if t_s - since >= ss.after_s {
                    if self.settings.viz {
                        self.run.events.push(viz::VizEvent {
                            t_s,
                            level: 3,
                            message: format!(
                                "safe stop: abnormality D_M^2 = {d2:.1} above {:.2} for {:.2} s",
                                ss.threshold_d2,
                                t_s - since
                            ),
                        });
                    }
                    self.stopped = Some(SafeStopEvent {
                        reason: StopReason::Abnormality,
                        start_s: t_s,
                        end_s: None,
                        at_rest_s: None,
                        max_score: d2,
                    });
                }
            }
            _ => {
                self.above_since = None;
                if self.stopped.is_some() {
                    let since = *self.below_since.get_or_insert(t_s);
                    if t_s - since >= ss.resume_s {
                        if let Some(mut ev) = self.stopped.take() {
                            ev.end_s = Some(t_s);
                            self.run.safe_stops.push(ev);
                            if self.settings.viz {
                                self.run.events.push(viz::VizEvent {
                                    t_s,
                                    level: 2,
                                    message: "safe stop ended: abnormality normal again".into(),
                                });
                            }
                        }
                        self.below_since = None;
                        self.planner.reset();
                    }
                }
            }
        }
    }

    /// The robot's task logic at the sensor rate: a missed delivery closed,
    /// a due delivery started, the worker's arrival at the delivery's
    /// position recorded.
    fn task_logic(&mut self, per: &Period) {
        self.close_missed(per.t_s);
        let due = self.due(per);
        if let (Some((n, c)), true) = (due, self.seen_position) {
            if !matches!(self.state, RobotState::Delivering { .. }) {
                self.start_delivery(per.t_s, n, c);
            }
        }
        if let (RobotState::Delivering { position, .. }, Some(l)) = (self.state, self.live.as_mut())
        {
            if per.task == Some(position) {
                let since = *l.worker_since.get_or_insert(per.t_s);
                l.m.worker_arrived_s.get_or_insert(since);
                l.diag.worker_left_s = None;
            } else {
                l.worker_since = None;
                if l.m.worker_arrived_s.is_some() {
                    l.diag.worker_left_s.get_or_insert(per.t_s);
                }
            }
        }
    }

    /// A delivery still open when the worker reaches a *later* position is
    /// closed as missed (no waiting time) and the next one is due.
    fn close_missed(&mut self, t_s: f64) {
        let (RobotState::Delivering { cycle_index, .. }, Some(l)) = (self.state, self.live) else {
            return;
        };
        if self.op.cycle_index() > cycle_index {
            let mut m = l.m;
            m.missed = true;
            m.cause = Some(cause::classify(
                &l.diag,
                &Ending {
                    started_s: m.started_s,
                    worker_arrived_s: m.worker_arrived_s,
                    closed_s: t_s,
                    recording_ended: false,
                },
            ));
            if self.settings.viz {
                self.run.events.push(viz::VizEvent {
                    t_s,
                    level: 3,
                    message: format!(
                        "delivery to {} missed: the worker reached a later position",
                        self.cell.positions()[m.to].name
                    ),
                });
            }
            self.run.segments.push(m);
            self.delivered_upto = Some(cycle_index);
            self.live = None;
            self.state = RobotState::Returning;
        }
    }

    /// The delivery due (working position, cycle step): the next position's
    /// once the worker has *left* the last one (eq. 3 fails and the observed
    /// position is outside that position's gate: a speed flicker while
    /// working at a task does not count as leaving); or, when a delivery was
    /// missed, the one of the position the worker is already at (waiting
    /// from now).
    fn due(&self, per: &Period) -> Option<(usize, usize)> {
        let positions = self.cell.positions();
        let with_delivery = |i: usize| positions[i].delivery_offset.is_some();
        let next = self.op.next_position();
        let departed = per.task.is_none()
            && self.predictor.working.nearest_within(&per.w0) != Some(self.last_position);
        let cidx = self.op.cycle_index() + 1;
        let undelivered = |c: usize| self.delivered_upto.is_none_or(|d| d < c);
        let cur = self.op.cycle_index();
        match per.task {
            Some(i)
                if cur > 0
                    && i == self.op.last_position()
                    && with_delivery(i)
                    && undelivered(cur) =>
            {
                Some((i, cur))
            }
            _ => next
                .filter(|&n| with_delivery(n) && undelivered(cidx) && departed)
                .map(|n| (n, cidx)),
        }
    }

    /// Starts the delivery to position `n` for cycle step `c` at `t_s`: to
    /// its eq. 43 target (home's end point when it has none).
    fn start_delivery(&mut self, t_s: f64, n: usize, c: usize) {
        self.state = RobotState::Delivering {
            position: n,
            cycle_index: c,
        };
        if self.settings.viz {
            self.run.events.push(viz::VizEvent {
                t_s,
                level: 2,
                message: format!("delivery to {} started", self.cell.positions()[n].name),
            });
        }
        let target =
            delivery_target(&self.predictor.working, self.cell, n).unwrap_or(self.home_end);
        let c_p = self.planner.cost_params();
        let min_motion_s = self
            .arm
            .min_motion_to(&self.q, &target, c_p.max_velocity, c_p.max_acceleration)
            .map_or(0.0, |(t, _)| t);
        self.live = Some(Live {
            m: SegmentMetrics {
                from: self.op.cycle_position(c - 1).unwrap_or(self.last_position),
                to: n,
                started_s: t_s,
                min_distance_end_m: f64::INFINITY,
                min_distance_end_walking_m: f64::INFINITY,
                min_distance_elbow_m: f64::INFINITY,
                min_distance_links_m: f64::INFINITY,
                min_motion_s,
                ..SegmentMetrics::default()
            },
            target,
            worker_since: None,
            in_contact: false,
            moving: true,
            diag: DeliveryDiag {
                min_motion_s,
                ..DeliveryDiag::default()
            },
        });
    }

    /// Plan (or hold) for this sensor period: the reference's first two
    /// states q^(t), q^(t+1) (eq. 46). Idle, braking or without a forecast
    /// the arm holds where it is; delivering, the planner solves towards the
    /// target with T_o from the predicted arrival (eq. 42); returning,
    /// towards home with T_o = T_p.
    fn plan(&mut self, per: &Period) -> Result<(State, State), PlanError> {
        let q = self.q;
        if let (RobotState::Delivering { .. }, Some(l), true) =
            (self.state, self.live.as_mut(), per.braking)
        {
            l.diag.braked_s += self.dt;
        }
        Ok(match (self.state, per.have && !per.braking) {
            (RobotState::Idle, _) | (_, false) => (q, State::new(q[0], q[1], 0.0, 0.0)),
            (RobotState::Delivering { position, .. }, true) => {
                let target = self.live.map_or(self.home_end, |l| l.target);
                // Once the worker has arrived, they wait for the parts
                // (the replayed worker may walk on): the floor horizon.
                let at = per.task == Some(position)
                    || self.live.is_some_and(|l| l.m.worker_arrived_s.is_some());
                let arrival = if at { None } else { self.op.arrival() };
                let t_o = optimisation_length(arrival, at, self.floor, self.t_p);
                let rollout = self.op.rollout();
                let (x0, x1, cost) = solve(
                    self.planner,
                    &q,
                    &target,
                    t_o,
                    rollout,
                    &mut self.run.solver,
                )?;
                if let Some(l) = self.live.as_mut() {
                    let after = l.m.worker_arrived_s.map(|_| (cost.potential, cost.total()));
                    l.diag.solve(cost.joint_limit > 0.0, after);
                }
                (x0, x1)
            }
            (RobotState::Returning, true) => {
                let rollout = self.op.rollout();
                let (x0, x1, _) = solve(
                    self.planner,
                    &q,
                    &self.home_end,
                    self.t_p,
                    rollout,
                    &mut self.run.solver,
                )?;
                (x0, x1)
            }
        })
    }

    /// The replay frame of this sensor period (for viz.mcap).
    fn viz_frame(&mut self, per: &Period) {
        let (arm, q, state, have) = (self.arm, self.q, self.state, per.have);
        let th = Vector2::new(q[0], q[1]);
        let solved = have && !per.braking && !matches!(state, RobotState::Idle);
        let frame = viz::VizFrame {
            t_s: per.t_s,
            worker: per.w0,
            prediction: if have {
                self.op
                    .rollout()
                    .iter()
                    .step_by(5)
                    .map(|s| (s.mean, s.cov))
                    .collect()
            } else {
                Vec::new()
            },
            plan: if solved {
                self.planner
                    .states()
                    .iter()
                    .map(|x| arm.end_point_at(x))
                    .collect()
            } else {
                Vec::new()
            },
            arm: [arm.base(), arm.elbow(&th), arm.end_point(&th)],
            target: match state {
                RobotState::Delivering { .. } => self.live.map(|l| l.target),
                RobotState::Returning => Some(self.home_end),
                RobotState::Idle => None,
            },
            state: state.name(),
            safe_stop: per.braking,
        };
        self.run.viz.push(frame);
    }

    /// The table's prediction columns for this period: the one-step-ahead
    /// mean and the largest predicted standard deviation over the horizon.
    fn row_prediction(&self, have: bool) -> (Option<Vector2<f64>>, Option<f64>) {
        let pred = have.then(|| self.op.rollout()[0].mean);
        let sigma = have.then(|| largest_std(self.op.rollout()));
        (pred, sigma)
    }

    /// The robot control system over one sensor period, at 1 kHz: the
    /// reference interpolated between `x0` and `x1` (eq. 46-47), the
    /// computed-torque servo (or braking), torque clipping, RK4 on eq. 44,
    /// the joint limits as hard stops, the delivery's metrics, a table row
    /// every `decimate` steps.
    fn control(&mut self, per: &Period, x0: &State, x1: &State) {
        let (pred, sigma) = self.row_prediction(per.have);
        let a_ff = (Vector2::new(x1[2], x1[3]) - Vector2::new(x0[2], x0[3])) / self.dt;
        let arm = self.arm;
        for i in 0..self.sub {
            let frac = i as f64 / self.sub as f64;
            let des: Vector4<f64> = *x0 + (*x1 - *x0) * frac;
            let tau = self.servo_torque(&des, &a_ff, per.braking);
            self.q = arm.rk4_step(&self.q, &tau, self.h);
            let held = self.hold_joint_limits();
            let q = self.q;
            let ts = per.t_s + (i + 1) as f64 * self.h;
            if let Some(ev) = self.stopped.as_mut().filter(|e| e.at_rest_s.is_none()) {
                if q[2].abs().max(q[3].abs()) < 1e-3 {
                    ev.at_rest_s = Some(ts);
                }
            }
            let worker = per.w0 + (per.w1 - per.w0) * ((i + 1) as f64 / self.sub as f64);
            let end = arm.end_point_at(&q);
            let elbow = arm.elbow(&Vector2::new(q[0], q[1]));
            let (de, dl) = ((end - worker).norm(), (elbow - worker).norm());
            self.delivery_metrics(ts, [end, elbow, worker], (de, dl), held);
            self.step_count += 1;
            self.record_arm(ts, &tau);
            if self
                .step_count
                .is_multiple_of(self.settings.decimate.max(1))
            {
                self.run.table.push_row(
                    ts,
                    &q,
                    &tau,
                    [end, elbow, worker],
                    (pred, sigma),
                    self.state,
                    (de, dl),
                    (per.braking, per.score),
                );
            }
        }
    }

    /// The arm's state after the control step ending at `ts` with torque
    /// `tau`, kept every [`SimSettings::record_every`] steps.
    fn record_arm(&mut self, ts: f64, tau: &Vector2<f64>) {
        let every = self.settings.record_every;
        if every > 0 && self.step_count.is_multiple_of(every) {
            let q = self.q;
            self.run.arm.push(ArmSample {
                t_s: ts,
                q: [q[0], q[1], q[2], q[3]],
                tau: [tau.x, tau.y],
            });
        }
    }

    /// The torque of one control step towards the reference state `des`
    /// with feed-forward acceleration `a_ff` (or braking to rest): tau =
    /// M(theta) (a_ff + Kv (dtheta_ref - dtheta)) + C(theta, dtheta), with
    /// dtheta_ref = dtheta_des + Kp (theta_des - theta) (eq. 47), each torque
    /// clipped to its limit (counted).
    fn servo_torque(
        &mut self,
        des: &Vector4<f64>,
        a_ff: &Vector2<f64>,
        braking: bool,
    ) -> Vector2<f64> {
        let q = self.q;
        let th = Vector2::new(q[0], q[1]);
        let dth = Vector2::new(q[2], q[3]);
        let dth_ref = Vector2::new(des[2], des[3]) + self.kp * (Vector2::new(des[0], des[1]) - th);
        let acc = if braking {
            brake_acc(&q, self.kv, &self.amax)
        } else {
            a_ff + self.kv * (dth_ref - dth)
        };
        let mut tau = self.arm.inverse_dynamics(&q, &acc);
        let mut clipped = false;
        for j in 0..2 {
            if tau[j].abs() > self.tau_max[j] {
                tau[j] = tau[j].clamp(-self.tau_max[j], self.tau_max[j]);
                clipped = true;
            }
        }
        self.run.torque_limit_steps += u64::from(clipped);
        tau
    }

    /// The joint limits as hard stops: a joint past one is held there with
    /// its outward speed zeroed (the step is counted).
    fn hold_joint_limits(&mut self) -> bool {
        let mut held = false;
        for j in 0..2 {
            if self.q[j] < self.jmin[j] {
                self.q[j] = self.jmin[j];
                self.q[2 + j] = self.q[2 + j].max(0.0);
                held = true;
            } else if self.q[j] > self.jmax[j] {
                self.q[j] = self.jmax[j];
                self.q[2 + j] = self.q[2 + j].min(0.0);
                held = true;
            }
        }
        self.run.joint_limit_steps += u64::from(held);
        held
    }

    /// The open delivery's metrics after the control step ending at `ts`,
    /// from [end point, elbow, worker] and their (end, elbow) distances:
    /// minimum distances, time below the separation, contacts, and the end
    /// of the delivery movement (at the target, at rest).
    fn delivery_metrics(
        &mut self,
        ts: f64,
        points: [Vector2<f64>; 3],
        dist: (f64, f64),
        held: bool,
    ) {
        let ([end, elbow, worker], (de, dl)) = (points, dist);
        let (arm, q, task_p) = (self.arm, self.q, self.task_p);
        let (RobotState::Delivering { .. }, Some(l)) = (self.state, self.live.as_mut()) else {
            return;
        };
        if !l.moving {
            return;
        }
        l.m.min_distance_end_m = l.m.min_distance_end_m.min(de);
        if l.m.worker_arrived_s.is_none() {
            l.m.min_distance_end_walking_m = l.m.min_distance_end_walking_m.min(de);
        }
        l.m.min_distance_elbow_m = l.m.min_distance_elbow_m.min(dl);
        let base = arm.base();
        for fr in [1.0 / 3.0, 2.0 / 3.0] {
            for pt in [base + (elbow - base) * fr, elbow + (end - elbow) * fr] {
                l.m.min_distance_links_m = l.m.min_distance_links_m.min((pt - worker).norm());
            }
        }
        if de.min(dl) < task_p.min_separation_m {
            l.m.time_below_separation_s += self.h;
        }
        let inside = de.min(dl) < task_p.body_radius_m;
        if inside && !l.in_contact {
            l.m.contacts += 1;
        }
        l.in_contact = inside;
        let (near, rest) = (
            (end - l.target).norm() < task_p.target_tolerance_m,
            arm.end_speed_at(&q) < task_p.rest_speed_m_s,
        );
        l.diag.control_step(ts, self.h, held, rest && !near);
        if near && rest {
            l.moving = false;
            l.m.robot_reached_s = Some(ts);
        }
    }

    /// Delivery complete at the end of the period starting at `t_s`: the
    /// movement ended and the worker has dwelt (or arrived and already
    /// left). Then the robot returns home.
    fn finish_delivery(&mut self, t_s: f64) {
        let (RobotState::Delivering { cycle_index, .. }, Some(l)) = (self.state, self.live) else {
            return;
        };
        let dwelt = l
            .worker_since
            .is_some_and(|s| t_s + self.dt - s >= self.task_p.dwell_s);
        // The replayed worker may have left while waiting: then the
        // delivery completes when the movement ends.
        let left = l.worker_since.is_none() && l.m.worker_arrived_s.is_some();
        if !l.moving && (dwelt || left) {
            let mut m = l.m;
            m.waiting_s = match (m.worker_arrived_s, m.robot_reached_s) {
                (Some(a), Some(r)) => Some((r - a).max(0.0)),
                _ => None,
            };
            if self.settings.viz {
                self.run.events.push(viz::VizEvent {
                    t_s,
                    level: 2,
                    message: format!(
                        "delivery to {} complete, waiting {} s",
                        self.cell.positions()[m.to].name,
                        m.waiting_s.map_or("-".to_string(), |w| format!("{w:.2}"))
                    ),
                });
            }
            self.run.segments.push(m);
            self.delivered_upto = Some(cycle_index);
            self.live = None;
            self.state = RobotState::Returning;
        }
    }

    /// Back home: returning ends with the end point within the tolerance of
    /// home at rest.
    fn return_home(&mut self) {
        if self.state == RobotState::Returning
            && (self.arm.end_point_at(&self.q) - self.home_end).norm()
                < self.task_p.target_tolerance_m
            && self.arm.end_speed_at(&self.q) < self.task_p.rest_speed_m_s
        {
            self.state = RobotState::Idle;
        }
    }

    /// The run at the end of the recording: a safe stop still in progress
    /// and a delivery still open (reported unfinished) are recorded.
    fn finish(mut self) -> SimRun {
        if let Some(ev) = self.stopped.take() {
            self.run.safe_stops.push(ev);
        }
        if let Some(l) = self.live {
            let mut m = l.m;
            m.cause = Some(cause::classify(
                &l.diag,
                &Ending {
                    started_s: m.started_s,
                    worker_arrived_s: m.worker_arrived_s,
                    closed_s: self.prev_end.unwrap_or(m.started_s),
                    recording_ended: true,
                },
            ));
            self.run.segments.push(m);
        }
        self.run
    }
}

/// Joint accelerations that brake `q` to rest within `amax` (a velocity
/// servo towards zero, each joint clipped to its limit).
fn brake_acc(q: &State, kv: f64, amax: &[f64; 2]) -> Vector2<f64> {
    Vector2::new(
        (-kv * q[2]).clamp(-amax[0], amax[0]),
        (-kv * q[3]).clamp(-amax[1], amax[1]),
    )
}

/// One planner step; returns the plan's first two states and its cost.
fn solve(
    planner: &mut Planner,
    q: &State,
    target: &Vector2<f64>,
    t_o: usize,
    rollout: &[crate::predict::gmr::Step],
    s: &mut SolverSummary,
) -> Result<(State, State, CostParts), PlanError> {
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
    Ok((xs[0], xs[1], rep.stats.cost))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::solver::SolveOptions;
    use crate::plan::Avoidance;
    use crate::predict::gmr::Step;
    use nalgebra::Matrix2;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        /// `largest_std` equals decomposing every step, to the bit: on
        /// random covariances, near ties (one matrix rotated, so the same
        /// eigenvalues from other entries, and scaled by a few ulps),
        /// indefinite ones, zeros and NaNs.
        #[test]
        fn the_largest_std_equals_decomposing_every_step(
            n in 1usize..80, seed in 0u64..100_000, kind in 0usize..5,
        ) {
            let mut s = seed.wrapping_mul(2862933555777941757).wrapping_add(3037000493);
            let mut rnd = move || {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64
            };
            let base = {
                let (a, b, r) = (0.3 * rnd(), 0.3 * rnd(), 2.0 * rnd() - 1.0);
                Matrix2::new(a * a, r * a * b, r * a * b, b * b)
            };
            let forecast: Vec<Step> = (0..n)
                .map(|k| {
                    let cov = match kind {
                        0 => {
                            let (a, b, r) = (rnd(), rnd(), 2.0 * rnd() - 1.0);
                            Matrix2::new(a * a, r * a * b, r * a * b, b * b)
                        }
                        1 => {
                            let t = 6.3 * rnd();
                            let q = Matrix2::new(t.cos(), -t.sin(), t.sin(), t.cos());
                            let c = q * base * q.transpose();
                            (c + c.transpose()) * 0.5
                        }
                        2 => base * (1.0 + (k % 5) as f64 * f64::EPSILON),
                        3 => {
                            let (a, b) = (rnd() - 0.5, rnd() - 0.5);
                            Matrix2::new(a, b, b, rnd() - 0.5)
                        }
                        _ => match k % 7 {
                            0 => Matrix2::zeros(),
                            1 => Matrix2::new(f64::NAN, 0.0, 0.0, 1.0),
                            _ => base,
                        },
                    };
                    Step { mean: Vector2::zeros(), cov }
                })
                .collect();
            let every = forecast
                .iter()
                .map(|s| s.cov.symmetric_eigenvalues().max().max(0.0).sqrt())
                .fold(0.0, f64::max);
            prop_assert_eq!(largest_std(&forecast).to_bits(), every.to_bits());
        }
    }

    /// The worker is at Task 1 for three samples and then at Task 2: no
    /// movement from home could have finished, and the delivery says so.
    #[test]
    fn a_stay_shorter_than_any_movement_is_worker_left_early() {
        let (cell, _, pred, mut f) = crate::predict::online::walk_fixture(40);
        let at = |i: usize| {
            let p = cell.positions()[i].position;
            [p.x, p.y]
        };
        let mut pts = vec![at(0); 40];
        pts.extend([at(1); 3]);
        pts.extend([at(2); 60]);
        let tr = Resampled {
            dt_s: cell.dt_s(),
            segments: vec![crate::track::Segment {
                t0_s: 0.0,
                points: pts,
            }],
        };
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
        let s = run.segments.first().copied().expect("a delivery");
        assert_eq!((s.from, s.to), (0, 1), "{s:?}");
        assert!(s.missed && s.waiting_s.is_none(), "{s:?}");
        assert!(s.min_motion_s > 1.0, "from home to Task 1: {s:?}");
        assert_eq!(s.cause, Some(Cause::WorkerLeftEarly), "{s:?}");
    }

    /// The forecasts of one trial recorded in one simulation and replayed
    /// in others (other avoidance modes, the safe stop) give those
    /// simulations exactly what their own forecaster gives, with a stateful
    /// (adaptive) forecaster; a tape of another track is left at once.
    #[test]
    fn replayed_forecasts_give_the_same_closed_loop() {
        use crate::predict::model::Adaptive;
        use crate::predict::model::Forecaster;
        use crate::predict::tape::{Recorder, Replayer};
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(40);
        let fresh = || {
            Adaptive::new(crate::predict::model::GmrForecaster {
                compiled: pred.gmr.compile(1e-9).expect("compile"),
                mode: crate::predict::gmr::RolloutMode::MomentMatching,
            })
        };
        let run =
            |f: &mut dyn Forecaster, av: Avoidance, settings: &SimSettings, tr: &Resampled| {
                let mut planner = Planner::new(&cell, av, SolveOptions::closed_loop(), 0);
                let mut r =
                    simulate(&pred, f, tr, &cell, &mut planner, settings).expect("simulate");
                // Wall times are not part of the result.
                (r.solver.wall_total_s, r.solver.wall_max_s) = (0.0, 0.0);
                format!("{r:?}")
            };
        let plain = SimSettings::default();
        let mut inner = fresh();
        let mut rec = Recorder::new(&mut inner);
        let first = run(&mut rec, Avoidance::Predicted, &plain, &tr);
        let tape = rec.into_tape();
        assert!(tape.len() > 30, "{} forecasts recorded", tape.len());
        assert_eq!(first, run(&mut fresh(), Avoidance::Predicted, &plain, &tr));
        let safe = SimSettings {
            safe_stop: Some(SafeStopParams::from_cell(&cell).expect("safe stop")),
            ..SimSettings::default()
        };
        for (av, settings) in [
            (Avoidance::ConstantVariance, &plain),
            (Avoidance::None, &plain),
            (Avoidance::Predicted, &safe),
        ] {
            let mut inner = fresh();
            let mut rp = Replayer::new(&mut inner, &tape);
            let replayed = run(&mut rp, av, settings, &tr);
            assert!(!rp.diverged());
            assert_eq!(rp.replayed(), tape.len());
            assert_eq!(replayed, run(&mut fresh(), av, settings, &tr), "{av:?}");
        }
        // Another track: the tape is left at its first forecast.
        let mut moved = tr.clone();
        for p in &mut moved.segments[0].points {
            p[1] += 0.01;
        }
        let mut inner = fresh();
        let mut rp = Replayer::new(&mut inner, &tape);
        let replayed = run(&mut rp, Avoidance::Predicted, &plain, &moved);
        assert!(rp.diverged() && rp.replayed() == 0);
        assert_eq!(
            replayed,
            run(&mut fresh(), Avoidance::Predicted, &plain, &moved)
        );
    }

    /// `coworker run` shares one trial's plain moment-matching rollouts
    /// between `predict`'s causal run (`predict::online::run`) and the
    /// closed loop's adaptive forecaster, which wraps them: recorded by
    /// either and replayed under the other, every call is served from the
    /// tape and both give what their own forecasters give.
    #[test]
    fn predict_and_the_closed_loop_share_the_plain_rollouts() {
        use crate::predict::model::Adaptive;
        use crate::predict::tape::{Recorder, Replayer};
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(40);
        let plain = || crate::predict::model::GmrForecaster {
            compiled: pred.gmr.compile(1e-9).expect("compile"),
            mode: crate::predict::gmr::RolloutMode::MomentMatching,
        };
        let closed = |f: &mut dyn crate::predict::model::Forecaster| {
            let mut planner =
                Planner::new(&cell, Avoidance::Predicted, SolveOptions::closed_loop(), 0);
            let mut r = simulate(
                &pred,
                &mut Adaptive::new(f),
                &tr,
                &cell,
                &mut planner,
                &SimSettings::default(),
            )
            .expect("simulate");
            (r.solver.wall_total_s, r.solver.wall_max_s) = (0.0, 0.0);
            format!("{r:?}")
        };
        let causal = |f: &mut dyn crate::predict::model::Forecaster| {
            crate::predict::online::run(&pred, f, &tr, &cell, None, 1)
        };
        let (own_closed, own_causal) = (closed(&mut plain()), causal(&mut plain()));
        // Recorded by predict, replayed in the closed loop.
        let mut g = plain();
        let mut rec = Recorder::new(&mut g);
        assert_eq!(causal(&mut rec), own_causal);
        let tape = rec.into_tape();
        assert!(tape.len() > 30, "{} rollouts", tape.len());
        let mut g = plain();
        let mut rp = Replayer::new(&mut g, &tape);
        assert_eq!(closed(&mut rp), own_closed);
        assert!(!rp.diverged() && rp.replayed() == tape.len());
        // Recorded by the closed loop, replayed in predict.
        let mut g = plain();
        let mut rec = Recorder::new(&mut g);
        assert_eq!(closed(&mut rec), own_closed);
        let tape = rec.into_tape();
        let mut g = plain();
        let mut rp = Replayer::new(&mut g, &tape);
        assert_eq!(causal(&mut rp), own_causal);
        assert!(!rp.diverged() && rp.replayed() == tape.len());
    }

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
        assert_eq!(s.cause, None, "a finished delivery has no cause");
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

    /// A far-away worker (no delivery metrics matter), for driving stages alone.
    fn quiet_period() -> Period {
        let far = Vector2::new(10.0, 10.0);
        Period {
            t_s: 0.0,
            task: None,
            have: false,
            braking: false,
            score: None,
            w0: far,
            w1: far,
        }
    }

    #[test]
    fn control_holds_a_joint_driven_past_its_limit_at_the_limit() {
        let (cell, tr, pred, mut f) = crate::predict::online::walk_fixture(40);
        let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
        let settings = SimSettings::default();
        let mut lp = Loop::new(&pred, &mut f, &cell, &mut planner, &settings, tr.dt_s);
        let (lo, hi) = (lp.jmin, lp.jmax);
        let elbow = lp.arm.home().y;
        assert!(lo[1] < elbow && elbow < hi[1]);
        // Joint 1 at its upper limit moving outward, the reference a little
        // beyond it: every 1 kHz sub-step pushes it past, every one holds it.
        lp.q = State::new(hi[0], elbow, 0.5, 0.0);
        let beyond = State::new(hi[0] + 0.02, elbow, 0.0, 0.0);
        lp.control(&quiet_period(), &beyond, &beyond);
        assert!(lp.sub > 1);
        assert_eq!(lp.q[0], hi[0], "{:?}", lp.q);
        assert_eq!(lp.q[2], 0.0, "outward speed zeroed: {:?}", lp.q);
        assert_eq!(lp.run.joint_limit_steps, lp.sub as u64);
        assert_eq!(lp.step_count, lp.sub);
        let rows = &lp.run.table;
        assert_eq!(rows.t_s.len(), lp.sub / settings.decimate);
        assert!(rows.theta1.iter().all(|&a| a == hi[0]));
        assert!(rows.theta2.iter().all(|&b| lo[1] <= b && b <= hi[1]));
        assert!(rows.state.iter().all(|s| s == "idle"));
        // The same reference inside the range: nothing held.
        lp.run = SimRun::default();
        lp.q = State::new(hi[0] - 0.1, elbow, 0.0, 0.0);
        let inside = State::new(hi[0] - 0.1, elbow, 0.0, 0.0);
        lp.control(&quiet_period(), &inside, &inside);
        assert_eq!(lp.run.joint_limit_steps, 0);
        assert!((lp.q[0] - (hi[0] - 0.1)).abs() < 1e-6, "{:?}", lp.q);
    }

    #[test]
    fn braking_through_a_tracking_gap_comes_to_rest_within_the_acceleration_limits() {
        let (cell, tr, pred, mut f) = crate::predict::online::walk_fixture(40);
        let mut planner = Planner::new(&cell, Avoidance::Predicted, SolveOptions::default(), 0);
        let ss = SafeStopParams::from_cell(&cell).expect("params");
        let settings = SimSettings {
            decimate: 1,
            safe_stop: Some(ss),
            viz: true,
            record_every: 0,
        };
        let mut lp = Loop::new(&pred, &mut f, &cell, &mut planner, &settings, tr.dt_s);
        let home = lp.arm.home();
        let (v1, v2) = (1.0, -0.8);
        lp.q = State::new(home.x, home.y, v1, v2);
        // No previous segment: no gap.
        lp.brake_through_gap(3.0);
        assert!(lp.run.safe_stops.is_empty() && lp.step_count == 0);
        // 2 s without observations after a segment ending at 1 s.
        lp.prev_end = Some(1.0);
        lp.above_since = Some(0.5);
        lp.brake_through_gap(3.0);
        assert_eq!(lp.run.safe_stops.len(), 1, "{:?}", lp.run.safe_stops);
        let e = lp.run.safe_stops[0];
        assert_eq!(e.reason, StopReason::TrackingLost);
        assert_eq!((e.start_s, e.end_s), (1.0, Some(3.0)));
        assert!(e.max_score.is_nan() && lp.above_since.is_none());
        assert!(lp.stopped.is_none());
        assert_eq!(lp.run.events.len(), 1);
        // At rest, and no sooner than the acceleration limits allow.
        let amax = ss.max_acceleration;
        let fastest = (v1.abs() / amax[0]).max(v2.abs() / amax[1]);
        let r = e.at_rest_s.expect("at rest");
        assert!(
            r - 1.0 >= 0.99 * fastest && r < 3.0,
            "at rest {r}, {fastest}"
        );
        assert!(lp.q[2].abs().max(lp.q[3].abs()) < 1e-3, "{:?}", lp.q);
        // A row per 1 ms step of the gap, all braking, none with a worker.
        let n = (2.0 / lp.h).round() as usize;
        let c = &lp.run.table;
        assert_eq!((lp.step_count, c.t_s.len()), (n - 1, n - 1));
        assert!(c.safe_stop.iter().all(|&b| b) && c.worker_x.iter().all(|x| x.is_nan()));
        let mut prev = (v1, v2, 1.0);
        for k in 0..c.t_s.len() {
            let dt = c.t_s[k] - prev.2;
            let a1 = (c.dtheta1[k] - prev.0) / dt;
            let a2 = (c.dtheta2[k] - prev.1) / dt;
            assert!(
                a1.abs() <= amax[0] * 1.01 && a2.abs() <= amax[1] * 1.01,
                "t {} a {a1} {a2}",
                c.t_s[k]
            );
            prev = (c.dtheta1[k], c.dtheta2[k], c.t_s[k]);
        }
    }
}
