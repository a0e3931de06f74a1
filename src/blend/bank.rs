//! The policy bank: N frozen sub-policies evaluated for every env in one batched pass. Each
//! layer's weights are stacked into `[N, in, out]` tensors, the observation is normalised
//! with each policy's own statistics by broadcasting (`[1, B, obs]` against `[N, 1, obs]`),
//! and one batched matmul per layer gives all N mean actions `[N, B, A]`; the blend
//! `(1/N)·Σᵢ wᵢ·πᵢ(s)` is one more broadcast and a sum over the policy axis; so are the
//! other mixers of [`crate::blend::mixer`] (softmax weights, and the precision-weighted mean
//! with each policy's own σ). There is no loop over policies or envs per step.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};

use crate::blend::mixer::MixerKind;
use crate::engine::spec::EnvSpec;
use crate::error::{Error, Result};
use crate::ppo::eval::Policy;
use crate::ppo::model::{ActionBounds, Mlp};
use crate::ppo::rollout::{host, tensor2};
use crate::ppo::tanh::tanh;
use crate::ppo::Checkpoint;

/// One stacked linear layer: `[N, in, out]` weights and `[N, 1, out]` biases.
struct Stacked {
    weight: Tensor<3>,
    bias: Tensor<3>,
}

/// N sub-policies of one env, stacked for batched evaluation.
pub struct PolicyBank {
    names: Vec<String>,
    spec: EnvSpec,
    device: Device,
    layers: Vec<Stacked>,
    /// `[N, 1, obs]`: each policy's observation mean and 1/std (0 and 1 when it trained
    /// without normalisation).
    norm_mean: Tensor<3>,
    norm_scale: Tensor<3>,
    /// The normalised observation's clip (the same for every policy; ∞ without one).
    clip: f32,
    /// `[1, 1, A]`: the map of policy actions in [−1, 1] to the env's bounds.
    centre: Tensor<3>,
    half: Tensor<3>,
    /// `[N, 1, A]`: each policy's precision 1/σ² in the env's action units (its Gaussian's
    /// state-independent σ = half·e^{log σ}).
    precision: Tensor<3>,
    /// The same σ on the host, `[N, A]`.
    sigma: Vec<f32>,
}

/// What [`PolicyBank::mix`] gives for a batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Mixed {
    /// The env actions `[B, A]`.
    pub actions: Vec<f32>,
    /// The weights each env's sub-policies got `[B, N]` (`linear`: w as given; the others:
    /// softmax(z), summing to 1).
    pub weights: Vec<f32>,
}

/// Why the sub-policy checkpoint of `run` cannot join a bank for `spec`, if it cannot.
fn check_fits(ck: &Checkpoint, spec: &EnvSpec, run: &Path) -> Result<EnvSpec> {
    let bad = |msg: String| Error::Checkpoint {
        path: run.display().to_string(),
        msg,
    };
    let theirs = ck.state.config.env.spec()?;
    if theirs.name != spec.name {
        return Err(bad(format!(
            "a sub-policy of env {}, the bank is for env {}",
            theirs.name, spec.name
        )));
    }
    if theirs.obs_dim() != spec.obs_dim() || theirs.action_dim() != spec.action_dim() {
        return Err(bad(format!(
            "a sub-policy with {} observations and {} actions, the bank's env has {} and {} \
             (another mode of the env?)",
            theirs.obs_dim(),
            theirs.action_dim(),
            spec.obs_dim(),
            spec.action_dim()
        )));
    }
    Ok(theirs)
}

impl PolicyBank {
    /// The bank of the trained runs `dirs` (name, run directory or checkpoint file), each
    /// checked against `spec`: a missing, corrupt or mismatched checkpoint (another env, other
    /// observation or action sizes) is an error naming its file.
    pub fn load(dirs: &[(String, PathBuf)], spec: &EnvSpec) -> Result<Self> {
        let mut policies = Vec::new();
        for (name, dir) in dirs {
            let ck = Checkpoint::load(dir)?;
            let theirs = check_fits(&ck, spec, dir)?;
            let policy = Policy::from_checkpoint(&ck, theirs).map_err(|e| Error::Checkpoint {
                path: dir.display().to_string(),
                msg: e.to_string(),
            })?;
            policies.push((name.clone(), policy));
        }
        Self::new(policies)
    }

