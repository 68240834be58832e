//! The whole worker-motion predictor: working-position GMM + trajectory GMR,
//! learned trial by trial, and its causal evaluation (pure).
//!
//! # Learning a trial
//!
//! - Joint samples: every window of d consecutive grid points inside a run
//!   without tracking loss (gaps are never bridged).
//! - First trial (the paper does not say how the first model is made): the GMR
//!   is initialised by k-means++ (seeded) with `gmr_init_components` units and
//!   refined by batch EM; afterwards every trial is one online update (Alg. 2)
//!   with eta(k) = (k+2)^-beta, k = updates so far.
//! - Working positions: the stationary samples of the trial (speed below
//!   v_th) update the GMM after the cycle (Sec. III-A step 3).
//!
//! # Causal evaluation
//!
//! At every `stride`-th grid point t with d-1 observed positions up to t, the
//! rollout predicts t+1..t+T_p from observations up to t only; the truth is the
//! observed track. Per horizon h it accumulates the displacement error, the
//! negative log-likelihood and whether the truth lies in the 50/90/95 %
//! ellipses (squared Mahalanobis distance below the 2-D chi-square quantile).
//! ADE@T averages the error over h <= T steps; FDE@T is the error at T.

use super::gmr::{
    joint_samples, smooth_causal, smoothing_residual, Compiled, EmParams, Gmr, GmrError, GmrFrame,
    OnlineParams, RolloutMode, Step,
};
use super::robust::{RobustParams, RobustState};
use super::working::{WorkingError, WorkingPositionModel};
use crate::cell::Cell;
use crate::track::Resampled;
use nalgebra::{DMatrix, Vector2};
use serde::{Deserialize, Serialize};

/// Why learning failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The trajectory model.
    #[error("trajectory model: {0}")]
    Gmr(#[from] GmrError),
    /// The working-position model.
    #[error("working-position model: {0}")]
    Working(#[from] WorkingError),
    /// Learning the `index`-th track of a sequence (0-based) failed.
    #[error("track {index}: {source}")]
    Track {
        /// Position of the track in the sequence.
        index: usize,
        /// The cause.
        source: Box<ModelError>,
    },
}

/// Learning settings beyond the cell (seed and first-trial initialisation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearnSettings {
    /// Units of the first trial's mixture.
    pub init_components: usize,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
    /// Batch-EM settings for the first trial.
    pub em: EmParams,
    /// The online learner after the first trial (absent in model schema
    /// 1-4: those were learned by Alg. 2, `paper`).
    #[serde(default = "Learner::paper")]
    pub learner: Learner,
    /// The robust learner's settings (its alpha and ridge are the cell's).
    #[serde(default)]
    pub robust: RobustParams,
}

/// Which online learner updates the trajectory GMR after the first trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Learner {
    /// The paper's Alg. 2 ([`Gmr::online_update`]).
    Paper,
    /// Stepwise EM on sufficient statistics with buffered births, merging
    /// and a unit budget ([`super::robust`]); the default: Alg. 2 does not
    /// converge on pooled real walking (docs/findings.md).
    #[default]
    Robust,
}

impl Learner {
    /// The paper's Alg. 2: what a model file without a learner was learned by.
    pub fn paper() -> Self {
        Self::Paper
    }

    /// Its name in files and on the command line (`paper`, `robust`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Robust => "robust",
        }
    }
}

impl Default for LearnSettings {
    fn default() -> Self {
        Self {
            init_components: 12,
            seed: 1,
            em: EmParams {
                ridge: 1e-6,
                max_iter: 100,
                tol: 1e-4,
            },
            learner: Learner::default(),
            robust: RobustParams::default(),
        }
    }
}

/// The learned predictor.
#[derive(Debug, Clone, PartialEq)]
pub struct Predictor {
    /// Working positions (Sec. III-A).
    pub working: WorkingPositionModel,
    /// Trajectory model (Sec. III-B).
    pub gmr: Gmr,
    /// Online updates of the GMR so far (k).
    pub k: u64,
    /// The robust learner's state between trials (None for Alg. 2).
    pub robust: Option<RobustState>,
}

/// What learning one trial did (all zero: nothing learned yet).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LearnStats {
    /// Joint samples used.
    pub joint_samples: usize,
    /// Stationary samples used for the working positions.
    pub stationary_samples: usize,
    /// GMR units after the trial.
    pub components: usize,
    /// Units added (the robust learner: born).
    pub added: usize,
    /// Units deleted (the robust learner: pruned or merged away).
    pub deleted: usize,
    /// eta applied (1 for the first trial's batch fit).
    pub eta: f64,
}

/// The joint samples of a track (every run without tracking loss), its
/// positions first smoothed with window `smoothing` ([`smooth_causal`]);
/// with smoothing, also the mean squared residual per axis of the raw
/// positions about their smoothed values ([`smoothing_residual`]).
fn joint_matrix(
    track: &Resampled,
    d: usize,
    frame: GmrFrame,
    smoothing: usize,
) -> (DMatrix<f64>, Option<f64>) {
    let mut flat = Vec::new();
    let mut smoothed = Vec::new();
    let (mut n, mut ss, mut m) = (0, 0.0, 0);
    for s in &track.segments {
        if smoothing > 1 {
            smoothed.clear();
            smooth_causal(&s.points, smoothing, &mut smoothed);
            n += joint_samples(&smoothed, d, frame, &mut flat);
            let (r, k) = smoothing_residual(&s.points, &smoothed);
            ss += r * k as f64;
            m += k;
        } else {
            n += joint_samples(&s.points, d, frame, &mut flat);
        }
    }
    let residual = (smoothing > 1).then(|| if m > 0 { ss / m as f64 } else { 0.0 });
    (DMatrix::from_column_slice(2 * d, n, &flat), residual)
}

/// Samples whose speed over `window` steps is below v_th (Sec. III-A step 2).
fn stationary(track: &Resampled, v_th: f64, window: usize) -> Vec<Vector2<f64>> {
    let mut out = Vec::new();
    let k = window.max(1);
    for s in &track.segments {
        for w in s.points.windows(k + 1) {
            let (a, b) = (Vector2::from(w[0]), Vector2::from(w[k]));
            if (b - a).norm() / (track.dt_s * k as f64) < v_th {
                out.push(b);
            }
        }
    }
    out
}

impl Predictor {
    /// The system before its first trial (how the paper's first learning
    /// trial ran): the working positions of the cell's schedule (Sec. III-A,
    /// the GMM's initialisation) and no trajectory model yet - a GMR with no
    /// units, k = 0. Forecast with [`Untrained`]; [`Predictor::learn`] from
    /// it (or from `None`) learns the first trial.
    pub fn untrained(cell: &Cell) -> Result<Self, WorkingError> {
        Ok(Self {
            working: WorkingPositionModel::from_cell(cell)?,
            gmr: Gmr {
                d: cell.params().predictor.d,
                frame: cell.params().predictor.gmr_frame,
                // The window of an automatic choice is made on the first trial.
                smoothing: cell.params().predictor.input_smoothing_steps.max(1),
                smoothing_residual_m2: 0.0,
                components: Vec::new(),
            },
            k: 0,
            robust: None,
        })
    }

    /// True for a model with no trajectory model yet (the untrained
    /// snapshot): it forecasts with [`Untrained`].
    pub fn is_untrained(&self) -> bool {
        self.gmr.components.is_empty()
    }

