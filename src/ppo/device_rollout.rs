//! Rollouts that keep observations and actions on the device (feature `learn-wgpu`): burn
//! runs on the engine's wgpu device, the WGSL runner copies each step's observations into
//! the policy's input tensor and reads the actions from the policy's output tensor, the
//! exploration noise is drawn on the device by the engine's counter RNG (the same draws as
//! the host collector's), and the observation normaliser's running statistics are merged on
//! the device. Per step only the engine's bookkeeping (rewards, flags, finished episodes)
//! reaches the host, in the step's one synchronisation; the values, log-probabilities and
//! final-observation values of all T steps and the normaliser's statistics are read back
//! once, at the end of the rollout.

use burn::tensor::{Device, Tensor, TensorData};

use crate::engine::spec::{EnvSpec, VecEnv};
use crate::error::{Error, Result};
use crate::gpu::noise::NoiseKernel;
use crate::ppo::model::{ActionBounds, ActorCritic, LOG_SQRT_2PI};
use crate::ppo::normalize::{ObsNormalizer, RewardScaler};
use crate::ppo::rollout::{diverged, ended, host, Rollout, Rows, NOISE_SALT};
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

fn io_of(env: &mut dyn VecEnv) -> Result<&mut dyn crate::engine::DeviceIo> {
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
        let obs = Tensor::<2>::zeros([env.num_envs(), env.spec().obs_dim()], device);
        io_of(env)?.reset_to(seed, TensorBuffer::of(&obs)?.rows())?;
        Self::with_obs(env, obs)
    }

    /// Starts from host observations (a resumed run's checkpoint).
    pub fn from_host(env: &mut dyn VecEnv, obs: &[f32], device: &Device) -> Result<Self> {
        let (n, od) = (env.num_envs(), env.spec().obs_dim());
        let obs = crate::ppo::rollout::tensor2(obs.to_vec(), n, od, device);
        Self::with_obs(env, obs)
    }

    /// The state around a current observation, with the noise kernel for `env`'s batch.
    fn with_obs(env: &mut dyn VecEnv, obs: Tensor<2>) -> Result<Self> {
        let (n, ad) = (env.num_envs(), env.spec().action_dim());
        let noise = NoiseKernel::new(io_of(env)?.context().clone(), n, ad)?;
        Ok(Self { obs, noise })
    }
}

/// Batch mean and population variance of `x` `[N, d]` per column (`[1, d]` each).
fn batch_moments(x: &Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let mean = x.clone().mean_dim(0);
    let var = (x.clone() - mean.clone()).square().mean_dim(0);
    (mean, var)
}

/// [`batch_moments`] read back to the host, in one readback.
fn moments(x: &Tensor<2>) -> Result<(Vec<f64>, Vec<f64>)> {
    let d = x.dims()[1];
    let (mean, var) = batch_moments(x);
    let both = host(Tensor::cat(vec![mean, var], 0))?;
    let f = |s: &[f32]| s.iter().map(|&v| v as f64).collect::<Vec<_>>();
    Ok((f(&both[..d]), f(&both[d..])))
}

/// The observation normaliser's running statistics as device tensors for one rollout:
/// each step's batch is merged on the device (the host's merge formula with the weights
/// na/(na+nb), nb/(na+nb) from the exact counts), and the host copy is brought up to date
/// once, at the end.
struct DeviceNorm {
    enabled: bool,
    clip: f32,
    mean: Tensor<2>,
    var: Tensor<2>,
    /// 1/√(σ² + 1e-8), recomputed when the statistics change.
    scale: Tensor<2>,
    count: f64,
}

impl DeviceNorm {
    fn upload(norm: &ObsNormalizer, device: &Device) -> Self {
        let f = |v: &[f64]| row(v.iter().map(|&x| x as f32).collect(), device);
        let var = f(&norm.stats.var);
        Self {
            enabled: norm.enabled,
            clip: norm.clip,
            mean: f(&norm.stats.mean),
            scale: Self::scale_of(&var),
            var,
            count: norm.stats.count,
        }
    }

    fn scale_of(var: &Tensor<2>) -> Tensor<2> {
        var.clone().add_scalar(1e-8).sqrt().recip()
    }

    /// clip((x − μ)/√(σ² + 1e-8), ±clip), or `x` when normalisation is off.
    fn apply(&self, x: &Tensor<2>) -> Tensor<2> {
        if !self.enabled {
            return x.clone();
        }
        ((x.clone() - self.mean.clone()) * self.scale.clone()).clamp(-self.clip, self.clip)
    }

    /// Merges the rows of `x` `[n, d]`.
    fn update(&mut self, x: &Tensor<2>) {
        if !self.enabled {
            return;
        }
        let nb = x.dims()[0] as f64;
        let tot = self.count + nb;
        let (wa, wb) = ((self.count / tot) as f32, (nb / tot) as f32);
        let (bmean, bvar) = batch_moments(x);
        let delta = bmean - self.mean.clone();
        self.var = self.var.clone().mul_scalar(wa)
            + bvar.mul_scalar(wb)
            + delta.clone().square().mul_scalar(wa * wb);
        self.mean = self.mean.clone() + delta.mul_scalar(wb);
        self.scale = Self::scale_of(&self.var);
        self.count = tot;
    }

