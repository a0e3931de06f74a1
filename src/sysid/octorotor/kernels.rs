//! The identification kernels (`shaders/sysid/octorotor/kernels.wgsl`) on a batch's own device: per
//! chunk of the batch, the filter state, the estimates `[env][half][3][lane]` (mean, std,
//! flag) and a bind group on the chunk's measurement buffer, so an update reads what the
//! step wrote and nothing crosses to the host. One thread per (env, half): four rotors in
//! the lanes of a vec4.

use bytemuck::{Pod, Zeroable};

use crate::engine::device_io::DeviceIo;
use crate::engine::fused::FusedFilter;
use crate::engine::rng::streams;
use crate::envs::octorotor::model::N_ROTORS;
use crate::error::Result;
use crate::gpu::shader::{self, wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::gpu::wgsl::{f32_lit, u32_lit};
use crate::sysid::chunks::{Chunks, PerEnv};
use crate::sysid::octorotor::model::resistance_names;
use crate::sysid::octorotor::model::{MotorModel, SensorNoise};
use crate::sysid::octorotor::{pf, ukf};
use crate::sysid::{fmath, Estimate, Estimator};

/// The sigma-point weights and every constant one filter row needs.
#[derive(Clone, Copy, Debug)]
pub struct UkfParams {
    /// √(n + λ).
    pub c: f32,
    pub wm0: f32,
    pub wc0: f32,
    pub wi: f32,
    pub r_w: f32,
    pub r_i: f32,
    pub q_w2: f32,
    pub q_t2: f32,
    pub gate2: f32,
    pub jump_var: f32,
    pub use_current: bool,
}

pub const UKF_FIELDS: usize = 5;

/// Where the filters keep their lanes: `[env][half][field][lane]`, rotor = 4·half + lane.
pub(crate) fn lane_index(env: usize, rotor: usize, field: usize, fields: usize) -> usize {
    ((env * 2 + rotor / 4) * fields + field) * 4 + rotor % 4
}

/// The estimate of R1..R8 from per-lane estimates `[env][half][3][lane]` (mean, std, flag),
/// the layout both filters' kernels write.
pub(crate) fn lane_estimate(n: usize, est: &[f32]) -> Estimate {
    let mut mean = Vec::with_capacity(n * N_ROTORS);
    let mut std = Vec::with_capacity(n * N_ROTORS);
    for e in 0..n {
        for r in 0..N_ROTORS {
            mean.push(est[lane_index(e, r, 0, 3)]);
            std.push(est[lane_index(e, r, 1, 3)]);
        }
    }
    Estimate {
        names: resistance_names(),
        n,
        mean,
        std,
    }
}

/// Every constant one particle-filter row needs.
#[derive(Clone, Copy, Debug)]
pub struct PfParams {
    pub particles: u32,
    pub ess_min: f32,
    pub q_t2: f32,
    pub q_w: f32,
    pub p0_t: f32,
    pub r_w: f32,
    pub gate2: f32,
    pub jump_var: f32,
    /// Initial speed of every particle (the hover speed), rad/s.
    pub w0: f32,
    pub seed: u64,
    pub env_offset: u32,
}

pub const KERNELS: Wgsl = wgsl!("sysid/octorotor/kernels.wgsl");
/// The motor model and the UKF's row, shared by the separate kernels and the fused UKF.
pub const FILTER: Wgsl = wgsl!("sysid/octorotor/filter.wgsl");
/// The UKF's hooks in the runner's step kernel.
pub const UKF_FUSED: Wgsl = wgsl!("sysid/octorotor/ukf_fused.wgsl");

pub(crate) const FILTER_TWINS: Twins = twins!(FILTER;
    "finite4" => f32::is_finite,
    "clamp_theta" => within(ukf::ukf_row),
    "predict_w" => MotorModel::predict_w,
    "predict_w_e" => MotorModel::predict_w_e,
    "current_of" => MotorModel::current,
    "ukf_prior" => ukf::UkfConfig::prior,
    "ukf_mean" => within(<ukf::Ukf as Estimator>::estimate),
    "ukf_std" => within(<ukf::Ukf as Estimator>::estimate),
    "ukf_row" => ukf::ukf_row,
);

pub(crate) const KERNELS_TWINS: Twins = twins!(KERNELS;
    "meas4" => within(<ukf::Ukf as Estimator>::update),
    "ukf_write_est" => within(<ukf::Ukf as Estimator>::estimate),
    "ukf_main" => <ukf::Ukf as Estimator>::update,
    "ukf_reset" => <ukf::Ukf as Estimator>::reset,
    "pf_lane" => none("the offset of a lane's block in the state buffer; the host keeps the normaliser apart from the particles"),
    "pidx" => pf::particle_index,
    "pf_bases" => pf::stream_base,
    "normal_pair4" => fmath::normal_pair,
    "pf_weight" => fmath::weight,
    "pf_acc" => pf::Acc::new,
    "pf_push" => pf::Acc::push,
    "pf_finish" => pf::Acc::finish,
    "pf_resample" => pf::systematic_resample,
    "pf_lane_row" => pf::pf_row,
    "filter_key" => pf::Pf::key,
    "pf_main" => <pf::Pf as Estimator>::update,
    "pf_reset" => pf::pf_prior,
);

pub(crate) const UKF_FUSED_TWINS: Twins = twins!(UKF_FUSED;
    "filter_load" => none("the fused lanes stay on the device; the host twin keeps its lanes in Ukf's host store"),
    "filter_prior" => within(<ukf::Ukf as Estimator>::reset),
    "row4" => within(<ukf::Ukf as Estimator>::update),
    "filter_row" => within(<ukf::Ukf as Estimator>::update),
    "filter_end" => within(<ukf::Ukf as Estimator>::estimate),
);

/// How the host reads the fused UKF's state, `[env][half]` of the shader's `UkfLanes`:
/// field f of rotor r at [`lane_index`], the fields in the order of a lane's state
/// (m_ω, m_θ, P_ωω, P_ωθ, P_θθ; [`ukf::ukf_row`]), each a vec4 of the half's four rotors.
pub(crate) fn ukf_lanes_layout() -> Layout {
    let names: [&'static [&'static str]; UKF_FIELDS] =
        [&["mw"], &["mt"], &["pww"], &["pwt"], &["ptt"]];
    Layout {
        rust: "lane_index",
        wgsl: "UkfLanes",
        file: FILTER,
        // One half's block: the offset of the next half's first field.
        size: 4 * lane_index(0, 4, 0, UKF_FIELDS),
        fields: names
            .iter()
            .enumerate()
            .map(|(f, wgsl)| crate::gpu::twins::Field {
                rust: ["m_w", "m_theta", "p_ww", "p_wt", "p_tt"][f],
                offset: 4 * lane_index(0, 0, f, UKF_FIELDS),
                // Rotors 0..4 of the half, one f32 each.
                size: 4 * (lane_index(0, 3, f, UKF_FIELDS) + 1 - lane_index(0, 0, f, UKF_FIELDS)),
                wgsl,
            })
            .collect(),
    }
}

