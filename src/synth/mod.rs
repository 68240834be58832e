//! The scenario generator behind the shipped dataset (pure, seeded).
//!
//! There are no public recordings of the paper's experiment, so coworker makes
//! its own following the paper's protocol (Sec. VI): participants each walk
//! `regular` regular cycles and `irregular` irregular ones of
//! Start -> Task 1 -> ... -> Goal with dwell times at the tasks.
//!
//! # Walking model
//!
//! A walk between two working positions follows a smooth path (a Catmull-Rom
//! spline through the end points and stochastic via-points, sampled densely
//! and parametrised by arc length) timed by a minimum-jerk profile
//! s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 with a small random time warp, so the
//! speed rises and falls like a person's. The duration is the path length over
//! the participant's mean walking speed. While working, the worker sways
//! (an Ornstein-Uhlenbeck process of a few millimetres) around a standing
//! place offset from the scheduled position. The tracker adds white Gaussian
//! noise (1 cm per axis by default) at the cell's sensor period.
//!
//! # Participants
//!
//! Each participant has a mean speed (0.75-1.05 m/s), a path-curvature bias,
//! dwell times per task, a standing offset, and adapts over trials: speed up
//! by `adapt_speed_per_trial` and dwell down by `adapt_dwell_per_trial` per
//! trial. Every trial adds its own variation on top.
//!
//! # Irregular trials
//!
//! Irregular trials change only the Start -> Task 1 walk and still arrive:
//! `detour` (through the arm's delivery area in front of the robot),
//! `stop_and_go` (a stop of 0.8-1.6 s midway), `overshoot` (walks 0.5-0.7 m past
//! Task 1 and comes back), `other_side` (loops round and approaches Task 1 from
//! the far side).

use crate::cell::Cell;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Serialize;

type V2 = Vector2<f64>;

/// The default irregular patterns, in trial order (the shipped datasets').
pub const DEFAULT_PATTERNS: [&str; 4] = ["detour", "stop_and_go", "overshoot", "other_side"];

/// Every irregular pattern the generator knows. All of them change only the
/// walk Start -> first task (Sec. VI-B: "Irregular patterns were performed
/// when the worker moved from the starting position to the position for
/// Task 1") and end at the task:
/// - `detour`: through the arm's side of the bench, 0.35-0.45 m from the
///   regular path's middle towards the base;
/// - `stop_and_go`: a 0.8-1.6 s stop halfway;
/// - `overshoot`: 0.5-0.7 m past the task, 0.2-0.5 s there, back;
/// - `other_side`: round behind the task, coming in from beyond it;
/// - `reach_in`: the walk ends 0.12-0.22 m from the task's delivery target
///   (eq. 43), reaching in for the parts before the arm is there (the paper's
///   case 3 of participant B, Fig. 15, "approached the robot's endpoint
///   before the robot reached the target position"), 0.6-1.2 s there, then
///   steps back to the task.
pub const KNOWN_PATTERNS: [&str; 5] = [
    "detour",
    "stop_and_go",
    "overshoot",
    "other_side",
    "reach_in",
];

/// Why generation parameters are rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    /// A parameter is out of range.
    #[error("synth parameter `{key}`: {reason}")]
    Invalid {
        /// Parameter name.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Generation parameters (unchecked).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthParams {
    /// Number of participants (named A, B, C, ..., Z, AA, AB, ...).
    pub participants: usize,
    /// Regular trials per participant; the last is the held-back test trial.
    pub regular: usize,
    /// Irregular trials per participant (cycle through `patterns`).
    pub irregular: usize,
    /// Irregular patterns in trial order, each one of [`KNOWN_PATTERNS`]
    /// (default [`DEFAULT_PATTERNS`]); trial `regular + j` walks `patterns[j % len]`.
    pub patterns: Vec<String>,
    /// Tracker noise, standard deviation per axis, m.
    pub noise_m: f64,
    /// Speed increase per trial (fraction).
    pub adapt_speed_per_trial: f64,
    /// Dwell decrease per trial (fraction).
    pub adapt_dwell_per_trial: f64,
    /// Habituation: how much more a novice's walks vary from trial to trial
    /// than a practised worker's. Trial k (from 0) scales every per-trial
    /// variation (path bend, standing jitter, speed, time warp) by
    /// 1 + `novice_spread` exp(-k / `habituation_trials`). 0: no habituation.
    pub novice_spread: f64,
    /// Habituation: a novice's extra berth, m. Each participant's walks start
    /// bowed this far (times a per-participant factor in [0.6, 1.4]) away from
    /// the arm and settle onto their practised path as exp(-k /
    /// `habituation_trials`). 0: none.
    pub novice_berth_m: f64,
    /// Habituation time constant, trials.
    pub habituation_trials: f64,
    /// Random seed.
    pub seed: u64,
}

