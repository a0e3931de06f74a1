//! The training loop: collect a [T, N] rollout from the batched engine, GAE, then epochs of
//! shuffled minibatch updates (clipped surrogate + clipped value loss − entropy bonus, Adam
//! with global gradient-norm clipping and a linearly annealed learning rate), one metrics row
//! per update, checkpoints every few updates.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::engine::rng::RngKey;
use crate::engine::spec::{EnvSpec, VecEnv};
use crate::engine::{Backend, RunnerOptions};
use crate::error::{Error, Result};
use crate::gpu::{AdapterChoice, DeviceFeatures, GpuContext};
use crate::ppo::config::{LearnDevice, PpoConfig, RunnerKind};
#[cfg(feature = "learn-wgpu")]
use crate::ppo::device_rollout::{DeviceCollector, DeviceState};
use crate::ppo::gae::{gae, GaeInput};
use crate::ppo::loss;
use crate::ppo::model::ActorCritic;
use crate::ppo::normalize::{ObsNormalizer, RewardScaler};
use crate::ppo::rollout::{host, Collector, Rollout};

const PERM_SALT: u64 = 0x9e41_0000_0000_0000;

/// One row of `metrics.csv` (CleanRL's keys; NaN where no episode ended in the update).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    pub update: usize,
    pub global_step: u64,
    #[serde(with = "nan_as_null")]
    pub episodic_return: f64,
    #[serde(with = "nan_as_null")]
    pub episodic_length: f64,
    /// Mean per-inner-step value of the env's metric over the episodes that ended (the
    /// octorotor's tracking error, m; the pendulum's cost).
    #[serde(with = "nan_as_null")]
    pub episodic_metric: f64,
    pub episodes: usize,
    pub learning_rate: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    #[serde(with = "nan_as_null")]
    pub explained_variance: f64,
    pub sps: f64,
    pub rollout_s: f64,
    pub update_s: f64,
    /// Wall time since the run started (training time only, summed across resumes).
    pub time_s: f64,
}

impl UpdateMetrics {
    pub const CSV_HEADER: [&'static str; 17] = [
        "update",
        "global_step",
        "charts/episodic_return",
        "charts/episodic_length",
        "charts/episodic_metric",
        "charts/episodes",
        "charts/learning_rate",
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/SPS",
        "perf/rollout_s",
        "perf/update_s",
        "time_s",
    ];

    pub fn csv_row(&self) -> Vec<String> {
        let f = |x: f64| {
            if x.is_finite() {
                format!("{x}")
            } else {
                String::new()
            }
        };
        vec![
            self.update.to_string(),
            self.global_step.to_string(),
            f(self.episodic_return),
            f(self.episodic_length),
            f(self.episodic_metric),
            self.episodes.to_string(),
            f(self.learning_rate),
            f(self.policy_loss),
            f(self.value_loss),
            f(self.entropy),
            f(self.approx_kl),
            f(self.clipfrac),
            f(self.explained_variance),
            f(self.sps),
            f(self.rollout_s),
            f(self.update_s),
            f(self.time_s),
        ]
    }
}

/// JSON has no NaN: a missing value (no episode ended in an update) is written as null.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_some(x)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// Loss statistics of one update (means over its minibatches).
#[derive(Clone, Copy, Debug, Default)]
pub struct LossStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
}

/// The burn device for `kind`, with autodiff. The wgpu device shares the engine's adapter
/// through `WgpuSetup` when the crate is built with `learn-wgpu`.
pub fn learn_device(kind: LearnDevice) -> Result<Device> {
    match kind {
        // Deprecated upstream in favour of flex; behind `learn-ndarray` (see Cargo.toml).
        #[cfg(feature = "learn-ndarray")]
        #[allow(deprecated)]
        LearnDevice::Ndarray => Ok(Device::ndarray().autodiff()),
        #[cfg(not(feature = "learn-ndarray"))]
        LearnDevice::Ndarray => Err(Error::config(
            "device",
            "`ndarray` needs a build with `--features learn-ndarray`; use `flex`",
        )),
        LearnDevice::Flex => Ok(Device::flex().autodiff()),
        LearnDevice::Wgpu => wgpu_device(),
    }
}

