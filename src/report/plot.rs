//! Figures: line charts (one or several panels, linear or log axes), box plots and heat maps, each
//! written as PNG and SVG (atomically), with the DejaVu font embedded so nothing depends on
//! the machine's fonts. Every axis labels its ticks with [`tick`]; a box whose values are all
//! identical is labelled so (see [`distinct`]).

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};
use crate::report::temp_path;

pub use plotters::chart::SeriesLabelPosition;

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
/// Width of each panel of a figure with several.
const PANEL_WIDTH: u32 = 700;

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
    const C: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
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

/// How an axis maps its values: evenly, or by decades (a log axis, for quantities that
/// span orders of magnitude: runs of 3 M and 20 M env steps, errors from 0.1 % to 1 000 %).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Scale {
    #[default]
    Linear,
    /// Base 10; ticks at 1, 2 and 5 × 10^k (or every power of ten); values ≤ 0 are not drawn.
    Log,
}

impl Scale {
    fn shows(self, v: f64) -> bool {
        v.is_finite() && (self == Scale::Linear || v > 0.0)
    }
    fn to_axis(self, v: f64) -> f64 {
        match self {
            Scale::Linear => v,
            Scale::Log => v.log10(),
        }
    }
    fn from_axis(self, v: f64) -> f64 {
        match self {
            Scale::Linear => v,
            Scale::Log => 10f64.powf(v),
        }
    }
}

/// One chart of a figure: its axes and its lines.
#[derive(Clone, Debug)]
pub struct Panel {
    pub x_label: String,
    pub y_label: String,
    pub x_scale: Scale,
    pub y_scale: Scale,
    pub series: Vec<Series>,
    /// Where the legend goes (default: middle right); `None` for none (panels that show
    /// the same series need it once).
    pub legend: Option<SeriesLabelPosition>,
}

impl Panel {
    /// Linear axes, with a legend.
    pub fn new(
        x_label: impl Into<String>,
        y_label: impl Into<String>,
        series: Vec<Series>,
    ) -> Self {
        Self {
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            series,
            legend: Some(SeriesLabelPosition::MiddleRight),
        }
    }
}

/// An axis of a line chart: plotters' linear axis, or a log axis with decade ticks; either
/// labels its ticks with [`tick`].
struct Axis {
    scale: Scale,
    range: Range<f64>,
    /// The linear map from the axis value (`v`, or `log10 v`) to pixels.
    inner: RangedCoordf64,
}

impl Axis {
    fn new(scale: Scale, (lo, hi): (f64, f64)) -> Self {
        Self {
            scale,
            range: lo..hi,
            inner: (scale.to_axis(lo)..scale.to_axis(hi)).into(),
        }
    }
}

impl Ranged for Axis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(&self.scale.to_axis(*v), limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        match self.scale {
            Scale::Linear => self.inner.key_points(hint),
            Scale::Log => {
                let (lo, hi) = (self.range.start, self.range.end);
                let max = hint.max_num_points();
                let ticks = if hint.weight().allow_light_points() {
                    log_light_ticks(lo, hi, max)
                } else {
                    log_ticks(lo, hi, max)
                };
                if ticks.len() >= 2 || hint.weight().allow_light_points() {
                    ticks
                } else {
                    // Less than a digit step wide: evenly spaced values, placed by the log map.
                    RangedCoordf64::from(lo..hi).key_points(max)
                }
            }
        }
    }

    fn range(&self) -> Range<f64> {
        self.range.clone()
    }
}

impl ValueFormatter<f64> for Axis {
    fn format(v: &f64) -> String {
        tick(*v)
    }
}

/// `m × 10^k` within [lo, hi] for each mantissa `m`, ascending.
fn decade_multiples(lo: f64, hi: f64, mantissas: &[f64]) -> Vec<f64> {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let eps = 1e-9;
    (k0..=k1)
        .flat_map(|k| {
            mantissas.iter().map(move |m| {
                // Dividing by 10^-k keeps 0.2, 0.05 exact where multiplying by 1e-1 would not.
                if k >= 0 {
                    m * 10f64.powi(k)
                } else {
                    m / 10f64.powi(-k)
                }
            })
        })
        .filter(|v| *v >= lo * (1.0 - eps) && *v <= hi * (1.0 + eps))
        .collect()
}

