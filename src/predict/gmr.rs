//! The autoregressive Gaussian mixture regression of Sec. III-B (eq. 4-13,
//! Alg. 1) and its learning (Sec. III-C, eq. 14-24, Alg. 2), pure.
//!
//! # History length
//!
//! `d` is the number of positions in the joint vector (docs/model.md, reading 3): the
//! joint vector is `z = [x_{t-1}, x_{t-2}, ..., x_{t-d+1}, x_t]` (most recent
//! past first, current last), 2d-dimensional (8-D for d = 4), and the GMR
//! predicts `x_t` from the `d-1` previous positions. Unit addition and
//! deletion use the chi-square quantile for 2d degrees of freedom (15.51).
//!
//! # Storage and compiled form
//!
//! [`Gmr`] stores components with heap matrices (for learning and files);
//! [`Gmr::compile`] precomputes for each component the history marginal's
//! Cholesky factor, the regression matrix `A = S_ch S_hh^-1`, offset
//! `b = mu_c - A mu_h` and conditional covariance `S' = S_cc - A S_hc`
//! (eq. 10-11) in fixed-size types, so a rollout allocates nothing.
//!
//! # Rollout modes
//!
//! - [`RolloutMode::Paper`] (Alg. 1): feeds back the conditional mean; each
//!   step's covariance is the one-step covariance of eq. 8 (docs/model.md, reading 7).
//! - [`RolloutMode::MomentMatching`]: also propagates the covariance of the
//!   fed-back history through each component's local linear map
//!   (`x = A h + b + e`, `e ~ N(0, S')`), with the responsibilities evaluated at
//!   the history mean: mean `sum w (A m + b)`, covariance
//!   `sum w (A P A^T + S' + (mu_m - mu)(mu_m - mu)^T)`, and the cross-covariance
//!   `sum w A P` kept so the shifted history covariance stays consistent.
//!
//! # Frames
//!
//! [`GmrFrame::Absolute`] is the paper's joint vector of positions. In
//! [`GmrFrame::Velocity`] (beyond the paper) the same joint GMM is over
//! per-step displacements `[v_{t-1}, ..., v_{t-d+1}, v_t]`, `v_s = x_s -
//! x_{s-1}`, so a forecast needs d positions and does not depend on where the
//! walk is: a model of one person's path predicts a parallel path elsewhere.
//! The rollout adds each predicted displacement to the position; moment
//! matching carries the position's covariance with the displacement history
//! (see `rollout_velocity`). Absolute positions carry what a cell's fixed
//! working positions mean (where a worker stops, which way they leave); a
//! pool of paths on an open floor (CITR) has none of that to carry.

use crate::gauss::{chi2_threshold, log_sum_exp, responsibilities, GaussError, Gaussian};
use nalgebra::{DMatrix, DVector, Matrix2, SMatrix, SVector, Vector2};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Why a GMR could not be built, learned or compiled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GmrError {
    /// A component's covariance is not SPD.
    #[error("GMR component {index}: {source}")]
    Gauss {
        /// Component index.
        index: usize,
        /// The cause.
        source: GaussError,
    },
    /// Sizes do not fit the model's d.
    #[error("dimension mismatch: {what}")]
    Shape {
        /// What did not fit.
        what: String,
    },
    /// Not enough data to learn from.
    #[error("need at least {need} joint samples to learn {what}, got {got}")]
    TooFewSamples {
        /// Required.
        need: usize,
        /// Given.
        got: usize,
        /// What was being learned.
        what: &'static str,
    },
    /// A sample is NaN or infinite.
    #[error("joint sample {index} is not finite")]
    NonFinite {
        /// Sample index.
        index: usize,
    },
    /// An unsupported autoregression order.
    #[error("autoregression order d = {d} is not supported (2..=6)")]
    UnsupportedOrder {
        /// The order.
        d: usize,
    },
}

/// One component of the joint (history, current) mixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Component {
    /// Mixture weight pi_m.
    pub pi: f64,
    /// Joint mean (2d).
    pub mean: Vec<f64>,
    /// Joint covariance, row-major (2d x 2d).
    pub cov: Vec<f64>,
}

impl Component {
    fn mean_v(&self) -> DVector<f64> {
        DVector::from_column_slice(&self.mean)
    }
    fn cov_m(&self, j: usize) -> DMatrix<f64> {
        DMatrix::from_row_slice(j, j, &self.cov)
    }
    pub(crate) fn from_parts(pi: f64, mean: &DVector<f64>, cov: &DMatrix<f64>) -> Self {
        let j = mean.len();
        let sym = (cov + cov.transpose()) * 0.5;
        let mut v = Vec::with_capacity(j * j);
        for r in 0..j {
            for c in 0..j {
                v.push(sym[(r, c)]);
            }
        }
        Self {
            pi,
            mean: mean.as_slice().to_vec(),
            cov: v,
        }
    }
}

/// What the joint vector holds (module header, "Frames").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GmrFrame {
    /// The paper's: positions `[x_{t-1}, ..., x_{t-d+1}, x_t]`.
    #[default]
    Absolute,
    /// Per-step displacements `[v_{t-1}, ..., v_{t-d+1}, v_t]`,
    /// `v_s = x_s - x_{s-1}`: translation invariant (beyond the paper).
    Velocity,
}

impl GmrFrame {
    /// Positions of history a forecast needs: d-1 (absolute) or d (velocity).
    pub fn history_positions(self, d: usize) -> usize {
        match self {
            GmrFrame::Absolute => d - 1,
            GmrFrame::Velocity => d,
        }
    }
}

/// A joint GMM over (d-1 past values, current value), positions or
/// displacements by [`GmrFrame`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gmr {
    /// Values (positions or displacements) in the joint vector.
    pub d: usize,
    /// What the joint vector holds (absent in model schema 1-2: absolute).
    #[serde(default)]
    pub frame: GmrFrame,
    /// Input smoothing window, samples (1: none, the paper): every position
    /// the joint vector is made of, in learning and in each rollout's
    /// history, is the value at its own time of the least-squares line
    /// through it and the `smoothing - 1` positions before it
    /// ([`smooth_causal`]; absent in model schema 1-5: 1).
    #[serde(default = "one")]
    pub smoothing: usize,
    /// Variance per axis of a raw position about its smoothed value, m^2,
    /// measured on the learned trials (0 without smoothing). The GMR
    /// predicts smoothed positions; a forecast of the raw one adds this to
    /// every predicted step's covariance (not to the fed-back history).
    #[serde(default)]
    pub smoothing_residual_m2: f64,
    /// Components.
    pub components: Vec<Component>,
}

fn one() -> usize {
    1
}

/// Mean squared difference per axis between the raw positions of a run
/// and their causal least-squares end values over `w` ([`smooth_causal`]),
/// with the number of positions it is over (0 without full windows).
/// `smoothed` is what [`smooth_causal`] made of `points`.
pub fn smoothing_residual(points: &[[f64; 2]], smoothed: &[[f64; 2]]) -> (f64, usize) {
    let sm = smoothed;
    let raw = &points[points.len() - sm.len()..];
    let ss: f64 = sm
        .iter()
        .zip(raw)
        .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
        .sum();
    if sm.is_empty() {
        (0.0, 0)
    } else {
        (ss / (2.0 * sm.len() as f64), sm.len())
    }
}

/// Most input smoothing window, samples (2 s at 33 Hz).
pub const MAX_SMOOTHING: usize = 67;

/// Weight of the i-th of `n` positions (oldest first) in the value at the
/// newest one's time of their least-squares line: with `t = 0..n-1`, the
/// fitted value at `n - 1` is `sum_i c_i y_i`,
/// `c_i = 1/n + (i - (n-1)/2)(n-1-(n-1)/2) / S_tt` and `S_tt = n(n^2-1)/12`,
/// so `c_i = 1/n + 6 (i - (n-1)/2) / (n (n+1))`; the weights sum to 1 and
/// `n = 1` gives the position itself.
pub fn ls_end_weight(i: usize, n: usize) -> f64 {
    let nf = n as f64;
    1.0 / nf + 6.0 * (i as f64 - (nf - 1.0) / 2.0) / (nf * (nf + 1.0))
}

/// The causal least-squares smoothing of a run of positions with window
/// `w`: one value per position with `w - 1` positions before it (the
/// first `w - 1` have no full window and give none), appended to `out`.
/// `w = 1` copies the run.
pub fn smooth_causal(points: &[[f64; 2]], w: usize, out: &mut Vec<[f64; 2]>) {
    let w = w.max(1);
    if points.len() < w {
        return;
    }
    for t in w - 1..points.len() {
        let v = ls_end_value(points[t + 1 - w..=t].iter().map(|q| Vector2::from(*q)));
        out.push([v.x, v.y]);
    }
}

