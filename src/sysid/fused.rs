//! The estimator's side of a filter fused into a batch's step kernel (the kernel's side:
//! [`crate::engine::fused`]): the batch holds the filter's state and estimates; the estimator
//! keeps the reset flags it set since the last dispatch, applies them before reading an
//! estimate between dispatches, and reads the estimates and the raw state from the batch.
//! Both UKFs (octorotor and assist) keep their fused lanes in a [`FusedLanes`].

use std::sync::Arc;

use crate::engine::{Backend, DeviceIo, FusedChunk, FusedFilter, VecEnv};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// The reset flags of a fused filter and whether any were set since the last dispatch.
pub(crate) struct FusedLanes {
    ctx: Arc<GpuContext>,
    flags: Vec<FusedChunk>,
    dirty: bool,
}

impl FusedLanes {
    /// The lanes of the filter the batch `io` fuses when its name is `want`'s, `None` when
    /// it fuses no such filter. One of that name but other settings is refused: build the
    /// batch with `how` of these settings.
    pub(crate) fn attach(io: &dyn DeviceIo, want: &FusedFilter, how: &str) -> Result<Option<Self>> {
        let Some(have) = io.fused_filter().filter(|f| f.name == want.name) else {
            return Ok(None);
        };
        if have != want {
            return Err(Error::config(
                "filter",
                format!(
                    "the batch fuses {} of other settings; build it with {how} of these",
                    want.name
                ),
            ));
        }
        Ok(Some(Self {
            ctx: io.context().clone(),
            flags: io.fused_chunks(),
            dirty: false,
        }))
    }

    /// Sets the reset flag of every env of `envs` (checked by the caller): their filters
    /// start from the prior at the next dispatch, or when an estimate is read before it.
    pub(crate) fn reset(&mut self, envs: &[usize]) {
        set_flags(&self.ctx, &self.flags, envs);
        self.dirty |= !envs.is_empty();
    }

    /// After a dispatch: the step kernel filtered its rows and applied the flags.
    pub(crate) fn updated(&mut self) {
        self.dirty = false;
    }

    /// The estimates the kernel left, [`FusedFilter::est_floats`] per env, the flags set
    /// since the last dispatch applied first.
    pub(crate) fn estimates(&mut self, env: &mut dyn VecEnv) -> Result<Vec<f32>> {
        let io = fused_io(env)?;
        if self.dirty {
            io.apply_fused_resets()?;
            self.dirty = false;
        }
        io.fused_estimates()
    }

    /// The raw state, [`FusedFilter::state_bytes`] per env (for parity tests).
    pub(crate) fn state(&self, env: &mut dyn VecEnv) -> Result<Vec<f32>> {
        fused_io(env)?.fused_state()
    }
}

/// `make()` where `backend` runs batches on a wgpu device (which compiles a fused filter
/// into the step kernel), `None` on the CPU (where the twins run on recorded rows).
pub(crate) fn on_wgpu(
    backend: &Backend,
    make: impl FnOnce() -> Result<FusedFilter>,
) -> Result<Option<FusedFilter>> {
    match backend {
        Backend::Wgpu(_) => make().map(Some),
        Backend::Cpu | Backend::CpuSerial => Ok(None),
    }
}

/// The batch's device side, which a fused filter lives in.
fn fused_io(env: &mut dyn VecEnv) -> Result<&mut dyn DeviceIo> {
    env.device_io().ok_or_else(|| {
        Error::config(
            "env",
            "the filter is fused into a wgpu batch; pass that batch",
        )
    })
}

/// Sets the reset flag of every env of `envs` (each run of consecutive envs of a chunk in
/// one write, landing before the next submission).
fn set_flags(ctx: &GpuContext, chunks: &[FusedChunk], envs: &[usize]) {
    let mut sorted = envs.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut at = 0;
    while at < sorted.len() {
        let first = sorted[at];
        let Some(c) = chunks
            .iter()
            .find(|c| (c.first_env..c.first_env + c.n).contains(&first))
        else {
            at += 1;
            continue;
        };
        let mut len = 1;
        while at + len < sorted.len()
            && sorted[at + len] == first + len
            && first + len < c.first_env + c.n
        {
            len += 1;
        }
        let ones = vec![1u32; len];
        let offset = 4 * (first - c.first_env) as u64;
        ctx.queue
            .write_buffer(&c.flags, offset, bytemuck::cast_slice(&ones));
        at += len;
    }
}
