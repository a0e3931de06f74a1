//! Evaluation: the deterministic (mean) policy of a checkpoint on a fresh batch of envs,
//! one episode per env from plain starts with a recorded seed, per-episode results and a
//! summary.

use std::path::Path;
use std::sync::Arc;

use burn::tensor::Device;
use serde::Serialize;

use crate::engine::episodes::{first_episodes, Acting};
use crate::engine::spec::{EnvSpec, VecEnv};
use crate::envs::EnvConfig;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::ppo::checkpoint::Checkpoint;
use crate::ppo::config::PpoConfig;
use crate::ppo::model::{to_env_actions, ActorCritic};
use crate::ppo::normalize::ObsNormalizer;
use crate::ppo::rollout::forward;
use crate::ppo::train::make_env;
use crate::report::Csv;

/// Most agent steps an evaluation runs before giving up on episodes that never end.
pub const MAX_EVAL_STEPS: usize = crate::engine::episodes::MAX_EPISODE_STEPS as usize;

/// A trained policy ready to act: weights on a plain (non-autodiff) device and the
/// observation normaliser it was trained with.
pub struct Policy {
    pub model: ActorCritic,
    pub obs_norm: ObsNormalizer,
    pub spec: EnvSpec,
    pub device: Device,
}

impl Policy {
    pub fn from_checkpoint(ck: &Checkpoint, spec: EnvSpec) -> Result<Self> {
        let device = crate::ppo::train::learn_device(ck.state.config.device)?.without_autodiff();
        let model = ck.model_on(&device, spec.obs_dim(), spec.action_dim())?;
        if ck.state.obs_norm.stats.dim() != spec.obs_dim() {
            return Err(Error::Checkpoint {
                path: "obs_norm".into(),
                msg: format!(
                    "{} observation entries, env has {}",
                    ck.state.obs_norm.stats.dim(),
                    spec.obs_dim()
                ),
            });
        }
        Ok(Self {
            model,
            obs_norm: ck.state.obs_norm.clone(),
            spec,
            device,
        })
    }

    /// Deterministic env actions `[N, action_dim]` for raw observations `[N, obs_dim]`.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let (mean, _) = forward(
            &self.model,
            &self.obs_norm.apply(obs),
            self.spec.obs_dim(),
            &self.device,
        )?;
        Ok(to_env_actions(&self.spec, &mean))
    }
}

/// One evaluation episode (a row of `eval_episodes.csv`).
#[derive(Clone, Debug, Serialize)]
pub struct EvalEpisode {
    pub episode: usize,
    pub seed: u64,
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: u32,
    /// Mean per-inner-step env metric (octorotor: tracking error, m).
    pub metric: f64,
    pub terminated: bool,
}

/// What `paramix eval --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct EvalSummary {
    pub env: String,
    pub metric: String,
    pub episodes: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub min_return: f64,
    pub max_return: f64,
    pub mean_length: f64,
    pub mean_metric: f64,
    pub std_metric: f64,
    pub seed: u64,
    pub deterministic: bool,
    pub backend: String,
    pub trained_steps: u64,
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let m = x.iter().sum::<f64>() / n;
    (
        m,
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n).sqrt(),
    )
}

/// Replaces the env a checkpoint's policy is evaluated on (by default the one it was trained
/// on, from its saved config) with `env`: the same env under another configuration, e.g.
/// another fault. The observation and action sizes are checked when the policy is built.
pub fn override_env(ck: &mut Checkpoint, env: EnvConfig) -> Result<()> {
    let ours = ck.state.config.env.name();
    if env.name() != ours {
        return Err(Error::config(
            "env config",
            format!(
                "the policy was trained on {}, the file configures {}",
                ours.as_str(),
                env.name().as_str()
            ),
        ));
    }
    env.spec()?;
    ck.state.config.env = env;
    Ok(())
}

