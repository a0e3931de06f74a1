//! Rollouts that keep observations and actions on the device (feature `learn-wgpu`): burn
//! runs on the engine's wgpu device, the WGSL runner copies each step's observations into
//! the policy's input tensor and reads the actions from the policy's output tensor, the
//! exploration noise is drawn on the device by the engine's counter RNG (the same draws as
//! the host collector's), and the normaliser's statistics are reduced on the device. Per
//! step only rewards, flags, finished episodes, the values and log-probabilities (N floats
//! each) and the batch moments of the observations (2 × obs_dim floats) reach the host.

use burn::tensor::{Device, Tensor, TensorData};

use crate::env::spec::{EnvSpec, VecEnv};
use crate::error::{Error, Result};
use crate::gpu::noise::NoiseKernel;
use crate::ppo::model::{ActorCritic, LOG_SQRT_2PI};
use crate::ppo::normalize::{ObsNormalizer, RewardScaler};
use crate::ppo::rollout::{host, Rollout, Rows, NOISE_SALT};
use crate::ppo::shared::TensorBuffer;

/// What a device-resident run carries between rollouts.
pub struct DeviceState {
    /// Raw current observation `[N, obs_dim]`, on the device.
    pub obs: Tensor<2>,
    noise: NoiseKernel,
}

fn row(v: Vec<f32>, device: &Device) -> Tensor<2> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [1, n]), device)
}

fn io_of(env: &mut dyn VecEnv) -> Result<&mut dyn crate::env::DeviceIo> {
    env.device_io().ok_or_else(|| {
        Error::config(
            "runner",
            "device-resident rollouts need the envs on the wgpu runner",
        )
    })
}

impl DeviceState {
    /// The start of a device-resident run: burn's device on the batch's own wgpu device,
    /// the batch reset with `seed` into a tensor there, and `obs_norm` updated with it.
    pub fn start(
        env: &mut dyn VecEnv,
        seed: u64,
        obs_norm: &mut ObsNormalizer,
    ) -> Result<(Device, Self)> {
        let ctx = io_of(env)?.context().clone();
        let plain = crate::ppo::shared::burn_device(&ctx)?;
        let state = Self::reset(env, seed, &plain)?;
        if obs_norm.enabled {
            let (m, v) = moments(&state.obs)?;
            obs_norm.stats.merge(&m, &v, env.num_envs());
        }
        Ok((plain, state))
    }

    /// Resets `env` with `seed` straight into a device tensor.
    pub fn reset(env: &mut dyn VecEnv, seed: u64, device: &Device) -> Result<Self> {
        let (n, od, ad) = (
            env.num_envs(),
            env.spec().obs_dim(),
            env.spec().action_dim(),
        );
        let obs = Tensor::<2>::zeros([n, od], device);
        let io = io_of(env)?;
        io.reset_to(seed, TensorBuffer::of(&obs)?.rows())?;
        let noise = NoiseKernel::new(io.context().clone(), n, ad)?;
        Ok(Self { obs, noise })
    }

    /// Starts from host observations (a resumed run's checkpoint).
    pub fn from_host(env: &mut dyn VecEnv, obs: &[f32], device: &Device) -> Result<Self> {
        let (n, od, ad) = (
            env.num_envs(),
            env.spec().obs_dim(),
            env.spec().action_dim(),
        );
        let obs = crate::ppo::rollout::tensor2(obs.to_vec(), n, od, device);
        let noise = NoiseKernel::new(io_of(env)?.context().clone(), n, ad)?;
        Ok(Self { obs, noise })
    }
}

/// Batch mean and population variance of `x` `[N, d]` per column, in one readback.
pub fn moments(x: &Tensor<2>) -> Result<(Vec<f64>, Vec<f64>)> {
    let d = x.dims()[1];
    let mean = x.clone().mean_dim(0);
    let var = (x.clone() - mean.clone()).square().mean_dim(0);
    let both = host(Tensor::cat(vec![mean, var], 0))?;
    let f = |s: &[f32]| s.iter().map(|&v| v as f64).collect::<Vec<_>>();
    Ok((f(&both[..d]), f(&both[d..])))
}

/// clip((x − μ)·s, ±clip) with the normaliser's current statistics (identity when off).
fn normalise(norm: &ObsNormalizer, x: &Tensor<2>, device: &Device) -> Tensor<2> {
    if !norm.enabled {
        return x.clone();
    }
    let mean = row(norm.stats.mean.iter().map(|&m| m as f32).collect(), device);
    let scale = row(norm.scale().iter().map(|&s| s as f32).collect(), device);
    ((x.clone() - mean) * scale).clamp(-norm.clip, norm.clip)
}