/// Labelled ticks of a log axis: 1-2-5 of each decade where at most `max` fit, else the
/// powers of ten (every n-th over many decades); every digit where 1-2-5 gives fewer than
/// three (a span under a decade).
fn log_ticks(lo: f64, hi: f64, max: usize) -> Vec<f64> {
    let max = max.max(2);
    let tens = decade_multiples(lo, hi, &[1.0]);
    if tens.len() > max {
        let step = tens.len().div_ceil(max);
        return tens.into_iter().step_by(step).collect();
    }
    let one_two_five = decade_multiples(lo, hi, &[1.0, 2.0, 5.0]);
    if one_two_five.len() > max {
        return tens;
    }
    if one_two_five.len() >= 3 {
        return one_two_five;
    }
    let digits = decade_multiples(lo, hi, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    if digits.len() <= max {
        digits
    } else {
        one_two_five
    }
}

/// Grid lines of a log axis: every digit of every decade, or the powers of ten if too many.
fn log_light_ticks(lo: f64, hi: f64, max: usize) -> Vec<f64> {
    let all = decade_multiples(lo, hi, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    if all.len() <= max {
        all
    } else {
        decade_multiples(lo, hi, &[1.0])
    }
}

/// The extent of `values` on a `scale` axis, widened by `pad` of the span on each side
/// (half a unit, or half a decade, when all values are equal).
fn extent(values: impl Iterator<Item = f64>, scale: Scale, pad: f64) -> (f64, f64) {
    let (a, b) = values
        .filter(|v| scale.shows(*v))
        .map(|v| scale.to_axis(v))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !a.is_finite() {
        return (scale.from_axis(0.0), scale.from_axis(1.0));
    }
    let d = if b > a { (b - a) * pad } else { 0.5 };
    (scale.from_axis(a - d), scale.from_axis(b + d))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    p: &Panel,
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    let lines: Vec<Vec<(f64, f64)>> = p
        .series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|(x, y)| p.x_scale.shows(*x) && p.y_scale.shows(*y))
                .collect()
        })
        .collect();
    let all = || lines.iter().flatten();
    let x = extent(all().map(|p| p.0), p.x_scale, 0.0);
    let y = extent(all().map(|p| p.1), p.y_scale, 0.05);
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(Axis::new(p.x_scale, x), Axis::new(p.y_scale, y))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .label_style((FONT, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (s, pts)) in p.series.iter().zip(lines).enumerate() {
        let color = palette(s.color.unwrap_or(i));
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
        // The legend's sample is dashed where the line is.
        let gap = if s.dashed { 12 } else { 8 };
        anno.label(s.name.clone()).legend(move |(x, y)| {
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (8, 0)], color.stroke_width(2))
                + PathElement::new(vec![(gap, 0), (20, 0)], color.stroke_width(2))
        });
    }
    if let (Some(at), false) = (&p.legend, p.series.is_empty()) {
        chart
            .configure_series_labels()
            .position(at.clone())
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A title over panels side by side.
fn draw_lines<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    panels: &[Panel],
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let body = root.titled(title, (FONT, 22)).map_err(|e| e.to_string())?;
    for (area, p) in body
        .split_evenly((1, panels.len().max(1)))
        .iter()
        .zip(panels)
    {
        draw_panel(area, p)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Draws a figure of `size` pixels twice: `stem.png` (`png` draws on a bitmap backend over
/// an RGB buffer, which the `png` crate encodes) and `stem.svg` (`svg` draws on an SVG
/// backend), each through a temp file renamed into place once complete.
fn write_both(
    stem: &Path,
    size: (u32, u32),
    png: impl FnOnce(BitMapBackend<'_>) -> std::result::Result<(), String>,
    svg: impl FnOnce(SVGBackend<'_>) -> std::result::Result<(), String>,
) -> Result<[PathBuf; 2]> {
    register_font();
    let (png_path, svg_path) = with_exts(stem);
    if let Some(dir) = stem.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    }
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    png(BitMapBackend::with_buffer(&mut rgb, size)).map_err(|e| plot_err(&png_path, e))?;
    let tmp = temp_path(&png_path);
    encode_png(&tmp, size, &rgb).map_err(|e| plot_err(&png_path, e))?;
    std::fs::rename(&tmp, &png_path).map_err(|e| Error::io(png_path.display(), e))?;
    let tmp = temp_path(&svg_path);
    svg(SVGBackend::new(&tmp, size)).map_err(|e| plot_err(&svg_path, e))?;
    std::fs::rename(&tmp, &svg_path).map_err(|e| Error::io(svg_path.display(), e))?;
    Ok([png_path, svg_path])
}

/// Writes an 8-bit RGB image as a PNG file.
fn encode_png(path: &Path, size: (u32, u32), rgb: &[u8]) -> std::result::Result<(), String> {
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| e.to_string())?;
    w.write_image_data(rgb).map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())
}

/// A line chart with linear axes, as `stem.png` and `stem.svg`; returns both paths.
pub fn line_chart(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<[PathBuf; 2]> {
    line_panels(
        stem,
        title,
        &[Panel::new(x_label, y_label, series.to_vec())],
    )
}

/// Line charts side by side under one title (e.g. one quantity against env steps and
/// against wall time), as `stem.png` and `stem.svg`; returns both paths.
pub fn line_panels(stem: &Path, title: &str, panels: &[Panel]) -> Result<[PathBuf; 2]> {
    let size = if panels.len() <= 1 {
        SIZE
    } else {
        (PANEL_WIDTH * panels.len() as u32, SIZE.1)
    };
    write_both(
        stem,
        size,
        |b| draw_lines(b.into_drawing_area(), title, panels),
        |b| draw_lines(b.into_drawing_area(), title, panels),
    )
}

/// How many different finite values `values` holds (exact equality). Repeated trials of a
/// deterministic condition — fixed start state, plant and estimate — give 1.
pub fn distinct(values: &[f64]) -> usize {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v.len()
}

/// What a box of a box plot draws: the quartiles (linearly interpolated), Tukey's
/// whiskers — the most extreme values within 1.5 interquartile ranges of the box, so a
/// whisker never reaches beyond the data (a count's never below 0) — and the values beyond
/// them.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub whisker_low: f64,
    pub whisker_high: f64,
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// The box of finite, non-empty `values`.
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let pos = p * (v.len() - 1) as f64;
            let (i, f) = (pos.floor() as usize, pos - pos.floor());
            if i + 1 < v.len() {
                v[i] + (v[i + 1] - v[i]) * f
            } else {
                v[i]
            }
        };
        let (q1, median, q3) = (q(0.25), q(0.5), q(0.75));
        let iqr = q3 - q1;
        let (lo_f, hi_f) = (q1 - 1.5 * iqr, q3 + 1.5 * iqr);
        let inside: Vec<f64> = v
            .iter()
            .copied()
            .filter(|x| *x >= lo_f && *x <= hi_f)
            .collect();
        Self {
            q1,
            median,
            q3,
            whisker_low: inside.first().copied().unwrap_or(q1).min(q1),
            whisker_high: inside.last().copied().unwrap_or(q3).max(q3),
            outliers: v
                .iter()
                .copied()
                .filter(|x| *x < lo_f || *x > hi_f)
                .collect(),
        }
    }
}