/// The least-squares end value of a window of positions given oldest
/// first ([`ls_end_weight`]).
fn ls_end_value(window: impl ExactSizeIterator<Item = Vector2<f64>>) -> Vector2<f64> {
    let n = window.len();
    window
        .enumerate()
        .fold(Vector2::zeros(), |s, (i, q)| s + q * ls_end_weight(i, n))
}

/// Per-sample log densities ln N(z_l | mean, cov) for the columns of `data`.
fn log_pdf_columns(
    mean: &DVector<f64>,
    cov: &DMatrix<f64>,
    data: &DMatrix<f64>,
    out: &mut [f64],
) -> Result<(), GaussError> {
    let (l, log_det) = chol(cov)?;
    let j = mean.len() as f64;
    let mut dev = data.clone();
    for mut c in dev.column_iter_mut() {
        c -= mean;
    }
    l.solve_lower_triangular_mut(&mut dev);
    let k = j * (2.0 * std::f64::consts::PI).ln() + log_det;
    for (o, c) in out.iter_mut().zip(dev.column_iter()) {
        *o = -0.5 * (k + c.norm_squared());
    }
    Ok(())
}

/// Squared Mahalanobis distances of the columns of `data`.
fn mahalanobis2_columns(
    mean: &DVector<f64>,
    cov: &DMatrix<f64>,
    data: &DMatrix<f64>,
) -> Result<Vec<f64>, GaussError> {
    let (l, _) = chol(cov)?;
    let mut dev = data.clone();
    for mut c in dev.column_iter_mut() {
        c -= mean;
    }
    l.solve_lower_triangular_mut(&mut dev);
    Ok(dev.column_iter().map(|c| c.norm_squared()).collect())
}

fn chol(cov: &DMatrix<f64>) -> Result<(DMatrix<f64>, f64), GaussError> {
    if cov.iter().any(|v| !v.is_finite()) {
        return Err(GaussError::NonFinite);
    }
    let sym = (cov + cov.transpose()) * 0.5;
    let n = sym.nrows();
    let c = sym.clone().cholesky().ok_or(GaussError::NotSpd {
        ridge: 0.0,
        min_diag: (0..n).map(|i| sym[(i, i)]).fold(f64::INFINITY, f64::min),
    })?;
    let l = c.l();
    let log_det = 2.0 * (0..n).map(|i| l[(i, i)].ln()).sum::<f64>();
    Ok((l, log_det))
}

/// Builds the joint samples of one uniformly sampled run of positions: one
/// column `[x_{t-1}, ..., x_{t-d+1}, x_t]` per t with d positions available
/// (absolute frame), or `[v_{t-1}, ..., v_{t-d+1}, v_t]` per t with d + 1
/// (velocity frame, `v_s = x_s - x_{s-1}`).
pub fn joint_samples(points: &[[f64; 2]], d: usize, frame: GmrFrame, out: &mut Vec<f64>) -> usize {
    // The first t with the history a forecast needs.
    let first = frame.history_positions(d);
    if points.len() <= first {
        return 0;
    }
    let value = |t: usize| -> [f64; 2] {
        match frame {
            GmrFrame::Absolute => points[t],
            GmrFrame::Velocity => [
                points[t][0] - points[t - 1][0],
                points[t][1] - points[t - 1][1],
            ],
        }
    };
    let mut n = 0;
    for t in first..points.len() {
        for k in 1..d {
            out.extend_from_slice(&value(t - k));
        }
        out.extend_from_slice(&value(t));
        n += 1;
    }
    n
}

/// Batch-EM settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmParams {
    /// Ridge added to every covariance, m^2.
    pub ridge: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// Stop when the mean log-likelihood improves by less than this.
    pub tol: f64,
}

/// Online-update settings (Alg. 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OnlineParams {
    /// Forgetting exponent beta.
    pub beta: f64,
    /// Upper significance probability alpha.
    pub alpha: f64,
    /// Weight of a new unit.
    pub pi_ini: f64,
    /// Standard deviation of a new unit per coordinate, m.
    pub sigma_ini: f64,
    /// Ridge, m^2.
    pub ridge: f64,
    /// Unit deletion of Alg. 2 (a unit no sample of the batch comes near is removed).
    pub deletion: bool,
}

/// What one online update did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OnlineStats {
    /// eta(k) applied.
    pub eta: f64,
    /// Units added.
    pub added: usize,
    /// Units deleted.
    pub deleted: usize,
    /// Components after the update.
    pub components: usize,
    /// Mean log-likelihood of the batch before the update.
    pub mean_log_likelihood: f64,
}

impl Gmr {
    /// Joint dimension 2d.
    pub fn dim(&self) -> usize {
        2 * self.d
    }

    fn check_data(&self, data: &DMatrix<f64>) -> Result<(), GmrError> {
        if data.nrows() != self.dim() {
            return Err(GmrError::Shape {
                what: format!(
                    "samples have {} rows, the model {}",
                    data.nrows(),
                    self.dim()
                ),
            });
        }
        if let Some(i) = data
            .column_iter()
            .position(|c| c.iter().any(|v| !v.is_finite()))
        {
            return Err(GmrError::NonFinite { index: i });
        }
        Ok(())
    }

    /// Mean log-likelihood of the columns of `data`.
    pub fn mean_log_likelihood(&self, data: &DMatrix<f64>) -> Result<f64, GmrError> {
        self.check_data(data)?;
        let n = data.ncols();
        let m = self.components.len();
        let mut lp = vec![0.0; n * m];
        self.log_joint(data, &mut lp)?;
        let mut total = 0.0;
        for l in 0..n {
            total += log_sum_exp(&lp[l * m..(l + 1) * m]);
        }
        Ok(total / n.max(1) as f64)
    }

    /// ln(pi_m N(z_l | m)) into `out[l * M + m]`.
    pub(crate) fn log_joint(&self, data: &DMatrix<f64>, out: &mut [f64]) -> Result<(), GmrError> {
        let (n, m, j) = (data.ncols(), self.components.len(), self.dim());
        let mut col = vec![0.0; n];
        for (k, c) in self.components.iter().enumerate() {
            log_pdf_columns(&c.mean_v(), &c.cov_m(j), data, &mut col)
                .map_err(|source| GmrError::Gauss { index: k, source })?;
            let lpi = c.pi.ln();
            for l in 0..n {
                out[l * m + k] = lpi + col[l];
            }
        }
        Ok(())
    }