    /// Learns a first trial (None) or updates with the next one.
    pub fn learn(
        prev: Option<Predictor>,
        track: &Resampled,
        cell: &Cell,
        s: &LearnSettings,
    ) -> Result<(Predictor, LearnStats), ModelError> {
        let p = &cell.params().predictor;
        // A model keeps the frame and input smoothing it was first learned
        // in; `input_smoothing_steps = 0` takes the window the fair constant
        // velocity chooses on that first trial (its own rule).
        let (frame, smoothing) = prev.as_ref().filter(|q| !q.is_untrained()).map_or_else(
            || {
                let w = match p.input_smoothing_steps {
                    0 => super::baselines::WindowCv::fit(&[track], p.t_p_steps)
                        .window
                        .clamp(1, super::gmr::MAX_SMOOTHING),
                    w => w,
                };
                (p.gmr_frame, w)
            },
            |q| (q.gmr.frame, q.gmr.smoothing),
        );
        // With smoothing, this trial's residual of the raw positions about
        // their smoothed values (their mean over the trials is the model's).
        let (data, residual) = joint_matrix(track, p.d, frame, smoothing);
        // Trial k + 1's residual joins the mean of the k before it.
        let blend = |g: &mut Gmr, k: u64| {
            if let Some(r) = residual {
                g.smoothing_residual_m2 += (r - g.smoothing_residual_m2) / (k + 1) as f64;
            }
        };
        let still = stationary(track, p.v_th_m_s, p.speed_window_steps);
        let online = OnlineParams {
            beta: p.beta,
            alpha: p.alpha,
            pi_ini: p.pi_ini,
            sigma_ini: p.gmr_sigma_ini_m,
            ridge: p.ridge_m2,
            deletion: p.gmr_unit_deletion,
        };
        // The untrained system (no GMR units yet) learns its first trial.
        match prev.filter(|q| !q.is_untrained()) {
            None => {
                let mut gmr = Gmr::init_kmeans(p.d, &data, s.init_components, s.seed, p.ridge_m2)?;
                gmr.frame = frame;
                gmr.smoothing = smoothing;
                blend(&mut gmr, 0);
                gmr.batch_em(
                    &data,
                    &EmParams {
                        ridge: p.ridge_m2,
                        ..s.em
                    },
                )?;
                let mut working = WorkingPositionModel::from_cell(cell)?;
                working.update(&still)?;
                let stats = LearnStats {
                    joint_samples: data.ncols(),
                    stationary_samples: still.len(),
                    components: gmr.components.len(),
                    added: 0,
                    deleted: 0,
                    eta: 1.0,
                };
                let robust = (s.learner == Learner::Robust).then(|| RobustState {
                    n_eff: data.ncols() as f64,
                    buffer: Vec::new(),
                });
                Ok((
                    Predictor {
                        working,
                        gmr,
                        k: 1,
                        robust,
                    },
                    stats,
                ))
            }
            Some(mut m) if s.learner == Learner::Robust => {
                let params = RobustParams {
                    alpha: p.alpha,
                    ridge: p.ridge_m2,
                    ..s.robust
                };
                // A model learned by Alg. 2 so far: its k trials taken as
                // this one's size (the effective count it never kept).
                let mut state = m.robust.take().unwrap_or_else(|| RobustState {
                    n_eff: (m.k as f64) * data.ncols() as f64,
                    buffer: Vec::new(),
                });
                let o = super::robust::update(&mut m.gmr, &mut state, &data, &params)?;
                m.robust = Some(state);
                m.working.update(&still)?;
                blend(&mut m.gmr, m.k);
                m.k += 1;
                let stats = LearnStats {
                    joint_samples: data.ncols(),
                    stationary_samples: still.len(),
                    components: o.components,
                    added: o.born,
                    deleted: o.pruned + o.merged,
                    eta: o.step,
                };
                Ok((m, stats))
            }
            Some(mut m) => {
                m.robust = None;
                let o = m.gmr.online_update(&data, m.k, &online)?;
                m.working.update(&still)?;
                blend(&mut m.gmr, m.k);
                m.k += 1;
                let stats = LearnStats {
                    joint_samples: data.ncols(),
                    stationary_samples: still.len(),
                    components: o.components,
                    added: o.added,
                    deleted: o.deleted,
                    eta: o.eta,
                };
                Ok((m, stats))
            }
        }
    }
}

/// The prequential score of a trial under the model learned before it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Prequential {
    /// Mean log-likelihood of the trial's joint samples under the GMR.
    pub joint_log_likelihood: f64,
    /// Rollout ADE up to 1 s, m.
    pub ade_1s: f64,
    /// Rollout ADE up to 2 s, m.
    pub ade_2s: f64,
    /// Median rollout NLL.
    pub median_nll: f64,
    /// Coverage of the 95 % ellipse at 1 s.
    pub coverage95_1s: f64,
}

/// One row of a learning run: the snapshot after a trial, what the update did,
/// and the trial's prequential score (None for the first trial).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnStep {
    /// The model after the trial.
    pub model: Predictor,
    /// What the update did.
    pub stats: LearnStats,
    /// Score of the trial under the model before it.
    pub prequential: Option<Prequential>,
    /// Covariance calibration from the prequential rollouts of the last
    /// [`CALIBRATION_WINDOW`] trials (None before the second trial).
    pub calibration: Option<Calibration>,
}

/// Trials whose prequential rollouts a snapshot's calibration is fitted on.
pub const CALIBRATION_WINDOW: usize = 4;

/// Coverage level the calibration is fitted at.
pub const CALIBRATION_QUANTILE: f64 = 0.9;

/// Learns `tracks` in order, scoring each (from the second on) under the
/// model before its update, with rollouts every `stride` steps in `mode`.
pub fn learn_sequence(
    tracks: &[Resampled],
    cell: &Cell,
    s: &LearnSettings,
    mode: RolloutMode,
    stride: usize,
    observer: &dyn crate::Observe,
) -> Result<Vec<LearnStep>, ModelError> {
    let t_p = cell.params().predictor.t_p_steps;
    let mut out: Vec<LearnStep> = Vec::with_capacity(tracks.len());
    let mut window: Vec<Accuracy> = Vec::new();
    for (i, tr) in tracks.iter().enumerate() {
        let prev = out.last().map(|st| st.model.clone());
        let at = |e: ModelError| ModelError::Track {
            index: i,
            source: Box::new(e),
        };
        let (mut step, acc) = learn_one(prev, tr, cell, s, mode, stride, t_p).map_err(at)?;
        if let Some(a) = acc {
            window.push(a);
            if window.len() > CALIBRATION_WINDOW {
                window.remove(0);
            }
        }
        step.calibration =
            Calibration::fit(&window.iter().collect::<Vec<_>>(), CALIBRATION_QUANTILE);
        out.push(step);
        observer.progress(i as u64 + 1, tracks.len() as u64, "trial");
    }
    Ok(out)
}

/// Folds of [`learn_batch`]'s cross-validated calibration.
pub const BATCH_FOLDS: usize = 4;

/// What [`learn_batch`] fitted.
#[derive(Debug, Clone)]
pub struct BatchFit {
    /// The model of all tracks.
    pub model: Predictor,
    /// What the fit did.
    pub stats: LearnStats,
    /// Cross-validated covariance calibration (None with fewer tracks than
    /// folds, or too few held-out predictions).
    pub calibration: Option<Calibration>,
}