/// What a box plot says under a box whose values are all identical (drawn as one line).
fn single_value_label(n: usize) -> String {
    format!("1 distinct of {n}")
}

/// The footnote of a box plot with such a box.
const SINGLE_VALUE_NOTE: &str =
    "1 distinct of n: all n values identical, every trial came out the same (deterministic), so the box is one line";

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
    let finite: Vec<Vec<f64>> = groups
        .iter()
        .map(|(_, v)| v.iter().copied().filter(|v| v.is_finite()).collect())
        .collect();
    // A box of n ≥ 2 identical values collapses to a line; it is labelled as such.
    let single: Vec<bool> = finite
        .iter()
        .map(|v| v.len() >= 2 && distinct(v) == 1)
        .collect();
    let any_single = single.iter().any(|s| *s);
    let (lo, hi) = finite
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    // Room above the top box for its label.
    let top = if any_single { 0.12 } else { 0.05 };
    // Values that cannot be negative (counts, distances) keep the axis at or above 0.
    let floor = if lo >= 0.0 { 0.0 } else { f64::NEG_INFINITY };
    let (lo, hi) = if lo.is_finite() && hi > lo {
        ((lo - 0.05 * (hi - lo)).max(floor), hi + top * (hi - lo))
    } else if lo.is_finite() {
        (lo - 0.5, lo + 0.5)
    } else {
        (0.0, 1.0)
    };
    let body = root.titled(title, (FONT, 22)).map_err(|e| e.to_string())?;
    let body = if any_single {
        let h = body.dim_in_pixel().1 as i32;
        let (chart_area, foot) = body.split_vertically(h - 24);
        foot.draw(&Text::new(SINGLE_VALUE_NOTE, (16, 2), (FONT, 14)))
            .map_err(|e| e.to_string())?;
        chart_area
    } else {
        body
    };
    let labels: Vec<String> = groups.iter().map(|(n, _)| n.clone()).collect();
    let mut chart = ChartBuilder::on(&body)
        .margin(12)
        .x_label_area_size(60)
        .y_label_area_size(64)
        .build_cartesian_2d(labels[..].into_segmented(), (lo as f32)..(hi as f32))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .y_desc(y_label)
        // Every box named (plotters thins the labels of a long axis otherwise).
        .x_labels(labels.len() + 1)
        .x_label_formatter(&category)
        .y_label_formatter(&|v| tick(*v as f64))
        .label_style((FONT, 13))
        .draw()
        .map_err(|e| e.to_string())?;
    let above = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Center, VPos::Bottom));
    for (i, values) in finite.iter().enumerate() {
        if values.is_empty() {
            continue;
        }
        let at = SegmentValue::CenterOf(&labels[i]);
        let b = BoxStats::of(values);
        let style = palette(i).stroke_width(if single[i] { 3 } else { 1 });
        // Offsets in pixels from the median's point: the box, the median line and the
        // whiskers, drawn from the chart's own map of values to pixels.
        let y_px = |v: f64| chart.as_coord_spec().translate(&(at.clone(), v as f32)).1;
        let y0 = y_px(b.median);
        let rel = |v: f64| y_px(v) - y0;
        let (w, cap) = (12, 6);
        let glyph = EmptyElement::at((at.clone(), b.median as f32))
            + Rectangle::new([(-w, rel(b.q3)), (w, rel(b.q1))], style)
            + PathElement::new(vec![(-w, 0), (w, 0)], style)
            + PathElement::new(vec![(0, rel(b.q3)), (0, rel(b.whisker_high))], style)
            + PathElement::new(vec![(0, rel(b.q1)), (0, rel(b.whisker_low))], style)
            + PathElement::new(
                vec![(-cap, rel(b.whisker_high)), (cap, rel(b.whisker_high))],
                style,
            )
            + PathElement::new(
                vec![(-cap, rel(b.whisker_low)), (cap, rel(b.whisker_low))],
                style,
            );
        chart
            .plotting_area()
            .draw(&glyph)
            .map_err(|e| e.to_string())?;
        // The mean, which the tables report, as a cross.
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let m = 5;
        chart
            .plotting_area()
            .draw(
                &(EmptyElement::at((at.clone(), mean as f32))
                    + PathElement::new(vec![(-m, -m), (m, m)], style)
                    + PathElement::new(vec![(-m, m), (m, -m)], style)),
            )
            .map_err(|e| e.to_string())?;
        for &o in &b.outliers {
            chart
                .plotting_area()
                .draw(&(EmptyElement::at((at.clone(), o as f32)) + Circle::new((0, 0), 2, style)))
                .map_err(|e| e.to_string())?;
        }
        if single[i] {
            let label = single_value_label(values.len());
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((at, values[0] as f32))
                        + Text::new(label, (0, -6), above.clone()),
                ))
                .map_err(|e| e.to_string())?;
        }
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
        SIZE,
        |b| draw_boxes(b.into_drawing_area(), title, y_label, groups),
        |b| draw_boxes(b.into_drawing_area(), title, y_label, groups),
    )
}