    /// k-means++ seeding and a few Lloyd iterations: the initial mixture of the
    /// first trial (documented in docs/model.md: the paper does not say how the
    /// first model is made). Deterministic for a seed.
    pub fn init_kmeans(
        d: usize,
        data: &DMatrix<f64>,
        m: usize,
        seed: u64,
        ridge: f64,
    ) -> Result<Self, GmrError> {
        let g = Gmr {
            d,
            frame: GmrFrame::Absolute,
            smoothing: 1,
            smoothing_residual_m2: 0.0,
            components: Vec::new(),
        };
        g.check_data(data)?;
        let n = data.ncols();
        if n < 2 * m.max(1) {
            return Err(GmrError::TooFewSamples {
                need: 2 * m.max(1),
                got: n,
                what: "the initial mixture",
            });
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut centres: Vec<DVector<f64>> = vec![data.column(rng.gen_range(0..n)).into_owned()];
        let mut dist: Vec<f64> = data
            .column_iter()
            .map(|c| (c - &centres[0]).norm_squared())
            .collect();
        while centres.len() < m {
            let total: f64 = dist.iter().sum();
            let pick = if total > 0.0 {
                let mut u = rng.gen::<f64>() * total;
                let mut idx = n - 1;
                for (i, w) in dist.iter().enumerate() {
                    if u < *w {
                        idx = i;
                        break;
                    }
                    u -= w;
                }
                idx
            } else {
                rng.gen_range(0..n)
            };
            let c = data.column(pick).into_owned();
            for (dv, col) in dist.iter_mut().zip(data.column_iter()) {
                *dv = dv.min((col - &c).norm_squared());
            }
            centres.push(c);
        }
        let mut assign = vec![0usize; n];
        for _ in 0..10 {
            for (a, col) in assign.iter_mut().zip(data.column_iter()) {
                *a = (0..m)
                    .min_by(|&x, &y| {
                        (col - &centres[x])
                            .norm_squared()
                            .total_cmp(&(col - &centres[y]).norm_squared())
                    })
                    .unwrap_or(0);
            }
            for (k, c) in centres.iter_mut().enumerate() {
                let idx: Vec<usize> = (0..n).filter(|&i| assign[i] == k).collect();
                if !idx.is_empty() {
                    let mut s = DVector::zeros(data.nrows());
                    for &i in &idx {
                        s += data.column(i);
                    }
                    *c = s / idx.len() as f64;
                }
            }
        }
        let j = data.nrows();
        let mut comps = Vec::with_capacity(m);
        for (k, c) in centres.iter().enumerate() {
            let idx: Vec<usize> = (0..n).filter(|&i| assign[i] == k).collect();
            let mut cov = DMatrix::identity(j, j) * ridge;
            for &i in &idx {
                let dv = data.column(i) - c;
                cov += &dv * dv.transpose() / idx.len().max(1) as f64;
            }
            comps.push(Component::from_parts(
                (idx.len().max(1)) as f64 / n as f64,
                c,
                &cov,
            ));
        }
        let total: f64 = comps.iter().map(|c| c.pi).sum();
        comps.iter_mut().for_each(|c| c.pi /= total);
        Ok(Gmr {
            d,
            frame: GmrFrame::Absolute,
            smoothing: 1,
            smoothing_residual_m2: 0.0,
            components: comps,
        })
    }

    /// Batch EM from the current components; returns the mean log-likelihood
    /// before each iteration (never decreasing, up to round-off).
    pub fn batch_em(&mut self, data: &DMatrix<f64>, p: &EmParams) -> Result<Vec<f64>, GmrError> {
        self.check_data(data)?;
        let (n, j) = (data.ncols(), self.dim());
        let mut trace = Vec::new();
        for _ in 0..p.max_iter {
            let m = self.components.len();
            let mut r = vec![0.0; n * m];
            self.log_joint(data, &mut r)?;
            let mut ll = 0.0;
            for l in 0..n {
                ll += responsibilities(&mut r[l * m..(l + 1) * m]);
            }
            trace.push(ll / n as f64);
            let mut next = Vec::with_capacity(m);
            for k in 0..m {
                let s: f64 = (0..n).map(|l| r[l * m + k]).sum();
                if s < 1e-9 {
                    next.push(self.components[k].clone());
                    continue;
                }
                let w = DVector::from_iterator(n, (0..n).map(|l| r[l * m + k]));
                let mean = data * &w / s;
                let mut dev = data.clone();
                for (mut c, wl) in dev.column_iter_mut().zip(w.iter()) {
                    c -= &mean;
                    c *= wl.sqrt();
                }
                let mut cov = &dev * dev.transpose() / s;
                for i in 0..j {
                    cov[(i, i)] += p.ridge;
                }
                next.push(Component::from_parts(s / n as f64, &mean, &cov));
            }
            self.components = next;
            if trace.len() >= 2 && trace[trace.len() - 1] - trace[trace.len() - 2] < p.tol {
                break;
            }
        }
        Ok(trace)
    }

    /// Alg. 2: unit addition, E-step, unit deletion, M-step, and the
    /// forgetting-factor blend eta(k) = (k+2)^-beta (with the errata of
    /// docs/model.md, readings 1-3). `k` counts the updates before this one.
    pub fn online_update(
        &mut self,
        data: &DMatrix<f64>,
        k: u64,
        p: &OnlineParams,
    ) -> Result<OnlineStats, GmrError> {
        self.check_data(data)?;
        let (n, j) = (data.ncols(), self.dim());
        let a_th =
            chi2_threshold(j, p.alpha).map_err(|source| GmrError::Gauss { index: 0, source })?;
        let eta = ((k + 2) as f64).powf(-p.beta);
        let before = if n > 0 {
            self.mean_log_likelihood(data)?
        } else {
            f64::NAN
        };
        if n == 0 {
            return Ok(OnlineStats {
                eta,
                added: 0,
                deleted: 0,
                components: self.components.len(),
                mean_log_likelihood: before,
            });
        }
        // 1) Unit addition, sample by sample (a new unit counts for later samples).
        let sigma_ini = DMatrix::identity(j, j) * (p.sigma_ini * p.sigma_ini);
        let mut factors: Vec<(DVector<f64>, DMatrix<f64>)> =
            Vec::with_capacity(self.components.len());
        for (idx, c) in self.components.iter().enumerate() {
            let (l, _) =
                chol(&c.cov_m(j)).map_err(|source| GmrError::Gauss { index: idx, source })?;
            factors.push((c.mean_v(), l));
        }
        let mut added = 0;
        let born_from = self.components.len();
        for col in data.column_iter() {
            let min_d2 = factors
                .iter()
                .map(|(mu, l)| {
                    let mut dv = col - mu;
                    l.solve_lower_triangular_mut(&mut dv);
                    dv.norm_squared()
                })
                .fold(f64::INFINITY, f64::min);
            if min_d2 > a_th {
                let mean = col.into_owned();
                self.components
                    .push(Component::from_parts(p.pi_ini, &mean, &sigma_ini));
                factors.push((mean, DMatrix::identity(j, j) * p.sigma_ini));
                added += 1;
            }
        }
        let total: f64 = self.components.iter().map(|c| c.pi).sum();
        self.components.iter_mut().for_each(|c| c.pi /= total);
        // 2) E-step over all units.
        let m = self.components.len();
        let mut r = vec![0.0; n * m];
        self.log_joint(data, &mut r)?;
        for l in 0..n {
            responsibilities(&mut r[l * m..(l + 1) * m]);
        }
        // 3) Deletion and M-step with the forgetting blend.
        let mut next: Vec<Component> = Vec::with_capacity(m);
        let mut deleted = 0;
        for kk in 0..m {
            let c = &self.components[kk];
            let d2 = mahalanobis2_columns(&c.mean_v(), &c.cov_m(j), data)
                .map_err(|source| GmrError::Gauss { index: kk, source })?;
            let p_del = d2.iter().copied().fold(f64::INFINITY, f64::min);
            let remaining_after = m - deleted - 1;
            if p.deletion && p_del > a_th && (next.len() + remaining_after) >= 1 {
                deleted += 1;
                continue;
            }
            let s: f64 = (0..n).map(|l| r[l * m + kk]).sum();
            if s < 1e-9 {
                next.push(c.clone());
                continue;
            }
            let w = DVector::from_iterator(n, (0..n).map(|l| r[l * m + kk]));
            let mu_est = data * &w / s;
            let mut dev = data.clone();
            for (mut col, wl) in dev.column_iter_mut().zip(w.iter()) {
                col -= &mu_est;
                col *= wl.sqrt();
            }
            let sigma_est = &dev * dev.transpose() / s;
            // A unit born in this batch has no past to keep: it takes its batch
            // estimate (eta = 1). Blending it with the isotropic Sigma_ini would
            // leave it without the history-current correlation the regression needs.
            let eta_k = if kk >= born_from { 1.0 } else { eta };
            let mu = c.mean_v() * (1.0 - eta_k) + &mu_est * eta_k;
            let mut sigma = c.cov_m(j) * (1.0 - eta_k) + sigma_est * eta_k;
            for i in 0..j {
                sigma[(i, i)] += p.ridge * eta_k;
            }
            let pi = c.pi * (1.0 - eta) + (s / n as f64) * eta;
            next.push(Component::from_parts(pi, &mu, &sigma));
        }
        let total: f64 = next.iter().map(|c| c.pi).sum();
        next.iter_mut().for_each(|c| c.pi /= total);
        for (idx, c) in next.iter().enumerate() {
            chol(&c.cov_m(j)).map_err(|source| GmrError::Gauss { index: idx, source })?;
        }
        self.components = next;
        Ok(OnlineStats {
            eta,
            added,
            deleted,
            components: self.components.len(),
            mean_log_likelihood: before,
        })
    }

    /// Reference conditional E[x_c | x_h], V[x_c | x_h] (eq. 7-11) with heap
    /// matrices and explicit inverses; for tests against the compiled form.
    pub fn conditional_reference(
        &self,
        hist: &[f64],
    ) -> Result<(Vector2<f64>, Matrix2<f64>), GmrError> {
        let (j, hd) = (self.dim(), self.dim() - 2);
        if hist.len() != hd {
            return Err(GmrError::Shape {
                what: format!("history has {} values, need {hd}", hist.len()),
            });
        }
        let xh = DVector::from_column_slice(hist);
        let mut logw = Vec::new();
        let mut mus = Vec::new();
        let mut covs = Vec::new();
        for (idx, c) in self.components.iter().enumerate() {
            let mu = c.mean_v();
            let s = c.cov_m(j);
            let shh = s.view((0, 0), (hd, hd)).into_owned();
            let sch = s.view((hd, 0), (2, hd)).into_owned();
            let scc = s.view((hd, hd), (2, 2)).into_owned();
            let inv = shh.clone().try_inverse().ok_or(GmrError::Gauss {
                index: idx,
                source: GaussError::NotSpd {
                    ridge: 0.0,
                    min_diag: 0.0,
                },
            })?;
            let muh = mu.rows(0, hd).into_owned();
            let muc = mu.rows(hd, 2).into_owned();
            let dv = &xh - &muh;
            let m2 = (dv.transpose() * &inv * &dv)[0];
            let logdet = shh.determinant().ln();
            logw.push(
                c.pi.ln() - 0.5 * (hd as f64 * (2.0 * std::f64::consts::PI).ln() + logdet + m2),
            );
            mus.push(&muc + &sch * &inv * &dv);
            covs.push(&scc - &sch * &inv * sch.transpose());
        }
        responsibilities(&mut logw);
        let mut mean = Vector2::zeros();
        for (w, m) in logw.iter().zip(&mus) {
            mean += Vector2::new(m[0], m[1]) * *w;
        }
        let mut cov = Matrix2::zeros();
        for ((w, m), s) in logw.iter().zip(&mus).zip(&covs) {
            let dm = Vector2::new(m[0], m[1]) - mean;
            cov += (Matrix2::new(s[(0, 0)], s[(0, 1)], s[(1, 0)], s[(1, 1)]) + dm * dm.transpose())
                * *w;
        }
        Ok((mean, cov))
    }

    /// Checks that d is a supported autoregression order (2..=6) and the
    /// input smoothing window is in range: all a model without units (the
    /// untrained snapshot) has to check.
    pub fn validate_order(&self) -> Result<(), GmrError> {
        if !(2..=6).contains(&self.d) {
            return Err(GmrError::UnsupportedOrder { d: self.d });
        }
        if !(self.smoothing_residual_m2.is_finite() && self.smoothing_residual_m2 >= 0.0) {
            return Err(GmrError::Shape {
                what: format!(
                    "smoothing residual {} m^2 is not a finite variance",
                    self.smoothing_residual_m2
                ),
            });
        }
        if !(1..=MAX_SMOOTHING).contains(&self.smoothing) {
            return Err(GmrError::Shape {
                what: format!(
                    "input smoothing window {} is outside 1..={MAX_SMOOTHING} samples",
                    self.smoothing
                ),
            });
        }
        Ok(())
    }

    /// Checks a model read from a file before it is used: a supported d, at
    /// least one component, sizes that fit d (mean 2d, covariance (2d)^2),
    /// finite non-negative weights with a positive sum, finite means, and
    /// symmetric positive-definite covariances.
    pub fn validate(&self) -> Result<(), GmrError> {
        self.validate_order()?;
        if self.components.is_empty() {
            return Err(GmrError::Shape {
                what: "the model has no components".into(),
            });
        }
        let j = 2 * self.d;
        let mut sum = 0.0;
        for (index, c) in self.components.iter().enumerate() {
            if c.mean.len() != j || c.cov.len() != j * j {
                return Err(GmrError::Shape {
                    what: format!(
                        "component {index}: mean has {} values and covariance {}, expected {j} and {} for d = {}",
                        c.mean.len(),
                        c.cov.len(),
                        j * j,
                        self.d
                    ),
                });
            }
            if !(c.pi.is_finite() && c.pi >= 0.0) {
                return Err(GmrError::Shape {
                    what: format!(
                        "component {index}: weight {} is not a finite non-negative number",
                        c.pi
                    ),
                });
            }
            if c.mean.iter().any(|v| !v.is_finite()) {
                return Err(GmrError::Gauss {
                    index,
                    source: GaussError::NonFinite,
                });
            }
            let cov = c.cov_m(j);
            let asym = (&cov - cov.transpose()).abs().max();
            let scale = cov.abs().max().max(1e-300);
            if asym > 1e-9 * scale {
                return Err(GmrError::Shape {
                    what: format!("component {index}: covariance is not symmetric"),
                });
            }
            chol(&cov).map_err(|source| GmrError::Gauss { index, source })?;
            sum += c.pi;
        }
        if !(sum > 0.0 && sum.is_finite()) {
            return Err(GmrError::Shape {
                what: format!("weights sum to {sum}"),
            });
        }
        Ok(())
    }

    /// Precomputes the regression of every component (see the module header).
    pub fn compile(&self, ridge: f64) -> Result<Compiled, GmrError> {
        Ok(match self.d {
            2 => Compiled::D2(CompiledH::new(self, ridge)?),
            3 => Compiled::D3(CompiledH::new(self, ridge)?),
            4 => Compiled::D4(CompiledH::new(self, ridge)?),
            5 => Compiled::D5(CompiledH::new(self, ridge)?),
            6 => Compiled::D6(CompiledH::new(self, ridge)?),
            d => return Err(GmrError::UnsupportedOrder { d }),
        })
    }
}

/// One predicted position: a 2-D Gaussian (eq. 13).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Step {
    /// Mean, m.
    pub mean: Vector2<f64>,
    /// Covariance, m^2.
    pub cov: Matrix2<f64>,
}

