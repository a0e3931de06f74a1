//! The policy-blending study on the assist env (feature `learn`): sub-policies trained each
//! under one impairment, mixers that see ξ̂ (and, for the state-dependent ones, the state)
//! and combine them, against one policy trained under domain randomisation and one that
//! sees ξ̂ beside the state; evaluated on the study's four conditions, every method trained
//! from several seeds. Protocol: `docs/studies/blend.md`; env: `docs/envs/assist.md`.
//!
//! Setting: co-optimisation (the policy drives the robot and the human's three joint
//! targets), and robot-only as a second, smaller table.
//!
//! 1. **Sub-policies** (weakness, limits, tremor): PPO (the assist preset) with that
//!    impairment drawn from its preset distribution and the others off, as the study's code
//!    did; with `sub_fixed` at one value instead ([`fixed_value`]). One bank per training
//!    seed, frozen and shared by every mixer of that seed.
//! 2. **Mixers** ([`MixerKind`]): PPO on the mixer's batch ([`crate::blend::env`]) whose
//!    observation is the true ξ (and s) and whose action weighs the sub-policies; all N
//!    evaluated in one batched pass ([`crate::blend::bank`]). Trained on the general
//!    condition (the study's) or on a mixture drawing one of the four conditions per
//!    episode ([`MixerTrain`]).
//! 3. **Baselines at the pipeline's budget** (sub-policies + mixer, on the mixer's training
//!    distribution): domain randomisation (one PPO policy on the full observation; also at
//!    the mixer's budget alone) and a ξ̂-conditioned policy (observation s and ξ̂,
//!    [`crate::blend::xi`]). The **oracle selector** — the sub-policy of the condition's own
//!    impairment, and on the general condition the best single sub-policy — is the ceiling
//!    of any mixer over the bank; it needs no training of its own.
//! 4. **Evaluation**: `episodes` episodes (one per env, seed `seed + 10 000 + condition`,
//!    recorded; the same envs for every method and training seed) per condition × method ×
//!    training seed; blends and the ξ̂-conditioned policy are fed ξ̂ by the true ξ, the
//!    noisy oracle, the assist UKF and the SPM, each running online in the evaluated envs.
//!    Each cell's mean scratches gets a 95 % bootstrap interval over seeds and episodes
//!    ([`super::bootstrap`]).
//!
//! Every trained run lives in `DIR/policies/<name>-<key>/` (config, metrics, checkpoint),
//! the key a hash of everything that determines it (its PPO config, and for a mixer the
//! sub-policies' keys, its kind and its training distribution): a rerun with other
//! estimators, mixers or seeds trains nothing that exists, and an interrupted run resumes
//! from its checkpoint. Each evaluated (setting, condition, method, seed) is kept in
//! `DIR/partial/`, keyed by the runs behind it, what else determines it and the adapter.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::str::FromStr;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::bootstrap::{hierarchical, seed_of, RESAMPLES};
use super::{key_of, Partial};
use crate::app::fly_assist::SUCCESS_SCRATCHES;
use crate::app::identify::IdentifySpec;
use crate::blend::{BlendEnv, MixerKind, MixtureEnv, PolicyBank, XiEnv};
use crate::engine::episodes::{first_episodes, Acting};
use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::assist::{Assist, AssistConfig, Impairment, Mode, Scripted};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::ppo::eval::Policy;
use crate::ppo::run::{train, train_on};
use crate::ppo::{Checkpoint, PpoConfig};
use crate::randomize::{Dist, ParamSet, Table};
use crate::report::{write_json, Csv};
use crate::sysid::assist::model::{AssistNoise, NAMES};
use crate::sysid::assist::pf::{AssistPf, AssistPfConfig};
use crate::sysid::assist::ukf::{AssistUkf, AssistUkfConfig};
use crate::sysid::oracle::Oracle;
use crate::sysid::spm::{Spm, SpmConfig, SpmModel};
use crate::sysid::{Estimator, Method};

/// The impairments with a sub-policy each, in the bank's order.
pub const SUB_IMPAIRMENTS: [Impairment; 3] =
    [Impairment::Weakness, Impairment::Limits, Impairment::Tremor];

/// The evaluation conditions.
pub const CONDITIONS: [Impairment; 4] = [
    Impairment::General,
    Impairment::Limits,
    Impairment::Tremor,
    Impairment::Weakness,
];

/// Most training seeds a run may ask for.
pub const MAX_SEEDS: usize = 64;

/// The ξ̂ sources of the evaluated blends and ξ̂-conditioned policies (name, estimator).
pub const SOURCES: [(&str, Method); 4] = [
    ("true", Method::Oracle),
    ("noisy", Method::Noisy),
    ("ukf", Method::Ukf),
    ("spm", Method::Spm),
];

/// The one value a sub-policy trains at with `sub_fixed`: strength 0.46 (the preset's mean
/// minus one sd), limit scale 0.425 (the preset's mean), tremor 5° on every joint (one sd).
pub fn fixed_value(imp: Impairment) -> Vec<(&'static str, f32)> {
    match imp {
        Impairment::Weakness => vec![("strength", 0.46)],
        Impairment::Limits => vec![("limit_scale", 0.425)],
        Impairment::Tremor => {
            let a = 5f32.to_radians();
            vec![("tremor1", a), ("tremor2", a), ("tremor3", a)]
        }
        _ => Vec::new(),
    }
}

/// What the mixer (and the baselines compared with it) trains on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MixerTrain {
    /// The study's general condition: all three impairments at once.
    General,
    /// Each episode one of the four evaluation conditions, uniformly, so that every
    /// evaluated ξ lies in what the mixer saw.
    Mixture,
}

impl MixerTrain {
    pub const ALL: [MixerTrain; 2] = [MixerTrain::General, MixerTrain::Mixture];

    pub fn as_str(self) -> &'static str {
        match self {
            MixerTrain::General => "general",
            MixerTrain::Mixture => "mixture",
        }
    }

    /// A comma-separated list (`general`, `mixture`, `general,mixture`), each named once.
    pub fn parse_list(s: &str) -> Result<Vec<MixerTrain>> {
        let mut out = Vec::new();
        for part in s.split(',') {
            let d: MixerTrain = part.trim().parse()?;
            if out.contains(&d) {
                return Err(Error::config(
                    "mixer-train",
                    format!("`{}` is named twice in `{s}`", d.as_str()),
                ));
            }
            out.push(d);
        }
        Ok(out)
    }
}

impl fmt::Display for MixerTrain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for MixerTrain {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|d| d.as_str() == s)
            .ok_or_else(|| {
                Error::config(
                    "mixer-train",
                    format!("unknown mixer training distribution `{s}` (general or mixture)"),
                )
            })
    }
}

/// The mixture's conditions: the evaluation's four, each as its parameter distribution.
pub fn mixture_conditions(mode: Mode) -> Vec<(String, ParamSet)> {
    CONDITIONS
        .iter()
        .map(|&c| (c.as_str().to_string(), env_config(mode, c).params))
        .collect()
}

/// One setting's budgets.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SettingOptions {
    pub mode: Mode,
    /// Env steps per sub-policy.
    pub sub_steps: u64,
    /// The mixer's budget (the study's 400 000).
    pub mixer_steps: u64,
    /// Evaluate the UKF- and SPM-fed blends too.
    pub estimators: bool,
}

fn all_mixers() -> Vec<MixerKind> {
    MixerKind::ALL.to_vec()
}
fn one() -> usize {
    1
}
fn general_only() -> Vec<MixerTrain> {
    vec![MixerTrain::General]
}
fn resamples() -> usize {
    RESAMPLES
}

/// How the study runs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BlendOptions {
    pub quick: bool,
    /// Evaluation episodes per condition, method and training seed (the protocol: 100).
    pub episodes: usize,
    pub seed: u64,
    /// Parallel envs of every training run.
    pub train_envs: usize,
    /// Sub-policies at one fixed impairment value instead of the preset's distribution.
    pub sub_fixed: bool,
    /// σ of the noisy oracle, in each parameter's unit.
    pub noisy_sigma: f32,
    /// The SPM's settings and training budget (trained on the identification driver).
    pub spm: SpmConfig,
    /// Co-optimisation first, then robot-only.
    pub settings: Vec<SettingOptions>,
    /// The mixers trained over each bank.
    #[serde(default = "all_mixers")]
    pub mixers: Vec<MixerKind>,
    /// Training seeds of every method (bank, mixers and baselines each trained once per
    /// seed).
    #[serde(default = "one")]
    pub seeds: usize,
    /// What the mixers and the baselines compared with them train on.
    #[serde(default = "general_only")]
    pub mixer_train: Vec<MixerTrain>,
    /// Bootstrap resamples per interval.
    #[serde(default = "resamples")]
    pub resamples: usize,
}

pub use super::BlendArgs;

