//! The learning curve of a run (`paramix plot DIR`): mean episodic return from
//! `metrics.csv` against env steps (log axis) and against wall time, drawn to PNG and SVG by
//! the shared chart code in [`crate::report::plot`].

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::report::plot::{line_panels, Panel, Scale, Series};

/// One update of a run's learning curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    pub global_step: f64,
    /// Training wall time since the run started, s (NaN in a table without `time_s`).
    pub time_s: f64,
    pub episodic_return: f64,
}

/// The learning curve of a metrics table, skipping updates in which no episode ended.
pub fn read_curve(csv_path: &Path) -> Result<Vec<CurvePoint>> {
    let bad = |e: &dyn std::fmt::Display| Error::Config {
        path: csv_path.display().to_string(),
        msg: e.to_string(),
    };
    let mut r = csv::Reader::from_path(csv_path).map_err(|e| bad(&e))?;
    let headers = r.headers().map_err(|e| bad(&e))?.clone();
    let col = |name: &str| headers.iter().position(|h| h == name);
    let need = |name: &str| col(name).ok_or_else(|| bad(&format!("no `{name}` column")));
    let (xs, ys) = (need("global_step")?, need("charts/episodic_return")?);
    let ts = col("time_s");
    let mut pts = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| bad(&e))?;
        let num = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok());
        // NaN marks an update in which no episode ended.
        if let (Some(x), Some(y)) = (num(xs), num(ys).filter(|y| y.is_finite())) {
            pts.push(CurvePoint {
                global_step: x,
                time_s: ts.and_then(num).unwrap_or(f64::NAN),
                episodic_return: y,
            });
        }
    }
    Ok(pts)
}

/// Draws `dir/metrics.csv` to `dir/learning_curve.png` and `.svg`: the return against env
/// steps on a log axis and, where the table has `time_s`, against wall time beside it;
/// returns both paths.
pub fn plot_run(dir: &Path) -> Result<Vec<PathBuf>> {
    let pts = read_curve(&dir.join("metrics.csv"))?;
    if pts.is_empty() {
        return Err(Error::config(
            "plot",
            format!(
                "{} has no update with a finished episode",
                dir.join("metrics.csv").display()
            ),
        ));
    }
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let line = |x: fn(&CurvePoint) -> f64| {
        vec![Series::new(
            "episodic return",
            pts.iter().map(|p| (x(p), p.episodic_return)).collect(),
        )]
    };
    let y_label = "mean episodic return (training)";
    // One line: the axis label names it, no legend.
    let mut panels = vec![Panel {
        x_scale: Scale::Log,
        legend: None,
        ..Panel::new("env steps (log scale)", y_label, line(|p| p.global_step))
    }];
    if pts.iter().any(|p| p.time_s.is_finite()) {
        panels.push(Panel {
            legend: None,
            ..Panel::new("wall time (s)", y_label, line(|p| p.time_s))
        });
    }
    let paths = line_panels(
        &dir.join("learning_curve"),
        &format!("{name}: PPO learning curve"),
        &panels,
    )?;
    Ok(paths.to_vec())
}
