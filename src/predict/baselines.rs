//! Fair baselines for the worker predictor: the strongest honest versions
//! of "keep walking as you are walking". Pure.
//!
//! - [`WindowCv`]: constant velocity from a least-squares line through the
//!   last `w` positions, extrapolated from the line's value at the latest
//!   sample (`Anchor::Fitted`, which also filters the position) or from the
//!   latest observation (`Anchor::Last`). The window and the anchor are
//!   chosen on the learning trials by their causal (prequential) error:
//!   every forecast there uses only the samples before it.
//! - [`KalmanCv`]: a constant-velocity Kalman filter per axis (white-noise
//!   acceleration of spectral density q, m^2/s^3; measurement variance r,
//!   m^2), q and r fitted by maximum likelihood of the innovations on the
//!   learning trials (a grid over log q and log r, then a finer one around
//!   the best).
//!
//! Both forecast isotropic Gaussians whose per-horizon variance is the
//! mean squared error per axis of their own forecasts on the learning
//! trials (their own calibration, as the two-sample baseline has).
//!
//! Both keep state between calls so that every method is scored on the
//! same anchors as the two-sample baseline (history 2): a call whose
//! previous sample is the previous call's latest continues the run (the
//! window grows up to `w`, the filter steps once); any other call starts a
//! new run from its two samples. Scored with stride 1, as `predict` and the
//! learning curves score, the filter is the recursive one since the
//! segment's start.

use super::gmr::Step;
use super::model::Forecaster;
use crate::track::Resampled;
use nalgebra::{Matrix2, Vector2};
use std::collections::VecDeque;

/// Where a windowed constant velocity starts its extrapolation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    /// The latest observation.
    Last,
    /// The least-squares line at the latest sample.
    Fitted,
}

/// Windows tried for [`WindowCv::fit`], samples (at 33 Hz: 0.03-2 s).
pub const WINDOWS: [usize; 15] = [2, 3, 4, 5, 6, 8, 10, 13, 16, 20, 25, 30, 40, 50, 67];

/// Continuity between calls: the run's points, most recent last.
#[derive(Debug, Clone, Default)]
struct Run {
    points: VecDeque<Vector2<f64>>,
}

impl Run {
    /// Updates with a call's `recent` (most recent first): true when it
    /// continues the run.
    fn observe(&mut self, recent: &[Vector2<f64>], keep: usize) -> bool {
        let cont = self
            .points
            .back()
            .is_some_and(|b| recent.len() > 1 && *b == recent[1]);
        if !cont {
            self.points.clear();
            for p in recent.iter().rev() {
                self.points.push_back(*p);
            }
        } else {
            self.points.push_back(recent[0]);
        }
        while self.points.len() > keep {
            self.points.pop_front();
        }
        cont
    }
}

/// The least-squares line through `pts` (oldest first, unit spacing): the
/// value at the last point and the slope per step.
pub fn ls_line(pts: &[Vector2<f64>]) -> (Vector2<f64>, Vector2<f64>) {
    let n = pts.len();
    if n < 2 {
        return (
            pts.last().copied().unwrap_or_else(Vector2::zeros),
            Vector2::zeros(),
        );
    }
    let kbar = (n - 1) as f64 / 2.0;
    let mean: Vector2<f64> = pts.iter().sum::<Vector2<f64>>() / n as f64;
    let (mut sxy, mut sxx) = (Vector2::zeros(), 0.0);
    for (k, p) in pts.iter().enumerate() {
        let dk = k as f64 - kbar;
        sxy += (p - mean) * dk;
        sxx += dk * dk;
    }
    let slope = sxy / sxx;
    (mean + slope * kbar, slope)
}

/// Per-horizon mean squared error per axis of a forecaster on tracks,
/// floored at 1e-6 m^2 (horizons never reached take the last reached).
fn calibrate(f: &mut dyn Forecaster, tracks: &[&Resampled], t_p: usize) -> Vec<f64> {
    let mut sum = vec![0.0; t_p];
    let mut n = vec![0u64; t_p];
    for tr in tracks {
        super::model::evaluate_with(f, tr, t_p, |h, pred, truth| {
            sum[h - 1] += (truth - pred.mean).norm_squared() / 2.0;
            n[h - 1] += 1;
        });
    }
    let mut last = 1e-4;
    sum.iter()
        .zip(&n)
        .map(|(s, &n)| {
            if n > 0 {
                last = (s / n as f64).max(1e-6);
            }
            last
        })
        .collect()
}