impl BlendOptions {
    /// Quick mode: co-optimisation with every mixer, 3 training seeds, the general
    /// training distribution. Full: both settings, 5 seeds, both training distributions.
    pub fn new(quick: bool) -> Self {
        let s = |mode, sub, mixer, estimators| SettingOptions {
            mode,
            sub_steps: sub,
            mixer_steps: mixer,
            estimators,
        };
        // Quick mode runs co-optimisation only: at quick budgets the robot-only policies
        // barely scratch (0–8 per episode in the first quick runs with seeds).
        let settings = if quick {
            vec![s(Mode::CoOptimisation, 300_000, 400_000, true)]
        } else {
            vec![
                s(Mode::CoOptimisation, 1_500_000, 400_000, true),
                s(Mode::RobotOnly, 500_000, 400_000, false),
            ]
        };
        let spm = if quick {
            SpmConfig {
                train_envs: 300,
                steps: 600,
                ..SpmConfig::default()
            }
        } else {
            SpmConfig::default()
        };
        Self {
            quick,
            episodes: 100,
            seed: 2026,
            train_envs: 256,
            sub_fixed: false,
            noisy_sigma: 0.1,
            spm,
            settings,
            mixers: all_mixers(),
            seeds: if quick { 3 } else { 5 },
            mixer_train: if quick {
                general_only()
            } else {
                MixerTrain::ALL.to_vec()
            },
            resamples: RESAMPLES,
        }
    }

    /// The options of a run's flags over [`BlendOptions::new`]; a bad value is an error
    /// naming it.
    pub fn from_args(a: &BlendArgs) -> Result<Self> {
        let d = Self::new(a.quick);
        let settings = match &a.setting {
            None => d.settings.clone(),
            Some(list) => {
                // The setting's budgets of this mode (quick mode's robot-only those of the
                // full study's quick counterpart: 0.1 M-step sub-policies and mixer).
                let all = if a.quick {
                    let mut v = d.settings.clone();
                    v.push(SettingOptions {
                        mode: Mode::RobotOnly,
                        sub_steps: 100_000,
                        mixer_steps: 100_000,
                        estimators: false,
                    });
                    v
                } else {
                    d.settings.clone()
                };
                let mut out: Vec<SettingOptions> = Vec::new();
                for part in list.split(',') {
                    let name = part.trim();
                    let s = all
                        .iter()
                        .find(|s| mode_name(s.mode) == name)
                        .ok_or_else(|| {
                            Error::config(
                                "setting",
                                format!("unknown setting `{name}` (co_optimisation or robot_only)"),
                            )
                        })?;
                    if out.iter().any(|o| o.mode == s.mode) {
                        return Err(Error::config(
                            "setting",
                            format!("`{name}` is named twice in `{list}`"),
                        ));
                    }
                    out.push(s.clone());
                }
                out
            }
        };
        let o = Self {
            settings,
            sub_fixed: a.sub_fixed,
            episodes: a.episodes.unwrap_or(d.episodes),
            mixers: match &a.mixer {
                Some(m) => MixerKind::parse_list(m)?,
                None => d.mixers.clone(),
            },
            seeds: a.seeds.unwrap_or(d.seeds),
            mixer_train: match &a.mixer_train {
                Some(m) => MixerTrain::parse_list(m)?,
                None => d.mixer_train.clone(),
            },
            ..d
        };
        o.validate()?;
        Ok(o)
    }

    /// A minimal study for tests: two PPO updates per run, 4 episodes, both settings, every
    /// mixer, 2 seeds, both training distributions.
    pub fn tiny() -> Self {
        let (envs, t) = (16u64, 32u64);
        let s = |mode, estimators| SettingOptions {
            mode,
            sub_steps: 2 * envs * t,
            mixer_steps: 2 * envs * t,
            estimators,
        };
        Self {
            quick: true,
            episodes: 4,
            seed: 7,
            train_envs: envs as usize,
            sub_fixed: false,
            noisy_sigma: 0.1,
            spm: SpmConfig {
                train_envs: 8,
                steps: 4,
                batch: 64,
                ..SpmConfig::default()
            },
            settings: vec![s(Mode::CoOptimisation, true), s(Mode::RobotOnly, false)],
            mixers: all_mixers(),
            seeds: 2,
            mixer_train: MixerTrain::ALL.to_vec(),
            resamples: 200,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(Error::config("episodes", "evaluate at least one episode"));
        }
        if self.seeds == 0 || self.seeds > MAX_SEEDS {
            return Err(Error::config(
                "seeds",
                format!(
                    "{} training seeds: give 1 to {MAX_SEEDS} (every method is trained once per seed)",
                    self.seeds
                ),
            ));
        }
        if self.mixers.is_empty() {
            return Err(Error::config("mixer", "name at least one mixer"));
        }
        if self.mixer_train.is_empty() {
            return Err(Error::config(
                "mixer-train",
                "name at least one training distribution",
            ));
        }
        if self.resamples == 0 {
            return Err(Error::config(
                "resamples",
                "at least one bootstrap resample",
            ));
        }
        // One evaluated env each, before any training: its state, parameters and slot, the
        // observations and every sub-policy's actions, its measurement row and its UKF lane
        // (f64 mean, covariance and 11 sigma points of 5 parameters).
        use crate::envs::assist::{Params, State, OBS_DIM};
        let per_env = std::mem::size_of::<State>()
            + std::mem::size_of::<Params>()
            + 64
            + 4 * (3 * OBS_DIM + crate::envs::assist::model::MEASURE_DIM + 4 * 7)
            + 8 * (5 + 25 + 11 * 5);
        crate::gpu::context::check_alloc(
            "episodes",
            &format!("{} evaluation envs", self.episodes),
            (self.episodes as u64).saturating_mul(per_env as u64),
            crate::gpu::context::Memory::Host,
        )?;
        if self.settings.is_empty() {
            return Err(Error::config("settings", "no setting to run"));
        }
        crate::sysid::check_sigma("noisy_sigma", self.noisy_sigma)?;
        for s in &self.settings {
            if s.sub_steps == 0 || s.mixer_steps == 0 {
                return Err(Error::config(
                    "steps",
                    "every training budget must be positive",
                ));
            }
        }
        self.spm.validate()
    }

    /// The mixers a setting trains: every one asked for in co-optimisation; robot-only, a
    /// second, smaller table, only the first in quick mode.
    pub fn mixers_of(&self, s: &SettingOptions) -> Vec<MixerKind> {
        if self.quick && s.mode == Mode::RobotOnly {
            self.mixers[..1].to_vec()
        } else {
            self.mixers.clone()
        }
    }
}

pub fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::CoOptimisation => "co_optimisation",
        Mode::RobotOnly => "robot_only",
    }
}

/// The assist env of a setting under an impairment condition.
pub fn env_config(mode: Mode, imp: Impairment) -> AssistConfig {
    AssistConfig {
        mode,
        ..AssistConfig::default().with_impairment(imp)
    }
}

/// The training seed of run `offset` (sub-policy i: i, mixer: 10, DR: 20, ξ̂-conditioned:
/// 30) for training seed `k`.
pub fn train_seed(opts: &BlendOptions, k: usize, offset: u64) -> u64 {
    opts.seed + offset + 1000 * k as u64
}

/// A PPO run of the study on the assist preset's recipe.
fn ppo_config(opts: &BlendOptions, env: AssistConfig, steps: u64, seed: u64) -> PpoConfig {
    let mut c = PpoConfig::preset(EnvName::Assist);
    c.env = EnvConfig::Assist(env);
    c.num_envs = opts.train_envs;
    c.total_steps = steps;
    c.seed = seed;
    c
}

/// One training run of the study, as the report reads it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainedRun {
    pub setting: String,
    /// `sub_weakness`, `mixer_linear`, `domain_randomization`, `xi_conditioned`, …
    pub name: String,
    /// `sub-policy`, `mixer`, `domain randomization` or `xi-conditioned`.
    pub role: String,
    pub dir: PathBuf,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Per update: (env steps, training wall s, mean episodic return, mean scratches per
    /// finished episode).
    pub curve: Vec<(u64, f64, f64, f64)>,
    /// The training seed's index.
    #[serde(default)]
    pub seed: usize,
    /// What a mixer or a baseline compared with it trained on.
    #[serde(default)]
    pub mixer_train: Option<MixerTrain>,
    #[serde(default)]
    pub mixer: Option<MixerKind>,
}

impl TrainedRun {
    fn of(job: &Job, setting: &str) -> Result<Self> {
        let ck = Checkpoint::load(&job.dir)?;
        let curve = ck
            .state
            .history
            .iter()
            .map(|m| {
                let scratches = m.episodic_metric * m.episodic_length;
                (m.global_step, m.time_s, m.episodic_return, scratches)
            })
            // Updates in which no episode finished have no return to plot.
            .filter(|p| p.2.is_finite() && p.3.is_finite())
            .collect();
        Ok(Self {
            setting: setting.into(),
            name: job.name.clone(),
            role: job.role.into(),
            dir: job.dir.clone(),
            env_steps: ck.state.global_step,
            wall_seconds: ck.state.time_s,
            curve,
            seed: job.seed,
            mixer_train: job.dist,
            mixer: job.mixer,
        })
    }
}