/// How the rollout treats uncertainty (module header).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RolloutMode {
    /// Alg. 1 as printed: mean fed back, one-step covariances.
    Paper,
    /// Covariance propagated through the components' local linear maps.
    #[default]
    MomentMatching,
}

#[derive(Debug, Clone, PartialEq)]
struct Reg<const H: usize> {
    log_pi: f64,
    hist: Gaussian<H>,
    a: SMatrix<f64, 2, H>,
    b: Vector2<f64>,
    cov: Matrix2<f64>,
}

/// The compiled regressions for a history of H = 2(d-1) values.
#[derive(Debug, Clone, PartialEq)]
pub struct CompiledH<const H: usize> {
    frame: GmrFrame,
    /// Input smoothing window ([`Gmr::smoothing`]).
    smoothing: usize,
    /// Added to every predicted step's covariance diagonal
    /// ([`Gmr::smoothing_residual_m2`]).
    residual: f64,
    regs: Vec<Reg<H>>,
    /// Scratch for responsibilities (sized once).
    w: Vec<f64>,
    /// Scratch for the components' conditional means (sized once).
    means: Vec<Vector2<f64>>,
}

impl<const H: usize> CompiledH<H> {
    fn new(g: &Gmr, ridge: f64) -> Result<Self, GmrError> {
        let j = g.dim();
        if H + 2 != j {
            return Err(GmrError::Shape {
                what: format!("history dimension {H} for d = {}", g.d),
            });
        }
        let mut regs = Vec::with_capacity(g.components.len());
        for (idx, c) in g.components.iter().enumerate() {
            let s = c.cov_m(j);
            let mu = c.mean_v();
            let shh = SMatrix::<f64, H, H>::from_fn(|r, q| s[(r, q)]);
            let sch = SMatrix::<f64, 2, H>::from_fn(|r, q| s[(H + r, q)]);
            let scc = Matrix2::new(s[(H, H)], s[(H, H + 1)], s[(H + 1, H)], s[(H + 1, H + 1)]);
            let muh = SVector::<f64, H>::from_fn(|r, _| mu[r]);
            let muc = Vector2::new(mu[H], mu[H + 1]);
            let hist = Gaussian::new(muh, shh, ridge)
                .map_err(|source| GmrError::Gauss { index: idx, source })?;
            let ch = hist.cov().cholesky().ok_or(GmrError::Gauss {
                index: idx,
                source: GaussError::NotSpd {
                    ridge,
                    min_diag: 0.0,
                },
            })?;
            // A = S_ch S_hh^-1  <=>  S_hh A^T = S_hc.
            let a = ch.solve(&sch.transpose()).transpose();
            let mut cov = scc - a * sch.transpose();
            cov = (cov + cov.transpose()) * 0.5;
            for i in 0..2 {
                cov[(i, i)] = cov[(i, i)].max(0.0) + ridge;
            }
            regs.push(Reg {
                log_pi: c.pi.ln(),
                hist,
                a,
                b: muc - a * muh,
                cov,
            });
        }
        let w = vec![0.0; regs.len()];
        let means = vec![Vector2::zeros(); regs.len()];
        Ok(Self {
            means,
            frame: g.frame,
            smoothing: g.smoothing.max(1),
            residual: if g.smoothing > 1 {
                g.smoothing_residual_m2
            } else {
                0.0
            },
            regs,
            w,
        })
    }

