//! The training configuration: one struct with each field's meaning and default, a preset
//! per env, TOML overrides (`--config ppo.toml`) and validation that names the bad field.
//! Saved as `config.json` next to every run (a burn [`Config`]).

use std::path::Path;

use burn::config::Config;
use serde::{Deserialize, Serialize};

use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::gpu::context::{check_alloc, Memory};

/// Where burn runs the policy and its update.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LearnDevice {
    /// burn's NdArray CPU backend (a build with `--features learn-ndarray`).
    Ndarray,
    /// burn's Flex (pure-Rust) CPU backend.
    Flex,
    /// burn's wgpu backend on the engine's own wgpu device (feature `learn-wgpu`).
    Wgpu,
}

/// Which runner steps the envs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunnerKind {
    /// The Rust CPU twin, in parallel over envs with rayon.
    Cpu,
    /// The WGSL runner on the wgpu adapter (a GPU, or lavapipe on a CPU-only machine).
    Wgpu,
}

/// Batched PPO (CleanRL's `ppo_continuous_action` with the massively-parallel recipe).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// The env and its whole configuration (parameters included): what the policy trains
    /// on and what `eval` rebuilds. In TOML a `[env]` table whose keys are merged over the
    /// preset's (`name` must stay the preset's env).
    pub env: EnvConfig,
    /// Parallel envs N.
    pub num_envs: usize,
    /// Total env steps (agent steps summed over envs); rounded up to whole updates.
    pub total_steps: u64,
    /// Steps per env per update T (the rollout is [T, N]).
    pub steps_per_env: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Adam learning rate (annealed linearly to 0 when `anneal_lr`).
    pub lr: f64,
    pub anneal_lr: bool,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub gae_lambda: f32,
    /// Surrogate clip ε (also the value clip).
    pub clip_coef: f32,
    /// Clip the value loss around the rollout's value estimates.
    pub clip_vloss: bool,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Value-loss coefficient.
    pub vf_coef: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Adam ε.
    pub adam_eps: f32,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Running observation normalisation (statistics saved with the model).
    pub norm_obs: bool,
    /// Clip of normalised observations.
    pub obs_clip: f32,
    /// Fixed factor on every reward before normalisation (for envs whose reward is a sum
    /// over many inner steps, like the octorotor's whole-flight step).
    pub reward_scale: f32,
    /// Scale rewards by the running std of the discounted return (Gymnasium's NormalizeReward).
    pub norm_reward: bool,
    /// Clip of normalised rewards.
    pub reward_clip: f32,
    /// Width of the two hidden layers of each MLP.
    pub hidden: usize,
    /// Initial log standard deviation of the Gaussian policy (in [−1, 1] action units).
    pub init_log_std: f32,
    /// Seed of the weights, the action noise, the minibatch order and the envs.
    pub seed: u64,
    /// Where burn runs.
    pub device: LearnDevice,
    /// Where the envs run.
    pub runner: RunnerKind,
    /// With `device = "wgpu"` and `runner = "wgpu"` (build with `learn-wgpu`): burn runs on
    /// the engine's own wgpu device and observations and actions never leave it; false gives
    /// burn a device of its own and moves them through the host.
    pub share_device: bool,
    /// Desynchronised starts: each env begins at a random step of its first episode.
    pub desync: bool,
    /// Write a checkpoint every this many updates (and always after the last).
    pub checkpoint_every: usize,
}

impl Config for PpoConfig {}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            env: EnvConfig::default_for(EnvName::Pendulum),
            num_envs: 256,
            total_steps: 300_000,
            steps_per_env: 16,
            epochs: 4,
            minibatches: 4,
            lr: 3e-3,
            anneal_lr: true,
            gamma: 0.9,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            adam_eps: 1e-5,
            norm_adv: true,
            norm_obs: true,
            obs_clip: 10.0,
            reward_scale: 1.0,
            norm_reward: true,
            reward_clip: 10.0,
            hidden: 64,
            init_log_std: 0.0,
            seed: 1,
            device: LearnDevice::Flex,
            runner: RunnerKind::Cpu,
            share_device: true,
            desync: true,
            checkpoint_every: 10,
        }
    }
}

