//! `paramix fly --env assist`: runs the scripted controller (inverse-kinematics reach, then
//! rubbing) on a batch of assist envs for one episode each, inside the shader, and reports
//! the scratches per episode.

use std::time::Instant;

use serde::Serialize;

use crate::engine::{make_vec_env, Backend, RunnerOptions};
use crate::envs::assist::{Assist, AssistConfig, Impairment, Scripted};
use crate::error::{Error, Result};

/// Scratches in an episode that count as the study's binary success.
pub const SUCCESS_SCRATCHES: f32 = 25.0;

/// Most agent steps one dispatch runs (a long episode is split into several).
const MAX_STEPS_PER_DISPATCH: u32 = 50;

/// What to run.
#[derive(Clone, Debug)]
pub struct ScratchSpec {
    /// The preset ξ is drawn from, recorded in the summary (`config.params` holds the
    /// distributions actually used, e.g. a preset with a parameter file applied on top).
    pub impairment: Impairment,
    pub envs: usize,
    pub seed: u64,
    /// The env; its `scripted` field is filled with the defaults when empty.
    pub config: AssistConfig,
}

impl ScratchSpec {
    pub fn new(impairment: Impairment, envs: usize) -> Self {
        Self {
            impairment,
            envs,
            seed: 0,
            config: AssistConfig::default().with_impairment(impairment),
        }
    }
}

/// Per-env results of one episode of the scripted controller.
#[derive(Clone, Debug)]
pub struct ScratchRun {
    pub scratches: Vec<f32>,
    pub returns: Vec<f32>,
    pub adapter: String,
    pub seconds: f64,
}

/// The one JSON line of `paramix fly --env assist --json`.
#[derive(Clone, Debug, Serialize)]
pub struct ScratchSummary {
    pub env: &'static str,
    pub impairment: &'static str,
    pub mode: &'static str,
    pub envs: usize,
    pub episode_steps: u32,
    pub mean_scratches: f64,
    pub std_scratches: f64,
    pub min_scratches: f32,
    pub max_scratches: f32,
    /// Fraction of episodes with at least 25 scratches (the study's binary success).
    pub success_rate: f64,
    pub mean_return: f64,
    pub adapter: String,
    pub seconds: f64,
}

/// Runs one episode of the scripted controller in every env.
pub fn run_scripted(spec: &ScratchSpec, backend: &Backend) -> Result<ScratchRun> {
    if spec.envs == 0 {
        return Err(Error::InvalidSize {
            n: 0,
            msg: "need at least one env".into(),
        });
    }
    let mut config = spec.config.clone();
    config.scripted.get_or_insert_with(Scripted::default);
    let steps = config.episode_steps;
    let model = Assist::new(config)?;
    let mut env = make_vec_env(model, spec.envs, backend, RunnerOptions::default())?;
    let start = Instant::now();
    env.reset(spec.seed)?;
    // The scripted controller computes the robot's actions; human actions (co-optimisation)
    // are held at zero.
    let actions = env.spec().action_default.repeat(spec.envs);
    let mut done = 0;
    let mut last = None;
    while done < steps {
        let k = MAX_STEPS_PER_DISPATCH.min(steps - done);
        last = Some(env.rollout(&actions, k)?);
        done += k;
    }
    let seconds = start.elapsed().as_secs_f64();
    let stats = last.ok_or_else(|| Error::config("episode_steps", "no steps run"))?;
    let ends: Vec<_> = stats
        .last_episode
        .iter()
        .map(|e| {
            e.ok_or_else(|| Error::EpisodeDidNotEnd {
                what: "assist flight".into(),
                steps: steps as u64,
            })
        })
        .collect::<Result<_>>()?;
    Ok(ScratchRun {
        scratches: ends.iter().map(|e| e.metric_sum).collect(),
        returns: ends.iter().map(|e| e.episode_return).collect(),
        adapter: env.backend_name(),
        seconds,
    })
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|x| *x as f64).sum::<f64>() / v.len().max(1) as f64
}

impl ScratchRun {
    pub fn summary(&self, spec: &ScratchSpec) -> ScratchSummary {
        let m = mean(&self.scratches);
        let var = self
            .scratches
            .iter()
            .map(|x| (*x as f64 - m).powi(2))
            .sum::<f64>()
            / self.scratches.len().max(1) as f64;
        ScratchSummary {
            env: "assist",
            impairment: spec.impairment.as_str(),
            mode: match spec.config.mode {
                crate::envs::assist::Mode::RobotOnly => "robot_only",
                crate::envs::assist::Mode::CoOptimisation => "co_optimisation",
            },
            envs: self.scratches.len(),
            episode_steps: spec.config.episode_steps,
            mean_scratches: m,
            std_scratches: var.sqrt(),
            min_scratches: self.scratches.iter().copied().fold(f32::INFINITY, f32::min),
            max_scratches: self
                .scratches
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max),
            success_rate: self
                .scratches
                .iter()
                .filter(|x| **x >= SUCCESS_SCRATCHES)
                .count() as f64
                / self.scratches.len().max(1) as f64,
            mean_return: mean(&self.returns),
            adapter: self.adapter.clone(),
            seconds: self.seconds,
        }
    }
}

/// Runs the scripted controller and summarises it.
pub fn fly_assist(spec: &ScratchSpec, backend: &Backend) -> Result<ScratchSummary> {
    Ok(run_scripted(spec, backend)?.summary(spec))
}
