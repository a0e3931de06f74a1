//! The identification kernels (`shaders/sysid_octo.wgsl`) on a batch's own device: per
//! chunk of the batch, the filter state, the estimates `[env][half][3][lane]` (mean, std,
//! flag) and a bind group on the chunk's measurement buffer, so an update reads what the
//! step wrote and nothing crosses to the host. One thread per (env, half): four rotors in
//! the lanes of a vec4.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::env::device_io::DeviceIo;
use crate::env::fused::FusedFilter;
use crate::env::gpu_runner::layout_entry;
use crate::env::rng::streams;
use crate::error::{Error, Result};
use crate::gpu::buffers::{self, WORKGROUP};
use crate::gpu::wgsl::{f32_lit, u32_lit};
use crate::gpu::{shader, GpuContext};
use crate::sysid::octo_model::MotorModel;
use crate::sysid::pf::PfParams;
use crate::sysid::ukf::{UkfParams, UKF_FIELDS};

pub const SYSID_OCTO_WGSL: &str = include_str!("../../shaders/sysid_octo.wgsl");
/// The motor model and the UKF's row, shared by the separate kernels and the fused UKF.
pub const OCTO_FILTER_WGSL: &str = include_str!("../../shaders/octo_filter.wgsl");
/// The UKF's hooks in the runner's step kernel.
pub const UKF_FUSED_WGSL: &str = include_str!("../../shaders/ukf_fused.wgsl");
const MOTOR_WGSL: &str = include_str!("../../shaders/motor.wgsl");
/// exp, ln and normals in plain f32 operations (the particle filter's; twin `fmath`).
pub const FMATH_WGSL: &str = include_str!("../../shaders/fmath.wgsl");

/// Which filter a kernel runs.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    Ukf { params: UkfParams, prior: [f32; 5] },
    Pf { params: PfParams },
}

/// Bindings: 0 args, 1 the chunk's measurements `[S, n, 24]`, 2 the filter state, 3 the
/// estimates, 4 reset flags `[n][2]`, 5 row counters `[n][2]` (the PF's RNG clock).
/// Mirrors `FilterArgs` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct FilterArgs {
    n: u32,
    rows: u32,
    env_offset: u32,
    seed_lo: u32,
    seed_hi: u32,
    stride: u32,
    _pad: [u32; 2],
}

/// The filter's coefficients, compiled into the shader as WGSL `const`s (the same for every
/// env). Both filters' entry points share one module, so each constant is defined; those
/// of the other filter are 0.
#[derive(Default)]
struct Coefficients {
    c: f32,
    wm0: f32,
    wc0: f32,
    wi: f32,
    r_w: f32,
    r_i: f32,
    q_w2: f32,
    q_t2: f32,
    gate2: f32,
    jump_var: f32,
    ess_min: f32,
    p0_t: f32,
    w0: f32,
    p0_w2: f32,
    q_w: f32,
    half_inv_rw: f32,
    use_current: bool,
}

impl Coefficients {
    fn of(kind: &Kind) -> Self {
        match *kind {
            Kind::Ukf { params: p, prior } => Self {
                c: p.c,
                wm0: p.wm0,
                wc0: p.wc0,
                wi: p.wi,
                r_w: p.r_w,
                r_i: p.r_i,
                q_w2: p.q_w2,
                q_t2: p.q_t2,
                gate2: p.gate2,
                jump_var: p.jump_var,
                p0_t: prior[4].sqrt(),
                w0: prior[0],
                p0_w2: prior[2],
                use_current: p.use_current,
                ..Self::default()
            },
            Kind::Pf { params: p } => Self {
                r_w: p.r_w,
                q_t2: p.q_t2,
                gate2: p.gate2,
                jump_var: p.jump_var,
                ess_min: p.ess_min,
                p0_t: p.p0_t,
                w0: p.w0,
                q_w: p.q_w,
                half_inv_rw: p.half_inv_rw,
                ..Self::default()
            },
        }
    }

