//! The study's experiments as library functions: each runs, saves its raw results, and
//! regenerates every table and figure from those saved results (`report`).

#[cfg(feature = "learn")]
pub mod blend;
#[cfg(feature = "learn")]
pub mod blend_report;
pub mod bootstrap;
pub mod ftc;
#[cfg(feature = "learn")]
pub mod ftc_blend;
pub mod ftc_report;
#[cfg(feature = "learn")]
pub mod ftc_train;

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::engine::Backend;
use crate::error::{Error, Result};
use crate::report::{write_json, Csv};
use crate::sysid::Method;
use ftc::{
    conditions, evaluate, summarise, Condition, EpisodeRow, GainPolicy, SummaryRow, Trajectory,
};

/// One training run of the study.
#[derive(Clone, Copy, Debug)]
pub struct TrainRun {
    /// The scheduled controller (acts every `ftc_train::SCHEDULE_EVERY` control steps).
    pub scheduled: bool,
    /// The curriculum (evaluated afterwards) or the uniform-fault ablation (reported only).
    pub curriculum: bool,
    pub updates: usize,
    pub envs: usize,
}

/// How the FTC study's blended controller is trained (used with the `learn` feature;
/// `ftc_blend`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlendTrain {
    /// PPO updates of each fixed-fault sub-policy (episode-level).
    pub sub_updates: usize,
    pub sub_envs: usize,
    /// PPO updates of the mixer (16 decisions per env each).
    pub mixer_updates: usize,
    pub mixer_envs: usize,
    /// Train the mixer on the scheduled batch (a decision every 50 control steps) instead
    /// of on whole flights.
    #[serde(default)]
    pub per_decision: bool,
    /// With `per_decision`: the share of the training faults that appear at t = 5 s.
    pub onset_share: f32,
}

impl BlendTrain {
    pub fn new(quick: bool) -> Self {
        if quick {
            Self {
                sub_updates: 40,
                sub_envs: 256,
                mixer_updates: 400,
                mixer_envs: 256,
                per_decision: false,
                onset_share: 0.3,
            }
        } else {
            Self {
                sub_updates: 150,
                sub_envs: 1024,
                mixer_updates: 600,
                mixer_envs: 1024,
                per_decision: false,
                onset_share: 0.3,
            }
        }
    }

    pub fn tiny() -> Self {
        Self {
            sub_updates: 4,
            sub_envs: 32,
            mixer_updates: 4,
            mixer_envs: 32,
            per_decision: false,
            onset_share: 0.3,
        }
    }
}

/// The `experiment blend` flags that choose a run (each `None` where not given).
#[derive(Clone, Debug, Default)]
pub struct BlendArgs {
    pub quick: bool,
    pub sub_fixed: bool,
    pub episodes: Option<usize>,
    /// `--mixer linear,convex,gated,product`.
    pub mixer: Option<String>,
    pub seeds: Option<usize>,
    /// `--mixer-train general|mixture` (or both, comma-separated).
    pub mixer_train: Option<String>,
    /// `--setting co_optimisation|robot_only` (or both, comma-separated).
    pub setting: Option<String>,
}

impl BlendArgs {
    /// Whether any flag that chooses what a run trains or evaluates was given.
    pub fn any(&self) -> bool {
        self.quick
            || self.sub_fixed
            || self.episodes.is_some()
            || self.mixer.is_some()
            || self.seeds.is_some()
            || self.mixer_train.is_some()
            || self.setting.is_some()
    }
}

/// How the FTC study runs.
#[derive(Clone, Debug)]
pub struct FtcOptions {
    /// Fewer sweep points, episodes and training steps (≤ 10 min on a 2-core CPU).
    pub quick: bool,
    /// Evaluation episodes per condition (the protocol: 100).
    pub episodes: usize,
    pub seed: u64,
    /// Training runs (used with the `learn` feature).
    pub train: Vec<TrainRun>,
    /// The blended controller (`blend`: gain sub-policies at fixed faults and a mixer on
    /// R̂; used with the `learn` feature).
    pub blend: Option<BlendTrain>,
}

impl FtcOptions {
    pub fn new(quick: bool) -> Self {
        let run = |scheduled, curriculum, updates, envs| TrainRun {
            scheduled,
            curriculum,
            updates,
            envs,
        };
        let train = if quick {
            vec![
                run(false, true, 40, 256),
                run(true, true, 30, 128),
                run(false, false, 40, 256),
            ]
        } else {
            vec![
                run(false, true, 150, 1024),
                run(true, true, 120, 512),
                run(false, false, 150, 1024),
            ]
        };
        Self {
            quick,
            episodes: if quick { 20 } else { 100 },
            seed: 2026,
            train,
            blend: Some(BlendTrain::new(quick)),
        }
    }

