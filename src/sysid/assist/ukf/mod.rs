//! The assist env's UKF: per env, the five impairment parameters
//! x = (strength, limit_scale, tremor1, tremor2, tremor3) as a random walk, observed through
//! the env's own human-arm model. Each 0.1 s step's measurement row (human joint angles q,
//! their mean velocity q̇, the voluntary PD targets q̂, the robot's contact force F and the
//! commanded targets c before the limits clamp them; see [`crate::envs::assist`]):
//!
//! - (q, q̇) by the unscented update: every sigma point's parameters replay the step's five
//!   implicit sub-steps ([`Consts::human_advance`], the env's own function) from the
//!   previous measured pose toward q* = q̂ ± a (the tremor sign alternates each step, + on
//!   even steps since the reset), clamped to its scaled limits;
//! - the targets are algebraic in ℓ: a command the limits clamped (q̂ⱼ ≠ cⱼ) puts q̂ⱼ on
//!   the limit, so ℓ = (q̂ⱼ − restⱼ)/(limⱼ − restⱼ), a linear measurement (σ
//!   `target_sigma` on q̂); a command inside them bounds ℓ from below, which every sigma
//!   point and the mean respect. (Through the clamp of q alone the UKF could not learn ℓ:
//!   once all sigma points' limits lie beyond a held joint, none of them predicts the clamp
//!   and the update has no gain.)
//!
//! - **What each parameter is seen through.** Strength: the sag under gravity (shoulder
//!   pitch and elbow) and the joints' time constants. Tremor: the alternating part of q.
//!   Limit scale: only the clamps, so only once some joint's command has reached its
//!   scaled limit; until then the filter reports its prior (mean and standard deviation),
//!   raised to the lower bound the commands so far give.
//! - **Contact.** The filter does not know where the tool touches the arm; the contact
//!   torque is treated as noise, σ = `contact_sigma`·F on q (and /dt on q̇).
//! - **Noise.** q̇ is compared with (q_pred − q_prev,meas)/dt, so its variance includes the
//!   previous angle's, (σ_q/dt)².
//! - **Defaults.** Sigma points α = 1, β = 2, κ = 0 (λ = 0: no negative weight, and a spread
//!   of √5·σ that straddles the limits' kink rather than linearising at one side of it);
//!   the prior is the study's general preset (strength 0.66 ± 0.25, limit scale 0.425 ±
//!   0.2, tremor 0 ± 0.1 rad); per-step random walk σ 1e-3 (strength, limit scale) and
//!   2e-4 rad (tremor).
//! - **Where it runs.** In f32: on a wgpu batch built with [`AssistUkf::fused_filter`],
//!   inside its step kernel (`shaders/sysid/assist/ukf/fused.wgsl`: every row filtered as the env
//!   takes it, the lane at the prior after every env reset); on another wgpu batch as the
//!   kernel `shaders/sysid/assist/ukf/kernel.wgsl` ([`crate::sysid::assist::ukf::kernel`]) on the batch's
//!   measurement buffers (in both only [`Estimator::estimate`] reads back; the row itself is
//!   `shaders/sysid/assist/ukf/row.wgsl`); on a CPU batch, or with [`AssistUkf::on_host`], its
//!   Rust twin [`crate::sysid::assist::ukf::row::ukf_row`] (numerics there). A row with a
//!   non-finite signal only advances the lane's step count. Its row counter
//!   assumes each env starts its episode at step 0 (no desynchronised starts), which fixes
//!   the tremor's sign.

pub mod kernel;
pub mod row;

use crate::engine::FusedFilter;
use crate::engine::VecEnv;
use crate::envs::assist::model::Consts;
use crate::error::Result;
use crate::sysid::assist::model::{
    check_batch, estimate_from_rows, recorded_rows, run_rows, AssistFilterModel, AssistNoise,
    ModelConsts, N, NAMES,
};
use crate::sysid::assist::ukf::kernel::{fused_ukf, AssistKernel};
use crate::sysid::assist::ukf::row::{ukf_row, Coefficients, Lane, LANE_FLOATS};
use crate::sysid::fused::{on_wgpu, FusedLanes};
use crate::sysid::unscented::Scaling;
use crate::sysid::{check_envs, Estimate, Estimator, Method};

/// The UKF's tuning.
#[derive(Clone, Debug, PartialEq)]
pub struct AssistUkfConfig {
    pub scaling: Scaling,
    pub model: AssistFilterModel,
}

impl Default for AssistUkfConfig {
    fn default() -> Self {
        Self {
            scaling: Scaling {
                alpha: 1.0,
                beta: 2.0,
                kappa: 0.0,
            },
            model: AssistFilterModel::default(),
        }
    }
}

impl AssistUkfConfig {
    pub fn validate(&self) -> Result<()> {
        self.scaling.validate()?;
        self.model.validate()
    }
}

impl AssistUkfConfig {
    /// The row's constants in f32 for the step `dt` (s) and the sensors `noise`.
    pub fn coefficients(&self, dt: f32, noise: &AssistNoise) -> Coefficients {
        let (lambda, wm0, wc0, wi) = self.scaling.weights(N);
        let m = &self.model;
        let f = |v: [f64; N]| v.map(|x| x as f32);
        Coefficients {
            c: (N as f64 + lambda).sqrt() as f32,
            wm0: wm0 as f32,
            wc0: wc0 as f32,
            wi: wi as f32,
            walk2: f(m.walk_std.map(|s| s * s)),
            prior_mean: f(m.prior_mean),
            prior_var: f(m.prior_std.map(|s| s * s)),
            model: ModelConsts::new(m, dt, noise),
        }
    }
}

