//! paramix: thousands to millions of robot-control environments stepped in parallel in
//! WGSL compute shaders (wgpu), each under its own randomised physical parameters, with a
//! Rust CPU reference of every env for parity tests and as the CPU baseline.
//!
//! ```no_run
//! use paramix::{envs::octorotor::{OctoConfig, Octorotor}, GpuContext, GpuRunner, RunnerOptions, VecEnv};
//! let ctx = GpuContext::from_env()?;
//! let model = Octorotor::new(OctoConfig::default().with_fault(3, 7.17)?)?;
//! let mut envs = GpuRunner::new(ctx, model, 4096, RunnerOptions::default())?;
//! envs.reset(0)?;
//! let batch = envs.step(&vec![0.5, 0.1, 0.5, 0.1].repeat(4096))?; // one 20 s flight each
//! # Ok::<(), paramix::Error>(())
//! ```

pub mod app;
#[cfg(feature = "learn")]
pub mod blend;
pub mod engine;
pub mod envs;
pub mod error;
pub mod experiments;
pub mod gpu;
pub mod hash;
#[cfg(feature = "learn")]
pub mod ppo;
pub mod randomize;
pub mod report;
pub mod sweep;
pub mod sysid;

pub use engine::{
    make_vec_env, Backend, CpuRunner, EnvModel, EnvSpec, GpuRunner, RunnerOptions, StepBatch,
    VecEnv,
};
pub use envs::{EnvConfig, EnvName};
pub use error::{Error, Result};
pub use gpu::{AdapterChoice, GpuContext};
pub use randomize::{Axis, Dist, Grid, ParamSet, Table};
