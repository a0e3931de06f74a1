//! `paramix sweep report`: a summary table of a merged sweep (`report.md`, `summary.json`)
//! and its figures in `figures/` (PNG and SVG): a heat map per metric for grids of two or
//! more axes (the last two axes span each map, one panel per value of the others), the metric
//! against the swept variable for one-variable sweeps.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::report::plot::{heat_maps, line_chart, tick, HeatMap, Series};
use crate::report::{write_atomic, write_json};
use crate::sweep::files::{results_path, PointRow};
use crate::sweep::{read_record, Metric, SweepRecord};

/// Most heat-map panels a figure holds (a grid with more combinations of its leading axes
/// shows the first ones and says so).
pub const MAX_PANELS: usize = 16;

/// One metric over every point.
#[derive(Clone, Debug, Serialize)]
pub struct MetricSummary {
    pub metric: String,
    /// Points with a value.
    pub points: usize,
    pub min: Option<f64>,
    pub mean: Option<f64>,
    pub max: Option<f64>,
    /// The swept values where the metric is smallest and largest.
    pub argmin: Vec<f32>,
    pub argmax: Vec<f32>,
}

/// What `report` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct SweepReport {
    pub sweep: String,
    pub sweep_hash: String,
    pub points: usize,
    pub columns: Vec<String>,
    pub metrics: Vec<MetricSummary>,
    pub figures: Vec<PathBuf>,
    pub report: PathBuf,
    /// What the figures leave out, if anything.
    pub notes: Vec<String>,
}

/// Reads `DIR/results.csv` (as `merge` wrote it for the sweep of `record`).
pub fn read_results(dir: &Path, record: &SweepRecord) -> Result<Vec<PointRow>> {
    let path = results_path(dir);
    let bad = |msg: String| Error::Config {
        path: path.display().to_string(),
        msg,
    };
    if !path.exists() {
        return Err(Error::Sweep {
            dir: dir.display().to_string(),
            msg: "no results.csv: merge the shards first (`paramix sweep merge DIR`)".into(),
        });
    }
    let mut rd = csv::Reader::from_path(&path).map_err(|e| bad(e.to_string()))?;
    let (nc, nm) = (record.columns.len(), record.metrics.len());
    let mut rows = Vec::new();
    for rec in rd.records() {
        let r = rec.map_err(|e| bad(e.to_string()))?;
        if r.len() != 1 + nc + nm {
            return Err(bad(format!(
                "a row of {} fields, expected {}",
                r.len(),
                1 + nc + nm
            )));
        }
        let num = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| bad(format!("`{s}` is not a number")))
        };
        rows.push(PointRow {
            point: r[0]
                .parse()
                .map_err(|_| bad(format!("`{}` is not a point", &r[0])))?,
            values: (1..=nc)
                .map(|i| num(&r[i]).map(|v| v as f32))
                .collect::<Result<_>>()?,
            metrics: (1 + nc..1 + nc + nm)
                .map(|i| {
                    if r[i].is_empty() {
                        Ok(None)
                    } else {
                        num(&r[i]).map(Some)
                    }
                })
                .collect::<Result<_>>()?,
        });
    }
    Ok(rows)
}

fn summarise(record: &SweepRecord, rows: &[PointRow], m: usize) -> MetricSummary {
    let vals: Vec<(usize, f64)> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.metrics[m].map(|v| (i, v)))
        .collect();
    let pick = |better: fn(f64, f64) -> bool| {
        vals.iter()
            .copied()
            .reduce(|a, b| if better(b.1, a.1) { b } else { a })
    };
    let (min, max) = (pick(|a, b| a < b), pick(|a, b| a > b));
    let n = vals.len();
    MetricSummary {
        metric: record.metrics[m].clone(),
        points: n,
        min: min.map(|x| x.1),
        mean: (n > 0).then(|| vals.iter().map(|x| x.1).sum::<f64>() / n as f64),
        max: max.map(|x| x.1),
        argmin: min.map(|x| rows[x.0].values.clone()).unwrap_or_default(),
        argmax: max.map(|x| rows[x.0].values.clone()).unwrap_or_default(),
    }
}

fn label(record: &SweepRecord, i: usize) -> String {
    match record.units.get(i).filter(|u| !u.is_empty()) {
        Some(u) => format!("{} ({u})", record.columns[i]),
        None => record.columns[i].clone(),
    }
}