/// Learns one model from all `tracks` at once (beyond the paper): the first
/// trial's initialisation of [`Predictor::learn`] - k-means++ and batch EM -
/// over every track's joint samples (runs of different tracks are never
/// bridged), and the working positions from all stationary samples. For a
/// pool of different people's paths, where Alg. 2 track by track adds a unit
/// for a large share of every new path's samples (measured on CITR).
///
/// Calibration by `folds`-fold cross-validation: track i is held out in fold
/// i mod `folds`, predicted in `mode` by the batch model of the other folds'
/// tracks, and the scales are fitted on all held-out predictions.
pub fn learn_batch(
    tracks: &[Resampled],
    cell: &Cell,
    s: &LearnSettings,
    mode: RolloutMode,
    folds: usize,
) -> Result<BatchFit, ModelError> {
    let merged = |keep: &dyn Fn(usize) -> bool| Resampled {
        dt_s: tracks.first().map_or(cell.dt_s(), |t| t.dt_s),
        segments: tracks
            .iter()
            .enumerate()
            .filter(|(i, _)| keep(*i))
            .flat_map(|(_, t)| t.segments.iter().cloned())
            .collect(),
    };
    let (model, stats) = Predictor::learn(None, &merged(&|_| true), cell, s)?;
    let t_p = cell.params().predictor.t_p_steps;
    let mut held = Vec::new();
    if folds >= 2 && tracks.len() >= folds {
        for f in 0..folds {
            let (m, _) = Predictor::learn(None, &merged(&|i| i % folds != f), cell, s)?;
            let mut g = GmrForecaster {
                compiled: m.gmr.compile(1e-9)?,
                mode,
            };
            for (_, t) in tracks.iter().enumerate().filter(|(i, _)| i % folds == f) {
                held.push(evaluate(&mut g, t, t_p, 1));
            }
        }
    }
    let calibration = Calibration::fit(&held.iter().collect::<Vec<_>>(), CALIBRATION_QUANTILE);
    Ok(BatchFit {
        model,
        stats,
        calibration,
    })
}

/// One step of [`learn_sequence`].
fn learn_one(
    prev: Option<Predictor>,
    tr: &Resampled,
    cell: &Cell,
    s: &LearnSettings,
    mode: RolloutMode,
    stride: usize,
    t_p: usize,
) -> Result<(LearnStep, Option<Accuracy>), ModelError> {
    {
        let mut acc = None;
        let prequential = match &prev {
            Some(m) => {
                let mut f = GmrForecaster {
                    compiled: m.gmr.compile(1e-9)?,
                    mode,
                };
                let a = evaluate(&mut f, tr, t_p, stride);
                let (data, _) = joint_matrix(tr, m.gmr.d, m.gmr.frame, m.gmr.smoothing);
                let p = Prequential {
                    joint_log_likelihood: m.gmr.mean_log_likelihood(&data)?,
                    ade_1s: a.ade(1.0),
                    ade_2s: a.ade(2.0),
                    median_nll: a.median_nll(),
                    coverage95_1s: a.coverage(2, 1.0),
                };
                acc = Some(a);
                Some(p)
            }
            None => None,
        };
        let (model, stats) = Predictor::learn(prev, tr, cell, s)?;
        Ok((
            LearnStep {
                model,
                stats,
                prequential,
                calibration: None,
            },
            acc,
        ))
    }
}

/// 2-D chi-square quantiles for the 50, 90 and 95 % ellipses.
pub const COVERAGE_LEVELS: [(f64, f64); 3] = [
    (0.50, 1.386_294_361_119_890_6),
    (0.90, 4.605_170_185_988_091),
    (0.95, 5.991_464_547_107_979),
];

/// Per-horizon accumulated accuracy and calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Accuracy {
    /// Sensor period, s.
    pub dt_s: f64,
    /// Samples per horizon step (index h-1).
    pub count: Vec<u64>,
    /// Sum of displacement errors per horizon, m.
    pub err_sum: Vec<f64>,
    /// Sum of negative log-likelihoods per horizon.
    pub nll_sum: Vec<f64>,
    /// Hits inside the 50/90/95 % ellipses per horizon.
    pub inside: Vec<[u64; 3]>,
    /// Every NLL, for medians.
    pub nll_all: Vec<f64>,
    /// Every squared Mahalanobis distance of the truth, per horizon (index
    /// h-1), for quantiles (calibration).
    pub d2: Vec<Vec<f64>>,
    /// Region radii the hits are counted against ([`Forecaster::regions`];
    /// None: the chi-square radii of [`COVERAGE_LEVELS`]).
    #[serde(skip)]
    pub regions: Option<Vec<[f64; 3]>>,
}

impl Accuracy {
    /// Empty accumulators for `t_p` horizon steps.
    pub fn new(t_p: usize, dt_s: f64) -> Self {
        Self {
            dt_s,
            count: vec![0; t_p],
            err_sum: vec![0.0; t_p],
            nll_sum: vec![0.0; t_p],
            inside: vec![[0; 3]; t_p],
            nll_all: Vec::new(),
            d2: vec![Vec::new(); t_p],
            regions: None,
        }
    }

    /// Counts region hits against `regions` (per horizon step, the last
    /// holding beyond) instead of the chi-square radii.
    pub fn with_regions(mut self, regions: Option<&[[f64; 3]]>) -> Self {
        self.regions = regions.filter(|r| !r.is_empty()).map(<[_]>::to_vec);
        self
    }

    /// Adds one predicted step against the truth.
    pub fn add(&mut self, h: usize, pred: &Step, truth: &Vector2<f64>) {
        let e = truth - pred.mean;
        let Some(ch) = pred.cov.cholesky() else {
            return;
        };
        let inv = ch.inverse();
        let m2 = (e.transpose() * inv * e)[0];
        let logdet = pred.cov.determinant().ln();
        let nll = 0.5 * (2.0 * (2.0 * std::f64::consts::PI).ln() + logdet + m2);
        self.count[h - 1] += 1;
        self.err_sum[h - 1] += e.norm();
        self.nll_sum[h - 1] += nll;
        let radii = match &self.regions {
            Some(r) => r[(h - 1).min(r.len() - 1)],
            None => COVERAGE_LEVELS.map(|(_, q)| q),
        };
        for (k, q) in radii.iter().enumerate() {
            if m2 <= *q {
                self.inside[h - 1][k] += 1;
            }
        }
        self.nll_all.push(nll);
        self.d2[h - 1].push(m2);
    }

    /// Merges another accumulator.
    pub fn merge(&mut self, o: &Accuracy) {
        for h in 0..self.count.len().min(o.count.len()) {
            self.count[h] += o.count[h];
            self.err_sum[h] += o.err_sum[h];
            self.nll_sum[h] += o.nll_sum[h];
            for k in 0..3 {
                self.inside[h][k] += o.inside[h][k];
            }
        }
        self.nll_all.extend_from_slice(&o.nll_all);
        for (a, b) in self.d2.iter_mut().zip(&o.d2) {
            a.extend_from_slice(b);
        }
    }

    fn steps(&self, horizon_s: f64) -> usize {
        ((horizon_s / self.dt_s).round() as usize).clamp(1, self.count.len())
    }

    /// Average displacement error over horizons up to `horizon_s`, m.
    pub fn ade(&self, horizon_s: f64) -> f64 {
        let t = self.steps(horizon_s);
        let (s, n) = (0..t).fold((0.0, 0u64), |(s, n), h| {
            (s + self.err_sum[h], n + self.count[h])
        });
        s / n.max(1) as f64
    }

    /// Final displacement error at `horizon_s`, m.
    pub fn fde(&self, horizon_s: f64) -> f64 {
        let h = self.steps(horizon_s) - 1;
        self.err_sum[h] / self.count[h].max(1) as f64
    }

    /// Mean NLL over all horizons.
    pub fn mean_nll(&self) -> f64 {
        self.nll_sum.iter().sum::<f64>() / self.count.iter().sum::<u64>().max(1) as f64
    }

    /// Median NLL over all predicted steps.
    pub fn median_nll(&self) -> f64 {
        if self.nll_all.is_empty() {
            return f64::NAN;
        }
        // The (n/2)-th smallest, found without sorting (the same value).
        let mut v = self.nll_all.clone();
        let k = v.len() / 2;
        *v.select_nth_unstable_by(k, f64::total_cmp).1
    }

    /// Fraction of truths inside the ellipse of level index `k` (0: 50 %, 1: 90 %, 2: 95 %) at `horizon_s`.
    pub fn coverage(&self, k: usize, horizon_s: f64) -> f64 {
        let h = self.steps(horizon_s) - 1;
        self.inside[h][k] as f64 / self.count[h].max(1) as f64
    }