/// Constant velocity from a least-squares window.
#[derive(Debug, Clone)]
pub struct WindowCv {
    /// Window, samples (at least 2).
    pub window: usize,
    /// Extrapolation start.
    pub anchor: Anchor,
    /// Variance per axis at each horizon step, m^2.
    pub var: Vec<f64>,
    run: Run,
}

impl WindowCv {
    /// A window forecaster with a flat unit variance (before calibration).
    pub fn new(window: usize, anchor: Anchor) -> Self {
        Self {
            window: window.max(2),
            anchor,
            var: Vec::new(),
            run: Run::default(),
        }
    }

    /// The window and anchor of least mean displacement error over the
    /// horizon on `tracks` (prequential), calibrated on them.
    pub fn fit(tracks: &[&Resampled], t_p: usize) -> Self {
        let mut best: Option<(f64, Self)> = None;
        for w in WINDOWS {
            for anchor in [Anchor::Last, Anchor::Fitted] {
                let mut f = Self::new(w, anchor);
                let (mut s, mut n) = (0.0, 0u64);
                for tr in tracks {
                    super::model::evaluate_with(&mut f, tr, t_p, |_, pred, truth| {
                        s += (truth - pred.mean).norm();
                        n += 1;
                    });
                }
                let ade = if n > 0 { s / n as f64 } else { f64::INFINITY };
                if best.as_ref().is_none_or(|b| ade < b.0) {
                    best = Some((ade, f));
                }
            }
        }
        let mut f = best
            .map(|b| b.1)
            .unwrap_or_else(|| Self::new(2, Anchor::Last));
        f.var = calibrate(&mut f, tracks, t_p);
        f.run = Run::default();
        f
    }
}

impl Forecaster for WindowCv {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        self.run.observe(recent, self.window);
        // (The window in place, oldest first: no copy per forecast.)
        let (fit, v) = ls_line(self.run.points.make_contiguous());
        let start = match self.anchor {
            Anchor::Last => recent[0],
            Anchor::Fitted => fit,
        };
        for (h, o) in out.iter_mut().enumerate() {
            let var = self.var.get(h).or(self.var.last()).copied().unwrap_or(1.0);
            *o = Step {
                mean: start + v * (h + 1) as f64,
                cov: Matrix2::identity() * var,
            };
        }
    }
    fn history_len(&self) -> usize {
        2
    }
}

/// The filter's per-axis model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KfParams {
    /// White-noise acceleration spectral density, m^2/s^3.
    pub q: f64,
    /// Measurement variance, m^2.
    pub r: f64,
    /// Sensor period, s.
    pub dt_s: f64,
}

/// Prior standard deviation of the speed at a run's start, m/s (walking).
const V0_STD: f64 = 1.5;

/// One axis's filter state: position, velocity and their covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl Axis {
    /// At a measurement z with nothing before it.
    fn start(z: f64, k: &KfParams) -> Self {
        Self {
            x: [z, 0.0],
            p: [[k.r, 0.0], [0.0, V0_STD * V0_STD]],
        }
    }

    /// Predict one step, then update with `z`: the innovation and its variance.
    fn step(&mut self, z: f64, k: &KfParams) -> (f64, f64) {
        let [x0, v0] = self.x;
        let (s, g0, g1) = self.cov_step(k);
        let xp = [x0 + k.dt_s * v0, v0];
        let nu = z - xp[0];
        self.x = [xp[0] + g0 * nu, xp[1] + g1 * nu];
        (nu, s)
    }

    /// The covariance's part of [`Axis::step`], which does not depend on
    /// the measurement: P updated, the innovation variance and the gains.
    fn cov_step(&mut self, k: &KfParams) -> (f64, f64, f64) {
        let dt = k.dt_s;
        let p = self.p;
        // F P F' + Q, Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
        let p00 = p[0][0] + 2.0 * dt * p[0][1] + dt * dt * p[1][1] + k.q * dt.powi(3) / 3.0;
        let p01 = p[0][1] + dt * p[1][1] + k.q * dt * dt / 2.0;
        let p11 = p[1][1] + k.q * dt;
        let s = p00 + k.r;
        let (g0, g1) = (p00 / s, p01 / s);
        self.p = [
            [(1.0 - g0) * p00, (1.0 - g0) * p01],
            [(1.0 - g0) * p01, p11 - g1 * p01],
        ];
        (s, g0, g1)
    }
}

