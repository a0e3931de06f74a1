//! The assist env's UKF: per env, the five impairment parameters
//! x = (strength, limit_scale, tremor1, tremor2, tremor3) as a random walk, observed through
//! the env's own human-arm model. Each 0.1 s step's measurement row (human joint angles q,
//! their mean velocity q̇, the voluntary PD targets q̂, the robot's contact force F and the
//! commanded targets c before the limits clamp them; see [`crate::env::assist`]):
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
//!   inside its step kernel (`shaders/assist_ukf_fused.wgsl`: every row filtered as the env
//!   takes it, the lane at the prior after every env reset); on another wgpu batch as the
//!   kernel `shaders/sysid_assist.wgsl` ([`crate::sysid::assist_gpu`]) on the batch's
//!   measurement buffers (in both only [`Estimator::estimate`] reads back; the row itself is
//!   `shaders/assist_ukf.wgsl`); on a CPU batch, or with [`AssistUkf::on_host`], its
//!   Rust twin [`crate::sysid::assist_row::ukf_row`] (numerics there). A row with a
//!   non-finite signal only advances the lane's step count. Its row counter
//!   assumes each env starts its episode at step 0 (no desynchronised starts), which fixes
//!   the tremor's sign.

use rayon::prelude::*;

use crate::env::assist::model::{Consts, MEASURE_DIM};
use crate::env::FusedFilter;
use crate::env::VecEnv;
use crate::error::{Error, Result};
use crate::sysid::assist_filter::ModelConsts;
use crate::sysid::assist_gpu::{fused_ukf, AssistKernel};
use crate::sysid::assist_row::{ukf_row, Coefficients, Lane, LANE_FLOATS};
use crate::sysid::fused::{on_wgpu, FusedLanes};
use crate::sysid::unscented::Scaling;
use crate::sysid::{check_envs, check_positive, check_sigma, Estimate, Estimator, Method};

/// Estimated parameters, in ξ's order.
pub const NAMES: [&str; 5] = ["strength", "limit_scale", "tremor1", "tremor2", "tremor3"];
pub(crate) const N: usize = 5;
/// The valid box the sigma points and particles are projected into.
pub(crate) const LO: [f64; N] = [0.02, 0.01, -0.5, -0.5, -0.5];
pub(crate) const HI: [f64; N] = [2.0, 1.0, 0.5, 0.5, 0.5];

/// Sensor noise of the assist measurements (σ per signal kind).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AssistNoise {
    /// Joint angles, rad.
    pub q: f32,
    /// Joint velocities, rad/s.
    pub qdot: f32,
    /// Contact force, N.
    pub force: f32,
}

impl Default for AssistNoise {
    /// A marker-based pose tracker: 0.5° on the angles, 0.05 rad/s on the velocities,
    /// 0.1 N on the force sensor; the targets are commanded, hence exact.
    fn default() -> Self {
        Self {
            q: 0.5f32.to_radians(),
            qdot: 0.05,
            force: 0.1,
        }
    }
}

impl AssistNoise {
    pub fn validate(&self) -> Result<()> {
        check_sigma("sigma_q", self.q)?;
        check_sigma("sigma_qdot", self.qdot)?;
        check_sigma("sigma_force", self.force)
    }

    /// Per measurement signal, for [`crate::env::RunnerOptions::measure_sigma`].
    pub fn measure_sigma(&self) -> Vec<f32> {
        let mut v = vec![self.q; 3];
        v.extend([self.qdot; 3]);
        v.extend([0.0; 3]);
        v.push(self.force);
        v.extend([0.0; 3]);
        v
    }
}

/// The model both assist filters (this UKF and [`crate::sysid::assist_pf`]) run on: the
/// prior, the random walk and the noise of the parts of a step the filter does not model.
#[derive(Clone, Debug, PartialEq)]
pub struct AssistFilterModel {
    pub prior_mean: [f64; N],
    pub prior_std: [f64; N],
    /// Random-walk σ per 0.1 s step.
    pub walk_std: [f64; N],
    /// Contact torque as angle noise, rad per newton of contact force.
    pub contact_sigma: f64,
    /// σ of the clamped targets, rad: they are exact, this keeps the update well posed.
    pub target_sigma: f64,
}