    /// Eq. 7-11 at history `h`, with the history covariance `p` propagated
    /// (zero for the paper's rule); returns the step, the cross-covariance
    /// `sum w A p` and the weighted map `sum w A` (both zero without `p`;
    /// the map only with `with_map`: the velocity frame's rollout needs it,
    /// the absolute frame's does not).
    fn step(
        &mut self,
        h: &SVector<f64, H>,
        p: Option<&SMatrix<f64, H, H>>,
        with_map: bool,
    ) -> (Step, SMatrix<f64, 2, H>, SMatrix<f64, 2, H>) {
        for (w, r) in self.w.iter_mut().zip(&self.regs) {
            *w = r.log_pi + r.hist.log_pdf(h);
        }
        responsibilities(&mut self.w);
        // Each component's conditional mean, kept for the covariance below
        // (the same values, computed once). A component without a share
        // (exactly 0: far below the best, see `responsibilities`) adds a
        // zero to the mean and is skipped: the sum is the same to the bit.
        let mut mean = Vector2::zeros();
        for ((w, r), m) in self.w.iter().zip(&self.regs).zip(self.means.iter_mut()) {
            if *w == 0.0 {
                continue;
            }
            *m = r.a * h + r.b;
            mean += *m * *w;
        }
        let mut cov = Matrix2::zeros();
        let mut cross = SMatrix::<f64, 2, H>::zeros();
        // sum w A, the step's linear map (with `p` only).
        let mut abar = SMatrix::<f64, 2, H>::zeros();
        for ((w, r), m) in self.w.iter().zip(&self.regs).zip(&self.means) {
            if *w < 1e-12 {
                continue;
            }
            let dm = m - mean;
            let mut c = r.cov + dm * dm.transpose();
            if let Some(p) = p {
                let ap = r.a * p;
                c += ap * r.a.transpose();
                cross += ap * *w;
                if with_map {
                    abar += r.a * *w;
                }
            }
            cov += c * *w;
        }
        (
            Step {
                mean,
                cov: (cov + cov.transpose()) * 0.5,
            },
            cross,
            abar,
        )
    }

    fn rollout(&mut self, recent: &[Vector2<f64>], mode: RolloutMode, out: &mut [Step]) {
        let n = self.frame.history_positions(H / 2 + 1);
        let w = self.smoothing;
        // The smoothed history (most recent first): at most 6 positions
        // (d <= 6), each from the w raw ones ending at it.
        let mut smoothed = [Vector2::zeros(); 6];
        let recent = if w > 1 {
            for (j, s) in smoothed[..n].iter_mut().enumerate() {
                // recent[j + w - 1] is the oldest of the window.
                *s = ls_end_value(recent[j..j + w].iter().rev().copied());
            }
            &smoothed[..n]
        } else {
            recent
        };
        match self.frame {
            GmrFrame::Absolute => self.rollout_absolute(recent, mode, out),
            GmrFrame::Velocity => self.rollout_velocity(recent, mode, out),
        }
        if self.residual > 0.0 {
            for o in out.iter_mut() {
                o.cov[(0, 0)] += self.residual;
                o.cov[(1, 1)] += self.residual;
            }
        }
    }

    /// The history covariance after feeding back a step: the new value
    /// (covariance `c`, cross-covariance `cross` with the old history) first,
    /// the old history shifted by one value.
    fn shift_cov(
        p: &SMatrix<f64, H, H>,
        c: &Matrix2<f64>,
        cross: &SMatrix<f64, 2, H>,
    ) -> SMatrix<f64, H, H> {
        SMatrix::<f64, H, H>::from_fn(|r, q| match (r < 2, q < 2) {
            (true, true) => c[(r, q)],
            (true, false) => cross[(r, q - 2)],
            (false, true) => cross[(q, r - 2)],
            (false, false) => p[(r - 2, q - 2)],
        })
    }

    /// Shifts the history mean: `v` first.
    fn shift_mean(h: &SVector<f64, H>, v: &Vector2<f64>) -> SVector<f64, H> {
        SVector::<f64, H>::from_fn(|r, _| if r < 2 { v[r] } else { h[r - 2] })
    }

    fn rollout_absolute(&mut self, recent: &[Vector2<f64>], mode: RolloutMode, out: &mut [Step]) {
        let mut h = SVector::<f64, H>::from_fn(|r, _| recent[r / 2][r % 2]);
        let mut p = SMatrix::<f64, H, H>::zeros();
        for o in out.iter_mut() {
            let (s, cross, _) = match mode {
                RolloutMode::Paper => self.step(&h, None, false),
                RolloutMode::MomentMatching => self.step(&h, Some(&p), false),
            };
            *o = s;
            h = Self::shift_mean(&h, &s.mean);
            if mode == RolloutMode::MomentMatching {
                p = Self::shift_cov(&p, &s.cov, &cross);
            }
        }
    }

    /// The velocity frame: the state is the newest position `x` and the
    /// history of displacements `h`; each step predicts the displacement `v`
    /// and `x <- x + v`. With moment matching the joint covariance of
    /// `(x, h)` is carried as the blocks `P_xx`, `P_xh`, `P_hh`;
    /// `Cov(v, x) = Abar P_xh^T` with `Abar = sum w A` (the responsibilities at
    /// the history mean, as for `Cov(v, h) = sum w A P_hh`).
    fn rollout_velocity(&mut self, recent: &[Vector2<f64>], mode: RolloutMode, out: &mut [Step]) {
        let mut x = recent[0];
        let mut h =
            SVector::<f64, H>::from_fn(|r, _| recent[r / 2][r % 2] - recent[r / 2 + 1][r % 2]);
        let mut pxx = Matrix2::zeros();
        let mut pxh = SMatrix::<f64, 2, H>::zeros();
        let mut phh = SMatrix::<f64, H, H>::zeros();
        for o in out.iter_mut() {
            match mode {
                RolloutMode::Paper => {
                    let (s, _, _) = self.step(&h, None, false);
                    x += s.mean;
                    h = Self::shift_mean(&h, &s.mean);
                    *o = Step {
                        mean: x,
                        cov: s.cov,
                    };
                }
                RolloutMode::MomentMatching => {
                    let (s, cvh, abar) = self.step(&h, Some(&phh), true);
                    // Cov(x, v) = P_xh Abar^T.
                    let cxv = pxh * abar.transpose();
                    x += s.mean;
                    let nxx = pxx + s.cov + cxv + cxv.transpose();
                    let nxx = (nxx + nxx.transpose()) * 0.5;
                    // Cov(x', [v, h_old]) = [Cov(x, v) + Cov(v, v), P_xh + Cov(v, h)].
                    let xv = cxv + s.cov;
                    let xh = pxh + cvh;
                    pxh = SMatrix::<f64, 2, H>::from_fn(|r, q| {
                        if q < 2 {
                            xv[(r, q)]
                        } else {
                            xh[(r, q - 2)]
                        }
                    });
                    phh = Self::shift_cov(&phh, &s.cov, &cvh);
                    h = Self::shift_mean(&h, &s.mean);
                    pxx = nxx;
                    *o = Step { mean: x, cov: nxx };
                }
            }
        }
    }
}

/// A compiled GMR for d in 2..=6.
#[derive(Debug, Clone, PartialEq)]
pub enum Compiled {
    /// d = 2.
    D2(CompiledH<2>),
    /// d = 3.
    D3(CompiledH<4>),
    /// d = 4.
    D4(CompiledH<6>),
    /// d = 5.
    D5(CompiledH<8>),
    /// d = 6.
    D6(CompiledH<10>),
}

macro_rules! dispatch {
    ($self:ident, $c:ident => $e:expr) => {
        match $self {
            Compiled::D2($c) => $e,
            Compiled::D3($c) => $e,
            Compiled::D4($c) => $e,
            Compiled::D5($c) => $e,
            Compiled::D6($c) => $e,
        }
    };
}

impl Compiled {
    /// Positions of history the model needs (d - 1, or d in the velocity
    /// frame; plus `smoothing - 1` with input smoothing).
    pub fn history_len(&self) -> usize {
        // H = 2(d-1) history values.
        dispatch!(self, c => c.regs.first().map_or(0, |r| {
            c.frame.history_positions(r.a.ncols() / 2 + 1) + c.smoothing - 1
        }))
    }

    /// One-step conditional (eq. 7-11) from `recent` (most recent first, d-1 positions).
    pub fn conditional(&mut self, recent: &[Vector2<f64>]) -> Step {
        let mut out = [Step::default()];
        self.rollout(recent, RolloutMode::Paper, &mut out);
        out[0]
    }

