//! Sigma-point scaling and a dense Cholesky factor for the assist filters (f64, host).
//! The assist UKF runs in f32 as a kernel and its twin ([`crate::sysid::assist::ukf::row`]), from the
//! weights [`Scaling::weights`] gives; the assist particle filter factors its cloud's
//! covariance with [`cholesky`].
//!
//! Sigma points: χ₀ = x̄, χ±ᵢ = x̄ ± √(n + λ)·Lᵢ (L the Cholesky factor of P, λ = α²(n + κ) − n),
//! weights W₀ᵐ = λ/(n + λ), W₀ᶜ = W₀ᵐ + 1 − α² + β, Wᵢ = 1/(2(n + λ)).

use crate::error::{Error, Result};

/// Sigma-point scaling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scaling {
    pub alpha: f64,
    pub beta: f64,
    pub kappa: f64,
}

impl Scaling {
    pub fn validate(&self) -> Result<()> {
        let ok = self.alpha.is_finite()
            && self.alpha > 0.0
            && self.beta.is_finite()
            && self.kappa.is_finite();
        if !ok {
            return Err(Error::config(
                "ukf",
                format!(
                    "sigma-point scaling α = {}, β = {}, κ = {} must be finite with α > 0",
                    self.alpha, self.beta, self.kappa
                ),
            ));
        }
        Ok(())
    }

    /// λ, and the mean and covariance weights (W₀ᵐ, W₀ᶜ, Wᵢ) for dimension `n`.
    pub fn weights(&self, n: usize) -> (f64, f64, f64, f64) {
        let n = n as f64;
        let lambda = self.alpha * self.alpha * (n + self.kappa) - n;
        let w0m = lambda / (n + lambda);
        let w0c = w0m + 1.0 - self.alpha * self.alpha + self.beta;
        (lambda, w0m, w0c, 0.5 / (n + lambda))
    }
}

/// Lower Cholesky factor of the `[n, n]` matrix `a`, or None if it is not positive definite.
pub fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if !(s > 0.0) || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_factors_a_positive_definite_matrix_and_refuses_a_singular_one() {
        let a = [4.0, 2.0, 0.4, 2.0, 5.0, 1.0, 0.4, 1.0, 3.0];
        let l = cholesky(&a, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let llt: f64 = (0..3).map(|k| l[i * 3 + k] * l[j * 3 + k]).sum();
                assert!((llt - a[i * 3 + j]).abs() < 1e-12, "({i}, {j})");
                if j > i {
                    assert_eq!(l[i * 3 + j], 0.0);
                }
            }
        }
        assert!(cholesky(&[1.0, 1.0, 1.0, 1.0], 2).is_none());
        assert!(cholesky(&[1.0, 0.0, 0.0, f64::NAN], 2).is_none());
    }

    #[test]
    fn the_weights_sum_to_one() {
        let s = Scaling {
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
        };
        let (lambda, w0m, _, wi) = s.weights(5);
        assert_eq!(lambda, 0.0);
        assert!((w0m + 10.0 * wi - 1.0).abs() < 1e-15);
    }
}
