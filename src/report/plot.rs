//! Figures: line charts and box plots, each written as PNG and SVG (atomically), with the
//! DejaVu font embedded so nothing depends on the machine's fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::report::temp_path;

/// One line of a line chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed (e.g. a reference or target line).
    pub dashed: bool,
    /// Palette index (default: the series' position), so that related lines — a median and
    /// its band — share a colour.
    pub color: Option<usize>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            dashed: false,
            color: None,
        }
    }
}

const FONT: &str = "sans-serif";
const SIZE: (u32, u32) = (900, 560);

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(path.display(), std::io::Error::other(e.to_string()))
}

/// `stem.png`, `stem.svg` (appended: a stem may contain dots, e.g. `motor3_7.17x`).
fn with_exts(stem: &Path) -> (PathBuf, PathBuf) {
    let s = stem.as_os_str().to_string_lossy();
    (
        PathBuf::from(format!("{s}.png")),
        PathBuf::from(format!("{s}.svg")),
    )
}

fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    C[i % C.len()]
}

/// A tick or axis number as a reader expects it: integers without `.0` and grouped by
/// thousands (`1 800`), SI suffixes from a million (`2 M`, `20 M`, `1.5 G`), other values
/// with at most three decimals and no trailing zeros (`0.25`), tiny ones in e-notation.
/// Every figure's axes use it.
pub fn tick(v: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let a = v.abs();
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if a >= 1e9 {
        return format!("{} G", trim(format!("{:.2}", v / 1e9)));
    }
    if a >= 1e6 {
        return format!("{} M", trim(format!("{:.2}", v / 1e6)));
    }
    if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
        let digits = format!("{}", a.round() as u64);
        let mut out = String::new();
        for (i, c) in digits.chars().enumerate() {
            if i > 0 && (digits.len() - i) % 3 == 0 {
                out.push(' ');
            }
            out.push(c);
        }
        return if v < 0.0 { format!("-{out}") } else { out };
    }
    if a < 1e-3 {
        return format!("{v:.1e}");
    }
    let s = trim(format!("{v:.3}"));
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// A category label as text (no Debug quotes).
fn category(v: &SegmentValue<&String>) -> String {
    match v {
        SegmentValue::Exact(s) | SegmentValue::CenterOf(s) => s.to_string(),
        SegmentValue::Last => String::new(),
    }
}

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = |a: f64, b: f64| {
        let d = if b > a { (b - a) * 0.05 } else { 0.5 };
        (a - d, b + d)
    };
    (if x1 > x0 { (x0, x1) } else { pad(x0, x1) }, pad(y0, y1))
}

fn draw_lines<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let ((x0, x1), (y0, y1)) = bounds(series);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, s) in series.iter().enumerate() {
        let color = palette(s.color.unwrap_or(i));
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        let style = color.stroke_width(2);
        let anno = if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(pts, 6, 4, style))
                .map_err(|e| e.to_string())?
        } else {
            chart
                .draw_series(LineSeries::new(pts, style))
                .map_err(|e| e.to_string())?
        };
        anno.label(s.name.clone()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
        });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Draws a figure twice, through a temp file each: `stem.png` (by `png`) and `stem.svg`
/// (by `svg`), each renamed into place once complete.
fn write_both(
    stem: &Path,
    png: impl FnOnce(&Path) -> std::result::Result<(), String>,
    svg: impl FnOnce(&Path) -> std::result::Result<(), String>,
) -> Result<[PathBuf; 2]> {
    register_font();
    let (png_path, svg_path) = with_exts(stem);
    if let Some(dir) = stem.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    }
    let tmp = temp_path(&png_path);
    png(&tmp).map_err(|e| plot_err(&png_path, e))?;
    std::fs::rename(&tmp, &png_path).map_err(|e| Error::io(png_path.display(), e))?;
    let tmp = temp_path(&svg_path);
    svg(&tmp).map_err(|e| plot_err(&svg_path, e))?;
    std::fs::rename(&tmp, &svg_path).map_err(|e| Error::io(svg_path.display(), e))?;
    Ok([png_path, svg_path])
}

