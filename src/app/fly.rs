//! `paramix fly`: flies one or many octorotor envs with fixed gains for one episode and
//! returns each env's trajectory and summary.

use std::path::Path;

use serde::Serialize;

use crate::env::octorotor::{Decision, OctoConfig, Octorotor, NOMINAL_GAINS, TRACE_DIM};
use crate::env::{make_vec_env, Backend, RunnerOptions};
use crate::error::{Error, Result};
use crate::report::Csv;

/// Most envs `fly` records trajectories for.
pub const MAX_FLY_ENVS: usize = 1024;

/// What to fly.
#[derive(Clone, Debug)]
pub struct FlySpec {
    /// (motor 1..=8, multiplier of R0).
    pub faults: Vec<(usize, f32)>,
    pub gains: [f32; 4],
    pub seconds: f32,
    pub envs: usize,
    pub seed: u64,
    pub config: OctoConfig,
}

impl Default for FlySpec {
    fn default() -> Self {
        Self {
            faults: Vec::new(),
            gains: NOMINAL_GAINS,
            seconds: 20.0,
            envs: 1,
            seed: 0,
            config: OctoConfig::default(),
        }
    }
}

/// One env's flight summary (one JSON line with `--json`).
#[derive(Clone, Debug, Serialize)]
pub struct FlySummary {
    pub env: usize,
    pub mean_tracking_error: f32,
    #[serde(rename = "return")]
    pub ret: f32,
    pub final_position: [f32; 3],
    pub steps: u32,
    pub terminated: bool,
    /// First time after which |x − x_ref| stays below 0.1 m; None if never.
    pub x_settling_time: Option<f32>,
    pub gains: [f32; 4],
    pub adapter: String,
}

/// Trajectories `[t, env, TRACE_DIM]` and summaries.
pub struct Flight {
    pub envs: usize,
    pub steps: usize,
    pub trace: Vec<f32>,
    pub summaries: Vec<FlySummary>,
}

/// Parses `MOTOR:MULT`, e.g. `3:7.2` (motor 3 at 7.2 × R0).
pub fn parse_fault(s: &str) -> Result<(usize, f32)> {
    let err = || {
        Error::config(
            "fault",
            format!("`{s}` is not MOTOR:MULT with MOTOR in 1..=8 and MULT > 0, e.g. 3:7.2"),
        )
    };
    let (m, k) = s.split_once(':').ok_or_else(err)?;
    let motor: usize = m.trim().parse().map_err(|_| err())?;
    let mult: f32 = k.trim().parse().map_err(|_| err())?;
    if !(1..=8).contains(&motor) || !mult.is_finite() || mult <= 0.0 {
        return Err(err());
    }
    Ok((motor, mult))
}

/// Parses `KPX,KDX,KPY,KDY`.
pub fn parse_gains(s: &str) -> Result<[f32; 4]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::config(
                "gains",
                format!("`{s}` is not four comma-separated numbers"),
            )
        })?;
    let g: [f32; 4] = v
        .try_into()
        .map_err(|_| Error::config("gains", format!("`{s}` needs exactly four gains")))?;
    if g.iter().any(|x| !x.is_finite() || !(0.1..=1.0).contains(x)) {
        return Err(Error::config(
            "gains",
            format!("{g:?}: each gain must lie in [0.1, 1]"),
        ));
    }
    Ok(g)
}

pub fn fly(spec: &FlySpec, backend: &Backend) -> Result<Flight> {
    if spec.envs == 0 || spec.envs > MAX_FLY_ENVS {
        return Err(Error::InvalidSize {
            n: spec.envs as u64,
            msg: format!("fly records 1..={MAX_FLY_ENVS} envs"),
        });
    }
    let mut cfg = OctoConfig {
        decision: Decision::Episode,
        episode_seconds: spec.seconds,
        ..spec.config.clone()
    };
    for &(motor, mult) in &spec.faults {
        cfg = cfg.with_fault(motor, mult)?;
    }
    let model = Octorotor::new(cfg)?;
    let steps = model.config.max_steps() as usize;
    let opts = RunnerOptions {
        trace_envs: spec.envs,
        trace_steps: steps,
        ..RunnerOptions::default()
    };
    let mut env = make_vec_env(model, spec.envs, backend, opts)?;
    env.reset(spec.seed)?;
    let batch = env.step(&spec.gains.repeat(spec.envs))?;
    let trace = env.trace()?;
    let adapter = env.backend_name();
    let mut summaries = Vec::with_capacity(spec.envs);
    for end in &batch.ended {
        let last = end.inner_steps.max(1) as usize - 1;
        let row = (last * spec.envs + end.env) * TRACE_DIM;
        summaries.push(FlySummary {
            env: end.env,
            mean_tracking_error: end.metric_sum / end.inner_steps.max(1) as f32,
            ret: end.episode_return,
            final_position: [trace[row + 1], trace[row + 2], trace[row + 3]],
            steps: end.inner_steps,
            terminated: end.terminated,
            x_settling_time: (end.aux >= 0.0).then_some(end.aux),
            gains: spec.gains,
            adapter: adapter.clone(),
        });
    }
    Ok(Flight {
        envs: spec.envs,
        steps,
        trace,
        summaries,
    })
}

impl Flight {
    /// Writes every env's trajectory as CSV (env, t, x, y, z, φ, θ, ψ, w1..w8), skipping
    /// rows after an env's episode ended.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut header = vec!["env", "t", "x", "y", "z", "phi", "theta", "psi"];
        let ws = ["w1", "w2", "w3", "w4", "w5", "w6", "w7", "w8"];
        header.extend(ws);
        let mut csv = Csv::new(&header)?;
        for s in &self.summaries {
            for t in 0..s.steps as usize {
                let row = &self.trace[(t * self.envs + s.env) * TRACE_DIM..][..TRACE_DIM];
                csv.row(
                    std::iter::once(s.env.to_string()).chain(row.iter().map(|v| v.to_string())),
                )?;
            }
        }
        csv.save(path)
    }
}