    /// Writes the statistics back to the host normaliser (one readback).
    fn download(&self, norm: &mut ObsNormalizer) -> Result<()> {
        if !self.enabled {
            return Ok(());
        }
        let d = norm.stats.dim();
        let both = host(Tensor::cat(vec![self.mean.clone(), self.var.clone()], 0))?;
        norm.stats.mean = both[..d].iter().map(|&x| x as f64).collect();
        norm.stats.var = both[d..].iter().map(|&x| x as f64).collect();
        norm.stats.count = self.count;
        Ok(())
    }
}

/// [`ActionBounds`] on the device (the device form of `model::to_env_actions`), its four
/// rows uploaded once per rollout.
struct ActionMap {
    lo: Tensor<2>,
    hi: Tensor<2>,
    centre: Tensor<2>,
    half: Tensor<2>,
}

impl ActionMap {
    fn new(spec: &EnvSpec, device: &Device) -> Self {
        let b = ActionBounds::of(spec);
        Self {
            lo: row(b.lo, device),
            hi: row(b.hi, device),
            centre: row(b.centre, device),
            half: row(b.half, device),
        }
    }

    fn apply(&self, a: Tensor<2>) -> Tensor<2> {
        let clipped = a.max_pair(self.lo.clone()).min_pair(self.hi.clone());
        self.centre.clone() + self.half.clone() * clipped
    }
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
        let mut r = Rollout::empty(steps, n, od, ad);
        // Kept on the device for the whole rollout: observations, actions, and the values,
        // log-probabilities and final-observation values read back together at the end.
        let (mut all_obs, mut all_actions) = (Vec::new(), Vec::new());
        let (mut values, mut logps, mut finals) = (Vec::new(), Vec::new(), Vec::new());
        let mut truncated: Vec<bool> = Vec::with_capacity(steps * n);
        let mut norm = DeviceNorm::upload(self.obs_norm, device);
        let to_env = ActionMap::new(&spec, device);
        let mut obs_n = norm.apply(&self.state.obs);
        for t in 0..steps {
            let mean = model.mean(obs_n.clone());
            values.push(model.value(obs_n.clone()));
            let z = Tensor::<2>::empty([n, ad], device);
            let step = (self.step_index + t as u64) as u32;
            let zb = TensorBuffer::of(&z)?;
            self.state
                .noise
                .draw_to(self.seed ^ NOISE_SALT, step, zb.rows())?;
            drop(zb);
            let actions = mean + std.clone() * z.clone();
            logps.push(
                z.square()
                    .sum_dim(1)
                    .squeeze_dim::<1>(1)
                    .mul_scalar(-0.5)
                    .add_scalar(logp_const),
            );
            let act_env = to_env.apply(actions.clone());
            let next = Tensor::<2>::empty([n, od], device);
            let fin = Tensor::<2>::empty([n, od], device);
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
                return Err(diverged());
            }
            let ended = ended(&batch);
            // V(final observation), queued only when some env truncated (the flags are on
            // the host already) and read at the end: no extra synchronisation. Rows of envs
            // that did not truncate are masked to 0 there.
            let any = (0..n).any(|e| batch.truncated[e] && !batch.terminated[e]);
            finals.push(if any {
                model.value(norm.apply(&fin))
            } else {
                Tensor::zeros([n], device)
            });
            r.rewards.extend(self.rewards.scale(&batch.reward, &ended));
            r.terminated.extend_from_slice(&batch.terminated);
            truncated.extend((0..n).map(|e| batch.truncated[e] && !batch.terminated[e]));
            r.ended.extend(ended);
            r.episodes.extend(batch.ended.iter().copied());
            all_obs.push(obs_n);
            all_actions.push(actions);
            norm.update(&next);
            obs_n = norm.apply(&next);
            self.state.obs = next;
        }
        values.push(model.value(obs_n));
        let tn = steps * n;
        let v = host(Tensor::cat(
            vec![
                Tensor::cat(values, 0),
                Tensor::cat(logps, 0),
                Tensor::cat(finals, 0),
            ],
            0,
        ))?;
        r.values = v[..tn].to_vec();
        r.last_values = v[tn..tn + n].to_vec();
        r.logp = v[tn + n..2 * tn + n].to_vec();
        r.final_values = truncated
            .iter()
            .zip(&v[2 * tn + n..])
            .map(|(&t, &fv)| if t { fv } else { 0.0 })
            .collect();
        norm.download(self.obs_norm)?;
        r.obs = Rows::Device(Tensor::cat(all_obs, 0));
        r.actions = Rows::Device(Tensor::cat(all_actions, 0));
        Ok(r)
    }
}
