//! The policy-blending study on the assist env (feature `learn`): sub-policies trained each
//! under one impairment, a mixer that sees only ξ̂ and blends them, against one policy
//! trained under domain randomisation; evaluated on the study's four conditions.
//! Protocol: `docs/studies/blend.md`; env: `docs/envs/assist.md`.
//!
//! Setting: co-optimisation (the policy drives the robot and the human's three joint
//! targets), and robot-only as a second, smaller table.
//!
//! 1. **Sub-policies** (weakness, limits, tremor): PPO (the assist preset) with that
//!    impairment drawn from its preset distribution and the others off, as the study's code
//!    did; with `sub_fixed` at one value instead ([`fixed_value`]).
//! 2. **Mixer**: PPO on the general condition whose observation is the true ξ (5 values) and
//!    whose action is w ∈ [0, N]ᴺ ([`crate::blend::env`]); the env action is
//!    (1/N)·Σᵢ wᵢ·πᵢ(s) with each sub-policy's mean action, all N evaluated in one batched
//!    pass ([`crate::blend::bank`]). The study's 400 000 env steps, and a longer budget.
//! 3. **Domain randomisation**: one PPO policy on the full observation, general condition,
//!    for the pipeline's total budget (sub-policies + mixer) and for the mixer's alone.
//! 4. **Evaluation**: `episodes` episodes (one per env, seed `seed + 10 000 + condition`,
//!    recorded) per condition × method; the blend is fed ξ̂ by the true ξ, the noisy oracle,
//!    the assist UKF and the SPM, each running online in the evaluated envs.
//!
//! Every trained run lives in `DIR/policies/<name>-<key>/` (config, metrics, checkpoint),
//! the key a hash of everything that determines it (its PPO config, and for the mixer the
//! sub-policies' keys): a rerun with other estimators, or with a sub-policy added, trains
//! nothing that exists, and an interrupted run resumes from its checkpoint. Each evaluated
//! (setting, condition, method) is kept in `DIR/partial/`.

use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{key_of, Partial};
use crate::app::fly_assist::SUCCESS_SCRATCHES;
use crate::app::identify::IdentifySpec;
use crate::blend::{BlendEnv, PolicyBank};
use crate::engine::episodes::{first_episodes, Acting};
use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::assist::{Assist, AssistConfig, Impairment, Mode, Scripted};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::ppo::eval::Policy;
use crate::ppo::run::{train, train_on};
use crate::ppo::{Checkpoint, PpoConfig};
use crate::randomize::Dist;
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

/// One setting's budgets.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SettingOptions {
    pub mode: Mode,
    /// Env steps per sub-policy.
    pub sub_steps: u64,
    /// The mixer's budget (the study's 400 000).
    pub mixer_steps: u64,
    /// A longer mixer budget, reported beside it.
    pub mixer_long_steps: Option<u64>,
    /// Evaluate the UKF- and SPM-fed blends too.
    pub estimators: bool,
}

/// How the study runs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BlendOptions {
    pub quick: bool,
    /// Evaluation episodes per condition and method (the protocol: 100).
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
}