/// Log-likelihood of the innovations of both axes over `tracks` (each
/// segment a run from its first sample).
///
/// A run's covariances, gains and innovation variances do not depend on
/// its measurements, only on `k` and the number of steps since its start
/// (every run starts from the same prior, [`Axis::start`]), so they are
/// computed once per call for the longest segment and shared by every
/// segment and axis; only the state mean is run per segment. Each
/// quantity is the same expression as in [`Axis::step`], so the result is
/// the same to the bit as stepping every axis on its own
/// (`schedule_likelihood_equals_stepping_each_axis`); the fit evaluates
/// this about a thousand times per participant, and the shared schedule
/// saves the covariance update and one logarithm per sample.
pub fn kf_log_likelihood(tracks: &[&Resampled], k: &KfParams) -> f64 {
    let longest = tracks
        .iter()
        .flat_map(|t| t.segments.iter())
        .map(|s| s.points.len())
        .max()
        .unwrap_or(0);
    let sched = schedule(k, longest.saturating_sub(1));
    let dt = k.dt_s;
    let mut ll = 0.0;
    for tr in tracks {
        for s in &tr.segments {
            for axis in 0..2 {
                let Some(first) = s.points.first() else {
                    continue;
                };
                let [mut x0, mut v0] = [first[axis], 0.0];
                for (p, st) in s.points[1..].iter().zip(&sched) {
                    let xp = x0 + dt * v0;
                    let nu = p[axis] - xp;
                    x0 = xp + st.g0 * nu;
                    v0 += st.g1 * nu;
                    ll -= 0.5 * (st.log_2pi_s + nu * nu / st.s);
                }
            }
        }
    }
    ll
}

/// One step of a run's data-independent part: the innovation variance,
/// its `ln(2 pi s)` and the gains.
#[derive(Debug, Clone, Copy)]
struct ScheduleStep {
    s: f64,
    log_2pi_s: f64,
    g0: f64,
    g1: f64,
}

/// The first `n` steps of a run's covariance recursion ([`Axis::cov_step`]).
fn schedule(k: &KfParams, n: usize) -> Vec<ScheduleStep> {
    let mut a = Axis::start(0.0, k);
    (0..n)
        .map(|_| {
            let (s, g0, g1) = a.cov_step(k);
            ScheduleStep {
                s,
                log_2pi_s: (2.0 * std::f64::consts::PI * s).ln(),
                g0,
                g1,
            }
        })
        .collect()
}

/// The maximum-likelihood (q, r) on `tracks`: log10 q over [-4, 2] and
/// log10 r over [-7, -2] in steps of 0.25, then +-0.25 in steps of 0.025
/// around the best.
pub fn kf_fit(tracks: &[&Resampled], dt_s: f64) -> KfParams {
    let at = |lq: f64, lr: f64| KfParams {
        q: 10f64.powf(lq),
        r: 10f64.powf(lr),
        dt_s,
    };
    let search = |lq: (f64, f64, f64), lr: (f64, f64, f64)| {
        let mut best = (f64::NEG_INFINITY, lq.0, lr.0);
        let steps = |(a, b, h): (f64, f64, f64)| ((b - a) / h).round() as usize;
        for i in 0..=steps(lq) {
            for j in 0..=steps(lr) {
                let (q, r) = (lq.0 + i as f64 * lq.2, lr.0 + j as f64 * lr.2);
                let ll = kf_log_likelihood(tracks, &at(q, r));
                if ll > best.0 {
                    best = (ll, q, r);
                }
            }
        }
        best
    };
    let (_, q, r) = search((-4.0, 2.0, 0.25), (-7.0, -2.0, 0.25));
    let (_, q, r) = search((q - 0.25, q + 0.25, 0.025), (r - 0.25, r + 0.25, 0.025));
    at(q, r)
}

/// A constant-velocity Kalman filter.
#[derive(Debug, Clone)]
pub struct KalmanCv {
    /// The fitted model.
    pub params: KfParams,
    /// Variance per axis at each horizon step, m^2.
    pub var: Vec<f64>,
    state: Option<[Axis; 2]>,
    last: Option<Vector2<f64>>,
}

impl KalmanCv {
    /// A filter with `params` and a flat unit variance (before calibration).
    pub fn new(params: KfParams) -> Self {
        Self {
            params,
            var: Vec::new(),
            state: None,
            last: None,
        }
    }

    /// Fitted by maximum likelihood and calibrated on `tracks`.
    pub fn fit(tracks: &[&Resampled], t_p: usize, dt_s: f64) -> Self {
        let mut f = Self::new(kf_fit(tracks, dt_s));
        f.var = calibrate(&mut f, tracks, t_p);
        f.state = None;
        f.last = None;
        f
    }
}