    /// The bank of `policies` (all of one env; at least one).
    pub fn new(policies: Vec<(String, Policy)>) -> Result<Self> {
        let Some((_, first)) = policies.first() else {
            return Err(Error::config("sub-policies", "a bank needs at least one"));
        };
        let spec = first.spec.clone();
        let device = first.device.clone();
        let (od, ad) = (spec.obs_dim(), spec.action_dim());
        let clip_of = |p: &Policy| {
            if p.obs_norm.enabled {
                p.obs_norm.clip
            } else {
                f32::INFINITY
            }
        };
        let clip = clip_of(first);
        for (name, p) in &policies {
            if p.spec.obs_dim() != od || p.spec.action_dim() != ad || p.spec.name != spec.name {
                return Err(Error::config(
                    "sub-policies",
                    format!("`{name}` is for another env than the first sub-policy"),
                ));
            }
            if clip_of(p) != clip {
                return Err(Error::config(
                    "sub-policies",
                    format!("`{name}` clips its normalised observations differently"),
                ));
            }
        }
        let bounds = ActionBounds::of(&spec);
        if bounds.lo.iter().any(|l| !l.is_finite()) {
            return Err(Error::config(
                "sub-policies",
                "a bank blends bounded actions only",
            ));
        }
        let mlps: Vec<&Mlp> = policies.iter().map(|(_, p)| &p.model.actor).collect();
        let stack =
            |layer: fn(&Mlp) -> &burn::nn::Linear| -> Result<Stacked> {
                let w: Vec<Tensor<2>> = mlps.iter().map(|m| layer(m).weight.val()).collect();
                let b =
                    mlps.iter()
                        .map(|m| {
                            layer(m).bias.as_ref().map(|b| b.val()).ok_or_else(|| {
                                Error::config("sub-policies", "a layer without a bias")
                            })
                        })
                        .collect::<Result<Vec<Tensor<1>>>>()?;
                Ok(Stacked {
                    weight: Tensor::stack(w, 0),
                    bias: Tensor::<1>::stack::<2>(b, 0).unsqueeze_dim(1),
                })
            };
        let layers = vec![stack(|m| &m.l1)?, stack(|m| &m.l2)?, stack(|m| &m.out)?];
        let n = policies.len();
        let (mut mean, mut scale) = (Vec::with_capacity(n * od), Vec::with_capacity(n * od));
        for (_, p) in &policies {
            if p.obs_norm.enabled {
                mean.extend(p.obs_norm.stats.mean.iter().map(|&m| m as f32));
                scale.extend(p.obs_norm.scale().iter().map(|&s| s as f32));
            } else {
                mean.extend(std::iter::repeat_n(0.0, od));
                scale.extend(std::iter::repeat_n(1.0, od));
            }
        }
        let t3 =
            |v: Vec<f32>, shape: [usize; 3]| Tensor::from_data(TensorData::new(v, shape), &device);
        let mut sigma = Vec::with_capacity(n * ad);
        for (name, p) in &policies {
            let ls = host(p.model.log_std.val())?;
            for (j, l) in ls.iter().enumerate() {
                let s = bounds.half[j] * l.exp();
                if !(s.is_finite() && s > 0.0) {
                    return Err(Error::config(
                        "sub-policies",
                        format!("`{name}` has a standard deviation {s} in action {j}"),
                    ));
                }
                sigma.push(s);
            }
        }
        let precision = sigma.iter().map(|s| 1.0 / (s * s)).collect();
        Ok(Self {
            precision: t3(precision, [n, 1, ad]),
            sigma,
            names: policies.iter().map(|(n, _)| n.clone()).collect(),
            norm_mean: t3(mean, [n, 1, od]),
            norm_scale: t3(scale, [n, 1, od]),
            clip,
            centre: t3(bounds.centre.clone(), [1, 1, ad]),
            half: t3(bounds.half.clone(), [1, 1, ad]),
            layers,
            spec,
            device,
        })
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Every policy's deterministic env action for raw observations `[B, obs]`: `[N, B, A]`.
    fn actions(&self, obs: &[f32]) -> Tensor<3> {
        let od = self.spec.obs_dim();
        let b = obs.len() / od;
        let x = tensor2(obs.to_vec(), b, od, &self.device).unsqueeze_dim::<3>(0);
        let mut h = (x - self.norm_mean.clone()) * self.norm_scale.clone();
        if self.clip.is_finite() {
            h = h.clamp(-self.clip, self.clip);
        }
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = h.matmul(l.weight.clone()) + l.bias.clone();
            if i < last {
                h = tanh(h);
            }
        }
        self.centre.clone() + self.half.clone() * h.clamp(-1.0, 1.0)
    }

    /// Every policy's env action, `[N, B, A]` on the host.
    pub fn each(&self, obs: &[f32]) -> Result<Vec<f32>> {
        host(self.actions(obs))
    }

