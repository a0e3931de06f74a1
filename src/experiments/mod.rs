//! The study's experiments as library functions: each runs, saves its raw results, and
//! regenerates every table and figure from those saved results (`report`).

pub mod ftc;
pub mod ftc_report;

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::env::Backend;
use crate::error::{Error, Result};
use crate::report::{write_json, Csv};
use ftc::{
    conditions, evaluate, summarise, Condition, EpisodeRow, GainPolicy, SummaryRow, Trajectory,
};

/// How the FTC study runs.
#[derive(Clone, Debug)]
pub struct FtcOptions {
    /// Fewer sweep points, episodes and training steps (≤ 10 min on a 2-core CPU).
    pub quick: bool,
    /// Evaluation episodes per condition (the protocol: 100).
    pub episodes: usize,
    pub seed: u64,
}

impl FtcOptions {
    pub fn new(quick: bool) -> Self {
        Self {
            quick,
            episodes: if quick { 20 } else { 100 },
            seed: 2026,
        }
    }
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
    /// (env steps, wall s, mean episodic return) per update.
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

/// Evaluates every policy on every condition; appends per-episode rows to `episodes`.
pub fn evaluate_all(
    backend: &Backend,
    policies: &mut [Box<dyn GainPolicy>],
    opts: &FtcOptions,
    episodes: &mut Vec<EpisodeRow>,
    results: &mut FtcResults,
    on_condition: &dyn Fn(&str),
) -> Result<()> {
    let start = Instant::now();
    let conds = conditions(opts.quick);
    for policy in policies.iter_mut() {
        for (ci, cond) in conds.iter().enumerate() {
            on_condition(&format!("{} {}", policy.name(), cond.name));
            let (rows, traj) = evaluate(
                backend,
                policy.as_mut(),
                cond,
                opts.episodes,
                opts.seed + ci as u64,
            )?;
            results.summary.push(summarise(cond, &rows));
            if TRAJECTORY_CONDITIONS.contains(&cond.name.as_str()) {
                results.trajectories.push(traj);
            }
            episodes.extend(rows);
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
        });
    }
    Ok((episodes, results))
}
