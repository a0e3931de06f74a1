//! The GPU runner: N envs of one [`EnvModel`] stepped by `shaders/engine/runner.wgsl` on a wgpu
//! device, with per-env state, parameters, actions, observations and bookkeeping resident
//! on the device. Buffers are split into chunks that fit the adapter's binding limit; one
//! call encodes every chunk's dispatch and copies in one submission and waits once.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::engine::cpu_runner::{
    check_actions, check_param_set, check_xi, validate_size, RunnerOptions,
};
use crate::engine::device_io::{DeviceIo, DeviceRows, FusedChunk, MeasureChunk};
use crate::engine::fused::FusedFilter;
use crate::engine::spec::{
    batch_from, rollout_from, EnvModel, EnvSpec, RolloutStats, Slot, Snapshot, StepBatch, VecEnv,
    MAX_ACTION, MAX_OBS,
};
use crate::error::{Error, Result};
use crate::gpu::buffers::{self, WORKGROUP};
use crate::gpu::{shader, wgsl, GpuContext};
use crate::randomize::{GpuDist, PackedParams, ParamSet, MAX_PARAMS};

/// Mirrors `Engine` in `shaders/engine/runner.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct EngineUniform {
    pub num_envs: u32,
    pub env_offset: u32,
    pub seed_lo: u32,
    pub seed_hi: u32,
    pub k_steps: u32,
    pub trace_envs: u32,
    pub trace_steps: u32,
    pub hold_params: u32,
    pub desync: u32,
    pub num_params: u32,
    pub action_dim: u32,
    pub obs_dim: u32,
    pub table_rows: u32,
    pub table_cols: u32,
    pub measure_steps: u32,
    pub _pad: u32,
    pub action_lo: [f32; MAX_ACTION],
    pub action_hi: [f32; MAX_ACTION],
    pub action_default: [f32; MAX_ACTION],
    pub dists: [GpuDist; MAX_PARAMS],
}

/// Byte size of `Engine` in the shader (checked against naga in the tests).
pub const ENGINE_UNIFORM_BYTES: usize = 64 + 3 * 32 + 96 * MAX_PARAMS;
const _: () = assert!(std::mem::size_of::<EngineUniform>() == ENGINE_UNIFORM_BYTES);

/// The layout of [`EngineUniform`] against the runner's `Engine`.
pub(crate) fn engine_layout() -> crate::gpu::twins::Layout {
    use crate::gpu::twins::layout;
    layout!(shader::RUNNER, "Engine" = EngineUniform {
        num_envs, env_offset, seed_lo, seed_hi, k_steps, trace_envs, trace_steps,
        hold_params, desync, num_params, action_dim, obs_dim, table_rows, table_cols,
        measure_steps, _pad => "_pad0", action_lo, action_hi, action_default, dists,
    })
}

struct Chunk {
    offset: usize,
    n: usize,
    engine: wgpu::Buffer,
    actions: wgpu::Buffer,
    obs: wgpu::Buffer,
    final_obs: wgpu::Buffer,
    slots: wgpu::Buffer,
    counters: wgpu::Buffer,
    states: wgpu::Buffer,
    params: wgpu::Buffer,
    xi: wgpu::Buffer,
    measure: wgpu::Buffer,
    staging: wgpu::Buffer,
    /// The fused filter's state, estimates and reset flags (bindings 13–15), if any.
    filter: Option<[wgpu::Buffer; 3]>,
}

/// Which kernel a dispatch runs.
#[derive(Clone, Copy, PartialEq)]
enum Pass {
    Reset,
    Step,
    /// Rebuild Params from the stored ξ (after `set_xi`).
    Params,
    /// The fused filter's prior where its reset flag is set.
    FilterReset,
}

/// Which outputs one dispatch reads back.
#[derive(Clone, Copy, PartialEq)]
enum Readback {
    Obs,
    Step,
    Slots,
    Nothing,
}

/// Buffers of another user of the device that a dispatch reads its actions from and
/// copies its observations to (see [`DeviceIo`]).
#[derive(Clone, Copy, Default)]
struct Io<'a> {
    actions: Option<DeviceRows<'a>>,
    obs: Option<DeviceRows<'a>>,
    final_obs: Option<DeviceRows<'a>>,
}