    /// Predictions evaluated.
    pub fn anchors(&self) -> u64 {
        self.count.first().copied().unwrap_or(0)
    }
}

/// A number written as `null` (serde_json's way with a non-finite value)
/// reads back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The summary figures of an [`Accuracy`] (ADE/FDE in m, NLL in nats).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Predictions evaluated.
    pub anchors: u64,
    /// ADE up to 0.5 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub ade_0_5s: f64,
    /// ADE up to 1 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub ade_1s: f64,
    /// ADE up to 2 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub ade_2s: f64,
    /// FDE at 0.5 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub fde_0_5s: f64,
    /// FDE at 1 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub fde_1s: f64,
    /// FDE at 2 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub fde_2s: f64,
    /// Mean NLL over all horizons.
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_nll: f64,
    /// Median NLL over all horizons.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_nll: f64,
    /// 50 % ellipse coverage at 1 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub cov50_1s: f64,
    /// 90 % ellipse coverage at 1 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub cov90_1s: f64,
    /// 95 % ellipse coverage at 0.5 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub cov95_0_5s: f64,
    /// 95 % ellipse coverage at 1 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub cov95_1s: f64,
    /// 95 % ellipse coverage at 2 s.
    #[serde(deserialize_with = "nan_if_null")]
    pub cov95_2s: f64,
}

impl Accuracy {
    /// The summary figures.
    pub fn metrics(&self) -> Metrics {
        Metrics {
            anchors: self.anchors(),
            ade_0_5s: self.ade(0.5),
            ade_1s: self.ade(1.0),
            ade_2s: self.ade(2.0),
            fde_0_5s: self.fde(0.5),
            fde_1s: self.fde(1.0),
            fde_2s: self.fde(2.0),
            mean_nll: self.mean_nll(),
            median_nll: self.median_nll(),
            cov50_1s: self.coverage(0, 1.0),
            cov90_1s: self.coverage(1, 1.0),
            cov95_0_5s: self.coverage(2, 0.5),
            cov95_1s: self.coverage(2, 1.0),
            cov95_2s: self.coverage(2, 2.0),
        }
    }
}

/// Anything that predicts T steps from the recent history (GMR or a baseline).
pub trait Forecaster {
    /// Predicts `out.len()` steps from `recent` (most recent first).
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]);
    /// Positions of history it needs.
    fn history_len(&self) -> usize;
    /// The factor by which the last forecast's covariances were inflated
    /// beyond the forecaster's own (1 but for [`Adaptive`]). Abnormality
    /// scores multiply it back out, so a score measures the motion against
    /// the learned model, not against an inflation that has absorbed it.
    fn inflation(&self) -> f64 {
        1.0
    }
    /// Squared Mahalanobis radii of the forecaster's 50/90/95 % regions per
    /// horizon step (index h-1; the last holds beyond), in units of the
    /// covariances it returns. None: the Gaussian's own chi-square radii
    /// ([`COVERAGE_LEVELS`]).
    fn regions(&self) -> Option<&[[f64; 3]]> {
        None
    }
}

/// A borrowed forecaster forecasts as the forecaster itself (so a wrapper
/// such as [`Adaptive`] can hold a `&mut dyn Forecaster`, e.g. a tape's
/// recorder or replayer).
impl<F: Forecaster + ?Sized> Forecaster for &mut F {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        (**self).forecast(recent, out)
    }
    fn history_len(&self) -> usize {
        (**self).history_len()
    }
    fn inflation(&self) -> f64 {
        (**self).inflation()
    }
    fn regions(&self) -> Option<&[[f64; 3]]> {
        (**self).regions()
    }
}

/// Per-horizon covariance scales that make a forecaster's ellipses hold
/// their nominal coverage on data it did not learn from (post-hoc
/// calibration, beyond the paper). Fitted on prequential rollouts: each
/// learning trial predicted by the model learned before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The coverage the scales were fitted at (the quantile of D_M^2).
    pub quantile: f64,
    /// Scale of the covariance at horizon step h (index h-1).
    pub scale: Vec<f64>,
    /// Prequential predictions per horizon the fit used (fewest over h).
    pub samples: usize,
    /// Squared Mahalanobis radii of the 50/90/95 % regions per horizon step
    /// (index h-1), under the scaled covariance: the split-conformal
    /// quantiles of the fitting D_M^2, one per level, so every level holds
    /// on the fitting data, however heavy the tail (one scale can match one
    /// level only). Empty in models written before schema 4: the chi-square
    /// radii are used.
    #[serde(default)]
    pub regions: Vec<[f64; 3]>,
}

/// Fewest predictions per horizon step to fit a scale from.
pub const CALIBRATION_MIN_SAMPLES: usize = 30;

impl Calibration {
    /// Scales s_h = q_quantile(D_M^2 at h) / chi2_2(quantile): the ellipse of
    /// level `quantile` scaled by s_h holds exactly that fraction of the
    /// fitting predictions. A horizon with fewer than
    /// [`CALIBRATION_MIN_SAMPLES`] predictions takes the previous scale.
    /// None when even the first horizon has too few. Scales are clamped to
    /// [1e-2, 1e6] and made non-decreasing in h (uncertainty does not shrink
    /// with the horizon).
    pub fn fit(accs: &[&Accuracy], quantile: f64) -> Option<Self> {
        let t_p = accs.iter().map(|a| a.d2.len()).max()?;
        let q2 = -2.0 * (1.0 - quantile).ln(); // 2-D chi-square quantile
        let mut scale = Vec::with_capacity(t_p);
        let mut regions: Vec<[f64; 3]> = Vec::with_capacity(t_p);
        let mut samples = usize::MAX;
        let mut prev: Option<f64> = None;
        for h in 0..t_p {
            let mut v: Vec<f64> = accs
                .iter()
                .filter_map(|a| a.d2.get(h))
                .flatten()
                .copied()
                .filter(|x| x.is_finite())
                .collect();
            let quantiles = (v.len() >= CALIBRATION_MIN_SAMPLES).then(|| {
                samples = samples.min(v.len());
                v.sort_by(f64::total_cmp);
                COVERAGE_LEVELS.map(|(a, _)| conformal_quantile(&v, a))
            });
            let s = match quantiles {
                Some(_) => (conformal_quantile(&v, quantile) / q2).clamp(1e-2, 1e6),
                None => prev?,
            };
            let s = prev.map_or(s, |p| s.max(p));
            // Radii under this horizon's final (clamped, non-decreasing)
            // scale; a horizon without enough samples keeps the previous one's.
            let r = match quantiles {
                Some(q) => q.map(|x| x / s),
                None => *regions.last()?,
            };
            scale.push(s);
            regions.push(r);
            prev = Some(s);
        }
        Some(Self {
            quantile,
            scale,
            samples,
            regions,
        })
    }
}