/// burn's own wgpu device (burn's default adapter choice). It is initialised once per
/// process: where a tensor operation has already brought it up lazily (burn's default
/// device), that device is used.
#[cfg(feature = "learn-wgpu")]
fn wgpu_device() -> Result<Device> {
    use burn::tensor::wgpu::WgpuInitError;
    static OWN: std::sync::OnceLock<std::result::Result<Device, String>> =
        std::sync::OnceLock::new();
    OWN.get_or_init(|| match Device::wgpu_options().init() {
        Ok(d) => Ok(d),
        Err(WgpuInitError::Registration { .. }) => {
            Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
        }
        Err(e) => Err(e.to_string()),
    })
    .clone()
    .map(|d| d.autodiff())
    .map_err(|msg| Error::Device {
        adapter: "burn wgpu".into(),
        msg,
    })
}

#[cfg(not(feature = "learn-wgpu"))]
fn wgpu_device() -> Result<Device> {
    Err(Error::config(
        "device",
        "`wgpu` needs a build with `--features learn-wgpu`; use `flex`",
    ))
}

/// Whether a config keeps observations and actions on the device: burn on wgpu, the envs
/// on the WGSL runner, `share_device` on (and a build with `learn-wgpu`).
pub fn shares_device(config: &PpoConfig) -> bool {
    cfg!(feature = "learn-wgpu")
        && config.share_device
        && config.device == LearnDevice::Wgpu
        && config.runner == RunnerKind::Wgpu
}

/// The engine context for a config's envs on adapter `choice`, opened so that burn can
/// share it where the config asks for that.
pub fn context_for(config: &PpoConfig, choice: &AdapterChoice) -> Result<Arc<GpuContext>> {
    let features = if shares_device(config) {
        DeviceFeatures::Shared
    } else {
        DeviceFeatures::Engine
    };
    GpuContext::with_features(choice, features)
}

/// [`context_for`] on `PARAMIX_ADAPTER`'s adapter (auto when unset).
pub fn default_context(config: &PpoConfig) -> Result<Arc<GpuContext>> {
    context_for(config, &AdapterChoice::from_env()?)
}

/// The env batch a config trains on (`desync` for training, plain starts for evaluation).
pub fn make_env(
    config: &PpoConfig,
    n: usize,
    desync: bool,
    gpu: Option<&Arc<GpuContext>>,
) -> Result<Box<dyn VecEnv>> {
    let backend = match config.runner {
        RunnerKind::Cpu => Backend::Cpu,
        RunnerKind::Wgpu => match gpu {
            Some(ctx) => Backend::Wgpu(ctx.clone()),
            None => Backend::Wgpu(default_context(config)?),
        },
    };
    let opts = RunnerOptions {
        desync,
        ..RunnerOptions::default()
    };
    config.env.make(n, &backend, opts)
}

/// Everything a run is: config, model, optimiser, normalisers, envs and counters.
pub struct Learner {
    pub config: PpoConfig,
    pub device: Device,
    pub model: ActorCritic,
    pub optim: ModuleOptimizer,
    pub obs_norm: ObsNormalizer,
    pub rewards: RewardScaler,
    pub env: Box<dyn VecEnv>,
    /// Raw current observation `[N, obs_dim]` (empty while it lives on the device, in
    /// `device_state`; [`Learner::current_obs`] reads it either way).
    pub obs: Vec<f32>,
    /// The device-resident rollout state when the run keeps observations on the device.
    #[cfg(feature = "learn-wgpu")]
    pub device_state: Option<DeviceState>,
    /// Updates done.
    pub update: usize,
    pub global_step: u64,
    pub history: Vec<UpdateMetrics>,
    /// Training wall time before this process (from a checkpoint).
    pub time_before_s: f64,
}

impl Learner {
    /// A fresh run: validated config, envs reset with the seed, initial weights.
    pub fn new(config: PpoConfig, gpu: Option<&Arc<GpuContext>>) -> Result<Self> {
        config.validate()?;
        let env = make_env(&config, config.num_envs, config.desync, gpu)?;
        Self::with_env(config, env)
    }