/// N envs of model `E` on a wgpu device.
pub struct GpuRunner<E: EnvModel> {
    ctx: Arc<GpuContext>,
    env: E,
    spec: EnvSpec,
    n: usize,
    opts: RunnerOptions,
    base: EngineUniform,
    reset_pipe: wgpu::ComputePipeline,
    step_pipe: wgpu::ComputePipeline,
    params_pipe: wgpu::ComputePipeline,
    filter_reset_pipe: Option<wgpu::ComputePipeline>,
    bgl: wgpu::BindGroupLayout,
    chunks: Vec<Chunk>,
    /// One bind group per chunk (rebuilt when the table buffer is replaced).
    binds: Vec<wgpu::BindGroup>,
    set: ParamSet,
    /// The parameter table, shared by every chunk (at least 4 bytes).
    table: wgpu::Buffer,
    trace: wgpu::Buffer,
    trace_staging: wgpu::Buffer,
    trace_bytes: u64,
    nan_actions: u64,
}

/// A compute-visible buffer binding of the layouts the engine's kernels use.
pub(crate) fn layout_entry(
    binding: u32,
    ty: wgpu::BufferBindingType,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Binding numbers in `shaders/engine/runner.wgsl`: the engine uniform, then the storage buffers
/// (states, params, actions, obs, final_obs, slots, counters, trace, xi, table, measure),
/// then a fused filter's (state, estimates, reset flags).
const BINDINGS: [u32; 15] = [0, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15];
/// Storage buffers the runner binds at once, without and with a fused filter.
const STORAGE_BINDINGS: u32 = 11;
const FILTER_BINDINGS: u32 = 3;

fn bind_layout(device: &wgpu::Device, filter: bool) -> wgpu::BindGroupLayout {
    use wgpu::BufferBindingType::{Storage, Uniform};
    let mut entries = vec![layout_entry(0, Uniform)];
    let last = if filter { 15 } else { 12 };
    for b in 2..=last {
        entries.push(layout_entry(
            b,
            Storage {
                read_only: b == 4 || b == 11,
            },
        ));
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("runner"),
        entries: &entries,
    })
}

/// One bind group per chunk over its buffers and the shared trace and table, in
/// [`BINDINGS`] order.
fn bind_groups(
    device: &wgpu::Device,
    bgl: &wgpu::BindGroupLayout,
    chunks: &[Chunk],
    trace: &wgpu::Buffer,
    table: &wgpu::Buffer,
) -> Vec<wgpu::BindGroup> {
    chunks
        .iter()
        .map(|c| {
            let mut bufs = vec![
                &c.engine,
                &c.states,
                &c.params,
                &c.actions,
                &c.obs,
                &c.final_obs,
                &c.slots,
                &c.counters,
                trace,
                &c.xi,
                table,
                &c.measure,
            ];
            bufs.extend(c.filter.iter().flatten());
            let entries: Vec<wgpu::BindGroupEntry> = BINDINGS
                .iter()
                .zip(bufs)
                .map(|(b, buf)| wgpu::BindGroupEntry {
                    binding: *b,
                    resource: buf.as_entire_binding(),
                })
                .collect();
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("runner"),
                layout: bgl,
                entries: &entries,
            })
        })
        .collect()
}

/// Bytes of device memory (and of host-visible staging) one env needs, measurements of
/// `measure_steps` inner steps per dispatch and a fused filter included.
pub fn bytes_per_env<E: EnvModel>(
    spec: &EnvSpec,
    measure_steps: usize,
    filter: Option<&FusedFilter>,
) -> (u64, u64) {
    let obs = 4 * spec.obs_dim() as u64;
    let measure = 4 * (measure_steps * spec.measure_dim()) as u64;
    let device = (size_of::<E::State>() + size_of::<E::Params>() + size_of::<Slot>()) as u64
        + 4 * spec.action_dim() as u64
        + 4 * xi_dim(spec) as u64
        + 2 * obs
        + measure
        + filter.map_or(0, FusedFilter::bytes_per_env);
    let staging = size_of::<Slot>() as u64 + 2 * obs;
    (device, staging)
}

/// Writes what the kernels read of a parameter set into the uniform: the distribution slots,
/// the table's shape and whether ξ is held across resets.
fn apply_param_set(u: &mut EngineUniform, set: &ParamSet, packed: &PackedParams) {
    u.dists = packed.dists;
    u.table_rows = packed.table_rows;
    u.table_cols = packed.table_cols;
    u.hold_params = u32::from(!set.resample_on_reset);
}

/// Columns of the device's ξ rows (at least one, so the row stride is never zero).
fn xi_dim(spec: &EnvSpec) -> usize {
    spec.num_params().max(1)
}

/// Row of the measurement buffer per env: `measure_steps × measure_dim` f32 (at least 1).
fn measure_row(spec: &EnvSpec, opts: &RunnerOptions) -> usize {
    (opts.measure_steps * spec.measure_dim()).max(1)
}

