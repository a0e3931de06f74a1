//! The assist env's particle filter, for comparison with its UKF ([`super::assist_ukf`]):
//! the same five parameters x = (strength, limit_scale, tremor1, tremor2, tremor3) as a
//! random walk, the same model of a step (the env's own human sub-steps, [`predict_step`])
//! and the same measurement noise ([`AssistFilterModel`]); `particles` particles per env.
//!
//! Each 0.1 s row:
//! 1. every particle takes its random-walk step and is projected into the valid box (ℓ at
//!    least the lower bound the unclamped commands so far give);
//! 2. the Gaussian likelihood of the measured (q, q̇), **tempered** (progressive
//!    correction): a stage takes the largest share β of what is left of the likelihood that
//!    keeps the effective sample size (Σw)²/Σw² at `ess_frac·particles` (bisection), then
//!    resamples and spreads the cloud, whose likelihood is then taken anew; at most
//!    `max_stages` stages, the last takes the rest. Without it the first rows (a 5-D prior
//!    against 0.5° angle noise) leave one particle, and the cloud sticks at the best of its
//!    prior draws (tried: strength RMSE 0.14, tremor 2–5°, 200 envs, 10 s);
//! 3. the targets: a clamped command reads ℓ to σ = `target_sigma`/span (algebraic, as in
//!    the UKF). Weighting by so sharp a reading would also leave one particle, so ℓ is
//!    *drawn* from the reading instead (the precision-weighted mean over the clamped
//!    joints, its variance), every particle anew, weights untouched. An unclamped command
//!    raises the bound;
//! 4. a cloud whose effective sample size is still below the threshold resamples.
//!
//! Resampling is systematic, followed by Liu and West's kernel shrinkage (discount δ): xᵢ ←
//! a·x_src + (1 − a)·x̄ + h·L·ε, a = (3δ − 1)/(2δ), h² = 1 − a², x̄ and L·Lᵀ the cloud's
//! weighted mean and covariance before the resampling, so the cloud keeps its mean and
//! covariance and the copies spread apart along the directions the cloud is spread in.
//!
//! Defaults: 128 particles, threshold half of them, 16 stages, δ = 0.5 (a = 0.5, h = 0.87:
//! the copies keep half of their own offset from the mean, the rest is drawn anew). The
//! usual δ ≈ 0.98 leaves the cloud where its first rows put it. General impairments, 200
//! envs, 10 s, RMSE of strength / tremor1..3 (rad): δ = 0.98: 0.087 / 0.048, 0.021, 0.051;
//! 0.9: 0.029 / 0.018, 0.014, 0.025; 0.7: 0.015 / 0.011, 0.010, 0.016; 0.5: 0.013 / 0.010,
//! 0.008, 0.013; 0.4: 0.012 / 0.011, 0.009, 0.014 (the UKF: 0.005 / 0.003, 0.002, 0.008).
//! A wider prior made it worse (× 1.5 on the prior std: strength 0.13 at δ = 0.98).
//!
//! Random draws: under `RngKey::new(seed, global env, row)` (row: rows the filter consumed
//! since it was made, never reset), streams `ESTIMATOR + …`: i·5 + j the walk of particle
//! i's parameter j; 5P + i its ℓ draw from a clamped reading; 6P + i·5 + j its prior draw at
//! a reset; 11P + s·(5P + 1) + i·5 + j its jitter at resampling s of the row, and
//! 11P + s·(5P + 1) + 5P that resampling's offset.

use crate::env::assist::model::Consts;
use crate::env::rng::{streams, RngKey};
use crate::env::VecEnv;
use crate::error::{Error, Result};
use crate::sysid::assist_ukf::{
    check_batch, predict_step, project, read_row, recorded_rows, run_rows, AssistFilterModel,
    AssistNoise, Row, N, NAMES,
};
use crate::sysid::pf::MAX_PARTICLES;
use crate::sysid::unscented::cholesky;
use crate::sysid::{check_envs, Estimate, Estimator, Method};