    /// A minimal study for tests: quick conditions, few episodes, tiny training runs.
    pub fn tiny() -> Self {
        let run = |scheduled, curriculum, updates, envs| TrainRun {
            scheduled,
            curriculum,
            updates,
            envs,
        };
        Self {
            quick: true,
            episodes: 4,
            seed: 7,
            train: vec![
                run(false, true, 8, 64),
                run(true, true, 3, 16),
                run(false, false, 6, 64),
            ],
            blend: Some(BlendTrain::tiny()),
        }
    }
}

/// Runs the whole study into `dir`: trains the hybrid controllers (with the `learn`
/// feature), evaluates every controller on every condition, saves the results and
/// regenerates the figures and the report from them. `progress(what, done, total)`.
pub fn run_ftc(
    backend: &Backend,
    opts: &FtcOptions,
    dir: &Path,
    progress: &dyn Fn(&str, usize, usize),
) -> Result<FtcResults> {
    // One study per directory at a time.
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    let _lock = crate::report::lock::DirLock::acquire(dir)?;
    let mut policies: Vec<Box<dyn GainPolicy>> = vec![Box::new(ftc::Nominal)];
    let mut episodes = Vec::new();
    let mut results = FtcResults::default();
    let partial = Partial::open(dir)?;
    #[cfg(feature = "learn")]
    for (i, run) in opts.train.iter().enumerate() {
        use crate::ppo::Checkpoint;
        use ftc_train::{train, LearnedGains, Schedule};
        let key = format!(
            "train{i}_{}_{}_{}_{}_{}",
            run.scheduled,
            run.curriculum,
            run.updates,
            run.envs,
            opts.seed + 100 * i as u64
        );
        let (ck_path, record_path) = (partial.file(&key, "ckpt"), partial.file(&key, "json"));
        if ck_path.exists() && record_path.exists() {
            // Finished before an interruption: the same controller, not trained again.
            let record: TrainingRecord = crate::report::read_json(&record_path)?;
            progress("cached training", run.updates, run.updates);
            results.training.push(record);
            if run.curriculum {
                let ck = Checkpoint::load(&ck_path)?;
                policies.push(Box::new(LearnedGains::from_checkpoint(&ck, run.scheduled)?));
            }
            continue;
        }
        let schedule = if run.curriculum {
            Schedule::Curriculum
        } else {
            Schedule::Uniform
        };
        let what = if run.scheduled {
            "train scheduled"
        } else {
            "train episode"
        };
        let (policy, record, ck) = train(
            backend,
            run.scheduled,
            schedule,
            run.updates,
            run.envs,
            opts.seed + 100 * i as u64,
            &mut |u, _| progress(what, u, run.updates),
        )?;
        ck.save(&ck_path)?;
        write_json(&record_path, &record)?;
        results.training.push(record);
        if run.curriculum {
            policies.push(Box::new(policy));
        }
    }
    #[cfg(feature = "learn")]
    if let Some(t) = &opts.blend {
        let (ctrl, records) = ftc_blend::cached(backend, t, opts.seed, &partial, progress)?;
        results.training.extend(records);
        policies.push(Box::new(ctrl));
    }
    let onset_runs: usize = policies
        .iter()
        .map(|p| onset_estimators(p.name()).len())
        .sum();
    let total = (conditions(opts.quick).len() * policies.len())
        + ftc::onset_conditions().len() * onset_runs;
    let done = std::cell::Cell::new(0);
    evaluate_all(
        backend,
        &mut policies,
        opts,
        &mut episodes,
        &mut results,
        &partial,
        &|what| {
            done.set(done.get() + 1);
            progress(what, done.get(), total)
        },
    )?;
    save(dir, &episodes, &results)?;
    regenerate_report(dir)
}

/// Regenerates the figures and the report from the results saved in `dir` (what a run and
/// `--report-only` both end with); returns those results.
pub fn regenerate_report(dir: &Path) -> Result<FtcResults> {
    let (episodes, results) = load(dir)?;
    ftc_report::regenerate(dir, &episodes, &results)?;
    Ok(results)
}

/// What one training run cost and how it ended (written by the learner, read by the report).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainingRecord {
    pub controller: String,
    /// e.g. `curriculum 3× then {3×, 8×}` or `uniform 1×–10×`.
    pub schedule: String,
    pub env_steps: u64,
    pub wall_seconds: f64,
    pub converged: bool,
    /// (env steps as 10 ms control periods, wall s, mean episodic return) per update.
    pub curve: Vec<(u64, f64, f64)>,
}

