//! A filter fused into the GPU runner's K-step loop ([`RunnerOptions::filter`]): an
//! estimator whose WGSL is compiled into the step kernel and consumes each measurement row
//! as the env records it, its state in registers for the whole dispatch. Nothing is written
//! to or read from a measurement buffer and no second kernel runs; the estimate is on the
//! device after every dispatch.
//!
//! The contract with `shaders/engine/runner.wgsl`: the filter's WGSL defines `const FILTERING`,
//! `filter_load(i)` (load env i's state), `filter_prior()` (the prior, at every env reset: a
//! new episode begins), `filter_row()` (one row, read from the runner's `measure_row` after
//! the env's `measure_end`) and `filter_end(i)` (store the state and the estimate), and binds
//! 13 its state and 14 its estimates. The runner composes `shaders/engine/fused_flags.wgsl` after
//! it, the same for every filter: binding 15 the reset flags (a u32 per env),
//! `filter_begin(i)` (the prior where env i's flag is set, else `filter_load(i)`) and the
//! entry point `filter_reset_main` (the prior for the flagged envs, without a step). Two exist:
//! the octorotor UKF (`shaders/sysid/octorotor/ukf_fused.wgsl`, [`crate::sysid::octorotor::ukf::Ukf::fused_filter`])
//! and the assist UKF (`shaders/sysid/assist/ukf/fused.wgsl`,
//! [`crate::sysid::assist::ukf::AssistUkf::fused_filter`]). Without a filter the runner is
//! composed with `shaders/engine/filter_none.wgsl`, whose hooks do nothing.
//!
//! [`RunnerOptions::filter`]: crate::engine::RunnerOptions::filter

use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{twins, Twins};

/// The no-op hooks composed when no filter is fused.
pub const NONE: Wgsl = wgsl!("engine/filter_none.wgsl");
/// The reset flags composed after every fused filter.
pub const FLAGS: Wgsl = wgsl!("engine/fused_flags.wgsl");

/// No filter, nothing to evaluate.
pub(crate) const NONE_TWINS: Twins = twins!(NONE;
    "filter_begin" => none("no filter is fused: the hook does nothing"),
    "filter_prior" => none("no filter is fused: the hook does nothing"),
    "filter_row" => none("no filter is fused: the hook does nothing"),
    "filter_end" => none("no filter is fused: the hook does nothing"),
);

/// The reset flags are the device side of an estimator's reset; on the host an estimator
/// resets its lanes directly.
pub(crate) const FLAGS_TWINS: Twins = twins!(FLAGS;
    "filter_begin" => none("a flag FusedLanes::reset set on the host: the prior, as a CPU estimator's reset of its lanes"),
    "filter_reset_main" => none("dispatched by DeviceIo::apply_fused_resets before an estimate is read; a CPU estimator resets its lanes directly"),
);

/// A filter to compile into the step kernel of a wgpu batch.
#[derive(Clone, Debug, PartialEq)]
pub struct FusedFilter {
    /// What it is, for errors and for an estimator to recognise its own filter (the same
    /// value it would build, constants included).
    pub name: String,
    /// The env it reads the measurement rows of.
    pub env: &'static str,
    /// WGSL `const`s its files need (coefficients, model constants).
    pub consts: String,
    /// Its WGSL files, in order.
    pub wgsl: Vec<Wgsl>,
    /// Bytes of filter state per env (binding 13).
    pub state_bytes: u64,
    /// f32 of estimate per env (binding 14).
    pub est_floats: usize,
}

impl FusedFilter {
    /// Device bytes per env: state, estimates and the reset flag.
    pub fn bytes_per_env(&self) -> u64 {
        self.state_bytes + 4 * self.est_floats as u64 + 4
    }
}