/// The particle filter's tuning.
#[derive(Clone, Debug, PartialEq)]
pub struct AssistPfConfig {
    /// Particles per env.
    pub particles: u32,
    /// Resample when the effective sample size falls below this fraction of the particles.
    pub ess_frac: f64,
    /// Liu–West discount δ ∈ (1/3, 1]: 1 copies the resampled particles unchanged, 0.5
    /// keeps half of each copy's offset from the mean.
    pub discount: f64,
    /// Most tempering stages per row (the last takes what is left of the likelihood).
    pub max_stages: u32,
    pub model: AssistFilterModel,
}

impl Default for AssistPfConfig {
    fn default() -> Self {
        Self {
            particles: 128,
            ess_frac: 0.5,
            discount: 0.5,
            max_stages: 16,
            model: AssistFilterModel::default(),
        }
    }
}

impl AssistPfConfig {
    pub fn validate(&self) -> Result<()> {
        if self.particles == 0 || self.particles > MAX_PARTICLES {
            return Err(Error::config(
                "pf.particles",
                format!(
                    "{} particles: need 1..={MAX_PARTICLES} per env",
                    self.particles
                ),
            ));
        }
        if !(self.ess_frac > 0.0 && self.ess_frac <= 1.0) {
            return Err(Error::config(
                "pf.ess_frac",
                format!("{} must lie in (0, 1]", self.ess_frac),
            ));
        }
        if !(self.discount > 1.0 / 3.0 && self.discount <= 1.0) {
            return Err(Error::config(
                "pf.discount",
                format!("{} must lie in (1/3, 1]", self.discount),
            ));
        }
        if self.max_stages == 0 || self.max_stages > 64 {
            return Err(Error::config(
                "pf.max_stages",
                format!("{} stages: need 1..=64", self.max_stages),
            ));
        }
        self.model.validate()
    }

    /// Liu–West's shrinkage a and kernel width h.
    fn shrinkage(&self) -> (f64, f64) {
        let a = (3.0 * self.discount - 1.0) / (2.0 * self.discount);
        (a, (1.0 - a * a).max(0.0).sqrt())
    }
}

/// One env's cloud.
#[derive(Clone, Debug)]
struct Lane {
    parts: Vec<[f64; N]>,
    /// Normalised log weights.
    logw: Vec<f64>,
    q_prev: [f32; 3],
    /// Rows since the reset (the tremor's sign).
    step: u32,
    /// Rows since the filter was made (the RNG counter).
    rows: u32,
    l_min: f64,
}

/// The host-side assist particle filter over a batch.
pub struct AssistPf {
    consts: Consts,
    cfg: AssistPfConfig,
    noise: AssistNoise,
    seed: u64,
    env_offset: u32,
    lanes: Vec<Lane>,
}

/// Weighted mean and covariance `[N, N]` of a cloud.
fn moments(parts: &[[f64; N]], logw: &[f64]) -> ([f64; N], [f64; N * N]) {
    let mut m = [0.0; N];
    for (x, &lw) in parts.iter().zip(logw) {
        let w = lw.exp();
        for j in 0..N {
            m[j] += w * x[j];
        }
    }
    let mut cov = [0.0; N * N];
    for (x, &lw) in parts.iter().zip(logw) {
        let w = lw.exp();
        for i in 0..N {
            for j in 0..=i {
                cov[i * N + j] += w * (x[i] - m[i]) * (x[j] - m[j]);
            }
        }
    }
    for i in 0..N {
        for j in 0..i {
            cov[j * N + i] = cov[i * N + j];
        }
    }
    (m, cov)
}