/// One heat map of a figure: z over the grid `xs` × `ys`.
#[derive(Clone, Debug)]
pub struct HeatMap {
    /// Panel title (empty: none).
    pub title: String,
    /// Cell centres, ascending.
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    /// `z[ix * ys.len() + iy]`; `None` (or a non-finite value) is drawn grey.
    pub z: Vec<Option<f64>>,
    /// A setting to mark (e.g. a controller's own): a ring at (x, y), or a line where only
    /// one coordinate is given.
    pub mark: (Option<f64>, Option<f64>),
}

/// Viridis, sampled at nine stops (perceptually uniform, readable in grey and by most
/// colour-blind readers).
const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (71, 44, 122),
    (59, 81, 139),
    (44, 113, 142),
    (33, 144, 141),
    (39, 173, 129),
    (92, 200, 99),
    (170, 220, 50),
    (253, 231, 37),
];

/// The viridis colour of `t` in [0, 1] (clamped), linearly between the stops.
pub fn viridis(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + (q as f64 - p as f64) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Cell edges around centres `c`: midpoints between neighbours, half a step beyond the ends.
fn cell_edges(c: &[f64]) -> Vec<f64> {
    match c.len() {
        0 => vec![0.0, 1.0],
        1 => vec![c[0] - 0.5, c[0] + 0.5],
        n => {
            let mut e = Vec::with_capacity(n + 1);
            e.push(c[0] - (c[1] - c[0]) / 2.0);
            e.extend(c.windows(2).map(|w| (w[0] + w[1]) / 2.0));
            e.push(c[n - 1] + (c[n - 1] - c[n - 2]) / 2.0);
            e
        }
    }
}

const NO_VALUE: RGBColor = RGBColor(200, 200, 200);

fn draw_heat_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    m: &HeatMap,
    labels: (&str, &str),
    (lo, hi): (f64, f64),
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    let (ex, ey) = (cell_edges(&m.xs), cell_edges(&m.ys));
    let mut b = ChartBuilder::on(area);
    b.margin(12).x_label_area_size(44).y_label_area_size(64);
    if !m.title.is_empty() {
        b.caption(m.title.as_str(), (FONT, 16));
    }
    let mut chart = b
        .build_cartesian_2d(
            Axis::new(Scale::Linear, (ex[0], ex[ex.len() - 1])),
            Axis::new(Scale::Linear, (ey[0], ey[ey.len() - 1])),
        )
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(labels.0)
        .y_desc(labels.1)
        .label_style((FONT, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    let span = if hi > lo { hi - lo } else { 1.0 };
    let cells = (0..m.xs.len()).flat_map(|ix| {
        let (ex, ey) = (&ex, &ey);
        (0..m.ys.len()).map(move |iy| {
            let z = m.z.get(ix * m.ys.len() + iy).copied().flatten();
            let color = match z {
                Some(v) if v.is_finite() => viridis((v - lo) / span),
                _ => NO_VALUE,
            };
            Rectangle::new([(ex[ix], ey[iy]), (ex[ix + 1], ey[iy + 1])], color.filled())
        })
    });
    chart.draw_series(cells).map_err(|e| e.to_string())?;
    let (x0, x1, y0, y1) = (ex[0], ex[ex.len() - 1], ey[0], ey[ey.len() - 1]);
    let line = match m.mark {
        (Some(x), Some(y)) => {
            for (r, c) in [(9, BLACK), (7, WHITE), (5, BLACK)] {
                chart
                    .draw_series(std::iter::once(Circle::new((x, y), r, c.stroke_width(2))))
                    .map_err(|e| e.to_string())?;
            }
            None
        }
        (Some(x), None) => Some(vec![(x, y0), (x, y1)]),
        (None, Some(y)) => Some(vec![(x0, y), (x1, y)]),
        (None, None) => None,
    };
    if let Some(pts) = line {
        for (w, c) in [(5, BLACK), (2, WHITE)] {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    pts.clone(),
                    c.stroke_width(w),
                )))
                .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// The colour bar from `lo` to `hi` with its label.
fn draw_colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    label: &str,
    (lo, hi): (f64, f64),
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    let hi = if hi > lo { hi } else { lo + 1.0 };
    let mut chart = ChartBuilder::on(area)
        .margin_top(40)
        .margin_bottom(56)
        .margin_right(40)
        .y_label_area_size(56)
        .right_y_label_area_size(0)
        .build_cartesian_2d(0.0..1.0, Axis::new(Scale::Linear, (lo, hi)))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(label)
        .label_style((FONT, 13))
        .draw()
        .map_err(|e| e.to_string())?;
    let steps = 64;
    let strips = (0..steps).map(|i| {
        let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
        Rectangle::new(
            [(0.0, lo + a * (hi - lo)), (1.0, lo + b * (hi - lo))],
            viridis((a + b) / 2.0).filled(),
        )
    });
    chart.draw_series(strips).map_err(|e| e.to_string())?;
    Ok(())
}

fn draw_heat_maps<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    labels: (&str, &str, &str),
    maps: &[HeatMap],
    cols: usize,
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let body = root.titled(title, (FONT, 22)).map_err(|e| e.to_string())?;
    let (lo, hi) = maps
        .iter()
        .flat_map(|m| m.z.iter().flatten())
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let w = body.dim_in_pixel().0 as i32;
    let (grid, bar) = body.split_horizontally(w - COLOUR_BAR_WIDTH as i32);
    let rows = maps.len().div_ceil(cols.max(1)).max(1);
    for (area, m) in grid.split_evenly((rows, cols.max(1))).iter().zip(maps) {
        draw_heat_panel(area, m, (labels.0, labels.1), (lo, hi))?;
    }
    draw_colour_bar(&bar, labels.2, (lo, hi))?;
    root.present().map_err(|e| e.to_string())
}