/// Where the lanes live.
enum Store {
    Host(Vec<Lane>),
    /// In a kernel of its own on the batch's device, run after each dispatch.
    Device(Box<AssistKernel>),
    /// Inside the batch's step kernel ([`AssistUkf::fused_filter`]): the batch holds the
    /// lanes.
    Fused(FusedLanes),
}

/// The assist UKF over a batch: the kernel on a wgpu batch, its Rust twin on a CPU batch.
pub struct AssistUkf {
    consts: Consts,
    k: Coefficients,
    n: usize,
    store: Store,
}

impl AssistUkf {
    /// A filter for every env of `env` (an assist batch recording its measurements), on
    /// the batch's device when it has one; every lane starts at the prior.
    pub fn new(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistUkfConfig,
        noise: AssistNoise,
    ) -> Result<Self> {
        Self::build(env, consts, cfg, noise, false)
    }

    /// The Rust twin on the host whatever the batch's backend (it then reads the
    /// measurements back each update): the parity reference of the kernel.
    pub fn on_host(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistUkfConfig,
        noise: AssistNoise,
    ) -> Result<Self> {
        Self::build(env, consts, cfg, noise, true)
    }

    fn build(
        env: &mut dyn VecEnv,
        consts: Consts,
        cfg: AssistUkfConfig,
        noise: AssistNoise,
        host: bool,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        check_batch(env, "UKF", size_of::<Lane>() as u64)?;
        let k = cfg.coefficients(consts.dt, &noise);
        let n = env.num_envs();
        let io = if host { None } else { env.device_io() };
        let fused = match &io {
            Some(io) => FusedLanes::attach(&**io, &fused_ukf(&k), "AssistUkf::fused_filter")?,
            None => None,
        };
        let store = match (fused, io) {
            (Some(lanes), _) => Store::Fused(lanes),
            (None, Some(io)) => Store::Device(Box::new(AssistKernel::new(io, &consts, &k)?)),
            (None, None) => Store::Host(vec![Lane::prior(&k, consts.rest); n]),
        };
        Ok(Self {
            consts,
            k,
            n,
            store,
        })
    }

    /// Per env the lane's [`LANE_FLOATS`] (mean, P, q_prev, l_min), for parity tests;
    /// `env` is the batch (a fused filter's lanes are in it).
    pub fn raw_state(&self, env: &mut dyn VecEnv) -> Result<Vec<f32>> {
        match &self.store {
            Store::Host(lanes) => Ok(lanes.iter().flat_map(|l| l.floats()).collect()),
            Store::Device(k) => k.read_state(),
            Store::Fused(lanes) => Ok(lanes
                .state(env)?
                .chunks_exact(LANE_FLOATS + 1)
                .flat_map(|l| l[..LANE_FLOATS].to_vec())
                .collect()),
        }
    }

    /// Whether the lanes are on the batch's device (in a kernel of their own or fused).
    pub fn on_device(&self) -> bool {
        !matches!(self.store, Store::Host(_))
    }

    /// Whether this filter runs inside the batch's step kernel.
    pub fn is_fused(&self) -> bool {
        matches!(self.store, Store::Fused(_))
    }

    /// The filter to build an assist batch with
    /// ([`RunnerOptions::filter`](crate::engine::RunnerOptions::filter), a wgpu batch) so that
    /// the UKF of these settings runs inside its step kernel: every measurement row is
    /// filtered as the env takes it, nothing needs recording, and [`AssistUkf::new`] on
    /// that batch reads the estimates the kernel leaves. Its envs' lanes start from the
    /// prior at every env reset (a new episode). `consts` are the batch's env constants.
    pub fn fused_filter(
        consts: &Consts,
        cfg: &AssistUkfConfig,
        noise: AssistNoise,
    ) -> Result<FusedFilter> {
        cfg.validate()?;
        noise.validate()?;
        Ok(fused_ukf(&cfg.coefficients(consts.dt, &noise)))
    }

    /// [`Self::fused_filter`] where `backend` runs batches on a wgpu device, `None` on the
    /// CPU (where the twin runs on recorded rows).
    pub fn fused_filter_for(
        backend: &crate::engine::Backend,
        consts: &Consts,
        cfg: &AssistUkfConfig,
        noise: AssistNoise,
    ) -> Result<Option<FusedFilter>> {
        on_wgpu(backend, || Self::fused_filter(consts, cfg, noise))
    }
}

impl Estimator for AssistUkf {
    fn method(&self) -> Method {
        Method::Ukf
    }

    fn names(&self) -> Vec<String> {
        NAMES.iter().map(|s| s.to_string()).collect()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.n)?;
        match &mut self.store {
            Store::Host(lanes) => {
                for &e in envs {
                    lanes[e] = Lane::prior(&self.k, self.consts.rest);
                }
                Ok(())
            }
            Store::Device(k) => k.reset(envs),
            Store::Fused(lanes) => {
                lanes.reset(envs);
                Ok(())
            }
        }
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let (c, k) = (&self.consts, &self.k);
        match &mut self.store {
            Store::Host(lanes) => {
                let m = recorded_rows(env, lanes.len(), rows)?;
                run_rows(lanes, &m, rows, |_, lane, row| ukf_row(c, k, lane, row));
                Ok(())
            }
            Store::Device(kernel) => kernel.update(rows),
            // The step kernel filtered every row of the dispatch.
            Store::Fused(lanes) => {
                lanes.updated();
                Ok(())
            }
        }
    }

    fn estimate(&mut self, env: &mut dyn VecEnv) -> Result<Estimate> {
        let est = match &mut self.store {
            Store::Host(lanes) => lanes.iter().flat_map(|l| l.estimate()).collect(),
            Store::Device(k) => k.read_estimates()?,
            Store::Fused(lanes) => lanes.estimates(env)?,
        };
        Ok(estimate_from_rows(self.n, &est))
    }
}
