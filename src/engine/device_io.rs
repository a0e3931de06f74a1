//! Stepping with actions and observations that stay on the device: a runner that has its
//! envs on a wgpu device reads the actions from, and writes the observations into, buffers
//! of another user of the same device (the policy's tensors when burn shares the engine's
//! device), by buffer-to-buffer copies in the step's own submission. Only the per-env
//! bookkeeping (rewards, flags, finished episodes) comes back to the host.

use std::sync::Arc;

use crate::engine::fused::FusedFilter;
use crate::engine::spec::StepBatch;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// `[N, dim]` row-major f32 rows in a buffer of the runner's device, from byte `offset`.
#[derive(Clone, Copy, Debug)]
pub struct DeviceRows<'a> {
    pub buffer: &'a wgpu::Buffer,
    pub offset: u64,
}

impl DeviceRows<'_> {
    /// Checks that `n × dim` f32 rows fit and that the copy alignment holds.
    pub fn check(&self, what: &str, n: usize, dim: usize) -> Result<()> {
        let bytes = (n * dim * 4) as u64;
        if !self.offset.is_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT) {
            return Err(Error::config(
                what,
                format!("byte offset {} is not a multiple of 4", self.offset),
            ));
        }
        if self.offset + bytes > self.buffer.size() {
            return Err(Error::config(
                what,
                format!(
                    "{n} × {dim} f32 from byte {} need {} bytes; the buffer has {}",
                    self.offset,
                    self.offset + bytes,
                    self.buffer.size()
                ),
            ));
        }
        Ok(())
    }
}

/// One chunk of a batch's device-resident measurements: `buffer` holds
/// `[measure_steps, n, measure_dim]` f32 (inner step, env, signal) for envs
/// `first_env..first_env + n` of the batch, written by the last dispatch (see
/// [`crate::engine::RunnerOptions::measure_steps`]); an estimator kernel on the same device
/// binds it directly.
#[derive(Clone, Copy, Debug)]
pub struct MeasureChunk<'a> {
    pub buffer: &'a wgpu::Buffer,
    pub first_env: usize,
    pub n: usize,
}

/// One chunk's reset flags of a fused filter: `flags` holds a u32 per env
/// `first_env..first_env + n` of the batch.
#[derive(Clone, Debug)]
pub struct FusedChunk {
    pub flags: wgpu::Buffer,
    pub first_env: usize,
    pub n: usize,
}

/// A batch whose actions and observations can stay on its wgpu device.
pub trait DeviceIo {
    /// The device (and queue) the buffers must belong to.
    fn context(&self) -> &Arc<GpuContext>;
    /// Resets every env with `seed` and writes the observations `[N, obs_dim]` to `obs`.
    fn reset_to(&mut self, seed: u64, obs: DeviceRows) -> Result<()>;
    /// One agent step with the actions `[N, action_dim]` (env units) read from `actions`;
    /// the observations go to `obs` and the final observations of envs that ended to
    /// `final_obs` (both `[N, obs_dim]`). The returned batch's `obs` and `final_obs` are
    /// empty: they stayed on the device. Work submitted earlier on the queue (the policy's
    /// kernels) runs first; work submitted later sees the new observations.
    fn step_from(
        &mut self,
        actions: DeviceRows,
        obs: DeviceRows,
        final_obs: DeviceRows,
    ) -> Result<StepBatch>;
    /// The measurement buffers of every chunk, in env order (empty unless measuring).
    fn measure_chunks(&self) -> Vec<MeasureChunk<'_>>;
    /// The filter fused into the step kernel ([`crate::engine::RunnerOptions::filter`]), if any.
    fn fused_filter(&self) -> Option<&FusedFilter>;
    /// The fused filter's reset flags per chunk (empty without one): an estimator sets an
    /// env's flag (to 1) and the env's next dispatch starts that filter from its prior.
    fn fused_chunks(&self) -> Vec<FusedChunk>;
    /// Applies the set reset flags now (the prior and its estimate), without a step.
    fn apply_fused_resets(&mut self) -> Result<()>;
    /// The fused filter's estimates, [`FusedFilter::est_floats`] f32 per env, in env order.
    fn fused_estimates(&mut self) -> Result<Vec<f32>>;
    /// The fused filter's raw state, [`FusedFilter::state_bytes`] per env, in env order.
    fn fused_state(&mut self) -> Result<Vec<f32>>;
}
