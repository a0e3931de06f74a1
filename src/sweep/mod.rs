//! Domain-randomisation sweeps: a controller or policy evaluated over a grid, a sample or a
//! table of system parameters (and, for a fixed action, of the action itself), in large
//! batches, sharded across processes or cluster tasks without changing the result.
//!
//! # The sweep file (TOML)
//!
//! ```toml
//! name = "motor56"            # label for job names and figures (default: the file's stem)
//! episodes = 1                # episodes per point (≥ 1), each one env
//! seed = 0                    # RNG seed of every env (and of sampled points)
//! chunk_points = 512          # points per batch (default: ⌊65 536 / episodes⌋, at most all)
//! metrics = ["tracking_error", "settling_time", "terminated_fraction"]   # default per env
//!
//! [env]                       # any env config, as `paramix eval --env-config` reads it
//! name = "octorotor"
//! [env.params.params]         # parameters not swept keep their distributions
//! mass = { kind = "normal", mean = 2.0, std = 0.05, lo = 1.8, hi = 2.2 }
//!
//! [actor]                     # what acts (see below)
//! kind = "fixed"
//! action = [0.5, 0.1, 0.5, 0.1]
//!
//! [[grid]]                    # the swept axes: a grid ...
//! param = "r5"
//! lo = 1.0
//! hi = 10.0
//! step = 0.25                 # or `n = 37`, or `values = [1.0, 2.0, 4.0]`
//! [[grid]]
//! param = "r6"
//! values = [1.0, 4.0, 8.0]
//!
//! # ... or a sample of M points from distributions (columns in name order) ...
//! # [sample]
//! # points = 500
//! # params = { strength = { kind = "uniform", lo = 0.2, hi = 1.0 } }
//!
//! # ... or explicit rows.
//! # [table]
//! # columns = ["r5", "r6"]
//! # rows = [[1.0, 1.0], [4.0, 8.0]]
//! ```
//!
//! Exactly one of `grid`, `sample` and `table` gives the points. A grid is the Cartesian
//! product of its axes, **last axis fastest** (as [`crate::randomize::Grid`]); an axis is a
//! value list, `lo`..`hi` by `step` (inclusive, `lo + i·step` for i = 0..=⌊(hi − lo)/step⌋)
//! or `n` evenly spaced values from `lo` to `hi`; `params = ["tremor1", "tremor2"]` with a
//! `name` ties several parameters to one axis (one value for all). A swept name is a system
//! parameter of the env (`paramix spec --env NAME`), or — with the `fixed` actor — an entry
//! of its action (octorotor: `kpx`, `kdx`, `kpy`, `kdy`), which makes a grid of gains.
//!
//! Actors (`kind`):
//!
//! | kind | acts with | envs |
//! |---|---|---|
//! | `fixed` | `action` (default: the env's default action; octorotor: the nominal gains) held for the whole episode; the octorotor flies it with `decision = "episode"`, one dispatch per flight | any |
//! | `scripted` | the scripted controller inside the shader (`[actor.controller]` overrides its settings) | assist |
//! | `policy` | `dir`: a trained policy directory (`paramix train --out DIR`), relative to the sweep file; its deterministic actions; `[env]` may be omitted (the training env is used) | any (built with `--features learn`) |
//!
//! Metrics (`metrics`), per point over its episodes: `return`, `return_std`,
//! `tracking_error` and `tracking_error_std` (octorotor: mean ‖p − p_ref‖ over the flight, m),
//! `settling_time` (octorotor: mean x settling time of the episodes that settled, s; empty
//! if none did), `settled_fraction`, `terminated_fraction`, `scratches` and
//! `success_fraction` (assist: scratches per episode, and the fraction with ≥ 25),
//! `metric_sum` and `metric_mean` (the env's per-step metric summed over an episode and
//! averaged per inner step), `aux` (the env's end-of-episode value), `length` (inner steps:
//! octorotor control periods, assist physics sub-steps).
//!
//! # Points, envs, seeds and shards
//!
//! Point p's episode e is the env with **global index g = p·episodes + e**, run once from
//! `reset(seed)`: its RNG key is (seed, g, episode 0), whatever the batch it runs in
//! (`RunnerOptions::env_offset`), and a sampled point p draws its values from key
//! (seed, p, episode 2³² − 1), streams `PARAMS + j`. Points are evaluated in chunks of
//! `chunk_points` (chunk c holds points c·C .. (c+1)·C); **shard k of K holds chunks
//! ⌊k·n/K⌋ .. ⌊(k+1)·n/K⌋** of the n chunks, a contiguous slice of points. So every point's
//! result depends only on its index and the merged result of any K is bit-identical to the
//! unsharded run. See [`run`], [`merge`], [`report`] and [`slurm`] for the files.