    fn wgsl(&self) -> String {
        let mut out = String::new();
        for (name, v) in [
            ("UKF_C", self.c),
            ("UKF_WM0", self.wm0),
            ("UKF_WC0", self.wc0),
            ("UKF_WI", self.wi),
            ("R_W", self.r_w),
            ("R_I", self.r_i),
            ("Q_W2", self.q_w2),
            ("Q_T2", self.q_t2),
            ("GATE2", self.gate2),
            ("JUMP_VAR", self.jump_var),
            ("ESS_MIN", self.ess_min),
            ("P0_T", self.p0_t),
            ("W0", self.w0),
            ("P0_W2", self.p0_w2),
            ("Q_W", self.q_w),
            ("HALF_INV_RW", self.half_inv_rw),
        ] {
            out.push_str(&format!("const {name}: f32 = {};\n", f32_lit(v)));
        }
        out.push_str(&format!(
            "const USE_CURRENT: bool = {};\n",
            self.use_current
        ));
        out
    }
}

/// The UKF of `params` and `prior` as a filter fused into the octorotor's step kernel
/// (`shaders/ukf_fused.wgsl`): per env two [`UKF_FIELDS`]-vec4 states and the estimates
/// `[half][3][lane]` of the separate kernel's layout.
pub fn fused_ukf(model: &MotorModel, params: UkfParams, prior: [f32; 5]) -> FusedFilter {
    let kind = Kind::Ukf { params, prior };
    // The env's `cfg` is already in the step kernel; the filter adds its own constants.
    let consts = format!(
        "{}{}",
        model.filter_consts(),
        Coefficients::of(&kind).wgsl()
    );
    FusedFilter {
        name: "the octorotor UKF".into(),
        env: "octorotor",
        consts,
        wgsl: format!("{OCTO_FILTER_WGSL}{UKF_FUSED_WGSL}"),
        files: vec!["octo_filter.wgsl".into(), "ukf_fused.wgsl".into()],
        state_bytes: state_floats(&kind) as u64 * 4,
        est_floats: 2 * 3 * 4,
    }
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

/// One filter over every chunk of a batch.
pub struct FilterKernel {
    ctx: Arc<GpuContext>,
    kind: Kind,
    update: wgpu::ComputePipeline,
    reset: wgpu::ComputePipeline,
    base: FilterArgs,
    chunks: Vec<Chunk>,
}

/// f32 per env of the filter state.
fn state_floats(kind: &Kind) -> usize {
    match kind {
        Kind::Ukf { .. } => 2 * UKF_FIELDS * 4,
        Kind::Pf { params } => 2 * (3 * params.particles as usize + 1) * 4,
    }
}

impl FilterKernel {
    pub fn new(
        io: &mut dyn DeviceIo,
        kind: Kind,
        model: &MotorModel,
        seed: u64,
        env_offset: u32,
    ) -> Result<Self> {
        let ctx = io.context().clone();
        let measure = io.measure_chunks();
        if measure.is_empty() {
            return Err(Error::config(
                "measure_steps",
                "the filter reads the batch's measurements: build it with measure_steps ≥ 1",
            ));
        }
        let particles = match kind {
            Kind::Pf { params } => params.particles,
            Kind::Ukf { .. } => 1,
        };
        let consts = format!(
            "{}\nconst PF_P: u32 = {};\nconst STREAM_ESTIMATOR: u32 = {};\n{}",
            model.wgsl_consts(),
            u32_lit(particles),
            u32_lit(streams::ESTIMATOR),
            Coefficients::of(&kind).wgsl()
        );
        let source = format!(
            "{consts}\n{}\n{MOTOR_WGSL}\n{OCTO_FILTER_WGSL}\n{FMATH_WGSL}\n{SYSID_OCTO_WGSL}",
            shader::COMMON_WGSL
        );
        let module = shader::load(&ctx.device, "sysid_octo", &source)?;
        let (update_entry, reset_entry) = match kind {
            Kind::Ukf { .. } => ("ukf_main", "ukf_reset"),
            Kind::Pf { .. } => ("pf_main", "pf_reset"),
        };
        let layout = bind_layout(&ctx.device);
        let pipe_layout = ctx
            .device
            .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("sysid"),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
        let pipeline = |entry: &str| {
            ctx.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&pipe_layout),
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                })
        };
        let (update, reset) = (pipeline(update_entry), pipeline(reset_entry));
        let base = FilterArgs {
            env_offset,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            ..FilterArgs::default()
        };
        let per_env = state_floats(&kind) as u64 * 4;
        let mut chunks = Vec::with_capacity(measure.len());
        for m in &measure {
            let bytes = per_env * m.n as u64;
            if bytes > ctx.max_binding_bytes() {
                return Err(Error::config(
                    "filter state",
                    format!(
                        "{} envs × {per_env} bytes of filter state exceed the adapter's {} MiB binding; use fewer particles or smaller chunks (max_chunk_envs)",
                        m.n,
                        ctx.max_binding_bytes() >> 20
                    ),
                ));
            }
            let dev = &ctx.device;
            let (state, est, flags, counters) = buffers::allocate(&ctx, m.n, bytes, || {
                (
                    buffers::storage(dev, "filter state", bytes),
                    buffers::storage(dev, "filter estimate", m.n as u64 * 2 * 3 * 16),
                    buffers::storage(dev, "filter reset flags", m.n as u64 * 2 * 4),
                    buffers::storage(dev, "filter row counters", m.n as u64 * 2 * 4),
                )
            })?;
            let args = buffers::uniform(dev, "filter args", size_of::<FilterArgs>() as u64);
            let entries: Vec<wgpu::BindGroupEntry> =
                [&args, m.buffer, &state, &est, &flags, &counters]
                    .iter()
                    .enumerate()
                    .map(|(b, buf)| wgpu::BindGroupEntry {
                        binding: b as u32,
                        resource: buf.as_entire_binding(),
                    })
                    .collect();
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("sysid"),
                layout: &layout,
                entries: &entries,
            });
            let capacity = (m.buffer.size() / (m.n as u64 * 24 * 4).max(1)) as usize;
            chunks.push(Chunk {
                first_env: m.first_env,
                n: m.n,
                args,
                state,
                est,
                flags,
                bind,
                capacity,
            });
        }
        let mut k = Self {
            ctx,
            kind,
            update,
            reset,
            base,
            chunks,
        };
        let n: usize = k.chunks.iter().map(|c| c.n).sum();
        let all: Vec<usize> = (0..n).collect();
        k.reset(&all)?;
        Ok(k)
    }

    fn run(&self, pipe: &wgpu::ComputePipeline, rows: usize) -> Result<()> {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        let max_groups = self.ctx.limits().max_compute_workgroups_per_dimension as usize;
        for c in &self.chunks {
            let threads = 2 * c.n;
            let groups = threads.div_ceil(WORKGROUP).min(max_groups);
            let args = FilterArgs {
                n: c.n as u32,
                rows: rows as u32,
                env_offset: self.base.env_offset + c.first_env as u32,
                stride: (groups * WORKGROUP) as u32,
                ..self.base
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
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Gpu(e.to_string()));
        }
        Ok(())
    }

    /// Puts the lanes of `envs` back to the prior (on the device).
    pub fn reset(&mut self, envs: &[usize]) -> Result<()> {
        if envs.is_empty() {
            return Ok(());
        }
        for c in &self.chunks {
            let mut flags = vec![0u32; 2 * c.n];
            let mut any = false;
            for &e in envs {
                if (c.first_env..c.first_env + c.n).contains(&e) {
                    flags[2 * (e - c.first_env)] = 1;
                    flags[2 * (e - c.first_env) + 1] = 1;
                    any = true;
                }
            }
            if any {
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
            return Err(Error::config(
                "measurements",
                format!(
                    "{rows} rows asked but the batch records {} per dispatch (measure_steps)",
                    c.capacity
                ),
            ));
        }
        if rows == 0 {
            return Ok(());
        }
        self.run(&self.update, rows)
    }

    fn read_all(&self, pick: impl Fn(&Chunk) -> &wgpu::Buffer, per_env: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        for c in &self.chunks {
            let bytes = (c.n * per_env * 4) as u64;
            let raw = buffers::read_back(&self.ctx, pick(c), 0, bytes)?;
            out.extend(bytemuck::pod_collect_to_vec::<u8, f32>(&raw));
        }
        Ok(out)
    }

    /// The raw filter state of every env, in env order.
    pub fn read_state(&self) -> Result<Vec<f32>> {
        self.read_all(|c| &c.state, state_floats(&self.kind))
    }

    /// The estimates `[env][half][3][lane]` (mean R/R0, std, flag) of every env.
    pub fn read_estimates(&self) -> Result<Vec<f32>> {
        self.read_all(|c| &c.est, 2 * 3 * 4)
    }
}

fn bind_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let rw = wgpu::BufferBindingType::Storage { read_only: false };
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("sysid"),
        entries: &[
            layout_entry(0, wgpu::BufferBindingType::Uniform),
            layout_entry(1, wgpu::BufferBindingType::Storage { read_only: true }),
            layout_entry(2, rw),
            layout_entry(3, rw),
            layout_entry(4, rw),
            layout_entry(5, rw),
        ],
    })
}