impl PpoConfig {
    /// The tuned defaults for `env` (what `paramix train --env NAME` uses): the learner's
    /// defaults on the env's default config, with the env's own preset
    /// ([`crate::envs::Env::PPO_PRESET`], a TOML file in its folder) applied over them.
    pub fn preset(env: EnvName) -> Self {
        let base = Self {
            env: EnvConfig::default_for(env),
            ..Self::default()
        };
        base.over_toml(env, env.ppo_preset())
            .unwrap_or_else(|e| panic!("the {} env's PPO preset: {e}", env.as_str()))
    }

    /// The preset for `env` with the keys of a TOML file applied over it (the `[env]` table
    /// merged key by key into the preset's env config).
    pub fn from_toml_over(env: EnvName, path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
        Self::from_toml_str_over(env, &text).map_err(|e| match e {
            Error::Config { msg, .. } => Error::Config {
                path: path.display().to_string(),
                msg,
            },
            other => other,
        })
    }

    /// Applies the keys of a TOML document over the preset for `env`.
    pub fn from_toml_str_over(env: EnvName, text: &str) -> Result<Self> {
        Self::preset(env).over_toml(env, text)
    }

    /// `self` with the keys of a TOML document applied over it (the `[env]` table merged
    /// key by key into its env config, which must be `env`'s).
    fn over_toml(self, env: EnvName, text: &str) -> Result<Self> {
        let table: toml::Table = toml::from_str(text).map_err(|e| Error::Config {
            path: "<toml>".into(),
            msg: e.to_string(),
        })?;
        // JSON (the merge's medium) holds no NaN or infinity: name the key here.
        if let Some((key, v)) = non_finite(&table, "") {
            return Err(Error::Config {
                path: "<toml>".into(),
                msg: format!("`{key}` = {v} is not a finite number"),
            });
        }
        let mut merged =
            serde_json::to_value(self).map_err(|e| Error::config("config", e.to_string()))?;
        let over =
            serde_json::to_value(&table).map_err(|e| Error::config("config", e.to_string()))?;
        if let (Some(m), Some(o)) = (merged.as_object_mut(), over.as_object()) {
            for (k, v) in o {
                let Some(slot) = m.get_mut(k) else {
                    return Err(Error::Config {
                        path: "<toml>".into(),
                        msg: format!("unknown key `{k}`"),
                    });
                };
                if k == "env" {
                    // `env = "name"` names the env alone; `[env]` is a table of its config.
                    let theirs = v
                        .as_str()
                        .or_else(|| v.get("name").and_then(|n| n.as_str()));
                    if let Some(name) = theirs.filter(|n| *n != env.as_str()) {
                        return Err(Error::Config {
                            path: "<toml>".into(),
                            msg: format!(
                                "the file's env is `{name}` but the run is for `{}` \
                                 (pass --env {name}, or drop env.name)",
                                env.as_str()
                            ),
                        });
                    }
                    if v.is_object() {
                        merge_json(slot, v);
                    }
                } else {
                    *slot = v.clone();
                }
            }
        }
        serde_json::from_value(merged).map_err(|e| Error::Config {
            path: "<toml>".into(),
            msg: e.to_string(),
        })
    }

    pub fn env_name(&self) -> Result<EnvName> {
        Ok(self.env.name())
    }

    /// Samples per update, T·N.
    pub fn batch_size(&self) -> usize {
        self.num_envs * self.steps_per_env
    }

    pub fn minibatch_size(&self) -> usize {
        self.batch_size() / self.minibatches.max(1)
    }

    /// Updates needed to reach `total_steps`.
    pub fn num_updates(&self) -> usize {
        (self.total_steps.div_ceil(self.batch_size().max(1) as u64)) as usize
    }