/// Trains `config` into `dir` with batches from `make`, or continues it there, or (already
/// finished) only reads it.
fn train_cached(
    config: PpoConfig,
    dir: &Path,
    make: Option<&dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>>>,
    on_update: &mut dyn FnMut(usize, usize),
) -> Result<()> {
    let resume =
        dir.join("config.json").is_file() || dir.join(crate::ppo::CHECKPOINT_FILE).exists();
    if resume {
        if let Ok(ck) = Checkpoint::load(dir) {
            if ck.state.update >= ck.state.config.num_updates() {
                return Ok(());
            }
        }
    }
    let mut cb = |m: &crate::ppo::UpdateMetrics, total: usize| on_update(m.update, total);
    match make {
        Some(make) => train_on(config, dir, resume, make, &mut cb)?,
        None => train(config, dir, resume, None, &mut cb)?,
    };
    Ok(())
}

/// The PPO run of sub-policy `i` (impairment `imp`) of training seed `k`: the preset's
/// distribution of that impairment, or with `sub_fixed` its [`fixed_value`]; the others
/// off.
fn sub_config(
    opts: &BlendOptions,
    s: &SettingOptions,
    i: usize,
    imp: Impairment,
    k: usize,
) -> Result<PpoConfig> {
    let mut env = env_config(s.mode, imp);
    if opts.sub_fixed {
        for (name, v) in fixed_value(imp) {
            env.params.set(name, Dist::Fixed { value: v })?;
        }
    }
    Ok(ppo_config(
        opts,
        env,
        s.sub_steps,
        train_seed(opts, k, i as u64),
    ))
}

/// The true-ξ source the mixer trains on.
fn true_xi(env: &dyn VecEnv) -> Result<Box<dyn Estimator>> {
    Ok(Box::new(Oracle::new(env, &NAMES, 0.0, 0, 0)?))
}

/// A training batch of `c` on distribution `dist` (the config's own general condition, or
/// the four conditions drawn per episode).
fn train_batch(c: &PpoConfig, dist: MixerTrain, mode: Mode) -> Result<Box<dyn VecEnv>> {
    let inner = crate::ppo::train::make_env(c, c.num_envs, c.desync, None)?;
    Ok(match dist {
        MixerTrain::General => inner,
        MixerTrain::Mixture => Box::new(MixtureEnv::new(inner, mixture_conditions(mode))?),
    })
}

/// One training seed's runs of a setting.
struct SeedRuns {
    /// (impairment, run dir) in the bank's order.
    subs: Vec<(String, PathBuf)>,
    mixers: Vec<(MixerTrain, MixerKind, PathBuf)>,
    /// (distribution, method name, run dir) of the domain-randomisation policies.
    dr: Vec<(MixerTrain, String, PathBuf)>,
    xi: Vec<(MixerTrain, PathBuf)>,
}

/// A setting's trained policies.
struct Trained {
    seeds: Vec<SeedRuns>,
    runs: Vec<TrainedRun>,
}

/// How a setting's training run makes its batches (`None`: the config's own env).
type MakeEnv<'a> = Box<dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>> + Sync + 'a>;

/// A training run to do (or find done).
struct Job<'a> {
    name: String,
    role: &'static str,
    config: PpoConfig,
    dir: PathBuf,
    make: Option<MakeEnv<'a>>,
    /// Jobs that must finish first (a mixer's sub-policies).
    deps: Vec<usize>,
    seed: usize,
    dist: Option<MixerTrain>,
    mixer: Option<MixerKind>,
}

/// What the training threads share: which jobs are taken and done.
struct Board {
    taken: Vec<bool>,
    done: Vec<bool>,
    failed: bool,
}

/// Trains `jobs` on as many threads as the machine has cores (each PPO run is mostly
/// serial: its update and its 256-env rollout); a thread takes the first job not taken
/// whose dependencies are done. Every run is a function of its config alone, so the
/// results do not depend on the scheduling.
fn train_all(
    jobs: &[Job],
    setting: &str,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<()> {
    use std::sync::{Condvar, Mutex};
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(jobs.len())
        .max(1);
    let board = Mutex::new(Board {
        taken: vec![false; jobs.len()],
        done: vec![false; jobs.len()],
        failed: false,
    });
    let changed = Condvar::new();
    let poisoned = || Error::config("blend", "a training thread panicked");
    let work = || -> Result<()> {
        loop {
            let i = {
                let mut b = board.lock().map_err(|_| poisoned())?;
                loop {
                    if b.failed {
                        return Ok(());
                    }
                    let ready = (0..jobs.len())
                        .find(|&i| !b.taken[i] && jobs[i].deps.iter().all(|&d| b.done[d]));
                    if let Some(i) = ready {
                        b.taken[i] = true;
                        break i;
                    }
                    if b.taken.iter().all(|&t| t) {
                        return Ok(());
                    }
                    b = changed.wait(b).map_err(|_| poisoned())?;
                }
            };
            let job = &jobs[i];
            let what = format!("{setting}: train {} (seed {})", job.name, job.seed);
            let make = job
                .make
                .as_ref()
                .map(|m| m.as_ref() as &dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>>);
            let done = train_cached(job.config.clone(), &job.dir, make, &mut |u, n| {
                progress(&what, u, n)
            });
            let mut b = board.lock().map_err(|_| poisoned())?;
            b.failed |= done.is_err();
            b.done[i] = done.is_ok();
            changed.notify_all();
            done?;
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers).map(|_| scope.spawn(work)).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(poisoned())))
            .collect::<Result<Vec<()>>>()
    })?;
    Ok(())
}

