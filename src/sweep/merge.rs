//! `paramix sweep merge`: checks that a directory holds every shard of one sweep, unmodified,
//! and writes `results.csv` (every point, by index).

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::report::write_atomic;
use crate::sweep::files::{self, PointRow};
use crate::sweep::{read_record, Plan, Shard, SweepRecord};

/// What a merge found and wrote.
#[derive(Clone, Debug, Serialize)]
pub struct MergeSummary {
    pub sweep: String,
    pub sweep_hash: String,
    pub shards: usize,
    pub points: usize,
    pub adapters: Vec<String>,
    pub results: PathBuf,
}

/// Shard files (`shard-k-of-K.jsonl`) in `dir`: (k, K, path).
fn shard_files(dir: &Path) -> Result<Vec<(usize, usize, PathBuf)>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir.display(), e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir.display(), e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let parsed = name
            .strip_prefix("shard-")
            .and_then(|r| r.strip_suffix(".jsonl"))
            .and_then(|r| r.split_once("-of-"))
            .and_then(|(k, n)| Some((k.parse().ok()?, n.parse().ok()?)));
        if let Some((k, n)) = parsed {
            out.push((k, n, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Merges the shards of `dir` (of `shards` shards; by default the one shard count present)
/// into `dir/results.csv`. Refuses, naming every offending file: missing shards, shards of
/// another sweep file (their hash differs from `sweep.json`'s), shards modified since they
/// were written (their rows no longer hash to their header's, or their CSV differs from
/// their JSON lines), shards covering other points than the plan gives them.
pub fn merge(dir: &Path, shards: Option<usize>) -> Result<MergeSummary> {
    let record = read_record(dir)?;
    let found = shard_files(dir)?;
    let sweep_err = |msg: String| Error::Sweep {
        dir: dir.display().to_string(),
        msg,
    };
    let count = match shards {
        Some(0) => return Err(Error::config("shards", "K must be ≥ 1")),
        Some(k) => k,
        None => {
            let mut counts: Vec<usize> = found.iter().map(|f| f.1).collect();
            counts.sort_unstable();
            counts.dedup();
            match counts[..] {
                [] => {
                    return Err(sweep_err(
                        "no shard files (shard-k-of-K.jsonl): run the shards first".into(),
                    ))
                }
                [k] => k,
                _ => {
                    return Err(sweep_err(format!(
                        "shards of several shard counts ({}); merge one with --shards K",
                        counts
                            .iter()
                            .map(|k| format!("K = {k}"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )))
                }
            }
        }
    };
    let plan = Plan {
        points: record.points,
        episodes: record.episodes,
        chunk_points: record.chunk_points,
    };
    let mut problems = Vec::new();
    let missing: Vec<usize> = (0..count)
        .filter(|k| !found.iter().any(|f| f.0 == *k && f.1 == count))
        .collect();
    if !missing.is_empty() {
        problems.push(format!(
            "missing {} of {count} shards: {} (run each with `paramix sweep run {} --out {} \
             --shard k/{count}`)",
            missing.len(),
            missing
                .iter()
                .map(|k| format!("shard-{k}-of-{count}.jsonl"))
                .collect::<Vec<_>>()
                .join(", "),
            record.source,
            dir.display()
        ));
    }
    let mut rows: Vec<PointRow> = Vec::with_capacity(record.points);
    let mut adapters: Vec<String> = Vec::new();
    for (k, _, path) in found.iter().filter(|f| f.1 == count) {
        match check_shard(path, &record, &plan, Shard { index: *k, count }) {
            Ok((r, a)) => {
                rows.extend(r);
                for x in a {
                    if !adapters.contains(&x) {
                        adapters.push(x);
                    }
                }
            }
            Err(why) => problems.push(format!("{}: {why}", path.display())),
        }
    }
    if !problems.is_empty() {
        return Err(sweep_err(format!(
            "cannot merge ({} problem{}): {}",
            problems.len(),
            if problems.len() == 1 { "" } else { "s" },
            problems.join("; ")
        )));
    }
    let results = files::results_path(dir);
    let csv = files::csv_table(&record.columns, &record.metrics, &rows)?;
    write_atomic(&results, &csv.into_bytes()?)?;
    Ok(MergeSummary {
        sweep: record.name,
        sweep_hash: record.hash,
        shards: count,
        points: rows.len(),
        adapters,
        results,
    })
}

/// One shard's rows and adapters, or what is wrong with it.
fn check_shard(
    path: &Path,
    record: &SweepRecord,
    plan: &Plan,
    shard: Shard,
) -> std::result::Result<(Vec<PointRow>, Vec<String>), String> {
    let (header, rows, intact) = files::read_shard(path)?;
    if header.sweep_hash != record.hash {
        return Err(format!(
            "belongs to another sweep (sweep `{}`, hash {}; this directory's sweep `{}` has \
             hash {})",
            header.sweep, header.sweep_hash, record.name, record.hash
        ));
    }
    if !intact {
        return Err(
            "was modified after it was written (its rows do not match its \
                    header's rows_hash)"
                .into(),
        );
    }
    if header.shard != shard.index || header.shards != shard.count {
        return Err(format!(
            "its header says shard {} of {}",
            header.shard, header.shards
        ));
    }
    let want = plan.shard_points(shard);
    let points_ok =
        rows.len() == want.len() && rows.iter().zip(want.clone()).all(|(r, p)| r.point == p);
    if header.points != [want.start, want.end] || !points_ok {
        return Err(format!(
            "holds other points than points {}..{} of its slice",
            want.start, want.end
        ));
    }
    let width = (record.columns.len(), record.metrics.len());
    if header.columns != record.columns
        || header.metrics != record.metrics
        || rows
            .iter()
            .any(|r| (r.values.len(), r.metrics.len()) != width)
    {
        return Err("its columns differ from the sweep's".into());
    }
    let csv_path = path.with_extension("csv");
    let csv = files::csv_table(&record.columns, &record.metrics, &rows)
        .and_then(|c| c.into_bytes())
        .map_err(|e| e.to_string())?;
    match std::fs::read(&csv_path) {
        Ok(bytes) if bytes == csv => {}
        Ok(_) => {
            return Err(format!(
                "its CSV {} was modified (it differs from the shard's rows)",
                csv_path.display()
            ))
        }
        Err(e) => return Err(format!("its CSV {}: {e}", csv_path.display())),
    }
    Ok((rows, header.adapters))
}