/// Everything the study saved; `ftc_report` turns it into tables and figures.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FtcResults {
    pub adapter: String,
    pub quick: bool,
    pub episodes_per_condition: usize,
    pub seed: u64,
    pub conditions: Vec<Condition>,
    pub summary: Vec<SummaryRow>,
    pub trajectories: Vec<Trajectory>,
    pub training: Vec<TrainingRecord>,
    pub eval_wall_seconds: f64,
}

/// Conditions whose x(t), y(t) the study plots.
pub const TRAJECTORY_CONDITIONS: [&str; 2] = ["motor3_7.17x", "dual_4x_8x"];

/// FNV-1a 64 of a value's JSON, as 16 hex digits: a kept result's key (of a training run's
/// config, of what an evaluation depends on, of the adapter).
pub(crate) fn key_of<T: Serialize>(value: &T) -> Result<String> {
    let json = serde_json::to_vec(value).map_err(|e| Error::config("config", e.to_string()))?;
    Ok(crate::hash::fnv1a_hex(&[&json]))
}

/// What a study directory keeps of an unfinished run (`DIR/partial/`): each finished
/// training run (checkpoint and record) and each evaluated condition, keyed by what
/// determines it, so that a rerun after an interruption does only what is missing and
/// ends with the same results. Files of other options are ignored (their keys differ).
pub struct Partial {
    dir: std::path::PathBuf,
}

impl Partial {
    pub fn open(study: &Path) -> Result<Self> {
        let dir = study.join("partial");
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(dir.display(), e))?;
        Ok(Self { dir })
    }
    pub fn file(&self, key: &str, ext: &str) -> std::path::PathBuf {
        let safe: String = key
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "._-".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        self.dir.join(format!("{safe}.{ext}"))
    }
}

/// One evaluated condition as kept in [`Partial`].
#[derive(Serialize, Deserialize)]
struct Evaluated {
    rows: Vec<EpisodeRow>,
    summary: SummaryRow,
    trajectory: Option<Trajectory>,
}

/// The cached evaluation `key`, or `eval()` run now and kept.
fn evaluated(
    partial: &Partial,
    key: &str,
    on_condition: &dyn Fn(&str),
    what: &str,
    eval: impl FnOnce() -> Result<Evaluated>,
) -> Result<Evaluated> {
    let path = partial.file(key, "json");
    if path.exists() {
        on_condition(&format!("cached {what}"));
        return crate::report::read_json(&path);
    }
    on_condition(what);
    let e = eval()?;
    write_json(&path, &e)?;
    Ok(e)
}

/// What tells R̂ to a controller under the mid-flight faults: nothing for the nominal gains
/// (flown once), the oracle, the UKF and the particle filter for the controllers that
/// decide during the flight (`hybrid_scheduled`, `blend`); none for the others.
fn onset_estimators(controller: &str) -> &'static [Method] {
    match controller {
        "nominal" => &[Method::Oracle],
        n if n.contains("scheduled") || n == "blend" => &[Method::Oracle, Method::Ukf, Method::Pf],
        _ => &[],
    }
}

/// Evaluates every policy on every condition; appends per-episode rows to `episodes`.
/// Conditions already in `partial` are read from it instead.
pub fn evaluate_all(
    backend: &Backend,
    policies: &mut [Box<dyn GainPolicy>],
    opts: &FtcOptions,
    episodes: &mut Vec<EpisodeRow>,
    results: &mut FtcResults,
    partial: &Partial,
    on_condition: &dyn Fn(&str),
) -> Result<()> {
    let start = Instant::now();
    let conds = conditions(opts.quick);
    let onsets = ftc::onset_conditions();
    // Evaluations are keyed by the adapter too: the results name the one they came from.
    let adapter = key_of(&backend.name())?;
    for policy in policies.iter_mut() {
        // The controller itself is part of what determines its evaluations: a retrained
        // one (other settings, another seed) evaluates again.
        let adapter = key_of(&(&adapter, ftc::identity(policy.as_mut())?))?;
        for (ci, cond) in conds.iter().enumerate() {
            let what = format!("{} {}", policy.name(), cond.name);
            let seed = opts.seed + ci as u64;
            let key = format!("eval_{what}_{}_{seed}_{adapter}", opts.episodes);
            let e = evaluated(partial, &key, on_condition, &what, || {
                let (rows, traj) = evaluate(backend, policy.as_mut(), cond, opts.episodes, seed)?;
                Ok(Evaluated {
                    summary: summarise(cond, &rows),
                    trajectory: TRAJECTORY_CONDITIONS
                        .contains(&cond.name.as_str())
                        .then_some(traj),
                    rows,
                })
            })?;
            results.summary.push(e.summary);
            results.trajectories.extend(e.trajectory);
            episodes.extend(e.rows);
        }
        // Mid-flight faults: the nominal gains, and the per-decision controllers told R̂ by
        // the oracle, the UKF and the particle filter.
        let estimators = onset_estimators(policy.name());
        for (ci, cond) in onsets.iter().enumerate() {
            for &m in estimators {
                let what = format!("{} {} ({m})", policy.name(), cond.name);
                let seed = opts.seed + 1000 + ci as u64;
                let key = format!("eval_{what}_{}_{seed}_{adapter}", opts.episodes);
                let e = evaluated(partial, &key, on_condition, &what, || {
                    let (rows, traj) =
                        ftc::evaluate_with(backend, policy.as_mut(), cond, m, opts.episodes, seed)?;
                    let trajectory = (m != Method::Pf).then(|| {
                        let mut traj = traj;
                        if rows[0].estimator != "none" {
                            traj.controller = format!("{} ({m})", traj.controller);
                        }
                        traj
                    });
                    Ok(Evaluated {
                        summary: summarise(cond, &rows),
                        trajectory,
                        rows,
                    })
                })?;
                results.summary.push(e.summary);
                results.trajectories.extend(e.trajectory);
                episodes.extend(e.rows);
            }
        }
    }
    results.conditions = conds;
    results.episodes_per_condition = opts.episodes;
    results.seed = opts.seed;
    results.quick = opts.quick;
    results.adapter = backend.name();
    results.eval_wall_seconds += start.elapsed().as_secs_f64();
    Ok(())
}

