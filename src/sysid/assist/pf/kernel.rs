//! The assist particle filter's kernel (`shaders/sysid/assist/pf/kernel.wgsl`) on a batch's own
//! device: per chunk of the batch, two copies of every env's cloud `[slot][P][5][env]`
//! (resampling reads one and writes the other), its log weights and likelihoods
//! `[P][2][env]`, the lanes' pose, bound and clocks, the estimates `[env][10]` (mean, std)
//! and a bind group on the chunk's measurement buffer, so an update reads what the step
//! wrote and nothing crosses to the host until [`AssistPfKernel::read_estimates`]. One
//! thread per env; the particles' fields are laid out env-fastest, so the threads of a
//! GPU's warp read neighbouring words. The filter's constants are compiled in as WGSL
//! `const`s; the human arm is the env's own `envs/assist/arm.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::engine::device_io::DeviceIo;
use crate::envs::assist::model::{Consts, MEASURE_DIM};
use crate::envs::assist::ARM;
use crate::error::{Error, Result};
use crate::gpu::shader::{self, wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::sysid::assist::model;
use crate::sysid::assist::pf::row::{self, PfConsts};
use crate::sysid::chunks::{Chunks, PerEnv};
use crate::sysid::fmath;

pub const KERNEL: Wgsl = wgsl!("sysid/assist/pf/kernel.wgsl");

/// The kernel splits a row into dispatches (the walk, a stage each, the end) that the twin
/// runs in one call of `pf_row`, and keeps the clouds in buffers that the twin holds as a
/// `Cloud` per env.
pub(crate) const TWINS: Twins = twins!(KERNEL;
    "part_at" => none("buffer indexing: a Cloud holds its particles as values"),
    "load_part" => none("buffer indexing: a Cloud holds its particles as values"),
    "store_part" => none("buffer indexing: a Cloud holds its particles as values"),
    "lw_at" => none("buffer indexing: a Cloud holds its log weights as values"),
    "ll_at" => none("buffer indexing: a Cloud holds its log likelihoods as values"),
    "load_lane" => none("buffer indexing: a Cloud holds its pose, bound and clocks as values"),
    "store_lane" => none("buffer indexing: a Cloud holds its pose, bound and clocks as values"),
    "weight_of" => fmath::weight,
    "normals5" => row::normals5,
    "x5_add_scaled" => row::add_scaled,
    "x5_select" => within(row::factor),
    "walk_stream" => row::walk_stream,
    "resample_base" => row::resample_base,
    "filter_key" => within(row::pf_row),
    "stats" => row::Cloud::stats,
    "stats_finite" => row::Stats::finite,
    "ess" => row::Stats::ess,
    "normalise" => row::Cloud::normalise,
    "moments" => row::Cloud::moments,
    "factor" => row::factor,
    "resample" => row::Cloud::resample,
    "weigh" => row::Cloud::weigh,
    "temper_stage" => within(row::Cloud::temper),
    "read_command" => within(row::Cloud::commands),
    "commands" => row::Cloud::commands,
    "begin_row" => within(row::pf_row),
    "end_row" => within(row::pf_row),
    "write_est" => row::Cloud::estimate,
    "pf_begin" => within(row::pf_row),
    "pf_stage" => within(row::Cloud::temper),
    "pf_end" => within(row::pf_row),
    "pf_reset" => row::Cloud::prior,
);

/// The layout of `Args` against the shader's `FilterArgs`.
pub(crate) fn args_layout() -> Layout {
    layout!(KERNEL, "FilterArgs" = Args {
        n, row, stride, env_offset, seed_lo, seed_hi, _pad => ["_pad0", "_pad1"],
    })
}

/// Mirrors `FilterArgs` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Args {
    n: u32,
    row: u32,
    stride: u32,
    env_offset: u32,
    seed_lo: u32,
    seed_hi: u32,
    _pad: [u32; 2],
}

/// The kernel's full source: the env's constants, the filter's, engine/common.wgsl, the arm,
/// fmath, the filters' model, the PF.
pub fn source(consts: &Consts, k: &PfConsts) -> String {
    format!(
        "{}\n{}\n{}\n{}\n{}\n{}\n{}\n{}",
        consts.wgsl(),
        k.wgsl(),
        shader::COMMON.text,
        ARM.text,
        crate::sysid::fmath::WGSL.text,
        model::WGSL.text,
        model::ROWS.text,
        KERNEL.text
    )
}

/// The chunks' buffers, bindings 2.. of the shader: the particles, their weights, the
/// poses, the clocks, the estimates, the reset flags.
const EST: usize = 4;
const FLAGS: usize = 5;
const EST_FLOATS: usize = 10;
/// Bytes per particle of the cloud buffer: two copies of five f32.
const PART_BYTES: u64 = 2 * 5 * 4;

/// The assist particle filter over every chunk of a batch, on its device.
pub struct AssistPfKernel {
    chunks: Chunks,
    begin: wgpu::ComputePipeline,
    stage: wgpu::ComputePipeline,
    end: wgpu::ComputePipeline,
    reset: wgpu::ComputePipeline,
    max_stages: usize,
    seed: u64,
    env_offset: u32,
}

