//! Training the hybrid controllers of the FTC study with PPO (feature `learn`): an agent that
//! sees the estimated resistances R̂ and sets the four position-loop gains, once per flight
//! (`hybrid_episode`, the study's form) or every M control steps with the tracking error in
//! view (`hybrid_scheduled`), trained with the study's curriculum (motor 3 at 3× until
//! converged, then 3× or 8× with p = 0.5 each episode) or with uniformly random fault sizes.

use std::time::Instant;

use super::ftc::GainPolicy;
use super::TrainingRecord;
use crate::engine::{Backend, RunnerOptions};
use crate::envs::octorotor::{Decision, OctoConfig};
use crate::envs::{EnvConfig, EnvName};
use crate::error::Result;
use crate::ppo::eval::Policy;
use crate::ppo::{Checkpoint, Learner, PpoConfig};
use crate::randomize::Dist;

/// Control steps per decision of the scheduled controller.
pub const SCHEDULE_EVERY: u32 = 50;

/// How fault sizes are drawn during training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Schedule {
    /// Motor 3 at 3× until converged, then 3× or 8× with p = 0.5 per episode.
    Curriculum,
    /// Motor 3 at Uniform(1×, 10×) from the start.
    Uniform,
}

/// A trained gain policy (deterministic: the Gaussian's mean).
pub struct LearnedGains {
    name: String,
    decision: Decision,
    obs_error: bool,
    policy: Policy,
}

impl GainPolicy for LearnedGains {
    fn name(&self) -> &str {
        &self.name
    }
    fn decision(&self) -> Decision {
        self.decision
    }
    fn obs_error(&self) -> bool {
        self.obs_error
    }
    fn act(&mut self, obs: &[f32], _obs_dim: usize) -> Result<Vec<f32>> {
        self.policy.act(obs)
    }
}

/// The gain agents' PPO recipe over `updates` updates of `num_envs` envs: once per flight
/// (the study's), or with `scheduled` every `SCHEDULE_EVERY` control steps (400 decisions
/// per flight, each summing SCHEDULE_EVERY control-step rewards). The caller sets the env,
/// deciding as the returned [`Decision`] says.
pub(crate) fn gain_recipe(
    scheduled: bool,
    num_envs: usize,
    updates: usize,
    seed: u64,
) -> (PpoConfig, Decision) {
    let mut config = PpoConfig::preset(EnvName::Octorotor);
    config.num_envs = num_envs;
    config.seed = seed;
    let decision = if scheduled {
        config.steps_per_env = 16;
        config.reward_scale = 1.0 / SCHEDULE_EVERY as f32;
        config.norm_obs = true;
        config.desync = true;
        config.gamma = 0.99;
        Decision::Every(SCHEDULE_EVERY)
    } else {
        Decision::Episode
    };
    config.total_steps = (updates * num_envs * config.steps_per_env) as u64;
    (config, decision)
}

/// The octorotor the agents train on: `decision`, the tracking error observed when
/// scheduled, motor 3's multiple drawn from `r3`.
fn train_env(decision: Decision, r3: Dist) -> Result<EnvConfig> {
    let mut cfg = OctoConfig {
        decision,
        obs_error: matches!(decision, Decision::Every(_)),
        ..OctoConfig::default()
    };
    cfg.params.set("r3", r3)?;
    Ok(EnvConfig::Octorotor(cfg))
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Converged: the mean return of the last three updates moved less than 0.5 % from the
/// three before.
pub(crate) fn plateaued(curve: &[(u64, f64, f64)]) -> bool {
    if curve.len() < 6 {
        return false;
    }
    let r: Vec<f64> = curve
        .iter()
        .map(|c| c.2)
        .filter(|x| x.is_finite())
        .collect();
    if r.len() < 6 {
        return false;
    }
    let (a, b) = (mean(&r[r.len() - 6..r.len() - 3]), mean(&r[r.len() - 3..]));
    (b - a).abs() <= 0.005 * a.abs().max(1e-9)
}

impl LearnedGains {
    /// The controller of a saved training run (`scheduled`: the scheduled one).
    pub fn from_checkpoint(ck: &Checkpoint, scheduled: bool) -> Result<Self> {
        let env = ck
            .state
            .config
            .env
            .make(1, &Backend::Cpu, RunnerOptions::default())?;
        let spec = env.spec().clone();
        Ok(Self {
            name: controller_name(scheduled).to_string(),
            decision: if scheduled {
                Decision::Every(SCHEDULE_EVERY)
            } else {
                Decision::Episode
            },
            obs_error: scheduled,
            policy: Policy::from_checkpoint(ck, spec)?,
        })
    }
}

fn controller_name(scheduled: bool) -> &'static str {
    if scheduled {
        "hybrid_scheduled"
    } else {
        "hybrid_episode"
    }
}