impl Default for SynthParams {
    fn default() -> Self {
        Self {
            participants: 5,
            regular: 10,
            irregular: 4,
            patterns: DEFAULT_PATTERNS.iter().map(|s| s.to_string()).collect(),
            noise_m: 0.01,
            adapt_speed_per_trial: 0.01,
            adapt_dwell_per_trial: 0.02,
            novice_spread: 0.0,
            novice_berth_m: 0.0,
            habituation_trials: 2.0,
            seed: 1,
        }
    }
}

/// Checked generation parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidSynthParams {
    p: SynthParams,
    /// `p.patterns`, each resolved to its [`KNOWN_PATTERNS`] name.
    patterns: Vec<&'static str>,
}

impl SynthParams {
    /// Validates the parameters.
    pub fn check(self) -> Result<ValidSynthParams, SynthError> {
        let bad = |key, reason: &str| {
            Err(SynthError::Invalid {
                key,
                reason: reason.into(),
            })
        };
        if !(1..=MAX_PARTICIPANTS).contains(&self.participants) {
            return bad(
                "participants",
                "must be in 1..=702 (named A..Z, then AA..ZZ)",
            );
        }
        if !(1..=1000).contains(&self.regular) {
            return bad("regular", "must be in 1..=1000");
        }
        if self.irregular > 1000 {
            return bad("irregular", "must be at most 1000");
        }
        if self.irregular > 0 && self.patterns.is_empty() {
            return bad(
                "patterns",
                "must name at least one pattern for irregular trials",
            );
        }
        let mut patterns = Vec::with_capacity(self.patterns.len());
        for x in &self.patterns {
            let Some(known) = KNOWN_PATTERNS.iter().copied().find(|k| k == x) else {
                return Err(SynthError::Invalid {
                    key: "patterns",
                    reason: format!(
                        "unknown pattern `{x}` (known: {})",
                        KNOWN_PATTERNS.join(", ")
                    ),
                });
            };
            patterns.push(known);
        }
        if !(self.noise_m.is_finite() && (0.0..=0.5).contains(&self.noise_m)) {
            return bad("noise_m", "must be in [0, 0.5] m");
        }
        if !(self.adapt_speed_per_trial.is_finite()
            && (0.0..0.2).contains(&self.adapt_speed_per_trial))
        {
            return bad("adapt_speed_per_trial", "must be in [0, 0.2)");
        }
        if !(self.adapt_dwell_per_trial.is_finite()
            && (0.0..0.1).contains(&self.adapt_dwell_per_trial))
        {
            return bad("adapt_dwell_per_trial", "must be in [0, 0.1)");
        }
        if !(self.novice_spread.is_finite() && (0.0..=10.0).contains(&self.novice_spread)) {
            return bad("novice_spread", "must be in [0, 10]");
        }
        if !(self.novice_berth_m.is_finite() && (0.0..=0.5).contains(&self.novice_berth_m)) {
            return bad("novice_berth_m", "must be in [0, 0.5] m");
        }
        if !(self.habituation_trials.is_finite()
            && (0.1..=1000.0).contains(&self.habituation_trials))
        {
            return bad("habituation_trials", "must be in [0.1, 1000]");
        }
        Ok(ValidSynthParams { p: self, patterns })
    }
}

impl ValidSynthParams {
    /// The parameters.
    pub fn get(&self) -> &SynthParams {
        &self.p
    }
}

/// A ground-truth dwell at a working position.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Dwell {
    /// Index into the cell's working positions.
    pub position: usize,
    /// Arrival, s.
    pub start_s: f64,
    /// Departure, s.
    pub end_s: f64,
}

/// One generated trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthTrial {
    /// Participant id (A, B, ...).
    pub participant: String,
    /// Trial index from 1: regular first, then irregular.
    pub index: u32,
    /// Irregular pattern, if irregular.
    pub pattern: Option<&'static str>,
    /// Whether it is a learning trial (regular, not the last regular).
    pub learn: bool,
    /// Observed positions (t_s from 0, x, y), m, at the cell's sensor period.
    pub samples: Vec<(f64, f64, f64)>,
    /// Noise-free positions at the same times, m.
    pub truth: Vec<(f64, f64)>,
    /// Dwell intervals.
    pub dwells: Vec<Dwell>,
}