pub mod files;
pub mod merge;
pub mod metrics;
pub mod plan;
pub mod report;
pub mod run;
pub mod slurm;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::engine::rng::{streams, RngKey};
use crate::engine::EnvSpec;
use crate::envs::assist::Scripted;
use crate::envs::EnvConfig;
use crate::error::{Error, Result};
use crate::hash::fnv1a_hex;
use crate::randomize::{Axis, Dist, Grid, Table};

pub use merge::{merge, MergeSummary};
pub use metrics::Metric;
pub use plan::{Plan, Shard};
pub use report::report;
pub use run::{run, RunSummary};

/// Envs per chunk the default `chunk_points` aims at (≈ the batch where the software
/// adapter's throughput levels off).
pub const DEFAULT_CHUNK_ENVS: usize = 65_536;

/// The sweep file as written (see the module docs).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub env: Option<EnvConfig>,
    pub actor: ActorFile,
    #[serde(default)]
    pub grid: Vec<AxisFile>,
    #[serde(default)]
    pub sample: Option<SampleFile>,
    #[serde(default)]
    pub table: Option<Table>,
    #[serde(default = "one")]
    pub episodes: u64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub metrics: Option<Vec<Metric>>,
    #[serde(default)]
    pub chunk_points: Option<usize>,
}

fn one() -> u64 {
    1
}

/// What acts, as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ActorFile {
    Fixed {
        #[serde(default, alias = "gains")]
        action: Option<Vec<f32>>,
    },
    Scripted {
        #[serde(default)]
        controller: Option<Scripted>,
    },
    Policy {
        dir: PathBuf,
    },
}

/// One grid axis as written: `param` (or several tied `params` under one `name`), and
/// `values`, or `lo`, `hi` and `step` or `n`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisFile {
    #[serde(default)]
    pub param: Option<String>,
    #[serde(default)]
    pub params: Option<Vec<String>>,
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub values: Option<Vec<f32>>,
    #[serde(default)]
    pub lo: Option<f64>,
    #[serde(default)]
    pub hi: Option<f64>,
    #[serde(default)]
    pub step: Option<f64>,
    #[serde(default)]
    pub n: Option<u32>,
}

/// M points drawn from per-variable distributions.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleFile {
    pub points: u64,
    pub params: BTreeMap<String, Dist>,
}

/// What acts, resolved.
#[derive(Clone, Debug, PartialEq)]
pub enum Actor {
    /// One env action held at every step (swept action entries overwrite it per point).
    Fixed(Vec<f32>),
    /// The assist env's scripted controller (set in the env config).
    Scripted,
    /// A trained policy directory.
    Policy(PathBuf),
}

/// What a swept name sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// System parameter j of the env.
    Param(usize),
    /// Action entry j (fixed actor only).
    Action(usize),
}

/// One swept variable: a column of the results, setting one or more (a tied axis) targets.
#[derive(Clone, Debug, PartialEq)]
pub struct Var {
    pub name: String,
    pub targets: Vec<Target>,
}

/// Where the points come from, resolved.
#[derive(Clone, Debug, PartialEq)]
pub enum Points {
    Grid(Grid),
    /// `points` draws of `dists` (one per variable, in variable order).
    Sample {
        points: usize,
        dists: Vec<Dist>,
    },
    Table(Vec<Vec<f32>>),
}