impl Forecaster for KalmanCv {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        let k = self.params;
        let cont = self
            .last
            .is_some_and(|l| recent.len() > 1 && l == recent[1]);
        let st = match (cont, self.state.as_mut()) {
            (true, Some(st)) => {
                for (axis, a) in st.iter_mut().enumerate() {
                    a.step(recent[0][axis], &k);
                }
                *st
            }
            _ => {
                // A new run from the window's samples, oldest first.
                let mut st = [
                    Axis::start(recent[recent.len() - 1][0], &k),
                    Axis::start(recent[recent.len() - 1][1], &k),
                ];
                for p in recent.iter().rev().skip(1) {
                    for (axis, a) in st.iter_mut().enumerate() {
                        a.step(p[axis], &k);
                    }
                }
                st
            }
        };
        self.state = Some(st);
        self.last = Some(recent[0]);
        let pos = Vector2::new(st[0].x[0], st[1].x[0]);
        let vel = Vector2::new(st[0].x[1], st[1].x[1]) * k.dt_s;
        for (h, o) in out.iter_mut().enumerate() {
            let var = self.var.get(h).or(self.var.last()).copied().unwrap_or(1.0);
            *o = Step {
                mean: pos + vel * (h + 1) as f64,
                cov: Matrix2::identity() * var,
            };
        }
    }
    fn history_len(&self) -> usize {
        2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::model::{evaluate, ConstantVelocity};
    use crate::track::Segment;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn track(points: Vec<[f64; 2]>) -> Resampled {
        Resampled {
            dt_s: 0.03,
            segments: vec![Segment { t0_s: 0.0, points }],
        }
    }

    /// The least-squares line by hand: through (0, 0), (1, 1), (2, 5) the
    /// mean is 2 at k = 1, the slope 5 / 2 = 2.5, the value at k = 2 4.5.
    #[test]
    fn ls_line_by_hand() {
        let p: Vec<Vector2<f64>> = [0.0, 1.0, 5.0]
            .iter()
            .map(|&y| Vector2::new(0.0, y))
            .collect();
        let (at, v) = ls_line(&p);
        assert!(
            (v.y - 2.5).abs() < 1e-12 && (at.y - 4.5).abs() < 1e-12,
            "{at} {v}"
        );
        // Exact on a line, whatever the window.
        let line: Vec<Vector2<f64>> = (0..7)
            .map(|k| Vector2::new(0.1 * k as f64, 2.0 - 0.05 * k as f64))
            .collect();
        let (at, v) = ls_line(&line);
        assert!((at - line[6]).norm() < 1e-12 && (v - Vector2::new(0.1, -0.05)).norm() < 1e-12);
    }

    /// A walk at 1 m/s with 1 cm noise: the fitted window beats the
    /// two-sample velocity at 1 s, the filter too; both are exact on a
    /// noiseless line.
    #[test]
    fn fair_baselines_beat_two_sample_cv_on_a_noisy_walk() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.01).expect("normal");
        let walk = |rng: &mut rand::rngs::StdRng, n: usize| {
            let heading: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            track(
                (0..n)
                    .map(|k| {
                        let s = 0.03 * k as f64;
                        [
                            s * heading.cos() + noise.sample(rng),
                            s * heading.sin() + noise.sample(rng),
                        ]
                    })
                    .collect(),
            )
        };
        let learn: Vec<Resampled> = (0..4).map(|_| walk(&mut rng, 300)).collect();
        let test = walk(&mut rng, 400);
        let refs: Vec<&Resampled> = learn.iter().collect();
        let mut w = WindowCv::fit(&refs, 34);
        let mut k = KalmanCv::fit(&refs, 34, 0.03);
        let mut cv = ConstantVelocity::fit(&refs, 34);
        let (aw, ak, ac) = (
            evaluate(&mut w, &test, 34, 1),
            evaluate(&mut k, &test, 34, 1),
            evaluate(&mut cv, &test, 34, 1),
        );
        assert!(
            w.window >= 10,
            "a long window on a straight walk: {}",
            w.window
        );
        assert_eq!(aw.anchors(), ac.anchors(), "same anchors");
        assert_eq!(ak.anchors(), ac.anchors(), "same anchors");
        assert!(
            aw.fde(1.0) < 0.5 * ac.fde(1.0),
            "{} vs {}",
            aw.fde(1.0),
            ac.fde(1.0)
        );
        assert!(
            ak.fde(1.0) < 0.5 * ac.fde(1.0),
            "{} vs {}",
            ak.fde(1.0),
            ac.fde(1.0)
        );
        // The ML measurement noise is the simulated 1 cm (within 30 %).
        assert!((k.params.r.sqrt() - 0.01).abs() < 0.003, "{:?}", k.params);
        let line = track((0..100).map(|k| [0.02 * k as f64, 1.0]).collect());
        let mut w2 = WindowCv::new(8, Anchor::Fitted);
        w2.var = vec![1e-4; 10];
        assert!(evaluate(&mut w2, &line, 10, 1).ade(0.3) < 1e-9);
    }

    /// The shared schedule gives the likelihood of stepping every axis of
    /// every segment through [`Axis::step`] on its own, to the bit, on
    /// segments of different lengths (one of a single sample, one empty).
    #[test]
    fn schedule_likelihood_equals_stepping_each_axis() {
        let reference = |tracks: &[&Resampled], k: &KfParams| -> f64 {
            let mut ll = 0.0;
            for tr in tracks {
                for s in &tr.segments {
                    for axis in 0..2 {
                        let Some(first) = s.points.first() else {
                            continue;
                        };
                        let mut a = Axis::start(first[axis], k);
                        for p in &s.points[1..] {
                            let (nu, var) = a.step(p[axis], k);
                            ll -= 0.5 * ((2.0 * std::f64::consts::PI * var).ln() + nu * nu / var);
                        }
                    }
                }
            }
            ll
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut tracks = Vec::new();
        for n in [[40usize, 1, 0], [300, 7, 120], [2, 2, 2]] {
            let segments = n
                .iter()
                .map(|&len| {
                    let (mut x, mut y) = (rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0));
                    let points = (0..len)
                        .map(|_| {
                            x += rng.gen_range(-0.05..0.05);
                            y += rng.gen_range(-0.05..0.05);
                            [x, y]
                        })
                        .collect();
                    Segment { t0_s: 0.0, points }
                })
                .collect();
            tracks.push(Resampled {
                dt_s: 0.03,
                segments,
            });
        }
        let refs: Vec<&Resampled> = tracks.iter().collect();
        for (q, r) in [(1e-4, 1e-7), (0.32, 1e-4), (100.0, 1e-2), (0.5, 2.5e-5)] {
            // (Through black_box: with the period a compile-time constant
            // the optimiser folds dt.powi(3) in one of the two inlined
            // copies and not in the other, to another last bit.)
            let k = std::hint::black_box(KfParams { q, r, dt_s: 0.03 });
            let (a, b) = (kf_log_likelihood(&refs, &k), reference(&refs, &k));
            assert!(a.is_finite(), "{a}");
            assert_eq!(a.to_bits(), b.to_bits(), "q {q} r {r}: {a} against {b}");
        }
        // Nothing to score: zero, as before.
        assert_eq!(
            kf_log_likelihood(
                &[],
                &KfParams {
                    q: 1.0,
                    r: 1.0,
                    dt_s: 0.03
                }
            ),
            0.0
        );
    }

    /// The innovation likelihood prefers the true noise: data simulated
    /// with q = 0.5 m^2/s^3 and r = (5 mm)^2 are fitted within a factor 2.
    #[test]
    fn kalman_ml_fit_recovers_the_simulated_noise() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (q, r, dt) = (0.5f64, 2.5e-5f64, 0.03f64);
        let acc = Normal::new(0.0, (q / dt).sqrt()).expect("normal");
        let meas = Normal::new(0.0, r.sqrt()).expect("normal");
        let mut tracks = Vec::new();
        for _ in 0..6 {
            let (mut x, mut v) = ([0.0f64; 2], [0.5f64, -0.3]);
            let mut pts = Vec::new();
            for _ in 0..500 {
                for i in 0..2 {
                    let a = acc.sample(&mut rng);
                    x[i] += v[i] * dt + 0.5 * a * dt * dt;
                    v[i] += a * dt;
                }
                pts.push([x[0] + meas.sample(&mut rng), x[1] + meas.sample(&mut rng)]);
            }
            tracks.push(track(pts));
        }
        let refs: Vec<&Resampled> = tracks.iter().collect();
        let k = kf_fit(&refs, dt);
        assert!(k.q > q / 2.0 && k.q < q * 2.0, "{k:?}");
        assert!(k.r > r / 2.0 && k.r < r * 2.0, "{k:?}");
    }
}