/// Trains (or finds) every policy of one setting, for every training seed: the
/// sub-policies, the baselines on each training distribution, and each mixer once its
/// seed's sub-policies are done; seed by seed, the longest runs first.
fn train_setting(
    opts: &BlendOptions,
    s: &SettingOptions,
    dir: &Path,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<Trained> {
    let setting = mode_name(s.mode);
    let mode = s.mode;
    let pol = dir.join("policies");
    let run_dir = |name: &str, key: &str| pol.join(format!("{setting}_{name}-{key}"));
    let general = env_config(s.mode, Impairment::General);
    let bank_spec = EnvConfig::Assist(general.clone()).spec()?;
    // The pipeline's budget as trained: each run rounds its steps up to whole updates.
    let rounded = |steps: u64| ppo_config(opts, general.clone(), steps, 0).num_updates() as u64;
    let per_update = (opts.train_envs * PpoConfig::preset(EnvName::Assist).steps_per_env) as u64;
    let total =
        (rounded(s.sub_steps) * SUB_IMPAIRMENTS.len() as u64 + rounded(s.mixer_steps)) * per_update;
    let mut jobs: Vec<Job> = Vec::new();
    let mut seeds = Vec::new();
    let mixers = opts.mixers_of(s);
    for k in 0..opts.seeds {
        let mut subs = Vec::new();
        let mut sub_keys = Vec::new();
        let mut deps = Vec::new();
        for (i, &imp) in SUB_IMPAIRMENTS.iter().enumerate() {
            let config = sub_config(opts, s, i, imp, k)?;
            let key = key_of(&config)?;
            let name = format!("sub_{}", imp.as_str());
            let d = run_dir(&name, &key);
            subs.push((imp.as_str().to_string(), d.clone()));
            deps.push(jobs.len());
            jobs.push(Job {
                name,
                role: "sub-policy",
                config,
                dir: d,
                make: None,
                deps: Vec::new(),
                seed: k,
                dist: None,
                mixer: None,
            });
            sub_keys.push(key);
        }
        let mut runs = SeedRuns {
            subs: subs.clone(),
            mixers: Vec::new(),
            dr: Vec::new(),
            xi: Vec::new(),
        };
        for &dist in &opts.mixer_train {
            // The general distribution keeps the keys its runs had before mixtures existed.
            let tagged = |config: &PpoConfig| -> Result<String> {
                match dist {
                    MixerTrain::General => key_of(config),
                    MixerTrain::Mixture => key_of(&(config, dist)),
                }
            };
            let suffix = match dist {
                MixerTrain::General => String::new(),
                MixerTrain::Mixture => "_mixture".to_string(),
            };
            for (label, steps) in [
                ("domain_randomization", total),
                ("domain_randomization_mixer_budget", s.mixer_steps),
            ] {
                let config = ppo_config(opts, general.clone(), steps, train_seed(opts, k, 20));
                let d = run_dir(&format!("{label}{suffix}_s{k}"), &tagged(&config)?);
                runs.dr.push((dist, label.to_string(), d.clone()));
                jobs.push(Job {
                    name: label.into(),
                    role: "domain randomization",
                    config,
                    dir: d,
                    make: match dist {
                        MixerTrain::General => None,
                        MixerTrain::Mixture => {
                            Some(Box::new(move |c: &PpoConfig| train_batch(c, dist, mode)))
                        }
                    },
                    deps: Vec::new(),
                    seed: k,
                    dist: Some(dist),
                    mixer: None,
                });
            }
            let config = ppo_config(opts, general.clone(), total, train_seed(opts, k, 30));
            let key = key_of(&(&config, "xi_conditioned", dist))?;
            let d = run_dir(&format!("xi_conditioned{suffix}_s{k}"), &key);
            runs.xi.push((dist, d.clone()));
            jobs.push(Job {
                name: "xi_conditioned".into(),
                role: "xi-conditioned",
                config,
                dir: d,
                make: Some(Box::new(move |c: &PpoConfig| {
                    let inner = train_batch(c, dist, mode)?;
                    let est = true_xi(inner.as_ref())?;
                    Ok(Box::new(XiEnv::new(inner, est)?) as Box<dyn VecEnv>)
                })),
                deps: Vec::new(),
                seed: k,
                dist: Some(dist),
                mixer: None,
            });
            for &kind in &mixers {
                let config = ppo_config(
                    opts,
                    general.clone(),
                    s.mixer_steps,
                    train_seed(opts, k, 10),
                );
                // The linear mixer on the general condition keeps the key it had alone.
                let key = match (kind, dist) {
                    (MixerKind::Linear, MixerTrain::General) => key_of(&(&config, &sub_keys))?,
                    _ => key_of(&(&config, &sub_keys, kind, dist))?,
                };
                let label = format!("mixer_{kind}");
                let d = run_dir(&format!("{label}{suffix}_s{k}"), &key);
                runs.mixers.push((dist, kind, d.clone()));
                let subs = subs.clone();
                let bank_spec = bank_spec.clone();
                jobs.push(Job {
                    name: label,
                    role: "mixer",
                    config,
                    dir: d,
                    make: Some(Box::new(move |c: &PpoConfig| {
                        let inner = train_batch(c, dist, mode)?;
                        let bank = PolicyBank::load(&subs, &bank_spec)?;
                        let est = true_xi(inner.as_ref())?;
                        Ok(Box::new(BlendEnv::with_mixer(inner, bank, est, kind)?)
                            as Box<dyn VecEnv>)
                    })),
                    deps: deps.clone(),
                    seed: k,
                    dist: Some(dist),
                    mixer: Some(kind),
                });
            }
        }
        seeds.push(runs);
    }
    // Seed by seed, the longest first within a seed (the scheduler takes the first ready
    // job): an interrupted run has its first seeds whole, and a rerun with fewer seeds
    // finds them trained.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by_key(|&i| (jobs[i].seed, std::cmp::Reverse(jobs[i].config.total_steps)));
    let mut rank = vec![0; jobs.len()];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r;
    }
    let mut slots: Vec<Option<Job>> = jobs.into_iter().map(Some).collect();
    let mut sorted: Vec<Job> = order
        .iter()
        .map(|&i| slots[i].take().expect("each job once"))
        .collect();
    for j in &mut sorted {
        j.deps = j.deps.iter().map(|&d| rank[d]).collect();
    }
    train_all(&sorted, setting, progress)?;
    let mut runs = Vec::new();
    for j in &sorted {
        runs.push(TrainedRun::of(j, setting)?);
    }
    // Seed by seed; sub-policies first in the saved record (the report lays them end to
    // end).
    runs.sort_by_key(|r| {
        (
            r.seed,
            match r.role.as_str() {
                "sub-policy" => 0,
                "mixer" => 1,
                _ => 2,
            },
        )
    });
    Ok(Trained { seeds, runs })
}

/// One evaluation episode (a row of `episodes.csv`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpisodeRow {
    pub setting: String,
    pub condition: String,
    pub method: String,
    pub episode: usize,
    pub seed: u64,
    pub scratches: f64,
    #[serde(rename = "return")]
    pub ret: f64,
    /// The training seed's index (0 for the scripted controller).
    #[serde(default)]
    pub train_seed: usize,
    /// The training distribution of a mixer or of a baseline compared with it (empty for
    /// the sub-policies, the oracle selector and the scripted controller).
    #[serde(default)]
    pub mixer_train: String,
}

/// One (setting, training distribution, condition, method) of `summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SummaryRow {
    pub setting: String,
    pub condition: String,
    pub method: String,
    /// Mean over every training seed's episodes.
    pub mean_scratches: f64,
    /// Standard deviation over those episodes.
    pub std_scratches: f64,
    pub success_rate: f64,
    pub mean_return: f64,
    /// Evaluation episodes per training seed.
    pub episodes: usize,
    /// Env steps of training behind one seed of the method (sub-policies + mixer for a
    /// blend).
    pub env_steps: u64,
    /// Training wall time behind one seed of the method, s (mean over the seeds).
    pub train_seconds: f64,
    /// The mixer of a blend.
    #[serde(default)]
    pub mixer: Option<MixerKind>,
    /// What a mixer (or a baseline compared with it) trained on.
    #[serde(default)]
    pub mixer_train: Option<MixerTrain>,
    /// Training seeds behind the row.
    #[serde(default = "one")]
    pub seeds: usize,
    /// 95 % bootstrap interval of `mean_scratches` over seeds and episodes.
    #[serde(default)]
    pub ci_low: f64,
    #[serde(default)]
    pub ci_high: f64,
    /// Mean scratches of each training seed.
    #[serde(default)]
    pub seed_means: Vec<f64>,
}

/// A summary row of the `rows` of one cell (every seed's episodes), with its interval.
fn summarise(
    rows: &[EpisodeRow],
    env_steps: u64,
    train_seconds: f64,
    mixer: Option<MixerKind>,
    resamples: usize,
) -> SummaryRow {
    let n = rows.len().max(1) as f64;
    let s: Vec<f64> = rows.iter().map(|r| r.scratches).collect();
    let mean = s.iter().sum::<f64>() / n;
    let var = s.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    let mut by_seed: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for r in rows {
        by_seed.entry(r.train_seed).or_default().push(r.scratches);
    }
    let groups: Vec<Vec<f64>> = by_seed.into_values().collect();
    let first = &rows[0];
    let name = format!(
        "{}/{}/{}/{}",
        first.setting, first.mixer_train, first.condition, first.method
    );
    let ci = hierarchical(&groups, resamples, 0.95, seed_of(&name));
    SummaryRow {
        setting: first.setting.clone(),
        condition: first.condition.clone(),
        method: first.method.clone(),
        mean_scratches: mean,
        std_scratches: var.sqrt(),
        success_rate: s.iter().filter(|&&x| x >= SUCCESS_SCRATCHES as f64).count() as f64 / n,
        mean_return: rows.iter().map(|r| r.ret).sum::<f64>() / n,
        episodes: groups.first().map_or(0, |g| g.len()),
        env_steps,
        train_seconds,
        mixer,
        mixer_train: first.mixer_train.parse().ok(),
        seeds: groups.len(),
        ci_low: ci.low,
        ci_high: ci.high,
        seed_means: groups
            .iter()
            .map(|g| g.iter().sum::<f64>() / g.len().max(1) as f64)
            .collect(),
    }
}

/// A mixer's weights over ξ grids (one parameter varied, the others unimpaired), each the
/// mean over an episode's steps and a few envs (a state-dependent mixer's weights move).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WeightCurve {
    pub setting: String,
    /// `strength`, `limit_scale` or `tremor` (all three joints at once, degrees).
    pub axis: String,
    pub values: Vec<f64>,
    /// Per sub-policy (name, weight at each value).
    pub weights: Vec<(String, Vec<f64>)>,
    #[serde(default)]
    pub mixer: Option<MixerKind>,
    #[serde(default)]
    pub mixer_train: Option<MixerTrain>,
}

/// A state-dependent mixer's weights against time in one episode of the general condition.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WeightTrace {
    pub setting: String,
    pub mixer: MixerKind,
    pub mixer_train: MixerTrain,
    /// The episode's ξ (strength, limit scale, tremor1..3).
    pub xi: Vec<f64>,
    /// Time at the end of each step, s.
    pub t: Vec<f64>,
    /// Per sub-policy (name, weight at each step).
    pub weights: Vec<(String, Vec<f64>)>,
    /// Tool–itch distance after each step, m.
    pub distance: Vec<f64>,
    /// Steps with a scratch.
    pub scratches: Vec<usize>,
}

