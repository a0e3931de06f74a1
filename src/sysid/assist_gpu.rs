//! The assist UKF's kernel (`shaders/sysid_assist.wgsl`) on a batch's own device: per chunk
//! of the batch, the lanes' state, their step counts, the estimates `[env][10]` (mean, std)
//! and a bind group on the chunk's measurement buffer, so an update reads what the step
//! wrote and nothing crosses to the host until [`AssistKernel::read_estimates`]. One thread
//! per env. The filter's constants are compiled in as WGSL `const`s; the human arm is the
//! env's own `assist_arm.wgsl`.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::env::assist::model::{Consts, MEASURE_DIM};
use crate::env::device_io::DeviceIo;
use crate::env::gpu_runner::layout_entry;
use crate::error::{Error, Result};
use crate::gpu::buffers::{self, WORKGROUP};
use crate::gpu::wgsl::f32_lit;
use crate::gpu::{shader, GpuContext};
use crate::sysid::assist_row::{Coefficients, LANE_FLOATS, X5};

pub const SYSID_ASSIST_WGSL: &str = include_str!("../../shaders/sysid_assist.wgsl");
const ARM_WGSL: &str = include_str!("../../shaders/assist_arm.wgsl");

/// Mirrors `FilterArgs` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Args {
    n: u32,
    rows: u32,
    stride: u32,
    _pad: u32,
}

fn x5_lit(x: &X5) -> String {
    format!(
        "X5(vec2<f32>({}, {}), vec3<f32>({}, {}, {}))",
        f32_lit(x[0]),
        f32_lit(x[1]),
        f32_lit(x[2]),
        f32_lit(x[3]),
        f32_lit(x[4])
    )
}

impl Coefficients {
    /// The WGSL `const`s the shader expects in front of it.
    pub fn wgsl(&self) -> String {
        let mut out = String::new();
        for (name, v) in [
            ("UKF_C", self.c),
            ("UKF_WM0", self.wm0),
            ("UKF_WC0", self.wc0),
            ("UKF_WI", self.wi),
            ("SQ2", self.sq2),
            ("QD2", self.qd2),
            ("CONTACT_SIGMA", self.contact_sigma),
            ("INV_DT", self.inv_dt),
            ("INV_DT2", self.inv_dt2),
            ("TARGET_SIGMA", self.target_sigma),
        ] {
            out.push_str(&format!("const {name}: f32 = {};\n", f32_lit(v)));
        }
        for (name, v) in [
            ("WALK2", &self.walk2),
            ("PRIOR_M", &self.prior_mean),
            ("PRIOR_V", &self.prior_var),
            ("X_LO", &self.lo),
            ("X_HI", &self.hi),
        ] {
            out.push_str(&format!("const {name}: X5 = {};\n", x5_lit(v)));
        }
        out
    }
}

/// The kernel's full source: the env's constants, common.wgsl, the arm, the filter.
pub fn source(consts: &Consts, k: &Coefficients) -> String {
    format!(
        "{}\n{}\n{}\n{ARM_WGSL}\n{SYSID_ASSIST_WGSL}",
        consts.wgsl(),
        k.wgsl(),
        shader::COMMON_WGSL
    )
}

struct Chunk {
    first_env: usize,
    n: usize,
    args: wgpu::Buffer,
    state: wgpu::Buffer,
    est: wgpu::Buffer,
    flags: wgpu::Buffer,
    bind: wgpu::BindGroup,
    /// Measurement rows the chunk's buffer holds.
    capacity: usize,
}

/// The assist UKF over every chunk of a batch, on its device.
pub struct AssistKernel {
    ctx: Arc<GpuContext>,
    update: wgpu::ComputePipeline,
    reset: wgpu::ComputePipeline,
    chunks: Vec<Chunk>,
}

const STATE_BYTES: u64 = LANE_FLOATS as u64 * 4;
const EST_FLOATS: usize = 10;