impl Default for AssistFilterModel {
    fn default() -> Self {
        Self {
            prior_mean: [0.66, 0.425, 0.0, 0.0, 0.0],
            prior_std: [0.25, 0.2, 0.1, 0.1, 0.1],
            walk_std: [1e-3, 1e-3, 2e-4, 2e-4, 2e-4],
            contact_sigma: 0.02,
            target_sigma: 1e-3,
        }
    }
}

impl AssistFilterModel {
    pub fn validate(&self) -> Result<()> {
        for j in 0..N {
            let m = self.prior_mean[j];
            if !(m.is_finite() && (LO[j]..=HI[j]).contains(&m)) {
                return Err(Error::config(
                    "prior_mean",
                    format!(
                        "{} prior mean {m} is outside [{}, {}]",
                        NAMES[j], LO[j], HI[j]
                    ),
                ));
            }
            check_positive("prior_std", self.prior_std[j] as f32)?;
            check_sigma("walk_std", self.walk_std[j] as f32)?;
        }
        check_sigma("contact_sigma", self.contact_sigma as f32)?;
        check_positive("target_sigma", self.target_sigma as f32)
    }
}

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

/// Checks that `env` is an assist batch recording its measurements and that the beliefs of
/// `filter`, `bytes` per env, fit in memory.
pub(crate) fn check_batch(env: &dyn VecEnv, filter: &str, bytes: u64) -> Result<()> {
    let spec = env.spec();
    if spec.name != "assist" || spec.measure_dim() != MEASURE_DIM {
        return Err(Error::config(
            "method",
            format!(
                "the assist {filter} needs an assist batch (measurements of {MEASURE_DIM} signals), not {}",
                spec.name
            ),
        ));
    }
    crate::gpu::context::check_alloc(
        "envs",
        &format!("assist {filter} beliefs of {} envs", env.num_envs()),
        env.num_envs() as u64 * bytes,
        crate::gpu::context::Memory::Host,
    )
}

/// The batch's last measurements, checked to hold `rows` rows of each of `n` envs.
pub(crate) fn recorded_rows(env: &mut dyn VecEnv, n: usize, rows: usize) -> Result<Vec<f32>> {
    let m = env.measurements()?;
    if m.len() < rows * n * MEASURE_DIM {
        return Err(Error::InvalidSize {
            n: rows as u64,
            msg: format!(
                "the batch recorded {} measurement rows per env, fewer than the {rows} asked for",
                m.len() / (n * MEASURE_DIM)
            ),
        });
    }
    Ok(m)
}

/// Runs the first `rows` rows of `m` (`[rows, n, MEASURE_DIM]`) through every env's lane,
/// envs in parallel: `step(env, lane, row)`.
pub(crate) fn run_rows<L: Send>(
    lanes: &mut [L],
    m: &[f32],
    rows: usize,
    step: impl Fn(usize, &mut L, &[f32]) + Sync,
) {
    let n = lanes.len();
    let d = MEASURE_DIM;
    lanes.par_iter_mut().enumerate().for_each(|(e, lane)| {
        for t in 0..rows {
            let base = (t * n + e) * d;
            step(e, lane, &m[base..base + d]);
        }
    });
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

/// The [`Estimate`] of `n` envs' rows `[env][10]` (mean 5, std 5), as both assist
/// filters' kernels write them.
pub(crate) fn estimate_from_rows(n: usize, est: &[f32]) -> Estimate {
    let (mut mean, mut std) = (Vec::with_capacity(n * N), Vec::with_capacity(n * N));
    for e in est.chunks_exact(2 * N) {
        mean.extend_from_slice(&e[..N]);
        std.extend_from_slice(&e[N..]);
    }
    Estimate {
        names: NAMES.iter().map(|s| s.to_string()).collect(),
        n,
        mean,
        std,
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
    /// ([`RunnerOptions::filter`](crate::env::RunnerOptions::filter), a wgpu batch) so that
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
        backend: &crate::env::Backend,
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
