//! The engine's side of the twin checks (`gpu::twins`): the twin tables of its shader files
//! (`engine/common.wgsl`, `engine/runner.wgsl`, the fused-filter hooks) and of the device
//! noise kernel, the layouts of the buffer structs the runner owns, and how a step kernel
//! is composed for the checks, which each env's [`Env::twin_set`](crate::envs::Env::twin_set)
//! uses for its own kernel.

use crate::engine::rng::RngKey;
use crate::engine::spec::{EnvModel, TraceSink, VecEnv};
use crate::engine::{CpuRunner, FusedFilter};
use crate::error::Result;
use crate::gpu::shader::{self, COMMON, RUNNER};
use crate::gpu::twins::{twins, Kernel, TwinSet, Twins};
use crate::gpu::wgsl::{runner_consts, RunnerConsts};

/// The twins of `engine/common.wgsl`: the RNG (bit for bit), the distributions and the
/// numeric helpers (op for op).
pub(crate) const COMMON_TWINS: Twins = twins!(COMMON;
    "mix32" => crate::engine::rng::mix32,
    "rng_u32" => RngKey::u32,
    "rng_uniform" => RngKey::uniform,
    "rng_index" => RngKey::index,
    "rng_normal" => RngKey::normal,
    "dist_sample" => crate::randomize::Dist::sample,
    "is_finite" => f32::is_finite,
    "copysign" => f32::copysign,
    "poly_atan2" => crate::engine::lanes::atan2::<f32>,
    "poly_asin" => crate::engine::lanes::asin::<f32>,
);

/// The twins of `engine/runner.wgsl`: the CPU runner, for any env (a dispatch's env is any
/// [`EnvModel`]).
pub(crate) const RUNNER_TWINS: Twins = twins!(RUNNER;
    "env_key" => RngKey::new,
    "trace_enabled" => TraceSink::enabled,
    "trace_put" => TraceSink::push,
    "measure_enabled" => TraceSink::measuring,
    "measure_put" => TraceSink::measure,
    "measure_put3" => within(TraceSink::measure),
    "measure_put4" => within(TraceSink::measure),
    "measure_end" => none("a fused filter's hook; on a CPU batch the filter's twin runs on the recorded rows after the dispatch"),
    "params_key" => generic<E: EnvModel>(CpuRunner::<E>::params_key),
    "load_params" => generic<E: EnvModel>(CpuRunner::<E>::load_params),
    "write_obs" => generic<E: EnvModel>(CpuRunner::<E>::observe_all),
    "write_final_obs" => within(generic<E: EnvModel>(CpuRunner::<E>::record)),
    "reset_main" => generic<E: EnvModel>(<CpuRunner<E> as VecEnv>::reset),
    "load_action" => crate::engine::cpu_runner::load_action,
    "step_main" => generic<E: EnvModel>(CpuRunner::<E>::agent_steps),
    "params_main" => generic<E: EnvModel>(<CpuRunner<E> as VecEnv>::set_xi),
);

/// What the engine states for the twin checks: its shader files' tables (and the noise
/// kernel's), the runner's and the distributions' buffer layouts, and the noise kernel.
pub fn twin_set() -> TwinSet {
    TwinSet {
        tables: vec![
            &COMMON_TWINS,
            &RUNNER_TWINS,
            &crate::engine::fused::NONE_TWINS,
            &crate::engine::fused::FLAGS_TWINS,
            &crate::gpu::noise::TWINS,
        ],
        layouts: vec![
            crate::engine::gpu_runner::engine_layout(),
            crate::engine::spec::slot_layout(),
            crate::randomize::dist_layout(),
            crate::gpu::noise::args_layout(),
        ],
        unmirrored: Vec::new(),
        kernels: vec![Kernel {
            name: "noise".into(),
            source: crate::gpu::noise::source(),
        }],
    }
}

/// The step kernel of `model` (with `filter` fused) as the runner composes it, tracing and
/// measuring on so that every hook is in it.
pub fn check_kernel<E: EnvModel>(
    name: &str,
    model: &E,
    filter: Option<&FusedFilter>,
) -> Result<Kernel> {
    let spec = model.spec();
    let m = spec.measure_dim();
    let consts = format!(
        "{}\n{}",
        runner_consts(&RunnerConsts {
            action_dim: spec.action_dim(),
            obs_dim: spec.obs_dim(),
            num_params: spec.num_params(),
            tracing: true,
            measure_dim: m,
            measuring: m > 0,
            measure_sigma: vec![0.01; m],
        }),
        model.wgsl_consts()
    );
    Ok(Kernel {
        name: name.into(),
        source: shader::compose_from(None, model.wgsl(), &consts, filter)?,
    })
}