/// Everything the study saved; the report is made from it.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct BlendResults {
    pub adapter: String,
    pub options: Option<BlendOptions>,
    pub summary: Vec<SummaryRow>,
    pub training: Vec<TrainedRun>,
    pub weights: Vec<WeightCurve>,
    #[serde(default)]
    pub weight_traces: Vec<WeightTrace>,
    pub spm_training_seconds: Option<f64>,
    pub eval_wall_seconds: f64,
    /// Whole run (training, SPM, evaluation) wall time of the process that finished it, s.
    pub wall_seconds: f64,
    /// Training wall time of this process (all settings), s.
    #[serde(default)]
    pub train_wall_seconds: f64,
}

/// Who acts in an evaluated method.
enum Actor<'a> {
    Scripted,
    Policy(&'a Policy),
    Blend {
        mixer: &'a Policy,
        kind: MixerKind,
        source: Method,
        subs: &'a [(String, PathBuf)],
    },
    Xi {
        policy: &'a Policy,
        source: Method,
    },
}

impl Actor<'_> {
    fn source(&self) -> Option<Method> {
        match self {
            Actor::Blend { source, .. } | Actor::Xi { source, .. } => Some(*source),
            _ => None,
        }
    }
}

/// The estimator `source` over an evaluation batch.
fn estimator_for(
    source: Method,
    env: &mut dyn VecEnv,
    consts: &crate::envs::assist::model::Consts,
    noise: AssistNoise,
    opts: &BlendOptions,
    seed: u64,
    spm: Option<&Rc<SpmModel>>,
) -> Result<Box<dyn Estimator>> {
    Ok(match source {
        Method::Oracle => true_xi(env)?,
        Method::Noisy => Box::new(Oracle::new(env, &NAMES, opts.noisy_sigma, seed, 0)?),
        Method::Ukf => Box::new(AssistUkf::new(
            env,
            *consts,
            AssistUkfConfig::default(),
            noise,
        )?),
        Method::Spm => {
            let model = spm.ok_or_else(|| Error::config("spm", "no SPM was trained"))?;
            Box::new(Spm::new(env, model.clone())?)
        }
        Method::Pf => Box::new(AssistPf::new(
            env,
            *consts,
            AssistPfConfig::default(),
            noise,
            seed,
            0,
        )?),
    })
}

/// Runs one episode per env of `cond` under `actor`.
#[allow(clippy::too_many_arguments)]
fn evaluate(
    backend: &Backend,
    opts: &BlendOptions,
    mode: Mode,
    cond: Impairment,
    seed: u64,
    actor: &Actor,
    spm: Option<&Rc<SpmModel>>,
) -> Result<Vec<(f64, f64)>> {
    let n = opts.episodes;
    let mut cfg = env_config(mode, cond);
    if matches!(actor, Actor::Scripted) {
        cfg.scripted = Some(Scripted::default());
    }
    let noise = AssistNoise::default();
    let source = actor.source();
    let measuring = matches!(source, Some(Method::Ukf | Method::Pf | Method::Spm));
    let model = Assist::new(cfg)?;
    let consts = model.consts;
    // On a wgpu batch the UKF runs inside the step kernel and needs no recorded rows.
    let filter = match source {
        Some(Method::Ukf) => {
            AssistUkf::fused_filter_for(backend, &consts, &AssistUkfConfig::default(), noise)?
        }
        _ => None,
    };
    let run_opts = if measuring {
        RunnerOptions {
            measure_steps: if filter.is_some() { 0 } else { 1 },
            measure_sigma: noise.measure_sigma(),
            filter,
            ..RunnerOptions::default()
        }
    } else {
        RunnerOptions::default()
    };
    let mut env = make_vec_env(model, n, backend, run_opts)?;
    let ad = env.spec().action_dim();
    match actor {
        Actor::Blend {
            kind, source, subs, ..
        } => {
            let spec = env.spec().clone();
            let bank = PolicyBank::load(subs, &spec)?;
            let est = estimator_for(*source, env.as_mut(), &consts, noise, opts, seed, spm)?;
            env = Box::new(BlendEnv::with_mixer(env, bank, est, *kind)?);
        }
        Actor::Xi { source, .. } => {
            let est = estimator_for(*source, env.as_mut(), &consts, noise, opts, seed, spm)?;
            env = Box::new(XiEnv::new(env, est)?);
        }
        _ => {}
    }
    // A blend's batch observes ξ̂ (and s) and takes the mixer's action.
    let act = |obs: &[f32]| -> Result<Vec<f32>> {
        match actor {
            Actor::Scripted => Ok(vec![0.0; n * ad]),
            Actor::Policy(p) => p.act(obs),
            Actor::Blend { mixer, .. } => mixer.act(obs),
            Actor::Xi { policy, .. } => policy.act(obs),
        }
    };
    let ends = first_episodes(
        env.as_mut(),
        seed,
        Acting::Observing(&act),
        "blend evaluation",
    )?;
    Ok(ends
        .iter()
        .map(|e| (e.metric_sum as f64, e.episode_return as f64))
        .collect())
}

/// The policy of a trained run, for `spec`'s env (a mixer: its blend batch's spec).
fn policy_of(dir: &Path, spec: crate::engine::EnvSpec) -> Result<Policy> {
    let ck = Checkpoint::load(dir)?;
    Policy::from_checkpoint(&ck, spec).map_err(|e| Error::Checkpoint {
        path: dir.display().to_string(),
        msg: e.to_string(),
    })
}

/// One env of the setting's general condition on the CPU.
fn one_env(mode: Mode) -> Result<Box<dyn VecEnv>> {
    make_vec_env(
        Assist::new(env_config(mode, Impairment::General))?,
        1,
        &Backend::Cpu,
        RunnerOptions::default(),
    )
}

/// The spec of mixer `kind`'s batch over the bank `subs`.
fn mixer_spec(
    mode: Mode,
    subs: &[(String, PathBuf)],
    kind: MixerKind,
) -> Result<crate::engine::EnvSpec> {
    let inner = one_env(mode)?;
    let bank = PolicyBank::load(subs, inner.spec())?;
    let est = true_xi(inner.as_ref())?;
    Ok(BlendEnv::with_mixer(inner, bank, est, kind)?.spec().clone())
}

/// The ξ̂-conditioned policy's spec.
fn xi_spec(mode: Mode) -> Result<crate::engine::EnvSpec> {
    let inner = one_env(mode)?;
    let est = true_xi(inner.as_ref())?;
    Ok(XiEnv::new(inner, est)?.spec().clone())
}

/// Agent steps per episode of the setting's env.
fn episode_steps(mode: Mode) -> usize {
    env_config(mode, Impairment::General).episode_steps as usize
}

/// Envs per ξ grid point in [`weight_curves`].
const WEIGHT_REPS: usize = 4;

/// A mixer's weights along each ξ axis (the others unimpaired), each the mean over one
/// episode's 200 steps and [`WEIGHT_REPS`] envs, with the true ξ.
fn weight_curves(
    setting: &str,
    mode: Mode,
    subs: &[(String, PathBuf)],
    mixer: &Policy,
    kind: MixerKind,
    dist: MixerTrain,
    seed: u64,
) -> Result<Vec<WeightCurve>> {
    let axes: [(&str, Vec<f64>); 3] = [
        (
            "strength",
            (0..=19).map(|i| 0.05 + 0.05 * i as f64).collect(),
        ),
        (
            "limit_scale",
            (0..=18).map(|i| 0.1 + 0.05 * i as f64).collect(),
        ),
        ("tremor", (0..=15).map(|i| i as f64).collect()),
    ];
    let mut rows: Vec<Vec<f32>> = Vec::new();
    for (axis, values) in &axes {
        for &v in values {
            rows.push(match *axis {
                "strength" => vec![v as f32, 1.0, 0.0, 0.0, 0.0],
                "limit_scale" => vec![1.0, v as f32, 0.0, 0.0, 0.0],
                _ => {
                    let a = (v as f32).to_radians();
                    vec![1.0, 1.0, a, a, a]
                }
            });
        }
    }
    let r = rows.len();
    let mut cfg = env_config(mode, Impairment::General);
    cfg.params.set_table(Table {
        columns: NAMES.iter().map(|s| s.to_string()).collect(),
        rows,
    })?;
    let inner = make_vec_env(
        Assist::new(cfg)?,
        r * WEIGHT_REPS,
        &Backend::Cpu,
        RunnerOptions::default(),
    )?;
    let bank = PolicyBank::load(subs, inner.spec())?;
    let k = bank.len();
    let names = bank.names().to_vec();
    let est = true_xi(inner.as_ref())?;
    let mut env = BlendEnv::with_mixer(inner, bank, est, kind)?;
    let mut obs = env.reset(seed)?;
    let steps = episode_steps(mode);
    let mut sum = vec![0.0f64; r * k];
    for _ in 0..steps {
        let batch = env.step(&mixer.act(&obs)?)?;
        for (e, w) in env.weights().chunks(k).enumerate() {
            for (i, x) in w.iter().enumerate() {
                sum[(e % r) * k + i] += *x as f64;
            }
        }
        obs = batch.obs;
    }
    let count = (steps * WEIGHT_REPS) as f64;
    let mut out = Vec::new();
    let mut row0 = 0;
    for (axis, values) in axes {
        out.push(WeightCurve {
            setting: setting.into(),
            axis: axis.into(),
            weights: names
                .iter()
                .enumerate()
                .map(|(i, name)| {
                    let col = (0..values.len())
                        .map(|v| sum[(row0 + v) * k + i] / count)
                        .collect();
                    (name.clone(), col)
                })
                .collect(),
            values: values.clone(),
            mixer: Some(kind),
            mixer_train: Some(dist),
        });
        row0 += values.len();
    }
    Ok(out)
}

