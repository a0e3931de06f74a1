//! The assist UKF's kernel (`shaders/sysid/assist/ukf/kernel.wgsl`) on a batch's own device: per chunk
//! of the batch, the lanes' state, their step counts, the estimates `[env][10]` (mean, std)
//! and a bind group on the chunk's measurement buffer, so an update reads what the step
//! wrote and nothing crosses to the host until [`AssistKernel::read_estimates`]. One thread
//! per env. The filter's constants are compiled in as WGSL `const`s; the human arm is the
//! env's own `envs/assist/arm.wgsl`, and the model both assist filters run on
//! `sysid/assist/model.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::engine::device_io::DeviceIo;
use crate::engine::fused::FusedFilter;
use crate::envs::assist::model::{Consts, MEASURE_DIM};
use crate::envs::assist::ARM;
use crate::error::Result;
use crate::gpu::shader::{self, wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::gpu::wgsl::f32_consts;
use crate::sysid::assist::model::{self, x5_const};
use crate::sysid::assist::ukf::row::{self, Coefficients, LANE_FLOATS};
use crate::sysid::assist::ukf::AssistUkf;
use crate::sysid::chunks::{Chunks, PerEnv};
use crate::sysid::Estimator;

pub const KERNEL: Wgsl = wgsl!("sysid/assist/ukf/kernel.wgsl");
/// The UKF's row and lanes, shared by its own kernel and the fused one.
pub const ROW: Wgsl = wgsl!("sysid/assist/ukf/row.wgsl");
/// The hooks of the UKF fused into the env's step kernel.
pub const FUSED: Wgsl = wgsl!("sysid/assist/ukf/fused.wgsl");

/// The shader's X5 and Y6 are arrays in the twins, so its `y6_*` are the model's generic
/// array functions at 6; its named sigma points and moments are arrays filled in loops.
pub(crate) const ROW_TWINS: Twins = twins!(ROW;
    "y6_axpy" => model::axpy::<6>,
    "y6_div" => model::div::<6>,
    "y6_mask" => within(model::chol::<6>),
    "p5_sub" => within(row::downdate),
    "p5_sym" => row::p5_sym,
    "chol6" => model::chol::<6>,
    "cho_solve6" => row::cho_solve6,
    "sigma_points" => row::sigma_points,
    "accumulate" => within(row::pose_update),
    "k_pxy" => within(row::pose_update),
    "pose_update" => row::pose_update,
    "limit_update" => row::limit_update,
    "target_update" => row::target_update,
    "diffuse" => within(row::ukf_row),
    "ukf_row" => row::ukf_row,
    "load_x5" => none("the lane read from the state buffer; the host keeps every Lane as a value"),
    "store_x5" => within(row::Lane::floats),
    "lane_load" => none("the lane read from the state buffer; the host keeps every Lane as a value"),
    "lane_store" => row::Lane::floats,
    "ukf_prior" => row::Lane::prior,
);

pub(crate) const KERNEL_TWINS: Twins = twins!(KERNEL;
    "load_lane" => none("the lane and its step count read from the buffers; the host keeps every Lane as a value"),
    "store_lane" => within(row::Lane::floats),
    "ukf_main" => <AssistUkf as Estimator>::update,
    "ukf_reset" => <AssistUkf as Estimator>::reset,
);

pub(crate) const FUSED_TWINS: Twins = twins!(FUSED;
    "filter_load" => none("the fused lanes stay on the device; on a CPU batch AssistUkf keeps its Lanes on the host"),
    "filter_prior" => row::Lane::prior,
    "row3" => within(model::read_row),
    "filter_row" => within(<AssistUkf as Estimator>::update),
    "filter_end" => within(<AssistUkf as Estimator>::estimate),
);

/// The layout of `Args` against the shader's `FilterArgs`.
pub(crate) fn args_layout() -> Layout {
    layout!(
        KERNEL,
        "FilterArgs" = Args {
            n,
            rows,
            stride,
            _pad
        }
    )
}

/// Mirrors `FilterArgs` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Args {
    n: u32,
    rows: u32,
    stride: u32,
    _pad: u32,
}

impl Coefficients {
    /// The WGSL `const`s the shader (and sysid/assist/model.wgsl) expects in front of it.
    pub fn wgsl(&self) -> String {
        let mut out = self.model.wgsl();
        out.push_str(&f32_consts(&[
            ("UKF_C", self.c),
            ("UKF_WM0", self.wm0),
            ("UKF_WC0", self.wc0),
            ("UKF_WI", self.wi),
        ]));
        for (name, v) in [
            ("WALK2", &self.walk2),
            ("PRIOR_M", &self.prior_mean),
            ("PRIOR_V", &self.prior_var),
        ] {
            out.push_str(&x5_const(name, v));
        }
        out
    }
}