/// The layout of `FilterArgs` against the shader's.
pub(crate) fn args_layout() -> Layout {
    layout!(KERNELS, "FilterArgs" = FilterArgs {
        n, rows, env_offset, seed_lo, seed_hi, stride, _pad => ["_pad0", "_pad1"],
    })
}

/// The separate kernels' full source for the filter `kind` on `model`.
pub(crate) fn source(kind: &Kind, model: &MotorModel) -> String {
    let particles = match kind {
        Kind::Pf { params } => params.particles,
        Kind::Ukf { .. } => 1,
    };
    let consts = format!(
        "{}\nconst PF_P: u32 = {};\nconst STREAM_ESTIMATOR: u32 = {};\n{}",
        model.wgsl_consts(),
        u32_lit(particles),
        u32_lit(streams::ESTIMATOR),
        Coefficients::of(kind).wgsl()
    );
    format!(
        "{consts}\n{}\n{}\n{}\n{}\n{}",
        shader::COMMON.text,
        crate::envs::octorotor::MOTOR.text,
        FILTER.text,
        crate::sysid::fmath::WGSL.text,
        KERNELS.text
    )
}

/// The UKF's and the particle filter's kernels with default settings (for the checks of
/// [`crate::gpu::twins`]).
pub(crate) fn default_sources(
    config: &crate::envs::octorotor::OctoConfig,
    noise: SensorNoise,
) -> Result<Vec<crate::gpu::twins::Kernel>> {
    let model = MotorModel::new(config, noise.v)?;
    let w0 = model.gpu.hover_speed(model.gpu.mass);
    let ukf = ukf::UkfConfig::default();
    let kinds = [
        (
            "octorotor UKF",
            Kind::Ukf {
                params: ukf.params(&noise),
                prior: ukf.prior(w0),
            },
        ),
        (
            "octorotor particle filter",
            Kind::Pf {
                params: pf::PfConfig::default().params(&noise, w0, 0, 0),
            },
        ),
    ];
    Ok(kinds
        .iter()
        .map(|(name, kind)| crate::gpu::twins::Kernel {
            name: (*name).into(),
            source: source(kind, &model),
        })
        .collect())
}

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
                half_inv_rw: 0.5 / p.r_w,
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

