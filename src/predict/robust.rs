//! A robust online learner for the trajectory GMR (beyond the paper; the
//! paper's Alg. 2 stays in [`Gmr::online_update`]). Pure.
//!
//! # Why
//!
//! Alg. 2 adds a unit for every sample far from the current units, so each
//! new person or path floods the model with single-sample units, and it
//! blends every unit's parameters with its estimate from the new trial even
//! where the trial barely touches it, so units the trial does not visit are
//! dragged toward a few stray samples or deleted. Measured on real walking
//! (CITR, docs/findings.md), the model churns by a hundred units a track and
//! predicts worse than a constant velocity.
//!
//! # What it does, per trial (k = 1, 2, ...)
//!
//! 1. **Sufficient statistics with a step size** (stepwise EM, Sato and
//!    Ishii 2000; Cappe and Moulines 2009). Each unit m is its normalised
//!    statistics `s0 = pi`, `s1 = pi mu`, `s2 = pi (Sigma - ridge I + mu
//!    mu^T)`. A trial of n samples updates them as `S <- (1 - g) S + g
//!    S_hat`, where `S_hat` are the trial's responsibility-weighted sample
//!    averages, with `g = n / N_k` and the effective sample count `N_k =
//!    rho N_{k-1} + n`. With `rho = 1` every sample ever seen weighs the
//!    same, so on stationary data the fixed point is batch EM's; `rho < 1`
//!    forgets old trials geometrically (a memory of about 1 / (1 - rho)
//!    trials). A unit the trial does not touch keeps its mean and
//!    covariance (`s1 / s0`, `s2 / s0` are unchanged by the decay): only its
//!    weight shrinks. The E-step and the update are iterated
//!    `inner_iterations` times on the trial, each E-step under the last
//!    parameters (a partial-E incremental EM, Neal and Hinton 1998).
//! 2. **Birth from a buffer of outliers.** A sample whose squared
//!    Mahalanobis distance to every unit exceeds the chi-square quantile
//!    `a_th(2d, alpha)` (Alg. 2's test) goes to an outlier buffer that
//!    persists across trials (at most `buffer_cap` samples, oldest dropped).
//!    When the buffer holds `min_support` samples, k-means and EM on it
//!    propose candidate units; a candidate is born only with at least
//!    `min_support` samples of its own and when a likelihood-ratio test
//!    with the BIC penalty accepts it: the mixture with the candidate
//!    added at weight `w = support / N_k` against the mixture without, over
//!    every sample the memory holds (this trial's and the buffered ones
//!    explicitly; the rest, which the mixture explains and the candidate
//!    does not, each as `ln(1 - w)`), must gain more than `0.5 P ln N_k`
//!    (P the unit's free parameters). The tail samples every Gaussian has
//!    (alpha of them cross the threshold) do not pass; a new path does. One cluster
//!    of new samples gives one unit, not one per sample. Its samples from
//!    earlier trials become its initial statistics; the trial's own samples
//!    enter through the E-step, so none counts twice.
//! 3. **Pruning, merging and a budget.** A unit whose weight falls below
//!    `min_weight` is removed. Two units are merged (their statistics add,
//!    which is exact moment matching) when Runnalls' upper bound on the
//!    Kullback-Leibler loss of the merge, per unit weight, `0.5 [ln det
//!    Sigma_ij - (w_i ln det Sigma_i + w_j ln det Sigma_j) / (w_i + w_j)]`,
//!    is below `merge_nats`, and the cheapest pair is merged while there are
//!    more than `max_units`.
//!
//! Covariances stay SPD: `s2 / s0 - mu mu^T` is a weighted scatter matrix
//! (positive semidefinite) plus the ridge; a non-finite or non-SPD result
//! is an error, never stored.