    /// A fresh run on a batch the caller built (e.g. with parameter distributions or a
    /// decision mode the config does not describe); `config.num_envs` must match it.
    pub fn with_env(config: PpoConfig, mut env: Box<dyn VecEnv>) -> Result<Self> {
        config.validate()?;
        if env.num_envs() != config.num_envs {
            return Err(Error::config(
                "num_envs",
                format!(
                    "config says {} but the batch has {}",
                    config.num_envs,
                    env.num_envs()
                ),
            ));
        }
        let spec = env.spec().clone();
        let mut obs_norm = ObsNormalizer::new(spec.obs_dim(), config.norm_obs, config.obs_clip);
        // Observations on the device (the batch reset straight into a tensor), or on the host.
        #[cfg(feature = "learn-wgpu")]
        let shared = match shares_device(&config) {
            true => Some(DeviceState::start(
                env.as_mut(),
                config.seed,
                &mut obs_norm,
            )?),
            false => None,
        };
        #[cfg(not(feature = "learn-wgpu"))]
        let shared: Option<(Device, ())> = None;
        let (device, raw) = match &shared {
            Some((plain, _)) => (plain.clone().autodiff(), Vec::new()),
            None => {
                let raw = env.reset(config.seed)?;
                obs_norm.update_apply(&raw);
                (learn_device(config.device)?, raw)
            }
        };
        let model = ActorCritic::new(
            spec.obs_dim(),
            spec.action_dim(),
            config.hidden,
            config.init_log_std,
            config.seed,
            &device,
        );
        let optim = AdamConfig::new().with_epsilon(config.adam_eps).init();
        let rewards = RewardScaler::new(
            config.num_envs,
            config.reward_scale,
            config.norm_reward,
            config.gamma,
            config.reward_clip,
        );
        Ok(Self {
            config,
            device,
            model,
            optim,
            obs_norm,
            rewards,
            env,
            obs: raw,
            #[cfg(feature = "learn-wgpu")]
            device_state: shared.map(|(_, st)| st),
            update: 0,
            global_step: 0,
            history: Vec::new(),
            time_before_s: 0.0,
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }

    pub fn num_updates(&self) -> usize {
        self.config.num_updates()
    }

    pub fn finished(&self) -> bool {
        self.update >= self.num_updates()
    }

    fn learning_rate(&self) -> f64 {
        if self.config.anneal_lr {
            let frac = 1.0 - self.update as f64 / self.num_updates() as f64;
            frac * self.config.lr
        } else {
            self.config.lr
        }
    }

    /// Whether observations and actions stay on the device during rollouts.
    pub fn on_device(&self) -> bool {
        #[cfg(feature = "learn-wgpu")]
        return self.device_state.is_some();
        #[cfg(not(feature = "learn-wgpu"))]
        false
    }

    /// The raw current observation `[N, obs_dim]` on the host (a readback when it lives on
    /// the device).
    pub fn current_obs(&self) -> Result<Vec<f32>> {
        #[cfg(feature = "learn-wgpu")]
        if let Some(st) = &self.device_state {
            return host(st.obs.clone());
        }
        Ok(self.obs.clone())
    }

    /// Puts back a raw current observation (from a checkpoint), wherever it lives.
    pub fn set_obs(&mut self, obs: Vec<f32>) -> Result<()> {
        let want = self.config.num_envs * self.spec().obs_dim();
        if obs.len() != want {
            return Err(Error::Shape {
                what: "current observation".into(),
                expected: want,
                got: obs.len(),
            });
        }
        #[cfg(feature = "learn-wgpu")]
        if self.device_state.is_some() {
            let plain = self.device.clone().without_autodiff();
            self.device_state = Some(DeviceState::from_host(self.env.as_mut(), &obs, &plain)?);
            return Ok(());
        }
        self.obs = obs;
        Ok(())
    }

    /// Resets every env with `seed` (statistics untouched), wherever the observation lives.
    pub fn reset_envs(&mut self, seed: u64) -> Result<()> {
        #[cfg(feature = "learn-wgpu")]
        if self.device_state.is_some() {
            let plain = self.device.clone().without_autodiff();
            self.device_state = Some(DeviceState::reset(self.env.as_mut(), seed, &plain)?);
            return Ok(());
        }
        self.obs = self.env.reset(seed)?;
        Ok(())
    }

    /// Collects this update's [T, N] rollout with the current policy.
    pub fn collect(&mut self) -> Result<Rollout> {
        let policy = self.model.valid();
        let plain = self.device.clone().without_autodiff();
        let steps = self.config.steps_per_env;
        #[cfg(feature = "learn-wgpu")]
        if let Some(state) = self.device_state.as_mut() {
            return DeviceCollector {
                env: self.env.as_mut(),
                state,
                obs_norm: &mut self.obs_norm,
                rewards: &mut self.rewards,
                seed: self.config.seed,
                step_index: (self.update * steps) as u64,
            }
            .collect(&policy, steps, &plain);
        }
        Collector {
            env: self.env.as_mut(),
            obs_norm: &mut self.obs_norm,
            rewards: &mut self.rewards,
            obs: &mut self.obs,
            seed: self.config.seed,
            step_index: (self.update * steps) as u64,
        }
        .collect(&policy, steps, &plain)
    }

    /// Advantages and returns of a rollout.
    pub fn advantages(&self, rollout: &Rollout) -> (Vec<f32>, Vec<f32>) {
        gae(
            &GaeInput {
                num_envs: rollout.num_envs,
                rewards: &rollout.rewards,
                values: &rollout.values,
                terminated: &rollout.terminated,
                ended: &rollout.ended,
                final_values: &rollout.final_values,
                last_values: &rollout.last_values,
            },
            self.config.gamma,
            self.config.gae_lambda,
        )
    }

    /// One update: rollout, GAE, optimisation; returns (and records) its metrics row.
    pub fn step(&mut self, run_start: Instant) -> Result<UpdateMetrics> {
        let t0 = Instant::now();
        let rollout = self.collect()?;
        let rollout_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let lr = self.learning_rate();
        let (adv, returns) = self.advantages(&rollout);
        let stats = self.optimise(&rollout, adv, &returns, lr)?;
        let update_s = t1.elapsed().as_secs_f64();
        self.update += 1;
        self.global_step += (rollout.steps * rollout.num_envs) as u64;
        let m = self.metrics(
            &rollout, &returns, stats, lr, rollout_s, update_s, run_start,
        );
        self.history.push(m.clone());
        Ok(m)
    }

    #[allow(clippy::too_many_arguments)]
    fn metrics(
        &self,
        r: &Rollout,
        returns: &[f32],
        s: LossStats,
        lr: f64,
        rollout_s: f64,
        update_s: f64,
        run_start: Instant,
    ) -> UpdateMetrics {
        let k = r.episodes.len();
        let mean = |f: &dyn Fn(&crate::engine::EpisodeEnd) -> f64| {
            if k == 0 {
                f64::NAN
            } else {
                r.episodes.iter().map(f).sum::<f64>() / k as f64
            }
        };
        UpdateMetrics {
            update: self.update,
            global_step: self.global_step,
            episodic_return: mean(&|e| e.episode_return as f64),
            episodic_length: mean(&|e| e.length as f64),
            episodic_metric: mean(&|e| e.metric_sum as f64 / e.inner_steps.max(1) as f64),
            episodes: k,
            learning_rate: lr,
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clipfrac: s.clipfrac,
            explained_variance: explained_variance(&r.values, returns),
            sps: (r.steps * r.num_envs) as f64 / (rollout_s + update_s),
            rollout_s,
            update_s,
            time_s: self.time_before_s + run_start.elapsed().as_secs_f64(),
        }
    }

    /// Epochs of shuffled minibatch steps over one rollout (`epochs × minibatches` Adam steps).
    pub fn optimise(
        &mut self,
        r: &Rollout,
        adv: Vec<f32>,
        returns: &[f32],
        lr: f64,
    ) -> Result<LossStats> {
        let c = &self.config;
        let b = r.steps * r.num_envs;
        let dev = &self.device;
        let obs = r.obs.tensor(b, r.obs_dim, dev);
        let actions = r.actions.tensor(b, r.action_dim, dev);
        let vec1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [b]), dev);
        let (old_logp, old_values, advantages, rets) = (
            vec1(r.logp.clone()),
            vec1(r.values.clone()),
            vec1(adv),
            vec1(returns.to_vec()),
        );
        let mb = c.minibatch_size();
        // On a GPU the loss statistics and gradient norms stay on the device until the end of
        // the update (one readback, not six per minibatch); a CPU device reads them at once.
        let deferred = self.config.device == LearnDevice::Wgpu;
        let mut sums = StatSums::new(deferred);
        let mut count = 0usize;
        for epoch in 0..c.epochs {
            let perm = permutation(
                b,
                RngKey::new(c.seed ^ PERM_SALT, self.update as u32, epoch as u32),
            );
            for chunk in perm.chunks_exact(mb) {
                let idx = Tensor::<1, Int>::from_data(
                    TensorData::new(chunk.iter().map(|&i| i as i64).collect::<Vec<_>>(), [mb]),
                    dev,
                );
                let pick = |t: &Tensor<1>| t.clone().select(0, idx.clone());
                let batch = Minibatch {
                    obs: obs.clone().select(0, idx.clone()),
                    actions: actions.clone().select(0, idx.clone()),
                    old_logp: pick(&old_logp),
                    old_values: pick(&old_values),
                    advantages: pick(&advantages),
                    returns: pick(&rets),
                };
                // A GPU device: one queue, nothing to gain from two host threads.
                let (grads, [pg, vl, entropy, kl, clipfrac]) =
                    minibatch_gradients(&self.model, batch, c, !deferred);
                let (grads, norm) =
                    clip_global_norm(grads, &self.model, c.max_grad_norm, deferred)?;
                self.model = self.optim.step(lr, self.model.clone(), grads);
                sums.add([pg, vl, entropy, kl, clipfrac, norm])?;
                count += 1;
            }
        }
        let sums = sums.finish()?;
        if !sums[5].is_finite() {
            return Err(Error::config(
                "training",
                format!(
                    "a gradient became NaN or infinite at update {}",
                    self.update + 1
                ),
            ));
        }
        let n = count.max(1) as f64;
        let s = LossStats {
            policy_loss: sums[0] / n,
            value_loss: sums[1] / n,
            entropy: sums[2] / n,
            approx_kl: sums[3] / n,
            clipfrac: sums[4] / n,
        };
        if [s.policy_loss, s.value_loss].iter().any(|x| !x.is_finite()) {
            return Err(Error::config(
                "training",
                format!(
                    "the loss became NaN or infinite at update {} (lower lr?)",
                    self.update + 1
                ),
            ));
        }
        Ok(s)
    }
}

