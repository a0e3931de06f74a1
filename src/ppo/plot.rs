//! The learning curve of a run (`paramix plot DIR`): mean episodic return against env
//! steps from `metrics.csv`, drawn to PNG and SVG by the shared chart code in
//! [`crate::report::plot`].

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::report::plot::{line_chart, Series};

/// (global_step, episodic_return) points of a metrics table, skipping updates in which no
/// episode ended.
pub fn read_curve(csv_path: &Path) -> Result<Vec<(f64, f64)>> {
    let mut r = csv::Reader::from_path(csv_path).map_err(|e| Error::Config {
        path: csv_path.display().to_string(),
        msg: e.to_string(),
    })?;
    let headers = r
        .headers()
        .map_err(|e| Error::Config {
            path: csv_path.display().to_string(),
            msg: e.to_string(),
        })?
        .clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| Error::Config {
                path: csv_path.display().to_string(),
                msg: format!("no `{name}` column"),
            })
    };
    let (xs, ys) = (col("global_step")?, col("charts/episodic_return")?);
    let mut pts = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| Error::Config {
            path: csv_path.display().to_string(),
            msg: e.to_string(),
        })?;
        if let (Some(Ok(x)), Some(Ok(y))) = (
            rec.get(xs).map(str::parse::<f64>),
            rec.get(ys).map(str::parse::<f64>),
        ) {
            pts.push((x, y));
        }
    }
    Ok(pts)
}

/// Draws `dir/metrics.csv` to `dir/learning_curve.png` and `.svg`; returns both paths.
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
    let paths = line_chart(
        &dir.join("learning_curve"),
        &format!("{name}: PPO learning curve"),
        "env steps",
        "mean episodic return (training)",
        &[Series::new("episodic return", pts)],
    )?;
    Ok(paths.to_vec())
}
