//! Environments and the batched runners that step them.

pub mod assist;
pub mod cpu_runner;
pub mod device_io;
pub mod dummy;
pub mod episodes;
pub mod fused;
pub mod gpu_runner;
pub mod lanes;
pub mod octorotor;
pub mod pendulum;
pub mod registry;
pub mod rng;
pub mod spec;

use std::str::FromStr;
use std::sync::Arc;

pub use cpu_runner::{CpuRunner, RunnerOptions};
pub use device_io::{DeviceIo, DeviceRows, FusedChunk, MeasureChunk};
pub use fused::FusedFilter;
pub use gpu_runner::GpuRunner;
pub use registry::EnvConfig;
pub use spec::{EnvModel, EnvSpec, EpisodeEnd, RolloutStats, StepBatch, VecEnv};

use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// The envs the engine knows, by CLI name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvName {
    Octorotor,
    Assist,
    Pendulum,
    /// The runner-plumbing test env (no physics).
    Dummy,
}

impl EnvName {
    pub const ALL: [EnvName; 4] = [
        EnvName::Octorotor,
        EnvName::Assist,
        EnvName::Pendulum,
        EnvName::Dummy,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            EnvName::Octorotor => "octorotor",
            EnvName::Assist => "assist",
            EnvName::Pendulum => "pendulum",
            EnvName::Dummy => "dummy",
        }
    }
}

impl FromStr for EnvName {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        EnvName::ALL
            .into_iter()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| Error::UnknownEnv {
                name: s.to_string(),
                known: EnvName::ALL.map(|e| e.as_str()).join(", "),
            })
    }
}

/// Where a batch runs.
#[derive(Clone)]
pub enum Backend {
    /// WGSL kernels on a wgpu device (GPU or the software adapter).
    Wgpu(Arc<GpuContext>),
    /// The Rust reference, in parallel over envs with rayon.
    Cpu,
    /// The Rust reference on one thread.
    CpuSerial,
}

impl Backend {
    pub fn name(&self) -> String {
        match self {
            Backend::Wgpu(ctx) => ctx.summary.name.clone(),
            Backend::Cpu => "cpu".into(),
            Backend::CpuSerial => "cpu-serial".into(),
        }
    }
}

/// Builds a batch of `n` envs of `model` on `backend`.
pub fn make_vec_env<E: EnvModel>(
    model: E,
    n: usize,
    backend: &Backend,
    mut opts: RunnerOptions,
) -> Result<Box<dyn VecEnv>> {
    Ok(match backend {
        Backend::Wgpu(ctx) => Box::new(GpuRunner::new(ctx.clone(), model, n, opts)?),
        Backend::Cpu => Box::new(CpuRunner::new(model, n, opts)?),
        Backend::CpuSerial => {
            opts.serial = true;
            Box::new(CpuRunner::new(model, n, opts)?)
        }
    })
}
