//! The ξ̂-conditioned baseline's view of a batch: a [`VecEnv`] whose observation is the
//! inner env's own observation s followed by the estimated system parameters ξ̂, and whose
//! action is the inner env's. One PPO policy trained on it sees what the blend's
//! sub-policies and its mixer see together, without a bank; the same estimators feed it.
//!
//! | index | observation | unit |
//! |---|---|---|
//! | 0..O | the inner env's observation s | the env's |
//! | O..O+P | ξ̂ (the estimator's parameters) | the parameter's |
//!
//! Actions, rewards, episode ends, metrics and ξ are the inner env's. The ξ̂ an estimator
//! reports for an env is reset to its prior when the env's episode ends.

use crate::blend::tracked::TrackedXi;
use crate::engine::spec::{EnvSpec, Field, RolloutStats, StepBatch, VecEnv};
use crate::error::{Error, Result};
use crate::sysid::Estimator;

/// A batch whose observation is (s, ξ̂).
pub struct XiEnv {
    inner: Box<dyn VecEnv>,
    /// The estimator and the current ξ̂ `[N, P]`.
    tracker: TrackedXi,
    spec: EnvSpec,
    /// The inner envs' raw observation `[N, O]`.
    obs: Vec<f32>,
}

const SNAPSHOT_MAGIC: &[u8; 8] = b"PMXXICD1";

impl XiEnv {
    /// The batch over `inner`, told ξ̂ by `estimator` (made for `inner`). Not reset yet.
    pub fn new(inner: Box<dyn VecEnv>, estimator: Box<dyn Estimator>) -> Result<Self> {
        let ispec = inner.spec();
        let mut obs = ispec.obs.clone();
        for name in estimator.names() {
            let p = ispec
                .params
                .iter()
                .find(|p| p.name == name)
                .ok_or_else(|| {
                    Error::config(
                        "estimator",
                        format!("env {} has no parameter `{name}`", ispec.name),
                    )
                })?;
            obs.push(Field::new(
                name.clone(),
                p.unit,
                p.min,
                p.max,
                "estimated system parameter",
            ));
        }
        let spec = EnvSpec {
            obs,
            ..ispec.clone()
        };
        Ok(Self {
            inner,
            tracker: TrackedXi::new(estimator),
            spec,
            obs: Vec::new(),
        })
    }

    /// (s, ξ̂) per env.
    fn observation(&self, s: &[f32], xi_hat: &[f32]) -> Vec<f32> {
        let od = self.inner.spec().obs_dim();
        let p = self.spec.obs_dim() - od;
        crate::engine::spec::concat_rows(s, od, xi_hat, p, self.num_envs())
    }
}

impl VecEnv for XiEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn backend_name(&self) -> String {
        self.inner.backend_name()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        self.obs = self.inner.reset(seed)?;
        self.tracker.reset(self.inner.as_mut())?;
        Ok(self.observation(&self.obs, self.tracker.xi_hat()))
    }
    fn step(&mut self, actions: &[f32]) -> Result<StepBatch> {
        if self.obs.is_empty() {
            return Err(Error::config("xi-conditioned", "step before reset"));
        }
        let mut batch = self.inner.step(actions)?;
        let before = self.tracker.after_step(self.inner.as_mut(), &batch)?;
        batch.final_obs = self.observation(&batch.final_obs, &before);
        let next = self.observation(&batch.obs, self.tracker.xi_hat());
        self.obs = std::mem::replace(&mut batch.obs, next);
        Ok(batch)
    }
    fn rollout(&mut self, actions: &[f32], k: u32) -> Result<RolloutStats> {
        crate::engine::spec::rollout_by_steps(self, actions, k)
    }
    crate::engine::spec::delegate_to_inner!();
    /// Only the true-ξ source (an oracle without noise) can be snapshotted.
    fn snapshot(&mut self) -> Result<Vec<u8>> {
        self.tracker.snapshot(
            "xi-conditioned",
            SNAPSHOT_MAGIC,
            self.inner.as_mut(),
            &self.obs,
        )
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let len = self.num_envs() * self.inner.spec().obs_dim();
        self.obs = self.tracker.restore(
            "xi-conditioned",
            SNAPSHOT_MAGIC,
            bytes,
            self.inner.as_mut(),
            len,
        )?;
        Ok(())
    }
}