/// A mixer's weights, the tool–itch distance and the scratches at every step of env 0's
/// first episode of the general condition (the evaluation's envs and seed), true ξ.
#[allow(clippy::too_many_arguments)]
fn weight_trace(
    setting: &str,
    mode: Mode,
    subs: &[(String, PathBuf)],
    mixer: &Policy,
    kind: MixerKind,
    dist: MixerTrain,
    seed: u64,
) -> Result<WeightTrace> {
    let n = 8;
    let inner = make_vec_env(
        Assist::new(env_config(mode, Impairment::General))?,
        n,
        &Backend::Cpu,
        RunnerOptions {
            trace_envs: 1,
            trace_steps: 1,
            ..RunnerOptions::default()
        },
    )?;
    let col = |name: &str| {
        inner
            .spec()
            .trace
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| Error::config("trace", format!("the assist trace has no `{name}`")))
    };
    let (dist_col, scratch_col, t_col) = (col("distance")?, col("scratch")?, col("t")?);
    let bank = PolicyBank::load(subs, inner.spec())?;
    let names = bank.names().to_vec();
    let est = true_xi(inner.as_ref())?;
    let mut env = BlendEnv::with_mixer(inner, bank, est, kind)?;
    let mut obs = env.reset(seed)?;
    let xi: Vec<f64> = env.xi()?[..NAMES.len()].iter().map(|&x| x as f64).collect();
    let mut tr = WeightTrace {
        setting: setting.into(),
        mixer: kind,
        mixer_train: dist,
        xi,
        t: Vec::new(),
        weights: names.iter().map(|n| (n.clone(), Vec::new())).collect(),
        distance: Vec::new(),
        scratches: Vec::new(),
    };
    for step in 0..episode_steps(mode) {
        let batch = env.step(&mixer.act(&obs)?)?;
        let trace = env.trace()?;
        for (i, (_, w)) in tr.weights.iter_mut().enumerate() {
            w.push(env.weights()[i] as f64);
        }
        tr.t.push(trace[t_col] as f64);
        tr.distance.push(trace[dist_col] as f64);
        if trace[scratch_col] > 0.5 {
            tr.scratches.push(step);
        }
        if batch.ended.iter().any(|e| e.env == 0) {
            break;
        }
        obs = batch.obs;
    }
    Ok(tr)
}

/// Trains the SPM on the identification driver (general condition, scripted robot and human
/// excitation in co-optimisation mode), on its own seed.
fn train_spm(opts: &BlendOptions, backend: &Backend) -> Result<Rc<SpmModel>> {
    let spec = IdentifySpec {
        env: EnvName::Assist,
        methods: vec![Method::Spm],
        envs: opts.spm.train_envs,
        seconds: 20.0,
        seed: opts.seed ^ 0x5b,
        impairment: Impairment::General,
        spm: opts.spm.clone(),
        ..IdentifySpec::default()
    };
    crate::app::identify::train_spm(&spec, backend)
}

/// The loaded policies of one training seed.
struct SeedPolicies {
    subs: Vec<(String, Policy)>,
    mixers: Vec<(MixerTrain, MixerKind, Policy)>,
    dr: Vec<(MixerTrain, String, Policy)>,
    xi: Vec<(MixerTrain, Policy)>,
}

/// One evaluated method: its actor and the runs behind it for each training seed.
struct Entry<'a> {
    name: String,
    dist: Option<MixerTrain>,
    mixer: Option<MixerKind>,
    seeds: Vec<(Actor<'a>, Vec<PathBuf>)>,
    env_steps: u64,
    train_seconds: f64,
}