/// Writes `stem.png` and `stem.svg`; returns both paths.
pub fn line_chart(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<[PathBuf; 2]> {
    write_both(
        stem,
        |p| {
            draw_lines(
                BitMapBackend::new(p, SIZE).into_drawing_area(),
                title,
                x_label,
                y_label,
                series,
            )
        },
        |p| {
            draw_lines(
                SVGBackend::new(p, SIZE).into_drawing_area(),
                title,
                x_label,
                y_label,
                series,
            )
        },
    )
}

fn draw_boxes<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    groups: &[(String, Vec<f64>)],
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let all: Vec<f64> = groups
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
    } else {
        (lo - 0.5, lo + 0.5)
    };
    let labels: Vec<String> = groups.iter().map(|(n, _)| n.clone()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(12)
        .x_label_area_size(60)
        .y_label_area_size(64)
        .build_cartesian_2d(labels[..].into_segmented(), (lo as f32)..(hi as f32))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .y_desc(y_label)
        .x_label_formatter(&category)
        .y_label_formatter(&|v| tick(*v as f64))
        .label_style((FONT, 13))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (_, values)) in groups.iter().enumerate() {
        let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        if finite.is_empty() {
            continue;
        }
        let q = Quartiles::new(&finite);
        chart
            .draw_series(std::iter::once(
                Boxplot::new_vertical(SegmentValue::CenterOf(&labels[i]), &q)
                    .width(24)
                    .style(palette(i)),
            ))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Box plots of each group's values, as `stem.png` and `stem.svg`.
pub fn box_plot(
    stem: &Path,
    title: &str,
    y_label: &str,
    groups: &[(String, Vec<f64>)],
) -> Result<[PathBuf; 2]> {
    write_both(
        stem,
        |p| {
            draw_boxes(
                BitMapBackend::new(p, SIZE).into_drawing_area(),
                title,
                y_label,
                groups,
            )
        },
        |p| {
            draw_boxes(
                SVGBackend::new(p, SIZE).into_drawing_area(),
                title,
                y_label,
                groups,
            )
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_read_as_numbers() {
        for (v, want) in [
            (2e6, "2 M"),
            (2e7, "20 M"),
            (1.5e9, "1.5 G"),
            (2_500_000.0, "2.5 M"),
            (1800.0, "1 800"),
            (-12_000.0, "-12 000"),
            (5.0, "5"),
            (0.0, "0"),
            (0.25, "0.25"),
            (2.5, "2.5"),
            (0.1 + 0.2, "0.3"),
            (0.0002, "2.0e-4"),
        ] {
            assert_eq!(tick(v), want, "{v}");
        }
    }

    /// The labels a rendered figure carries: no `.0` on integer ticks, SI suffixes on large
    /// counts, no quotes around categories.
    #[test]
    fn rendered_figures_carry_clean_labels() {
        let dir = tempfile::tempdir().unwrap();
        let s = vec![Series::new(
            "return",
            (0..=10)
                .map(|i| (i as f64 * 2e6, 1800.0 + i as f64 * 10.0))
                .collect(),
        )];
        let [_, svg] =
            line_chart(&dir.path().join("c"), "curve", "env steps", "return", &s).unwrap();
        let text = std::fs::read_to_string(svg).unwrap();
        // plotters writes each label on its own line inside <text>.
        assert!(
            text.contains("\n20 M\n") && text.contains("\n1 800\n"),
            "{text}"
        );
        assert!(
            !text.contains(".0\n") && !text.contains("\n2000000"),
            "{text}"
        );
        let g = vec![
            ("nominal".to_string(), vec![1.0, 2.0, 3.0]),
            ("hybrid_episode".to_string(), vec![2.0, 3.0, 4.0]),
        ];
        let [_, svg] = box_plot(&dir.path().join("d"), "boxes", "m", &g).unwrap();
        let text = std::fs::read_to_string(svg).unwrap();
        assert!(
            text.contains("\nnominal\n") && text.contains("\nhybrid_episode\n"),
            "{text}"
        );
        assert!(
            !text.contains("&quot;") && !text.contains("\"nominal\""),
            "{text}"
        );
    }

    #[test]
    fn writes_png_and_svg_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let s = vec![Series::new(
            "sin",
            (0..100)
                .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
                .collect(),
        )];
        let [png, svg] = line_chart(&dir.path().join("a"), "A title", "t (s)", "y", &s).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 5_000);
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("A title") && text.contains("sin"));
        let g = vec![
            ("one".to_string(), vec![1.0, 2.0, 3.0, 4.0]),
            ("two".to_string(), vec![2.0, 3.0, 5.0]),
        ];
        let [png, _] = box_plot(&dir.path().join("b"), "Boxes", "m", &g).unwrap();
        assert!(png.exists());
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 4, "no temp files left: {names:?}");
    }
}