impl BlendOptions {
    pub fn new(quick: bool) -> Self {
        let s = |mode, sub, mixer, long, estimators| SettingOptions {
            mode,
            sub_steps: sub,
            mixer_steps: mixer,
            mixer_long_steps: long,
            estimators,
        };
        let settings = if quick {
            vec![
                s(Mode::CoOptimisation, 300_000, 400_000, None, true),
                s(Mode::RobotOnly, 100_000, 100_000, None, false),
            ]
        } else {
            vec![
                s(
                    Mode::CoOptimisation,
                    1_500_000,
                    400_000,
                    Some(2_000_000),
                    true,
                ),
                s(Mode::RobotOnly, 500_000, 400_000, None, false),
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
        }
    }

    /// A minimal study for tests: two PPO updates per run, 4 episodes, both settings.
    pub fn tiny() -> Self {
        let (envs, t) = (16u64, 32u64);
        let s = |mode, estimators| SettingOptions {
            mode,
            sub_steps: 2 * envs * t,
            mixer_steps: 2 * envs * t,
            mixer_long_steps: None,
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
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(Error::config("episodes", "evaluate at least one episode"));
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
            if s.sub_steps == 0 || s.mixer_steps == 0 || s.mixer_long_steps == Some(0) {
                return Err(Error::config(
                    "steps",
                    "every training budget must be positive",
                ));
            }
        }
        self.spm.validate()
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
    /// `sub_weakness`, `mixer`, `domain_randomization`, …
    pub name: String,
    /// `sub-policy`, `mixer` or `domain randomization`.
    pub role: String,
    pub dir: PathBuf,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Per update: (env steps, training wall s, mean episodic return, mean scratches per
    /// finished episode).
    pub curve: Vec<(u64, f64, f64, f64)>,
}

impl TrainedRun {
    fn of(setting: &str, name: &str, role: &str, dir: &Path) -> Result<Self> {
        let ck = Checkpoint::load(dir)?;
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
            name: name.into(),
            role: role.into(),
            dir: dir.to_path_buf(),
            env_steps: ck.state.global_step,
            wall_seconds: ck.state.time_s,
            curve,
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

/// The PPO run of sub-policy `i` (impairment `imp`): the preset's distribution of that
/// impairment, or with `sub_fixed` its [`fixed_value`]; the others off.
fn sub_config(
    opts: &BlendOptions,
    s: &SettingOptions,
    i: usize,
    imp: Impairment,
) -> Result<PpoConfig> {
    let mut env = env_config(s.mode, imp);
    if opts.sub_fixed {
        for (name, v) in fixed_value(imp) {
            env.params.set(name, Dist::Fixed { value: v })?;
        }
    }
    Ok(ppo_config(opts, env, s.sub_steps, opts.seed + i as u64))
}

/// The true-ξ source the mixer trains on.
fn true_xi(env: &dyn VecEnv) -> Result<Box<dyn Estimator>> {
    Ok(Box::new(Oracle::new(env, &NAMES, 0.0, 0, 0)?))
}

/// A setting's trained policies.
struct Trained {
    subs: Vec<(String, PathBuf)>,
    mixer: PathBuf,
    mixer_long: Option<PathBuf>,
    /// (method name, run dir) of the domain-randomisation policies.
    dr: Vec<(String, PathBuf)>,
    runs: Vec<TrainedRun>,
}

/// How a setting's training run makes its batches: the config's own env, or the mixer's.
type MakeEnv<'a> = &'a (dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>> + Sync);

/// A training run to do (or find done).
struct Job<'a> {
    name: String,
    role: &'static str,
    config: PpoConfig,
    dir: PathBuf,
    make: Option<MakeEnv<'a>>,
}

impl Job<'_> {
    /// A mixer needs every sub-policy finished.
    fn after_subs(&self) -> bool {
        self.role == "mixer"
    }
}

/// What the training threads share: which jobs are taken, how many sub-policies are left.
struct Board {
    taken: Vec<bool>,
    subs_left: usize,
    failed: bool,
}

/// Trains `jobs` on as many threads as the machine has cores (each PPO run is mostly
/// serial: its update and its 256-env rollout); a thread takes the first job not taken
/// whose sub-policies are done. Every run is a function of its config alone, so the results
/// do not depend on the scheduling.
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
        subs_left: jobs.iter().filter(|j| j.role == "sub-policy").count(),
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
                        .find(|&i| !b.taken[i] && (!jobs[i].after_subs() || b.subs_left == 0));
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
            let what = format!("{setting}: train {}", job.name);
            let make = job
                .make
                .map(|m| m as &dyn Fn(&PpoConfig) -> Result<Box<dyn VecEnv>>);
            let done = train_cached(job.config.clone(), &job.dir, make, &mut |u, n| {
                progress(&what, u, n)
            });
            let mut b = board.lock().map_err(|_| poisoned())?;
            b.failed |= done.is_err();
            b.subs_left -= usize::from(job.role == "sub-policy" && done.is_ok());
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

/// Trains (or finds) every policy of one setting: the sub-policies and the two
/// domain-randomisation runs, and the mixers once the sub-policies are done; the longest
/// run first.
fn train_setting(
    opts: &BlendOptions,
    s: &SettingOptions,
    dir: &Path,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<Trained> {
    let setting = mode_name(s.mode);
    let pol = dir.join("policies");
    let run_dir = |name: &str, key: &str| pol.join(format!("{setting}_{name}-{key}"));
    let general = env_config(s.mode, Impairment::General);
    let mut subs = Vec::new();
    let mut sub_jobs = Vec::new();
    let mut sub_keys = Vec::new();
    for (i, &imp) in SUB_IMPAIRMENTS.iter().enumerate() {
        let config = sub_config(opts, s, i, imp)?;
        let key = key_of(&config)?;
        let name = format!("sub_{}", imp.as_str());
        subs.push((imp.as_str().to_string(), run_dir(&name, &key)));
        sub_jobs.push((name, config, key.clone()));
        sub_keys.push(key);
    }
    let bank_spec = EnvConfig::Assist(general.clone()).spec()?;
    let make = |c: &PpoConfig| -> Result<Box<dyn VecEnv>> {
        let inner = crate::ppo::train::make_env(c, c.num_envs, c.desync, None)?;
        let bank = PolicyBank::load(&subs, &bank_spec)?;
        let est = true_xi(inner.as_ref())?;
        Ok(Box::new(BlendEnv::new(inner, bank, est)?))
    };
    // The pipeline's budget as trained: each run rounds its steps up to whole updates.
    let rounded = |steps: u64| ppo_config(opts, general.clone(), steps, 0).num_updates() as u64;
    let per_update = (opts.train_envs * PpoConfig::preset(EnvName::Assist).steps_per_env) as u64;
    let total =
        (rounded(s.sub_steps) * SUB_IMPAIRMENTS.len() as u64 + rounded(s.mixer_steps)) * per_update;
    let dr_job = |label: &str, steps: u64| -> Result<Job> {
        let config = ppo_config(opts, general.clone(), steps, opts.seed + 20);
        let key = key_of(&config)?;
        Ok(Job {
            dir: run_dir(label, &key),
            name: label.into(),
            role: "domain randomization",
            config,
            make: None,
        })
    };
    let mut jobs = vec![dr_job("domain_randomization", total)?];
    for (name, config, key) in sub_jobs {
        jobs.push(Job {
            dir: run_dir(&name, &key),
            name,
            role: "sub-policy",
            config,
            make: None,
        });
    }
    jobs.push(dr_job("domain_randomization_mixer_budget", s.mixer_steps)?);
    for (label, steps) in s
        .mixer_long_steps
        .map(|n| ("mixer_long", n))
        .into_iter()
        .chain(std::iter::once(("mixer", s.mixer_steps)))
    {
        let config = ppo_config(opts, general.clone(), steps, opts.seed + 10);
        let key = key_of(&(&config, &sub_keys))?;
        jobs.push(Job {
            dir: run_dir(label, &key),
            name: label.into(),
            role: "mixer",
            config,
            make: Some(&make),
        });
    }
    train_all(&jobs, setting, progress)?;
    let mut runs = Vec::new();
    for j in &jobs {
        runs.push(TrainedRun::of(setting, &j.name, j.role, &j.dir)?);
    }
    // Sub-policies first in the saved record (the report lays them end to end).
    runs.sort_by_key(|r| match r.role.as_str() {
        "sub-policy" => 0,
        "mixer" => 1,
        _ => 2,
    });
    let dir_of = |name: &str| jobs.iter().find(|j| j.name == name).map(|j| j.dir.clone());
    Ok(Trained {
        subs: subs.clone(),
        mixer: dir_of("mixer").expect("the mixer's run"),
        mixer_long: dir_of("mixer_long"),
        dr: ["domain_randomization", "domain_randomization_mixer_budget"]
            .iter()
            .map(|n| (n.to_string(), dir_of(n).expect("both DR runs")))
            .collect(),
        runs,
    })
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
}

/// One (setting, condition, method) of `summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SummaryRow {
    pub setting: String,
    pub condition: String,
    pub method: String,
    pub mean_scratches: f64,
    pub std_scratches: f64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub episodes: usize,
    /// Env steps of training behind the method (sub-policies + mixer for a blend).
    pub env_steps: u64,
    /// Training wall time behind the method, s.
    pub train_seconds: f64,
}

fn summarise(rows: &[EpisodeRow], env_steps: u64, train_seconds: f64) -> SummaryRow {
    let n = rows.len().max(1) as f64;
    let s: Vec<f64> = rows.iter().map(|r| r.scratches).collect();
    let mean = s.iter().sum::<f64>() / n;
    let var = s.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    SummaryRow {
        setting: rows[0].setting.clone(),
        condition: rows[0].condition.clone(),
        method: rows[0].method.clone(),
        mean_scratches: mean,
        std_scratches: var.sqrt(),
        success_rate: s.iter().filter(|&&x| x >= SUCCESS_SCRATCHES as f64).count() as f64 / n,
        mean_return: rows.iter().map(|r| r.ret).sum::<f64>() / n,
        episodes: rows.len(),
        env_steps,
        train_seconds,
    }
}

/// The mixer's weights over ξ grids (one parameter varied, the others unimpaired).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WeightCurve {
    pub setting: String,
    /// `strength`, `limit_scale` or `tremor` (all three joints at once, degrees).
    pub axis: String,
    pub values: Vec<f64>,
    /// Per sub-policy (name, weight at each value).
    pub weights: Vec<(String, Vec<f64>)>,
}

/// Everything the study saved; the report is made from it.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct BlendResults {
    pub adapter: String,
    pub options: Option<BlendOptions>,
    pub summary: Vec<SummaryRow>,
    pub training: Vec<TrainedRun>,
    pub weights: Vec<WeightCurve>,
    pub spm_training_seconds: Option<f64>,
    pub eval_wall_seconds: f64,
    /// Whole run (training, SPM, evaluation) wall time of the process that finished it, s.
    pub wall_seconds: f64,
}

/// Who acts in an evaluated method.
enum Actor<'a> {
    Scripted,
    Policy(&'a Policy),
    Blend { mixer: &'a Policy, source: Method },
}

/// Runs one episode per env of `cond` under `actor`; `make_spm` makes the SPM estimator.
#[allow(clippy::too_many_arguments)]
fn evaluate(
    backend: &Backend,
    opts: &BlendOptions,
    mode: Mode,
    cond: Impairment,
    seed: u64,
    actor: &Actor,
    subs: &[(String, PathBuf)],
    spm: Option<&Rc<SpmModel>>,
) -> Result<Vec<(f64, f64)>> {
    let n = opts.episodes;
    let mut cfg = env_config(mode, cond);
    if matches!(actor, Actor::Scripted) {
        cfg.scripted = Some(Scripted::default());
    }
    let noise = AssistNoise::default();
    let measuring = matches!(
        actor,
        Actor::Blend {
            source: Method::Ukf | Method::Pf | Method::Spm,
            ..
        }
    );
    let model = Assist::new(cfg)?;
    let consts = model.consts;
    // On a wgpu batch the UKF runs inside the step kernel and needs no recorded rows.
    let filter = match actor {
        Actor::Blend {
            source: Method::Ukf,
            ..
        } => AssistUkf::fused_filter_for(backend, &consts, &AssistUkfConfig::default(), noise)?,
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
    if let Actor::Blend { source, .. } = actor {
        let spec = env.spec().clone();
        let bank = PolicyBank::load(subs, &spec)?;
        let est: Box<dyn Estimator> = match source {
            Method::Oracle => true_xi(env.as_ref())?,
            Method::Noisy => Box::new(Oracle::new(
                env.as_ref(),
                &NAMES,
                opts.noisy_sigma,
                seed,
                0,
            )?),
            Method::Ukf => Box::new(AssistUkf::new(
                env.as_mut(),
                consts,
                AssistUkfConfig::default(),
                noise,
            )?),
            Method::Spm => {
                let model = spm.ok_or_else(|| Error::config("spm", "no SPM was trained"))?;
                Box::new(Spm::new(env.as_ref(), model.clone())?)
            }
            Method::Pf => Box::new(AssistPf::new(
                env.as_mut(),
                consts,
                AssistPfConfig::default(),
                noise,
                seed,
                0,
            )?),
        };
        env = Box::new(BlendEnv::new(env, bank, est)?);
    }
    // A blend's batch observes ξ̂ and takes the mixer's weights.
    let act = |obs: &[f32]| -> Result<Vec<f32>> {
        match actor {
            Actor::Scripted => Ok(vec![0.0; n * ad]),
            Actor::Policy(p) => p.act(obs),
            Actor::Blend { mixer, .. } => mixer.act(obs),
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

/// The policy of a trained run, for `spec`'s env (the mixer: the blend batch's spec).
fn policy_of(dir: &Path, spec: crate::engine::EnvSpec) -> Result<Policy> {
    let ck = Checkpoint::load(dir)?;
    Policy::from_checkpoint(&ck, spec).map_err(|e| Error::Checkpoint {
        path: dir.display().to_string(),
        msg: e.to_string(),
    })
}

/// The mixer's spec: a blend batch over one env of the setting.
fn mixer_spec(mode: Mode, subs: &[(String, PathBuf)]) -> Result<crate::engine::EnvSpec> {
    let general = env_config(mode, Impairment::General);
    let inner = make_vec_env(
        Assist::new(general)?,
        1,
        &Backend::Cpu,
        RunnerOptions::default(),
    )?;
    let bank = PolicyBank::load(subs, inner.spec())?;
    let est = true_xi(inner.as_ref())?;
    Ok(BlendEnv::new(inner, bank, est)?.spec().clone())
}

/// The mixer's weights along each ξ axis.
fn weight_curves(setting: &str, mixer: &Policy, names: &[String]) -> Result<Vec<WeightCurve>> {
    let mut out = Vec::new();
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
    for (axis, values) in axes {
        let rows: Vec<f32> = values
            .iter()
            .flat_map(|&v| match axis {
                "strength" => [v as f32, 1.0, 0.0, 0.0, 0.0],
                "limit_scale" => [1.0, v as f32, 0.0, 0.0, 0.0],
                _ => {
                    let a = (v as f32).to_radians();
                    [1.0, 1.0, a, a, a]
                }
            })
            .collect();
        let w = mixer.act(&rows)?;
        let k = names.len();
        out.push(WeightCurve {
            setting: setting.into(),
            axis: axis.into(),
            values: values.clone(),
            weights: names
                .iter()
                .enumerate()
                .map(|(i, name)| {
                    let col = (0..values.len()).map(|r| w[r * k + i] as f64).collect();
                    (name.clone(), col)
                })
                .collect(),
        });
    }
    Ok(out)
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
        let t = train_setting(opts, s, dir, progress)?;
        let sub_steps: u64 = t
            .runs
            .iter()
            .filter(|r| r.role == "sub-policy")
            .map(|r| r.env_steps)
            .sum();
        let sub_secs: f64 = t
            .runs
            .iter()
            .filter(|r| r.role == "sub-policy")
            .map(|r| r.wall_seconds)
            .sum();
        let run_of = |d: &Path| t.runs.iter().find(|r| r.dir == d).expect("trained above");
        let mspec = mixer_spec(s.mode, &t.subs)?;
        let mixer = policy_of(&t.mixer, mspec.clone())?;
        let mixer_long = t
            .mixer_long
            .as_ref()
            .map(|d| policy_of(d, mspec.clone()))
            .transpose()?;
        let names: Vec<String> = t.subs.iter().map(|(n, _)| n.clone()).collect();
        results
            .weights
            .extend(weight_curves(setting, &mixer, &names)?);
        let espec = EnvConfig::Assist(env_config(s.mode, Impairment::General)).spec()?;
        let subs: Vec<(String, Policy)> = t
            .subs
            .iter()
            .map(|(n, d)| Ok((format!("sub_{n}"), policy_of(d, espec.clone())?)))
            .collect::<Result<_>>()?;
        let drs: Vec<(String, Policy, &TrainedRun)> =
            t.dr.iter()
                .map(|(n, d)| Ok((n.clone(), policy_of(d, espec.clone())?, run_of(d))))
                .collect::<Result<_>>()?;
        if s.estimators && spm.is_none() {
            let t0 = Instant::now();
            progress("train the SPM", 0, 1);
            spm = Some(train_spm(opts, backend)?);
            results.spm_training_seconds = Some(t0.elapsed().as_secs_f64());
        }
        // (method, actor, env steps, train seconds)
        let mixer_run = run_of(&t.mixer);
        let blend_budget = (
            sub_steps + mixer_run.env_steps,
            sub_secs + mixer_run.wall_seconds,
        );
        let mut methods: Vec<(String, Actor, (u64, f64))> = Vec::new();
        let sources: &[(&str, Method)] = if s.estimators {
            &[
                ("blend_true", Method::Oracle),
                ("blend_noisy", Method::Noisy),
                ("blend_ukf", Method::Ukf),
                ("blend_spm", Method::Spm),
            ]
        } else {
            &[
                ("blend_true", Method::Oracle),
                ("blend_noisy", Method::Noisy),
            ]
        };
        for &(name, source) in sources {
            methods.push((
                name.into(),
                Actor::Blend {
                    mixer: &mixer,
                    source,
                },
                blend_budget,
            ));
        }
        if let (Some(m), Some(d)) = (&mixer_long, &t.mixer_long) {
            let r = run_of(d);
            let budget = (sub_steps + r.env_steps, sub_secs + r.wall_seconds);
            methods.push((
                "blend_true_long".into(),
                Actor::Blend {
                    mixer: m,
                    source: Method::Oracle,
                },
                budget,
            ));
        }
        for (n, p, r) in &drs {
            methods.push((n.clone(), Actor::Policy(p), (r.env_steps, r.wall_seconds)));
        }
        for ((n, p), (_, d)) in subs.iter().zip(&t.subs) {
            let r = run_of(d);
            methods.push((n.clone(), Actor::Policy(p), (r.env_steps, r.wall_seconds)));
        }
        methods.push(("scripted".into(), Actor::Scripted, (0, 0.0)));
        let total = CONDITIONS.len() * methods.len();
        let t0 = Instant::now();
        for (ci, &cond) in CONDITIONS.iter().enumerate() {
            let seed = opts.seed + 10_000 + ci as u64;
            for (mi, (name, actor, budget)) in methods.iter().enumerate() {
                let what = format!("{setting}: evaluate {name} on {}", cond.as_str());
                progress(&what, ci * methods.len() + mi, total);
                let key = format!(
                    "blend_eval_{setting}_{}_{name}_{}_{seed}_{}",
                    cond.as_str(),
                    opts.episodes,
                    // The adapter too: the report names the one the rows came from.
                    key_of(&(
                        &t.runs.iter().map(|r| r.dir.file_name()).collect::<Vec<_>>(),
                        opts.noisy_sigma,
                        &opts.spm,
                        backend.name()
                    ))?
                );
                let path = partial.file(&key, "json");
                let rows: Vec<EpisodeRow> = if path.exists() {
                    crate::report::read_json(&path)?
                } else {
                    let out = evaluate(
                        backend,
                        opts,
                        s.mode,
                        cond,
                        seed,
                        actor,
                        &t.subs,
                        spm.as_ref(),
                    )?;
                    let rows: Vec<EpisodeRow> = out
                        .into_iter()
                        .enumerate()
                        .map(|(e, (scratches, ret))| EpisodeRow {
                            setting: setting.into(),
                            condition: cond.as_str().into(),
                            method: name.clone(),
                            episode: e,
                            seed,
                            scratches,
                            ret,
                        })
                        .collect();
                    write_json(&path, &rows)?;
                    rows
                };
                results.summary.push(summarise(&rows, budget.0, budget.1));
                episodes.extend(rows);
            }
        }
        results.eval_wall_seconds += t0.elapsed().as_secs_f64();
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
            let preset = dists(&sub_config(&opts, s, i, imp).unwrap());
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
    }
}
