//! Gaussian primitives (pure): Cholesky-based log-density and squared
//! Mahalanobis distance, chi-square thresholds a_th,m(alpha), and log-sum-exp
//! responsibilities. Fixed-size nalgebra types, so nothing allocates.
//!
//! # Ridge
//!
//! Covariances of position histories are badly conditioned (positions 30 ms
//! apart are nearly collinear). [`Gaussian::new`] symmetrises the covariance
//! and adds `ridge` (m^2) to its diagonal before the Cholesky factorisation; a
//! matrix that is still not positive definite is an error, never a NaN.

use nalgebra::{SMatrix, SVector};
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// Why a Gaussian or threshold could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GaussError {
    /// The covariance is not symmetric positive definite even with the ridge.
    #[error("covariance is not positive definite (even with a ridge of {ridge:e}); smallest diagonal {min_diag:e}")]
    NotSpd {
        /// Ridge that was added.
        ridge: f64,
        /// Smallest diagonal entry.
        min_diag: f64,
    },
    /// Mean or covariance has a NaN or infinity.
    #[error("mean or covariance is not finite")]
    NonFinite,
    /// A chi-square threshold was asked for with bad arguments.
    #[error(
        "chi-square threshold needs dof >= 1 and 0 < alpha < 1 (got dof {dof}, alpha {alpha})"
    )]
    BadThreshold {
        /// Degrees of freedom.
        dof: usize,
        /// Upper significance probability.
        alpha: f64,
    },
}

/// a_th,m(alpha): the (1 - alpha) quantile of the chi-square distribution with
/// `dof` degrees of freedom (5.99 for 2-D at alpha = 0.05, 15.51 for 8-D).
pub fn chi2_threshold(dof: usize, alpha: f64) -> Result<f64, GaussError> {
    if dof == 0 || !(alpha > 0.0 && alpha < 1.0) {
        return Err(GaussError::BadThreshold { dof, alpha });
    }
    let d = ChiSquared::new(dof as f64).map_err(|_| GaussError::BadThreshold { dof, alpha })?;
    Ok(d.inverse_cdf(1.0 - alpha))
}

/// ln(sum exp(v)), stable for very negative values; -inf for an empty slice.
pub fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Turns per-component log joint densities ln(pi_m N_m(x)) into
/// responsibilities in place (they sum to 1); returns ln p(x).
/// All -inf (x impossible under every component) gives uniform responsibilities.
pub fn responsibilities(log_joint: &mut [f64]) -> f64 {
    // One exp per component: e_m = exp(v_m - max), then e_m / sum e. A
    // component more than RESPONSIBILITY_CUTOFF below the largest gets 0
    // without an exp (its share is below 1e-26).
    let m = log_joint.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        let u = 1.0 / log_joint.len().max(1) as f64;
        log_joint.iter_mut().for_each(|r| *r = u);
        return m;
    }
    let mut sum = 0.0;
    for r in log_joint.iter_mut() {
        let d = *r - m;
        *r = if d < -RESPONSIBILITY_CUTOFF {
            0.0
        } else {
            d.exp()
        };
        sum += *r;
    }
    let inv = 1.0 / sum;
    log_joint.iter_mut().for_each(|r| *r *= inv);
    m + sum.ln()
}

/// Log-density gap below the best component beyond which
/// [`responsibilities`] sets a component's share to 0 (exp(-60) ~ 1e-26).
pub const RESPONSIBILITY_CUTOFF: f64 = 60.0;

/// A multivariate normal N(mean, cov) of fixed dimension N with its Cholesky factor.
///
/// # Example
/// ```
/// use coworker::gauss::Gaussian;
/// use nalgebra::{Matrix2, Vector2};
/// let g = Gaussian::new(Vector2::zeros(), Matrix2::identity() * 4.0, 0.0).unwrap();
/// assert!((g.mahalanobis2(&Vector2::new(2.0, 0.0)) - 1.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian<const N: usize> {
    mean: SVector<f64, N>,
    cov: SMatrix<f64, N, N>,
    /// Inverse of the lower Cholesky factor L of `cov` (lower triangular):
    /// D_M^2 = |L^-1 (x - mu)|^2 as independent dot products, without the
    /// serial chain and the divisions of a forward substitution.
    chol_inv: SMatrix<f64, N, N>,
    /// ln det(cov).
    log_det: f64,
}

impl<const N: usize> Gaussian<N> {
    /// Builds N(mean, cov + ridge I) after symmetrising `cov`.
    pub fn new(
        mean: SVector<f64, N>,
        cov: SMatrix<f64, N, N>,
        ridge: f64,
    ) -> Result<Self, GaussError> {
        if mean.iter().chain(cov.iter()).any(|v| !v.is_finite()) || !ridge.is_finite() {
            return Err(GaussError::NonFinite);
        }
        let mut c = (cov + cov.transpose()) * 0.5;
        for i in 0..N {
            c[(i, i)] += ridge;
        }
        let Some(ch) = c.cholesky() else {
            return Err(GaussError::NotSpd {
                ridge,
                min_diag: (0..N).map(|i| c[(i, i)]).fold(f64::INFINITY, f64::min),
            });
        };
        let chol = ch.l();
        let log_det = 2.0 * (0..N).map(|i| chol[(i, i)].ln()).sum::<f64>();
        let chol_inv = chol
            .solve_lower_triangular(&SMatrix::<f64, N, N>::identity())
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or(GaussError::NotSpd {
                ridge,
                min_diag: (0..N).map(|i| c[(i, i)]).fold(f64::INFINITY, f64::min),
            })?;
        Ok(Self {
            mean,
            cov: c,
            chol_inv,
            log_det,
        })
    }