/// A validated sweep: everything [`run`] needs, and the hash every result file carries.
#[derive(Clone, Debug)]
pub struct Sweep {
    pub name: String,
    /// The file it was read from.
    pub source: PathBuf,
    /// The file's text (copied into the output directory).
    pub text: String,
    /// FNV-1a 64 of the file's bytes (and of the policy's checkpoint), hex.
    pub hash: String,
    /// The env as it runs (the actor's settings applied; swept parameters not yet tabled).
    pub env: EnvConfig,
    pub spec: EnvSpec,
    pub actor: Actor,
    pub vars: Vec<Var>,
    pub points: Points,
    pub episodes: usize,
    pub seed: u64,
    pub metrics: Vec<Metric>,
    pub plan: Plan,
}

fn field(name: impl Into<String>, msg: impl Into<String>) -> Error {
    Error::config(name, msg)
}

impl Sweep {
    /// Reads and validates a sweep file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
        Self::parse(path, &text)
    }

    /// Validates the text of a sweep file read from `path` (relative paths inside it are
    /// relative to its directory).
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let file: SweepFile = toml::from_str(text).map_err(|e| Error::Config {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        let in_file = |e: Error| match e {
            Error::InvalidConfig { field, msg } => Error::InvalidConfig {
                field,
                msg: format!("{msg} (in {})", path.display()),
            },
            other => other,
        };
        Self::build(path, text, file).map_err(in_file)
    }

    fn build(path: &Path, text: &str, file: SweepFile) -> Result<Self> {
        let base = path.parent().unwrap_or(Path::new("."));
        if file.episodes == 0 {
            return Err(field("episodes", "must be ≥ 1 (episodes per point)"));
        }
        let episodes = usize::try_from(file.episodes)
            .map_err(|_| field("episodes", format!("{} is too many", file.episodes)))?;
        let (actor, mut env, extra_hash) = resolve_actor(&file, base)?;
        // A fixed actor holds one action for a whole episode.
        if let Actor::Fixed(_) = actor {
            env.hold_actions();
        }
        if let Actor::Scripted = actor {
            let EnvConfig::Assist(c) = &mut env else {
                return Err(field(
                    "actor.kind",
                    format!(
                        "the scripted controller is the assist env's; this sweep's env is {}",
                        env.name().as_str()
                    ),
                ));
            };
            let ctl = match &file.actor {
                ActorFile::Scripted {
                    controller: Some(s),
                } => s.clone(),
                _ => c.scripted.clone().unwrap_or_default(),
            };
            c.scripted = Some(ctl);
        }
        if env.params().table_rows().is_some() {
            return Err(field(
                "env.params",
                "the env config has its own table or grid; give the swept points in the \
                 sweep's `grid`, `sample` or `table`",
            ));
        }
        let spec = env.spec()?;
        if let Actor::Fixed(a) = &actor {
            check_action(&spec, a)?;
        }
        let (vars, points) = resolve_points(&file, &spec, &actor)?;
        let n_points = points.count();
        let envs = n_points.saturating_mul(episodes);
        if envs > u32::MAX as usize / 2 {
            return Err(field(
                "episodes",
                format!(
                    "{n_points} points × {episodes} episodes = {envs} envs exceed the global \
                     env index range ({})",
                    u32::MAX / 2
                ),
            ));
        }
        let metrics = match &file.metrics {
            Some(m) if m.is_empty() => return Err(field("metrics", "name at least one metric")),
            Some(m) => m.clone(),
            None => Metric::defaults(env.name()),
        };
        for m in &metrics {
            m.check(env.name())?;
        }
        let chunk_points = match file.chunk_points {
            Some(0) => return Err(field("chunk_points", "must be ≥ 1")),
            Some(c) => c.min(n_points),
            None => (DEFAULT_CHUNK_ENVS / episodes).clamp(1, n_points),
        };
        let tabled = vars
            .iter()
            .flat_map(|v| &v.targets)
            .filter(|t| matches!(t, Target::Param(_)))
            .count();
        let chunk_values = (chunk_points * episodes).saturating_mul(tabled.max(1));
        if chunk_values > crate::randomize::MAX_TABLE_VALUES {
            return Err(field(
                "chunk_points",
                format!(
                    "{chunk_points} points × {episodes} episodes × {tabled} swept parameters \
                     exceed a parameter table's {} values; give fewer points per chunk",
                    crate::randomize::MAX_TABLE_VALUES
                ),
            ));
        }
        let name = match &file.name {
            Some(n) if n.is_empty() || n.chars().any(|c| c.is_whitespace() || c.is_control()) => {
                return Err(field(
                    "name",
                    format!("`{n}` must be a non-empty word without spaces"),
                ))
            }
            Some(n) => n.clone(),
            None => path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "sweep".into()),
        };
        Ok(Self {
            name,
            source: path.to_path_buf(),
            text: text.to_string(),
            hash: fnv1a_hex(&[b"paramix-sweep-1\0", text.as_bytes(), &extra_hash]),
            env,
            spec,
            actor,
            vars,
            points,
            episodes,
            seed: file.seed,
            metrics,
            plan: Plan {
                points: n_points,
                episodes,
                chunk_points,
            },
        })
    }

    /// The swept values of point `p` (one per variable).
    pub fn point(&self, p: usize) -> Vec<f32> {
        match &self.points {
            Points::Grid(g) => g.point(p),
            Points::Sample { dists, .. } => {
                let key = RngKey::new(self.seed, p as u32, u32::MAX);
                dists
                    .iter()
                    .enumerate()
                    .map(|(j, d)| Dist::sample(&d.to_gpu(), &key, streams::PARAMS + j as u32))
                    .collect()
            }
            Points::Table(rows) => rows[p].clone(),
        }
    }

    /// Column names of the swept variables.
    pub fn columns(&self) -> Vec<String> {
        self.vars.iter().map(|v| v.name.clone()).collect()
    }

    /// Names of the kept metrics (the results' metric columns).
    pub fn metric_names(&self) -> Vec<String> {
        self.metrics.iter().map(|m| m.name().to_string()).collect()
    }
}

