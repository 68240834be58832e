//! Why a delivery did not finish: the closed loop keeps a [`DeliveryDiag`]
//! of each open delivery (solver and state records), and [`classify`] names
//! the cause of one that was missed or left unfinished. Pure.
//!
//! The classes, in the order they are tested (the first that holds wins:
//! an earlier class explains the later symptoms):
//!
//! 1. `safe_stop`: the arm braked for a safe stop during the delivery.
//! 2. `late_start`: the delivery started after the worker had arrived (the
//!    trigger came late, e.g. the previous delivery was still open).
//! 3. `worker_left_early`: the worker's stay ended before even a
//!    time-optimal movement (joint speed and acceleration limits, from the
//!    arm's state when the delivery started) could have finished.
//! 4. `joint_limit`: the arm was held at a joint's hard stop, or the plans
//!    leaned on the joint-limit hinge, for a sizeable part of the delivery.
//! 5. `potential`: after the worker's arrival the Mahalanobis potential made
//!    up most of the optimised cost: it held the arm back from the target.
//! 6. `stalled`: the arm came to rest away from its target with the
//!    potential a minor part of the cost (a local minimum of the plan).
//! 7. `slow`: the arm was still on its way when the worker left.
//! 8. `recording_ended`: the recording ended with the delivery open and
//!    none of the above.

/// Share of the delivery's solves leaning on the joint-limit hinge, or of
/// its time held at a hard stop, above which `joint_limit` is the cause.
pub const JOINT_LIMIT_SHARE: f64 = 0.1;
/// Share of the cost the potential must have after the arrival for
/// `potential`.
pub const POTENTIAL_SHARE: f64 = 0.5;
/// At rest away from the target at least this long is `stalled`, s.
pub const STALL_S: f64 = 0.3;
/// The potential's share is taken over this many last solves after the
/// arrival (0.3 s at the paper's 30 ms): where the arm settled, not how far
/// it came from.
pub const SHARE_SOLVES: usize = 10;

/// Why a delivery did not finish.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Cause {
    /// The arm braked for a safe stop.
    SafeStop,
    /// Started after the worker had arrived.
    LateStart,
    /// The worker's stay was shorter than the fastest possible movement.
    WorkerLeftEarly,
    /// Held at a joint limit, or plans on the limit hinge.
    JointLimit,
    /// The potential held the arm back.
    Potential,
    /// At rest away from the target (a local minimum).
    Stalled,
    /// Still moving when the worker left.
    Slow,
    /// The recording ended first.
    RecordingEnded,
}

impl Cause {
    /// Every cause, in the order [`classify`] tests them.
    pub const ALL: [Cause; 8] = [
        Cause::SafeStop,
        Cause::LateStart,
        Cause::WorkerLeftEarly,
        Cause::JointLimit,
        Cause::Potential,
        Cause::Stalled,
        Cause::Slow,
        Cause::RecordingEnded,
    ];

    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Cause::SafeStop => "safe_stop",
            Cause::LateStart => "late_start",
            Cause::WorkerLeftEarly => "worker_left_early",
            Cause::JointLimit => "joint_limit",
            Cause::Potential => "potential",
            Cause::Stalled => "stalled",
            Cause::Slow => "slow",
            Cause::RecordingEnded => "recording_ended",
        }
    }

    /// The cause of a name written by [`Self::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }
}

/// What the closed loop records of one open delivery for [`classify`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeliveryDiag {
    /// Time braking for a safe stop, s.
    pub braked_s: f64,
    /// Time held at a joint's hard stop, s.
    pub held_s: f64,
    /// Time the delivery movement lasted so far, s.
    pub moving_s: f64,
    /// Solves of the delivery.
    pub solves: u32,
    /// Solves whose plan had the joint-limit hinge active.
    pub hinge_solves: u32,
    /// (potential, whole cost) of the last [`SHARE_SOLVES`] solves after
    /// the worker's arrival, a ring.
    pub after: [(f64, f64); SHARE_SOLVES],
    /// Solves after the arrival so far.
    pub solves_after: usize,
    /// The arm at rest away from the target since, s.
    pub rest_since: Option<f64>,
    /// Longest time at rest away from the target, s.
    pub stalled_s: f64,
    /// When the worker, having arrived, left the position, s.
    pub worker_left_s: Option<f64>,
    /// The time-optimal movement from the arm's state at the start, s.
    pub min_motion_s: f64,
}

impl DeliveryDiag {
    /// One solve of the delivery: whether its plan leaned on a joint-limit
    /// hinge, and (after the worker's arrival) its potential and total cost.
    pub fn solve(&mut self, hinge: bool, after_arrival: Option<(f64, f64)>) {
        self.solves += 1;
        self.hinge_solves += u32::from(hinge);
        if let Some((pot, total)) = after_arrival {
            if pot.is_finite() && total.is_finite() {
                self.after[self.solves_after % SHARE_SOLVES] = (pot, total);
                self.solves_after += 1;
            }
        }
    }

    /// One control step of `h` s ending at `t_s` of the movement: held at a
    /// hard stop, and at rest away from the target.
    pub fn control_step(&mut self, t_s: f64, h: f64, held: bool, at_rest_away: bool) {
        self.moving_s += h;
        if held {
            self.held_s += h;
        }
        if at_rest_away {
            let since = *self.rest_since.get_or_insert(t_s - h);
            self.stalled_s = self.stalled_s.max(t_s - since);
        } else {
            self.rest_since = None;
        }
    }