/// A lower factor L of `cov` (L·Lᵀ = cov): Cholesky, with a jitter of 1e-12 on the diagonal
/// for a cloud that has collapsed onto fewer dimensions.
fn factor(cov: &[f64; N * N]) -> [f64; N * N] {
    let mut a = *cov;
    for i in 0..N {
        a[i * N + i] += 1e-12;
    }
    match cholesky(&a, N) {
        Some(l) => std::array::from_fn(|k| l[k]),
        // Not positive definite even so: the diagonal alone.
        None => std::array::from_fn(|k| {
            let (i, j) = (k / N, k % N);
            if i == j {
                a[k].max(0.0).sqrt()
            } else {
                0.0
            }
        }),
    }
}

/// Systematic resampling with offset `u0` ∈ [0, 1): the source particle of each of the
/// P new ones, the first whose cumulative weight exceeds (u0 + k)/P.
fn systematic_sources(logw: &[f64], u0: f64) -> Vec<usize> {
    let np = logw.len();
    let mut src = Vec::with_capacity(np);
    let mut j = 0;
    let mut cdf = logw[0].exp();
    for k in 0..np {
        let u = (u0 + k as f64) / np as f64;
        while cdf <= u && j + 1 < np {
            j += 1;
            cdf += logw[j].exp();
        }
        src.push(j);
    }
    src
}

impl AssistPf {
    pub fn new(
        env: &dyn VecEnv,
        consts: Consts,
        cfg: AssistPfConfig,
        noise: AssistNoise,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        let np = cfg.particles as usize;
        check_batch(
            env,
            "particle filter",
            (std::mem::size_of::<Lane>() + np * 8 * (N + 1)) as u64,
        )?;
        let mut pf = Self {
            lanes: Vec::new(),
            consts,
            cfg,
            noise,
            seed,
            env_offset: env_offset as u32,
        };
        pf.lanes = (0..env.num_envs())
            .map(|e| {
                let mut lane = Lane {
                    parts: vec![[0.0; N]; np],
                    logw: vec![-(np as f64).ln(); np],
                    q_prev: consts.rest,
                    step: 0,
                    rows: 0,
                    l_min: 0.0,
                };
                pf.draw_prior(e, &mut lane);
                lane
            })
            .collect();
        Ok(pf)
    }

    fn key(&self, env: usize, lane: &Lane) -> RngKey {
        RngKey::new(self.seed, self.env_offset + env as u32, lane.rows)
    }

    /// Puts `lane` back to the prior: particles drawn from it, equal weights.
    fn draw_prior(&self, env: usize, lane: &mut Lane) {
        let np = lane.parts.len();
        let key = self.key(env, lane);
        let base = streams::ESTIMATOR + 6 * np as u32;
        let m = &self.cfg.model;
        for (i, x) in lane.parts.iter_mut().enumerate() {
            for j in 0..N {
                let z = key.normal(base + (i * N + j) as u32) as f64;
                x[j] = m.prior_mean[j] + m.prior_std[j] * z;
            }
            project(x, 0.0);
        }
        lane.logw.fill(-(np as f64).ln());
        lane.q_prev = self.consts.rest;
        lane.step = 0;
        lane.l_min = 0.0;
    }

    /// The log likelihood of the measured (q, q̇) of row `o` at every particle.
    fn log_likelihood(&self, lane: &Lane, o: &Row, out: &mut Vec<f64>) {
        out.clear();
        out.extend(lane.parts.iter().map(|x| {
            let yp = predict_step(&self.consts, x, lane.q_prev, o.ht, o.sign);
            let d2: f64 = (0..6).map(|k| (o.y[k] - yp[k]).powi(2) / o.r[k]).sum();
            -0.5 * d2
        }));
    }

