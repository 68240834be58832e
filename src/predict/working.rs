//! The working-position model (Sec. III-A): a 2-D GMM with one component per
//! working position, task estimation by eq. 3, and the after-cycle online EM
//! update of Sec. III-C (eq. 14-22) with the errata of docs/model.md, readings 1-2.
//!
//! - Initialisation (step 1): means at the cell's scheduled positions,
//!   covariance sigma_ini^2 I, equal weights. The Goal is a working position
//!   of the cell (the Start in the default cell), so it has no component of its own.
//! - Estimation (step 2, eq. 3): the worker is at position i when
//!   D_M^2(x_t; mu_i, Sigma_i) < a_th,2(alpha) and |x_t - x_{t-1}| / dt < v_th;
//!   where several components qualify, the one with the smallest D_M^2 wins.
//!   On observed tracks the speed is measured over `speed_window_steps`
//!   samples: with 1 cm tracker noise, the difference of two consecutive
//!   samples alone reads ~0.5 m/s for a worker standing still.
//! - Update (step 3): online EM on the stationary samples of a cycle with
//!   forgetting factor eta(k) = (k+2)^-beta: pi_est = S_m / N_s (erratum 1),
//!   the scatter centred on the new mean mu_est (erratum 2), then the blend of
//!   eq. 19-21. A component with no responsibility in the batch (S_m below
//!   1e-9) keeps its parameters. Every covariance gets the cell's ridge and
//!   stays SPD.

use crate::cell::Cell;
use crate::gauss::{chi2_threshold, responsibilities, GaussError, Gaussian};
use nalgebra::{Matrix2, Vector2};

/// Why the model could not be built or updated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum WorkingError {
    /// A Gaussian could not be formed.
    #[error("working position {index}: {source}")]
    Gauss {
        /// Component index.
        index: usize,
        /// The cause.
        source: GaussError,
    },
    /// A stored model has another number of working positions than the cell.
    #[error("the model has {found} working positions, the cell {expected}")]
    Count {
        /// In the model.
        found: usize,
        /// In the cell.
        expected: usize,
    },
    /// A sample is NaN or infinite.
    #[error("sample {index} is not finite")]
    NonFinite {
        /// Sample index.
        index: usize,
    },
}

/// One component of the working-position GMM.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Mixture weight.
    pub pi: f64,
    /// The Gaussian.
    pub gauss: Gaussian<2>,
}

/// The working-position GMM.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkingPositionModel {
    components: Vec<Component>,
    a_th: f64,
    v_th: f64,
    dt_s: f64,
    beta: f64,
    ridge: f64,
    speed_window: usize,
    /// Updates applied so far (k of eq. 22).
    k: u64,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// Samples used.
    pub samples: usize,
    /// Forgetting factor eta(k) applied.
    pub eta: f64,
    /// Mean log-likelihood of the batch under the model before the update.
    pub mean_log_likelihood: f64,
}

