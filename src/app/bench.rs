//! `paramix bench`: env-steps/s of the wgpu runner and the CPU twin on the same machine,
//! with a fixed controller held over K control steps per dispatch.

use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use serde::Serialize;

use crate::app::cli::{backends, progress, BackendArg};
use crate::app::identify::{identification, identifying_envs};
use crate::engine::{Backend, RunnerOptions, VecEnv};
use crate::envs::octorotor::{Decision, OctoConfig};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::sysid::Estimator;

/// Env-steps/s of the wgpu runner and the CPU twin (one JSON line per backend).
// Negative numbers are values (refused by the option's own check), not flags.
#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct BenchArgs {
    #[arg(long, default_value = "octorotor")]
    env: String,
    /// Number of parallel envs.
    #[arg(long, default_value_t = 16384)]
    envs: usize,
    /// Env steps per env in total.
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    /// Env steps per dispatch (K).
    #[arg(long, default_value_t = 100)]
    steps_per_dispatch: u32,
    #[arg(long, value_enum, default_value = "all")]
    backend: BackendArg,
    /// Octorotor rigid-body sub-steps per 10 ms control period.
    #[arg(long, default_value_t = OctoConfig::default().substeps)]
    substeps: u32,
    /// Record the env's measurement signals at every step (prices the sensors).
    #[arg(long)]
    measure: bool,
    /// Identify beside the env: none, or ukf-fused (octorotor and assist: the UKF fused
    /// into the step kernel on wgpu, its twin on recorded rows on the CPU).
    #[arg(long, default_value = "none")]
    filter: String,
    /// Octorotor motor steps per rigid-body sub-step.
    #[arg(long, default_value_t = OctoConfig::default().motor_substeps)]
    motor_substeps: u32,
    /// JSON lines only (no table).
    #[arg(long)]
    json: bool,
}

impl BenchArgs {
    pub fn run(self, adapter: &str) -> anyhow::Result<ExitCode> {
        let spec = BenchSpec {
            filter: self.filter.parse()?,
            env: self.env.parse::<EnvName>()?,
            motor_substeps: self.motor_substeps,
            envs: self.envs,
            steps: self.steps,
            steps_per_dispatch: self.steps_per_dispatch,
            substeps: self.substeps,
            measure: self.measure,
        };
        for b in backends(self.backend, adapter)? {
            let bar = progress(self.steps, &b.name());
            let r = run(&spec, &b, &|k| bar.inc(k))?;
            bar.finish_and_clear();
            if self.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{:>10} {:<28} N={:<8} K={:<4} {:>8.2} M env-steps/s",
                    r.backend,
                    r.adapter,
                    r.envs,
                    r.steps_per_dispatch,
                    r.env_steps_per_s / 1e6
                );
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// What identifies the system parameters beside the env while it is benched.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BenchFilter {
    /// The env alone.
    #[default]
    None,
    /// The env's UKF with its default settings: on wgpu fused into the step kernel (no
    /// rows recorded or read back); on the CPU its twin, updated on the rows recorded at
    /// every step of a dispatch (the same work on the CPU reference). Octorotor and assist;
    /// the assist env then runs in co-optimisation mode with the scripted controller and
    /// the general impairment, as its identification does.
    UkfFused,
}

impl std::str::FromStr for BenchFilter {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Self::None),
            "ukf-fused" => Ok(Self::UkfFused),
            _ => Err(Error::config(
                "--filter",
                format!("`{s}` is not one of none, ukf-fused"),
            )),
        }
    }
}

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
    /// A filter running beside the env.
    pub filter: BenchFilter,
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
    pub filter: BenchFilter,
    pub seconds: f64,
    pub env_steps_per_s: f64,
}

/// A batch of `spec.env` whose agent step is one env step, ready to bench, with the
/// filter `spec.filter` asks for.
pub fn bench_env(
    spec: &BenchSpec,
    backend: &Backend,
) -> Result<(Box<dyn VecEnv>, Option<Box<dyn Estimator>>)> {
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
    let k = spec.steps_per_dispatch as usize;
    let opts = RunnerOptions {
        // Every inner step of a dispatch is recorded (one octorotor env step is one).
        measure_steps: if spec.measure { k } else { 0 },
        ..RunnerOptions::default()
    };
    if spec.filter == BenchFilter::None {
        return Ok((cfg.make(spec.envs, backend, opts)?, None));
    }
    if spec.measure {
        return Err(Error::config(
            "--measure",
            "prices recording alone; with --filter the filter's own rows are priced",
        ));
    }
    let unsupported = |_| {
        Error::config(
            "--filter",
            format!(
                "ukf-fused identifies {}, not {}",
                identifying_envs(),
                spec.env.as_str()
            ),
        )
    };
    let (env, filter) = identification(spec.env)
        .map_err(unsupported)?
        .bench_ukf(cfg, spec.envs, backend, opts, k)?;
    Ok((env, Some(filter)))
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
    let (mut env, mut filter) = bench_env(spec, backend)?;
    let actions = default_actions(env.as_ref());
    debug_assert_eq!(actions.len(), spec.envs * env.spec().action_dim());
    env.reset(1)?;
    let (k, dispatches) = dispatch_plan(spec.steps, spec.steps_per_dispatch);
    // The filter's update reads what the dispatch left (the fused estimates, or the
    // recorded rows the twin filters), so its wait and readback are timed with the step's.
    let mut step = |env: &mut Box<dyn VecEnv>, kk: u64| -> Result<()> {
        env.rollout(&actions, kk as u32)?;
        match filter.as_mut() {
            Some(f) => f.update(env.as_mut(), kk as usize),
            None => Ok(()),
        }
    };
    step(&mut env, k)?;
    let start = Instant::now();
    let mut done = 0u64;
    for _ in 0..dispatches {
        let kk = k.min(spec.steps - done);
        step(&mut env, kk)?;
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
        filter: spec.filter,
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