    /// Each policy's σ per action entry in the env's units, `[N, A]`.
    pub fn sigma(&self) -> &[f32] {
        &self.sigma
    }

    /// The env actions and weights of mixer `kind` for raw observations `[B, obs]` and the
    /// mixer's actions `[B, N]` (inside [`MixerKind::action_bounds`]), all envs and policies
    /// in one pass.
    pub fn mix(&self, kind: MixerKind, obs: &[f32], z: &[f32]) -> Result<Mixed> {
        let (od, ad, n) = (self.spec.obs_dim(), self.spec.action_dim(), self.len());
        if !obs.len().is_multiple_of(od) || z.len() != obs.len() / od * n {
            return Err(Error::Shape {
                what: "mixer actions".into(),
                expected: obs.len() / od * n,
                got: z.len(),
            });
        }
        let b = obs.len() / od;
        let z = tensor2(z.to_vec(), b, n, &self.device);
        let w = if kind.logits() {
            // softmax over the policy axis, from the row's largest logit.
            let e = (z.clone() - z.max_dim(1)).exp();
            e.clone() / e.sum_dim(1)
        } else {
            z
        };
        // [B, N] → [N, B, 1], broadcast over the action entries.
        let wn = w.clone().swap_dims(0, 1).unsqueeze_dim::<3>(2);
        let pi = self.actions(obs);
        let mixed = match kind {
            MixerKind::Linear => (pi * wn).sum_dim(0).div_scalar(n as f32),
            MixerKind::Convex | MixerKind::Gated => (pi * wn).sum_dim(0),
            MixerKind::Product => {
                let p = wn * self.precision.clone();
                (pi * p.clone()).sum_dim(0) / p.sum_dim(0)
            }
        };
        Ok(Mixed {
            actions: host(mixed.reshape([b, ad]))?,
            weights: host(w)?,
        })
    }