/// One minibatch of a rollout, as tensors on the learner's device.
pub struct Minibatch {
    pub obs: Tensor<2>,
    pub actions: Tensor<2>,
    pub old_logp: Tensor<1>,
    pub old_values: Tensor<1>,
    /// Raw advantages (normalised here when `norm_adv`).
    pub advantages: Tensor<1>,
    pub returns: Tensor<1>,
}

/// The gradients of the PPO loss (clipped surrogate + vf·value loss − ent·entropy) on one
/// minibatch, and the statistics (policy loss, value loss, entropy, approx-KL, clip
/// fraction). The actor's terms and the critic's touch disjoint parameters, so their graphs
/// are separate and back-propagating each alone gives the gradients of the sum; with
/// `two_threads` they run at once on rayon's pool (a CPU device, where burn runs each op on
/// the calling thread).
pub fn minibatch_gradients(
    model: &ActorCritic,
    mb: Minibatch,
    c: &PpoConfig,
    two_threads: bool,
) -> (GradientsParams, [Tensor<1>; 5]) {
    let Minibatch {
        obs,
        actions,
        old_logp,
        old_values,
        advantages,
        returns,
    } = mb;
    let actor_half = || {
        let (new_logp, entropy) = model.policy_terms(obs.clone(), actions);
        let a = if c.norm_adv {
            loss::normalize_advantages(advantages)
        } else {
            advantages
        };
        let pg = loss::policy_loss(new_logp.clone(), old_logp.clone(), a, c.clip_coef);
        let objective = pg.clone() - entropy.clone().mul_scalar(c.ent_coef);
        let (kl, clipfrac) = loss::diagnostics(new_logp.detach(), old_logp, c.clip_coef);
        (objective.backward(), [pg, entropy, kl, clipfrac])
    };
    let critic_half = || {
        let value = model.value(obs.clone());
        let vl = loss::value_loss(value, old_values, returns, c.clip_coef, c.clip_vloss);
        (vl.clone().mul_scalar(c.vf_coef).backward(), vl)
    };
    let ((actor_grads, [pg, entropy, kl, clipfrac]), (critic_grads, vl)) = if two_threads {
        rayon::join(actor_half, critic_half)
    } else {
        (actor_half(), critic_half())
    };
    let mut grads = GradientsParams::from_grads(actor_grads, model);
    let mut critic = GradientsParams::from_grads(critic_grads, &model.critic);
    model.critic.visit(&mut Absorb {
        from: &mut critic,
        into: &mut grads,
    });
    (grads, [pg, vl, entropy, kl, clipfrac])
}

