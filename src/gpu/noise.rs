//! Standard-normal noise drawn on the device from the counter-based RNG
//! (`shaders/gpu/noise.wgsl`): row r of a `[rows, dim]` block is `RngKey::new(seed, r,
//! counter).normal(0..dim)`, the very draws the host would make, so a policy that samples
//! its actions on the device explores exactly as one that samples them on the host.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::engine::device_io::DeviceRows;
use crate::error::{Error, Result};
use crate::gpu::buffers::{self, WORKGROUP};
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::gpu::{shader, GpuContext};

pub const NOISE: Wgsl = wgsl!("gpu/noise.wgsl");

pub(crate) const TWINS: Twins = twins!(NOISE;
    "noise_main" => none("a block of draws RngKey::new(seed, r, counter).normal(j), what the host draws when it samples the noise itself"),
);

/// The kernel's full source.
pub(crate) fn source() -> String {
    format!("{}\n{}", shader::COMMON.text, NOISE.text)
}

/// The layout of `NoiseArgs` against the shader's.
pub(crate) fn args_layout() -> Layout {
    layout!(NOISE, "NoiseArgs" = NoiseArgs {
        rows, dim, seed_lo, seed_hi, counter, stride, pad => ["_pad0", "_pad1"],
    })
}

/// Mirrors `NoiseArgs` in `shaders/gpu/noise.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct NoiseArgs {
    rows: u32,
    dim: u32,
    seed_lo: u32,
    seed_hi: u32,
    counter: u32,
    stride: u32,
    pad: [u32; 2],
}

/// The noise kernel for blocks of up to `rows × dim` values, with its own output buffer.
pub struct NoiseKernel {
    ctx: Arc<GpuContext>,
    pipe: wgpu::ComputePipeline,
    args: wgpu::Buffer,
    out: wgpu::Buffer,
    bind: wgpu::BindGroup,
    rows: usize,
    dim: usize,
}

impl NoiseKernel {
    pub fn new(ctx: Arc<GpuContext>, rows: usize, dim: usize) -> Result<Self> {
        if rows == 0 || dim == 0 || rows > u32::MAX as usize {
            return Err(Error::config(
                "noise block",
                format!("{rows} × {dim} is not a usable block"),
            ));
        }
        let bytes = (rows * dim * 4) as u64;
        if bytes > ctx.max_binding_bytes() {
            return Err(Error::config(
                "noise block",
                format!(
                    "{rows} × {dim} f32 exceed the adapter's {} byte binding limit",
                    ctx.max_binding_bytes()
                ),
            ));
        }
        let device = &ctx.device;
        let module = shader::load(device, "noise", &source())?;
        let pipe = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("noise"),
            layout: None,
            module: &module,
            entry_point: Some("noise_main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let args = buffers::uniform(device, "noise args", size_of::<NoiseArgs>() as u64);
        let out = buffers::storage(device, "noise", bytes);
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("noise"),
            layout: &pipe.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: args.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: out.as_entire_binding(),
                },
            ],
        });
        Ok(Self {
            ctx,
            pipe,
            args,
            out,
            bind,
            rows,
            dim,
        })
    }

    /// Draws the block for (`seed`, `counter`) and copies it to `dst`, in one submission on
    /// the context's queue (ordered after the work submitted before it).
    pub fn draw_to(&self, seed: u64, counter: u32, dst: DeviceRows) -> Result<()> {
        dst.check("noise destination", self.rows, self.dim)?;
        let groups = self
            .rows
            .div_ceil(WORKGROUP)
            .min(self.ctx.limits().max_compute_workgroups_per_dimension as usize);
        let a = NoiseArgs {
            rows: self.rows as u32,
            dim: self.dim as u32,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            counter,
            stride: (groups * WORKGROUP) as u32,
            pad: [0; 2],
        };
        let q = &self.ctx.queue;
        q.write_buffer(&self.args, 0, bytemuck::bytes_of(&a));
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipe);
            pass.set_bind_group(0, &self.bind, &[]);
            pass.dispatch_workgroups(groups as u32, 1, 1);
        }
        let bytes = (self.rows * self.dim * 4) as u64;
        enc.copy_buffer_to_buffer(&self.out, 0, dst.buffer, dst.offset, bytes);
        let scope = self
            .ctx
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        q.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Gpu(e.to_string()));
        }
        Ok(())
    }

    /// The block for (`seed`, `counter`) read back to the host (for tests and checks).
    pub fn draw_host(&self, seed: u64, counter: u32) -> Result<Vec<f32>> {
        let bytes = (self.rows * self.dim * 4) as u64;
        let dst = buffers::storage(&self.ctx.device, "noise copy", bytes);
        self.draw_to(
            seed,
            counter,
            DeviceRows {
                buffer: &dst,
                offset: 0,
            },
        )?;
        Ok(bytemuck::pod_collect_to_vec(&buffers::read_back(
            &self.ctx, &dst, 0, bytes,
        )?))
    }
}
