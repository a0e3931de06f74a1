//! The learning curve of a run (`paramix plot DIR`): mean episodic return against env
//! steps from `metrics.csv`, drawn to PNG and SVG with plotters. Text uses a system TrueType
//! font found at run time (DejaVu Sans or Liberation Sans); without one, the curve is drawn
//! without labels rather than failing.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::error::{Error, Result};

const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers the first font found as `sans-serif`, once; whether one was found.
fn font_available() -> bool {
    static FOUND: OnceLock<bool> = OnceLock::new();
    *FOUND.get_or_init(|| {
        FONT_CANDIDATES.iter().any(|p| match std::fs::read(p) {
            Ok(bytes) => plotters::style::register_font(
                "sans-serif",
                FontStyle::Normal,
                Box::leak(bytes.into_boxed_slice()),
            )
            .is_ok(),
            Err(_) => false,
        })
    })
}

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

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    pts: &[(f64, f64)],
    title: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: &dyn std::fmt::Display| Error::Config {
        path: "plot".into(),
        msg: e.to_string(),
    };
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let x_max = pts.iter().map(|p| p.0).fold(1.0, f64::max);
    let (y_lo, y_hi) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let pad = ((y_hi - y_lo) * 0.05).max(1e-3);
    let text = font_available();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(70);
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..x_max, (y_lo - pad)..(y_hi + pad))
        .map_err(|e| err(&e))?;
    if text {
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc("mean episodic return")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| err(&e))?;
    }
    chart
        .draw_series(LineSeries::new(pts.iter().copied(), BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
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
    let title = format!(
        "{} learning curve",
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    );
    let png = dir.join("learning_curve.png");
    let svg = dir.join("learning_curve.svg");
    draw(
        BitMapBackend::new(&png, (800, 500)).into_drawing_area(),
        &pts,
        &title,
    )?;
    draw(
        SVGBackend::new(&svg, (800, 500)).into_drawing_area(),
        &pts,
        &title,
    )?;
    Ok(vec![png, svg])
}