impl AssistKernel {
    /// Every lane at the prior.
    pub fn new(io: &mut dyn DeviceIo, consts: &Consts, k: &Coefficients) -> Result<Self> {
        let ctx = io.context().clone();
        let measure = io.measure_chunks();
        if measure.is_empty() {
            return Err(Error::config(
                "measure_steps",
                "the assist UKF reads the batch's measurements: build it with measure_steps ≥ 1",
            ));
        }
        let module = shader::load(&ctx.device, "sysid_assist", &source(consts, k))?;
        let dev = &ctx.device;
        let layout = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("sysid assist"),
            entries: &(0..6u32)
                .map(|b| {
                    let ty = match b {
                        0 => wgpu::BufferBindingType::Uniform,
                        1 => wgpu::BufferBindingType::Storage { read_only: true },
                        _ => wgpu::BufferBindingType::Storage { read_only: false },
                    };
                    layout_entry(b, ty)
                })
                .collect::<Vec<_>>(),
        });
        let pipe_layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("sysid assist"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = |entry: &str| {
            dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipe_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let (update, reset) = (pipeline("ukf_main"), pipeline("ukf_reset"));
        let mut chunks = Vec::with_capacity(measure.len());
        for m in &measure {
            let n = m.n as u64;
            let bytes = STATE_BYTES * n;
            let (state, est, flags, steps) = buffers::allocate(&ctx, m.n, bytes, || {
                (
                    buffers::storage(dev, "assist filter state", bytes),
                    buffers::storage(dev, "assist filter estimate", n * EST_FLOATS as u64 * 4),
                    buffers::storage(dev, "assist filter reset flags", n * 4),
                    buffers::storage(dev, "assist filter steps", n * 4),
                )
            })?;
            let args = buffers::uniform(dev, "assist filter args", size_of::<Args>() as u64);
            let entries: Vec<wgpu::BindGroupEntry> =
                [&args, m.buffer, &state, &est, &flags, &steps]
                    .iter()
                    .enumerate()
                    .map(|(b, buf)| wgpu::BindGroupEntry {
                        binding: b as u32,
                        resource: buf.as_entire_binding(),
                    })
                    .collect();
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("sysid assist"),
                layout: &layout,
                entries: &entries,
            });
            chunks.push(Chunk {
                first_env: m.first_env,
                n: m.n,
                capacity: (m.buffer.size() / (n * MEASURE_DIM as u64 * 4).max(1)) as usize,
                args,
                state,
                est,
                flags,
                bind,
            });
        }
        let mut kernel = Self {
            ctx,
            update,
            reset,
            chunks,
        };
        let all: Vec<usize> = (0..kernel.num_envs()).collect();
        kernel.reset(&all)?;
        Ok(kernel)
    }

    fn num_envs(&self) -> usize {
        self.chunks.iter().map(|c| c.n).sum()
    }

    fn run(&self, pipe: &wgpu::ComputePipeline, rows: usize) -> Result<()> {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        let max_groups = self.ctx.limits().max_compute_workgroups_per_dimension as usize;
        for c in &self.chunks {
            let groups = c.n.div_ceil(WORKGROUP).min(max_groups);
            let args = Args {
                n: c.n as u32,
                rows: rows as u32,
                stride: (groups * WORKGROUP) as u32,
                _pad: 0,
            };
            self.ctx
                .queue
                .write_buffer(&c.args, 0, bytemuck::bytes_of(&args));
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(pipe);
            pass.set_bind_group(0, &c.bind, &[]);
            pass.dispatch_workgroups(groups as u32, 1, 1);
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

    /// Puts the lanes of `envs` (checked by the caller) back to the prior, on the device.
    pub fn reset(&mut self, envs: &[usize]) -> Result<()> {
        if envs.is_empty() {
            return Ok(());
        }
        for c in &self.chunks {
            let mut flags = vec![0u32; c.n];
            let inside: Vec<usize> = envs
                .iter()
                .filter(|&&e| e >= c.first_env && e < c.first_env + c.n)
                .map(|&e| e - c.first_env)
                .collect();
            for &e in &inside {
                flags[e] = 1;
            }
            if !inside.is_empty() {
                self.ctx
                    .queue
                    .write_buffer(&c.flags, 0, bytemuck::cast_slice(&flags));
            }
        }
        self.run(&self.reset, 0)
    }

    /// Consumes `rows` measurement rows of the batch's last dispatch.
    pub fn update(&mut self, rows: usize) -> Result<()> {
        if let Some(c) = self.chunks.iter().find(|c| rows > c.capacity) {
            return Err(Error::InvalidSize {
                n: rows as u64,
                msg: format!(
                    "the batch recorded {} measurement rows per env, fewer than the {rows} asked for",
                    c.capacity
                ),
            });
        }
        if rows == 0 {
            return Ok(());
        }
        self.run(&self.update, rows)
    }

    fn read(&self, pick: impl Fn(&Chunk) -> &wgpu::Buffer, floats: usize) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(self.num_envs() * floats);
        for c in &self.chunks {
            let raw = buffers::read_back(&self.ctx, pick(c), 0, (c.n * floats * 4) as u64)?;
            out.extend(bytemuck::pod_collect_to_vec::<u8, f32>(&raw));
        }
        Ok(out)
    }

    /// Per env: mean 5, std 5.
    pub fn read_estimates(&self) -> Result<Vec<f32>> {
        self.read(|c| &c.est, EST_FLOATS)
    }

    /// Per env the lane's [`LANE_FLOATS`] (for parity tests).
    pub fn read_state(&self) -> Result<Vec<f32>> {
        self.read(|c| &c.state, LANE_FLOATS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::assist::{Assist, AssistConfig};
    use crate::sysid::assist_ukf::{AssistNoise, AssistUkfConfig};

    #[test]
    fn the_kernel_composes_and_validates() {
        let consts = Assist::new(AssistConfig::default()).unwrap().consts;
        let k = AssistUkfConfig::default().coefficients(consts.dt, &AssistNoise::default());
        shader::validate("sysid_assist", &source(&consts, &k)).unwrap_or_else(|e| panic!("{e}"));
        // λ = 0 with the defaults: no negative weight.
        assert_eq!((k.wm0, k.wc0, k.wi), (0.0, 2.0, 0.1));
    }
}