/// Width of a heat-map figure's colour bar, px.
const COLOUR_BAR_WIDTH: u32 = 130;
/// Size of one heat-map panel, px.
const HEAT_PANEL: (u32, u32) = (560, 480);

/// Heat maps (one panel each, rows of ⌈√n⌉ up to four) on one colour scale with a colour bar
/// labelled `z_label`, as `stem.png` and `stem.svg`; cells without a value are grey.
pub fn heat_maps(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    z_label: &str,
    maps: &[HeatMap],
) -> Result<[PathBuf; 2]> {
    for m in maps {
        if m.z.len() != m.xs.len() * m.ys.len() {
            return Err(Error::Shape {
                what: format!("heat map `{}`", m.title),
                expected: m.xs.len() * m.ys.len(),
                got: m.z.len(),
            });
        }
    }
    let cols = ((maps.len() as f64).sqrt().ceil() as usize).clamp(1, 4);
    let rows = maps.len().div_ceil(cols).max(1) as u32;
    let size = (
        HEAT_PANEL.0 * cols as u32 + COLOUR_BAR_WIDTH,
        HEAT_PANEL.1 * rows + 40,
    );
    let labels = (x_label, y_label, z_label);
    write_both(
        stem,
        size,
        |b| draw_heat_maps(b.into_drawing_area(), title, labels, maps, cols),
        |b| draw_heat_maps(b.into_drawing_area(), title, labels, maps, cols),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_whiskers_stay_inside_the_data() {
        // A count: mostly zeros and a long tail. Tukey's fence below q1 is negative, the
        // whisker is the smallest value, 0.
        let counts = [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 5.0, 8.0, 40.0, 180.0];
        let b = BoxStats::of(&counts);
        assert_eq!((b.q1, b.median), (0.0, 2.0));
        assert!(b.q1 - 1.5 * (b.q3 - b.q1) < 0.0);
        assert_eq!(b.whisker_low, 0.0);
        assert_eq!(b.whisker_high, 8.0);
        assert_eq!(b.outliers, vec![40.0, 180.0]);
        let one = BoxStats::of(&[3.0]);
        assert_eq!(
            (one.whisker_low, one.median, one.whisker_high),
            (3.0, 3.0, 3.0)
        );
        for k in 1..40 {
            let v: Vec<f64> = (0..k)
                .map(|i| ((i * 37) % 11) as f64 * (i % 3) as f64)
                .collect();
            let b = BoxStats::of(&v);
            let (min, max) = (
                v.iter().cloned().fold(f64::MAX, f64::min),
                v.iter().cloned().fold(f64::MIN, f64::max),
            );
            assert!(
                b.whisker_low >= min && b.whisker_high <= max,
                "{v:?}: {b:?}"
            );
            assert!(
                b.whisker_low <= b.q1
                    && b.q1 <= b.median
                    && b.median <= b.q3
                    && b.q3 <= b.whisker_high
            );
        }
    }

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

    /// The text of every `<text>` element of an SVG, one label per entry.
    fn labels(svg: &Path) -> Vec<String> {
        let text = std::fs::read_to_string(svg).unwrap();
        text.split("<text")
            .skip(1)
            .filter_map(|t| t.split_once('>'))
            .map(|(_, rest)| {
                rest.split("</text>")
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_string()
            })
            .collect()
    }

    #[test]
    fn log_ticks_read_as_numbers_in_every_decade_span() {
        // One decade: 1-2-5 ticks, not only the one power of ten.
        assert_eq!(log_ticks(2e6, 2e7, 11), vec![2e6, 5e6, 1e7, 2e7]);
        // Under a decade: every digit.
        assert_eq!(log_ticks(2e6, 6e6, 11), vec![2e6, 3e6, 4e6, 5e6, 6e6]);
        // Over six decades: 1-2-5 would give 19 ticks, so the powers of ten.
        assert_eq!(
            log_ticks(1e-3, 1e3, 11),
            vec![1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1000.0]
        );
        // Over thirty: every n-th power, no more than asked for.
        assert!(log_ticks(1.0, 1e30, 11).len() <= 11);
        // Narrower than a digit step: no power-of-ten tick at all, so none from here.
        assert!(log_ticks(2.1e6, 2.9e6, 11).is_empty());
        assert_eq!(
            decade_multiples(0.01, 1.0, &[1.0, 2.0, 5.0]),
            vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
        );
    }

    #[test]
    fn distinct_counts_different_values() {
        assert_eq!(distinct(&[1.5, 1.5, 1.5]), 1);
        assert_eq!(distinct(&[1.5, 1.5000001, 1.5]), 2);
        assert_eq!(distinct(&[3.0, 1.0, 2.0, 1.0, f64::NAN]), 3);
        assert_eq!(distinct(&[]), 0);
    }

    /// A box of identical values says so on the figure (its label and the footnote); a box
    /// that varies, or one with a single value, does not.
    #[test]
    fn box_plot_labels_a_box_of_identical_values() {
        let dir = tempfile::tempdir().unwrap();
        let g = vec![
            ("nominal".to_string(), vec![3.657; 20]),
            ("hybrid_episode".to_string(), vec![0.8, 0.85, 0.9, 1.1]),
            ("one".to_string(), vec![2.0]),
        ];
        let [png, svg] = box_plot(&dir.path().join("det"), "deterministic", "m", &g).unwrap();
        assert!(std::fs::metadata(png).unwrap().len() > 5_000);
        let l = labels(&svg);
        assert_eq!(
            l.iter().filter(|t| t.starts_with("1 distinct of")).count(),
            2,
            "{l:?}"
        );
        assert!(l.contains(&"1 distinct of 20".to_string()), "{l:?}");
        assert!(l.contains(&SINGLE_VALUE_NOTE.to_string()), "{l:?}");
        assert!(!l.contains(&"1 distinct of 4".to_string()), "{l:?}");
        assert!(!l.contains(&"1 distinct of 1".to_string()), "{l:?}");
        assert!(l.contains(&"nominal".to_string()), "{l:?}");

        let g = vec![
            ("nominal".to_string(), vec![1.0, 2.0, 2.0]),
            ("one".to_string(), vec![2.0]),
        ];
        let [_, svg] = box_plot(&dir.path().join("var"), "varying", "m", &g).unwrap();
        let l = labels(&svg);
        assert!(
            !l.iter()
                .any(|t| t.contains("distinct") || t.contains("identical")),
            "{l:?}"
        );
    }

    /// Two panels under one title, env steps on a log axis beside wall time: decade ticks
    /// with SI suffixes on the left, plain seconds on the right, one legend.
    #[test]
    fn two_panel_learning_curve_carries_log_and_wall_time_ticks() {
        let dir = tempfile::tempdir().unwrap();
        let run = |name: &str, steps: f64, secs: f64| {
            let pts: Vec<(f64, f64, f64)> = (1..=50)
                .map(|i| {
                    let f = i as f64 / 50.0;
                    (steps * f, secs * f, -100.0 + 80.0 * f)
                })
                .collect();
            (name.to_string(), pts)
        };
        let runs = [run("short", 3e6, 12.0), run("long", 2e7, 95.0)];
        let by = |x: fn(&(f64, f64, f64)) -> f64| -> Vec<Series> {
            runs.iter()
                .map(|(n, p)| Series::new(n.clone(), p.iter().map(|q| (x(q), q.2)).collect()))
                .collect()
        };
        let steps = Panel {
            x_scale: Scale::Log,
            legend: None,
            ..Panel::new("env steps", "return", by(|q| q.0))
        };
        let wall = Panel::new("wall time (s)", "return", by(|q| q.1));
        let [png, svg] =
            line_panels(&dir.path().join("lc"), "Learning curves", &[steps, wall]).unwrap();
        assert!(std::fs::metadata(png).unwrap().len() > 5_000);
        let l = labels(&svg);
        let has = |t: &str| l.iter().any(|x| x == t);
        // Log axis from 60 000 to 20 M: the 1-2-5 ticks of each decade.
        for t in [
            "100 000", "200 000", "500 000", "1 M", "2 M", "5 M", "10 M", "20 M",
        ] {
            assert!(has(t), "no tick {t}: {l:?}");
        }
        // Wall time, linear: integer seconds.
        assert!(has("0") || has("10"), "{l:?}");
        assert!(has("80") || has("90"), "{l:?}");
        assert!(has("-100") || has("-90"), "{l:?}");
        assert!(
            !l.iter()
                .any(|t| t.ends_with(".0") || t.contains("e6") || t.contains('"')),
            "{l:?}"
        );
        assert!(has("env steps") && has("wall time (s)") && has("Learning curves"));
        // The legend once: each run's name in one panel only.
        assert_eq!(l.iter().filter(|t| *t == "long").count(), 1, "{l:?}");
    }

    #[test]
    fn heat_maps_colour_by_value_and_label_their_axes() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(cell_edges(&[1.0, 2.0, 4.0]), vec![0.5, 1.5, 3.0, 5.0]);
        let dir = tempfile::tempdir().unwrap();
        let xs: Vec<f64> = (0..5).map(|i| 1.0 + i as f64).collect();
        let ys = vec![1.0, 2.5, 4.0];
        let z: Vec<Option<f64>> = (0..15)
            .map(|i| (i != 7).then_some(i as f64 * 0.1))
            .collect();
        let maps = [HeatMap {
            title: String::new(),
            xs: xs.clone(),
            ys: ys.clone(),
            z,
            mark: (Some(2.0), Some(2.5)),
        }];
        let [png, svg] = heat_maps(
            &dir.path().join("h"),
            "Tracking error",
            "r5 (×R0)",
            "r6 (×R0)",
            "m",
            &maps,
        )
        .unwrap();
        assert!(std::fs::metadata(png).unwrap().len() > 5_000);
        let text = std::fs::read_to_string(&svg).unwrap();
        // The smallest value is the darkest stop, the largest the brightest, the gap grey.
        for c in ["#440154", "#FDE725", "#C8C8C8"] {
            assert!(text.to_uppercase().contains(c), "{c} not drawn");
        }
        let l = labels(&svg);
        assert!(l.contains(&"r5 (×R0)".to_string()) && l.contains(&"Tracking error".to_string()));
        let bad = [HeatMap {
            title: "x".into(),
            xs,
            ys,
            z: vec![None; 3],
            mark: (None, None),
        }];
        assert!(heat_maps(&dir.path().join("b"), "t", "x", "y", "z", &bad).is_err());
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