impl AssistPfKernel {
    /// Every cloud at the prior, its draws under `RngKey::new(seed, env_offset + env, …)`.
    /// Refuses more particles than one buffer of the adapter holds for the batch's largest
    /// chunk.
    pub fn new(
        io: &mut dyn DeviceIo,
        consts: &Consts,
        k: &PfConsts,
        seed: u64,
        env_offset: u32,
    ) -> Result<Self> {
        check_fits(io, k.particles, consts.substeps)?;
        let np = k.particles as u64;
        let chunks = Chunks::new(
            io,
            "the assist particle filter",
            MEASURE_DIM,
            size_of::<Args>() as u64,
            &[
                PerEnv("assist particles", PART_BYTES * np),
                PerEnv("assist particle weights", 2 * 4 * np),
                PerEnv("assist particle filter poses", 8 * 4),
                PerEnv("assist particle filter clocks", 4 * 4),
                PerEnv("assist particle filter estimate", EST_FLOATS as u64 * 4),
                PerEnv("assist particle filter reset flags", 4),
            ],
        )?;
        let module = shader::load(&io.context().device, "sysid_assist_pf", &source(consts, k))?;
        let mut kernel = Self {
            begin: chunks.pipeline(&module, "pf_begin"),
            stage: chunks.pipeline(&module, "pf_stage"),
            end: chunks.pipeline(&module, "pf_end"),
            reset: chunks.pipeline(&module, "pf_reset"),
            max_stages: k.max_stages as usize,
            chunks,
            seed,
            env_offset,
        };
        let all: Vec<usize> = (0..kernel.chunks.num_envs()).collect();
        kernel.reset(&all)?;
        Ok(kernel)
    }

    /// `pipes` in one submission over every chunk, on measurement row `row`.
    fn run(&self, pipes: &[&wgpu::ComputePipeline], row: usize) -> Result<()> {
        self.chunks.run_passes(pipes, 1, |c, stride| {
            bytemuck::bytes_of(&Args {
                n: c.n as u32,
                row: row as u32,
                stride,
                env_offset: self.env_offset + c.first_env as u32,
                seed_lo: self.seed as u32,
                seed_hi: (self.seed >> 32) as u32,
                _pad: [0; 2],
            })
            .to_vec()
        })
    }

    /// Puts the clouds of `envs` (checked by the caller) back to the prior, on the device.
    pub fn reset(&mut self, envs: &[usize]) -> Result<()> {
        self.chunks
            .reset_with(envs, FLAGS, 1, || self.run(&[&self.reset], 0))
    }

    /// Consumes `rows` measurement rows of the batch's last dispatch: per row one
    /// submission of the walk, `max_stages` tempering stages and the row's end (see the
    /// shader on why a stage is a dispatch of its own).
    pub fn update(&mut self, rows: usize) -> Result<()> {
        let mut pipes = vec![&self.begin];
        pipes.extend(std::iter::repeat_n(&self.stage, self.max_stages));
        pipes.push(&self.end);
        self.chunks
            .update_with(rows, || (0..rows).try_for_each(|t| self.run(&pipes, t)))
    }

    /// Per env: mean 5, std 5.
    pub fn read_estimates(&self) -> Result<Vec<f32>> {
        self.chunks.read(EST, EST_FLOATS)
    }
}

/// llvmpipe (gallivm) ends every loop of an invocation once all of its loops together have
/// run this many trips.
const SOFTWARE_LOOP_TRIPS: u64 = 65_535;

/// Loop trips of one `pf_stage` invocation with `particles` particles, the worst case
/// (every pass, the 30 bisections, a resampling whose every search advances): per particle
/// the likelihood (1 + the sub-steps), 2 + 30·2 + 2 sums, the normalisation, and 6 in the
/// resampling; a few more for the loops themselves.
fn stage_trips(particles: u32, substeps: u32) -> u64 {
    particles as u64 * (72 + substeps as u64) + 64
}

/// Refuses a cloud of `particles` that the device cannot hold, naming the count and the
/// most that fit: one storage binding of the adapter for the batch's largest chunk, and on
/// a software adapter the trips its loop limiter allows a stage.
fn check_fits(io: &mut dyn DeviceIo, particles: u32, substeps: u32) -> Result<()> {
    let ctx = io.context().clone();
    if ctx.summary.is_software() && stage_trips(particles, substeps) > SOFTWARE_LOOP_TRIPS {
        let most = (SOFTWARE_LOOP_TRIPS - 64) / (72 + substeps as u64);
        return Err(Error::config(
            "pf.particles",
            format!(
                "{particles} particles: a tempering stage runs about {} loop trips on {}, whose \
                 loop limiter stops an invocation after {SOFTWARE_LOOP_TRIPS}; at most {most} \
                 particles there (or the CPU backend)",
                stage_trips(particles, substeps),
                ctx.summary
            ),
        ));
    }
    let most_envs = io.measure_chunks().iter().map(|m| m.n).max().unwrap_or(0) as u64;
    let limit = ctx.max_binding_bytes();
    let need = PART_BYTES * particles as u64 * most_envs;
    if most_envs == 0 || need <= limit {
        return Ok(());
    }
    Err(Error::config(
        "pf.particles",
        format!(
            "{particles} particles: the clouds of a chunk of {most_envs} envs need {} MiB, more \
             than the {} MiB the adapter binds in one buffer; at most {} particles with chunks \
             of this size (or smaller chunks: max_chunk_envs)",
            need >> 20,
            limit >> 20,
            limit / (PART_BYTES * most_envs)
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::assist::{Assist, AssistConfig};
    use crate::sysid::assist::model::AssistNoise;
    use crate::sysid::assist::pf::AssistPfConfig;

    #[test]
    fn the_kernel_composes_and_validates() {
        let consts = Assist::new(AssistConfig::default()).unwrap().consts;
        let k = AssistPfConfig::default().consts(consts.dt, &AssistNoise::default());
        shader::validate("sysid_assist_pf", &source(&consts, &k)).unwrap_or_else(|e| panic!("{e}"));
    }
}