/// Saves per-episode rows (CSV) and the results (JSON) under `dir`.
pub fn save(dir: &Path, episodes: &[EpisodeRow], results: &FtcResults) -> Result<()> {
    let mut csv = Csv::new(&[
        "condition",
        "controller",
        "episode",
        "seed",
        "tracking_error",
        "return",
        "x_settling_time",
        "terminated",
        "kpx",
        "kdx",
        "kpy",
        "kdy",
        "estimator",
        "x_settle_2pct",
        "x_overshoot_pct",
    ])?;
    for r in episodes {
        csv.row([
            r.condition.clone(),
            r.controller.clone(),
            r.episode.to_string(),
            r.seed.to_string(),
            r.tracking_error.to_string(),
            r.ret.to_string(),
            r.x_settling_time.map(|t| t.to_string()).unwrap_or_default(),
            r.terminated.to_string(),
            r.gains[0].to_string(),
            r.gains[1].to_string(),
            r.gains[2].to_string(),
            r.gains[3].to_string(),
            r.estimator.clone(),
            r.x_settle_2pct.map(|t| t.to_string()).unwrap_or_default(),
            r.x_overshoot_pct.to_string(),
        ])?;
    }
    csv.save(&dir.join("episodes.csv"))?;
    write_json(&dir.join("results.json"), results)?;
    write_json(&dir.join("summary.json"), &results.summary)
}

/// Reads what `save` wrote.
pub fn load(dir: &Path) -> Result<(Vec<EpisodeRow>, FtcResults)> {
    let path = dir.join("results.json");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(path.display(), e))?;
    let results: FtcResults = serde_json::from_str(&text).map_err(|e| Error::Config {
        path: path.display().to_string(),
        msg: e.to_string(),
    })?;
    let path = dir.join("episodes.csv");
    let mut rd = csv::Reader::from_path(&path).map_err(|e| Error::Config {
        path: path.display().to_string(),
        msg: e.to_string(),
    })?;
    let mut episodes = Vec::new();
    for rec in rd.records() {
        let r = rec.map_err(|e| Error::Config {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        let f = |i: usize| r.get(i).unwrap_or_default().to_string();
        let num = |i: usize| {
            f(i).parse::<f32>().map_err(|_| Error::Config {
                path: path.display().to_string(),
                msg: format!("bad number `{}`", f(i)),
            })
        };
        episodes.push(EpisodeRow {
            condition: f(0),
            controller: f(1),
            episode: num(2)? as usize,
            seed: f(3).parse().unwrap_or(0),
            tracking_error: num(4)?,
            ret: num(5)?,
            x_settling_time: f(6).parse().ok(),
            terminated: f(7) == "true",
            gains: [num(8)?, num(9)?, num(10)?, num(11)?],
            estimator: Some(f(12))
                .filter(|s| !s.is_empty())
                .unwrap_or_else(|| "oracle".into()),
            x_settle_2pct: f(13).parse().ok(),
            x_overshoot_pct: f(14).parse().unwrap_or(0.0),
        });
    }
    Ok((episodes, results))
}