/// A smooth path parametrised by arc length.
struct Path {
    pts: Vec<V2>,
    cum: Vec<f64>,
}

impl Path {
    /// Catmull-Rom spline through `way` (at least two points), sampled densely.
    fn through(way: &[V2]) -> Self {
        let n = way.len();
        let get = |i: isize| -> V2 {
            if i < 0 {
                2.0 * way[0] - way[1]
            } else if i as usize >= n {
                2.0 * way[n - 1] - way[n - 2]
            } else {
                way[i as usize]
            }
        };
        let mut pts = Vec::new();
        const PER_SPAN: usize = 200;
        for s in 0..n - 1 {
            let (p0, p1, p2, p3) = (
                get(s as isize - 1),
                get(s as isize),
                get(s as isize + 1),
                get(s as isize + 2),
            );
            for k in 0..PER_SPAN {
                let t = k as f64 / PER_SPAN as f64;
                let (t2, t3) = (t * t, t * t * t);
                let p = 0.5
                    * ((2.0 * p1)
                        + (p2 - p0) * t
                        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t2
                        + (3.0 * p1 - p0 - 3.0 * p2 + p3) * t3);
                pts.push(p);
            }
        }
        pts.push(way[n - 1]);
        let mut cum = vec![0.0; pts.len()];
        for i in 1..pts.len() {
            cum[i] = cum[i - 1] + (pts[i] - pts[i - 1]).norm();
        }
        Self { pts, cum }
    }

    fn length(&self) -> f64 {
        self.cum[self.cum.len() - 1]
    }

    fn at(&self, s: f64) -> V2 {
        let s = s.clamp(0.0, self.length());
        let i = self
            .cum
            .partition_point(|&c| c < s)
            .clamp(1, self.pts.len() - 1);
        let (a, b) = (self.cum[i - 1], self.cum[i]);
        let u = if b > a { (s - a) / (b - a) } else { 0.0 };
        self.pts[i - 1] + (self.pts[i] - self.pts[i - 1]) * u
    }
}