/// A permutation of 0..n from a Fisher–Yates shuffle driven by `key`.
pub fn permutation(n: usize, key: RngKey) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = ((key.u32(i as u32) as u64 * (i as u64 + 1)) >> 32) as usize;
        p.swap(i, j);
    }
    p
}

/// 1 − Var(R − V)/Var(R) (NaN when the returns do not vary).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / v.len().max(1) as f64
    };
    let vr = var(&mut returns.iter().map(|&r| r as f64));
    if vr == 0.0 {
        return f64::NAN;
    }
    1.0 - var(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64)) / vr
}

/// Moves a module's gradients from one set into another.
struct Absorb<'a> {
    from: &'a mut GradientsParams,
    into: &'a mut GradientsParams,
}

impl ModuleVisitor for Absorb<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            self.into.register(param.id, g);
        }
    }
}

/// Sums the squared entries of every gradient of a module.
struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

/// Sums of the per-minibatch statistics (policy loss, value loss, entropy, approx-KL, clip
/// fraction, gradient norm): read one by one at once (a CPU device, where a read is a copy),
/// or kept as one device tensor and read at the end (a GPU, where a read is a sync).
struct StatSums {
    deferred: bool,
    host: [f64; 6],
    device: Option<Tensor<1>>,
}

impl StatSums {
    fn new(deferred: bool) -> Self {
        Self {
            deferred,
            host: [0.0; 6],
            device: None,
        }
    }

