//! The mixer's view of a batch: a [`VecEnv`] whose observation is the estimated system
//! parameters ξ̂ (and, for the state-dependent mixers, the inner env's own observation s)
//! and whose action is one number per sub-policy. Each step the bank's N sub-policies act
//! on the inner env's own observation, the mixer ([`MixerKind`]) combines their actions, and
//! the estimator is updated with what the inner envs measured.
//!
//! | index | observation | unit |
//! |---|---|---|
//! | 0..P | ξ̂ (the estimator's parameters, e.g. strength, limit_scale, tremor1..3) | the parameter's |
//! | P..P+O | `gated`, `product`: the inner env's observation s | the env's |
//!
//! | index | action | range |
//! |---|---|---|
//! | 0..N | `linear`: wᵢ, the weight of sub-policy i | [0, N] |
//! | 0..N | `convex`, `gated`, `product`: zᵢ, its logit | [−L, L] |
//!
//! With `linear` the bounds [0, N] let the mixer pick any one sub-policy exactly (w = N·eᵢ
//! gives a = πᵢ(s)), any convex mixture (Σw = N), and lower or higher overall gains; the
//! others always give a convex combination. Rewards, episode ends, metrics and ξ are the
//! inner env's. The ξ̂ an estimator reports for an env is reset to its prior when the env's
//! episode ends.

use crate::blend::bank::PolicyBank;
use crate::blend::mixer::MixerKind;
use crate::blend::tracked::TrackedXi;
use crate::engine::spec::{EnvSpec, Field, RolloutStats, StepBatch, VecEnv};
use crate::error::{Error, Result};
use crate::sysid::Estimator;

/// The mixer's batch: the inner envs, the bank and the estimator that tells ξ̂.
pub struct BlendEnv {
    inner: Box<dyn VecEnv>,
    bank: PolicyBank,
    /// The estimator and the current ξ̂ `[N, P]`.
    tracker: TrackedXi,
    spec: EnvSpec,
    /// The inner envs' raw observation `[N, obs]`, what the sub-policies act on.
    obs: Vec<f32>,
    kind: MixerKind,
    /// The weights of the last step `[N, n_policies]`.
    weights: Vec<f32>,
}

const SNAPSHOT_MAGIC: &[u8; 8] = b"PMXBLND1";