impl WorkingPositionModel {
    /// The initial model of a cell (Sec. III-A step 1).
    pub fn from_cell(cell: &Cell) -> Result<Self, WorkingError> {
        let p = &cell.params().predictor;
        let n = cell.positions().len();
        let cov = Matrix2::identity() * (p.sigma_ini_m * p.sigma_ini_m);
        let components = cell
            .positions()
            .iter()
            .enumerate()
            .map(|(index, w)| {
                Gaussian::new(w.position, cov, p.ridge_m2)
                    .map(|gauss| Component {
                        pi: 1.0 / n as f64,
                        gauss,
                    })
                    .map_err(|source| WorkingError::Gauss { index, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        // alpha is checked in (0, 1) by the cell, so the threshold exists.
        let a_th = chi2_threshold(2, p.alpha)
            .map_err(|source| WorkingError::Gauss { index: 0, source })?;
        Ok(Self {
            components,
            a_th,
            v_th: p.v_th_m_s,
            dt_s: cell.dt_s(),
            beta: p.beta,
            ridge: p.ridge_m2,
            speed_window: p.speed_window_steps,
            k: 0,
        })
    }

    /// Rebuilds a learned model (from a model file) for a cell: `parts` are
    /// (pi, mean, covariance) in the cell's working-position order, `k` the
    /// updates applied so far.
    pub fn from_parts(
        cell: &Cell,
        parts: &[(f64, Vector2<f64>, Matrix2<f64>)],
        k: u64,
    ) -> Result<Self, WorkingError> {
        let mut m = Self::from_cell(cell)?;
        if parts.len() != m.components.len() {
            return Err(WorkingError::Count {
                found: parts.len(),
                expected: m.components.len(),
            });
        }
        m.components = parts
            .iter()
            .enumerate()
            .map(|(index, (pi, mean, cov))| {
                Gaussian::new(*mean, *cov, 0.0)
                    .map(|gauss| Component { pi: *pi, gauss })
                    .map_err(|source| WorkingError::Gauss { index, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        m.k = k;
        Ok(m)
    }

    /// The components, in the cell's working-position order.
    pub fn components(&self) -> &[Component] {
        &self.components
    }

    /// The chi-square threshold a_th,2(alpha).
    pub fn threshold(&self) -> f64 {
        self.a_th
    }

    /// Updates applied so far.
    pub fn updates(&self) -> u64 {
        self.k
    }

    /// Whether the worker is stationary at `x` (speed from the previous sample).
    pub fn is_stationary(&self, x: &Vector2<f64>, x_prev: &Vector2<f64>) -> bool {
        self.is_stationary_over(x, x_prev, 1)
    }

    /// Whether the speed from `x_back`, `steps` samples earlier, to `x` is below v_th.
    pub fn is_stationary_over(
        &self,
        x: &Vector2<f64>,
        x_back: &Vector2<f64>,
        steps: usize,
    ) -> bool {
        (x - x_back).norm() / (self.dt_s * steps.max(1) as f64) < self.v_th
    }

    /// Samples over which the speed of eq. 3 is measured on observations.
    pub fn speed_window(&self) -> usize {
        self.speed_window
    }

    /// Eq. 3: the working position the worker is at, if any (speed from the previous sample).
    pub fn estimate(&self, x: &Vector2<f64>, x_prev: &Vector2<f64>) -> Option<usize> {
        self.estimate_over(x, x_prev, 1)
    }

    /// Eq. 3 with the speed measured from `x_back`, `steps` samples earlier.
    pub fn estimate_over(
        &self,
        x: &Vector2<f64>,
        x_back: &Vector2<f64>,
        steps: usize,
    ) -> Option<usize> {
        if !self.is_stationary_over(x, x_back, steps) {
            return None;
        }
        self.nearest_within(x)
    }

    /// The component with the smallest D_M^2 below the threshold (position only).
    pub fn nearest_within(&self, x: &Vector2<f64>) -> Option<usize> {
        self.components
            .iter()
            .enumerate()
            .map(|(i, c)| (i, c.gauss.mahalanobis2(x)))
            .filter(|&(_, d2)| d2 < self.a_th)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// One online EM step on a cycle's stationary samples (Sec. III-A step 3).
    pub fn update(&mut self, samples: &[Vector2<f64>]) -> Result<UpdateStats, WorkingError> {
        if let Some(index) = samples
            .iter()
            .position(|s| !(s.x.is_finite() && s.y.is_finite()))
        {
            return Err(WorkingError::NonFinite { index });
        }
        let eta = ((self.k + 2) as f64).powf(-self.beta);
        let m = self.components.len();
        if samples.is_empty() {
            return Ok(UpdateStats {
                samples: 0,
                eta,
                mean_log_likelihood: f64::NAN,
            });
        }
        let mut s_gamma = vec![0.0; m];
        let mut s_mu = vec![Vector2::zeros(); m];
        let mut resp = vec![0.0; m];
        let mut all_resp = Vec::with_capacity(samples.len() * m);
        let mut ll = 0.0;
        for x in samples {
            for (r, c) in resp.iter_mut().zip(&self.components) {
                *r = c.pi.ln() + c.gauss.log_pdf(x);
            }
            ll += responsibilities(&mut resp);
            for j in 0..m {
                s_gamma[j] += resp[j];
                s_mu[j] += x * resp[j];
            }
            all_resp.extend_from_slice(&resp);
        }
        let n = samples.len() as f64;
        let mut new = self.components.clone();
        for j in 0..m {
            if s_gamma[j] < 1e-9 {
                continue;
            }
            let mu_est = s_mu[j] / s_gamma[j];
            let mut scatter = Matrix2::zeros();
            for (l, x) in samples.iter().enumerate() {
                let d = x - mu_est;
                scatter += d * d.transpose() * all_resp[l * m + j];
            }
            let sigma_est = scatter / s_gamma[j];
            let c = &self.components[j];
            let mu = c.gauss.mean() * (1.0 - eta) + mu_est * eta;
            let sigma = c.gauss.cov() * (1.0 - eta) + sigma_est * eta;
            new[j].pi = c.pi * (1.0 - eta) + (s_gamma[j] / n) * eta;
            new[j].gauss = Gaussian::new(mu, sigma, self.ridge)
                .map_err(|source| WorkingError::Gauss { index: j, source })?;
        }
        let total: f64 = new.iter().map(|c| c.pi).sum();
        for c in &mut new {
            c.pi /= total;
        }
        self.components = new;
        self.k += 1;
        Ok(UpdateStats {
            samples: samples.len(),
            eta,
            mean_log_likelihood: ll / n,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::CellParams;
    use rand::{Rng, SeedableRng};

    fn model() -> (Cell, WorkingPositionModel) {
        let cell = CellParams::default().check().expect("cell");
        let m = WorkingPositionModel::from_cell(&cell).expect("model");
        (cell, m)
    }

    #[test]
    fn estimates_the_task_only_when_stationary_and_near() {
        let (cell, m) = model();
        assert!((m.threshold() - 5.991).abs() < 1e-3);
        let t1 = cell.positions()[1].position;
        let still = t1 + Vector2::new(0.05, 0.0);
        assert_eq!(
            m.estimate(&still, &(still - Vector2::new(0.003, 0.0))),
            Some(1)
        );
        // Walking at 1 m/s through the position: not working there.
        assert_eq!(m.estimate(&still, &(still - Vector2::new(0.03, 0.0))), None);
        // Stationary but 0.3 m away: D^2 = 9 > 5.99.
        let far = t1 + Vector2::new(0.3, 0.0);
        assert_eq!(m.estimate(&far, &far), None);
    }

    #[test]
    fn online_em_moves_means_to_where_people_stand_and_keeps_spd() {
        let (cell, mut m) = model();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let offset = Vector2::new(0.06, -0.04);
        for cycle in 0..15 {
            let mut batch = Vec::new();
            for w in cell.positions() {
                for _ in 0..60 {
                    batch.push(
                        w.position
                            + offset
                            + Vector2::new(rng.gen_range(-0.03..0.03), rng.gen_range(-0.03..0.03)),
                    );
                }
            }
            let s = m.update(&batch).expect("update");
            assert!((s.eta - ((cycle + 2) as f64).powf(-0.8)).abs() < 1e-15);
            for c in m.components() {
                assert!(c.gauss.cov().cholesky().is_some(), "SPD after every update");
            }
        }
        for (c, w) in m.components().iter().zip(cell.positions()) {
            assert!(
                (c.gauss.mean() - (w.position + offset)).norm() < 0.01,
                "{:?}",
                c.gauss.mean()
            );
            // Spread shrinks from sigma_ini = 0.1 m towards the standing spread (~0.017 m).
            assert!(c.gauss.cov()[(0, 0)].sqrt() < 0.06);
        }
        let w: f64 = m.components().iter().map(|c| c.pi).sum();
        assert!((w - 1.0).abs() < 1e-12);
        assert_eq!(m.updates(), 15);
    }

    #[test]
    fn batch_likelihood_rises_over_updates_on_stationary_data() {
        let (cell, mut m) = model();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let batch: Vec<Vector2<f64>> = (0..400)
            .map(|i| {
                cell.positions()[i % 4].position
                    + Vector2::new(rng.gen_range(-0.02..0.02), rng.gen_range(-0.02..0.02))
            })
            .collect();
        let first = m.update(&batch).expect("u").mean_log_likelihood;
        let mut last = first;
        for _ in 0..5 {
            last = m.update(&batch).expect("u").mean_log_likelihood;
        }
        assert!(last > first + 1.0, "{first} -> {last}");
    }

    #[test]
    fn non_finite_samples_are_errors_and_empty_batches_change_nothing() {
        let (_, mut m) = model();
        let before = m.clone();
        assert!(matches!(
            m.update(&[Vector2::new(f64::NAN, 0.0)]),
            Err(WorkingError::NonFinite { index: 0 })
        ));
        m.update(&[]).expect("empty");
        assert_eq!(m.components(), before.components());
    }
}
