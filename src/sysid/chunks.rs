//! What an identification kernel needs per chunk of a batch: its storage buffers and a bind
//! group on the chunk's measurement buffer (binding 0 the kernel's uniform arguments, 1 the
//! measurements, 2.. the filter's buffers in the order given), the dispatch over every
//! chunk, reset flags and read-back. Used by the assist UKF ([`crate::sysid::assist::ukf::kernel`]) and the
//! octorotor's filters ([`crate::sysid::octorotor::kernels::FilterKernel`]).

use std::sync::Arc;

use crate::engine::device_io::DeviceIo;
use crate::engine::gpu_runner::layout_entry;
use crate::error::{Error, Result};
use crate::gpu::buffers::{self, WORKGROUP};
use crate::gpu::GpuContext;

/// A filter buffer: its label and its bytes per env.
pub(crate) struct PerEnv(pub &'static str, pub u64);

pub(crate) struct Chunk {
    pub first_env: usize,
    pub n: usize,
    args: wgpu::Buffer,
    bufs: Vec<wgpu::Buffer>,
    bind: wgpu::BindGroup,
    /// Measurement rows the chunk's buffer holds.
    capacity: usize,
}

pub(crate) struct Chunks {
    ctx: Arc<GpuContext>,
    layout: wgpu::PipelineLayout,
    chunks: Vec<Chunk>,
}

impl Chunks {
    /// The buffers of `what` (a filter reading rows of `measure_dim` signals) on every
    /// measurement chunk of `io`.
    pub fn new(
        io: &mut dyn DeviceIo,
        what: &str,
        measure_dim: usize,
        args_bytes: u64,
        per_env: &[PerEnv],
    ) -> Result<Self> {
        let ctx = io.context().clone();
        let measure = io.measure_chunks();
        if measure.is_empty() {
            return Err(Error::config(
                "measure_steps",
                format!("{what} reads the batch's measurements: build it with measure_steps ≥ 1"),
            ));
        }
        let dev = &ctx.device;
        let entries: Vec<wgpu::BindGroupLayoutEntry> = (0..2 + per_env.len() as u32)
            .map(|b| {
                let ty = match b {
                    0 => wgpu::BufferBindingType::Uniform,
                    1 => wgpu::BufferBindingType::Storage { read_only: true },
                    _ => wgpu::BufferBindingType::Storage { read_only: false },
                };
                layout_entry(b, ty)
            })
            .collect();
        let bind_layout = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(what),
            entries: &entries,
        });
        let layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(what),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let mut chunks = Vec::with_capacity(measure.len());
        for m in &measure {
            let n = m.n as u64;
            let total: u64 = per_env.iter().map(|b| b.1 * n).sum();
            if let Some(b) = per_env.iter().find(|b| b.1 * n > ctx.max_binding_bytes()) {
                return Err(Error::config(
                    "filter state",
                    format!(
                        "{} envs × {} bytes of {what}'s {} exceed the adapter's {} MiB binding; use smaller chunks (max_chunk_envs)",
                        m.n,
                        b.1,
                        b.0,
                        ctx.max_binding_bytes() >> 20
                    ),
                ));
            }
            let bufs = buffers::allocate(&ctx, m.n, total, || {
                per_env
                    .iter()
                    .map(|b| buffers::storage(dev, b.0, b.1 * n))
                    .collect::<Vec<_>>()
            })?;
            let args = buffers::uniform(dev, what, args_bytes);
            let all: Vec<&wgpu::Buffer> = [&args, m.buffer].into_iter().chain(&bufs).collect();
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(what),
                layout: &bind_layout,
                entries: &all
                    .iter()
                    .enumerate()
                    .map(|(b, buf)| wgpu::BindGroupEntry {
                        binding: b as u32,
                        resource: buf.as_entire_binding(),
                    })
                    .collect::<Vec<_>>(),
            });
            chunks.push(Chunk {
                first_env: m.first_env,
                n: m.n,
                capacity: (m.buffer.size() / (n * measure_dim as u64 * 4).max(1)) as usize,
                args,
                bufs,
                bind,
            });
        }
        Ok(Self {
            ctx,
            layout,
            chunks,
        })
    }

    pub fn pipeline(&self, module: &wgpu::ShaderModule, entry: &str) -> wgpu::ComputePipeline {
        self.ctx
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&self.layout),
                module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
    }

    pub fn num_envs(&self) -> usize {
        self.chunks.iter().map(|c| c.n).sum()
    }

    /// Dispatches `pipe` over every chunk, `threads_per_env` threads an env, each chunk's
    /// uniform arguments from `args(chunk, stride)` (stride: the threads dispatched).
    pub fn run(
        &self,
        pipe: &wgpu::ComputePipeline,
        threads_per_env: usize,
        args: impl Fn(&Chunk, u32) -> Vec<u8>,
    ) -> Result<()> {
        self.run_passes(&[pipe], threads_per_env, args)
    }

    /// [`Chunks::run`] of every pipeline of `pipes` in turn, in one submission (a pass sees
    /// what the ones before it wrote), all with the same arguments.
    pub fn run_passes(
        &self,
        pipes: &[&wgpu::ComputePipeline],
        threads_per_env: usize,
        args: impl Fn(&Chunk, u32) -> Vec<u8>,
    ) -> Result<()> {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        let max_groups = self.ctx.limits().max_compute_workgroups_per_dimension as usize;
        for c in &self.chunks {
            let groups = (threads_per_env * c.n).div_ceil(WORKGROUP).min(max_groups);
            let bytes = args(c, (groups * WORKGROUP) as u32);
            self.ctx.queue.write_buffer(&c.args, 0, &bytes);
            for pipe in pipes {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(pipe);
                pass.set_bind_group(0, &c.bind, &[]);
                pass.dispatch_workgroups(groups as u32, 1, 1);
            }
        }
        let scope = self
            .ctx
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        self.ctx.queue.submit([enc.finish()]);
        match pollster::block_on(scope.pop()) {
            Some(e) => Err(Error::Gpu(e.to_string())),
            None => Ok(()),
        }
    }

    /// Sets the u32 flags of buffer `buf` (`per_env` a env) of every env of `envs`; chunks
    /// without one of them are left as they are.
    pub fn set_flags(&self, buf: usize, envs: &[usize], per_env: usize) {
        for c in &self.chunks {
            let mut flags = vec![0u32; per_env * c.n];
            let mut any = false;
            for &e in envs
                .iter()
                .filter(|&&e| (c.first_env..c.first_env + c.n).contains(&e))
            {
                let local = e - c.first_env;
                flags[per_env * local..per_env * (local + 1)].fill(1);
                any = true;
            }
            if any {
                self.ctx
                    .queue
                    .write_buffer(&c.bufs[buf], 0, bytemuck::cast_slice(&flags));
            }
        }
    }

    /// A reset of `envs`: their flags in buffer `buf` (`per_env` an env) set, then
    /// `dispatch` (the kernel's reset pass); nothing for no envs.
    pub fn reset_with(
        &self,
        envs: &[usize],
        buf: usize,
        per_env: usize,
        dispatch: impl FnOnce() -> Result<()>,
    ) -> Result<()> {
        if envs.is_empty() {
            return Ok(());
        }
        self.set_flags(buf, envs, per_env);
        dispatch()
    }

    /// An update on `rows` measurement rows: checked against what the chunks hold, then
    /// `dispatch` (the kernel's update pass); nothing for no rows.
    pub fn update_with(&self, rows: usize, dispatch: impl FnOnce() -> Result<()>) -> Result<()> {
        self.check_rows(rows)?;
        if rows == 0 {
            return Ok(());
        }
        dispatch()
    }

    /// Refuses more rows than the chunks' measurement buffers hold.
    pub fn check_rows(&self, rows: usize) -> Result<()> {
        match self.chunks.iter().find(|c| rows > c.capacity) {
            None => Ok(()),
            Some(c) => Err(Error::InvalidSize {
                n: rows as u64,
                msg: format!(
                    "the batch recorded {} measurement rows per env, fewer than the {rows} asked for",
                    c.capacity
                ),
            }),
        }
    }

    /// Buffer `buf` of every chunk, `floats` f32 per env, in env order.
    pub fn read(&self, buf: usize, floats: usize) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(self.num_envs() * floats);
        for c in &self.chunks {
            let raw = buffers::read_back(&self.ctx, &c.bufs[buf], 0, (c.n * floats * 4) as u64)?;
            out.extend(bytemuck::pod_collect_to_vec::<u8, f32>(&raw));
        }
        Ok(out)
    }
}
