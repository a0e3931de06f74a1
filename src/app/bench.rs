//! `paramix bench`: env-steps/s of the wgpu runner and the CPU twin on the same machine,
//! with a fixed controller held over K control steps per dispatch.

use std::time::Instant;

use serde::Serialize;

use crate::env::octorotor::{Decision, OctoConfig};
use crate::env::{Backend, EnvConfig, EnvName, RunnerOptions, VecEnv};
use crate::error::{Error, Result};

/// One benchmark configuration.
#[derive(Clone, Debug)]
pub struct BenchSpec {
    pub env: EnvName,
    pub envs: usize,
    /// Env steps (control periods) per env, in total.
    pub steps: u64,
    /// Env steps per dispatch (K).
    pub steps_per_dispatch: u32,
    /// Octorotor rigid-body sub-steps per control period (the assist env keeps its 5).
    pub substeps: u32,
    /// Octorotor motor steps per rigid-body sub-step.
    pub motor_substeps: u32,
    /// Record the env's measurement signals at every inner step (to price them).
    pub measure: bool,
}

/// One JSON line of `paramix bench`.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub env: &'static str,
    pub backend: String,
    pub adapter: String,
    pub envs: usize,
    pub steps: u64,
    /// Env steps per dispatch (K) as used: at most `steps`.
    pub steps_per_dispatch: u32,
    pub measure: bool,
    pub seconds: f64,
    pub env_steps_per_s: f64,
}

/// A batch of `spec.env` whose agent step is one env step, ready to bench.
pub fn bench_env(spec: &BenchSpec, backend: &Backend) -> Result<Box<dyn VecEnv>> {
    // Other envs keep their defaults: one assist step is one 0.1 s step with its 5 sub-steps;
    // the default (zero) action is held, so the robot holds its pose (every path of the
    // shader runs anyway on a software adapter, which executes both sides of each branch).
    let mut cfg = EnvConfig::default_for(spec.env);
    // One octorotor env step is one control period.
    if let EnvConfig::Octorotor(c) = &mut cfg {
        *c = OctoConfig {
            decision: Decision::Every(1),
            substeps: spec.substeps,
            motor_substeps: spec.motor_substeps,
            ..OctoConfig::default()
        };
    }
    let opts = RunnerOptions {
        // Every inner step of a dispatch is recorded (one octorotor env step is one).
        measure_steps: if spec.measure {
            spec.steps_per_dispatch as usize
        } else {
            0
        },
        ..RunnerOptions::default()
    };
    cfg.make(spec.envs, backend, opts)
}

/// Held actions for the bench: the env's default action in every env.
fn default_actions(env: &dyn VecEnv) -> Vec<f32> {
    let d = &env.spec().action_default;
    d.repeat(env.num_envs())
}

/// K as used (never more than the steps asked for; `--steps` may exceed u32) and the
/// number of dispatches, for `steps` ≥ 1 and `k` ≥ 1.
pub fn dispatch_plan(steps: u64, k: u32) -> (u64, u64) {
    let k = (k as u64).min(steps);
    (k, steps.div_ceil(k))
}

/// Runs `spec` on `backend`, timing the dispatches, waits and readbacks (after one warm-up
/// dispatch that also compiles the pipeline).
pub fn run(spec: &BenchSpec, backend: &Backend, on_dispatch: &dyn Fn(u64)) -> Result<BenchResult> {
    for (field, v) in [
        ("--steps", spec.steps),
        ("--steps-per-dispatch", spec.steps_per_dispatch as u64),
    ] {
        if v == 0 {
            return Err(Error::config(field, "must be ≥ 1"));
        }
    }
    let mut env = bench_env(spec, backend)?;
    let actions = default_actions(env.as_ref());
    debug_assert_eq!(actions.len(), spec.envs * env.spec().action_dim());
    env.reset(1)?;
    let (k, dispatches) = dispatch_plan(spec.steps, spec.steps_per_dispatch);
    env.rollout(&actions, k as u32)?;
    let start = Instant::now();
    let mut done = 0u64;
    for _ in 0..dispatches {
        let kk = k.min(spec.steps - done);
        env.rollout(&actions, kk as u32)?;
        done += kk;
        on_dispatch(kk);
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(BenchResult {
        env: spec.env.as_str(),
        backend: match backend {
            Backend::Wgpu(_) => "wgpu".into(),
            _ => "cpu".into(),
        },
        adapter: env.backend_name(),
        envs: spec.envs,
        steps: spec.steps,
        steps_per_dispatch: k as u32,
        measure: spec.measure,
        seconds,
        env_steps_per_s: (spec.envs as u64 * spec.steps) as f64 / seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::dispatch_plan;

    #[test]
    fn a_step_count_beyond_u32_keeps_the_asked_k() {
        // Issue 13: 2³² steps truncated to K = 0 ("K must be ≥ 1").
        assert_eq!(dispatch_plan(4_294_967_296, 100), (100, 42_949_673));
        assert_eq!(dispatch_plan(7, 100), (7, 1));
        assert_eq!(dispatch_plan(250, 100), (100, 3));
    }
}
