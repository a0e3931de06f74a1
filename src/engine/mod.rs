//! The engine: the batched runners that step any env (the WGSL runner on a wgpu device and
//! the Rust CPU twin), the env interface they step ([`EnvModel`], [`VecEnv`]), the keyed
//! RNG both backends share, SIMD lanes for the twins, the device-side buffers and the hooks
//! by which a filter rides inside the step kernel. It knows no particular env: those live in
//! [`crate::envs`].

pub mod cpu_runner;
pub mod device_io;
pub mod episodes;
pub mod fused;
pub mod gpu_runner;
pub mod lanes;
pub mod rng;
pub mod spec;
pub mod vector;

use std::sync::Arc;

pub use cpu_runner::{CpuRunner, RunnerOptions};
pub use device_io::{DeviceIo, DeviceRows, FusedChunk, MeasureChunk};
pub use fused::FusedFilter;
pub use gpu_runner::GpuRunner;
pub use spec::{EnvModel, EnvSpec, EpisodeEnd, RolloutStats, StepBatch, VecEnv};

use crate::error::Result;
use crate::gpu::GpuContext;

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