/// The empirical `level` quantile of sorted `v` (not empty): its
/// ceil(level n)-th smallest value, so at least that fraction of `v` lies at
/// or below it.
fn conformal_quantile(v: &[f64], level: f64) -> f64 {
    let k = ((level * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[k]
}

/// A forecaster whose covariances are scaled by a [`Calibration`].
pub struct Calibrated<F> {
    /// The forecaster.
    pub inner: F,
    /// Scale per horizon step (the last one holds beyond).
    pub scale: Vec<f64>,
    /// Region radii per horizon step ([`Calibration::regions`]; empty: the
    /// chi-square radii).
    pub regions: Vec<[f64; 3]>,
}

impl<F> Calibrated<F> {
    /// `inner` with `c`'s scales and regions (None: unscaled).
    pub fn new(inner: F, c: Option<&Calibration>) -> Self {
        Self {
            inner,
            scale: c.map_or_else(|| vec![1.0], |c| c.scale.clone()),
            regions: c.map(|c| c.regions.clone()).unwrap_or_default(),
        }
    }
}

impl<F: Forecaster> Forecaster for Calibrated<F> {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        self.inner.forecast(recent, out);
        let last = self.scale.last().copied().unwrap_or(1.0);
        for (h, s) in out.iter_mut().enumerate() {
            s.cov *= self.scale.get(h).copied().unwrap_or(last);
        }
    }
    fn history_len(&self) -> usize {
        self.inner.history_len()
    }
    fn inflation(&self) -> f64 {
        self.inner.inflation()
    }
    fn regions(&self) -> Option<&[[f64; 3]]> {
        (!self.regions.is_empty()).then_some(self.regions.as_slice())
    }
}

/// Time constant of [`Adaptive`]'s innovation average, grid steps (0.3 s at
/// the paper's 33 Hz).
pub const ADAPTIVE_TAU_STEPS: f64 = 10.0;
/// Largest covariance inflation of [`Adaptive`] (std x 10).
pub const ADAPTIVE_MAX_INFLATION: f64 = 100.0;

/// Innovation-adaptive covariance (beyond the paper; covariance matching as
/// in adaptive Kalman filtering). Sec. VI-B of the paper rests on the
/// predicted variance *growing* when the worker moves irregularly, but a GMR
/// conditional does not grow off its training data: the nearest component
/// takes all the responsibility and lends its own, regular, covariance
/// (measured on the shipped dataset: the median one-step std is 0.024 m on
/// regular and irregular trials alike). The innovations do notice: the
/// squared Mahalanobis distance of each new observation under the previous
/// step's one-step prediction averages 0.7 on regular held-out trials and
/// 5-34 during the irregular walks.
///
/// So every rollout's covariances are scaled by
/// lambda = clamp(e / 2, 1, [`ADAPTIVE_MAX_INFLATION`]), where e is an
/// exponential average (time constant [`ADAPTIVE_TAU_STEPS`]) of those
/// innovations D_M^2 and 2 is their expectation (chi-square, 2 dof) when the
/// forecaster is right. The innovation uses the *uninflated* one-step
/// covariance, so the inflation does not feed back on itself. A call is
/// taken as the next grid step when its `recent[1]` is the previous call's
/// `recent[0]`; otherwise (a new segment, a jump) the average restarts at 2.
/// lambda >= 1: the inflation never makes a forecast more confident.
pub struct Adaptive<F> {
    /// The forecaster.
    pub inner: F,
    /// Weight of a new innovation, 1 - exp(-1 / tau).
    weight: f64,
    level: f64,
    last: Option<(Vector2<f64>, Step)>,
}

impl<F> Adaptive<F> {
    /// Wraps `inner` with no innovation seen yet (lambda = 1).
    pub fn new(inner: F) -> Self {
        Self {
            inner,
            weight: 1.0 - (-1.0 / ADAPTIVE_TAU_STEPS).exp(),
            level: 2.0,
            last: None,
        }
    }
}

impl<F: Forecaster> Forecaster for Adaptive<F> {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        let next = match (self.last, recent.get(1)) {
            (Some((x0, s0)), Some(x1)) if *x1 == x0 => {
                let d = recent[0] - s0.mean;
                s0.cov.try_inverse().map(|ci| d.dot(&(ci * d)))
            }
            _ => None,
        };
        match next {
            Some(d2) if d2.is_finite() => self.level += self.weight * (d2.min(1e6) - self.level),
            _ => self.level = 2.0,
        }
        self.inner.forecast(recent, out);
        self.last = out.first().map(|s| (recent[0], *s));
        let lambda = self.inflation();
        for s in out.iter_mut() {
            s.cov *= lambda;
        }
    }
    fn history_len(&self) -> usize {
        self.inner.history_len()
    }
    /// lambda of the last forecast.
    fn inflation(&self) -> f64 {
        (self.level / 2.0).clamp(1.0, ADAPTIVE_MAX_INFLATION)
    }
}

/// The compiled GMR in a rollout mode.
pub struct GmrForecaster {
    /// Compiled model.
    pub compiled: Compiled,
    /// Rollout mode.
    pub mode: RolloutMode,
}

impl Forecaster for GmrForecaster {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        self.compiled.rollout(recent, self.mode, out);
    }
    fn history_len(&self) -> usize {
        self.compiled.history_len()
    }
}

/// The forecaster of a system that has learned no trajectory yet
/// ([`Predictor::untrained`]): the worker stays where last seen, with the
/// covariance of a new GMR unit (`predictor.gmr_sigma_ini_m`^2 I, Alg. 2's
/// prior) at every step. It never predicts an arrival, so the planner plans
/// over T_p towards the next task (docs/model.md, reading 10) and the potential sits on
/// the worker's current position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Untrained {
    /// Standard deviation per axis, m.
    pub sigma_m: f64,
    /// Positions of history (the model's, for a like-for-like start).
    pub history: usize,
}

impl Untrained {
    /// The untrained forecaster of a checked cell.
    pub fn from_cell(cell: &Cell) -> Self {
        let p = &cell.params().predictor;
        Self {
            sigma_m: p.gmr_sigma_ini_m,
            history: p.gmr_frame.history_positions(p.d).max(1),
        }
    }
}

impl Forecaster for Untrained {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        let cov = nalgebra::Matrix2::identity() * (self.sigma_m * self.sigma_m);
        for s in out.iter_mut() {
            *s = Step {
                mean: recent[0],
                cov,
            };
        }
    }
    fn history_len(&self) -> usize {
        self.history
    }
}

/// Constant-velocity baseline: velocity from the last two positions, isotropic
/// variance per horizon step fitted on training trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstantVelocity {
    /// Variance per axis at each horizon step, m^2.
    pub var: Vec<f64>,
}

impl ConstantVelocity {
    /// Fits the per-horizon variance (mean squared error per axis) on tracks.
    pub fn fit(tracks: &[&Resampled], t_p: usize) -> Self {
        let mut sum = vec![0.0; t_p];
        let mut n = vec![0u64; t_p];
        for tr in tracks {
            for s in &tr.segments {
                let p = &s.points;
                for t in 1..p.len() {
                    let (x, xp) = (Vector2::from(p[t]), Vector2::from(p[t - 1]));
                    for h in 1..=t_p.min(p.len() - 1 - t) {
                        let pred = x + (x - xp) * h as f64;
                        sum[h - 1] += (Vector2::from(p[t + h]) - pred).norm_squared() / 2.0;
                        n[h - 1] += 1;
                    }
                }
            }
        }
        let mut var: Vec<f64> = sum
            .iter()
            .zip(&n)
            .map(|(s, n)| if *n > 0 { s / *n as f64 } else { f64::NAN })
            .collect();
        // Horizons never seen take the last seen variance; at least 1e-6 m^2.
        let mut last = 1e-4;
        for v in &mut var {
            if v.is_finite() {
                *v = v.max(1e-6);
                last = *v;
            } else {
                *v = last;
            }
        }
        Self { var }
    }
}

impl Forecaster for ConstantVelocity {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        let v = recent[0] - recent[1];
        for (h, o) in out.iter_mut().enumerate() {
            let var = self.var.get(h).copied().unwrap_or(1e-4);
            *o = Step {
                mean: recent[0] + v * (h + 1) as f64,
                cov: nalgebra::Matrix2::identity() * var,
            };
        }
    }
    fn history_len(&self) -> usize {
        2
    }
}

