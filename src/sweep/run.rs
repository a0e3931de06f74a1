//! `paramix sweep run`: evaluates a shard's points chunk by chunk (points × episodes as one
//! batch of envs per chunk), keeps every finished chunk on disk so that a rerun skips it,
//! and writes the shard's files (see [`crate::sweep::files`]); a single-process run (one
//! shard) also writes `results.csv`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::engine::episodes::{first_episodes, Acting};
use crate::engine::{Backend, RunnerOptions};
use crate::error::{Error, Result};
use crate::randomize::Table;
use crate::report::lock::DirLock;
use crate::report::{read_json, write_atomic, write_json};
use crate::sweep::files::{self, ChunkFile, PointRow, ShardHeader};
use crate::sweep::{merge, read_record, Actor, Shard, Sweep, Target};

/// What a run did (one JSON line with `--json`).
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub sweep: String,
    pub sweep_hash: String,
    pub shard: usize,
    pub shards: usize,
    /// Points [start, end) of this shard.
    pub points: [usize; 2],
    pub chunks: usize,
    /// Chunks found finished on disk (a resumed run) and chunks evaluated now.
    pub chunks_cached: usize,
    pub chunks_run: usize,
    /// Envs, env steps (as `paramix bench` counts them: octorotor control periods, other
    /// envs' agent steps) and wall time of the chunks evaluated now; the wall time includes
    /// building each chunk's batch and writing its file.
    pub envs: u64,
    pub env_steps: u64,
    pub seconds: f64,
    pub env_steps_per_s: f64,
    pub points_per_s: f64,
    pub adapter: String,
    pub files: Vec<PathBuf>,
    /// `DIR/results.csv` when the run covered the whole sweep.
    pub results: Option<PathBuf>,
}

/// Evaluates shard `shard` of `sweep` into `dir` on `backend`; `progress(done, total)`
/// counts the shard's points.
pub fn run(
    sweep: &Sweep,
    dir: &Path,
    shard: Shard,
    backend: &Backend,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunSummary> {
    let shard = Shard::new(shard.index, shard.count)?;
    prepare_dir(sweep, dir)?;
    let lock_dir = dir.join(".locks").join(shard.stem());
    std::fs::create_dir_all(&lock_dir).map_err(|e| Error::io(lock_dir.display(), e))?;
    let _lock = DirLock::acquire(&lock_dir)?;
    let plan = sweep.plan;
    let chunks = plan.shard_chunks(shard);
    let points = plan.shard_points(shard);
    let total = points.len();
    progress(0, total);
    let actor = ActorState::new(sweep)?;
    let mut rows: Vec<PointRow> = Vec::with_capacity(total);
    let mut adapters: Vec<String> = Vec::new();
    let (mut cached, mut ran, mut envs, mut env_steps, mut seconds) = (0, 0, 0u64, 0u64, 0.0);
    for c in chunks.clone() {
        let path = files::chunk_path(dir, c);
        let chunk = match read_chunk(&path, sweep, c) {
            Some(done) => {
                cached += 1;
                done
            }
            None => {
                let done = run_chunk(sweep, c, backend, &actor)?;
                write_json(&path, &done)?;
                ran += 1;
                envs += (plan.chunk(c).len() * plan.episodes) as u64;
                env_steps += done.env_steps;
                seconds += done.seconds;
                done
            }
        };
        if !adapters.contains(&chunk.adapter) {
            adapters.push(chunk.adapter.clone());
        }
        rows.extend(chunk.rows);
        progress(rows.len(), total);
    }
    let header = ShardHeader {
        paramix_sweep_shard: files::FORMAT,
        sweep: sweep.name.clone(),
        sweep_hash: sweep.hash.clone(),
        shard: shard.index,
        shards: shard.count,
        points: [points.start, points.end],
        columns: sweep.columns(),
        metrics: sweep.metric_names(),
        adapters: adapters.clone(),
        rows_hash: String::new(),
    };
    let written = files::write_shard(dir, &header, &rows)?;
    let results = if shard.count == 1 {
        Some(merge(dir, Some(1))?.results)
    } else {
        None
    };
    let per_s = |x: f64| if seconds > 0.0 { x / seconds } else { 0.0 };
    Ok(RunSummary {
        sweep: sweep.name.clone(),
        sweep_hash: sweep.hash.clone(),
        shard: shard.index,
        shards: shard.count,
        points: [points.start, points.end],
        chunks: chunks.len(),
        chunks_cached: cached,
        chunks_run: ran,
        envs,
        env_steps,
        seconds,
        env_steps_per_s: per_s(env_steps as f64),
        points_per_s: per_s((envs / plan.episodes.max(1) as u64) as f64),
        adapter: adapters.join(", "),
        files: written.to_vec(),
        results,
    })
}

/// Creates `dir` with the sweep's file and record, or checks that the ones there are this
/// sweep's (a directory holds one sweep).
pub fn prepare_dir(sweep: &Sweep, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir.join("chunks")).map_err(|e| Error::io(dir.display(), e))?;
    if dir.join("sweep.json").exists() {
        let theirs = read_record(dir)?;
        if theirs.hash != sweep.hash {
            return Err(Error::Sweep {
                dir: dir.display().to_string(),
                msg: format!(
                    "holds results of another sweep file ({} from {}, hash {}; {} has hash {}); \
                     choose another --out or remove that directory",
                    theirs.name,
                    theirs.source,
                    theirs.hash,
                    sweep.source.display(),
                    sweep.hash
                ),
            });
        }
        return Ok(());
    }
    write_atomic(&dir.join("sweep.toml"), sweep.text.as_bytes())?;
    write_json(&dir.join("sweep.json"), &sweep.record())
}