use super::gmr::{Component, Gmr, GmrError};
use crate::gauss::{chi2_threshold, log_sum_exp, responsibilities};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// The learner's settings (documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustParams {
    /// Per-trial forgetting of the effective sample count (1: none).
    pub rho: f64,
    /// E-step and update passes over each trial.
    pub inner_iterations: usize,
    /// Samples a new unit needs.
    pub min_support: usize,
    /// Most outliers kept between trials.
    pub buffer_cap: usize,
    /// Units below this weight are removed.
    pub min_weight: f64,
    /// Merge two units when the merge loses less than this, nats per
    /// sample of the pair (Runnalls' bound).
    pub merge_nats: f64,
    /// Unit budget.
    pub max_units: usize,
    /// Upper significance probability of the outlier test (Alg. 2's alpha).
    pub alpha: f64,
    /// Ridge added to every covariance diagonal, m^2.
    pub ridge: f64,
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            rho: 1.0,
            inner_iterations: 3,
            min_support: 40,
            buffer_cap: 400,
            min_weight: 1e-3,
            merge_nats: 0.05,
            max_units: 24,
            alpha: 0.05,
            ridge: 4e-4,
        }
    }
}

impl RobustParams {
    /// Checks every field.
    pub fn check(&self) -> Result<(), String> {
        if !(self.rho > 0.0 && self.rho <= 1.0) {
            return Err(format!("rho = {} must be in (0, 1]", self.rho));
        }
        if self.inner_iterations == 0 {
            return Err("inner_iterations must be at least 1".into());
        }
        if self.min_support < 2 {
            return Err(format!(
                "min_support = {} must be at least 2",
                self.min_support
            ));
        }
        if self.buffer_cap < self.min_support {
            return Err(format!(
                "buffer_cap = {} must be at least min_support = {}",
                self.buffer_cap, self.min_support
            ));
        }
        if !(self.min_weight >= 0.0 && self.min_weight < 1.0) {
            return Err(format!(
                "min_weight = {} must be in [0, 1)",
                self.min_weight
            ));
        }
        if !(self.merge_nats >= 0.0 && self.merge_nats.is_finite()) {
            return Err(format!(
                "merge_nats = {} must be finite and >= 0",
                self.merge_nats
            ));
        }
        if self.max_units == 0 {
            return Err("max_units must be at least 1".into());
        }
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return Err(format!("alpha = {} must be in (0, 1)", self.alpha));
        }
        if !(self.ridge > 0.0 && self.ridge.is_finite()) {
            return Err(format!("ridge = {} must be positive", self.ridge));
        }
        Ok(())
    }
}

/// What the learner carries between trials besides the mixture.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobustState {
    /// Effective sample count N_k.
    pub n_eff: f64,
    /// Buffered outliers, each a joint sample (2d values).
    pub buffer: Vec<Vec<f64>>,
}

/// What one update did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RobustStats {
    /// Step size g = n / N_k.
    pub step: f64,
    /// Outliers of this trial that went to the buffer.
    pub outliers: usize,
    /// Units born.
    pub born: usize,
    /// Units removed for their weight.
    pub pruned: usize,
    /// Merges.
    pub merged: usize,
    /// Units after the update.
    pub components: usize,
    /// Mean log-likelihood of the trial before the update.
    pub mean_log_likelihood: f64,
}

/// Normalised sufficient statistics of one unit, about an origin (the
/// model's mean within one update: raw second moments of samples far from
/// zero, say 100 km, would lose the covariance to round-off in
/// `s2 / s0 - mu mu^T`; about a nearby origin nothing cancels).
#[derive(Debug, Clone)]
struct Stats {
    s0: f64,
    s1: DVector<f64>,
    /// Second moment without the ridge.
    s2: DMatrix<f64>,
}

impl Stats {
    fn zero(j: usize) -> Self {
        Stats {
            s0: 0.0,
            s1: DVector::zeros(j),
            s2: DMatrix::zeros(j, j),
        }
    }

    fn of(c: &Component, ridge: f64, origin: &DVector<f64>) -> Self {
        let j = c.mean.len();
        let mu = DVector::from_column_slice(&c.mean) - origin;
        let mut cov = DMatrix::from_row_slice(j, j, &c.cov);
        for i in 0..j {
            cov[(i, i)] -= ridge;
        }
        Stats {
            s0: c.pi,
            s1: &mu * c.pi,
            s2: (cov + &mu * mu.transpose()) * c.pi,
        }
    }

    fn scaled(&self, a: f64) -> Self {
        Stats {
            s0: self.s0 * a,
            s1: &self.s1 * a,
            s2: &self.s2 * a,
        }
    }

    fn add(&mut self, o: &Stats) {
        self.s0 += o.s0;
        self.s1 += &o.s1;
        self.s2 += &o.s2;
    }

