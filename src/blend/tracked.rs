//! ξ̂ tracked beside a batch: the estimator that tells the blend's mixer and the
//! ξ̂-conditioned baseline what the system parameters are, updated after every step with
//! what the inner envs measured, reset to its prior for each env whose episode ended.
//! Both wrappers ([`super::BlendEnv`], [`super::XiEnv`]) observe through it.

use crate::engine::spec::{unwrap_snapshot, wrap_snapshot, StepBatch, VecEnv};
use crate::error::{Error, Result};
use crate::sysid::{Estimator, Method};

/// An estimator and its latest ξ̂ `[N, P]`.
pub struct TrackedXi {
    estimator: Box<dyn Estimator>,
    xi_hat: Vec<f32>,
}

impl TrackedXi {
    pub fn new(estimator: Box<dyn Estimator>) -> Self {
        Self {
            estimator,
            xi_hat: Vec::new(),
        }
    }

    /// The parameters the estimator reports, in its order.
    pub fn names(&self) -> Vec<String> {
        self.estimator.names()
    }

    /// The latest ξ̂ `[N, P]` (empty before the first reset).
    pub fn xi_hat(&self) -> &[f32] {
        &self.xi_hat
    }

    /// After `inner` was reset: every env back to the prior, ξ̂ read afresh.
    pub fn reset(&mut self, inner: &mut dyn VecEnv) -> Result<()> {
        let all: Vec<usize> = (0..inner.num_envs()).collect();
        self.estimator.reset(&all)?;
        self.refresh(inner)
    }

    /// After one step of `inner` that gave `batch`: the estimator updated with the step's
    /// measurements, the ended envs back to the prior, ξ̂ read afresh. Returns the ξ̂ the
    /// step was taken under (what an ended episode's last observation shows).
    pub fn after_step(&mut self, inner: &mut dyn VecEnv, batch: &StepBatch) -> Result<Vec<f32>> {
        self.estimator.update(inner, 1)?;
        let before = std::mem::take(&mut self.xi_hat);
        let ended: Vec<usize> = batch.ended.iter().map(|e| e.env).collect();
        if !ended.is_empty() {
            self.estimator.reset(&ended)?;
        }
        self.refresh(inner)?;
        Ok(before)
    }

    /// The snapshot of a batch that tracks ξ̂ this way: `inner`'s snapshot framed by
    /// `magic`, then the wrapper's raw inner observation `obs`. Only the true-ξ source (an
    /// oracle without noise) keeps no state of its own; any other is refused, naming `what`
    /// and the estimator.
    pub fn snapshot(
        &self,
        what: &str,
        magic: &[u8; 8],
        inner: &mut dyn VecEnv,
        obs: &[f32],
    ) -> Result<Vec<u8>> {
        self.check_snapshot(what)?;
        let mut out = wrap_snapshot(magic, &inner.snapshot()?);
        out.extend_from_slice(bytemuck::cast_slice(obs));
        Ok(out)
    }

    /// Restores what [`Self::snapshot`] wrote into `inner`, reads ξ̂ afresh and returns the
    /// raw inner observation, `obs_len` floats (a snapshot of another size is an error
    /// naming `what`).
    pub fn restore(
        &mut self,
        what: &str,
        magic: &[u8; 8],
        bytes: &[u8],
        inner: &mut dyn VecEnv,
        obs_len: usize,
    ) -> Result<Vec<f32>> {
        let (inner_bytes, rest) = unwrap_snapshot(magic, bytes, what)?;
        if rest.len() != obs_len * 4 {
            return Err(Error::Checkpoint {
                path: format!("{what} env snapshot"),
                msg: "the observation part has the wrong size".into(),
            });
        }
        inner.restore(inner_bytes)?;
        // The inverse of the snapshot's `cast_slice`.
        let obs = bytemuck::pod_collect_to_vec(rest);
        self.refresh(inner)?;
        Ok(obs)
    }

    fn check_snapshot(&self, what: &str) -> Result<()> {
        if self.estimator.method() != Method::Oracle {
            return Err(Error::config(
                what,
                format!(
                    "a {what} batch fed by the {} keeps estimator state a snapshot does not hold",
                    self.estimator.method()
                ),
            ));
        }
        Ok(())
    }

    /// After `inner` was restored: ξ̂ read afresh (the oracle's ξ̂ is the restored ξ).
    fn refresh(&mut self, inner: &mut dyn VecEnv) -> Result<()> {
        self.xi_hat = self.estimator.estimate(inner)?.mean;
        Ok(())
    }
}