/// The kernel's full source: the env's constants, engine/common.wgsl, the arm, the filters'
/// model, the UKF.
pub fn source(consts: &Consts, k: &Coefficients) -> String {
    format!(
        "{}\n{}\n{}\n{}\n{}\n{}\n{}\n{}",
        consts.wgsl(),
        k.wgsl(),
        shader::COMMON.text,
        ARM.text,
        model::WGSL.text,
        ROW.text,
        model::ROWS.text,
        KERNEL.text
    )
}

/// The name of the fused assist UKF (how its estimator recognises the batch's filter).
pub const FUSED_ASSIST_UKF: &str = "the assist UKF";

/// The UKF of coefficients `k` as a filter fused into the assist env's step kernel
/// (`shaders/sysid/assist/ukf/fused.wgsl`): per env a lane and its step count, and the estimates
/// `[10]` (mean 5, std 5) of the separate kernel's layout. The env's constants and human
/// arm are the step kernel's own.
pub fn fused_ukf(k: &Coefficients) -> FusedFilter {
    FusedFilter {
        name: FUSED_ASSIST_UKF.into(),
        env: "assist",
        consts: k.wgsl(),
        wgsl: vec![model::WGSL, ROW, FUSED],
        state_bytes: (LANE_FLOATS as u64 + 1) * 4,
        est_floats: EST_FLOATS,
    }
}

/// The assist UKF over every chunk of a batch, on its device.
pub struct AssistKernel {
    chunks: Chunks,
    update: wgpu::ComputePipeline,
    reset: wgpu::ComputePipeline,
}

/// The chunks' buffers, bindings 2.. of the shader.
const STATE: usize = 0;
const EST: usize = 1;
const FLAGS: usize = 2;
const EST_FLOATS: usize = 10;

impl AssistKernel {
    /// Every lane at the prior.
    pub fn new(io: &mut dyn DeviceIo, consts: &Consts, k: &Coefficients) -> Result<Self> {
        let chunks = Chunks::new(
            io,
            "the assist UKF",
            MEASURE_DIM,
            size_of::<Args>() as u64,
            &[
                PerEnv("assist filter state", LANE_FLOATS as u64 * 4),
                PerEnv("assist filter estimate", EST_FLOATS as u64 * 4),
                PerEnv("assist filter reset flags", 4),
                PerEnv("assist filter steps", 4),
            ],
        )?;
        let module = shader::load(&io.context().device, "sysid_assist", &source(consts, k))?;
        let mut kernel = Self {
            update: chunks.pipeline(&module, "ukf_main"),
            reset: chunks.pipeline(&module, "ukf_reset"),
            chunks,
        };
        let all: Vec<usize> = (0..kernel.chunks.num_envs()).collect();
        kernel.reset(&all)?;
        Ok(kernel)
    }

    fn run(&self, pipe: &wgpu::ComputePipeline, rows: usize) -> Result<()> {
        self.chunks.run(pipe, 1, |c, stride| {
            bytemuck::bytes_of(&Args {
                n: c.n as u32,
                rows: rows as u32,
                stride,
                _pad: 0,
            })
            .to_vec()
        })
    }

    /// Puts the lanes of `envs` (checked by the caller) back to the prior, on the device.
    pub fn reset(&mut self, envs: &[usize]) -> Result<()> {
        self.chunks
            .reset_with(envs, FLAGS, 1, || self.run(&self.reset, 0))
    }

    /// Consumes `rows` measurement rows of the batch's last dispatch.
    pub fn update(&mut self, rows: usize) -> Result<()> {
        self.chunks
            .update_with(rows, || self.run(&self.update, rows))
    }

    /// Per env: mean 5, std 5.
    pub fn read_estimates(&self) -> Result<Vec<f32>> {
        self.chunks.read(EST, EST_FLOATS)
    }

    /// Per env the lane's [`LANE_FLOATS`] (for parity tests).
    pub fn read_state(&self) -> Result<Vec<f32>> {
        self.chunks.read(STATE, LANE_FLOATS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::assist::{Assist, AssistConfig};
    use crate::sysid::assist::model::AssistNoise;
    use crate::sysid::assist::ukf::AssistUkfConfig;

    #[test]
    fn the_kernel_composes_and_validates() {
        let consts = Assist::new(AssistConfig::default()).unwrap().consts;
        let k = AssistUkfConfig::default().coefficients(consts.dt, &AssistNoise::default());
        shader::validate("sysid_assist", &source(&consts, &k)).unwrap_or_else(|e| panic!("{e}"));
        // λ = 0 with the defaults: no negative weight.
        assert_eq!((k.wm0, k.wc0, k.wi), (0.0, 2.0, 0.1));
    }
}