impl Points {
    pub fn count(&self) -> usize {
        match self {
            Points::Grid(g) => g.points(),
            Points::Sample { points, .. } => *points,
            Points::Table(rows) => rows.len(),
        }
    }
}

/// The actor, the env it acts on, and bytes that enter the hash (a policy's checkpoint).
fn resolve_actor(file: &SweepFile, base: &Path) -> Result<(Actor, EnvConfig, Vec<u8>)> {
    let env = || {
        file.env
            .clone()
            .ok_or_else(|| field("env", "missing: give the env config as an [env] table"))
    };
    Ok(match &file.actor {
        ActorFile::Fixed { action } => {
            let env = env()?;
            let a = match action {
                Some(a) => a.clone(),
                None => env.spec()?.action_default,
            };
            (Actor::Fixed(a), env, Vec::new())
        }
        ActorFile::Scripted { .. } => (Actor::Scripted, env()?, Vec::new()),
        ActorFile::Policy { dir } => {
            let dir = base.join(dir);
            let (env, bytes) = policy_env(&dir, file.env.clone())?;
            (Actor::Policy(dir), env, bytes)
        }
    })
}

/// The env a policy is swept on (its training env unless the file gives one of the same
/// env) and its checkpoint's bytes.
#[cfg(feature = "learn")]
fn policy_env(dir: &Path, env: Option<EnvConfig>) -> Result<(EnvConfig, Vec<u8>)> {
    let mut ck = crate::ppo::Checkpoint::load(dir)
        .map_err(|e| field("actor.dir", format!("{}: {e}", dir.display())))?;
    if let Some(env) = env {
        crate::ppo::eval::override_env(&mut ck, env)?;
    }
    let file = if dir.is_dir() {
        dir.join(crate::ppo::CHECKPOINT_FILE)
    } else {
        dir.to_path_buf()
    };
    let bytes = std::fs::read(&file).map_err(|e| Error::io(file.display(), e))?;
    Ok((ck.state.config.env.clone(), bytes))
}

#[cfg(not(feature = "learn"))]
fn policy_env(dir: &Path, _env: Option<EnvConfig>) -> Result<(EnvConfig, Vec<u8>)> {
    Err(field(
        "actor.kind",
        format!(
            "a trained policy ({}) acts only in a paramix built with `--features learn`",
            dir.display()
        ),
    ))
}