/// Runs `episodes` deterministic episodes of a checkpoint's policy (one per env, batched),
/// seed `seed`, on the env of its config (the training env unless [`override_env`]).
pub fn evaluate(
    ck: &Checkpoint,
    episodes: usize,
    seed: u64,
    gpu: Option<&Arc<GpuContext>>,
) -> Result<(Vec<EvalEpisode>, EvalSummary)> {
    let mut env = make_env(&ck.state.config, episodes.max(1), false, gpu)?;
    let policy = Policy::from_checkpoint(ck, env.spec().clone())?;
    let (rows, mut summary) = run_episodes(env.as_mut(), episodes, seed, &|obs| policy.act(obs))?;
    summary.env = ck.state.config.env.name().as_str().to_string();
    summary.trained_steps = ck.state.global_step;
    Ok((rows, summary))
}

/// The same protocol with one fixed env action for every env and step (a baseline such as
/// the octorotor's nominal gains).
pub fn evaluate_fixed(
    config: &PpoConfig,
    action: &[f32],
    episodes: usize,
    seed: u64,
    gpu: Option<&Arc<GpuContext>>,
) -> Result<EvalSummary> {
    let mut env = make_env(config, episodes.max(1), false, gpu)?;
    if action.len() != env.spec().action_dim() {
        return Err(Error::Shape {
            what: "fixed action".into(),
            expected: env.spec().action_dim(),
            got: action.len(),
        });
    }
    let actions = action.repeat(episodes);
    let (_, mut summary) = run_episodes(env.as_mut(), episodes, seed, &|_| Ok(actions.clone()))?;
    summary.env = config.env.name().as_str().to_string();
    summary.deterministic = true;
    Ok(summary)
}

/// One episode per env of `env` under `act`, from plain starts with `seed`.
fn run_episodes(
    env: &mut dyn VecEnv,
    episodes: usize,
    seed: u64,
    act: &dyn Fn(&[f32]) -> Result<Vec<f32>>,
) -> Result<(Vec<EvalEpisode>, EvalSummary)> {
    if episodes == 0 {
        return Err(Error::config("episodes", "evaluate at least one episode"));
    }
    let ends = first_episodes(env, seed, Acting::Observing(act), "evaluation")?;
    let rows: Vec<EvalEpisode> = ends
        .iter()
        .map(|e| EvalEpisode {
            episode: e.env,
            seed,
            ret: e.episode_return as f64,
            length: e.length,
            metric: e.metric_sum as f64 / e.inner_steps.max(1) as f64,
            terminated: e.terminated,
        })
        .collect();
    let rets: Vec<f64> = rows.iter().map(|r| r.ret).collect();
    let metrics: Vec<f64> = rows.iter().map(|r| r.metric).collect();
    let (mean_return, std_return) = mean_std(&rets);
    let (mean_metric, std_metric) = mean_std(&metrics);
    let summary = EvalSummary {
        env: String::new(),
        metric: env.spec().metric.to_string(),
        episodes,
        mean_return,
        std_return,
        min_return: rets.iter().cloned().fold(f64::INFINITY, f64::min),
        max_return: rets.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        mean_length: rows.iter().map(|r| r.length as f64).sum::<f64>() / episodes as f64,
        mean_metric,
        std_metric,
        seed,
        deterministic: true,
        backend: env.backend_name(),
        trained_steps: 0,
    };
    Ok((rows, summary))
}

/// Writes the per-episode table.
pub fn write_episodes_csv(rows: &[EvalEpisode], path: &Path) -> Result<()> {
    let mut csv = Csv::new(&[
        "episode",
        "seed",
        "return",
        "length",
        "metric",
        "terminated",
    ])?;
    for r in rows {
        csv.row([
            r.episode.to_string(),
            r.seed.to_string(),
            r.ret.to_string(),
            r.length.to_string(),
            r.metric.to_string(),
            r.terminated.to_string(),
        ])?;
    }
    csv.save(path)
}