    /// Alg. 1: predicts `out.len()` steps ahead from `recent` (most recent
    /// first, at least [`Compiled::history_len`] positions). Allocates nothing.
    pub fn rollout(&mut self, recent: &[Vector2<f64>], mode: RolloutMode, out: &mut [Step]) {
        dispatch!(self, c => c.rollout(recent, mode, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random SPD joint mixture for d = 3 (6-D).
    fn mixture(seed: u64, m: usize, d: usize) -> Gmr {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let j = 2 * d;
        let comps = (0..m)
            .map(|_| {
                let a = DMatrix::from_fn(j, j, |_, _| rng.gen_range(-0.5..0.5));
                let cov = &a * a.transpose() + DMatrix::identity(j, j) * 0.05;
                let mean = DVector::from_fn(j, |_, _| rng.gen_range(-1.0..1.0));
                Component::from_parts(rng.gen_range(0.2..1.0), &mean, &cov)
            })
            .collect::<Vec<_>>();
        let total: f64 = comps.iter().map(|c| c.pi).sum();
        Gmr {
            d,
            frame: GmrFrame::Absolute,
            smoothing: 1,
            smoothing_residual_m2: 0.0,
            components: comps
                .into_iter()
                .map(|mut c| {
                    c.pi /= total;
                    c
                })
                .collect(),
        }
    }

    #[test]
    fn compiled_conditional_matches_the_reference() {
        for d in 2..=6 {
            let g = mixture(d as u64, 5, d);
            let mut c = g.compile(0.0).expect("compile");
            assert_eq!(c.history_len(), d - 1);
            let recent: Vec<Vector2<f64>> = (0..d - 1)
                .map(|i| Vector2::new(0.1 * i as f64, -0.2))
                .collect();
            let flat: Vec<f64> = recent.iter().flat_map(|v| [v.x, v.y]).collect();
            let (mr, cr) = g.conditional_reference(&flat).expect("reference");
            let s = c.conditional(&recent);
            assert!((s.mean - mr).norm() < 1e-9, "d={d}: {} vs {}", s.mean, mr);
            assert!((s.cov - cr).norm() < 1e-9, "d={d}: {} vs {}", s.cov, cr);
        }
    }

    fn velocity(mut g: Gmr) -> Gmr {
        g.frame = GmrFrame::Velocity;
        g
    }

    #[test]
    fn least_squares_end_weights_by_hand_and_against_a_fitted_line() {
        // n = 3 by hand: c = 1/3 + (i - 1)/2, i.e. -1/6, 1/3, 5/6.
        let c: Vec<f64> = (0..3).map(|i| ls_end_weight(i, 3)).collect();
        for (got, want) in c.iter().zip([-1.0 / 6.0, 1.0 / 3.0, 5.0 / 6.0]) {
            assert!((got - want).abs() < 1e-15, "{c:?}");
        }
        // n = 1 is the position, n = 2 the newest of the two.
        assert_eq!(ls_end_weight(0, 1), 1.0);
        assert!(ls_end_weight(0, 2).abs() < 1e-15 && (ls_end_weight(1, 2) - 1.0).abs() < 1e-15);
        // Against an explicit least-squares fit (normal equations) on
        // random runs of every window length up to the largest.
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for n in 2..=MAX_SMOOTHING {
            let y: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let a = DMatrix::from_fn(n, 2, |r, q| if q == 0 { 1.0 } else { r as f64 });
            let coef = (a.transpose() * &a)
                .cholesky()
                .expect("SPD")
                .solve(&(a.transpose() * DVector::from_vec(y.clone())));
            let fitted = coef[0] + coef[1] * (n - 1) as f64;
            let ours: f64 = y
                .iter()
                .enumerate()
                .map(|(i, v)| ls_end_weight(i, n) * v)
                .sum();
            assert!((fitted - ours).abs() < 1e-9, "n = {n}: {fitted} vs {ours}");
            let sum: f64 = (0..n).map(|i| ls_end_weight(i, n)).sum();
            assert!((sum - 1.0).abs() < 1e-12, "n = {n}");
        }
    }

    #[test]
    fn smoothing_keeps_a_line_and_drops_the_first_partial_windows() {
        let line: Vec<[f64; 2]> = (0..20)
            .map(|t| [0.3 + 0.04 * t as f64, -0.02 * t as f64])
            .collect();
        let mut out = Vec::new();
        smooth_causal(&line, 7, &mut out);
        assert_eq!(out.len(), 20 - 6);
        for (o, p) in out.iter().zip(&line[6..]) {
            assert!((o[0] - p[0]).abs() < 1e-12 && (o[1] - p[1]).abs() < 1e-12);
        }
        out.clear();
        smooth_causal(&line[..5], 7, &mut out);
        assert!(out.is_empty());
        smooth_causal(&line[..5], 1, &mut out);
        assert_eq!(out, line[..5].to_vec());
        // Noise averages out: a noisy line's smoothed end error is far below
        // the noise (about sqrt(4/w) of it for w large).
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let noisy: Vec<[f64; 2]> = line
            .iter()
            .chain(&line)
            .enumerate()
            .map(|(t, _)| [0.04 * t as f64 + rng.gen_range(-0.01..0.01), 0.0])
            .collect();
        out.clear();
        smooth_causal(&noisy, 30, &mut out);
        let rms = |v: &mut dyn Iterator<Item = f64>| {
            let e: Vec<f64> = v.collect();
            (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
        };
        let raw = rms(&mut noisy
            .iter()
            .enumerate()
            .map(|(t, p)| p[0] - 0.04 * t as f64));
        let smooth = rms(&mut out
            .iter()
            .enumerate()
            .map(|(k, p)| p[0] - 0.04 * (k + 29) as f64));
        assert!(smooth < 0.6 * raw, "{smooth} vs {raw}");
    }

    #[test]
    fn the_smoothing_residual_of_white_noise_is_worked_by_hand() {
        // x = line + n, n white with variance s2 per axis: x_t minus its end
        // value is n_t - sum_i c_i n_i, variance s2 (1 - 2 c_{w-1} + sum c_i^2).
        let w = 12;
        let c_last = ls_end_weight(w - 1, w);
        let sum_c2: f64 = (0..w).map(|i| ls_end_weight(i, w).powi(2)).sum();
        let want_factor = 1.0 - 2.0 * c_last + sum_c2;
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let s = 0.01;
        // Uniform(-a, a) has variance a^2 / 3.
        let a = s * 3f64.sqrt();
        let pts: Vec<[f64; 2]> = (0..40_000)
            .map(|t| {
                [
                    0.04 * t as f64 + rng.gen_range(-a..a),
                    -0.01 * t as f64 + rng.gen_range(-a..a),
                ]
            })
            .collect();
        let mut sm = Vec::new();
        smooth_causal(&pts, w, &mut sm);
        let (r, n) = smoothing_residual(&pts, &sm);
        assert_eq!(n, 40_000 - (w - 1));
        let want = s * s * want_factor;
        assert!((r - want).abs() < 0.03 * want, "{r} vs {want}");
        sm.clear();
        smooth_causal(&pts[..5], w, &mut sm);
        assert_eq!(smoothing_residual(&pts[..5], &sm), (0.0, 0));
        sm.clear();
        smooth_causal(&pts[..50], 1, &mut sm);
        assert_eq!(smoothing_residual(&pts[..50], &sm).0, 0.0);
    }

    #[test]
    fn a_smoothing_model_rolls_out_from_its_smoothed_history() {
        // The compiled rollout smooths the raw history itself: the same as
        // the model without smoothing fed the smoothed positions.
        for frame in [GmrFrame::Absolute, GmrFrame::Velocity] {
            let mut plain = mixture(11, 3, 4);
            plain.frame = frame;
            let mut smooth = plain.clone();
            smooth.smoothing = 9;
            let (mut cp, mut cs) = (
                plain.compile(1e-9).expect("compile"),
                smooth.compile(1e-9).expect("compile"),
            );
            let need = frame.history_positions(4);
            assert_eq!(cs.history_len(), need + 8);
            let mut rng = rand::rngs::StdRng::seed_from_u64(5);
            // Oldest first, then most recent first as rollouts take them.
            let raw: Vec<[f64; 2]> = (0..need + 8)
                .map(|t| {
                    [
                        0.05 * t as f64 + rng.gen_range(-0.02..0.02),
                        rng.gen_range(-0.02..0.02),
                    ]
                })
                .collect();
            let mut sm = Vec::new();
            smooth_causal(&raw, 9, &mut sm);
            assert_eq!(sm.len(), need);
            let recent_raw: Vec<Vector2<f64>> =
                raw.iter().rev().map(|p| Vector2::from(*p)).collect();
            let recent_sm: Vec<Vector2<f64>> = sm.iter().rev().map(|p| Vector2::from(*p)).collect();
            let mut noisy = smooth.clone();
            noisy.smoothing_residual_m2 = 1e-4;
            let mut cn = noisy.compile(1e-9).expect("compile");
            for mode in [RolloutMode::Paper, RolloutMode::MomentMatching] {
                let (mut a, mut b, mut c) = (
                    [Step::default(); 12],
                    [Step::default(); 12],
                    [Step::default(); 12],
                );
                cs.rollout(&recent_raw, mode, &mut a);
                cp.rollout(&recent_sm, mode, &mut b);
                cn.rollout(&recent_raw, mode, &mut c);
                for ((sa, sb), sc) in a.iter().zip(&b).zip(&c) {
                    assert!((sa.mean - sb.mean).norm() < 1e-12, "{frame:?} {mode:?}");
                    assert!((sa.cov - sb.cov).norm() < 1e-12, "{frame:?} {mode:?}");
                    // The residual widens every step and moves no mean.
                    assert!((sc.mean - sa.mean).norm() < 1e-12, "{frame:?} {mode:?}");
                    let d = sc.cov - sa.cov;
                    assert!(
                        (d - Matrix2::identity() * 1e-4).norm() < 1e-12,
                        "{frame:?} {mode:?}"
                    );
                }
            }
        }
        let mut bad = mixture(1, 1, 3);
        bad.smoothing = MAX_SMOOTHING + 1;
        assert!(matches!(bad.validate(), Err(GmrError::Shape { .. })));
        bad.smoothing = 0;
        assert!(bad.validate().is_err());
    }

    /// Displacements of `recent` (most recent first), flattened.
    fn displacements(recent: &[Vector2<f64>]) -> Vec<f64> {
        recent
            .windows(2)
            .flat_map(|w| [w[0].x - w[1].x, w[0].y - w[1].y])
            .collect()
    }

    #[test]
    fn velocity_frame_conditional_is_the_reference_on_displacements() {
        for d in 2..=6 {
            let g = velocity(mixture(20 + d as u64, 5, d));
            let mut c = g.compile(0.0).expect("compile");
            assert_eq!(c.history_len(), d);
            let recent: Vec<Vector2<f64>> = (0..d)
                .map(|i| Vector2::new(3.0 - 0.13 * i as f64, 1.0 + 0.05 * (i * i) as f64))
                .collect();
            let (mr, cr) = g
                .conditional_reference(&displacements(&recent))
                .expect("reference");
            let s = c.conditional(&recent);
            assert!((s.mean - (recent[0] + mr)).norm() < 1e-9, "d={d}");
            assert!((s.cov - cr).norm() < 1e-9, "d={d}");
        }
    }

    #[test]
    fn joint_samples_in_the_velocity_frame_are_displacements() {
        let pts = [[0.0, 0.0], [1.0, 0.5], [3.0, 0.0], [6.0, -1.0]];
        let mut out = Vec::new();
        assert_eq!(joint_samples(&pts, 3, GmrFrame::Velocity, &mut out), 1);
        // [v_{t-1}, v_{t-2}, v_t] at t = 3.
        assert_eq!(out, vec![2.0, -0.5, 1.0, 0.5, 3.0, -1.0]);
        out.clear();
        assert_eq!(joint_samples(&pts, 3, GmrFrame::Absolute, &mut out), 2);
        assert_eq!(&out[..6], &[1.0, 0.5, 0.0, 0.0, 3.0, 0.0]);
        assert_eq!(joint_samples(&pts[..3], 3, GmrFrame::Velocity, &mut out), 0);
    }

    #[test]
    fn velocity_frame_rollout_is_translation_invariant() {
        let g = velocity(mixture(31, 4, 4));
        let mut c = g.compile(1e-9).expect("compile");
        let recent: Vec<Vector2<f64>> = (0..4)
            .map(|i| Vector2::new(0.2 - 0.03 * i as f64, 0.1 + 0.01 * i as f64))
            .collect();
        let off = Vector2::new(17.5, -42.0);
        let moved: Vec<Vector2<f64>> = recent.iter().map(|p| p + off).collect();
        for mode in [RolloutMode::Paper, RolloutMode::MomentMatching] {
            let (mut a, mut b) = ([Step::default(); 25], [Step::default(); 25]);
            c.rollout(&recent, mode, &mut a);
            c.rollout(&moved, mode, &mut b);
            for (sa, sb) in a.iter().zip(&b) {
                assert!((sa.mean + off - sb.mean).norm() < 1e-9, "{mode:?}");
                assert!(
                    (sa.cov - sb.cov).norm() < 1e-9 * sa.cov.norm().max(1.0),
                    "{mode:?}"
                );
            }
        }
        // The absolute frame is not: the same mixture predicts differently.
        let mut abs = mixture(31, 4, 4).compile(1e-9).expect("compile");
        let (sa, sb) = (abs.conditional(&recent[..3]), abs.conditional(&moved[..3]));
        assert!((sa.mean + off - sb.mean).norm() > 1e-3);
    }

    #[test]
    fn velocity_moment_matching_matches_monte_carlo_for_one_component() {
        // One unit: displacements follow a linear-Gaussian autoregression, so
        // moment matching is exact; 40,000 sampled walks check its position
        // covariance (and mean) at several horizons.
        let d = 3;
        let h = 2 * (d - 1);
        let mut g = velocity(mixture(5, 1, d));
        // Scale the joint covariance down so the autoregression is tame.
        for v in g.components[0].cov.iter_mut() {
            *v *= 0.01;
        }
        let mut c = g.compile(0.0).expect("compile");
        let recent = [
            Vector2::new(1.0, 2.0),
            Vector2::new(0.96, 1.99),
            Vector2::new(0.92, 1.97),
        ];
        let mut out = [Step::default(); 12];
        c.rollout(&recent, RolloutMode::MomentMatching, &mut out);
        // Direct sampling of the joint model.
        let j = 2 * d;
        let s = g.components[0].cov_m(j);
        let mu = g.components[0].mean_v();
        let shh = s.view((0, 0), (h, h)).into_owned();
        let sch = s.view((h, 0), (2, h)).into_owned();
        let a = &sch * shh.try_inverse().expect("inv");
        let cond = s.view((h, h), (2, 2)).into_owned() - &a * sch.transpose();
        let l = cond.cholesky().expect("spd").l();
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let n = 40_000;
        let horizons = [0usize, 3, 11];
        let mut sums = vec![(Vector2::zeros(), Matrix2::zeros()); horizons.len()];
        let hist0 = DVector::from_vec(displacements(&recent));
        for _ in 0..n {
            let mut hist = hist0.clone();
            let mut x = recent[0];
            for step in 0..12 {
                let m = mu.rows(h, 2) + &a * (&hist - mu.rows(0, h));
                let e: DVector<f64> =
                    DVector::from_fn(2, |_, _| rng.sample(rand_distr::StandardNormal));
                let v = m + &l * e;
                x += Vector2::new(v[0], v[1]);
                let mut nh = DVector::zeros(h);
                nh[0] = v[0];
                nh[1] = v[1];
                for i in 2..h {
                    nh[i] = hist[i - 2];
                }
                hist = nh;
                if let Some(k) = horizons.iter().position(|&q| q == step) {
                    sums[k].0 += x;
                    sums[k].1 += x * x.transpose();
                }
            }
        }
        for (k, &step) in horizons.iter().enumerate() {
            let mean = sums[k].0 / n as f64;
            let cov = sums[k].1 / n as f64 - mean * mean.transpose();
            let want = out[step];
            let sd = want.cov.diagonal().map(f64::sqrt);
            assert!(
                (mean - want.mean).abs().max() < 4.0 * sd.max() / (n as f64).sqrt(),
                "h={step}: mean {mean} vs {}",
                want.mean
            );
            let rel = (cov - want.cov).norm() / want.cov.norm();
            assert!(
                rel < 0.04,
                "h={step}: cov {cov} vs {} (rel {rel})",
                want.cov
            );
        }
        // The covariance grows with the horizon (a random walk's does).
        assert!(out[11].cov.trace() > 3.0 * out[0].cov.trace());
    }

    #[test]
    fn single_gaussian_conditional_is_brute_force_conditioning() {
        // One component: GMR = Gaussian conditioning, checked against the
        // precision-matrix formula: x_c | x_h ~ N(mu_c - L_cc^-1 L_ch (x_h - mu_h), L_cc^-1).
        let g = mixture(11, 1, 4);
        let j = 8;
        let s = g.components[0].cov_m(j);
        let mu = g.components[0].mean_v();
        let lam = s.clone().try_inverse().expect("inv");
        let lcc = lam.view((6, 6), (2, 2)).into_owned();
        let lch = lam.view((6, 0), (2, 6)).into_owned();
        let xh = DVector::from_vec(vec![0.3, -0.1, 0.2, 0.0, -0.4, 0.5]);
        let lcc_inv = lcc.try_inverse().expect("inv");
        let want = mu.rows(6, 2) - &lcc_inv * lch * (&xh - mu.rows(0, 6));
        let mut c = g.compile(0.0).expect("compile");
        let recent: Vec<Vector2<f64>> = (0..3)
            .map(|i| Vector2::new(xh[2 * i], xh[2 * i + 1]))
            .collect();
        let st = c.conditional(&recent);
        assert!((st.mean - Vector2::new(want[0], want[1])).norm() < 1e-10);
        assert!(
            (st.cov
                - Matrix2::new(
                    lcc_inv[(0, 0)],
                    lcc_inv[(0, 1)],
                    lcc_inv[(1, 0)],
                    lcc_inv[(1, 1)]
                ))
            .norm()
                < 1e-10
        );
    }

    fn walking_data(seed: u64, n_runs: usize, d: usize) -> DMatrix<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut flat = Vec::new();
        let mut n = 0;
        for _ in 0..n_runs {
            let v = Vector2::new(rng.gen_range(0.5..1.2), rng.gen_range(-0.2..0.2));
            let pts: Vec<[f64; 2]> = (0..60)
                .map(|t| {
                    let p = v * (t as f64 * 0.03);
                    [
                        p.x + rng.gen_range(-0.005..0.005),
                        p.y + rng.gen_range(-0.005..0.005),
                    ]
                })
                .collect();
            n += joint_samples(&pts, d, GmrFrame::Absolute, &mut flat);
        }
        DMatrix::from_column_slice(2 * d, n, &flat)
    }

    #[test]
    fn batch_em_never_decreases_the_likelihood() {
        let data = walking_data(1, 20, 4);
        let mut g = Gmr::init_kmeans(4, &data, 6, 3, 1e-6).expect("init");
        let trace = g
            .batch_em(
                &data,
                &EmParams {
                    ridge: 1e-6,
                    max_iter: 40,
                    tol: 0.0,
                },
            )
            .expect("em");
        for w in trace.windows(2) {
            assert!(w[1] >= w[0] - 1e-9, "{w:?}");
        }
        assert!(trace.len() > 3);
    }

    #[test]
    fn online_em_adds_on_outliers_deletes_unused_and_keeps_one() {
        let data = walking_data(2, 10, 4);
        let mut g = Gmr::init_kmeans(4, &data, 4, 1, 1e-6).expect("init");
        g.batch_em(
            &data,
            &EmParams {
                ridge: 1e-6,
                max_iter: 30,
                tol: 1e-8,
            },
        )
        .expect("em");
        let p = OnlineParams {
            beta: 0.8,
            alpha: 0.05,
            pi_ini: 0.05,
            sigma_ini: 0.05,
            ridge: 1e-6,
            deletion: true,
        };
        // An outlier cluster 5 m away adds a unit.
        let mut far = data.columns(0, 40).into_owned();
        far.add_scalar_mut(5.0);
        let mut both = DMatrix::zeros(8, data.ncols() + 40);
        both.columns_mut(0, data.ncols()).copy_from(&data);
        both.columns_mut(data.ncols(), 40).copy_from(&far);
        let before = g.components.len();
        let s = g.online_update(&both, 1, &p).expect("update");
        assert!(s.added >= 1, "{s:?}");
        assert_eq!(s.deleted, 0);
        assert_eq!(g.components.len(), before + s.added);
        // Data only near the original walks: the far unit is unused and deleted.
        let s = g.online_update(&data, 2, &p).expect("update");
        assert!(s.deleted >= 1, "{s:?}");
        // Data far from the only unit: units are added first (Alg. 2), then the
        // old, now unused unit is deleted; the model is never left empty.
        let mut g1 = Gmr {
            d: 4,
            frame: GmrFrame::Absolute,
            smoothing: 1,
            smoothing_residual_m2: 0.0,
            components: vec![g.components[0].clone()],
        };
        g1.components[0].pi = 1.0;
        let s = g1.online_update(&far, 3, &p).expect("update");
        assert!(s.added >= 1 && s.deleted == 1, "{s:?}");
        assert_eq!(g1.components.len(), s.added, "{s:?}");
        for c in &g1.components {
            assert!(chol(&c.cov_m(8)).is_ok());
        }
    }

    #[test]
    fn online_em_on_stationary_data_approaches_the_batch_fit() {
        let data = walking_data(4, 15, 3);
        let mut batch = Gmr::init_kmeans(3, &data, 3, 5, 1e-6).expect("init");
        batch
            .batch_em(
                &data,
                &EmParams {
                    ridge: 1e-6,
                    max_iter: 200,
                    tol: 1e-10,
                },
            )
            .expect("em");
        let target = batch.mean_log_likelihood(&data).expect("ll");
        let mut online = Gmr::init_kmeans(3, &data, 3, 5, 1e-6).expect("init");
        let start = online.mean_log_likelihood(&data).expect("ll");
        // beta near 0.5 forgets fastest; alpha tiny so no units are added or deleted.
        let p = OnlineParams {
            beta: 0.55,
            alpha: 1e-12,
            pi_ini: 0.05,
            sigma_ini: 0.05,
            ridge: 1e-6,
            deletion: true,
        };
        for k in 0..300 {
            online.online_update(&data, k, &p).expect("update");
        }
        let end = online.mean_log_likelihood(&data).expect("ll");
        assert!(end > start, "{start} -> {end}");
        assert!(
            target - end < 0.1 * (target - start).abs().max(0.5),
            "online {end}, batch {target}, start {start}"
        );
    }

    #[test]
    fn moment_matching_grows_the_covariance_and_paper_mode_does_not() {
        let data = walking_data(6, 20, 4);
        let mut g = Gmr::init_kmeans(4, &data, 5, 2, 1e-6).expect("init");
        g.batch_em(
            &data,
            &EmParams {
                ridge: 1e-6,
                max_iter: 50,
                tol: 1e-8,
            },
        )
        .expect("em");
        let mut c = g.compile(1e-9).expect("compile");
        let recent = [
            Vector2::new(0.09, 0.0),
            Vector2::new(0.06, 0.0),
            Vector2::new(0.03, 0.0),
        ];
        let mut paper = [Step::default(); 40];
        let mut mm = [Step::default(); 40];
        c.rollout(&recent, RolloutMode::Paper, &mut paper);
        c.rollout(&recent, RolloutMode::MomentMatching, &mut mm);
        assert!(
            (paper[0].mean - mm[0].mean).norm() < 1e-12,
            "first step identical"
        );
        let tr = |s: &Step| s.cov.trace();
        assert!(
            tr(&mm[39]) > 5.0 * tr(&mm[0]),
            "{} vs {}",
            tr(&mm[39]),
            tr(&mm[0])
        );
        assert!(tr(&paper[39]) < 5.0 * tr(&paper[0]));
        for s in mm.iter().chain(&paper) {
            assert!(s.cov.cholesky().is_some(), "SPD");
        }
        // Walking continues forward at roughly the walk's speed.
        assert!(mm[39].mean.x > 0.5, "{}", mm[39].mean);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        /// Every covariance stays symmetric positive definite and the weights
        /// a distribution after every online update, whatever the batches:
        /// walks of varying size, offset batches that add units, tiny batches,
        /// near-duplicate samples, with and without deletion.
        #[test]
        fn online_updates_keep_every_covariance_spd(
            seed in 0u64..10_000,
            updates in proptest::collection::vec((1usize..6, -3.0..3.0f64, 0.0..1.0f64), 1..6),
            deletion in proptest::bool::ANY,
            ridge_exp in -9.0..-3.0f64,
        ) {
            let d = 3;
            let data = walking_data(seed, 3, d);
            let mut g = Gmr::init_kmeans(d, &data, 3, seed, 1e-6).expect("init");
            let p = OnlineParams {
                beta: 0.8,
                alpha: 0.05,
                pi_ini: 0.05,
                sigma_ini: 0.05,
                ridge: 10f64.powf(ridge_exp),
                deletion,
            };
            for (k, (runs, offset, squash)) in updates.into_iter().enumerate() {
                let mut batch = walking_data(seed + 1 + k as u64, runs, d);
                batch.add_scalar_mut(offset);
                // Squash towards the batch mean: near-duplicate samples.
                let mean = batch.column_mean();
                for mut c in batch.column_iter_mut() {
                    let v = &mean + (&c - &mean) * (1.0 - squash);
                    c.copy_from(&v);
                }
                g.online_update(&batch, k as u64 + 1, &p).expect("update");
                proptest::prop_assert!(!g.components.is_empty());
                let total: f64 = g.components.iter().map(|c| c.pi).sum();
                proptest::prop_assert!((total - 1.0).abs() < 1e-9, "weights sum to {}", total);
                for c in &g.components {
                    let m = c.cov_m(2 * d);
                    proptest::prop_assert!((&m - m.transpose()).amax() == 0.0, "symmetric");
                    proptest::prop_assert!(chol(&m).is_ok(), "SPD");
                    proptest::prop_assert!(c.pi > 0.0 && c.pi.is_finite());
                    proptest::prop_assert!(c.mean.iter().all(|v| v.is_finite()));
                }
            }
        }
    }
}