fn point_text(record: &SweepRecord, v: &[f32]) -> String {
    record
        .columns
        .iter()
        .zip(v)
        .map(|(c, x)| format!("{c} = {}", tick(*x as f64)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Writes the summary and figures of the merged sweep in `dir`.
pub fn report(dir: &Path) -> Result<SweepReport> {
    let record = read_record(dir)?;
    let rows = read_results(dir, &record)?;
    let metrics: Vec<MetricSummary> = (0..record.metrics.len())
        .map(|m| summarise(&record, &rows, m))
        .collect();
    let mut notes = Vec::new();
    let mut figures = Vec::new();
    let fig_dir = dir.join("figures");
    for (m, name) in record.metrics.iter().enumerate() {
        let stem = fig_dir.join(name);
        let title = format!("{}: {}", record.name, Metric::label(name));
        if record.kind == "grid" && record.axes.len() >= 2 {
            let (maps, left_out) = grid_maps(&record, &rows, m);
            if left_out > 0 && m == 0 {
                notes.push(format!(
                    "heat maps show the first {MAX_PANELS} combinations of the leading axes; \
                     {left_out} more are in results.csv"
                ));
            }
            let k = record.axes.len();
            let marked = maps.iter().any(|m| m.mark != (None, None));
            if marked && m == 0 {
                notes.push("a ring (or a line) marks the fixed actor's own action".into());
            }
            let title = if marked {
                format!("{title} (marked: the actor's own action)")
            } else {
                title
            };
            figures.extend(heat_maps(
                &stem,
                &title,
                &label(&record, k - 2),
                &label(&record, k - 1),
                &Metric::label(name),
                &maps,
            )?);
        } else if record.columns.len() == 1 {
            let mut pts: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| r.metrics[m].map(|v| (r.values[0] as f64, v)))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let series = [Series::new(Metric::label(name), pts)];
            figures.extend(line_chart(
                &stem,
                &title,
                &label(&record, 0),
                &Metric::label(name),
                &series,
            )?);
        } else if m == 0 {
            notes.push(format!(
                "no figure for a {} over {} variables; see results.csv",
                record.kind,
                record.columns.len()
            ));
        }
    }
    let report = dir.join("report.md");
    write_atomic(
        &report,
        markdown(&record, &metrics, &figures, dir, &notes).as_bytes(),
    )?;
    let out = SweepReport {
        sweep: record.name.clone(),
        sweep_hash: record.hash.clone(),
        points: rows.len(),
        columns: record.columns.clone(),
        metrics,
        figures,
        report,
        notes,
    };
    write_json(&dir.join("summary.json"), &out)?;
    Ok(out)
}

/// The heat maps of metric `m` over the last two axes, one per combination of the leading
/// axes (at most [`MAX_PANELS`]), and how many combinations were left out.
fn grid_maps(record: &SweepRecord, rows: &[PointRow], m: usize) -> (Vec<HeatMap>, usize) {
    let k = record.axes.len();
    let (na, nb) = (record.axes[k - 2].len(), record.axes[k - 1].len());
    let plane = na * nb;
    let panels = rows.len() / plane.max(1);
    // Each axis' values in ascending order, and where each index lands.
    let order = |v: &[f32]| {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|a, b| v[*a].total_cmp(&v[*b]));
        let mut at = vec![0; v.len()];
        for (pos, i) in idx.iter().enumerate() {
            at[*i] = pos;
        }
        (idx.iter().map(|i| v[*i] as f64).collect::<Vec<_>>(), at)
    };
    let (xs, x_at) = order(&record.axes[k - 2]);
    let (ys, y_at) = order(&record.axes[k - 1]);
    let maps = (0..panels.min(MAX_PANELS))
        .map(|p| {
            let mut z = vec![None; plane];
            for r in &rows[p * plane..(p + 1) * plane] {
                let local = r.point % plane;
                let (ia, ib) = (local / nb, local % nb);
                z[x_at[ia] * nb + y_at[ib]] = r.metrics[m];
            }
            let lead = &rows[p * plane].values[..k - 2];
            let at = |i: usize| record.reference.get(i).copied().flatten().map(f64::from);
            let mark = (at(k - 2), at(k - 1));
            HeatMap {
                title: point_text(
                    &SweepRecord {
                        columns: record.columns[..k - 2].to_vec(),
                        ..record.clone()
                    },
                    lead,
                ),
                xs: xs.clone(),
                ys: ys.clone(),
                z,
                mark,
            }
        })
        .collect();
    (maps, panels.saturating_sub(MAX_PANELS))
}

fn markdown(
    record: &SweepRecord,
    metrics: &[MetricSummary],
    figures: &[PathBuf],
    dir: &Path,
    notes: &[String],
) -> String {
    let f = |v: Option<f64>| v.map(tick).unwrap_or_else(|| "–".into());
    let mut s = format!(
        "# Sweep `{}`\n\n{} points ({}: {}) × {} episode(s) on the {} env; sweep file {} \
         (hash {}).\n\n| metric | points with a value | min | mean | max | smallest at | \
         largest at |\n|---|---|---|---|---|---|---|\n",
        record.name,
        record.points,
        record.kind,
        record.columns.join(" × "),
        record.episodes,
        record.env,
        record.source,
        record.hash
    );
    for m in metrics {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            m.metric,
            m.points,
            f(m.min),
            f(m.mean),
            f(m.max),
            point_text(record, &m.argmin),
            point_text(record, &m.argmax)
        );
    }
    s += "\n";
    for p in figures
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
    {
        let rel = p.strip_prefix(dir).unwrap_or(p);
        s += &format!("![{}]({})\n\n", rel.display(), rel.display());
    }
    for n in notes {
        s += &format!("Note: {n}\n\n");
    }
    s
}