    /// The blended env actions `[B, A]`, `(1/N)·Σᵢ wᵢ·πᵢ(s)`, for raw observations `[B, obs]`
    /// and weights `[B, N]`.
    pub fn blend(&self, obs: &[f32], weights: &[f32]) -> Result<Vec<f32>> {
        Ok(self.mix(MixerKind::Linear, obs, weights)?.actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::assist::{AssistConfig, Mode};
    use crate::envs::EnvConfig;
    use crate::ppo::model::ActorCritic;
    use crate::ppo::normalize::ObsNormalizer;

    fn policy(seed: u64, spec: &EnvSpec, device: &Device) -> Policy {
        let (od, ad) = (spec.obs_dim(), spec.action_dim());
        let mut model = ActorCritic::new(od, ad, 16, 0.0, seed, device);
        // A head big enough that actions span the bounds (the init's is 0.01).
        let w = model.actor.out.weight.val().mul_scalar(150.0);
        model.actor.out.weight = burn::module::Param::from_tensor(w);
        let mut obs_norm = ObsNormalizer::new(od, true, 10.0);
        let rows: Vec<f32> = (0..od * 40)
            .map(|i| ((i as u64 * 7 + seed * 13) % 17) as f32 * 0.3 - 2.0)
            .collect();
        obs_norm.stats.update(&rows);
        Policy {
            model,
            obs_norm,
            spec: spec.clone(),
            device: device.clone(),
        }
    }

    #[test]
    fn batched_blend_equals_the_per_policy_loop() {
        let device = Device::flex();
        let cfg = AssistConfig {
            mode: Mode::CoOptimisation,
            ..AssistConfig::default()
        };
        let spec = EnvConfig::Assist(cfg).spec().unwrap();
        let (od, ad) = (spec.obs_dim(), spec.action_dim());
        let policies: Vec<Policy> = (0..3).map(|s| policy(s + 1, &spec, &device)).collect();
        let b = 37;
        let obs: Vec<f32> = (0..b * od)
            .map(|i| ((i * 31) % 23) as f32 * 0.2 - 2.0)
            .collect();
        let weights: Vec<f32> = (0..b * 3).map(|i| ((i * 11) % 7) as f32 * 0.5).collect();
        let singles: Vec<Vec<f32>> = policies.iter().map(|p| p.act(&obs).unwrap()).collect();
        let bank = PolicyBank::new(
            policies
                .into_iter()
                .enumerate()
                .map(|(i, p)| (format!("p{i}"), p))
                .collect(),
        )
        .unwrap();
        let each = bank.each(&obs).unwrap();
        let mixed = bank.blend(&obs, &weights).unwrap();
        let mut saturated = 0;
        for e in 0..b {
            for j in 0..ad {
                let mut want = 0.0f32;
                for (i, single) in singles.iter().enumerate() {
                    let a = single[e * ad + j];
                    let got = each[(i * b + e) * ad + j];
                    assert!(
                        (got - a).abs() <= 1e-6,
                        "policy {i} env {e} action {j}: {got} vs {a}"
                    );
                    saturated += (a.abs() == 1.0) as usize;
                    want += weights[e * 3 + i] * a;
                }
                want /= 3.0;
                let got = mixed[e * ad + j];
                assert!(
                    (got - want).abs() <= 1e-6,
                    "env {e} action {j}: {got} vs {want}"
                );
            }
        }
        // The policies differ and some actions reach the bounds (so the clamp is exercised).
        assert!(
            saturated > 0 && saturated < 3 * b * ad,
            "{saturated} saturated"
        );
        assert!((0..b * ad).any(|k| (singles[0][k] - singles[1][k]).abs() > 0.05));
    }

    #[test]
    fn every_batched_mixer_equals_the_per_env_formula() {
        use crate::blend::mixer::{mix_one, LOGIT_BOUND};
        let device = Device::flex();
        let cfg = AssistConfig {
            mode: Mode::CoOptimisation,
            ..AssistConfig::default()
        };
        let spec = EnvConfig::Assist(cfg).spec().unwrap();
        let (od, ad) = (spec.obs_dim(), spec.action_dim());
        let mut policies: Vec<Policy> = (0..3).map(|s| policy(s + 4, &spec, &device)).collect();
        // Different σ per policy and action entry, so that the product differs from convex.
        for (i, p) in policies.iter_mut().enumerate() {
            let ls: Vec<f32> = (0..ad)
                .map(|j| -0.8 + 0.3 * ((i * 5 + j * 3) % 7) as f32)
                .collect();
            p.model.log_std = burn::module::Param::from_tensor(Tensor::from_data(
                TensorData::new(ls, [ad]),
                &device,
            ));
        }
        let b = 29;
        let obs: Vec<f32> = (0..b * od)
            .map(|i| ((i * 17) % 29) as f32 * 0.15 - 2.0)
            .collect();
        let singles: Vec<Vec<f32>> = policies.iter().map(|p| p.act(&obs).unwrap()).collect();
        let bank = PolicyBank::new(
            policies
                .into_iter()
                .enumerate()
                .map(|(i, p)| (format!("p{i}"), p))
                .collect(),
        )
        .unwrap();
        let sigma: Vec<Vec<f32>> = bank.sigma().chunks(ad).map(|c| c.to_vec()).collect();
        for kind in MixerKind::ALL {
            let (lo, hi) = kind.action_bounds(3);
            let z: Vec<f32> = (0..b * 3)
                .map(|i| lo + (hi - lo) * ((i * 11) % 13) as f32 / 12.0)
                .collect();
            let got = bank.mix(kind, &obs, &z).unwrap();
            for e in 0..b {
                let acts: Vec<Vec<f32>> = singles
                    .iter()
                    .map(|s| s[e * ad..(e + 1) * ad].to_vec())
                    .collect();
                let want = mix_one(kind, &acts, &sigma, &z[e * 3..(e + 1) * 3]);
                for j in 0..ad {
                    let g = got.actions[e * ad + j];
                    assert!(
                        (g - want[j]).abs() <= 2e-6,
                        "{kind} env {e} action {j}: {g} vs {}",
                        want[j]
                    );
                }
                let w = &got.weights[e * 3..(e + 1) * 3];
                if kind.logits() {
                    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{w:?}");
                } else {
                    assert_eq!(w, &z[e * 3..(e + 1) * 3]);
                }
            }
        }
        assert!(LOGIT_BOUND > 0.0);
        // linear through `mix` is today's `blend`.
        let w: Vec<f32> = (0..b * 3).map(|i| ((i * 5) % 7) as f32 * 0.5).collect();
        assert_eq!(
            bank.blend(&obs, &w).unwrap(),
            bank.mix(MixerKind::Linear, &obs, &w).unwrap().actions
        );
    }

    #[test]
    fn blend_weights_of_the_wrong_size_are_refused() {
        let device = Device::flex();
        let spec = EnvConfig::Assist(AssistConfig::default()).spec().unwrap();
        let bank = PolicyBank::new(vec![("a".into(), policy(1, &spec, &device))]).unwrap();
        let obs = vec![0.0; 2 * spec.obs_dim()];
        assert!(bank.blend(&obs, &[1.0; 3]).is_err());
        assert_eq!(
            bank.blend(&obs, &[1.0; 2]).unwrap().len(),
            2 * spec.action_dim()
        );
    }
}