impl<E: EnvModel> GpuRunner<E> {
    pub fn new(ctx: Arc<GpuContext>, env: E, n: usize, opts: RunnerOptions) -> Result<Self> {
        let spec = env.spec();
        validate_size(n, &spec, &opts)?;
        let filter = opts.filter.as_ref();
        if let Some(f) = filter {
            if f.env != spec.name || spec.measure_dim() == 0 {
                return Err(Error::config(
                    "filter",
                    format!(
                        "{} reads {} measurements, not {}'s",
                        f.name, f.env, spec.name
                    ),
                ));
            }
        }
        let have = ctx.limits().max_storage_buffers_per_shader_stage;
        let want = STORAGE_BINDINGS + if filter.is_some() { FILTER_BINDINGS } else { 0 };
        if have < want {
            return Err(Error::Device {
                adapter: ctx.summary.to_string(),
                msg: format!(
                    "the runner binds {want} storage buffers per shader stage; \
                     this adapter allows {have} (use the CPU backend, `--backend cpu`)"
                ),
            });
        }
        if spec.obs_dim() > MAX_OBS || spec.action_dim() > MAX_ACTION {
            return Err(Error::config(
                "env spec",
                format!(
                    "{} obs / {} actions exceed the shader maxima",
                    spec.obs_dim(),
                    spec.action_dim()
                ),
            ));
        }
        let measure_bytes = 4 * measure_row(&spec, &opts) as u64;
        if measure_bytes > ctx.max_binding_bytes() {
            return Err(Error::config(
                "measure_steps",
                format!(
                    "{} steps × {} signals need {} MiB per env; the adapter binds at most {} MiB",
                    opts.measure_steps,
                    spec.measure_dim(),
                    measure_bytes >> 20,
                    ctx.max_binding_bytes() >> 20
                ),
            ));
        }
        let (dev_bytes, staging_bytes) = bytes_per_env::<E>(&spec, opts.measure_steps, filter);
        let trace_bytes = (opts.trace_envs as u64)
            .saturating_mul(opts.trace_steps as u64)
            .saturating_mul(4 * spec.trace.len() as u64);
        // The trace is one binding (and its staging copy one buffer).
        crate::gpu::context::check_alloc(
            "trace_steps",
            &format!(
                "trace rows of {} envs × {} steps",
                opts.trace_envs, opts.trace_steps
            ),
            trace_bytes,
            crate::gpu::context::Memory::DeviceBinding(&ctx),
        )?;
        let set = env.param_set().clone();
        let packed = set.to_gpu();
        let table_bytes = Self::check_table_bytes(&ctx, packed.table.len())?;
        let need = (n as u64)
            .saturating_mul(dev_bytes + staging_bytes)
            .saturating_add(2 * trace_bytes)
            .saturating_add(table_bytes);
        if need > ctx.memory_budget {
            return Err(Error::OutOfMemory {
                n: n as u64,
                need_mib: need >> 20,
                budget_mib: ctx.memory_budget >> 20,
                adapter: ctx.summary.to_string(),
            });
        }
        let device = &ctx.device;
        let consts = format!(
            "{}\n{}",
            wgsl::runner_consts(&wgsl::RunnerConsts {
                action_dim: spec.action_dim(),
                obs_dim: spec.obs_dim(),
                num_params: spec.params.len(),
                tracing: opts.trace_envs > 0,
                measure_dim: spec.measure_dim(),
                measuring: opts.measure_steps > 0,
                measure_sigma: opts.measure_sigma.clone(),
            }),
            env.wgsl_consts()
        );
        let source = shader::compose(env.wgsl(), &consts, filter)?;
        let module = shader::load(device, spec.name, &source)?;
        let bgl = bind_layout(device, filter.is_some());
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("runner"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let pipe = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &[],
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            })
        };
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let (reset_pipe, step_pipe, params_pipe) =
            (pipe("reset_main"), pipe("step_main"), pipe("params_main"));
        let filter_reset_pipe = filter.map(|_| pipe("filter_reset_main"));
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader {
                name: spec.name.to_string(),
                msg: e.to_string(),
            });
        }

        let mut base = Self::base_uniform(&spec);
        base.measure_steps = opts.measure_steps as u32;
        let trace = buffers::storage(device, "trace", trace_bytes);
        let trace_staging = buffers::staging(device, "trace staging", trace_bytes);

        let largest = [
            size_of::<E::State>(),
            size_of::<E::Params>(),
            size_of::<Slot>(),
            4 * spec.obs_dim(),
            4 * spec.action_dim(),
            4 * xi_dim(&spec),
            4 * measure_row(&spec, &opts),
            filter.map_or(0, |f| (f.state_bytes as usize).max(4 * f.est_floats)),
        ]
        .into_iter()
        .max()
        .unwrap_or(1);
        let limits = ctx.limits();
        let plan = buffers::plan_chunks(
            n,
            largest,
            ctx.max_binding_bytes(),
            limits.max_compute_workgroups_per_dimension,
            opts.max_chunk_envs,
        );
        if opts.trace_envs > plan[0].1 {
            return Err(Error::config(
                "trace_envs",
                format!("at most {} traced envs (one chunk)", plan[0].1),
            ));
        }
        let table = buffers::storage(device, "param table", table_bytes);
        if !packed.table.is_empty() {
            ctx.queue
                .write_buffer(&table, 0, bytemuck::cast_slice(&packed.table));
        }
        let chunks = buffers::allocate(&ctx, n, need, || {
            plan.iter()
                .map(|&(offset, len)| {
                    let m = len as u64;
                    let obs_b = m * 4 * spec.obs_dim() as u64;
                    let slot_b = m * size_of::<Slot>() as u64;
                    let engine = buffers::uniform(device, "engine", ENGINE_UNIFORM_BYTES as u64);
                    let states =
                        buffers::storage(device, "states", m * size_of::<E::State>() as u64);
                    let params =
                        buffers::storage(device, "params", m * size_of::<E::Params>() as u64);
                    let actions =
                        buffers::storage(device, "actions", m * 4 * spec.action_dim() as u64);
                    let obs = buffers::storage(device, "obs", obs_b);
                    let final_obs = buffers::storage(device, "final_obs", obs_b);
                    let slots = buffers::storage(device, "slots", slot_b);
                    let counters = buffers::storage(device, "counters", 16);
                    let xi = buffers::storage(device, "xi", m * 4 * xi_dim(&spec) as u64);
                    let measure = buffers::storage(
                        device,
                        "measure",
                        m * 4 * measure_row(&spec, &opts) as u64,
                    );
                    let staging = buffers::staging(device, "staging", slot_b + 2 * obs_b + 16);
                    let filter = filter.map(|f| {
                        [
                            buffers::storage(device, "filter state", m * f.state_bytes),
                            buffers::storage(
                                device,
                                "filter estimates",
                                m * 4 * f.est_floats as u64,
                            ),
                            buffers::storage(device, "filter reset flags", m * 4),
                        ]
                    });
                    Chunk {
                        offset,
                        n: len,
                        engine,
                        actions,
                        obs,
                        final_obs,
                        slots,
                        counters,
                        states,
                        params,
                        xi,
                        measure,
                        staging,
                        filter,
                    }
                })
                .collect::<Vec<_>>()
        })?;
        let binds = bind_groups(device, &bgl, &chunks, &trace, &table);
        apply_param_set(&mut base, &set, &packed);
        Ok(Self {
            ctx,
            env,
            spec,
            n,
            opts,
            base,
            reset_pipe,
            step_pipe,
            params_pipe,
            filter_reset_pipe,
            bgl,
            chunks,
            binds,
            set,
            table,
            trace,
            trace_staging,
            trace_bytes,
            nan_actions: 0,
        })
    }

    /// The uniform's fields that depend only on the spec (the parameter set's are filled in
    /// by [`apply_param_set`]).
    fn base_uniform(spec: &EnvSpec) -> EngineUniform {
        let mut u = EngineUniform::zeroed();
        u.num_params = spec.params.len() as u32;
        u.action_dim = spec.action_dim() as u32;
        u.obs_dim = spec.obs_dim() as u32;
        for (j, f) in spec.action.iter().enumerate() {
            u.action_lo[j] = f.lo;
            u.action_hi[j] = f.hi;
            u.action_default[j] = spec.action_default[j];
        }
        u
    }

    /// Bytes of the table buffer for `values` f32, checked against the binding limit.
    fn check_table_bytes(ctx: &GpuContext, values: usize) -> Result<u64> {
        let bytes = (4 * values).max(4) as u64;
        if bytes > ctx.max_binding_bytes() {
            return Err(Error::config(
                "param table",
                format!(
                    "{values} values ({} MiB) exceed the adapter's binding limit of {} MiB",
                    bytes >> 20,
                    ctx.max_binding_bytes() >> 20
                ),
            ));
        }
        Ok(bytes)
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    pub fn model(&self) -> &E {
        &self.env
    }

    /// Number of buffer chunks the batch is split into.
    pub fn num_chunks(&self) -> usize {
        self.chunks.len()
    }

    fn write_uniforms(&self, k: u32) {
        for (c, chunk) in self.chunks.iter().enumerate() {
            let mut u = self.base;
            u.num_envs = chunk.n as u32;
            u.env_offset = (self.opts.env_offset + chunk.offset) as u32;
            u.k_steps = k;
            if c == 0 {
                u.trace_envs = self.opts.trace_envs as u32;
                u.trace_steps = self.opts.trace_steps as u32;
            }
            self.ctx
                .queue
                .write_buffer(&chunk.engine, 0, bytemuck::bytes_of(&u));
        }
    }

    /// Encodes one dispatch of `pipe` over every chunk plus the copies `what` and `io`
    /// need, submits, waits and returns each chunk's staging bytes.
    fn dispatch(
        &mut self,
        pass_kind: Pass,
        k: u32,
        what: Readback,
        io: Io,
    ) -> Result<Vec<Vec<u8>>> {
        self.write_uniforms(k);
        let device = &self.ctx.device;
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("paramix"),
        });
        let obs_row = 4 * self.spec.obs_dim() as u64;
        let act_row = 4 * self.spec.action_dim() as u64;
        let mut lens = Vec::with_capacity(self.chunks.len());
        if self.trace_bytes > 0 && pass_kind == Pass::Step {
            enc.clear_buffer(&self.trace, 0, None);
        }
        for (chunk, bind) in self.chunks.iter().zip(&self.binds) {
            let m = chunk.n as u64;
            let first = chunk.offset as u64;
            if let Some(a) = io.actions {
                let at = a.offset + first * act_row;
                enc.copy_buffer_to_buffer(a.buffer, at, &chunk.actions, 0, m * act_row);
            }
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: None,
                });
                pass.set_pipeline(match pass_kind {
                    Pass::Reset => &self.reset_pipe,
                    Pass::Step => &self.step_pipe,
                    Pass::Params => &self.params_pipe,
                    Pass::FilterReset => self
                        .filter_reset_pipe
                        .as_ref()
                        .expect("a filter reset is dispatched only with a fused filter"),
                });
                pass.set_bind_group(0, bind, &[]);
                pass.dispatch_workgroups(chunk.n.div_ceil(WORKGROUP) as u32, 1, 1);
            }
            let slot_b = m * size_of::<Slot>() as u64;
            let obs_b = m * obs_row;
            for (src, dst) in [(&chunk.obs, io.obs), (&chunk.final_obs, io.final_obs)] {
                if let Some(d) = dst {
                    let at = d.offset + first * obs_row;
                    enc.copy_buffer_to_buffer(src, 0, d.buffer, at, obs_b);
                }
            }
            let mut at = 0;
            let mut copy = |enc: &mut wgpu::CommandEncoder, src: &wgpu::Buffer, bytes: u64| {
                enc.copy_buffer_to_buffer(src, 0, &chunk.staging, at, bytes);
                at += bytes;
            };
            match what {
                Readback::Obs => copy(&mut enc, &chunk.obs, obs_b),
                Readback::Step => {
                    copy(&mut enc, &chunk.slots, slot_b);
                    copy(&mut enc, &chunk.obs, obs_b);
                    copy(&mut enc, &chunk.final_obs, obs_b);
                    copy(&mut enc, &chunk.counters, 4);
                }
                Readback::Slots => {
                    copy(&mut enc, &chunk.slots, slot_b);
                    copy(&mut enc, &chunk.counters, 4);
                }
                Readback::Nothing => {}
            }
            lens.push(at);
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.ctx.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Gpu(e.to_string()));
        }
        if what == Readback::Nothing {
            return Ok(vec![Vec::new(); self.chunks.len()]);
        }
        let bufs: Vec<(&wgpu::Buffer, u64)> = self
            .chunks
            .iter()
            .zip(&lens)
            .map(|(c, l)| (&c.staging, *l))
            .collect();
        buffers::read_staging(&self.ctx, &bufs)
    }

    fn upload_actions(&self, actions: &[f32]) -> Result<()> {
        check_actions(&self.spec, self.n, actions)?;
        let ad = self.spec.action_dim();
        for chunk in &self.chunks {
            let part = &actions[chunk.offset * ad..(chunk.offset + chunk.n) * ad];
            self.ctx
                .queue
                .write_buffer(&chunk.actions, 0, bytemuck::cast_slice(part));
        }
        Ok(())
    }

    /// Splits staged bytes into (slots, obs, final_obs) and adds up the NaN counters.
    fn unpack(&mut self, staged: Vec<Vec<u8>>, what: Readback) -> (Vec<Slot>, Vec<f32>, Vec<f32>) {
        let od = self.spec.obs_dim();
        let mut slots = Vec::with_capacity(self.n);
        let mut obs = Vec::with_capacity(if what == Readback::Slots {
            0
        } else {
            self.n * od
        });
        let mut final_obs = Vec::with_capacity(if what == Readback::Step {
            self.n * od
        } else {
            0
        });
        let mut nan = 0u64;
        for (chunk, bytes) in self.chunks.iter().zip(&staged) {
            let m = chunk.n;
            let (slot_b, obs_b) = (m * size_of::<Slot>(), m * od * 4);
            let f32s = |b: &[u8]| bytemuck::pod_collect_to_vec::<u8, f32>(b);
            match what {
                Readback::Nothing => {}
                Readback::Obs => obs.extend(f32s(&bytes[..obs_b])),
                Readback::Step | Readback::Slots => {
                    slots.extend(bytemuck::pod_collect_to_vec::<u8, Slot>(&bytes[..slot_b]));
                    let mut at = slot_b;
                    if what == Readback::Step {
                        obs.extend(f32s(&bytes[at..at + obs_b]));
                        final_obs.extend(f32s(&bytes[at + obs_b..at + 2 * obs_b]));
                        at += 2 * obs_b;
                    }
                    nan +=
                        u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as u64;
                }
            }
        }
        if matches!(what, Readback::Step | Readback::Slots) {
            self.nan_actions = nan;
        }
        (slots, obs, final_obs)
    }

    /// Sets the seed (and the desync flag) that the next reset dispatch uses.
    fn prepare_reset(&mut self, seed: u64) {
        self.base.seed_lo = seed as u32;
        self.base.seed_hi = (seed >> 32) as u32;
        self.base.desync = u32::from(self.opts.desync);
    }

    /// Every env's physical state, read back from the device.
    pub fn states(&self) -> Result<Vec<E::State>> {
        Ok(bytemuck::pod_collect_to_vec(
            &self.read_per_env(|c| &c.states, size_of::<E::State>())?,
        ))
    }

    /// Buffer `which` (0 state, 1 estimates) of the fused filter, `row(filter)` bytes per env,
    /// in env order.
    fn read_fused(&self, which: usize, row: impl Fn(&FusedFilter) -> usize) -> Result<Vec<f32>> {
        let Some(f) = &self.opts.filter else {
            return Err(Error::config("filter", "this batch fuses no filter"));
        };
        let raw = self.read_per_env(
            |c| {
                &c.filter
                    .as_ref()
                    .expect("a fused filter has buffers in every chunk")[which]
            },
            row(f),
        )?;
        Ok(bytemuck::pod_collect_to_vec(&raw))
    }

    /// The per-env buffer `pick` of every chunk, read back and concatenated in env order.
    fn read_per_env(&self, pick: impl Fn(&Chunk) -> &wgpu::Buffer, row: usize) -> Result<Vec<u8>> {
        let device = &self.ctx.device;
        let mut enc = device.create_command_encoder(&Default::default());
        let row = row as u64;
        let stagings: Vec<wgpu::Buffer> = self
            .chunks
            .iter()
            .map(|c| {
                let s = buffers::staging(device, "readback staging", c.n as u64 * row);
                enc.copy_buffer_to_buffer(pick(c), 0, &s, 0, c.n as u64 * row);
                s
            })
            .collect();
        self.ctx.queue.submit([enc.finish()]);
        let bufs: Vec<(&wgpu::Buffer, u64)> = stagings
            .iter()
            .zip(&self.chunks)
            .map(|(s, c)| (s, c.n as u64 * row))
            .collect();
        Ok(buffers::read_staging(&self.ctx, &bufs)?.concat())
    }
}