/// The name of the fused octorotor UKF (how its estimator recognises the batch's filter).
pub const FUSED_UKF: &str = "the octorotor UKF";

/// The UKF of `params` and `prior` as a filter fused into the octorotor's step kernel
/// (`shaders/sysid/octorotor/ukf_fused.wgsl`): per env two [`UKF_FIELDS`]-vec4 states and the estimates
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
        name: FUSED_UKF.into(),
        env: "octorotor",
        consts,
        wgsl: vec![FILTER, UKF_FUSED],
        state_bytes: state_floats(&kind) as u64 * 4,
        est_floats: 2 * 3 * 4,
    }
}

/// One filter over every chunk of a batch (the buffers per chunk: [`Chunks`]).
pub struct FilterKernel {
    kind: Kind,
    update: wgpu::ComputePipeline,
    reset: wgpu::ComputePipeline,
    base: FilterArgs,
    chunks: Chunks,
}

/// f32 per env of the filter state.
fn state_floats(kind: &Kind) -> usize {
    match kind {
        Kind::Ukf { .. } => 2 * UKF_FIELDS * 4,
        Kind::Pf { params } => 2 * (3 * params.particles as usize + 1) * 4,
    }
}

/// Bindings 2–5 of the kernels (see `FilterArgs`): the state, the estimates, the reset
/// flags and the PF's row counters, in that order.
const STATE: usize = 0;
const EST: usize = 1;
const FLAGS: usize = 2;
/// f32 per env of the estimates `[half][3][lane]`.
const EST_FLOATS: usize = 2 * 3 * 4;

impl FilterKernel {
    pub fn new(
        io: &mut dyn DeviceIo,
        kind: Kind,
        model: &MotorModel,
        seed: u64,
        env_offset: u32,
    ) -> Result<Self> {
        let per_env = [
            PerEnv("filter state", state_floats(&kind) as u64 * 4),
            PerEnv("filter estimate", EST_FLOATS as u64 * 4),
            PerEnv("filter reset flags", 2 * 4),
            PerEnv("filter row counters", 2 * 4),
        ];
        let chunks = Chunks::new(
            io,
            "the octorotor filter",
            24,
            size_of::<FilterArgs>() as u64,
            &per_env,
        )?;
        let module = shader::load(&io.context().device, "sysid_octo", &source(&kind, model))?;
        let (update_entry, reset_entry) = match kind {
            Kind::Ukf { .. } => ("ukf_main", "ukf_reset"),
            Kind::Pf { .. } => ("pf_main", "pf_reset"),
        };
        let base = FilterArgs {
            env_offset,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            ..FilterArgs::default()
        };
        let mut k = Self {
            kind,
            update: chunks.pipeline(&module, update_entry),
            reset: chunks.pipeline(&module, reset_entry),
            base,
            chunks,
        };
        let all: Vec<usize> = (0..k.chunks.num_envs()).collect();
        k.reset(&all)?;
        Ok(k)
    }

    fn run(&self, pipe: &wgpu::ComputePipeline, rows: usize) -> Result<()> {
        self.chunks.run(pipe, 2, |c, stride| {
            let args = FilterArgs {
                n: c.n as u32,
                rows: rows as u32,
                env_offset: self.base.env_offset + c.first_env as u32,
                stride,
                ..self.base
            };
            bytemuck::bytes_of(&args).to_vec()
        })
    }

    /// Puts the lanes of `envs` back to the prior (on the device).
    pub fn reset(&mut self, envs: &[usize]) -> Result<()> {
        self.chunks
            .reset_with(envs, FLAGS, 2, || self.run(&self.reset, 0))
    }

    /// Consumes `rows` measurement rows of the batch's last dispatch.
    pub fn update(&mut self, rows: usize) -> Result<()> {
        self.chunks
            .update_with(rows, || self.run(&self.update, rows))
    }

    /// The raw filter state of every env, in env order.
    pub fn read_state(&self) -> Result<Vec<f32>> {
        self.chunks.read(STATE, state_floats(&self.kind))
    }

    /// The estimates `[env][half][3][lane]` (mean R/R0, std, flag) of every env.
    pub fn read_estimates(&self) -> Result<Vec<f32>> {
        self.chunks.read(EST, EST_FLOATS)
    }
}
