//! `paramix train`, `eval` and `plot`: PPO runs of the learner ([`crate::ppo`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Result;
use clap::Args;

use crate::app::cli::{check_input_dir, check_output_dir, progress};
use crate::envs::{EnvConfig, EnvName};
use crate::gpu::GpuContext;
use crate::ppo::{self, Checkpoint, PpoConfig, RunnerKind};

/// Train a PPO policy on an env (writes config.json, metrics.csv, checkpoint.bin).
// Negative numbers are values (refused by the option's own check), not flags.
#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct TrainArgs {
    /// Env to train on (its tuned preset is the starting configuration).
    #[arg(long, default_value = "pendulum")]
    env: String,
    /// Parallel envs N (overrides the preset and --config).
    #[arg(long)]
    envs: Option<usize>,
    /// Total env steps (overrides the preset and --config).
    #[arg(long)]
    steps: Option<u64>,
    /// TOML file of PpoConfig keys applied over the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory (default runs/ENV).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint.
    #[arg(long, conflicts_with_all = ["env", "envs", "steps", "config", "out", "seed"])]
    resume: Option<PathBuf>,
    /// Seed (overrides the preset and --config).
    #[arg(long)]
    seed: Option<u64>,
    /// One JSON summary line on stdout instead of the table.
    #[arg(long)]
    json: bool,
}

/// Evaluate a trained policy deterministically; writes eval_episodes.csv and eval_summary.json.
// Negative numbers are values (refused by the option's own check), not flags.
#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct EvalArgs {
    /// Run directory (or checkpoint file) of the policy.
    #[arg(long)]
    policy: PathBuf,
    /// Episodes (one per env, batched).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the evaluation envs (recorded in the results).
    #[arg(long, default_value_t = 1_000_003)]
    seed: u64,
    /// Evaluate on this env config (TOML or JSON, same env) instead of the one the
    /// policy was trained on.
    #[arg(long)]
    env_config: Option<PathBuf>,
    /// One JSON summary line on stdout.
    #[arg(long)]
    json: bool,
}

/// Draw a run's learning curve to DIR/learning_curve.png and .svg.
#[derive(Args)]
pub struct PlotArgs {
    /// Run directory.
    dir: PathBuf,
}

/// The default run directory of `train --env ENV`.
fn default_run_dir(env: &str) -> PathBuf {
    PathBuf::from("runs").join(env)
}

/// The GPU context a training config needs (only when it rolls out on the wgpu runner).
fn learn_context(config: &PpoConfig, adapter: &str) -> Result<Option<Arc<GpuContext>>> {
    Ok(match config.runner {
        RunnerKind::Wgpu => {
            let ctx = ppo::train::context_for(config, &adapter.parse()?)?;
            eprintln!("adapter: {}", ctx.summary);
            Some(ctx)
        }
        RunnerKind::Cpu => None,
    })
}

impl TrainArgs {
    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        match (&self.resume, &self.out) {
            (Some(d), _) => check_input_dir(d)?,
            (None, Some(d)) => check_output_dir(d)?,
            (None, None) => check_output_dir(&default_run_dir(&self.env))?,
        }
        let (cfg, dir, resuming) = match self.resume {
            Some(dir) => (ppo::run::resume_config(&dir)?, dir, true),
            None => {
                let name: EnvName = self.env.parse()?;
                let mut cfg = match &self.config {
                    Some(p) => PpoConfig::from_toml_over(name, p)?,
                    None => PpoConfig::preset(name),
                };
                cfg.num_envs = self.envs.unwrap_or(cfg.num_envs);
                cfg.total_steps = self.steps.unwrap_or(cfg.total_steps);
                cfg.seed = self.seed.unwrap_or(cfg.seed);
                let dir = self.out.unwrap_or_else(|| default_run_dir(name.as_str()));
                (cfg, dir, false)
            }
        };
        cfg.validate()?;
        let gpu = learn_context(&cfg, adapter)?;
        let bar = progress(cfg.num_updates() as u64, "train");
        let summary = ppo::run::train(cfg, &dir, resuming, gpu.as_ref(), &mut |m, total| {
            bar.set_length(total as u64);
            // `m.update` counts the updates done, this one included.
            bar.set_position(m.update as u64);
            if m.episodic_return.is_finite() {
                bar.set_message(format!(
                    "R {:>8.1} {:>6.0}k sps",
                    m.episodic_return,
                    m.sps / 1e3
                ));
            }
        })?;
        bar.finish_and_clear();
        if self.json {
            println!("{}", serde_json::to_string(&summary)?);
        } else {
            println!(
                "{}: {} updates, {} env steps in {:.2} s ({:.0} env-steps/s, {} runner, {} device); last mean return {:.1}; run in {}",
                summary.env,
                summary.updates,
                summary.global_step,
                summary.seconds,
                summary.env_steps_per_s,
                summary.backend,
                summary.device,
                summary.last_return,
                summary.dir.display()
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}

impl EvalArgs {
    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        let policy = self.policy;
        // The directory the results go to: the run's, or the checkpoint file's.
        let dir = if policy.is_dir() {
            policy.clone()
        } else {
            policy.parent().map(PathBuf::from).unwrap_or_default()
        };
        check_input_dir(if policy.is_dir() {
            &policy
        } else {
            policy.parent().unwrap_or(Path::new("."))
        })?;
        let mut ck = Checkpoint::load(&policy)?;
        if let Some(p) = &self.env_config {
            ppo::eval::override_env(&mut ck, EnvConfig::load(p)?)?;
        }
        let gpu = learn_context(&ck.state.config, adapter)?;
        let (rows, summary) = ppo::evaluate(&ck, self.episodes, self.seed, gpu.as_ref())?;
        ppo::eval::write_episodes_csv(&rows, &dir.join("eval_episodes.csv"))?;
        let line = serde_json::to_string(&summary)?;
        crate::report::write_atomic(&dir.join("eval_summary.json"), line.as_bytes())?;
        if self.json {
            println!("{line}");
        } else {
            println!(
                "{} episodes of {}: mean return {:.2} ± {:.2} (min {:.2}, max {:.2}); mean {} {:.4} ± {:.4}; seed {}",
                summary.episodes,
                summary.env,
                summary.mean_return,
                summary.std_return,
                summary.min_return,
                summary.max_return,
                summary.metric,
                summary.mean_metric,
                summary.std_metric,
                summary.seed
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}

impl PlotArgs {
    pub fn run(self) -> Result<ExitCode> {
        check_input_dir(&self.dir)?;
        for p in ppo::plot::plot_run(&self.dir)? {
            println!("{}", p.display());
        }
        Ok(ExitCode::SUCCESS)
    }
}