/// Centre + half-range · clip(a, ±1) per action dimension (identity for unbounded ones),
/// the device form of `model::to_env_actions`.
fn env_actions(spec: &EnvSpec, a: Tensor<2>, device: &Device) -> Tensor<2> {
    let (mut lo, mut hi, mut centre, mut half) = (vec![], vec![], vec![], vec![]);
    for f in &spec.action {
        let bounded = f.lo.is_finite() && f.hi.is_finite();
        lo.push(if bounded { -1.0 } else { f32::MIN });
        hi.push(if bounded { 1.0 } else { f32::MAX });
        centre.push(if bounded { 0.5 * (f.lo + f.hi) } else { 0.0 });
        half.push(if bounded { 0.5 * (f.hi - f.lo) } else { 1.0 });
    }
    let clipped = a.max_pair(row(lo, device)).min_pair(row(hi, device));
    row(centre, device) + row(half, device) * clipped
}

/// Collects T steps of every env with observations and actions on the device.
pub struct DeviceCollector<'a> {
    pub env: &'a mut dyn VecEnv,
    pub state: &'a mut DeviceState,
    pub obs_norm: &'a mut ObsNormalizer,
    pub rewards: &'a mut RewardScaler,
    pub seed: u64,
    pub step_index: u64,
}

impl DeviceCollector<'_> {
    /// T steps under `model` (a non-autodiff copy of the policy on the shared device).
    pub fn collect(
        &mut self,
        model: &ActorCritic,
        steps: usize,
        device: &Device,
    ) -> Result<Rollout> {
        let spec = self.env.spec().clone();
        let (n, od, ad) = (self.env.num_envs(), spec.obs_dim(), spec.action_dim());
        let log_std = model.log_std.val();
        let log_std_sum: f32 = host(log_std.clone())?.iter().sum();
        let std = log_std.exp().unsqueeze_dim::<2>(0);
        let logp_const = -log_std_sum - ad as f32 * LOG_SQRT_2PI;
        let mut r = Rollout {
            steps,
            num_envs: n,
            obs_dim: od,
            action_dim: ad,
            ..Rollout::default()
        };
        let (mut all_obs, mut all_actions) = (Vec::new(), Vec::new());
        let mut obs_n = normalise(self.obs_norm, &self.state.obs, device);
        for t in 0..steps {
            let mean = model.mean(obs_n.clone());
            let value = model.value(obs_n.clone());
            let z = Tensor::<2>::zeros([n, ad], device);
            let step = (self.step_index + t as u64) as u32;
            let zb = TensorBuffer::of(&z)?;
            self.state
                .noise
                .draw_to(self.seed ^ NOISE_SALT, step, zb.rows())?;
            drop(zb);
            let actions = mean + std.clone() * z.clone();
            let logp = z
                .square()
                .sum_dim(1)
                .mul_scalar(-0.5)
                .add_scalar(logp_const);
            let act_env = env_actions(&spec, actions.clone(), device);
            let next = Tensor::<2>::zeros([n, od], device);
            let fin = Tensor::<2>::zeros([n, od], device);
            let nan_before = self.env.nan_actions()?;
            let batch = {
                let (ab, ob, fb) = (
                    TensorBuffer::of(&act_env)?,
                    TensorBuffer::of(&next)?,
                    TensorBuffer::of(&fin)?,
                );
                io_of(self.env)?.step_from(ab.rows(), ob.rows(), fb.rows())?
            };
            if self.env.nan_actions()? != nan_before {
                return Err(Error::config(
                    "policy",
                    "the policy produced a NaN or infinite action (diverged training)",
                ));
            }
            let ended: Vec<bool> = batch
                .terminated
                .iter()
                .zip(&batch.truncated)
                .map(|(a, b)| *a || *b)
                .collect();
            let mut final_values = vec![0.0f32; n];
            if (0..n).any(|e| batch.truncated[e] && !batch.terminated[e]) {
                let v = host(model.value(normalise(self.obs_norm, &fin, device)))?;
                for e in (0..n).filter(|&e| batch.truncated[e] && !batch.terminated[e]) {
                    final_values[e] = v[e];
                }
            }
            r.rewards.extend(self.rewards.scale(&batch.reward, &ended));
            r.values.extend(host(value)?);
            r.logp.extend(host(logp.squeeze_dim::<1>(1))?);
            r.terminated.extend_from_slice(&batch.terminated);
            r.ended.extend(ended);
            r.final_values.extend(final_values);
            r.episodes.extend(batch.ended.iter().copied());
            all_obs.push(obs_n);
            all_actions.push(actions);
            if self.obs_norm.enabled {
                let (m, v) = moments(&next)?;
                self.obs_norm.stats.merge(&m, &v, n);
            }
            obs_n = normalise(self.obs_norm, &next, device);
            self.state.obs = next;
        }
        r.last_values = host(model.value(obs_n))?;
        r.obs = Rows::Device(Tensor::cat(all_obs, 0));
        r.actions = Rows::Device(Tensor::cat(all_actions, 0));
        Ok(r)
    }
}
