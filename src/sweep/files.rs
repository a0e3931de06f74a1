//! The files of a sweep directory and their formats.
//!
//! ```text
//! DIR/sweep.toml                  the sweep file, as run
//! DIR/sweep.json                  its name, hash, points, chunks, columns (SweepRecord)
//! DIR/chunks/chunk-000042.json    a finished chunk: sweep hash, chunk index, its points' rows
//! DIR/shard-k-of-K.jsonl          line 1: ShardHeader (sweep hash, shard, points, a hash of
//!                                 the lines below); then one PointRow per point
//! DIR/shard-k-of-K.csv            the same rows as CSV
//! DIR/results.csv                 every point, by index (`merge`; a single-process run too)
//! ```
//!
//! CSV columns: `point`, the swept variables, the kept metrics; a metric without a value
//! (no episode settled) is an empty cell. Numbers are written in Rust's shortest round-trip
//! form, so equal results are equal files.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hash::fnv1a_hex;
use crate::report::{write_atomic, Csv};
use crate::sweep::Shard;

/// Version of the shard format (in every header).
pub const FORMAT: u32 = 1;

/// One point's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointRow {
    pub point: usize,
    pub values: Vec<f32>,
    pub metrics: Vec<Option<f64>>,
}

/// A finished chunk (`DIR/chunks/chunk-NNNNNN.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkFile {
    pub sweep_hash: String,
    pub chunk: usize,
    pub adapter: String,
    /// Env steps simulated (see [`crate::sweep::RunSummary::env_steps`]) and the wall time
    /// it took, s.
    pub env_steps: u64,
    pub seconds: f64,
    pub rows: Vec<PointRow>,
}

/// The first line of a shard's JSON-lines file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardHeader {
    pub paramix_sweep_shard: u32,
    pub sweep: String,
    pub sweep_hash: String,
    pub shard: usize,
    pub shards: usize,
    /// Points [start, end).
    pub points: [usize; 2],
    pub columns: Vec<String>,
    pub metrics: Vec<String>,
    /// Adapters the shard's chunks ran on.
    pub adapters: Vec<String>,
    /// FNV-1a 64 of every line after this one (each with its newline).
    pub rows_hash: String,
}

pub fn chunk_path(dir: &Path, c: usize) -> PathBuf {
    dir.join("chunks").join(format!("chunk-{c:06}.json"))
}

pub fn shard_paths(dir: &Path, s: Shard) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{}.jsonl", s.stem())),
        dir.join(format!("{}.csv", s.stem())),
    )
}

pub fn results_path(dir: &Path) -> PathBuf {
    dir.join("results.csv")
}

/// The rows as JSON lines (each ending in a newline).
pub fn row_lines(rows: &[PointRow]) -> Result<String> {
    let mut out = String::new();
    for r in rows {
        out += &serde_json::to_string(r).map_err(|e| Error::config("sweep row", e.to_string()))?;
        out.push('\n');
    }
    Ok(out)
}

/// The rows as CSV text (header: `point`, `columns`, `metrics`).
pub fn csv_table(columns: &[String], metrics: &[String], rows: &[PointRow]) -> Result<Csv> {
    let mut header = vec!["point"];
    header.extend(columns.iter().map(String::as_str));
    header.extend(metrics.iter().map(String::as_str));
    let mut csv = Csv::new(&header)?;
    for r in rows {
        csv.row(
            std::iter::once(r.point.to_string())
                .chain(r.values.iter().map(|v| v.to_string()))
                .chain(
                    r.metrics
                        .iter()
                        .map(|m| m.map(|v| v.to_string()).unwrap_or_default()),
                ),
        )?;
    }
    Ok(csv)
}

/// Writes a shard's CSV, then its JSON lines (header last to be complete: the JSON lines
/// file appears, atomically, once both are written).
pub fn write_shard(dir: &Path, header: &ShardHeader, rows: &[PointRow]) -> Result<[PathBuf; 2]> {
    let s = Shard {
        index: header.shard,
        count: header.shards,
    };
    let (jsonl, csv) = shard_paths(dir, s);
    csv_table(&header.columns, &header.metrics, rows)?.save(&csv)?;
    let lines = row_lines(rows)?;
    let mut h = header.clone();
    h.rows_hash = fnv1a_hex(&[lines.as_bytes()]);
    let mut text = serde_json::to_string(&h).map_err(|e| Error::config("shard", e.to_string()))?;
    text.push('\n');
    text += &lines;
    write_atomic(&jsonl, text.as_bytes())?;
    Ok([jsonl, csv])
}

/// Reads a shard's JSON lines: its header, its rows, and whether the rows still hash to the
/// header's `rows_hash`. Errors say what is wrong with the file.
pub fn read_shard(path: &Path) -> std::result::Result<(ShardHeader, Vec<PointRow>, bool), String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let (first, rest) = text.split_once('\n').ok_or("no header line")?;
    let header: ShardHeader = serde_json::from_str(first)
        .map_err(|e| format!("its header is not a shard header: {e}"))?;
    let rows = rest
        .lines()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str::<PointRow>(l).map_err(|e| format!("line {}: {e}", i + 2))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let intact = fnv1a_hex(&[rest.as_bytes()]) == header.rows_hash;
    Ok((header, rows, intact))
}