    fn add(&mut self, stats: [Tensor<1>; 6]) -> Result<()> {
        if !self.deferred {
            // The norm was read (and checked) by the clipping already.
            for (s, t) in self.host.iter_mut().zip(stats).take(5) {
                *s += host(t.detach())?[0] as f64;
            }
            return Ok(());
        }
        let row = Tensor::cat(
            stats.into_iter().map(|t| t.detach().reshape([1])).collect(),
            0,
        );
        self.device = Some(match self.device.take() {
            Some(s) => s + row,
            None => row,
        });
        Ok(())
    }

    fn finish(self) -> Result<[f64; 6]> {
        match self.device {
            Some(t) => {
                let v = host(t)?;
                Ok(std::array::from_fn(|i| v[i] as f64))
            }
            None => Ok(self.host),
        }
    }
}

/// A gradient scale factor: read to the host, or a one-element tensor left on the device.
enum Factor {
    Host(f32),
    Device(Tensor<1>),
}

/// Multiplies every gradient of a module by a factor.
struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: Factor,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            let g = match &self.factor {
                Factor::Host(f) => g.mul_scalar(*f),
                Factor::Device(t) => g * t.clone().reshape([1; D]),
            };
            self.grads.register(param.id, g);
        }
    }
}

/// Scales all gradients together so their global L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`; burn's own clipping is per tensor): by
/// max_norm/(‖g‖ + 1e-6) where ‖g‖ > max_norm. `deferred` computes the factor as a tensor
/// (nothing read back; a NaN norm surfaces in the update's statistics); otherwise the norm
/// is read and checked at once. Returns the gradients and the norm before clipping (`[1]`).
pub fn clip_global_norm(
    mut grads: GradientsParams,
    model: &ActorCritic,
    max_norm: f32,
    deferred: bool,
) -> Result<(GradientsParams, Tensor<1>)> {
    let mut v = SquaredNorm {
        grads: &grads,
        total: None,
    };
    model.visit(&mut v);
    let Some(total) = v.total else {
        let dev = model.log_std.val().device();
        return Ok((grads, Tensor::zeros([1], &dev)));
    };
    let norm = total.sqrt().reshape([1]);
    let factor = if deferred {
        let dev = norm.device();
        let shrink = Tensor::<1>::full([1], max_norm, &dev).div(norm.clone().add_scalar(1e-6));
        Factor::Device(
            Tensor::<1>::ones([1], &dev).mask_where(norm.clone().greater_elem(max_norm), shrink),
        )
    } else {
        let n = host(norm.clone())?[0];
        if !n.is_finite() {
            return Err(Error::config(
                "training",
                "a gradient became NaN or infinite",
            ));
        }
        if n <= max_norm {
            return Ok((grads, norm));
        }
        Factor::Host(max_norm / (n + 1e-6))
    };
    model.visit(&mut Scale {
        grads: &mut grads,
        factor,
    });
    Ok((grads, norm))
}

/// Writes the metrics table (one row per update) atomically.
pub fn write_metrics_csv(history: &[UpdateMetrics], path: &Path) -> Result<()> {
    let mut csv = crate::report::Csv::new(&UpdateMetrics::CSV_HEADER)?;
    for m in history {
        csv.row(m.csv_row())?;
    }
    csv.save(path)
}