/// The median predicted standard deviation, sqrt(tr(Sigma) / 2) per axis, m,
/// over every anchor and horizon step of `tracks` (the anchors and horizons
/// of [`evaluate`], stride 1). This is the paper's rule for the
/// constant-variance baseline (Sec. VI-B-2: Sigma_const set "considering ...
/// the predicted variance in regular cases"), applied to the forecaster at
/// hand: `simulate --sigma-const-m matched` computes it on the regular trials
/// the snapshot learned, so the baseline has the predictor's typical
/// uncertainty but does not vary with the motion. None when the tracks give
/// no anchor.
pub fn median_predicted_std(
    f: &mut dyn Forecaster,
    tracks: &[&Resampled],
    t_p: usize,
) -> Option<f64> {
    let mut stds = Vec::new();
    for tr in tracks {
        causal_rollouts(f, tr, t_p, 1, |_, _, out| {
            stds.extend(
                out.iter()
                    .map(|s| (0.5 * s.cov.trace()).max(0.0).sqrt())
                    .filter(|v| v.is_finite()),
            );
        });
    }
    if stds.is_empty() {
        return None;
    }
    // The middle order statistics, found without sorting (the same values).
    let n = stds.len();
    let (below, mid, _) = stds.select_nth_unstable_by(n / 2, f64::total_cmp);
    let mid = *mid;
    Some(if n % 2 == 1 {
        mid
    } else {
        let lower = below.iter().copied().max_by(f64::total_cmp).unwrap_or(mid);
        0.5 * (lower + mid)
    })
}

/// Runs `f` causally over a track, as it would run online: at every
/// `stride`-th anchor t of each segment with a full history and at least one
/// later sample, a forecast of min(t_p, samples left) steps from the
/// positions up to t only. `visit(points, t, forecast)` sees each one.
fn causal_rollouts(
    f: &mut dyn Forecaster,
    track: &Resampled,
    t_p: usize,
    stride: usize,
    mut visit: impl FnMut(&[[f64; 2]], usize, &[Step]),
) {
    let need = f.history_len().max(2);
    let mut out = vec![Step::default(); t_p];
    let mut recent = vec![Vector2::zeros(); need];
    for s in &track.segments {
        let p = &s.points;
        let mut t = need - 1;
        while t + 1 < p.len() {
            for (k, r) in recent.iter_mut().enumerate() {
                *r = Vector2::from(p[t - k]);
            }
            let horizon = t_p.min(p.len() - 1 - t);
            f.forecast(&recent, &mut out[..horizon]);
            visit(p, t, &out[..horizon]);
            t += stride.max(1);
        }
    }
}

/// Every causal forecast of `f` over `track` (stride 1), each predicted
/// step with its horizon (1-based) and the observed position.
pub fn evaluate_with(
    f: &mut dyn Forecaster,
    track: &Resampled,
    t_p: usize,
    mut visit: impl FnMut(usize, &Step, &Vector2<f64>),
) {
    causal_rollouts(f, track, t_p, 1, |p, t, out| {
        for (h, step) in (1..).zip(out) {
            visit(h, step, &Vector2::from(p[t + h]));
        }
    });
}

/// Causal evaluation of a forecaster on a track (module header).
pub fn evaluate(f: &mut dyn Forecaster, track: &Resampled, t_p: usize, stride: usize) -> Accuracy {
    let mut acc = Accuracy::new(t_p, track.dt_s).with_regions(f.regions());
    causal_rollouts(f, track, t_p, stride, |p, t, out| {
        for (h, step) in (1..).zip(out) {
            acc.add(h, step, &Vector2::from(p[t + h]));
        }
    });
    acc
}

/// Abnormality of one trial (the paper's future work, Sec. VI-B-3 and VII):
/// at every step t the squared Mahalanobis distance of the observed position
/// under the prediction made `h` steps earlier, for a short and a long `h`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Abnormality {
    /// Horizon, steps.
    pub h: usize,
    /// D_M^2 per scored step (time order), with the step index in its run.
    pub d2: Vec<f64>,
    /// Log-likelihood of each observation under its prediction.
    pub log_lik: Vec<f64>,
    /// 2-D chi-square threshold a_th,2(alpha) used for `fraction_above`.
    pub threshold: f64,
}

impl Abnormality {
    /// Largest D_M^2.
    pub fn max(&self) -> f64 {
        self.d2.iter().copied().fold(0.0, f64::max)
    }
    /// Mean D_M^2.
    pub fn mean(&self) -> f64 {
        self.d2.iter().sum::<f64>() / self.d2.len().max(1) as f64
    }
    /// Fraction of steps with D_M^2 above the threshold.
    pub fn fraction_above(&self) -> f64 {
        self.d2.iter().filter(|&&v| v > self.threshold).count() as f64 / self.d2.len().max(1) as f64
    }
}