    /// Rejects values that cannot train, naming the field.
    pub fn validate(&self) -> Result<()> {
        self.env_name()?;
        let bad = |f: &str, msg: String| Err(Error::config(f, msg));
        if self.num_envs == 0 {
            return bad("num_envs", "need at least one env".into());
        }
        for (f, v) in [
            ("steps_per_env", self.steps_per_env),
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
            ("hidden", self.hidden),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if v == 0 {
                return bad(f, "must be ≥ 1".into());
            }
        }
        if self.total_steps == 0 {
            return bad("total_steps", "must be ≥ 1".into());
        }
        self.check_memory()?;
        if self.minibatches > self.batch_size() {
            return bad(
                "minibatches",
                format!(
                    "{} minibatches but only {} samples per update",
                    self.minibatches,
                    self.batch_size()
                ),
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(
                "lr",
                format!("{} must be a positive finite number", self.lr),
            );
        }
        let unit = |f: &str, v: f32| {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(Error::config(f, format!("{v} must lie in [0, 1]")))
            }
        };
        unit("gamma", self.gamma)?;
        unit("gae_lambda", self.gae_lambda)?;
        let pos = |f: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    f,
                    format!("{v} must be a positive finite number"),
                ))
            }
        };
        pos("clip_coef", self.clip_coef)?;
        pos("max_grad_norm", self.max_grad_norm)?;
        pos("adam_eps", self.adam_eps)?;
        pos("obs_clip", self.obs_clip)?;
        pos("reward_clip", self.reward_clip)?;
        pos("reward_scale", self.reward_scale)?;
        let nonneg = |f: &str, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(f, format!("{v} must be a finite number ≥ 0")))
            }
        };
        nonneg("ent_coef", self.ent_coef)?;
        nonneg("vf_coef", self.vf_coef)?;
        if !self.init_log_std.is_finite() {
            return bad(
                "init_log_std",
                format!("{} is not finite", self.init_log_std),
            );
        }
        self.env.spec()?;
        Ok(())
    }

    /// Refuses a rollout buffer or a model that would not fit the host memory budget
    /// (before the product `num_envs × steps_per_env` can overflow or anything is allocated).
    fn check_memory(&self) -> Result<()> {
        let spec = self.env.spec()?;
        let (obs, act) = (spec.obs_dim() as u64, spec.action_dim() as u64);
        // Per sample: observation, action, mean, log-prob, value, reward, done, advantage,
        // return (and slack for the minibatch copies).
        let per_sample = 4 * 2 * (obs + 2 * act + 6);
        let samples = (self.num_envs as u64).saturating_mul(self.steps_per_env as u64);
        check_alloc(
            "num_envs × steps_per_env",
            &format!(
                "the rollout of {} envs × {} steps",
                self.num_envs, self.steps_per_env
            ),
            samples.saturating_mul(per_sample),
            Memory::Host,
        )?;
        // Actor and critic, each two hidden layers; weights, gradients and two Adam moments.
        let h = self.hidden as u64;
        let weights = h
            .saturating_mul(h)
            .saturating_add(h.saturating_mul(obs + act + 4))
            .saturating_mul(2);
        check_alloc(
            "hidden",
            &format!("a policy of {h} hidden units"),
            weights.saturating_mul(4 * 4),
            Memory::Host,
        )
    }
}

/// The first key (dotted path under `at`) of `table` holding a NaN or infinite float.
fn non_finite(table: &toml::Table, at: &str) -> Option<(String, f64)> {
    fn walk(v: &toml::Value, key: String) -> Option<(String, f64)> {
        match v {
            toml::Value::Float(f) if !f.is_finite() => Some((key, *f)),
            toml::Value::Table(t) => non_finite(t, &key),
            toml::Value::Array(a) => a
                .iter()
                .enumerate()
                .find_map(|(i, x)| walk(x, format!("{key}[{i}]"))),
            _ => None,
        }
    }
    table.iter().find_map(|(k, v)| {
        let key = if at.is_empty() {
            k.clone()
        } else {
            format!("{at}.{k}")
        };
        walk(v, key)
    })
}