    /// Resamples `lane` systematically and spreads the copies by Liu–West's kernel; the
    /// draws of stage `stage` of the row.
    fn resample(&self, lane: &mut Lane, key: &RngKey, stage: u32) {
        let np = lane.parts.len() as u32;
        let base = streams::ESTIMATOR + 11 * np + stage * (5 * np + 1);
        let (mean, cov) = moments(&lane.parts, &lane.logw);
        let l = factor(&cov);
        let src = systematic_sources(&lane.logw, key.uniform(base + 5 * np) as f64);
        let old = lane.parts.clone();
        let (a, h) = self.cfg.shrinkage();
        for (i, x) in lane.parts.iter_mut().enumerate() {
            let z: [f64; N] = std::array::from_fn(|j| key.normal(base + (i * N + j) as u32) as f64);
            for j in 0..N {
                let lz: f64 = (0..=j).map(|k| l[j * N + k] * z[k]).sum();
                x[j] = a * old[src[i]][j] + (1.0 - a) * mean[j] + h * lz;
            }
            project(x, lane.l_min);
        }
        lane.logw.fill(-(np as f64).ln());
    }

    /// Runs one measurement row through env `env`'s cloud.
    fn step_lane(&self, env: usize, lane: &mut Lane, row: &[f32]) {
        let c = &self.consts;
        let m = &self.cfg.model;
        let np = lane.parts.len();
        let key = self.key(env, lane);
        let o = read_row(c, &self.noise, m, row, lane.step);
        // 1: walk and project.
        for (i, x) in lane.parts.iter_mut().enumerate() {
            for j in 0..N {
                x[j] += m.walk_std[j] * key.normal(streams::ESTIMATOR + (i * N + j) as u32) as f64;
            }
            project(x, lane.l_min);
        }
        // 2: weigh by (q, q̇), tempered: each stage takes the largest share β of the
        // remaining likelihood that keeps the effective sample size at its threshold, then
        // resamples and spreads the cloud, whose likelihood is then taken anew.
        let ess_min = self.cfg.ess_frac * np as f64;
        let mut ll = Vec::with_capacity(np);
        let mut left = if o.y.iter().all(|v| v.is_finite()) {
            1.0
        } else {
            0.0
        };
        let mut stage = 0;
        while left > 0.0 {
            self.log_likelihood(lane, &o, &mut ll);
            let last = stage + 1 >= self.cfg.max_stages;
            let beta = if last || ess(|i| lane.logw[i] + left * ll[i], np) >= ess_min {
                left
            } else {
                // ESS falls with β: bisect for the threshold.
                let (mut lo, mut hi) = (0.0, left);
                for _ in 0..30 {
                    let mid = 0.5 * (lo + hi);
                    if ess(|i| lane.logw[i] + mid * ll[i], np) >= ess_min {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                lo.max(left * 1e-6)
            };
            for (lw, l) in lane.logw.iter_mut().zip(&ll) {
                *lw += beta * l;
            }
            normalise(&mut lane.logw);
            left -= beta;
            if left > 0.0 {
                self.resample(lane, &key, stage);
            }
            stage += 1;
        }
        // 3: the targets.
        let (mut prec, mut wsum) = (0.0, 0.0);
        for t in o.targets.iter().flatten() {
            if t.clamped {
                prec += 1.0 / t.var;
                wsum += t.ratio / t.var;
            } else {
                lane.l_min = lane.l_min.max(t.ratio);
            }
        }
        let reading = (prec > 0.0).then(|| (wsum / prec, (1.0 / prec).sqrt()));
        for (i, x) in lane.parts.iter_mut().enumerate() {
            if let Some((mean, sd)) = reading {
                let z = key.normal(streams::ESTIMATOR + (N * np + i) as u32) as f64;
                x[1] = mean + sd * z;
            }
            project(x, lane.l_min);
        }
        // 4: a cloud left degenerate resamples.
        if ess(|i| lane.logw[i], np) < ess_min {
            self.resample(lane, &key, stage);
        }
        lane.q_prev = o.q;
        lane.step += 1;
        lane.rows = lane.rows.wrapping_add(1);
    }
}

/// Normalises log weights in place; all of them −∞ or NaN gives equal weights.
fn normalise(logw: &mut [f64]) {
    let lmax = logw.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if lmax.is_finite() {
        let sum: f64 = logw.iter().map(|lw| (lw - lmax).exp()).sum();
        let shift = lmax + sum.ln();
        logw.iter_mut().for_each(|lw| *lw -= shift);
    } else {
        let w = -(logw.len() as f64).ln();
        logw.fill(w);
    }
}

/// The effective sample size (Σw)²/Σw² of the `n` log weights `lw(i)` (not normalised).
fn ess(lw: impl Fn(usize) -> f64, n: usize) -> f64 {
    let lmax = (0..n).map(&lw).fold(f64::NEG_INFINITY, f64::max);
    if !lmax.is_finite() {
        return 0.0;
    }
    let (mut s, mut s2) = (0.0, 0.0);
    for i in 0..n {
        let w = (lw(i) - lmax).exp();
        s += w;
        s2 += w * w;
    }
    s * s / s2
}

impl Estimator for AssistPf {
    fn method(&self) -> Method {
        Method::Pf
    }

    fn names(&self) -> Vec<String> {
        NAMES.iter().map(|s| s.to_string()).collect()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.lanes.len())?;
        let mut lanes = std::mem::take(&mut self.lanes);
        for &e in envs {
            self.draw_prior(e, &mut lanes[e]);
        }
        self.lanes = lanes;
        Ok(())
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let m = recorded_rows(env, self.lanes.len(), rows)?;
        let mut lanes = std::mem::take(&mut self.lanes);
        run_rows(&mut lanes, &m, rows, |e, lane, row| {
            self.step_lane(e, lane, row)
        });
        self.lanes = lanes;
        Ok(())
    }

    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let n = self.lanes.len();
        let mut mean = Vec::with_capacity(n * N);
        let mut std = Vec::with_capacity(n * N);
        for lane in &self.lanes {
            let (m, cov) = moments(&lane.parts, &lane.logw);
            mean.extend(m.iter().map(|&x| x as f32));
            std.extend((0..N).map(|j| cov[j * N + j].max(0.0).sqrt() as f32));
        }
        Ok(Estimate {
            names: self.names(),
            n,
            mean,
            std,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Systematic resampling copies each particle about P·w times: exactly ⌊P·w⌋ or
    /// ⌈P·w⌉, whatever the offset.
    #[test]
    fn systematic_sources_copy_each_particle_in_proportion_to_its_weight() {
        let w = [0.5, 0.25, 0.125, 0.0625, 0.0625, 0.0, 0.0, 0.0];
        let logw: Vec<f64> = w.iter().map(|&x: &f64| x.ln()).collect();
        for u0 in [0.0, 0.3, 0.999] {
            let src = systematic_sources(&logw, u0);
            assert_eq!(src.len(), 8);
            assert!(src.windows(2).all(|p| p[0] <= p[1]), "{src:?}");
            for (i, &wi) in w.iter().enumerate() {
                let copies = src.iter().filter(|&&s| s == i).count() as f64;
                let want = 8.0 * wi;
                assert!(
                    copies >= want.floor() && copies <= want.ceil(),
                    "u0 {u0}: particle {i} copied {copies} times, weight {wi}: {src:?}"
                );
            }
        }
    }

    /// Liu–West keeps the cloud's mean and variance: E[a·x + (1 − a)·x̄] = x̄ and
    /// a²·σ² + h²·σ² = σ².
    #[test]
    fn the_shrinkage_keeps_the_variance() {
        let cfg = AssistPfConfig::default();
        let (a, h) = cfg.shrinkage();
        assert!((a * a + h * h - 1.0).abs() < 1e-12);
        assert!(
            (a - 0.5).abs() < 1e-12 && (h - 0.75f64.sqrt()).abs() < 1e-12,
            "a {a} h {h}"
        );
        let one = AssistPfConfig {
            discount: 1.0,
            ..cfg
        };
        assert_eq!(one.shrinkage(), (1.0, 0.0));
    }
}