    /// (mean, covariance with the ridge); None without weight.
    fn moments(&self, ridge: f64) -> Option<(DVector<f64>, DMatrix<f64>)> {
        if self.s0.is_nan() || self.s0 <= 1e-300 {
            return None;
        }
        let mu = &self.s1 / self.s0;
        let mut cov = &self.s2 / self.s0 - &mu * mu.transpose();
        cov = (&cov + cov.transpose()) * 0.5;
        for i in 0..mu.len() {
            cov[(i, i)] += ridge;
        }
        Some((mu, cov))
    }
}

fn log_det_spd(cov: &DMatrix<f64>) -> Option<f64> {
    let c = cov.clone().cholesky()?;
    let l = c.l();
    Some(2.0 * (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>())
}

/// Runnalls' merge cost per unit weight, nats (0 for identical units).
fn merge_cost(a: &Stats, b: &Stats, ridge: f64) -> Option<f64> {
    let (_, ca) = a.moments(ridge)?;
    let (_, cb) = b.moments(ridge)?;
    let mut ab = a.clone();
    ab.add(b);
    let (_, cab) = ab.moments(ridge)?;
    let w = a.s0 + b.s0;
    let (la, lb, lab) = (log_det_spd(&ca)?, log_det_spd(&cb)?, log_det_spd(&cab)?);
    Some((0.5 * (lab - (a.s0 * la + b.s0 * lb) / w)).max(0.0))
}

fn to_gmr(
    template: &Gmr,
    stats: &[Stats],
    ridge: f64,
    origin: &DVector<f64>,
) -> Result<Gmr, GmrError> {
    let total: f64 = stats.iter().map(|s| s.s0).sum();
    let mut comps = Vec::with_capacity(stats.len());
    for (index, s) in stats.iter().enumerate() {
        let (mu, cov) = s.moments(ridge).ok_or(GmrError::Shape {
            what: format!("unit {index} has no weight"),
        })?;
        comps.push(Component::from_parts(s.s0 / total, &(mu + origin), &cov));
    }
    let g = Gmr {
        d: template.d,
        frame: template.frame,
        smoothing: template.smoothing,
        smoothing_residual_m2: template.smoothing_residual_m2,
        components: comps,
    };
    g.validate()?;
    Ok(g)
}

/// Responsibility-weighted averages of `data` under `g`: per unit
/// (sum r / n, sum r z / n, sum r z z^T / n) with z about `origin`; and the
/// mean log-likelihood.
fn batch_stats(
    g: &Gmr,
    data: &DMatrix<f64>,
    origin: &DVector<f64>,
) -> Result<(Vec<Stats>, f64), GmrError> {
    let (n, m, j) = (data.ncols(), g.components.len(), g.dim());
    let mut r = vec![0.0; n * m];
    g.log_joint(data, &mut r)?;
    let mut ll = 0.0;
    for l in 0..n {
        ll += responsibilities(&mut r[l * m..(l + 1) * m]);
    }
    let mut out = Vec::with_capacity(m);
    for k in 0..m {
        let mut s = Stats::zero(j);
        let mut w = data.clone();
        for (l, mut col) in w.column_iter_mut().enumerate() {
            col -= origin;
            let rl = r[l * m + k];
            s.s0 += rl;
            s.s1 += &col * rl;
            col *= rl.sqrt();
        }
        s.s2 = &w * w.transpose();
        out.push(s.scaled(1.0 / n as f64));
    }
    Ok((out, ll / n as f64))
}

/// ln p(z) under `g` for every column.
fn log_density(g: &Gmr, data: &DMatrix<f64>) -> Result<Vec<f64>, GmrError> {
    let (n, m) = (data.ncols(), g.components.len());
    let mut r = vec![0.0; n * m];
    g.log_joint(data, &mut r)?;
    Ok((0..n)
        .map(|l| log_sum_exp(&r[l * m..(l + 1) * m]))
        .collect())
}

/// Candidate units from a buffer of samples: k-means++ and EM with
/// `k = min(4, len / min_support) + 1` units (one more than the supports
/// allow, so that stray tail samples of the current units do not join a
/// new cluster); returns each candidate with
/// the buffer indices it holds (hard assignment).
fn candidates(
    g: &Gmr,
    buf: &DMatrix<f64>,
    p: &RobustParams,
) -> Result<Vec<(Component, Vec<usize>)>, GmrError> {
    let n = buf.ncols();
    let k = ((n / p.min_support).clamp(1, 4) + 1).min(n / 2);
    let mut c = Gmr::init_kmeans(g.d, buf, k, 7, p.ridge)?;
    c.frame = g.frame;
    c.batch_em(
        buf,
        &super::gmr::EmParams {
            ridge: p.ridge,
            max_iter: 30,
            tol: 1e-4,
        },
    )?;
    let m = c.components.len();
    let mut r = vec![0.0; n * m];
    c.log_joint(buf, &mut r)?;
    let mut members = vec![Vec::new(); m];
    for l in 0..n {
        let row = &r[l * m..(l + 1) * m];
        let best = (0..m)
            .max_by(|&a, &b| row[a].total_cmp(&row[b]))
            .unwrap_or(0);
        members[best].push(l);
    }
    Ok(c.components.into_iter().zip(members).collect())
}

/// The sample's smallest squared Mahalanobis distance to a unit of `g`.
fn min_d2(factors: &Factors, z: &DVector<f64>) -> f64 {
    factors
        .iter()
        .map(|(mu, l)| {
            let mut dv = z - mu;
            l.solve_lower_triangular_mut(&mut dv);
            dv.norm_squared()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Each unit's mean and the Cholesky factor of its covariance.
type Factors = Vec<(DVector<f64>, DMatrix<f64>)>;

fn factors(g: &Gmr) -> Result<Factors, GmrError> {
    let j = g.dim();
    g.components
        .iter()
        .enumerate()
        .map(|(index, c)| {
            let cov = DMatrix::from_row_slice(j, j, &c.cov);
            let ch = cov.cholesky().ok_or(GmrError::Gauss {
                index,
                source: crate::gauss::GaussError::NotSpd {
                    ridge: 0.0,
                    min_diag: f64::NAN,
                },
            })?;
            Ok((DVector::from_column_slice(&c.mean), ch.l()))
        })
        .collect()
}

/// One trial's update of `g` and `state` by the robust learner (module
/// header). `data` holds the trial's joint samples as columns.
pub fn update(
    g: &mut Gmr,
    state: &mut RobustState,
    data: &DMatrix<f64>,
    p: &RobustParams,
) -> Result<RobustStats, GmrError> {
    p.check().map_err(|what| GmrError::Shape { what })?;
    let (n, j) = (data.ncols(), g.dim());
    if data.nrows() != j {
        return Err(GmrError::Shape {
            what: format!("samples have {} rows, the model {j}", data.nrows()),
        });
    }
    if let Some(index) = data
        .column_iter()
        .position(|c| c.iter().any(|v| !v.is_finite()))
    {
        return Err(GmrError::NonFinite { index });
    }
    if n == 0 {
        return Ok(RobustStats {
            components: g.components.len(),
            mean_log_likelihood: f64::NAN,
            ..RobustStats::default()
        });
    }
    let before = g.mean_log_likelihood(data)?;
    let a_th = chi2_threshold(j, p.alpha).map_err(|source| GmrError::Gauss { index: 0, source })?;
    let prior_n = p.rho * state.n_eff;
    let n_new = prior_n + n as f64;
    let step = n as f64 / n_new;
    // 1) Outliers of this trial join the buffer (earlier ones first).
    let f = factors(g)?;
    let old_len = state.buffer.len();
    let mut outliers = 0;
    for col in data.column_iter() {
        let z = col.into_owned();
        if min_d2(&f, &z) > a_th {
            state.buffer.push(z.as_slice().to_vec());
            outliers += 1;
        }
    }
    // Which buffered samples came from earlier trials.
    let mut earlier: Vec<bool> = (0..state.buffer.len()).map(|i| i < old_len).collect();
    if state.buffer.len() > p.buffer_cap {
        let drop = state.buffer.len() - p.buffer_cap;
        state.buffer.drain(..drop);
        earlier.drain(..drop);
    }
    // 2) Births. Statistics are about the model's mean (see `Stats`).
    let origin = g.components.iter().fold(DVector::zeros(j), |a, c| {
        a + DVector::from_column_slice(&c.mean) * c.pi
    }) / g.components.iter().map(|c| c.pi).sum::<f64>().max(1e-300);
    let mut stats: Vec<Stats> = g
        .components
        .iter()
        .map(|c| Stats::of(c, p.ridge, &origin))
        .collect();
    let mut first: Vec<Option<(Component, usize)>> = vec![None; stats.len()];
    let mut born = 0;
    if state.buffer.len() >= p.min_support {
        let buf = DMatrix::from_fn(j, state.buffer.len(), |r, c| state.buffer[c][r]);
        let mut taken = vec![false; state.buffer.len()];
        let free = (j + j * (j + 1) / 2 + 1) as f64;
        let penalty = 0.5 * free * n_new.max(2.0).ln();
        // The pool the test runs over: this trial and the earlier outliers;
        // the rest of the memory is explained by the mixture.
        let earlier_cols: Vec<usize> = (0..state.buffer.len()).filter(|&i| earlier[i]).collect();
        let pool = {
            let mut v: Vec<f64> = data.as_slice().to_vec();
            for &i in &earlier_cols {
                v.extend_from_slice(&state.buffer[i]);
            }
            DMatrix::from_column_slice(j, n + earlier_cols.len(), &v)
        };
        let rest = (prior_n - earlier_cols.len() as f64).max(0.0);
        let mix = log_density(g, &pool)?;
        for (cand, members) in candidates(g, &buf, p)? {
            if members.len() < p.min_support {
                continue;
            }
            let one = Gmr {
                d: g.d,
                frame: g.frame,
                smoothing: g.smoothing,
                smoothing_residual_m2: g.smoothing_residual_m2,
                components: vec![Component {
                    pi: 1.0,
                    ..cand.clone()
                }],
            };
            let w = (members.len() as f64 / n_new).min(0.5);
            let lc = log_density(&one, &pool)?;
            let (a, lw) = ((1.0 - w).ln(), w.ln());
            let gain: f64 = lc
                .iter()
                .zip(&mix)
                .map(|(c, m)| log_sum_exp(&[a, lw + c - m]))
                .sum::<f64>()
                + rest * a;
            if gain <= penalty {
                continue;
            }
            // Its samples from earlier trials are its prior statistics
            // (in units of the old memory, which the step then scales).
            let mut s = Stats::zero(j);
            for &i in members.iter().filter(|&&i| earlier[i]) {
                let z = buf.column(i) - &origin;
                s.s0 += 1.0;
                s.s1 += &z;
                s.s2 += &z * z.transpose();
            }
            if prior_n > 0.0 {
                s = s.scaled(1.0 / prior_n);
            } else {
                s = Stats::zero(j);
            }
            stats.push(s);
            first.push(Some((cand, members.len())));
            for &i in &members {
                taken[i] = true;
            }
            born += 1;
        }
        let mut keep = taken.iter().map(|t| !t);
        state.buffer.retain(|_| keep.next().unwrap_or(true));
    }
    // 3) Stepwise EM on the trial, the old statistics decayed by 1 - step.
    // The first E-step uses the current units and each newborn candidate,
    // weighted by its support over the new memory.
    let mut old: Vec<Stats> = stats.iter().map(|s| s.scaled(1.0 - step)).collect();
    let mut cur = g.clone();
    cur.components = Vec::with_capacity(stats.len());
    for (k, s) in stats.iter().enumerate() {
        let c = match (&first[k], s.moments(p.ridge)) {
            (Some((c, support)), _) => Component {
                pi: *support as f64 / n_new,
                ..c.clone()
            },
            (None, Some((mu, cov))) => Component::from_parts(s.s0, &(mu + &origin), &cov),
            (None, None) => g.components[k].clone(),
        };
        cur.components.push(c);
    }
    let total: f64 = cur.components.iter().map(|c| c.pi).sum();
    cur.components.iter_mut().for_each(|c| c.pi /= total);
    let mut next = old.clone();
    for _ in 0..p.inner_iterations {
        let (hat, _) = batch_stats(&cur, data, &origin)?;
        next = old
            .iter()
            .zip(&hat)
            .map(|(o, h)| {
                let mut s = o.clone();
                s.add(&h.scaled(step));
                s
            })
            .collect();
        // A newborn the trial gave no weight (and with no earlier samples)
        // has nothing to stand on: it goes.
        let keep: Vec<bool> = next.iter().map(|s| s.s0 > 1e-12).collect();
        if keep.iter().any(|k| !k) {
            let mut it = keep.iter();
            next.retain(|_| *it.next().unwrap_or(&true));
            let mut it = keep.iter();
            old.retain(|_| *it.next().unwrap_or(&true));
        }
        cur = to_gmr(g, &next, p.ridge, &origin)?;
    }
    finish(
        g, state, next, p, &origin, n_new, step, outliers, born, before,
    )
}

#[allow(clippy::too_many_arguments)]
fn finish(
    g: &mut Gmr,
    state: &mut RobustState,
    mut stats: Vec<Stats>,
    p: &RobustParams,
    origin: &DVector<f64>,
    n_new: f64,
    step: f64,
    outliers: usize,
    born: usize,
    before: f64,
) -> Result<RobustStats, GmrError> {
    // 4) Prune light units (never the last).
    let total: f64 = stats.iter().map(|s| s.s0).sum();
    let before_prune = stats.len();
    let heaviest = stats
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.s0.total_cmp(&b.1.s0))
        .map(|(i, _)| i)
        .unwrap_or(0);
    let mut i = 0;
    stats.retain(|s| {
        let keep = i == heaviest || s.s0 / total >= p.min_weight;
        i += 1;
        keep
    });
    let pruned = before_prune - stats.len();
    // 5) Merge redundant units, and the cheapest pairs over the budget.
    let mut merged = 0;
    loop {
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..stats.len() {
            for b in a + 1..stats.len() {
                if let Some(c) = merge_cost(&stats[a], &stats[b], p.ridge) {
                    if best.is_none_or(|x| c < x.0) {
                        best = Some((c, a, b));
                    }
                }
            }
        }
        match best {
            Some((c, a, b)) if c < p.merge_nats || stats.len() > p.max_units => {
                let sb = stats.remove(b);
                stats[a].add(&sb);
                merged += 1;
            }
            _ => break,
        }
    }
    let out = to_gmr(g, &stats, p.ridge, origin)?;
    // 6) Buffered samples the new model explains leave the buffer.
    let f = factors(&out)?;
    let a_th = chi2_threshold(out.dim(), p.alpha)
        .map_err(|source| GmrError::Gauss { index: 0, source })?;
    state
        .buffer
        .retain(|z| min_d2(&f, &DVector::from_column_slice(z)) > a_th);
    state.n_eff = n_new;
    *g = out;
    Ok(RobustStats {
        step,
        outliers,
        born,
        pruned,
        merged,
        components: g.components.len(),
        mean_log_likelihood: before,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::gmr::EmParams;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    const J: usize = 4;

    /// Samples of a mixture of isotropic Gaussians (centres, sd, weights).
    fn draw(
        rng: &mut rand::rngs::StdRng,
        n: usize,
        centres: &[([f64; J], f64, f64)],
    ) -> DMatrix<f64> {
        let total: f64 = centres.iter().map(|c| c.2).sum();
        let mut cols = Vec::with_capacity(n * J);
        for _ in 0..n {
            let mut u = rng.gen::<f64>() * total;
            let c = centres
                .iter()
                .find(|c| {
                    u -= c.2;
                    u < 0.0
                })
                .unwrap_or(&centres[centres.len() - 1]);
            for v in c.0 {
                let e: f64 = StandardNormal.sample(rng);
                cols.push(v + c.1 * e);
            }
        }
        DMatrix::from_column_slice(J, n, &cols)
    }

    fn batch(data: &DMatrix<f64>, k: usize, ridge: f64) -> Gmr {
        let mut g = Gmr::init_kmeans(J / 2, data, k, 3, ridge).expect("init");
        g.batch_em(
            data,
            &EmParams {
                ridge,
                max_iter: 200,
                tol: 1e-7,
            },
        )
        .expect("em");
        g
    }

    fn params() -> RobustParams {
        RobustParams {
            ridge: 1e-4,
            ..RobustParams::default()
        }
    }

    const TWO: [([f64; J], f64, f64); 2] = [
        ([0.0, 0.0, 0.0, 0.0], 0.1, 0.6),
        ([1.0, -1.0, 0.5, 0.5], 0.15, 0.4),
    ];

    /// Stationary data, trial by trial with rho = 1: the online fit comes
    /// to the batch fit of all trials at once (held-out likelihood within
    /// 0.01 nats, weights within 0.02, means within 0.02), and the outlier
    /// test's 5 % false alarms never make a unit.
    #[test]
    fn an_update_100_km_away_is_the_same_update_moved() {
        // Raw second moments about zero would cancel there (|mu|^2 ~ 1e10
        // against variances ~ 1e-4); about the model's mean they do not.
        let mut rng = rand::rngs::StdRng::seed_from_u64(21);
        let two: Vec<([f64; J], f64, f64)> = vec![
            ([0.0, 0.0, 0.1, 0.0], 0.05, 1.0),
            ([1.0, 0.5, 1.1, 0.5], 0.05, 1.0),
        ];
        let first = draw(&mut rng, 400, &two);
        let second = draw(&mut rng, 400, &two);
        let off = DVector::from_column_slice(&[-34_844.3, 93_929.3, -34_844.3, 93_929.3]);
        let moved = |m: &DMatrix<f64>| {
            let mut m = m.clone();
            for mut c in m.column_iter_mut() {
                c += &off;
            }
            m
        };
        let p = params();
        let mut near = batch(&first, 2, p.ridge);
        let mut far = near.clone();
        for c in &mut far.components {
            for (v, o) in c.mean.iter_mut().zip(off.iter()) {
                *v += o;
            }
        }
        let (mut sn, mut sf) = (
            RobustState {
                n_eff: 400.0,
                buffer: Vec::new(),
            },
            RobustState {
                n_eff: 400.0,
                buffer: Vec::new(),
            },
        );
        update(&mut near, &mut sn, &second, &p).expect("near");
        update(&mut far, &mut sf, &moved(&second), &p).expect("far: no round-off failure");
        assert_eq!(near.components.len(), far.components.len());
        for (a, b) in near.components.iter().zip(&far.components) {
            assert!((a.pi - b.pi).abs() < 1e-6);
            for ((x, y), o) in a.mean.iter().zip(&b.mean).zip(off.iter()) {
                assert!((x + o - y).abs() < 1e-6, "{x} + {o} vs {y}");
            }
            for (x, y) in a.cov.iter().zip(&b.cov) {
                assert!((x - y).abs() < 1e-6 * x.abs().max(1e-4), "{x} vs {y}");
            }
        }
    }

    #[test]
    fn stationary_data_approaches_the_batch_fit() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let trials: Vec<DMatrix<f64>> = (0..20).map(|_| draw(&mut rng, 300, &TWO)).collect();
        let p = params();
        let mut g = batch(&trials[0], 2, p.ridge);
        let mut st = RobustState {
            n_eff: 300.0,
            buffer: Vec::new(),
        };
        for t in &trials[1..] {
            let s = update(&mut g, &mut st, t, &p).expect("update");
            assert_eq!(s.born, 0, "{s:?}");
            g.validate().expect("spd");
        }
        let all = DMatrix::from_fn(J, 6000, |r, c| trials[c / 300][(r, c % 300)]);
        let b = batch(&all, 2, p.ridge);
        let test = draw(&mut rng, 5000, &TWO);
        let (lo, lb) = (
            g.mean_log_likelihood(&test).expect("ll"),
            b.mean_log_likelihood(&test).expect("ll"),
        );
        assert!((lo - lb).abs() < 0.01, "online {lo} vs batch {lb}");
        assert_eq!(g.components.len(), 2);
        for c in &g.components {
            let m = b
                .components
                .iter()
                .min_by(|x, y| {
                    let d = |q: &Component| {
                        (0..J).map(|i| (q.mean[i] - c.mean[i]).powi(2)).sum::<f64>()
                    };
                    d(x).total_cmp(&d(y))
                })
                .expect("match");
            assert!((m.pi - c.pi).abs() < 0.02, "{} vs {}", m.pi, c.pi);
            for i in 0..J {
                assert!(
                    (m.mean[i] - c.mean[i]).abs() < 0.02,
                    "{:?} vs {:?}",
                    m.mean,
                    c.mean
                );
            }
        }
    }

    /// A new cluster appearing a few samples a trial: no unit until the
    /// buffer holds min_support of them, then exactly one.
    #[test]
    fn a_new_cluster_is_born_once_after_its_support() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let p = params();
        let first = draw(&mut rng, 400, &TWO[..1]);
        let mut g = batch(&first, 1, p.ridge);
        let mut st = RobustState {
            n_eff: 400.0,
            buffer: Vec::new(),
        };
        let new = [([3.0, 3.0, -2.0, 1.0], 0.1, 1.0)];
        let mut born_at = Vec::new();
        for trial in 0..6 {
            let a = draw(&mut rng, 200, &TWO[..1]);
            let b = draw(&mut rng, 15, &new);
            let mut cols: Vec<f64> = a.as_slice().to_vec();
            cols.extend_from_slice(b.as_slice());
            let data = DMatrix::from_column_slice(J, 215, &cols);
            let s = update(&mut g, &mut st, &data, &p).expect("update");
            if s.born > 0 {
                born_at.push((trial, s.born));
            }
        }
        // 15 a trial: 30 after two trials, 45 after the third.
        assert_eq!(born_at, [(2, 1)], "{born_at:?}");
        assert_eq!(g.components.len(), 2);
        let c = g
            .components
            .iter()
            .find(|c| c.mean[0] > 2.0)
            .expect("the new unit");
        assert!(
            (c.mean[0] - 3.0).abs() < 0.05 && (c.mean[2] + 2.0).abs() < 0.05,
            "{c:?}"
        );
        assert!(st.buffer.len() < p.min_support, "{}", st.buffer.len());
    }

    /// Two identical units merge into one with their summed weight; a
    /// budget merges the cheapest pairs.
    #[test]
    fn identical_units_merge_and_the_budget_holds() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let p = params();
        let data = draw(&mut rng, 600, &TWO);
        let mut g = batch(&data, 2, p.ridge);
        let dup = g.components[0].clone();
        g.components[0].pi /= 2.0;
        g.components.push(Component {
            pi: dup.pi / 2.0,
            ..dup
        });
        let mut st = RobustState {
            n_eff: 600.0,
            buffer: Vec::new(),
        };
        let s = update(&mut g, &mut st, &draw(&mut rng, 300, &TWO), &p).expect("update");
        assert!(s.merged >= 1 && g.components.len() == 2, "{s:?}");
        // Six well-separated clusters with a budget of four.
        let six: Vec<([f64; J], f64, f64)> = (0..6)
            .map(|i| ([i as f64 * 2.0, 0.0, 0.0, -(i as f64)], 0.1, 1.0))
            .collect();
        let data = draw(&mut rng, 1200, &six);
        let mut g = batch(&data, 6, p.ridge);
        let q = RobustParams { max_units: 4, ..p };
        let s = update(&mut g, &mut st, &draw(&mut rng, 600, &six), &q).expect("update");
        assert_eq!(g.components.len(), 4, "{s:?}");
        assert_eq!(
            merge_cost(
                &Stats::of(&g.components[0], p.ridge, &DVector::zeros(J)),
                &Stats::of(&g.components[0], p.ridge, &DVector::zeros(J)),
                p.ridge
            )
            .map(|c| c < 1e-12),
            Some(true)
        );
    }

    #[test]
    fn parameters_are_checked() {
        for bad in [
            RobustParams {
                rho: 0.0,
                ..params()
            },
            RobustParams {
                rho: 1.5,
                ..params()
            },
            RobustParams {
                min_support: 1,
                ..params()
            },
            RobustParams {
                buffer_cap: 10,
                ..params()
            },
            RobustParams {
                max_units: 0,
                ..params()
            },
            RobustParams {
                ridge: 0.0,
                ..params()
            },
            RobustParams {
                alpha: 1.0,
                ..params()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
        params().check().expect("default");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Whatever the data, every covariance after every update is SPD
        /// and the weights sum to 1.
        #[test]
        fn covariances_stay_spd(seed in 0u64..1000, scale in 0.01f64..3.0, n in 1usize..120, rho in 0.5f64..1.0) {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let p = RobustParams { rho, min_support: 10, buffer_cap: 60, ..params() };
            let first = draw(&mut rng, 100, &TWO);
            let mut g = batch(&first, 2, p.ridge);
            let mut st = RobustState { n_eff: 100.0, buffer: Vec::new() };
            for k in 0..5 {
                let c = [([scale * k as f64, -scale, 0.0, scale], 0.05 * scale, 1.0), TWO[0]];
                let data = draw(&mut rng, n, &c);
                update(&mut g, &mut st, &data, &p).expect("update");
                g.validate().expect("spd");
                let w: f64 = g.components.iter().map(|c| c.pi).sum();
                prop_assert!((w - 1.0).abs() < 1e-9);
                prop_assert!(g.components.len() <= p.max_units);
            }
        }
    }
}
