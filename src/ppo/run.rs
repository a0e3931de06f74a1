//! A training run on disk: `config.json`, `metrics.csv` (one row per update) and
//! `checkpoint.bin` in the run directory, all written atomically; `--resume` continues from
//! the checkpoint exactly where it stopped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use crate::engine::VecEnv;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::ppo::checkpoint::{Checkpoint, CHECKPOINT_FILE};
use crate::ppo::config::PpoConfig;
use crate::ppo::train::{make_env, write_metrics_csv, Learner, UpdateMetrics};
use crate::report::lock::DirLock;
use crate::report::write_atomic;

/// What `paramix train` prints at the end.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub env: String,
    pub updates: usize,
    pub global_step: u64,
    /// Training wall time of this process, s (from the learner's construction).
    pub seconds: f64,
    pub env_steps_per_s: f64,
    /// Mean episodic return of the last update with a finished episode.
    pub last_return: f64,
    pub backend: String,
    pub device: String,
    /// Whether observations and actions stayed on the device (burn on the engine's device).
    pub shared_device: bool,
}

/// Where a run keeps its files.
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.0.join("config.json")
    }
    pub fn metrics(&self) -> PathBuf {
        self.0.join("metrics.csv")
    }
    pub fn checkpoint(&self) -> PathBuf {
        self.0.join(CHECKPOINT_FILE)
    }
}

/// The checkpoint first, then the metrics it holds: a kill between the two leaves
/// metrics.csv behind the checkpoint, never ahead of it (a resume rewrites it).
fn save_all(dir: &RunDir, learner: &mut Learner, time_s: f64) -> Result<()> {
    Checkpoint::of(learner, time_s)?.save(&dir.checkpoint())?;
    write_metrics_csv(&learner.history, &dir.metrics())
}

/// The config of the run in `dir` to resume: its checkpoint's, or, for a run killed before
/// its first checkpoint, its config.json.
pub fn resume_config(dir: &Path) -> Result<PpoConfig> {
    let run = RunDir(dir.to_path_buf());
    if run.checkpoint().exists() || !run.config().is_file() {
        return Ok(Checkpoint::load(&run.checkpoint())?.state.config);
    }
    let text =
        std::fs::read_to_string(run.config()).map_err(|e| Error::io(run.config().display(), e))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::config(
            "config",
            format!("{} is not a run config: {e}", run.config().display()),
        )
    })
}

/// Trains `config` into `dir` (a fresh run), or continues the run in `dir` when `resume`
/// (its own config.json wins; `config` is ignored). `on_update` sees every metrics row.
pub fn train(
    config: PpoConfig,
    dir: &Path,
    resume: bool,
    gpu: Option<&Arc<GpuContext>>,
    on_update: &mut dyn FnMut(&UpdateMetrics, usize),
) -> Result<RunSummary> {
    let make = |c: &PpoConfig| make_env(c, c.num_envs, c.desync, gpu);
    train_on(config, dir, resume, &make, on_update)
}

/// [`train`] on batches that `make` builds from the run's config (the config's own env, or
/// a wrapper around it such as the blend mixer's batch): the same files, checkpoints and
/// resume.
pub fn train_on(
    config: PpoConfig,
    dir: &Path,
    resume: bool,
    make: &dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>>,
    on_update: &mut dyn FnMut(&UpdateMetrics, usize),
) -> Result<RunSummary> {
    let start = Instant::now();
    let run = RunDir(dir.to_path_buf());
    // One writer per run directory, held until the run returns (a missing directory to
    // resume is reported by the checkpoint load).
    if !resume {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    }
    let _lock = if dir.is_dir() {
        Some(DirLock::acquire(dir)?)
    } else {
        None
    };
    let mut learner = if resume && !run.checkpoint().exists() && run.config().is_file() {
        // Killed before its first checkpoint: the run starts again from its own config
        // (training is a function of it, so the result is the uninterrupted run's).
        let config = resume_config(dir)?;
        config.validate()?;
        Learner::with_env(config.clone(), make(&config)?)?
    } else if resume {
        let ck = Checkpoint::load(&run.checkpoint())?;
        let env = make(&ck.state.config)?;
        let learner = ck.resume_on(env)?;
        // metrics.csv may lag the checkpoint after a kill: make the directory agree.
        write_metrics_csv(&learner.history, &run.metrics())?;
        learner
    } else {
        if run.checkpoint().exists() {
            return Err(Error::config("out", format!("{} already holds a run; pass --resume {0} to continue it or choose another --out", dir.display())));
        }
        config.validate()?;
        let env = make(&config)?;
        let l = Learner::with_env(config, env)?;
        let json = serde_json::to_string_pretty(&l.config)
            .map_err(|e| Error::config("config", e.to_string()))?;
        write_atomic(&run.config(), json.as_bytes())?;
        l
    };
    let steps_before = learner.global_step;
    let every = learner.config.checkpoint_every;
    while !learner.finished() {
        let m = learner.step(start)?;
        on_update(&m, learner.num_updates());
        if learner.update % every == 0 || learner.finished() {
            let t = m.time_s;
            save_all(&run, &mut learner, t)?;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(RunSummary {
        dir: dir.to_path_buf(),
        env: learner.config.env.name().as_str().to_string(),
        updates: learner.update,
        global_step: learner.global_step,
        seconds,
        env_steps_per_s: (learner.global_step - steps_before) as f64 / seconds,
        last_return: learner
            .history
            .iter()
            .rev()
            .map(|m| m.episodic_return)
            .find(|r| r.is_finite())
            .unwrap_or(f64::NAN),
        backend: learner.env.backend_name(),
        device: format!("{:?}", learner.config.device).to_lowercase(),
        shared_device: learner.on_device(),
    })
}