    /// The potential's share of the cost over the last [`SHARE_SOLVES`]
    /// solves after the arrival (None without solves then).
    pub fn potential_share(&self) -> Option<f64> {
        let n = self.solves_after.min(SHARE_SOLVES);
        let (p, c) = self.after[..n]
            .iter()
            .fold((0.0, 0.0), |(p, c), (a, b)| (p + a, c + b));
        (c > 0.0).then(|| p / c)
    }
}

/// How a delivery ended without finishing, for [`classify`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ending {
    /// When the delivery started, s.
    pub started_s: f64,
    /// When the worker arrived, s.
    pub worker_arrived_s: Option<f64>,
    /// When the delivery was closed (the worker reached a later position,
    /// or the recording ended), s.
    pub closed_s: f64,
    /// Closed because the recording ended.
    pub recording_ended: bool,
}

/// The cause of an unfinished delivery (see the module docs for the classes
/// and their order).
pub fn classify(d: &DeliveryDiag, e: &Ending) -> Cause {
    if d.braked_s > 0.0 {
        return Cause::SafeStop;
    }
    if e.worker_arrived_s.is_some_and(|a| a <= e.started_s) {
        return Cause::LateStart;
    }
    let left = d.worker_left_s.unwrap_or(e.closed_s);
    if !e.recording_ended && left < e.started_s + d.min_motion_s {
        return Cause::WorkerLeftEarly;
    }
    let hinge_share = if d.solves > 0 {
        f64::from(d.hinge_solves) / f64::from(d.solves)
    } else {
        0.0
    };
    let held_share = if d.moving_s > 0.0 {
        d.held_s / d.moving_s
    } else {
        0.0
    };
    if hinge_share >= JOINT_LIMIT_SHARE || held_share >= JOINT_LIMIT_SHARE {
        return Cause::JointLimit;
    }
    if d.potential_share().is_some_and(|s| s >= POTENTIAL_SHARE) {
        return Cause::Potential;
    }
    if d.stalled_s >= STALL_S {
        return Cause::Stalled;
    }
    if e.recording_ended && d.worker_left_s.is_none() {
        return Cause::RecordingEnded;
    }
    Cause::Slow
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ending() -> Ending {
        Ending {
            started_s: 1.0,
            worker_arrived_s: Some(2.0),
            closed_s: 6.0,
            recording_ended: false,
        }
    }

    fn diag() -> DeliveryDiag {
        DeliveryDiag {
            min_motion_s: 1.5,
            moving_s: 4.0,
            solves: 100,
            worker_left_s: Some(5.0),
            ..DeliveryDiag::default()
        }
    }

    #[test]
    fn each_class_by_hand_in_its_order() {
        let e = ending();
        assert_eq!(classify(&diag(), &e), Cause::Slow);
        let mut d = diag();
        d.stalled_s = 0.5;
        assert_eq!(classify(&d, &e), Cause::Stalled);
        // Far from the target after the arrival, then settled: the share of
        // the last ten solves counts (6 of 10 cost units each).
        d.solve(false, Some((1.0, 1000.0)));
        assert_eq!(d.potential_share(), Some(0.001));
        assert_eq!(classify(&d, &e), Cause::Stalled);
        for _ in 0..SHARE_SOLVES {
            d.solve(false, Some((6.0, 10.0)));
        }
        assert!((d.potential_share().expect("share") - 0.6).abs() < 1e-12);
        assert_eq!(classify(&d, &e), Cause::Potential);
        // 13 of 122 solves on the hinge: above 10 % (12 of 121 is not).
        for _ in 0..12 {
            d.solve(true, None);
        }
        assert_eq!(classify(&d, &e), Cause::Potential);
        for _ in 0..1 {
            d.solve(true, None);
        }
        assert_eq!(classify(&d, &e), Cause::JointLimit);
        // The worker stayed 2.0-2.3 s; from 1.0 s even 1.5 s of movement ends at 2.5 s.
        d.worker_left_s = Some(2.3);
        assert_eq!(classify(&d, &e), Cause::WorkerLeftEarly);
        let late = Ending {
            started_s: 2.0,
            ..e
        };
        assert_eq!(classify(&d, &late), Cause::LateStart);
        d.braked_s = 0.03;
        assert_eq!(classify(&d, &late), Cause::SafeStop);
    }

    #[test]
    fn held_time_and_stalls_accumulate_by_control_step() {
        let mut d = diag();
        // 0.5 s held of 4.5 s moving: 11 %.
        for i in 0..500 {
            d.control_step(1.0 + i as f64 * 1e-3, 1e-3, true, false);
        }
        assert!((d.held_s - 0.5).abs() < 1e-9);
        assert_eq!(classify(&d, &ending()), Cause::JointLimit);
        // At rest away 0.2 s, moving, then 0.35 s: the longest counts.
        let mut d = diag();
        let mut t = 0.0;
        for n in [200, 1, 350] {
            for _ in 0..n {
                t += 1e-3;
                d.control_step(t, 1e-3, false, n != 1);
            }
        }
        assert!((d.stalled_s - 0.35).abs() < 1e-6, "{}", d.stalled_s);
        assert_eq!(classify(&d, &ending()), Cause::Stalled);
    }

    #[test]
    fn recording_end_is_its_own_class_only_with_the_worker_still_there() {
        let mut d = diag();
        d.worker_left_s = None;
        let e = Ending {
            recording_ended: true,
            ..ending()
        };
        assert_eq!(classify(&d, &e), Cause::RecordingEnded);
        d.worker_left_s = Some(5.0);
        assert_eq!(classify(&d, &e), Cause::Slow);
        for c in Cause::ALL {
            assert_eq!(Cause::from_name(c.name()), Some(c));
        }
    }
}