/// Scores a track: for every step with `h` predicted steps behind it, the
/// prediction made at t - h (from observations up to t - h only) is compared
/// with the observation at t. `threshold` is a_th,2(alpha).
pub fn abnormality(
    f: &mut dyn Forecaster,
    track: &Resampled,
    h: usize,
    threshold: f64,
) -> Abnormality {
    let need = f.history_len().max(2);
    let mut out = vec![Step::default(); h.max(1)];
    let mut recent = vec![Vector2::zeros(); need];
    let (mut d2, mut log_lik) = (Vec::new(), Vec::new());
    for s in &track.segments {
        let p = &s.points;
        for t0 in need - 1..p.len().saturating_sub(h) {
            for (k, r) in recent.iter_mut().enumerate() {
                *r = Vector2::from(p[t0 - k]);
            }
            f.forecast(&recent, &mut out);
            let pred = &out[h - 1];
            let e = Vector2::from(p[t0 + h]) - pred.mean;
            let Some(inv) = pred.cov.try_inverse() else {
                continue;
            };
            let m2 = (e.transpose() * inv * e)[0];
            d2.push(m2);
            log_lik.push(
                -0.5 * (2.0 * (2.0 * std::f64::consts::PI).ln() + pred.cov.determinant().ln() + m2),
            );
        }
    }
    Abnormality {
        h,
        d2,
        log_lik,
        threshold,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Segment;
    use nalgebra::Matrix2;

    fn line(v: f64, n: usize) -> Resampled {
        Resampled {
            dt_s: 0.03,
            segments: vec![Segment {
                t0_s: 0.0,
                points: (0..n).map(|i| [v * i as f64 * 0.03, 1.0]).collect(),
            }],
        }
    }

    #[test]
    fn automatic_input_smoothing_takes_the_fair_window_of_the_first_trial() {
        use rand::{Rng, SeedableRng};
        // Noisy walks back and forth: the fair window's rule picks a long
        // window on them; `input_smoothing_steps = 0` learns with it, keeps
        // it for the next trial, and measures the residual.
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let mut walk = |n: usize| {
            let mut tr = line(1.2, n);
            for (i, p) in tr.segments[0].points.iter_mut().enumerate() {
                let back = (i / 150) % 2 == 1;
                let k = (i % 150) as f64;
                p[0] = if back { 150.0 - k } else { k } * 1.2 * 0.03 + rng.gen_range(-0.017..0.017);
                p[1] = 1.0 + rng.gen_range(-0.017..0.017);
            }
            tr
        };
        let (first, second) = (walk(600), walk(600));
        let mut params = crate::cell::CellParams::default();
        params.predictor.input_smoothing_steps = 0;
        let cell = params.check().expect("cell");
        let want =
            super::super::baselines::WindowCv::fit(&[&first], cell.params().predictor.t_p_steps)
                .window;
        assert!(
            want > 4,
            "the rule picks a long window on noisy walks: {want}"
        );
        let untrained = Predictor::untrained(&cell).expect("untrained");
        assert_eq!(untrained.gmr.smoothing, 1);
        let s = LearnSettings::default();
        let (m, _) = Predictor::learn(Some(untrained), &first, &cell, &s).expect("learn");
        assert_eq!(m.gmr.smoothing, want);
        let r1 = m.gmr.smoothing_residual_m2;
        assert!(r1 > 0.0);
        let (m2, _) = Predictor::learn(Some(m), &second, &cell, &s).expect("update");
        assert_eq!(m2.gmr.smoothing, want);
        assert!(m2.gmr.smoothing_residual_m2 > 0.0 && m2.gmr.smoothing_residual_m2 != r1);
        assert_eq!(
            m2.gmr.compile(1e-9).expect("compile").history_len(),
            3 + want - 1
        );
    }

    #[test]
    fn constant_velocity_is_exact_on_a_line_and_its_metrics_by_hand() {
        let tr = line(1.0, 200);
        let mut cv = ConstantVelocity::fit(&[&tr], 70);
        assert!(
            cv.var.iter().all(|v| (*v - 1e-6).abs() < 1e-12),
            "zero error -> floor variance"
        );
        let acc = evaluate(&mut cv, &tr, 70, 1);
        assert!(acc.ade(2.0) < 1e-9 && acc.fde(1.0) < 1e-9);
        assert!((acc.coverage(2, 1.0) - 1.0).abs() < 1e-12);
        // Anchors: t = 1..198, each with at least one future step.
        assert_eq!(acc.anchors(), 198);
    }

    #[test]
    fn median_predicted_std_by_hand() {
        // Constant velocity with variance h^2 * 1e-4 at horizon step h: the
        // std at step h is 0.01 h. On a 12-sample line with t_p = 4 the
        // anchors t = 1..10 predict min(4, 11 - t) steps: anchors 1..7 give
        // steps 1-4, anchors 8, 9, 10 give 1-3, 1-2, 1. Stds (x 0.01): ten 1s,
        // nine 2s, eight 3s, seven 4s = 34 values; sorted, the 17th and 18th
        // are both 2, so the median is 0.02.
        let tr = line(1.0, 12);
        let mut cv = ConstantVelocity {
            var: (1..=4).map(|h| (h * h) as f64 * 1e-4).collect(),
        };
        let m = median_predicted_std(&mut cv, &[&tr], 4).expect("anchors");
        assert!((m - 0.02).abs() < 1e-12, "{m}");
        // Brute force over the same anchors.
        let mut all = Vec::new();
        for t in 1..11usize {
            for h in 1..=4usize.min(11 - t) {
                all.push(0.01 * h as f64);
            }
        }
        all.sort_by(f64::total_cmp);
        assert_eq!(all.len(), 34);
        assert!((m - 0.5 * (all[16] + all[17])).abs() < 1e-12);
        // A constant covariance gives its own std back; no anchor gives None.
        let mut flat = ConstantVelocity {
            var: vec![0.0625; 4],
        };
        let m = median_predicted_std(&mut flat, &[&tr, &tr], 4).expect("anchors");
        assert!((m - 0.25).abs() < 1e-12);
        assert_eq!(median_predicted_std(&mut flat, &[&line(1.0, 1)], 4), None);
    }

    #[test]
    fn accuracy_by_hand() {
        let mut a = Accuracy::new(2, 0.5);
        let s = Step {
            mean: Vector2::zeros(),
            cov: nalgebra::Matrix2::identity(),
        };
        a.add(1, &s, &Vector2::new(1.0, 0.0)); // m2 = 1: inside 50 %? 1 < 1.386 yes
        a.add(2, &s, &Vector2::new(2.0, 0.0)); // m2 = 4: inside 90 % and 95 %, not 50 %
        assert_eq!(a.inside, vec![[1, 1, 1], [0, 1, 1]]);
        assert!((a.ade(1.0) - 1.5).abs() < 1e-12);
        assert!((a.fde(1.0) - 2.0).abs() < 1e-12);
        let nll1 = (2.0 * std::f64::consts::PI).ln() + 0.5;
        assert!((a.nll_sum[0] - nll1).abs() < 1e-12);
    }

    /// D_M^2 of a 2-D Gaussian scaled by `s` is s times a chi-square(2)
    /// draw, -2 ln U: the fitted scale recovers s, and the fitted ellipse
    /// holds exactly the quantile of the fitting data.
    #[test]
    fn calibration_recovers_a_known_scale_and_is_exact_on_its_data() {
        let t_p = 5;
        let mut a = Accuracy::new(t_p, 0.03);
        let truth = [0.5, 2.0, 2.0, 8.0, 30.0];
        let n = 4000;
        for (h, s) in truth.iter().enumerate() {
            a.d2[h] = (0..n)
                .map(|i| -2.0 * ((i as f64 + 0.5) / n as f64).ln() * s)
                .collect();
        }
        let c = Calibration::fit(&[&a], 0.9).expect("fit");
        for (h, s) in truth.iter().enumerate() {
            assert!(
                (c.scale[h] / s - 1.0).abs() < 0.01,
                "h {h}: {} vs {s}",
                c.scale[h]
            );
            let q2 = -2.0 * (0.1f64).ln();
            let inside = a.d2[h]
                .iter()
                .filter(|&&d| d / c.scale[h] <= q2 * (1.0 + 1e-12))
                .count();
            assert!(inside as f64 / n as f64 >= 0.9, "h {h}: {inside}");
        }
        assert_eq!(c.samples, n);
        // Scales never fall with the horizon.
        a.d2[2] = a.d2[0].clone();
        let c = Calibration::fit(&[&a], 0.9).expect("fit");
        assert!(c.scale.windows(2).all(|w| w[1] >= w[0]), "{:?}", c.scale);
        // Too few predictions at a long horizon: the previous scale holds;
        // too few at the first: no calibration.
        a.d2[4].truncate(CALIBRATION_MIN_SAMPLES - 1);
        let c = Calibration::fit(&[&a], 0.9).expect("fit");
        assert_eq!(c.scale[4], c.scale[3]);
        a.d2[0].clear();
        assert!(Calibration::fit(&[&a], 0.9).is_none());
    }

    /// Heavy-tailed D_M^2 (70 % of the predictions too confident by 0.3,
    /// 30 % too narrow by 10; a departure tail): one scale fitted at 90 %
    /// over-covers the 50 % ellipse, the per-level regions hold every
    /// level, on the fitting data and on fresh draws of the same law, when
    /// counted through [`Accuracy::with_regions`].
    #[test]
    fn calibration_regions_hold_every_level_where_one_scale_cannot() {
        use rand::{Rng, SeedableRng};
        let (t_p, n) = (3, 4000);
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut draw = |h: usize| -> f64 {
            let chi2 = -2.0 * (1.0 - rng.gen::<f64>()).ln();
            let s = if rng.gen::<f64>() < 0.7 { 0.3 } else { 10.0 };
            chi2 * s * (1.0 + h as f64)
        };
        let mut fit_on = Accuracy::new(t_p, 1.0);
        for h in 0..t_p {
            fit_on.d2[h] = (0..n).map(|_| draw(h)).collect();
        }
        let c = Calibration::fit(&[&fit_on], 0.9).expect("fit");
        assert_eq!(c.regions.len(), t_p);
        // Fresh predictions: unit covariance times the fitted scale, the truth
        // at a D_M^2 (under the unit covariance) drawn from the same law.
        let score = |regions: Option<&[[f64; 3]]>, draw: &mut dyn FnMut(usize) -> f64| {
            let mut acc = Accuracy::new(t_p, 1.0).with_regions(regions);
            for h in 1..=t_p {
                for _ in 0..n {
                    let d2 = draw(h - 1);
                    let step = Step {
                        mean: Vector2::zeros(),
                        cov: Matrix2::identity() * c.scale[h - 1],
                    };
                    acc.add(h, &step, &Vector2::new(d2.sqrt(), 0.0));
                }
            }
            acc
        };
        let with = score(Some(&c.regions), &mut draw);
        let without = score(None, &mut draw);
        for h in 1..=t_p {
            for (k, (level, _)) in COVERAGE_LEVELS.iter().enumerate() {
                let cov = with.coverage(k, h as f64);
                assert!((cov - level).abs() < 0.025, "h {h} level {level}: {cov}");
                // On the fitting data itself: at least the level, by at most 1/n more.
                let inside = fit_on.d2[h - 1]
                    .iter()
                    .filter(|&&d| d / c.scale[h - 1] <= c.regions[h - 1][k])
                    .count() as f64
                    / n as f64;
                assert!(
                    inside >= *level && inside <= level + 1.5 / n as f64,
                    "{inside}"
                );
            }
            // One scale: right at 90 %, far over at 50 %.
            assert!((without.coverage(1, h as f64) - 0.9).abs() < 0.025);
            assert!(
                without.coverage(0, h as f64) > 0.6,
                "{}",
                without.coverage(0, h as f64)
            );
        }
        // The 90 % region is the scale's own chi-square ellipse.
        for r in &c.regions {
            assert!((r[1] / COVERAGE_LEVELS[1].1 - 1.0).abs() < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn calibrated_forecaster_scales_each_horizon() {
        struct Unit;
        impl Forecaster for Unit {
            fn forecast(&mut self, _: &[Vector2<f64>], out: &mut [Step]) {
                for s in out.iter_mut() {
                    *s = Step {
                        mean: Vector2::new(1.0, 2.0),
                        cov: Matrix2::identity(),
                    };
                }
            }
            fn history_len(&self) -> usize {
                1
            }
        }
        let mut f = Calibrated {
            inner: Unit,
            scale: vec![2.0, 3.0],
            regions: Vec::new(),
        };
        let mut out = [Step::default(); 3];
        f.forecast(&[Vector2::zeros()], &mut out);
        assert_eq!(out[0].cov, Matrix2::identity() * 2.0);
        assert_eq!(out[1].cov, Matrix2::identity() * 3.0);
        assert_eq!(out[2].cov, Matrix2::identity() * 3.0, "last scale holds");
        assert_eq!(out[2].mean, Vector2::new(1.0, 2.0));
    }

    /// Constant velocity along x at 1 cm per step with a 1 cm std per axis:
    /// right for a walk that keeps its pace.
    struct Pace;
    impl Forecaster for Pace {
        fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
            let v = recent[0] - recent[1];
            for (h, s) in out.iter_mut().enumerate() {
                *s = Step {
                    mean: recent[0] + v * (h + 1) as f64,
                    cov: Matrix2::identity() * 1e-4,
                };
            }
        }
        fn history_len(&self) -> usize {
            2
        }
    }

    /// Runs `f` over consecutive windows of `xs`; the inflation after each.
    fn inflations(f: &mut Adaptive<Pace>, xs: &[Vector2<f64>]) -> Vec<f64> {
        let mut out = [Step::default(); 3];
        (1..xs.len())
            .map(|t| {
                f.forecast(&[xs[t], xs[t - 1]], &mut out);
                let l = f.inflation();
                assert!(
                    (out[2].cov - Matrix2::identity() * 1e-4 * l).norm() < 1e-18,
                    "every step scaled by lambda"
                );
                l
            })
            .collect()
    }

    #[test]
    fn adaptive_inflation_is_one_while_right_and_grows_on_a_swerve() {
        let straight: Vec<_> = (0..120)
            .map(|k| Vector2::new(0.01 * k as f64, 0.0))
            .collect();
        let mut f = Adaptive::new(Pace);
        let l = inflations(&mut f, &straight);
        assert!(l.iter().all(|&x| x == 1.0), "{l:?}");
        // A swerve: 5 cm sideways in one step and on, i.e. D_M^2 = 25 once,
        // then the pace is right again. The average (tau = 10 steps) jumps
        // by a * (25 - e) and decays back.
        let mut swerve = straight.clone();
        for p in swerve.iter_mut().skip(30) {
            p.y += 0.05;
        }
        let mut f = Adaptive::new(Pace);
        let l = inflations(&mut f, &swerve);
        let a = 1.0 - (-1.0 / ADAPTIVE_TAU_STEPS).exp();
        // The first innovation is seen at the call with recent[0] = swerve[30]
        // (index 29 of l). The next call's forecast extrapolated the jump
        // (10 cm predicted, 5 cm observed): a second D_M^2 of 25.
        assert_eq!(l[28], 1.0);
        // The average restarted at 2 on the first call and decayed over 28
        // exact predictions (D_M^2 = 0) before the swerve.
        let before = 2.0 * (1.0 - a).powi(28);
        let expect = (before + a * (25.0 - before)) / 2.0;
        assert!((l[29] - expect).abs() < 1e-9, "{} vs {expect}", l[29]);
        assert!(l[30] > l[29], "the next innovation (25 again) raises it");
        assert!(*l.last().expect("last") < 1.05, "decays back: {l:?}");
        // Bounded: a jump of 10 m saturates at the cap.
        let mut jump = straight.clone();
        for p in jump.iter_mut().skip(30) {
            p.y += 10.0;
        }
        let mut f = Adaptive::new(Pace);
        let l = inflations(&mut f, &jump);
        assert!(l
            .iter()
            .all(|&x| (1.0..=ADAPTIVE_MAX_INFLATION).contains(&x)));
        assert_eq!(
            l.iter().copied().fold(0.0, f64::max),
            ADAPTIVE_MAX_INFLATION
        );
    }

    #[test]
    fn adaptive_inflation_restarts_when_calls_are_not_consecutive() {
        let mut f = Adaptive::new(Pace);
        let mut out = [Step::default(); 2];
        let x = |k: f64, y: f64| Vector2::new(0.01 * k, y);
        f.forecast(&[x(1.0, 0.0), x(0.0, 0.0)], &mut out);
        // Not the next step (recent[1] is not the last recent[0]): a far
        // observation is no innovation, lambda stays 1.
        f.forecast(&[x(9.0, 3.0), x(8.0, 3.0)], &mut out);
        assert_eq!(f.inflation(), 1.0);
        assert_eq!(out[0].cov, Matrix2::identity() * 1e-4);
        // Consecutive and 0.5 m off: inflated.
        f.forecast(&[x(10.0, 3.5), x(9.0, 3.0)], &mut out);
        assert!(f.inflation() > 1.0);
        assert!(out[1].cov[(0, 0)] > 1e-4);
    }

    #[test]
    fn batch_of_one_track_is_the_first_trial_fit_and_folds_calibrate() {
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(40);
        let settings = LearnSettings {
            init_components: 4,
            ..LearnSettings::default()
        };
        // One track: exactly Predictor::learn's first trial; no folds.
        let one = learn_batch(
            std::slice::from_ref(&tr),
            &cell,
            &settings,
            RolloutMode::MomentMatching,
            BATCH_FOLDS,
        )
        .expect("batch");
        assert_eq!(one.model, pred);
        assert!(one.calibration.is_none());
        // Four tracks (the walk shifted by a few cm each): one model of all
        // their samples, never bridging two tracks, calibrated on folds.
        let tracks: Vec<Resampled> = (0..4)
            .map(|k| {
                let mut t = tr.clone();
                for s in &mut t.segments {
                    for p in &mut s.points {
                        p[0] += 0.02 * k as f64;
                    }
                }
                t
            })
            .collect();
        let fit =
            learn_batch(&tracks, &cell, &settings, RolloutMode::MomentMatching, 4).expect("batch");
        let per_track = tr.len() - tr.segments.len() * (cell.params().predictor.d - 1);
        assert_eq!(
            fit.stats.joint_samples,
            4 * per_track,
            "windows never span two tracks"
        );
        fit.model.gmr.validate().expect("valid mixture");
        let c = fit.calibration.expect("calibrated");
        assert_eq!(c.scale.len(), cell.params().predictor.t_p_steps);
        assert!(c.scale.windows(2).all(|w| w[1] >= w[0] && w[0] > 0.0));
    }
}