/// Trains one hybrid controller; `updates` PPO updates in all. Returns its checkpoint too
/// (the study keeps it, so that a rerun after an interruption skips the training).
pub fn train(
    backend: &Backend,
    scheduled: bool,
    schedule: Schedule,
    updates: usize,
    num_envs: usize,
    seed: u64,
    on_update: &mut dyn FnMut(usize, f64),
) -> Result<(LearnedGains, TrainingRecord, Checkpoint)> {
    let start = Instant::now();
    let (mut config, decision) = gain_recipe(scheduled, num_envs, updates, seed);
    let first = match schedule {
        Schedule::Curriculum => Dist::Fixed { value: 3.0 },
        Schedule::Uniform => Dist::Uniform { lo: 1.0, hi: 10.0 },
    };
    config.env = train_env(decision, first)?;
    let env = config.env.make(
        config.num_envs,
        backend,
        RunnerOptions {
            desync: config.desync,
            ..RunnerOptions::default()
        },
    )?;
    let mut learner = Learner::with_env(config, env)?;
    // Curves and totals count env steps as 10 ms control periods.
    let per_step = if scheduled {
        SCHEDULE_EVERY as u64
    } else {
        2000
    };
    let mut curve = Vec::new();
    let mut stage2 = false;
    while !learner.finished() {
        let m = learner.step(start)?;
        curve.push((
            m.global_step * per_step,
            start.elapsed().as_secs_f64(),
            m.episodic_return,
        ));
        on_update(learner.update, m.episodic_return);
        // Curriculum: the low fault until converged (at most half the budget), then 3× or 8×.
        let half = learner.update * 2 >= learner.num_updates();
        if schedule == Schedule::Curriculum && !stage2 && (plateaued(&curve) || half) {
            stage2 = true;
            let mixed = Dist::Choice {
                values: vec![3.0, 8.0],
                weights: None,
            };
            // Same batch, new distribution (no rebuild); the reset makes every env fly the
            // new faults from the next update on instead of after its pending episode.
            let mut set = learner.env.param_set().clone();
            set.set("r3", mixed)?;
            learner.env.set_param_set(set.clone())?;
            *learner.config.env.params_mut() = set;
            learner.reset_envs(learner.config.seed.wrapping_add(1))?;
        }
    }
    let name = controller_name(scheduled);
    let spec = learner.spec().clone();
    let elapsed = start.elapsed().as_secs_f64();
    let ck = Checkpoint::of(&mut learner, elapsed)?;
    let policy = Policy::from_checkpoint(&ck, spec)?;
    let record = TrainingRecord {
        controller: name.to_string(),
        schedule: match schedule {
            Schedule::Curriculum => "curriculum: 3× until converged, then 3× or 8×".into(),
            Schedule::Uniform => "uniform 1×–10× from the start".into(),
        },
        env_steps: learner.global_step * per_step,
        wall_seconds: elapsed,
        converged: plateaued(&curve),
        curve,
    };
    Ok((
        LearnedGains {
            name: name.to_string(),
            decision,
            obs_error: scheduled,
            policy,
        },
        record,
        ck,
    ))
}