/// A finished chunk of this sweep kept on disk, if there is one (anything else there — a
/// file of another sweep, an unreadable one — is evaluated again and replaced).
fn read_chunk(path: &Path, sweep: &Sweep, c: usize) -> Option<ChunkFile> {
    if !path.exists() {
        return None;
    }
    let chunk: ChunkFile = read_json(path).ok()?;
    let want = sweep.plan.chunk(c);
    let rows_ok =
        chunk.rows.len() == want.len() && chunk.rows.iter().zip(want).all(|(r, p)| r.point == p);
    (chunk.sweep_hash == sweep.hash && chunk.chunk == c && rows_ok).then_some(chunk)
}

/// What acts, ready: a held action, or a loaded policy.
enum ActorState {
    Held,
    #[cfg(feature = "learn")]
    Policy(crate::ppo::eval::Policy),
}

impl ActorState {
    fn new(sweep: &Sweep) -> Result<Self> {
        match &sweep.actor {
            Actor::Fixed(_) | Actor::Scripted => Ok(ActorState::Held),
            #[cfg(feature = "learn")]
            Actor::Policy(dir) => {
                let ck = crate::ppo::Checkpoint::load(dir)?;
                Ok(ActorState::Policy(
                    crate::ppo::eval::Policy::from_checkpoint(&ck, sweep.spec.clone())?,
                ))
            }
            #[cfg(not(feature = "learn"))]
            Actor::Policy(dir) => Err(Error::config(
                "actor.kind",
                format!(
                    "a trained policy ({}) acts only in a paramix built with `--features learn`",
                    dir.display()
                ),
            )),
        }
    }
}

/// Evaluates chunk `c`: envs p·E + e of its points, the swept parameters as a table whose
/// row r is env (offset + r)'s (the table has C·E rows, so that global env g takes row
/// g mod C·E = its index in the chunk), the swept action entries per env.
fn run_chunk(sweep: &Sweep, c: usize, backend: &Backend, actor: &ActorState) -> Result<ChunkFile> {
    let start = Instant::now();
    let plan = sweep.plan;
    let pts = plan.chunk(c);
    let e = plan.episodes;
    let values: Vec<Vec<f32>> = pts.clone().map(|p| sweep.point(p)).collect();
    let mut env_cfg = sweep.env.clone();
    // (variable, parameter) of every swept parameter.
    let params: Vec<(usize, usize)> = sweep
        .vars
        .iter()
        .enumerate()
        .flat_map(|(i, v)| {
            v.targets.iter().filter_map(move |t| match t {
                Target::Param(j) => Some((i, *j)),
                Target::Action(_) => None,
            })
        })
        .collect();
    if !params.is_empty() {
        let rows = (0..plan.chunk_points * e)
            .map(|r| {
                let p = (r / e).min(values.len() - 1);
                params.iter().map(|&(i, _)| values[p][i]).collect()
            })
            .collect();
        let columns = params
            .iter()
            .map(|&(_, j)| sweep.spec.params[j].name.to_string())
            .collect();
        env_cfg.params_mut().set_table(Table { columns, rows })?;
    }
    let n = pts.len() * e;
    let opts = RunnerOptions {
        env_offset: plan.env_offset(c),
        ..RunnerOptions::default()
    };
    let mut env = env_cfg.make(n, backend, opts)?;
    let what = format!("sweep {} chunk {c}", sweep.name);
    let ends = match actor {
        ActorState::Held => {
            let base = match &sweep.actor {
                Actor::Fixed(a) => a.clone(),
                _ => sweep.spec.action_default.clone(),
            };
            let mut actions = Vec::with_capacity(n * base.len());
            for v in &values {
                let mut a = base.clone();
                for (var, x) in sweep.vars.iter().zip(v) {
                    for t in &var.targets {
                        if let Target::Action(j) = t {
                            a[*j] = *x;
                        }
                    }
                }
                for _ in 0..e {
                    actions.extend_from_slice(&a);
                }
            }
            let k = env_cfg.held_steps();
            first_episodes(
                env.as_mut(),
                sweep.seed,
                Acting::Held {
                    actions: &actions,
                    k,
                },
                &what,
            )?
        }
        #[cfg(feature = "learn")]
        ActorState::Policy(p) => first_episodes(
            env.as_mut(),
            sweep.seed,
            Acting::Observing(&|obs| p.act(obs)),
            &what,
        )?,
    };
    let rows = pts
        .clone()
        .zip(values)
        .zip(ends.chunks(e))
        .map(|((point, values), eps)| PointRow {
            point,
            values,
            metrics: sweep.metrics.iter().map(|m| m.of(eps)).collect(),
        })
        .collect();
    Ok(ChunkFile {
        sweep_hash: sweep.hash.clone(),
        chunk: c,
        adapter: env.backend_name(),
        // In `paramix bench`'s unit: octorotor control periods, other envs' agent steps (an
        // assist step is its 0.1 s with the five physics sub-steps).
        env_steps: ends.iter().map(|x| env_cfg.env_steps(x)).sum(),
        seconds: start.elapsed().as_secs_f64(),
        rows,
    })
}