    /// The mean.
    pub fn mean(&self) -> &SVector<f64, N> {
        &self.mean
    }

    /// The covariance (symmetrised, ridge included).
    pub fn cov(&self) -> &SMatrix<f64, N, N> {
        &self.cov
    }

    /// ln det(cov).
    pub fn log_det(&self) -> f64 {
        self.log_det
    }

    /// Squared Mahalanobis distance (x - mu)^T cov^-1 (x - mu) = |L^-1 (x - mu)|^2.
    #[inline]
    pub fn mahalanobis2(&self, x: &SVector<f64, N>) -> f64 {
        let y = x - self.mean;
        let mut d2 = 0.0;
        for i in 0..N {
            let mut z = 0.0;
            for j in 0..=i {
                z += self.chol_inv[(i, j)] * y[j];
            }
            d2 += z * z;
        }
        d2
    }

    /// ln N(x | mean, cov).
    pub fn log_pdf(&self, x: &SVector<f64, N>) -> f64 {
        -0.5 * (N as f64 * (2.0 * std::f64::consts::PI).ln() + self.log_det + self.mahalanobis2(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};
    use proptest::prelude::*;

    #[test]
    fn chi_square_thresholds_of_the_paper() {
        assert!((chi2_threshold(2, 0.05).expect("ok") - 5.991).abs() < 1e-3);
        assert!((chi2_threshold(8, 0.05).expect("ok") - 15.507).abs() < 1e-3);
        assert!((chi2_threshold(10, 0.05).expect("ok") - 18.307).abs() < 1e-3);
        assert!(chi2_threshold(0, 0.05).is_err());
        assert!(chi2_threshold(2, 1.0).is_err());
        assert!(chi2_threshold(2, 0.0).is_err());
    }

    #[test]
    fn known_answers_by_hand() {
        // Identity at (1, 0): D^2 = 1, ln p = -ln(2 pi) - 1/2.
        let g = Gaussian::new(Vector2::zeros(), Matrix2::identity(), 0.0).expect("spd");
        let x = Vector2::new(1.0, 0.0);
        assert!((g.mahalanobis2(&x) - 1.0).abs() < 1e-15);
        assert!((g.log_pdf(&x) - (-(2.0 * std::f64::consts::PI).ln() - 0.5)).abs() < 1e-14);
        // diag(4, 1) at (2, 1): D^2 = 1 + 1 = 2, ln det = ln 4.
        let g =
            Gaussian::new(Vector2::zeros(), Matrix2::new(4.0, 0.0, 0.0, 1.0), 0.0).expect("spd");
        assert!((g.mahalanobis2(&Vector2::new(2.0, 1.0)) - 2.0).abs() < 1e-14);
        assert!((g.log_det() - 4f64.ln()).abs() < 1e-14);
    }

    #[test]
    fn singular_covariance_needs_the_ridge() {
        let c = Matrix2::new(1.0, 1.0, 1.0, 1.0);
        assert!(matches!(
            Gaussian::new(Vector2::zeros(), c, 0.0),
            Err(GaussError::NotSpd { .. })
        ));
        let g = Gaussian::new(Vector2::zeros(), c, 1e-6).expect("ridge makes it SPD");
        assert!(g.log_pdf(&Vector2::new(0.1, 0.1)).is_finite());
        assert!(matches!(
            Gaussian::new(Vector2::new(f64::NAN, 0.0), Matrix2::identity(), 0.0),
            Err(GaussError::NonFinite)
        ));
    }

    #[test]
    fn log_sum_exp_is_stable() {
        assert!((log_sum_exp(&[-1000.0, -1000.0]) - (-1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[]), f64::NEG_INFINITY);
        let mut r = [f64::NEG_INFINITY; 3];
        responsibilities(&mut r);
        assert_eq!(r, [1.0 / 3.0; 3]);
    }

    fn spd4() -> impl Strategy<Value = SMatrix<f64, 4, 4>> {
        proptest::collection::vec(-1.0f64..1.0, 16).prop_map(|v| {
            let a = SMatrix::<f64, 4, 4>::from_iterator(v);
            a * a.transpose() + SMatrix::<f64, 4, 4>::identity() * 0.05
        })
    }

    proptest! {
        #[test]
        fn mahalanobis_matches_brute_force_inverse(c in spd4(), x in proptest::collection::vec(-3.0f64..3.0, 4)) {
            let g = Gaussian::new(SVector::<f64, 4>::zeros(), c, 0.0).expect("spd");
            let x = SVector::<f64, 4>::from_iterator(x);
            let brute = (x.transpose() * c.try_inverse().expect("invertible") * x)[0];
            prop_assert!((g.mahalanobis2(&x) - brute).abs() <= 1e-8 * (1.0 + brute));
            prop_assert!((g.log_det() - c.determinant().ln()).abs() < 1e-8);
        }

        #[test]
        fn responsibilities_sum_to_one(v in proptest::collection::vec(-800.0f64..50.0, 1..20)) {
            let mut r = v.clone();
            let lse = responsibilities(&mut r);
            prop_assert!(lse.is_finite());
            prop_assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            prop_assert!(r.iter().all(|x| (0.0..=1.0).contains(x)));
            // Against the textbook exp(v - ln sum exp v), term by term (to
            // the textbook's own rounding: v - l carries an error of an ulp
            // of |v|, which exp turns into a relative one).
            let l = log_sum_exp(&v);
            prop_assert!((lse - l).abs() <= 1e-12 * (1.0 + l.abs()));
            for (ri, vi) in r.iter().zip(&v) {
                let t = (vi - l).exp();
                prop_assert!((ri - t).abs() <= 1e-15 * (1.0 + vi.abs()), "{ri} vs {t}");
            }
        }
    }
}