fn check_action(spec: &EnvSpec, a: &[f32]) -> Result<()> {
    if a.len() != spec.action_dim() {
        return Err(field(
            "actor.action",
            format!(
                "{} values for the {} action entries of {} ({})",
                a.len(),
                spec.action_dim(),
                spec.name,
                spec.action
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    for (f, v) in spec.action.iter().zip(a) {
        if !v.is_finite() || *v < f.lo || *v > f.hi {
            return Err(field(
                "actor.action",
                format!("{} = {v} is not in [{}, {}]", f.name, f.lo, f.hi),
            ));
        }
    }
    Ok(())
}

/// What `name` sets, or an error (at `at`) listing what could be swept.
fn resolve_var(spec: &EnvSpec, actor: &Actor, name: &str, at: &str) -> Result<Var> {
    if let Some(j) = spec.params.iter().position(|p| p.name == name) {
        return Ok(Var {
            name: name.into(),
            targets: vec![Target::Param(j)],
        });
    }
    let action = spec.action.iter().position(|f| f.name == name);
    match (action, actor) {
        (Some(j), Actor::Fixed(_)) => Ok(Var {
            name: name.into(),
            targets: vec![Target::Action(j)],
        }),
        (Some(_), _) => Err(field(
            at,
            format!("`{name}` is an action entry; only the `fixed` actor's action can be swept"),
        )),
        (None, _) => {
            let params: Vec<&str> = spec.params.iter().map(|p| p.name).collect();
            let mut known = format!("system parameters {}", params.join(", "));
            if matches!(actor, Actor::Fixed(_)) {
                let acts: Vec<&str> = spec.action.iter().map(|f| f.name.as_str()).collect();
                known += &format!("; action entries {}", acts.join(", "));
            }
            Err(field(
                at,
                format!("unknown parameter `{name}`; {} has {known}", spec.name),
            ))
        }
    }
}

/// Name, valid range and unit of a target.
fn target_range(spec: &EnvSpec, t: Target) -> (&str, f32, f32, &'static str) {
    match t {
        Target::Param(j) => {
            let p = &spec.params[j];
            (p.name, p.min, p.max, p.unit)
        }
        Target::Action(j) => {
            let f = &spec.action[j];
            (f.name.as_str(), f.lo, f.hi, f.unit)
        }
    }
}

/// Checks that `v` is a value every target of `var` may take.
fn check_value(spec: &EnvSpec, var: &Var, v: f32, at: &str) -> Result<()> {
    for t in &var.targets {
        let (name, lo, hi, unit) = target_range(spec, *t);
        if !v.is_finite() || v < lo || v > hi {
            return Err(field(
                at,
                format!("{name} = {v} is not in the valid range [{lo}, {hi}] {unit}"),
            ));
        }
    }
    Ok(())
}

fn resolve_points(file: &SweepFile, spec: &EnvSpec, actor: &Actor) -> Result<(Vec<Var>, Points)> {
    let given = [
        !file.grid.is_empty(),
        file.sample.is_some(),
        file.table.is_some(),
    ];
    match given.iter().filter(|g| **g).count() {
        0 => {
            return Err(field(
                "grid",
                "no swept points: give a `[[grid]]` axis, a `[sample]` or a `[table]`",
            ))
        }
        1 => {}
        _ => {
            return Err(field(
                "grid",
                "give one of `grid`, `sample` and `table`, not several",
            ))
        }
    }
    let unique = |vars: &[Var], at: &str| -> Result<()> {
        for (i, v) in vars.iter().enumerate() {
            if vars[..i].iter().any(|w| w.name == v.name) {
                return Err(field(at, format!("`{}` is swept twice", v.name)));
            }
        }
        Ok(())
    };
    if !file.grid.is_empty() {
        let mut vars = Vec::new();
        let mut axes = Vec::new();
        for (i, a) in file.grid.iter().enumerate() {
            let var = grid_var(spec, actor, a, i)?;
            let at = format!("grid[{i}] ({})", var.name);
            let values = axis_values(a, &at)?;
            for v in &values {
                check_value(spec, &var, *v, &format!("{at}.values"))?;
            }
            axes.push(Axis {
                param: var.name.clone(),
                values,
            });
            vars.push(var);
        }
        unique(&vars, "grid")?;
        let targets: Vec<Target> = vars.iter().flat_map(|v| v.targets.clone()).collect();
        for (i, t) in targets.iter().enumerate() {
            if targets[..i].contains(t) {
                let (name, ..) = target_range(spec, *t);
                return Err(field("grid", format!("`{name}` is swept by two axes")));
            }
        }
        let grid = Grid { axes };
        if grid.points() >= u32::MAX as usize {
            return Err(field(
                "grid",
                format!("{} points are too many", grid.points()),
            ));
        }
        return Ok((vars, Points::Grid(grid)));
    }
    if let Some(s) = &file.sample {
        if s.points == 0 {
            return Err(field("sample.points", "must be ≥ 1"));
        }
        if s.points >= u32::MAX as u64 {
            return Err(field("sample.points", format!("{} is too many", s.points)));
        }
        if s.params.is_empty() {
            return Err(field("sample.params", "name at least one parameter"));
        }
        let mut vars = Vec::new();
        let mut dists = Vec::new();
        for (name, d) in &s.params {
            let at = format!("sample.params.{name}");
            let var = resolve_var(spec, actor, name, &at)?;
            let (_, lo, hi, unit) = target_range(spec, var.targets[0]);
            d.validate(&crate::randomize::ParamSpec {
                name: "",
                unit,
                doc: "",
                min: lo,
                max: hi,
                default: lo,
            })
            .map_err(|e| match e {
                Error::InvalidParam { msg, .. } => field(&at, msg),
                other => other,
            })?;
            vars.push(var);
            dists.push(d.clone());
        }
        return Ok((
            vars,
            Points::Sample {
                points: s.points as usize,
                dists,
            },
        ));
    }
    let t = file
        .table
        .as_ref()
        .ok_or_else(|| field("table", "missing"))?;
    if t.columns.is_empty() {
        return Err(field("table.columns", "name at least one column"));
    }
    if t.rows.is_empty() {
        return Err(field("table.rows", "give at least one row"));
    }
    let vars = t
        .columns
        .iter()
        .enumerate()
        .map(|(i, c)| resolve_var(spec, actor, c, &format!("table.columns[{i}]")))
        .collect::<Result<Vec<_>>>()?;
    unique(&vars, "table.columns")?;
    for (r, row) in t.rows.iter().enumerate() {
        let at = format!("table.rows[{r}]");
        if row.len() != vars.len() {
            return Err(field(
                &at,
                format!("{} values for {} columns", row.len(), vars.len()),
            ));
        }
        for (var, v) in vars.iter().zip(row) {
            check_value(spec, var, *v, &at)?;
        }
    }
    Ok((vars, Points::Table(t.rows.clone())))
}

/// The variable of grid axis `i`: one parameter, or several tied ones (one value for all)
/// under the axis' `name`.
fn grid_var(spec: &EnvSpec, actor: &Actor, a: &AxisFile, i: usize) -> Result<Var> {
    match (&a.param, &a.params) {
        (Some(p), None) => {
            let mut v = resolve_var(spec, actor, p, &format!("grid[{i}].param"))?;
            if let Some(n) = &a.name {
                v.name = n.clone();
            }
            Ok(v)
        }
        (None, Some(ps)) if !ps.is_empty() => {
            let mut targets = Vec::new();
            for (j, p) in ps.iter().enumerate() {
                let v = resolve_var(spec, actor, p, &format!("grid[{i}].params[{j}]"))?;
                targets.extend(v.targets);
            }
            Ok(Var {
                name: a.name.clone().unwrap_or_else(|| ps.join("=")),
                targets,
            })
        }
        (None, Some(_)) => Err(field(
            format!("grid[{i}].params"),
            "name at least one parameter",
        )),
        _ => Err(field(
            format!("grid[{i}]"),
            "give `param`, or `params` (tied parameters taking the same value) with a `name`",
        )),
    }
}

/// An axis' values: its list, or its range by step or count.
fn axis_values(a: &AxisFile, at: &str) -> Result<Vec<f32>> {
    match (&a.values, a.lo, a.hi, a.step, a.n) {
        (Some(v), None, None, None, None) => {
            if v.is_empty() {
                return Err(field(
                    format!("{at}.values"),
                    "empty axis: give at least one value",
                ));
            }
            Ok(v.clone())
        }
        (None, Some(lo), Some(hi), step, n) if step.is_some() != n.is_some() => {
            if !lo.is_finite() || !hi.is_finite() {
                return Err(field(at, format!("lo = {lo}, hi = {hi} must be finite")));
            }
            if lo > hi {
                return Err(field(
                    format!("{at}.lo/hi"),
                    format!("inverted range: lo = {lo} > hi = {hi}"),
                ));
            }
            if let Some(step) = step {
                if !(step.is_finite() && step > 0.0) {
                    return Err(field(format!("{at}.step"), format!("{step} must be > 0")));
                }
                let count = ((hi - lo) / step + 1e-9).floor() as u64 + 1;
                if count > u32::MAX as u64 {
                    return Err(field(format!("{at}.step"), format!("{count} values")));
                }
                Ok((0..count).map(|i| (lo + i as f64 * step) as f32).collect())
            } else {
                let n = n.unwrap_or(0);
                if n == 0 {
                    return Err(field(format!("{at}.n"), "empty axis: n must be ≥ 1"));
                }
                if n > 1 && lo == hi {
                    return Err(field(
                        format!("{at}.n"),
                        format!("{n} values of an empty range lo = hi = {lo}"),
                    ));
                }
                Ok((0..n)
                    .map(|i| {
                        if n == 1 {
                            lo as f32
                        } else {
                            (lo + (hi - lo) * i as f64 / (n - 1) as f64) as f32
                        }
                    })
                    .collect())
            }
        }
        _ => Err(field(
            at,
            "give `values`, or `lo` and `hi` with one of `step` and `n`",
        )),
    }
}

/// What a sweep directory records about its sweep (`DIR/sweep.json`, beside a copy of the
/// file as `DIR/sweep.toml`): what `merge` and `report` check shards against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRecord {
    pub name: String,
    pub hash: String,
    pub source: String,
    pub env: String,
    pub points: usize,
    pub episodes: usize,
    pub chunk_points: usize,
    pub chunks: usize,
    pub columns: Vec<String>,
    /// Unit of each column (empty where it has none).
    #[serde(default)]
    pub units: Vec<String>,
    pub metrics: Vec<String>,
    /// `grid`, `sample` or `table`.
    pub kind: String,
    /// Per column, the fixed actor's own value of a swept action entry (marked on figures:
    /// e.g. the nominal gains in a grid of gains).
    #[serde(default)]
    pub reference: Vec<Option<f32>>,
    /// Grid axes' values (empty otherwise), for figures.
    #[serde(default)]
    pub axes: Vec<Vec<f32>>,
}

impl Sweep {
    pub fn record(&self) -> SweepRecord {
        let (kind, axes) = match &self.points {
            Points::Grid(g) => ("grid", g.axes.iter().map(|a| a.values.clone()).collect()),
            Points::Sample { .. } => ("sample", Vec::new()),
            Points::Table(_) => ("table", Vec::new()),
        };
        SweepRecord {
            name: self.name.clone(),
            hash: self.hash.clone(),
            source: self.source.display().to_string(),
            env: self.env.name().as_str().to_string(),
            points: self.plan.points,
            episodes: self.episodes,
            chunk_points: self.plan.chunk_points,
            chunks: self.plan.chunks(),
            columns: self.columns(),
            units: self
                .vars
                .iter()
                .map(|v| target_range(&self.spec, v.targets[0]).3.to_string())
                .collect(),
            metrics: self.metric_names(),
            kind: kind.into(),
            reference: self
                .vars
                .iter()
                .map(|v| match (&self.actor, v.targets[0]) {
                    (Actor::Fixed(a), Target::Action(j)) => Some(a[j]),
                    _ => None,
                })
                .collect(),
            axes,
        }
    }
}

/// Reads `DIR/sweep.json`.
pub fn read_record(dir: &Path) -> Result<SweepRecord> {
    let path = dir.join("sweep.json");
    if !path.exists() {
        return Err(Error::Sweep {
            dir: dir.display().to_string(),
            msg: "no sweep.json: not a sweep directory (run `paramix sweep run FILE --out DIR` \
                  or `paramix sweep slurm` first)"
                .into(),
        });
    }
    crate::report::read_json(&path)
}
