//! System identification over a batch: what the gain agent or the mixer is told about the
//! system parameters ξ. Every method implements [`Estimator`]: it is reset to its prior,
//! consumes the measurements the envs recorded in their last dispatch
//! ([`crate::engine::RunnerOptions::measure_steps`]) and returns an estimate `[N, P]` with a
//! per-parameter standard deviation.
//!
//! Shared by every method: the [`Estimator`] interface, [`oracle`] (the true ξ, optionally
//! with Normal noise: the study's robustness test), `spm` (feature `learn`: the
//! search-parameter model, a burn MLP that tells whether a guess is above the truth,
//! driving a search), the sigma-point pieces ([`unscented`]), the polynomial `exp`/`ln`/
//! sin-cos shared op for op with the kernels ([`fmath`]), the per-chunk buffers of an
//! identification kernel (`chunks`), the estimator's side of a filter fused into the
//! step kernel (`fused`) and what the twin checks read of the filter kernels ([`twins`]).
//!
//! Below, one folder per env holds that env's filters on its own model:
//! - [`octorotor`]: per env and rotor a UKF and a particle filter on the motor model
//!   (winding resistances R1..R8), run as WGSL kernels on a wgpu batch's measurement
//!   buffers (the UKF also fused into the step kernel, with no rows recorded) or as their
//!   Rust twins on a CPU batch;
//! - [`assist`]: per env a UKF and a particle filter on the human arm's five impairment
//!   parameters, likewise as kernels or twins.
//!
//! A method imports its env's model and the shared code here, never a sibling method.

pub mod assist;
mod chunks;
pub mod fmath;
mod fused;
pub mod octorotor;
pub mod oracle;
#[cfg(feature = "learn")]
pub mod spm;
pub mod twins;
pub mod unscented;

use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::engine::VecEnv;
use crate::error::{Error, Result};

/// The identification methods, by CLI name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The true parameters.
    Oracle,
    /// Normal(true, σ) per parameter, drawn once per episode.
    Noisy,
    /// Unscented Kalman filter.
    Ukf,
    /// Particle filter.
    Pf,
    /// Search-parameter model (a learned above/below classifier driving a search).
    Spm,
}

impl Method {
    pub const ALL: [Method; 5] = [
        Method::Oracle,
        Method::Noisy,
        Method::Ukf,
        Method::Pf,
        Method::Spm,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Method::Oracle => "oracle",
            Method::Noisy => "noisy",
            Method::Ukf => "ukf",
            Method::Pf => "pf",
            Method::Spm => "spm",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Method::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Method::ALL.iter().map(|m| m.as_str()).collect();
                Error::config(
                    "method",
                    format!("unknown method `{s}`; known: {}", known.join(", ")),
                )
            })
    }
}

/// An estimate of `names.len()` parameters for each of `n` envs, row-major `[n, P]`, in
/// the parameters' own units.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub names: Vec<String>,
    pub n: usize,
    pub mean: Vec<f32>,
    /// One standard deviation of each estimate (0 for the oracle).
    pub std: Vec<f32>,
}

impl Estimate {
    pub fn dim(&self) -> usize {
        self.names.len()
    }
    pub fn row(&self, env: usize) -> &[f32] {
        &self.mean[env * self.dim()..(env + 1) * self.dim()]
    }
}

/// A batched estimator of some of an env's system parameters.
pub trait Estimator {
    fn method(&self) -> Method;
    /// The estimated parameters, in the units of [`Estimate::mean`].
    fn names(&self) -> Vec<String>;
    /// Puts the filters of `envs` back to their prior (a new episode began there).
    fn reset(&mut self, envs: &[usize]) -> Result<()>;
    /// Consumes the first `rows` measurement rows of `env`'s last dispatch (on the device
    /// for a wgpu batch, without a host round trip).
    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()>;
    /// The current estimate of every env.
    fn estimate(&mut self, env: &mut dyn VecEnv) -> Result<Estimate>;
}

/// Checks that a standard deviation is finite and not negative.
pub fn check_sigma(field: &str, v: f32) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::config(
            field,
            format!("{v} is not a standard deviation (finite and ≥ 0)"),
        ))
    }
}

/// Checks that every env of a reset lies in a batch of `n`, before anything changes.
pub(crate) fn check_envs(envs: &[usize], n: usize) -> Result<()> {
    match envs.iter().find(|&&e| e >= n) {
        None => Ok(()),
        Some(&e) => Err(Error::InvalidSize {
            n: e as u64,
            msg: format!("reset of env {e} outside the batch of {n}"),
        }),
    }
}

/// Checks that a value is finite and positive.
pub(crate) fn check_positive(field: &str, v: f32) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::config(
            field,
            format!("{v} must be a positive finite number"),
        ))
    }
}
