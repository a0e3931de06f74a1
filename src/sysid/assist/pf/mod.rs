//! The assist env's particle filter, for comparison with its UKF ([`crate::sysid::assist::ukf`]):
//! the same five parameters x = (strength, limit_scale, tremor1, tremor2, tremor3) as a
//! random walk, the same model of a step (the env's own human sub-steps,
//! [`crate::sysid::assist::model::predict`]) and the same measurement noise
//! ([`AssistFilterModel`]); `particles` particles per env.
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
//! A wider prior made it worse (× 1.5 on the prior std: strength 0.13 at δ = 0.98). (These
//! tunings were measured on the former f64 host filter.)
//!
//! Random draws: under `RngKey::new(seed, global env, row)` (row: rows the filter consumed
//! since it was made, never reset), as normal pairs of [`crate::sysid::fmath`]: see
//! [`crate::sysid::assist::pf::row`] for the streams.
//!
//! **Where it runs.** In f32: on a wgpu batch as the kernel `shaders/sysid/assist/pf/kernel.wgsl`
//! ([`crate::sysid::assist::pf::kernel`], one thread per env, the particles in the chunk's storage
//! buffers, a row as one submission of a walk, `max_stages` stage dispatches and an end;
//! only [`Estimator::estimate`] reads back), on a CPU batch, or with
//! [`AssistPf::on_host`], its Rust twin [`crate::sysid::assist::pf::row::pf_row`] (envs in
//! parallel). The two run the same operations on the same draws, but the shader compiler
//! may reassociate or fuse them, and a resampling decision that flips on a last bit moves
//! that env's cloud: they agree env by env to a tolerance, not to the bit (tested). A row
//! with a non-finite signal only advances the env's step count and clock. As the UKF, the
//! row count assumes each env starts its episode at step 0, which fixes the tremor's sign.

pub mod kernel;
pub mod row;

use crate::engine::rng::RngKey;
use crate::engine::VecEnv;
use crate::envs::assist::model::Consts;
use crate::error::{Error, Result};
use crate::sysid::assist::model::ModelConsts;
use crate::sysid::assist::model::{
    check_batch, estimate_from_rows, recorded_rows, run_rows, AssistFilterModel, AssistNoise, N,
    NAMES,
};
use crate::sysid::assist::pf::kernel::AssistPfKernel;
use crate::sysid::assist::pf::row::{pf_row, Cloud, PfConsts};
use crate::sysid::{check_envs, Estimate, Estimator, Method};

/// Most particles per env: the draws of a row (up to 6P + 65·(3P + 1) normal pairs) then
/// stay well inside the estimators' 2²⁶ streams, and every count is exact in f32. On a
/// device, what one storage buffer holds for the batch's largest chunk may be less (checked
/// when the kernel is built).
pub const MAX_PARTICLES: u32 = 65_536;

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

    /// The row's constants in f32 for the step `dt` (s) and the sensors `noise`.
    pub fn consts(&self, dt: f32, noise: &AssistNoise) -> PfConsts {
        let (a, h) = self.shrinkage();
        let m = &self.model;
        let f = |v: [f64; N]| v.map(|x| x as f32);
        PfConsts {
            particles: self.particles,
            ess_min: (self.ess_frac * self.particles as f64) as f32,
            max_stages: self.max_stages,
            shrink_a: a as f32,
            shrink_b: (1.0 - a) as f32,
            shrink_h: h as f32,
            equal_lw: -(self.particles as f64).ln() as f32,
            walk: f(m.walk_std),
            prior_mean: f(m.prior_mean),
            prior_std: f(m.prior_std),
            model: ModelConsts::new(m, dt, noise),
        }
    }
}

/// Where the clouds live.
enum Store {
    Host(Vec<Cloud>),
    Device(Box<AssistPfKernel>),
}

/// The assist particle filter over a batch: the kernel on a wgpu batch, its Rust twin on a
/// CPU batch.
pub struct AssistPf {
    consts: Consts,
    k: PfConsts,
    seed: u64,
    env_offset: u32,
    n: usize,
    store: Store,
}

impl AssistPf {
    /// A filter for every env of `env` (an assist batch recording its measurements), on
    /// the batch's device when it has one; every cloud starts at the prior. Its draws are
    /// keyed by `seed` and the global env index `env_offset + env`.
    pub fn new(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistPfConfig,
        noise: AssistNoise,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        Self::build(env, consts, cfg, noise, seed, env_offset, false)
    }

    /// The Rust twin on the host whatever the batch's backend (it then reads the
    /// measurements back each update): the parity reference of the kernel.
    pub fn on_host(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistPfConfig,
        noise: AssistNoise,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        Self::build(env, consts, cfg, noise, seed, env_offset, true)
    }

    fn build(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistPfConfig,
        noise: AssistNoise,
        seed: u64,
        env_offset: usize,
        host: bool,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        let k = cfg.consts(consts.dt, &noise);
        // The kernel's buffers are checked where they are made; the twin's clouds here.
        let on_device = !host && env.device_io().is_some();
        let np = cfg.particles as u64;
        let host_bytes = size_of::<Cloud>() as u64 + np * 4 * (N as u64 + 2);
        check_batch(
            env,
            "particle filter",
            if on_device { 0 } else { host_bytes },
        )?;
        let n = env.num_envs();
        let env_offset = env_offset as u32;
        let io = if on_device { env.device_io() } else { None };
        let store = match io {
            Some(io) => Store::Device(Box::new(AssistPfKernel::new(
                io, &consts, &k, seed, env_offset,
            )?)),
            None => Store::Host(
                (0..n)
                    .map(|e| {
                        Cloud::new(
                            &k,
                            consts.rest,
                            &RngKey::new(seed, env_offset + e as u32, 0),
                        )
                    })
                    .collect(),
            ),
        };
        Ok(Self {
            consts,
            k,
            seed,
            env_offset,
            n,
            store,
        })
    }

    /// Whether the clouds are on the batch's device.
    pub fn on_device(&self) -> bool {
        matches!(self.store, Store::Device(_))
    }
}

impl Estimator for AssistPf {
    fn method(&self) -> Method {
        Method::Pf
    }

    fn names(&self) -> Vec<String> {
        NAMES.iter().map(|s| s.to_string()).collect()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.n)?;
        match &mut self.store {
            Store::Host(clouds) => {
                for &e in envs {
                    let cl = &mut clouds[e];
                    let key = RngKey::new(self.seed, self.env_offset + e as u32, cl.rows);
                    cl.prior(&self.k, self.consts.rest, &key);
                }
                Ok(())
            }
            Store::Device(k) => k.reset(envs),
        }
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let (c, k, seed, off) = (&self.consts, &self.k, self.seed, self.env_offset);
        match &mut self.store {
            Store::Host(clouds) => {
                let m = recorded_rows(env, clouds.len(), rows)?;
                run_rows(clouds, &m, rows, |e, cl, row| {
                    pf_row(c, k, cl, row, seed, off + e as u32)
                });
                Ok(())
            }
            Store::Device(kernel) => kernel.update(rows),
        }
    }

    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let est = match &self.store {
            Store::Host(clouds) => clouds.iter().flat_map(|c| c.estimate()).collect(),
            Store::Device(k) => k.read_estimates()?,
        };
        Ok(estimate_from_rows(self.n, &est))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