/// Merges `over` into `base` key by key (objects recursively, anything else replaced).
fn merge_json(base: &mut serde_json::Value, over: &serde_json::Value) {
    match (base.as_object_mut(), over.as_object()) {
        (Some(b), Some(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge_json(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        _ => *base = over.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::octorotor::{Decision, OctoConfig};

    /// The presets the envs' TOML files give are the tuned values, field for field.
    #[test]
    fn the_env_presets_are_the_tuned_values() {
        let base = |env| PpoConfig {
            env: EnvConfig::default_for(env),
            ..PpoConfig::default()
        };
        let pendulum = PpoConfig {
            total_steps: 196_608,
            minibatches: 8,
            ..base(EnvName::Pendulum)
        };
        let assist = PpoConfig {
            total_steps: 3_000_000,
            gamma: 0.99,
            steps_per_env: 32,
            lr: 1e-3,
            checkpoint_every: 50,
            ..base(EnvName::Assist)
        };
        let octo_env = OctoConfig {
            decision: Decision::Episode,
            ..OctoConfig::default()
        }
        .with_fault(3, 7.17)
        .unwrap();
        let octorotor = PpoConfig {
            env: EnvConfig::Octorotor(octo_env),
            num_envs: 256,
            total_steps: 256 * 60,
            steps_per_env: 1,
            epochs: 10,
            minibatches: 4,
            lr: 3e-3,
            gamma: 0.99,
            reward_scale: 1.0 / 2000.0,
            norm_reward: false,
            norm_obs: false,
            desync: false,
            init_log_std: -0.5,
            runner: RunnerKind::Wgpu,
            checkpoint_every: 20,
            ..base(EnvName::Octorotor)
        };
        assert_eq!(PpoConfig::preset(EnvName::Pendulum), pendulum);
        assert_eq!(PpoConfig::preset(EnvName::Assist), assist);
        assert_eq!(PpoConfig::preset(EnvName::Octorotor), octorotor);
        assert_eq!(PpoConfig::preset(EnvName::Dummy), base(EnvName::Dummy));
    }

    #[test]
    fn toml_overrides_the_preset_and_unknown_keys_are_refused() {
        let c = PpoConfig::from_toml_str_over(
            EnvName::Pendulum,
            "num_envs = 8\nlr = 0.01\ndevice = \"flex\"",
        )
        .unwrap();
        assert_eq!((c.num_envs, c.lr, c.device), (8, 0.01, LearnDevice::Flex));
        assert_eq!(c.gamma, PpoConfig::preset(EnvName::Pendulum).gamma);
        let e = PpoConfig::from_toml_str_over(EnvName::Pendulum, "num_env = 8")
            .unwrap_err()
            .to_string();
        assert!(e.contains("num_env"), "{e}");
        let e = PpoConfig::from_toml_str_over(EnvName::Pendulum, "lr = \"fast\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("lr") || e.contains("invalid type"), "{e}");
    }

    #[test]
    fn bad_values_name_the_field() {
        for (c, field) in [
            (
                PpoConfig {
                    num_envs: 0,
                    ..Default::default()
                },
                "num_envs",
            ),
            (
                PpoConfig {
                    lr: f64::NAN,
                    ..Default::default()
                },
                "lr",
            ),
            (
                PpoConfig {
                    gamma: 1.5,
                    ..Default::default()
                },
                "gamma",
            ),
            (
                PpoConfig {
                    clip_coef: -0.1,
                    ..Default::default()
                },
                "clip_coef",
            ),
            (
                PpoConfig {
                    minibatches: 1 << 20,
                    ..Default::default()
                },
                "minibatches",
            ),
            (
                PpoConfig {
                    env: EnvConfig::Pendulum(crate::envs::pendulum::PendulumConfig {
                        dt: -1.0,
                        ..Default::default()
                    }),
                    ..Default::default()
                },
                "dt",
            ),
        ] {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
        PpoConfig::preset(EnvName::Octorotor).validate().unwrap();
    }

    #[test]
    fn the_env_table_merges_over_the_preset_and_keeps_its_env() {
        let c = PpoConfig::from_toml_str_over(
            EnvName::Octorotor,
            "[env]\nobs_error = true\n[env.params.params]\nr5 = { kind = \"fixed\", value = 4.0 }\n",
        )
        .unwrap();
        let EnvConfig::Octorotor(oc) = &c.env else {
            panic!("octorotor preset")
        };
        assert!(oc.obs_error);
        // The preset's fault survives; the file adds one.
        let r3 = oc.params.index_of("r3").unwrap();
        let r5 = oc.params.index_of("r5").unwrap();
        assert_eq!(
            oc.params.dists()[r3],
            crate::randomize::Dist::Fixed { value: 7.17 }
        );
        assert_eq!(
            oc.params.dists()[r5],
            crate::randomize::Dist::Fixed { value: 4.0 }
        );
        let e = PpoConfig::from_toml_str_over(EnvName::Pendulum, "[env]\nname = \"octorotor\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("octorotor") && e.contains("pendulum"), "{e}");
        // A config.json round trip rebuilds the same env.
        let json = serde_json::to_string(&c).unwrap();
        let back: PpoConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
    }
}
