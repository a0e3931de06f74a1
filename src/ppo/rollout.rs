//! Rollout storage and collection: T steps of all N envs straight from the batched engine,
//! one `VecEnv::step` (one bulk transfer of observations) and one policy forward for the
//! whole batch per step, with action noise from the counter-based RNG so that a run (and a
//! resumed run) is reproducible.

use burn::tensor::{Device, Tensor, TensorData};

use crate::engine::rng::RngKey;
use crate::engine::spec::{EpisodeEnd, StepBatch, VecEnv};
use crate::error::{Error, Result};
use crate::ppo::model::{to_env_actions, ActorCritic, LOG_SQRT_2PI};
use crate::ppo::normalize::{ObsNormalizer, RewardScaler};

/// Salt of the action-noise stream (keys are (seed ^ salt, env, step)).
pub(crate) const NOISE_SALT: u64 = 0xac71_0000_0000_0000;

/// `[rows, cols]` rollout data: on the host, or already a tensor on the learner's device
/// (a rollout that kept its observations on the device).
#[derive(Clone, Debug)]
pub enum Rows {
    Host(Vec<f32>),
    Device(Tensor<2>),
}

impl Default for Rows {
    fn default() -> Self {
        Rows::Host(Vec::new())
    }
}

impl Rows {
    /// The rows as a `[rows, cols]` tensor on `device` (the device tensor itself, no copy).
    pub fn tensor(&self, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        match self {
            Rows::Host(v) => tensor2(v.clone(), rows, cols, device),
            Rows::Device(t) => t.clone(),
        }
    }

    /// The rows on the host (a readback for device rows).
    pub fn to_host(&self) -> Result<Vec<f32>> {
        match self {
            Rows::Host(v) => Ok(v.clone()),
            Rows::Device(t) => host(t.clone()),
        }
    }
}

/// One rollout, every array `[T, N, …]` step-major.
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    pub steps: usize,
    pub num_envs: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Normalised observations the policy saw.
    pub obs: Rows,
    /// Policy-space actions (before the map to the env's bounds).
    pub actions: Rows,
    pub logp: Vec<f32>,
    pub values: Vec<f32>,
    /// Rewards as learned from (scaled when reward normalisation is on).
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub ended: Vec<bool>,
    /// V(final observation) of steps that ended (0 elsewhere).
    pub final_values: Vec<f32>,
    /// `[N]`: V of the observation after the last step.
    pub last_values: Vec<f32>,
    /// Episodes that finished during the rollout (raw, unscaled returns).
    pub episodes: Vec<EpisodeEnd>,
}

impl Rollout {
    /// An empty rollout of `steps` × `num_envs` for an env with these dimensions.
    pub fn empty(steps: usize, num_envs: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            steps,
            num_envs,
            obs_dim,
            action_dim,
            ..Self::default()
        }
    }
}

/// Per env: did its episode end (terminated or truncated) in this step.
pub fn ended(batch: &StepBatch) -> Vec<bool> {
    let pairs = batch.terminated.iter().zip(&batch.truncated);
    pairs.map(|(a, b)| *a || *b).collect()
}

/// The error of a policy whose actions became NaN or infinite.
pub fn diverged() -> Error {
    Error::Diverged("the policy produced a NaN or infinite action".into())
}

/// `[rows, cols]` host data as a tensor on `device`.
pub fn tensor2(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// A tensor's values on the host.
pub fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| Error::Gpu(format!("reading a tensor back: {e:?}")))
}

/// Policy mean and value of a batch of normalised observations, in one forward each (the
/// actor's and the critic's on two threads: they share nothing).
pub fn forward(
    model: &ActorCritic,
    obs: &[f32],
    obs_dim: usize,
    device: &Device,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let x = tensor2(obs.to_vec(), obs.len() / obs_dim, obs_dim, device);
    let (mean, value) = rayon::join(
        || host(model.mean(x.clone())),
        || host(model.value(x.clone())),
    );
    Ok((mean?, value?))
}

/// What the collector carries from one rollout to the next.
pub struct Collector<'a> {
    pub env: &'a mut dyn VecEnv,
    pub obs_norm: &'a mut ObsNormalizer,
    pub rewards: &'a mut RewardScaler,
    /// Raw current observation `[N, obs_dim]`.
    pub obs: &'a mut Vec<f32>,
    pub seed: u64,
    /// Index of the first step of this rollout (for the noise stream).
    pub step_index: u64,
}

impl Collector<'_> {
    /// T steps of every env under `model` (a non-autodiff copy of the policy).
    pub fn collect(
        &mut self,
        model: &ActorCritic,
        steps: usize,
        device: &Device,
    ) -> Result<Rollout> {
        let spec = self.env.spec().clone();
        let (n, od, ad) = (self.env.num_envs(), spec.obs_dim(), spec.action_dim());
        let std: Vec<f32> = host(model.log_std.val().exp())?;
        let log_std_sum: f32 = std.iter().map(|s| s.ln()).sum();
        let mut r = Rollout::empty(steps, n, od, ad);
        let (mut all_obs, mut all_actions) = (Vec::new(), Vec::new());
        let mut obs_n = self.obs_norm.apply(self.obs);
        for t in 0..steps {
            let (mean, value) = forward(model, &obs_n, od, device)?;
            let mut actions = vec![0.0f32; n * ad];
            let mut logp = vec![0.0f32; n];
            let step = (self.step_index + t as u64) as u32;
            for e in 0..n {
                let key = RngKey::new(self.seed ^ NOISE_SALT, e as u32, step);
                let mut sq = 0.0;
                for j in 0..ad {
                    let z = key.normal(j as u32);
                    actions[e * ad + j] = mean[e * ad + j] + std[j] * z;
                    sq += z * z;
                }
                logp[e] = -0.5 * sq - log_std_sum - ad as f32 * LOG_SQRT_2PI;
            }
            if actions.iter().any(|a| !a.is_finite()) {
                return Err(diverged());
            }
            let batch = self.env.step(&to_env_actions(&spec, &actions))?;
            let ended = ended(&batch);
            let mut final_values = vec![0.0f32; n];
            let truncated_rows: Vec<usize> = (0..n)
                .filter(|&e| batch.truncated[e] && !batch.terminated[e])
                .collect();
            if !truncated_rows.is_empty() {
                let fo: Vec<f32> = truncated_rows
                    .iter()
                    .flat_map(|&e| batch.final_obs[e * od..(e + 1) * od].iter().copied())
                    .collect();
                let (_, v) = forward(model, &self.obs_norm.apply(&fo), od, device)?;
                for (k, &e) in truncated_rows.iter().enumerate() {
                    final_values[e] = v[k];
                }
            }
            r.rewards.extend(self.rewards.scale(&batch.reward, &ended));
            all_obs.extend_from_slice(&obs_n);
            all_actions.extend(actions);
            r.logp.extend(logp);
            r.values.extend(value);
            r.terminated.extend_from_slice(&batch.terminated);
            r.ended.extend(ended);
            r.final_values.extend(final_values);
            r.episodes.extend(batch.ended.iter().copied());
            obs_n = self.obs_norm.update_apply(&batch.obs);
            *self.obs = batch.obs;
        }
        r.last_values = forward(model, &obs_n, od, device)?.1;
        r.obs = Rows::Host(all_obs);
        r.actions = Rows::Host(all_actions);
        Ok(r)
    }
}