/// The mixer's spec: ξ̂ (and s) in, weights or logits out, everything else the inner env's.
fn mixer_spec(
    inner: &EnvSpec,
    names: &[String],
    bank: &PolicyBank,
    kind: MixerKind,
) -> Result<EnvSpec> {
    let mut obs = names
        .iter()
        .map(|name| {
            let p = inner
                .params
                .iter()
                .find(|p| p.name == name)
                .ok_or_else(|| {
                    Error::config(
                        "estimator",
                        format!("env {} has no parameter `{name}`", inner.name),
                    )
                })?;
            Ok(Field::new(
                name.clone(),
                p.unit,
                p.min,
                p.max,
                "estimated system parameter",
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    if kind.sees_state() {
        obs.extend(inner.obs.iter().cloned());
    }
    let (lo, hi) = kind.action_bounds(bank.len());
    let action = bank
        .names()
        .iter()
        .map(|name| {
            if kind.logits() {
                Field::new(
                    format!("z_{name}"),
                    "",
                    lo,
                    hi,
                    "logit of the sub-policy's weight",
                )
            } else {
                Field::new(format!("w_{name}"), "", lo, hi, "weight of the sub-policy")
            }
        })
        .collect();
    Ok(EnvSpec {
        name: "assist_blend",
        obs,
        action,
        action_default: vec![kind.neutral_action(); bank.len()],
        params: inner.params.clone(),
        trace: inner.trace.clone(),
        measure: inner.measure.clone(),
        metric: inner.metric,
        aux: inner.aux,
    })
}

impl BlendEnv {
    /// The `linear` mixer's batch over `inner` (the study's); see [`BlendEnv::with_mixer`].
    pub fn new(
        inner: Box<dyn VecEnv>,
        bank: PolicyBank,
        estimator: Box<dyn Estimator>,
    ) -> Result<Self> {
        Self::with_mixer(inner, bank, estimator, MixerKind::Linear)
    }

    /// The batch of mixer `kind` over `inner`; `estimator` was made for `inner` (its names
    /// must be parameters of it). Not reset yet.
    pub fn with_mixer(
        inner: Box<dyn VecEnv>,
        bank: PolicyBank,
        estimator: Box<dyn Estimator>,
        kind: MixerKind,
    ) -> Result<Self> {
        let ispec = inner.spec();
        if ispec.name != bank.spec().name
            || ispec.obs_dim() != bank.spec().obs_dim()
            || ispec.action_dim() != bank.spec().action_dim()
        {
            return Err(Error::config(
                "sub-policies",
                format!(
                    "the bank's sub-policies act on {} ({} observations, {} actions), the batch is {} ({}, {})",
                    bank.spec().name,
                    bank.spec().obs_dim(),
                    bank.spec().action_dim(),
                    ispec.name,
                    ispec.obs_dim(),
                    ispec.action_dim()
                ),
            ));
        }
        let spec = mixer_spec(ispec, &estimator.names(), &bank, kind)?;
        Ok(Self {
            inner,
            bank,
            tracker: TrackedXi::new(estimator),
            spec,
            obs: Vec::new(),
            kind,
            weights: Vec::new(),
        })
    }

    /// The current ξ̂ `[N, P]`.
    pub fn xi_hat(&self) -> &[f32] {
        self.tracker.xi_hat()
    }

    pub fn mixer(&self) -> MixerKind {
        self.kind
    }

    /// The weights each env's sub-policies got in the last step, `[N, n_policies]` (empty
    /// before the first step).
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// The mixer's observation: ξ̂, and for a state-dependent mixer each env's s after it.
    fn observation(&self, xi_hat: &[f32], s: &[f32]) -> Vec<f32> {
        if !self.kind.sees_state() {
            return xi_hat.to_vec();
        }
        let (p, od) = (
            self.spec.obs_dim() - self.bank.spec().obs_dim(),
            self.bank.spec().obs_dim(),
        );
        crate::engine::spec::concat_rows(xi_hat, p, s, od, self.num_envs())
    }
}

impl VecEnv for BlendEnv {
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
        Ok(self.observation(self.tracker.xi_hat(), &self.obs))
    }
    fn step(&mut self, weights: &[f32]) -> Result<StepBatch> {
        if self.obs.is_empty() {
            return Err(Error::config("blend", "step before reset"));
        }
        let n = self.bank.len();
        // NaN weights become the default (an equal blend), as any env's NaN actions do.
        let w: Vec<f32> = weights
            .iter()
            .enumerate()
            .map(|(i, &x)| self.spec.take_action(i % n, x).0)
            .collect();
        let mixed = self.bank.mix(self.kind, &self.obs, &w)?;
        self.weights = mixed.weights;
        let mut batch = self.inner.step(&mixed.actions)?;
        let before = self.tracker.after_step(self.inner.as_mut(), &batch)?;
        // An ended episode's last observation is the ξ̂ it ended with (and its last s).
        batch.final_obs = self.observation(&before, &batch.final_obs);
        let next = self.observation(self.tracker.xi_hat(), &batch.obs);
        self.obs = std::mem::replace(&mut batch.obs, next);
        Ok(batch)
    }
    fn rollout(&mut self, weights: &[f32], k: u32) -> Result<RolloutStats> {
        crate::engine::spec::rollout_by_steps(self, weights, k)
    }
    crate::engine::spec::delegate_to_inner!();
    /// The inner batch's snapshot and the sub-policies' observation. Only the true-ξ source
    /// (an oracle without noise, which keeps no state) can be snapshotted.
    fn snapshot(&mut self) -> Result<Vec<u8>> {
        self.tracker
            .snapshot("blend", SNAPSHOT_MAGIC, self.inner.as_mut(), &self.obs)
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let len = self.num_envs() * self.bank.spec().obs_dim();
        self.obs =
            self.tracker
                .restore("blend", SNAPSHOT_MAGIC, bytes, self.inner.as_mut(), len)?;
        Ok(())
    }
}