impl<E: EnvModel> VecEnv for GpuRunner<E> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.n
    }

    fn backend_name(&self) -> String {
        self.ctx.summary.name.clone()
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        self.prepare_reset(seed);
        let staged = self.dispatch(Pass::Reset, 0, Readback::Obs, Io::default())?;
        Ok(self.unpack(staged, Readback::Obs).1)
    }

    fn step(&mut self, actions: &[f32]) -> Result<StepBatch> {
        self.upload_actions(actions)?;
        let staged = self.dispatch(Pass::Step, 1, Readback::Step, Io::default())?;
        let (slots, obs, final_obs) = self.unpack(staged, Readback::Step);
        Ok(batch_from(obs, final_obs, &slots))
    }

    fn rollout(&mut self, actions: &[f32], k: u32) -> Result<RolloutStats> {
        if k == 0 {
            return Err(Error::config("steps per dispatch", "K must be ≥ 1"));
        }
        self.upload_actions(actions)?;
        let staged = self.dispatch(Pass::Step, k, Readback::Slots, Io::default())?;
        let (slots, _, _) = self.unpack(staged, Readback::Slots);
        Ok(rollout_from(&slots))
    }

    fn trace(&mut self) -> Result<Vec<f32>> {
        if self.trace_bytes == 0 {
            return Ok(Vec::new());
        }
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(&self.trace, 0, &self.trace_staging, 0, self.trace_bytes);
        self.ctx.queue.submit([enc.finish()]);
        let staged = buffers::read_staging(&self.ctx, &[(&self.trace_staging, self.trace_bytes)])?;
        Ok(bytemuck::pod_collect_to_vec(&staged[0]))
    }

    fn measurements(&mut self) -> Result<Vec<f32>> {
        let (md, ms) = (self.spec.measure_dim(), self.opts.measure_steps);
        if ms == 0 {
            return Ok(Vec::new());
        }
        // Each chunk holds [t, n_chunk, M]; interleave them into [t, N, M].
        let row = 4 * ms * md;
        let raw: Vec<f32> = bytemuck::pod_collect_to_vec(&self.read_per_env(|c| &c.measure, row)?);
        let mut out = vec![0.0; self.n * ms * md];
        for c in &self.chunks {
            let part = &raw[c.offset * ms * md..(c.offset + c.n) * ms * md];
            for t in 0..ms {
                let src = &part[t * c.n * md..(t + 1) * c.n * md];
                let at = (t * self.n + c.offset) * md;
                out[at..at + c.n * md].copy_from_slice(src);
            }
        }
        Ok(out)
    }

    fn xi(&mut self) -> Result<Vec<f32>> {
        let (p, w) = (self.spec.num_params(), xi_dim(&self.spec));
        let raw: Vec<f32> = bytemuck::pod_collect_to_vec(&self.read_per_env(|c| &c.xi, 4 * w)?);
        Ok(raw.chunks(w).flat_map(|r| r[..p].to_vec()).collect())
    }

    fn set_xi(&mut self, envs: &[usize], rows: &[f32]) -> Result<()> {
        check_xi(&self.spec, self.n, envs, rows)?;
        let (p, w) = (self.spec.num_params(), xi_dim(&self.spec));
        if p == 0 || envs.is_empty() {
            return Ok(());
        }
        // Consecutive envs of one chunk go in one write.
        let mut order: Vec<usize> = (0..envs.len()).collect();
        order.sort_by_key(|&r| envs[r]);
        order.dedup_by(|b, a| {
            // Keep the later of two writes to the same env.
            if envs[*a] == envs[*b] {
                *a = (*a).max(*b);
                true
            } else {
                false
            }
        });
        let mut at = 0;
        while at < order.len() {
            let first = envs[order[at]];
            let c = self
                .chunks
                .iter()
                .find(|c| first >= c.offset && first < c.offset + c.n)
                .expect("env index checked against N");
            let mut data = Vec::new();
            let mut next = first;
            while at < order.len() && envs[order[at]] == next && next < c.offset + c.n {
                let r = order[at];
                data.extend_from_slice(&rows[r * p..(r + 1) * p]);
                data.resize(data.len() + (w - p), 0.0);
                at += 1;
                next += 1;
            }
            let offset = ((first - c.offset) * w * 4) as u64;
            self.ctx
                .queue
                .write_buffer(&c.xi, offset, bytemuck::cast_slice(&data));
        }
        self.dispatch(Pass::Params, 0, Readback::Nothing, Io::default())?;
        Ok(())
    }

    fn param_set(&self) -> &ParamSet {
        &self.set
    }

    fn set_param_set(&mut self, set: ParamSet) -> Result<()> {
        check_param_set(&self.spec, &set)?;
        let packed = set.to_gpu();
        let bytes = Self::check_table_bytes(&self.ctx, packed.table.len())?;
        if bytes > self.table.size() {
            let device = &self.ctx.device;
            let table = buffers::allocate(&self.ctx, self.n, bytes, || {
                buffers::storage(device, "param table", bytes)
            })?;
            self.binds = bind_groups(device, &self.bgl, &self.chunks, &self.trace, &table);
            self.table = table;
        }
        if !packed.table.is_empty() {
            self.ctx
                .queue
                .write_buffer(&self.table, 0, bytemuck::cast_slice(&packed.table));
        }
        apply_param_set(&mut self.base, &set, &packed);
        self.set = set;
        Ok(())
    }

    fn nan_actions(&mut self) -> Result<u64> {
        Ok(self.nan_actions)
    }

    fn snapshot(&mut self) -> Result<Vec<u8>> {
        let xi = self.xi()?;
        let snap = Snapshot::<E::State, E::Params> {
            env: self.spec.name,
            seed: self.base.seed_lo as u64 | ((self.base.seed_hi as u64) << 32),
            nan_actions: self.nan_actions,
            states: self.states()?,
            params: bytemuck::pod_collect_to_vec(
                &self.read_per_env(|c| &c.params, size_of::<E::Params>())?,
            ),
            slots: bytemuck::pod_collect_to_vec(
                &self.read_per_env(|c| &c.slots, size_of::<Slot>())?,
            ),
            xi,
            xi_dim: self.spec.num_params(),
        };
        Ok(snap.to_bytes())
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let (p, w) = (self.spec.num_params(), xi_dim(&self.spec));
        let snap = Snapshot::<E::State, E::Params>::from_bytes(bytes, self.spec.name, self.n, p)?;
        self.base.seed_lo = snap.seed as u32;
        self.base.seed_hi = (snap.seed >> 32) as u32;
        self.nan_actions = snap.nan_actions;
        let q = &self.ctx.queue;
        for c in &self.chunks {
            let r = c.offset..c.offset + c.n;
            q.write_buffer(&c.states, 0, bytemuck::cast_slice(&snap.states[r.clone()]));
            q.write_buffer(&c.params, 0, bytemuck::cast_slice(&snap.params[r.clone()]));
            q.write_buffer(&c.slots, 0, bytemuck::cast_slice(&snap.slots[r.clone()]));
            let mut xi = vec![0.0f32; c.n * w];
            for (dst, src) in xi
                .chunks_mut(w)
                .zip(snap.xi[r.start * p..r.end * p].chunks(p.max(1)))
            {
                dst[..p].copy_from_slice(&src[..p]);
            }
            q.write_buffer(&c.xi, 0, bytemuck::cast_slice(&xi));
        }
        // Queued writes land before the next submission, i.e. before the next step.
        Ok(())
    }

    fn device_io(&mut self) -> Option<&mut dyn DeviceIo> {
        Some(self)
    }
}