/// Minimum-jerk progress with a monotone time warp `warp` in (-0.5, 0.5).
fn min_jerk(tau: f64, warp: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    let t = t + warp * t * (1.0 - t);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

/// A piece of the timeline.
enum Piece {
    Walk {
        path: Path,
        duration: f64,
        warp: f64,
    },
    Stand {
        at: V2,
        duration: f64,
        position: Option<usize>,
    },
}

impl Piece {
    fn duration(&self) -> f64 {
        match self {
            Piece::Walk { duration, .. } | Piece::Stand { duration, .. } => *duration,
        }
    }
}

struct Participant {
    speed: f64,
    curvature: f64,
    dwell: Vec<f64>,
    stand_offset: V2,
    /// Factor on `novice_berth_m` (drawn from its own stream, so a dataset
    /// without habituation is unchanged).
    berth_factor: f64,
}

fn perp(a: V2, b: V2) -> V2 {
    let d = b - a;
    let n = d.norm().max(1e-9);
    V2::new(-d.y / n, d.x / n)
}

/// Most participants `synth` names: A..Z, then AA..ZZ.
pub const MAX_PARTICIPANTS: usize = 26 + 26 * 26;

/// The name of participant `i` (from 0): A..Z, then AA, AB, ..., ZZ (as
/// spreadsheet columns), so small datasets keep their one-letter names.
pub fn participant_name(i: usize) -> String {
    let letter = |k: usize| char::from(b'A' + (k % 26) as u8);
    if i < 26 {
        letter(i).to_string()
    } else {
        let j = i - 26;
        format!("{}{}", letter(j / 26), letter(j % 26))
    }
}

/// Generates the whole dataset for a cell.
pub fn generate(cell: &Cell, params: &ValidSynthParams) -> Vec<SynthTrial> {
    let p = params.get();
    let mut out = Vec::new();
    for pi in 0..p.participants {
        let name = participant_name(pi);
        let mut prng = rand::rngs::StdRng::seed_from_u64(
            p.seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(pi as u64 + 1)),
        );
        let n_pos = cell.positions().len();
        let part = Participant {
            speed: prng.gen_range(0.75..1.05),
            curvature: prng.gen_range(-0.15..0.15),
            dwell: (0..n_pos).map(|_| prng.gen_range(2.0..4.5)).collect(),
            stand_offset: V2::new(prng.gen_range(-0.05..0.05), prng.gen_range(-0.04..0.04)),
            berth_factor: rand::rngs::StdRng::seed_from_u64(
                p.seed ^ 0x4841_4249_5455_4154 ^ (pi as u64 + 1),
            )
            .gen_range(0.6..1.4),
        };
        let total = p.regular + p.irregular;
        for k in 0..total {
            let index = k as u32 + 1;
            let pattern =
                (k >= p.regular).then(|| params.patterns[(k - p.regular) % params.patterns.len()]);
            let seed =
                p.seed ^ ((pi as u64) << 32) ^ (index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            // Irregular trials come after learning, at the adapted level of the test trial.
            let level = k.min(p.regular.saturating_sub(1)) as f64;
            let trial = one_trial(cell, p, &part, level, pattern, &mut rng);
            out.push(SynthTrial {
                participant: name.clone(),
                index,
                pattern,
                learn: pattern.is_none() && k + 1 < p.regular,
                samples: trial.0,
                truth: trial.1,
                dwells: trial.2,
            });
        }
    }
    out
}

type TrialData = (Vec<(f64, f64, f64)>, Vec<(f64, f64)>, Vec<Dwell>);

fn one_trial(
    cell: &Cell,
    p: &SynthParams,
    part: &Participant,
    level: f64,
    pattern: Option<&'static str>,
    rng: &mut rand::rngs::StdRng,
) -> TrialData {
    // Habituation: the per-trial variation (x spread) and the novice's berth
    // (x novice) fade with practice; both are exactly 1 and 0 without it.
    let novice = (-level / p.habituation_trials).exp();
    let spread = 1.0 + p.novice_spread * novice;
    let berth = p.novice_berth_m * part.berth_factor * novice;
    let jitter: f64 = rng.gen_range(0.93..1.07);
    // (Bit for bit the draw itself without habituation.)
    let jitter = if spread == 1.0 {
        jitter
    } else {
        (1.0 + (jitter - 1.0) * spread).max(0.5)
    };
    let speed = part.speed * (1.0 + p.adapt_speed_per_trial * level) * jitter;
    let dwell_scale = (1.0 - p.adapt_dwell_per_trial * level).max(0.5);
    let positions = cell.positions();
    let stand: Vec<V2> = positions
        .iter()
        .map(|w| {
            w.position
                + part.stand_offset
                + V2::new(rng.gen_range(-0.02..0.02), rng.gen_range(-0.02..0.02)) * spread
        })
        .collect();
    let cycle = cell.cycle();
    let mut pieces: Vec<Piece> = Vec::new();
    pieces.push(Piece::Stand {
        at: stand[cycle[0]],
        duration: rng.gen_range(1.0..2.0),
        position: Some(cycle[0]),
    });
    let base = cell.arm_base();
    for leg in 0..cycle.len() - 1 {
        let (ia, ib) = (cycle[leg], cycle[leg + 1]);
        let (a, b) = (stand[ia], stand[ib]);
        let walk = |way: Vec<V2>, rng: &mut rand::rngs::StdRng| {
            let path = Path::through(&way);
            let duration = (path.length() / speed).max(0.6);
            Piece::Walk {
                path,
                duration,
                warp: (rng.gen_range(-0.25..0.25) * spread).clamp(-0.45, 0.45),
            }
        };
        // Bend and berth grow with the walk's length up to 1.5 m (written
        // `* length / 1.5`, as the shipped bags were generated, bit for bit).
        let length = (b - a).norm().min(1.5);
        let bend = (part.curvature + rng.gen_range(-0.04..0.04) * spread) * length / 1.5;
        let mut mid = 0.5 * (a + b) + perp(a, b) * bend;
        if berth > 0.0 {
            let away = (0.5 * (a + b) - base).normalize();
            mid += away * berth * length / 1.5;
        }
        // Walk `way`, stand at its end (not a working position) for a
        // duration drawn from `stand`, walk on to b (draws in that order).
        let pause_on_the_way = |pieces: &mut Vec<Piece>,
                                way: Vec<V2>,
                                stand: std::ops::Range<f64>,
                                rng: &mut rand::rngs::StdRng| {
            let at = *way.last().expect("a way has an end");
            pieces.push(walk(way, rng));
            pieces.push(Piece::Stand {
                at,
                duration: rng.gen_range(stand),
                position: None,
            });
            pieces.push(walk(vec![at, b], rng));
        };
        match (leg, pattern) {
            (0, Some("detour")) => {
                // Through the arm's delivery area: pass 0.35-0.45 m from the base side.
                let toward = (base - mid).normalize();
                let w = mid + toward * rng.gen_range(0.35..0.45);
                pieces.push(walk(vec![a, 0.5 * (a + w), w, b], rng));
            }
            (0, Some("stop_and_go")) => {
                pause_on_the_way(&mut pieces, vec![a, mid], 0.8..1.6, rng);
            }
            (0, Some("overshoot")) => {
                let dir = (b - a).normalize();
                let o = b + dir * rng.gen_range(0.5..0.7);
                pause_on_the_way(&mut pieces, vec![a, mid, o], 0.2..0.5, rng);
            }
            (0, Some("reach_in")) => {
                // End the walk reaching in towards the delivery target, wait
                // there for the parts, step back to the task.
                let target = cell.delivery_target(ib).unwrap_or(b);
                let back = b - target;
                let r = if back.norm() > 1e-9 {
                    target + back.normalize() * rng.gen_range(0.12..0.22)
                } else {
                    b
                };
                pause_on_the_way(&mut pieces, vec![a, mid, r], 0.6..1.2, rng);
            }
            (0, Some("other_side")) => {
                // Loop round behind Task 1 (away from the robot) and come in from beyond it.
                let dir = (b - a).normalize();
                let away = -(base - b).normalize();
                let w1 = mid + away * 0.5;
                let w2 = b + dir * 0.5 + away * 0.3;
                pieces.push(walk(vec![a, w1, w2, b], rng));
            }
            _ => pieces.push(walk(vec![a, mid, b], rng)),
        }
        let d = part.dwell[ib] * dwell_scale * rng.gen_range(0.85..1.15);
        let last = leg + 2 == cycle.len();
        pieces.push(Piece::Stand {
            at: b,
            duration: if last { rng.gen_range(1.0..1.5) } else { d },
            position: Some(ib),
        });
    }

    // Sample the timeline at the sensor period.
    let dt = cell.dt_s();
    let total: f64 = pieces.iter().map(Piece::duration).sum();
    let n = (total / dt).floor() as usize + 1;
    let noise = Normal::new(0.0, p.noise_m.max(1e-12))
        .unwrap_or_else(|_| Normal::new(0.0, 1e-12).expect("valid"));
    let sway_sd = 0.003;
    let mut sway = V2::zeros();
    let mut samples = Vec::with_capacity(n);
    let mut truth = Vec::with_capacity(n);
    let mut piece = 0usize;
    let mut piece_start = 0.0;
    let mut dwells: Vec<Dwell> = Vec::new();
    // Dwell intervals from the timeline.
    let mut t_acc = 0.0;
    for pc in &pieces {
        if let Piece::Stand {
            position: Some(ix),
            duration,
            ..
        } = pc
        {
            dwells.push(Dwell {
                position: *ix,
                start_s: t_acc,
                end_s: t_acc + duration,
            });
        }
        t_acc += pc.duration();
    }
    for i in 0..n {
        let t = i as f64 * dt;
        while piece + 1 < pieces.len() && t >= piece_start + pieces[piece].duration() {
            piece_start += pieces[piece].duration();
            piece += 1;
        }
        let local = t - piece_start;
        let pos = match &pieces[piece] {
            Piece::Walk {
                path,
                duration,
                warp,
            } => {
                sway *= 0.9;
                path.at(path.length() * min_jerk(local / duration, *warp))
            }
            Piece::Stand { at, .. } => {
                // Ornstein-Uhlenbeck sway around the standing place.
                sway =
                    sway * 0.97 + V2::new(rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5) * sway_sd;
                at + sway
            }
        };
        let obs = if p.noise_m > 0.0 {
            pos + V2::new(noise.sample(rng), noise.sample(rng))
        } else {
            pos
        };
        truth.push((pos.x, pos.y));
        samples.push((t, obs.x, obs.y));
    }
    (samples, truth, dwells)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn participant_names_by_hand() {
        let n: Vec<String> = [0, 1, 25, 26, 27, 51, 52, MAX_PARTICIPANTS - 1]
            .iter()
            .map(|&i| participant_name(i))
            .collect();
        assert_eq!(n, ["A", "B", "Z", "AA", "AB", "AZ", "BA", "ZZ"]);
        let all: std::collections::BTreeSet<String> =
            (0..MAX_PARTICIPANTS).map(participant_name).collect();
        assert_eq!(all.len(), MAX_PARTICIPANTS, "names are distinct");
    }
    use crate::cell::CellParams;

    fn small() -> (Cell, ValidSynthParams) {
        let cell = CellParams::default().check().expect("cell");
        let p = SynthParams {
            participants: 2,
            regular: 3,
            irregular: 4,
            ..SynthParams::default()
        }
        .check()
        .expect("params");
        (cell, p)
    }

    #[test]
    fn deterministic_for_a_seed_and_different_across_seeds() {
        let (cell, p) = small();
        let a = generate(&cell, &p);
        let b = generate(&cell, &p);
        assert_eq!(a, b);
        let mut q = p.get().clone();
        q.seed = 2;
        let c = generate(&cell, &q.check().expect("ok"));
        assert_ne!(a[0].samples, c[0].samples);
    }

    #[test]
    fn protocol_and_plausible_walking() {
        let (cell, p) = small();
        let trials = generate(&cell, &p);
        assert_eq!(trials.len(), 2 * 7);
        for t in &trials {
            // Visits Start, Task 1..3, Goal.
            let order: Vec<usize> = t.dwells.iter().map(|d| d.position).collect();
            assert_eq!(order, cell.cycle(), "trial {}{}", t.participant, t.index);
            // Peak walking speed of a person, from the noise-free track.
            let vmax = t
                .truth
                .windows(2)
                .map(|w| ((w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)) / cell.dt_s())
                .fold(0.0, f64::max);
            assert!(vmax > 0.8 && vmax < 2.6, "peak speed {vmax}");
            // Arrives at each working position during its dwell.
            for d in &t.dwells {
                let k = ((d.start_s + d.end_s) / 2.0 / cell.dt_s()) as usize;
                let (x, y) = t.truth[k];
                let wp = cell.positions()[d.position].position;
                assert!((V2::new(x, y) - wp).norm() < 0.12);
            }
        }
        let learn: Vec<bool> = trials[..7].iter().map(|t| t.learn).collect();
        assert_eq!(learn, vec![true, true, false, false, false, false, false]);
        assert_eq!(trials[3].pattern, Some("detour"));
    }

    /// Closest approach of the noise-free track to `to` before the worker
    /// starts working at the first task.
    fn closest_before_task_1(cell: &Cell, t: &SynthTrial, to: V2) -> f64 {
        let end = t.dwells[1].start_s;
        t.truth
            .iter()
            .enumerate()
            .filter(|(i, _)| (*i as f64) * cell.dt_s() < end)
            .map(|(_, &(x, y))| (V2::new(x, y) - to).norm())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn detour_passes_closer_to_the_arm_than_regular() {
        let (cell, p) = small();
        let trials = generate(&cell, &p);
        let base = cell.arm_base();
        let regular = closest_before_task_1(&cell, &trials[0], base);
        let detour = closest_before_task_1(&cell, &trials[3], base);
        assert!(detour + 0.25 < regular, "detour {detour} regular {regular}");
    }

    #[test]
    fn reach_in_waits_at_the_delivery_target_then_works_at_the_task() {
        let cell = CellParams::default().check().expect("cell");
        let trials = generate(
            &cell,
            &SynthParams {
                participants: 2,
                regular: 3,
                irregular: 2,
                patterns: vec!["reach_in".into(), "detour".into()],
                ..SynthParams::default()
            }
            .check()
            .expect("params"),
        );
        let target = cell.delivery_target(1).expect("Task 1 has a target");
        let closest = |t: &SynthTrial| closest_before_task_1(&cell, t, target);
        for p in 0..2 {
            let t = &trials[p * 5..p * 5 + 5];
            assert_eq!(t[3].pattern, Some("reach_in"));
            assert_eq!(t[4].pattern, Some("detour"), "patterns cycle in order");
            let reach = closest(&t[3]);
            // 0.12-0.22 m from the target, give or take the stand offset
            // and the standing jitter (5 + 2 cm) and the sway.
            assert!((0.04..0.3).contains(&reach), "reach-in {reach}");
            // A regular worker stays near the task, 0.45 m off the target.
            let regular = closest(&t[0]);
            assert!(regular > reach + 0.15, "regular {regular} reach {reach}");
            // ... and still visits every position in order.
            let order: Vec<usize> = t[3].dwells.iter().map(|d| d.position).collect();
            assert_eq!(order, cell.cycle());
        }
        // The default patterns keep the shipped trial order (the bytes are
        // checked against the shipped datasets in tests/cli.rs).
        let default = generate(&cell, &small().1);
        assert_eq!(default[3].pattern, Some("detour"));
        assert_eq!(default[4].pattern, Some("stop_and_go"));
    }

    #[test]
    fn a_novice_walks_wider_and_settles_with_practice() {
        let cell = CellParams::default().check().expect("cell");
        let gen = |spread: f64, berth: f64| {
            generate(
                &cell,
                &SynthParams {
                    participants: 3,
                    regular: 10,
                    irregular: 0,
                    novice_spread: spread,
                    novice_berth_m: berth,
                    ..SynthParams::default()
                }
                .check()
                .expect("params"),
            )
        };
        let base = cell.arm_base();
        // Mean offset away from the arm of the Start -> Task 1 walk's middle
        // stretch (within 0.3 m of the midpoint along the walk).
        let (a, b) = (cell.positions()[0].position, cell.positions()[1].position);
        let (mid, along) = (0.5 * (a + b), (b - a).normalize());
        let away = (mid - base).normalize();
        let berth = |t: &SynthTrial| {
            let (from, to) = (t.dwells[0].end_s, t.dwells[1].start_s);
            let offs: Vec<f64> = t
                .truth
                .iter()
                .enumerate()
                .filter(|(i, _)| (from..to).contains(&(*i as f64 * cell.dt_s())))
                .map(|(_, &(x, y))| V2::new(x, y) - mid)
                .filter(|r| r.dot(&along).abs() < 0.3)
                .map(|r| r.dot(&away))
                .collect();
            offs.iter().sum::<f64>() / offs.len() as f64
        };
        let practised = gen(0.0, 0.0);
        let novice = gen(2.0, 0.25);
        for p in 0..3 {
            let (pr, nv) = (
                &practised[p * 10..p * 10 + 10],
                &novice[p * 10..p * 10 + 10],
            );
            // Trial 1 walks 0.15-0.35 m wider of the arm at the middle (the
            // bow, give or take the bend's own scaled variation); by trial 10
            // (exp(-4.5) of it left) the novice walks as the practised
            // worker does.
            let extra_first = berth(&nv[0]) - berth(&pr[0]);
            let extra_last = berth(&nv[9]) - berth(&pr[9]);
            assert!(extra_first > 0.1, "participant {p}: {extra_first}");
            assert!(extra_last.abs() < 0.02, "participant {p}: {extra_last}");
            // Same draws: habituation scales the walks only, so every dwell
            // lasts as long as the practised worker's (to rounding: the
            // dwells' times accumulate the walks' durations).
            for k in [0, 9] {
                for (x, y) in nv[k].dwells.iter().zip(&pr[k].dwells) {
                    let (dx, dy) = (x.end_s - x.start_s, y.end_s - y.start_s);
                    assert!(
                        (dx - dy).abs() < 1e-9,
                        "participant {p} trial {k}: {dx} {dy}"
                    );
                }
            }
        }
        // Without habituation the parameters change nothing.
        assert_eq!(practised, gen(0.0, 0.0));
    }

    #[test]
    fn invalid_parameters_are_named() {
        for (key, p) in [
            (
                "participants",
                SynthParams {
                    participants: 0,
                    ..SynthParams::default()
                },
            ),
            (
                "regular",
                SynthParams {
                    regular: 0,
                    ..SynthParams::default()
                },
            ),
            (
                "noise_m",
                SynthParams {
                    noise_m: -1.0,
                    ..SynthParams::default()
                },
            ),
            (
                "patterns",
                SynthParams {
                    patterns: vec!["detour".into(), "moonwalk".into()],
                    ..SynthParams::default()
                },
            ),
            (
                "patterns",
                SynthParams {
                    patterns: vec![],
                    ..SynthParams::default()
                },
            ),
        ] {
            match p.check() {
                Err(SynthError::Invalid { key: k, .. }) => assert_eq!(k, key),
                other => panic!("{key}: {other:?}"),
            }
        }
    }
}