/// Runs the whole study into `dir` and regenerates its report. `progress(what, done, total)`.
pub fn run_blend(
    backend: &Backend,
    opts: &BlendOptions,
    dir: &Path,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<BlendResults> {
    opts.validate()?;
    let started = Instant::now();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    let _lock = crate::report::lock::DirLock::acquire(dir)?;
    let partial = Partial::open(dir)?;
    let mut results = BlendResults {
        adapter: backend.name(),
        options: Some(opts.clone()),
        ..BlendResults::default()
    };
    let mut episodes = Vec::new();
    let mut spm: Option<Rc<SpmModel>> = None;
    for s in &opts.settings {
        let setting = mode_name(s.mode);
        let t_train = Instant::now();
        let t = train_setting(opts, s, dir, progress)?;
        results.train_wall_seconds += t_train.elapsed().as_secs_f64();
        let run_of = |d: &Path| t.runs.iter().find(|r| r.dir == d).expect("trained above");
        let espec = EnvConfig::Assist(env_config(s.mode, Impairment::General)).spec()?;
        let xspec = xi_spec(s.mode)?;
        let mut loaded: Vec<SeedPolicies> = Vec::new();
        for runs in &t.seeds {
            let mut mixers = Vec::new();
            for (d, kind, path) in &runs.mixers {
                let spec = mixer_spec(s.mode, &runs.subs, *kind)?;
                mixers.push((*d, *kind, policy_of(path, spec)?));
            }
            loaded.push(SeedPolicies {
                subs: runs
                    .subs
                    .iter()
                    .map(|(n, d)| Ok((format!("sub_{n}"), policy_of(d, espec.clone())?)))
                    .collect::<Result<_>>()?,
                mixers,
                dr: runs
                    .dr
                    .iter()
                    .map(|(d, n, p)| Ok((*d, n.clone(), policy_of(p, espec.clone())?)))
                    .collect::<Result<_>>()?,
                xi: runs
                    .xi
                    .iter()
                    .map(|(d, p)| Ok((*d, policy_of(p, xspec.clone())?)))
                    .collect::<Result<_>>()?,
            });
        }
        // The mixers' weights (training seed 0).
        let runs0 = &t.seeds[0];
        for (d, kind, m) in &loaded[0].mixers {
            let wseed = opts.seed + 10_000;
            results.weights.extend(weight_curves(
                setting,
                s.mode,
                &runs0.subs,
                m,
                *kind,
                *d,
                wseed,
            )?);
            if kind.sees_state() {
                results.weight_traces.push(weight_trace(
                    setting,
                    s.mode,
                    &runs0.subs,
                    m,
                    *kind,
                    *d,
                    wseed,
                )?);
            }
        }
        if s.estimators && spm.is_none() {
            let t0 = Instant::now();
            progress("train the SPM", 0, 1);
            spm = Some(train_spm(opts, backend)?);
            results.spm_training_seconds = Some(t0.elapsed().as_secs_f64());
        }
        // The budget behind a method: per seed, the mean wall time over the seeds.
        let mean_secs = |f: &dyn Fn(&SeedRuns) -> f64| -> f64 {
            t.seeds.iter().map(f).sum::<f64>() / t.seeds.len() as f64
        };
        let sub_steps =
            |r: &SeedRuns| -> u64 { r.subs.iter().map(|(_, d)| run_of(d).env_steps).sum() };
        let sub_secs =
            |r: &SeedRuns| -> f64 { r.subs.iter().map(|(_, d)| run_of(d).wall_seconds).sum() };
        let sources: Vec<(&str, Method)> = SOURCES
            .iter()
            .copied()
            .filter(|(_, m)| s.estimators || matches!(m, Method::Oracle | Method::Noisy))
            .collect();
        let mut entries: Vec<Entry> = Vec::new();
        for &dist in &opts.mixer_train {
            for kind in opts.mixers_of(s) {
                let dir_of = |r: &SeedRuns| -> PathBuf {
                    r.mixers
                        .iter()
                        .find(|(d, k, _)| *d == dist && *k == kind)
                        .map(|x| x.2.clone())
                        .expect("trained above")
                };
                let steps = sub_steps(&t.seeds[0]) + run_of(&dir_of(&t.seeds[0])).env_steps;
                let secs = mean_secs(&|r| sub_secs(r) + run_of(&dir_of(r)).wall_seconds);
                for &(src, source) in &sources {
                    let seeds = t
                        .seeds
                        .iter()
                        .zip(&loaded)
                        .map(|(r, l)| {
                            let mixer = l
                                .mixers
                                .iter()
                                .find(|(d, k, _)| *d == dist && *k == kind)
                                .map(|x| &x.2)
                                .expect("loaded above");
                            let mut dirs: Vec<PathBuf> =
                                r.subs.iter().map(|(_, d)| d.clone()).collect();
                            dirs.push(dir_of(r));
                            (
                                Actor::Blend {
                                    mixer,
                                    kind,
                                    source,
                                    subs: &r.subs,
                                },
                                dirs,
                            )
                        })
                        .collect();
                    entries.push(Entry {
                        name: format!("blend_{src}_{kind}"),
                        dist: Some(dist),
                        mixer: Some(kind),
                        seeds,
                        env_steps: steps,
                        train_seconds: secs,
                    });
                }
            }
            let xi_dir = |r: &SeedRuns| -> PathBuf {
                r.xi.iter()
                    .find(|(d, _)| *d == dist)
                    .map(|x| x.1.clone())
                    .expect("trained above")
            };
            for &(src, source) in &sources {
                entries.push(Entry {
                    name: format!("xi_conditioned_{src}"),
                    dist: Some(dist),
                    mixer: None,
                    seeds: t
                        .seeds
                        .iter()
                        .zip(&loaded)
                        .map(|(r, l)| {
                            let policy =
                                l.xi.iter()
                                    .find(|(d, _)| *d == dist)
                                    .map(|x| &x.1)
                                    .expect("loaded");
                            (Actor::Xi { policy, source }, vec![xi_dir(r)])
                        })
                        .collect(),
                    env_steps: run_of(&xi_dir(&t.seeds[0])).env_steps,
                    train_seconds: mean_secs(&|r| run_of(&xi_dir(r)).wall_seconds),
                });
            }
            for label in ["domain_randomization", "domain_randomization_mixer_budget"] {
                let dr_dir = |r: &SeedRuns| -> PathBuf {
                    r.dr.iter()
                        .find(|(d, n, _)| *d == dist && n == label)
                        .map(|x| x.2.clone())
                        .expect("trained above")
                };
                entries.push(Entry {
                    name: label.into(),
                    dist: Some(dist),
                    mixer: None,
                    seeds: t
                        .seeds
                        .iter()
                        .zip(&loaded)
                        .map(|(r, l)| {
                            let p =
                                l.dr.iter()
                                    .find(|(d, n, _)| *d == dist && n == label)
                                    .map(|x| &x.2)
                                    .expect("loaded");
                            (Actor::Policy(p), vec![dr_dir(r)])
                        })
                        .collect(),
                    env_steps: run_of(&dr_dir(&t.seeds[0])).env_steps,
                    train_seconds: mean_secs(&|r| run_of(&dr_dir(r)).wall_seconds),
                });
            }
        }
        for (i, imp) in SUB_IMPAIRMENTS.iter().enumerate() {
            entries.push(Entry {
                name: format!("sub_{}", imp.as_str()),
                dist: None,
                mixer: None,
                seeds: t
                    .seeds
                    .iter()
                    .zip(&loaded)
                    .map(|(r, l)| (Actor::Policy(&l.subs[i].1), vec![r.subs[i].1.clone()]))
                    .collect(),
                env_steps: run_of(&t.seeds[0].subs[i].1).env_steps,
                train_seconds: mean_secs(&|r| run_of(&r.subs[i].1).wall_seconds),
            });
        }
        entries.push(Entry {
            name: "scripted".into(),
            dist: None,
            mixer: None,
            seeds: vec![(Actor::Scripted, Vec::new())],
            env_steps: 0,
            train_seconds: 0.0,
        });
        let cells: usize = entries.iter().map(|e| e.seeds.len()).sum();
        let total = CONDITIONS.len() * cells;
        let t0 = Instant::now();
        // (distribution, condition, method) → that cell's rows over every seed.
        let mut by_cell: Vec<(usize, Vec<EpisodeRow>)> = Vec::new();
        let mut done = 0;
        for (ci, &cond) in CONDITIONS.iter().enumerate() {
            let seed = opts.seed + 10_000 + ci as u64;
            for (ei, entry) in entries.iter().enumerate() {
                let dist = entry.dist.map(|d| d.as_str()).unwrap_or("");
                let mut cell = Vec::new();
                for (k, (actor, dirs)) in entry.seeds.iter().enumerate() {
                    let what = format!(
                        "{setting}: evaluate {}{} seed {k} on {}",
                        entry.name,
                        entry.dist.map(|d| format!(" ({d})")).unwrap_or_default(),
                        cond.as_str()
                    );
                    progress(&what, done, total);
                    done += 1;
                    let source = actor.source();
                    // What determines the cell besides the condition and its envs: the runs
                    // behind it, what else its ξ̂ source depends on, and the adapter (the
                    // report names the one the rows came from).
                    let key = format!(
                        "blend_eval_{setting}_{dist}_{}_{}_s{k}_{}_{seed}_{}",
                        cond.as_str(),
                        entry.name,
                        opts.episodes,
                        key_of(&(
                            dirs.iter().map(|d| d.file_name()).collect::<Vec<_>>(),
                            (source == Some(Method::Noisy)).then_some(opts.noisy_sigma),
                            (source == Some(Method::Spm)).then_some(&opts.spm),
                            backend.name()
                        ))?
                    );
                    let path = partial.file(&key, "json");
                    let rows: Vec<EpisodeRow> = if path.exists() {
                        crate::report::read_json(&path)?
                    } else {
                        let out = evaluate(backend, opts, s.mode, cond, seed, actor, spm.as_ref())?;
                        let rows: Vec<EpisodeRow> = out
                            .into_iter()
                            .enumerate()
                            .map(|(e, (scratches, ret))| EpisodeRow {
                                setting: setting.into(),
                                condition: cond.as_str().into(),
                                method: entry.name.clone(),
                                episode: e,
                                seed,
                                scratches,
                                ret,
                                train_seed: k,
                                mixer_train: dist.into(),
                            })
                            .collect();
                        write_json(&path, &rows)?;
                        rows
                    };
                    cell.extend(rows);
                }
                by_cell.push((ei, cell));
            }
        }
        results.eval_wall_seconds += t0.elapsed().as_secs_f64();
        // The oracle selector: on each single-impairment condition that impairment's
        // sub-policy, on the general condition the sub-policy that scores most there (per
        // training seed; chosen on the evaluation itself, so a ceiling, not a method).
        let sub_rows = |cond: &str, sub: &str| -> Vec<EpisodeRow> {
            by_cell
                .iter()
                .filter(|(ei, c)| entries[*ei].name == sub && c[0].condition == cond)
                .flat_map(|(_, c)| c.clone())
                .collect()
        };
        let mut selector: Vec<Vec<EpisodeRow>> = Vec::new();
        for cond in CONDITIONS {
            let mut rows = Vec::new();
            for k in 0..opts.seeds {
                let pick = match cond {
                    Impairment::General => {
                        SUB_IMPAIRMENTS
                            .iter()
                            .map(|imp| {
                                let r: Vec<EpisodeRow> =
                                    sub_rows("general", &format!("sub_{}", imp.as_str()))
                                        .into_iter()
                                        .filter(|r| r.train_seed == k)
                                        .collect();
                                let m = r.iter().map(|x| x.scratches).sum::<f64>()
                                    / r.len().max(1) as f64;
                                (imp.as_str(), m)
                            })
                            .fold(
                                ("", f64::NEG_INFINITY),
                                |a, b| if b.1 > a.1 { b } else { a },
                            )
                            .0
                    }
                    c => c.as_str(),
                };
                rows.extend(
                    sub_rows(cond.as_str(), &format!("sub_{pick}"))
                        .into_iter()
                        .filter(|r| r.train_seed == k)
                        .map(|r| EpisodeRow {
                            method: "oracle_selector".into(),
                            ..r
                        }),
                );
            }
            selector.push(rows);
        }
        let bank_steps = sub_steps(&t.seeds[0]);
        let bank_secs = mean_secs(&sub_secs);
        for (ci, cond) in CONDITIONS.iter().enumerate() {
            for (ei, cell) in by_cell
                .iter()
                .filter(|(_, c)| c[0].condition == cond.as_str())
            {
                let e = &entries[*ei];
                results.summary.push(summarise(
                    cell,
                    e.env_steps,
                    e.train_seconds,
                    e.mixer,
                    opts.resamples,
                ));
                episodes.extend(cell.iter().cloned());
                if e.name == "sub_tremor" {
                    // Beside the sub-policies it is made of.
                    results.summary.push(summarise(
                        &selector[ci],
                        bank_steps,
                        bank_secs,
                        None,
                        opts.resamples,
                    ));
                    episodes.extend(selector[ci].iter().cloned());
                }
            }
        }
        results.training.extend(t.runs);
    }
    results.wall_seconds = started.elapsed().as_secs_f64();
    save(dir, &episodes, &results)?;
    regenerate_report(dir)
}

/// Regenerates the figures and the report from the results saved in `dir` (what a run and
/// `--report-only` both end with); returns those results.
pub fn regenerate_report(dir: &Path) -> Result<BlendResults> {
    let (episodes, results) = load(dir)?;
    super::blend_report::regenerate(dir, &episodes, &results)?;
    Ok(results)
}

/// Saves per-episode rows (CSV), the results (JSON) and the summary table (JSON).
pub fn save(dir: &Path, episodes: &[EpisodeRow], results: &BlendResults) -> Result<()> {
    let mut csv = Csv::new(&[
        "setting",
        "condition",
        "method",
        "episode",
        "seed",
        "scratches",
        "return",
        "train_seed",
        "mixer_train",
    ])?;
    for r in episodes {
        csv.row([
            r.setting.clone(),
            r.condition.clone(),
            r.method.clone(),
            r.episode.to_string(),
            r.seed.to_string(),
            r.scratches.to_string(),
            r.ret.to_string(),
            r.train_seed.to_string(),
            r.mixer_train.clone(),
        ])?;
    }
    csv.save(&dir.join("episodes.csv"))?;
    write_json(&dir.join("results.json"), results)?;
    write_json(&dir.join("summary.json"), &results.summary)
}

/// Reads what [`save`] wrote.
pub fn load(dir: &Path) -> Result<(Vec<EpisodeRow>, BlendResults)> {
    let results: BlendResults = crate::report::read_json(&dir.join("results.json"))?;
    let path = dir.join("episodes.csv");
    let bad = |msg: String| Error::Config {
        path: path.display().to_string(),
        msg,
    };
    let mut rd = csv::Reader::from_path(&path).map_err(|e| bad(e.to_string()))?;
    let episodes = rd
        .deserialize()
        .collect::<std::result::Result<Vec<EpisodeRow>, _>>()
        .map_err(|e| bad(e.to_string()))?;
    Ok((episodes, results))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dists(c: &PpoConfig) -> Vec<Dist> {
        let EnvConfig::Assist(a) = &c.env else {
            panic!("an assist config");
        };
        ["strength", "limit_scale", "tremor1", "tremor2", "tremor3"]
            .iter()
            .map(|n| a.params.dists()[a.params.index_of(n).expect("an assist parameter")].clone())
            .collect()
    }

    #[test]
    fn sub_policies_train_on_their_own_impairment_only() {
        let opts = BlendOptions::tiny();
        let s = &opts.settings[0];
        let fixed = |v: f32| Dist::Fixed { value: v };
        let off = [fixed(1.0), fixed(1.0), fixed(0.0), fixed(0.0), fixed(0.0)];
        for (i, imp) in SUB_IMPAIRMENTS.into_iter().enumerate() {
            let preset = dists(&sub_config(&opts, s, i, imp, 0).unwrap());
            let want = dists(&ppo_config(&opts, env_config(s.mode, imp), 1, 0));
            assert_eq!(preset, want);
            let at_one = dists(
                &sub_config(
                    &BlendOptions {
                        sub_fixed: true,
                        ..opts.clone()
                    },
                    s,
                    i,
                    imp,
                    0,
                )
                .unwrap(),
            );
            let moved: Vec<usize> = (0..5).filter(|&j| at_one[j] != off[j]).collect();
            let own: Vec<usize> = match imp {
                Impairment::Weakness => vec![0],
                Impairment::Limits => vec![1],
                _ => vec![2, 3, 4],
            };
            assert_eq!(moved, own, "{imp:?}");
            for j in own {
                assert!(
                    matches!(at_one[j], Dist::Fixed { .. }),
                    "{imp:?}: {:?}",
                    at_one[j]
                );
                assert!(
                    !matches!(preset[j], Dist::Fixed { .. }),
                    "{imp:?}: {:?}",
                    preset[j]
                );
            }
        }
        // Another training seed, another run.
        let a = sub_config(&opts, s, 0, Impairment::Weakness, 0).unwrap();
        let b = sub_config(&opts, s, 0, Impairment::Weakness, 1).unwrap();
        assert_ne!(a.seed, b.seed);
        assert_ne!(key_of(&a).unwrap(), key_of(&b).unwrap());
    }

    #[test]
    fn flags_parse_and_bad_values_are_named() {
        let ok = BlendOptions::from_args(&BlendArgs {
            quick: true,
            mixer: Some("convex,product".into()),
            seeds: Some(2),
            mixer_train: Some("general,mixture".into()),
            ..BlendArgs::default()
        })
        .unwrap();
        assert_eq!(ok.mixers, vec![MixerKind::Convex, MixerKind::Product]);
        assert_eq!(ok.seeds, 2);
        assert_eq!(ok.mixer_train, MixerTrain::ALL.to_vec());
        let quick = BlendOptions::from_args(&BlendArgs {
            quick: true,
            ..BlendArgs::default()
        })
        .unwrap();
        assert_eq!((quick.seeds, quick.mixers.len()), (3, 4));
        assert_eq!(BlendOptions::new(false).seeds, 5);
        let err = |a: BlendArgs| BlendOptions::from_args(&a).unwrap_err().to_string();
        let e = err(BlendArgs {
            mixer: Some("bogus".into()),
            ..BlendArgs::default()
        });
        assert!(e.contains("bogus"), "{e}");
        let e = err(BlendArgs {
            seeds: Some(0),
            ..BlendArgs::default()
        });
        assert!(e.contains("seeds") && e.contains('0'), "{e}");
        let e = err(BlendArgs {
            mixer_train: Some("x".into()),
            ..BlendArgs::default()
        });
        assert!(e.contains("`x`") && e.contains("mixer-train"), "{e}");
        let e = err(BlendArgs {
            setting: Some("sideways".into()),
            ..BlendArgs::default()
        });
        assert!(e.contains("sideways") && e.contains("setting"), "{e}");
        let one = BlendOptions::from_args(&BlendArgs {
            setting: Some("co_optimisation".into()),
            ..BlendArgs::default()
        })
        .unwrap();
        assert_eq!(one.settings.len(), 1);
        assert_eq!(one.settings[0].sub_steps, 1_500_000);
        assert_eq!(BlendOptions::new(true).settings.len(), 1);
        assert_eq!(BlendOptions::new(false).settings.len(), 2);
    }

    #[test]
    fn the_mixture_draws_every_condition_and_sets_its_xi() {
        let mode = Mode::CoOptimisation;
        let c = ppo_config(
            &BlendOptions::tiny(),
            env_config(mode, Impairment::General),
            1,
            3,
        );
        let mut env = MixtureEnv::new(
            crate::ppo::train::make_env(&c, 64, false, None).unwrap(),
            mixture_conditions(mode),
        )
        .unwrap();
        assert_eq!(
            env.names(),
            ["general", "limits", "tremor", "weakness"].map(String::from)
        );
        env.reset(5).unwrap();
        let zero = vec![0.0; 64 * env.spec().action_dim()];
        let mut xi_seen = Vec::new();
        for _ in 0..3 * episode_steps(mode) {
            let xi = env.xi().unwrap();
            xi_seen.push((env.current().to_vec(), xi));
            env.step(&zero).unwrap();
        }
        // 4 episodes per env: 256 draws, each condition ≈ 64 of them.
        let drawn = env.drawn().to_vec();
        assert_eq!(drawn.iter().sum::<u64>(), 256, "{drawn:?}");
        assert!(drawn.iter().all(|&d| d >= 40), "{drawn:?}");
        // Each env's ξ follows its condition: untouched parameters at their defaults.
        for (cur, xi) in &xi_seen {
            for (e, &c) in cur.iter().enumerate() {
                let x = &xi[e * 5..e * 5 + 5];
                let tremor_off = x[2] == 0.0 && x[3] == 0.0 && x[4] == 0.0;
                match c {
                    1 => assert!(x[0] == 1.0 && x[1] < 0.76 && tremor_off, "limits {x:?}"),
                    2 => assert!(x[0] == 1.0 && x[1] == 1.0, "tremor {x:?}"),
                    3 => assert!(x[0] <= 1.0 && x[1] == 1.0 && tremor_off, "weakness {x:?}"),
                    _ => assert!(x[1] < 0.76, "general {x:?}"),
                }
            }
        }
        // A snapshot resumes the draws.
        let snap = env.snapshot().unwrap();
        let a: Vec<Vec<f32>> = (0..250)
            .map(|_| {
                env.step(&zero).unwrap();
                env.xi().unwrap()
            })
            .collect();
        env.restore(&snap).unwrap();
        let b: Vec<Vec<f32>> = (0..250)
            .map(|_| {
                env.step(&zero).unwrap();
                env.xi().unwrap()
            })
            .collect();
        assert_eq!(a, b);
    }
}
