//! A dense unscented Kalman filter in f64 for small host-side filters: scaled sigma points,
//! a random-walk prediction and the unscented measurement update, with each sigma point
//! projected into the parameters' valid box before the measurement model sees it. (The
//! assist UKF was this filter; it now runs in f32 as a kernel and its twin,
//! [`super::assist_row`]. The assist particle filter uses [`cholesky`].)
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

/// A Gaussian belief: mean `[n]` and covariance `[n, n]` row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Gauss {
    pub mean: Vec<f64>,
    pub cov: Vec<f64>,
}

impl Gauss {
    /// Independent components with the given means and standard deviations.
    pub fn diagonal(mean: &[f64], std: &[f64]) -> Self {
        let n = mean.len();
        let mut cov = vec![0.0; n * n];
        for i in 0..n {
            cov[i * n + i] = std[i] * std[i];
        }
        Self {
            mean: mean.to_vec(),
            cov,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    pub fn std(&self, i: usize) -> f64 {
        self.cov[i * self.dim() + i].max(0.0).sqrt()
    }

    /// Random-walk prediction: P += diag(q²).
    pub fn diffuse(&mut self, q: &[f64]) {
        let n = self.dim();
        for i in 0..n {
            self.cov[i * n + i] += q[i] * q[i];
        }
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

/// Solves L·Lᵀ·x = b in place for a lower Cholesky factor `l`.
fn cho_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation {
    /// Normalised innovation squared, (y − ȳ)ᵀ S⁻¹ (y − ȳ).
    pub nis: f64,
}

/// The unscented measurement update of `g` with observation `y` (noise variances `r`) under
/// the model `h`; `project` maps a sigma point into the valid region before `h` sees it
/// (the mean is projected after the update too). Fails, leaving `g` unchanged, when P or
/// the innovation covariance is not positive definite.
pub fn update(
    g: &mut Gauss,
    s: &Scaling,
    h: impl Fn(&[f64]) -> Vec<f64>,
    project: impl Fn(&mut [f64]),
    y: &[f64],
    r: &[f64],
) -> Option<Innovation> {
    let n = g.dim();
    let m = y.len();
    let (lambda, w0m, w0c, wi) = s.weights(n);
    let l = cholesky(&g.cov, n)?;
    let c = (n as f64 + lambda).sqrt();
    let mut chi = Vec::with_capacity(2 * n + 1);
    chi.push(g.mean.clone());
    for sign in [1.0, -1.0] {
        for i in 0..n {
            chi.push(
                (0..n)
                    .map(|k| g.mean[k] + sign * c * l[k * n + i])
                    .collect(),
            );
        }
    }
    for x in chi.iter_mut() {
        project(x);
    }
    let ys: Vec<Vec<f64>> = chi.iter().map(|x| h(x)).collect();
    let wm = |k: usize| if k == 0 { w0m } else { wi };
    let wc = |k: usize| if k == 0 { w0c } else { wi };
    let mut xbar = vec![0.0; n];
    let mut ybar = vec![0.0; m];
    for (k, (x, yk)) in chi.iter().zip(&ys).enumerate() {
        for i in 0..n {
            xbar[i] += wm(k) * x[i];
        }
        for i in 0..m {
            ybar[i] += wm(k) * yk[i];
        }
    }
    let mut syy = vec![0.0; m * m];
    let mut sxy = vec![0.0; n * m];
    for (k, (x, yk)) in chi.iter().zip(&ys).enumerate() {
        for i in 0..m {
            let di = yk[i] - ybar[i];
            for j in 0..m {
                syy[i * m + j] += wc(k) * di * (yk[j] - ybar[j]);
            }
            for a in 0..n {
                sxy[a * m + i] += wc(k) * (x[a] - xbar[a]) * di;
            }
        }
    }
    for i in 0..m {
        syy[i * m + i] += r[i];
    }
    let ls = cholesky(&syy, m)?;
    // K = Sxy S⁻¹, row by row (S symmetric).
    let mut gain = vec![0.0; n * m];
    for a in 0..n {
        let mut row = sxy[a * m..(a + 1) * m].to_vec();
        cho_solve(&ls, m, &mut row);
        gain[a * m..(a + 1) * m].copy_from_slice(&row);
    }
    let nu: Vec<f64> = (0..m).map(|i| y[i] - ybar[i]).collect();
    let mut white = nu.clone();
    cho_solve(&ls, m, &mut white);
    let nis: f64 = nu.iter().zip(&white).map(|(a, b)| a * b).sum();
    let mut mean: Vec<f64> = (0..n)
        .map(|a| xbar[a] + (0..m).map(|i| gain[a * m + i] * nu[i]).sum::<f64>())
        .collect();
    project(&mut mean);
    // P − K S Kᵀ = P − K Sxyᵀ, symmetrised.
    let mut cov = g.cov.clone();
    for a in 0..n {
        for b in 0..n {
            let kc: f64 = (0..m).map(|i| gain[a * m + i] * sxy[b * m + i]).sum();
            cov[a * n + b] -= kc;
        }
    }
    for a in 0..n {
        for b in 0..a {
            let v = 0.5 * (cov[a * n + b] + cov[b * n + a]);
            cov[a * n + b] = v;
            cov[b * n + a] = v;
        }
    }
    cholesky(&cov, n)?;
    g.mean = mean;
    g.cov = cov;
    Some(Innovation { nis })
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Scaling = Scaling {
        alpha: 1.0,
        beta: 2.0,
        kappa: 0.0,
    };

    #[test]
    fn linear_model_matches_the_kalman_filter() {
        // x ~ N([1, -2], diag(4, 1)), y = x0 + 2 x1 + v, v ~ N(0, 0.5).
        let mut g = Gauss::diagonal(&[1.0, -2.0], &[2.0, 1.0]);
        let y = [0.7];
        update(&mut g, &S, |x| vec![x[0] + 2.0 * x[1]], |_| {}, &y, &[0.5]).unwrap();
        // Kalman: H = [1, 2], S = 4 + 4 + 0.5 = 8.5, K = [4, 2] / 8.5.
        let nu = 0.7 - (1.0 - 4.0);
        let k = [4.0 / 8.5, 2.0 / 8.5];
        assert!((g.mean[0] - (1.0 + k[0] * nu)).abs() < 1e-12);
        assert!((g.mean[1] - (-2.0 + k[1] * nu)).abs() < 1e-12);
        assert!((g.cov[0] - (4.0 - k[0] * 4.0)).abs() < 1e-12);
        assert!((g.cov[1] - (-k[0] * 2.0)).abs() < 1e-12);
        assert!((g.cov[3] - (1.0 - k[1] * 2.0)).abs() < 1e-12);
    }

    #[test]
    fn a_quadratic_model_converges_and_projection_holds() {
        // y = x², x > 0 known: from 200 noisy looks at x = 0.7 the estimate lands near 0.7.
        let mut g = Gauss::diagonal(&[0.3], &[0.3]);
        let mut state = 12345u64;
        for _ in 0..200 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = ((state >> 11) as f64) / (1u64 << 53) as f64 - 0.5;
            let y = 0.49 + 0.02 * u;
            update(
                &mut g,
                &S,
                |x| vec![x[0] * x[0]],
                |x| x[0] = x[0].clamp(0.01, 2.0),
                &[y],
                &[0.0004 / 12.0 * 4.0],
            )
            .unwrap();
            assert!(g.mean[0] >= 0.01);
        }
        assert!((g.mean[0] - 0.7).abs() < 0.01, "{}", g.mean[0]);
        assert!(g.std(0) < 0.01);
    }

    #[test]
    fn a_singular_covariance_is_refused_and_leaves_the_belief() {
        let mut g = Gauss {
            mean: vec![0.0, 0.0],
            cov: vec![1.0, 1.0, 1.0, 1.0],
        };
        let before = g.clone();
        assert!(update(&mut g, &S, |x| vec![x[0]], |_| {}, &[1.0], &[1.0]).is_none());
        assert_eq!(g, before);
    }
}