impl<E: EnvModel> DeviceIo for GpuRunner<E> {
    fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    fn reset_to(&mut self, seed: u64, obs: DeviceRows) -> Result<()> {
        obs.check("observation buffer", self.n, self.spec.obs_dim())?;
        self.prepare_reset(seed);
        let io = Io {
            obs: Some(obs),
            ..Io::default()
        };
        self.dispatch(Pass::Reset, 0, Readback::Nothing, io)?;
        Ok(())
    }

    fn step_from(
        &mut self,
        actions: DeviceRows,
        obs: DeviceRows,
        final_obs: DeviceRows,
    ) -> Result<StepBatch> {
        let (n, od) = (self.n, self.spec.obs_dim());
        actions.check("action buffer", n, self.spec.action_dim())?;
        obs.check("observation buffer", n, od)?;
        final_obs.check("final-observation buffer", n, od)?;
        let io = Io {
            actions: Some(actions),
            obs: Some(obs),
            final_obs: Some(final_obs),
        };
        let staged = self.dispatch(Pass::Step, 1, Readback::Slots, io)?;
        let (slots, _, _) = self.unpack(staged, Readback::Slots);
        Ok(batch_from(Vec::new(), Vec::new(), &slots))
    }

    fn fused_filter(&self) -> Option<&FusedFilter> {
        self.opts.filter.as_ref()
    }

    fn fused_chunks(&self) -> Vec<FusedChunk> {
        self.chunks
            .iter()
            .filter_map(|c| {
                c.filter.as_ref().map(|b| FusedChunk {
                    flags: b[2].clone(),
                    first_env: c.offset,
                    n: c.n,
                })
            })
            .collect()
    }

    fn apply_fused_resets(&mut self) -> Result<()> {
        if self.opts.filter.is_none() {
            return Err(Error::config("filter", "this batch fuses no filter"));
        }
        self.dispatch(Pass::FilterReset, 0, Readback::Nothing, Io::default())?;
        Ok(())
    }

    fn fused_estimates(&mut self) -> Result<Vec<f32>> {
        self.read_fused(1, |f| 4 * f.est_floats)
    }

    fn fused_state(&mut self) -> Result<Vec<f32>> {
        self.read_fused(0, |f| f.state_bytes as usize)
    }

    fn measure_chunks(&self) -> Vec<MeasureChunk<'_>> {
        if self.opts.measure_steps == 0 {
            return Vec::new();
        }
        self.chunks
            .iter()
            .map(|c| MeasureChunk {
                buffer: &c.measure,
                first_env: c.offset,
                n: c.n,
            })
            .collect()
    }
}
