//! Parameter distributions: what each env's system parameters are drawn from at reset.
//!
//! A [`ParamSet`] maps every system parameter of an env (declared by the env as a
//! [`ParamSpec`]) to a [`Dist`]. It is validated against the parameter's physical range,
//! packed into the shader's `Dist` table and sampled on the device; [`Dist::sample`] is the
//! CPU twin of `dist_sample` in `shaders/engine/common.wgsl`.
//!
//! Besides one distribution per parameter, a set may hold a [`Table`] of explicit rows
//! (env with global index g takes row g mod rows) over some of its parameters, or a
//! [`Grid`] (the Cartesian product of per-parameter value lists, expanded into a table), so
//! that two swept parameters cover the plane rather than its diagonal.

use std::collections::BTreeMap;
use std::path::Path;

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use crate::engine::rng::{streams, RngKey};
use crate::error::{Error, Result};

/// Most system parameters an env may declare (the shader's `MAX_PARAMS`).
pub const MAX_PARAMS: usize = 16;
/// Most values a [`Dist::Choice`] may hold.
pub const MAX_CHOICES: usize = 8;
/// Most values (rows × columns) a [`Table`] or an expanded [`Grid`] may hold.
pub const MAX_TABLE_VALUES: usize = 1 << 24;
/// `GpuDist::kind` of a parameter read from the table (its column in `count`).
pub const DIST_TABLE: u32 = 6;

/// A distribution for one scalar system parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Dist {
    /// Always `value`.
    Fixed { value: f32 },
    /// Uniform on [lo, hi].
    Uniform { lo: f32, hi: f32 },
    /// Normal(mean, std) clipped to [lo, hi].
    Normal {
        mean: f32,
        std: f32,
        lo: f32,
        hi: f32,
    },
    /// exp(Uniform(ln lo, ln hi)); lo > 0.
    LogUniform { lo: f32, hi: f32 },
    /// One of `values` (at most 8), with optional relative `weights` (uniform if absent).
    Choice {
        values: Vec<f32>,
        #[serde(default)]
        weights: Option<Vec<f32>>,
    },
    /// A sweep across the batch: env `i` takes point `i mod n` of `n` evenly spaced values
    /// from lo to hi (inclusive), so one batch covers a whole grid.
    Linspace { lo: f32, hi: f32, n: u32 },
}

/// Explicit rows of parameter values: env with global index g takes row `g mod rows.len()`.
/// The columns name parameters of the env; a tabled parameter's distribution is not used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f32>>,
}

/// One axis of a [`Grid`]: a parameter and the values it takes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    pub param: String,
    pub values: Vec<f32>,
}

/// The Cartesian product of its axes, as table rows in row-major order: the **last axis
/// varies fastest** (as nested loops over the axes in the order listed, or NumPy's
/// `meshgrid(..., indexing="ij")` raveled). Point g has index
/// `i_k = (g / Π_{l>k} n_l) mod n_k` on axis k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Grid {
    pub axes: Vec<Axis>,
}

impl Grid {
    /// Number of grid points, Π n_k (saturating).
    pub fn points(&self) -> usize {
        self.axes
            .iter()
            .fold(1usize, |acc, a| acc.saturating_mul(a.values.len()))
    }

    /// The values of grid point `g` (g mod the number of points), one per axis; every axis
    /// must hold at least one value.
    pub fn point(&self, g: usize) -> Vec<f32> {
        let mut row = vec![0.0; self.axes.len()];
        let mut rest = g;
        for (k, a) in self.axes.iter().enumerate().rev() {
            row[k] = a.values[rest % a.values.len()];
            rest /= a.values.len();
        }
        row
    }

    /// The grid as a table (checked for size first).
    pub fn to_table(&self) -> Result<Table> {
        if self.axes.is_empty() {
            return Err(bad("grid", "a grid needs at least one axis"));
        }
        if let Some(a) = self.axes.iter().find(|a| a.values.is_empty()) {
            return Err(bad(&a.param, "a grid axis needs at least one value"));
        }
        let points = self.points();
        if points.saturating_mul(self.axes.len()) > MAX_TABLE_VALUES {
            return Err(bad(
                "grid",
                format!(
                    "{points} points × {} axes exceed {MAX_TABLE_VALUES} values",
                    self.axes.len()
                ),
            ));
        }
        let rows = (0..points).map(|g| self.point(g)).collect();
        Ok(Table {
            columns: self.axes.iter().map(|a| a.param.clone()).collect(),
            rows,
        })
    }
}

/// Rows of a set that override per-parameter distributions: written as a table or a grid.
#[derive(Clone, Debug, PartialEq)]
enum Rows {
    Table(Table),
    Grid(Grid),
}

/// What an env declares about one of its system parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParamSpec {
    pub name: &'static str,
    pub unit: &'static str,
    pub doc: &'static str,
    /// Physically valid range: every value a distribution can produce must lie in it.
    pub min: f32,
    pub max: f32,
    pub default: f32,
}

/// Per-slot layout of the shader's `Dist` struct (96 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuDist {
    pub kind: u32,
    pub count: u32,
    pub _pad: [u32; 2],
    pub a: [f32; 4],
    pub values: [f32; 8],
    pub cumulative: [f32; 8],
}

const _: () = assert!(std::mem::size_of::<GpuDist>() == 96);

/// The layout of [`GpuDist`] against the shader's `Dist`.
pub(crate) fn dist_layout() -> crate::gpu::twins::Layout {
    use crate::gpu::twins::layout;
    layout!(crate::gpu::shader::COMMON, "Dist" = GpuDist {
        kind, count, _pad => ["_pad0", "_pad1"], a, values, cumulative,
    })
}

fn bad(param: &str, msg: impl Into<String>) -> Error {
    Error::InvalidParam {
        param: param.to_string(),
        msg: msg.into(),
    }
}

impl Dist {
    /// The range of values this distribution can produce.
    fn support(&self) -> (f32, f32) {
        match self {
            Dist::Fixed { value } => (*value, *value),
            Dist::Uniform { lo, hi }
            | Dist::LogUniform { lo, hi }
            | Dist::Linspace { lo, hi, .. } => (*lo, *hi),
            Dist::Normal { lo, hi, .. } => (*lo, *hi),
            Dist::Choice { values, .. } => values
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                }),
        }
    }

    /// Checks the distribution itself and that it stays inside `spec`'s physical range.
    pub fn validate(&self, spec: &ParamSpec) -> Result<()> {
        let name = spec.name;
        let finite = |what: &str, v: f32| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(name, format!("{what} = {v} is not a finite number")))
            }
        };
        let ordered = |lo: f32, hi: f32| {
            finite("lo", lo)?;
            finite("hi", hi)?;
            if lo > hi {
                Err(bad(name, format!("inverted bounds: lo = {lo} > hi = {hi}")))
            } else {
                Ok(())
            }
        };
        match self {
            Dist::Fixed { value } => finite("value", *value)?,
            Dist::Uniform { lo, hi } => ordered(*lo, *hi)?,
            Dist::Normal { mean, std, lo, hi } => {
                finite("mean", *mean)?;
                finite("std", *std)?;
                if *std < 0.0 {
                    return Err(bad(name, format!("std = {std} is negative")));
                }
                ordered(*lo, *hi)?;
            }
            Dist::LogUniform { lo, hi } => {
                ordered(*lo, *hi)?;
                if *lo <= 0.0 {
                    return Err(bad(
                        name,
                        format!("log-uniform needs lo > 0, got lo = {lo}"),
                    ));
                }
            }
            Dist::Choice { values, weights } => {
                if values.is_empty() || values.len() > MAX_CHOICES {
                    return Err(bad(
                        name,
                        format!(
                            "choice needs 1..={MAX_CHOICES} values, got {}",
                            values.len()
                        ),
                    ));
                }
                for v in values {
                    finite("choice value", *v)?;
                }
                if let Some(w) = weights {
                    if w.len() != values.len() {
                        return Err(bad(
                            name,
                            format!("{} weights for {} values", w.len(), values.len()),
                        ));
                    }
                    if w.iter().any(|x| !x.is_finite() || *x < 0.0) || w.iter().sum::<f32>() <= 0.0
                    {
                        return Err(bad(
                            name,
                            format!("weights {w:?} must be ≥ 0 with a positive sum"),
                        ));
                    }
                }
            }
            Dist::Linspace { lo, hi, n } => {
                ordered(*lo, *hi)?;
                if *n == 0 {
                    return Err(bad(name, "linspace needs n ≥ 1"));
                }
            }
        }
        let (lo, hi) = self.support();
        if lo < spec.min || hi > spec.max {
            return Err(bad(
                name,
                format!(
                    "values in [{lo}, {hi}] leave the valid range [{}, {}] {}",
                    spec.min, spec.max, spec.unit
                ),
            ));
        }
        Ok(())
    }

    /// Packs the distribution into the shader's `Dist` slot.
    pub fn to_gpu(&self) -> GpuDist {
        let mut g = GpuDist::default();
        match self {
            Dist::Fixed { value } => g.a[0] = *value,
            Dist::Uniform { lo, hi } => (g.kind, g.a) = (1, [*lo, *hi, 0.0, 0.0]),
            Dist::Normal { mean, std, lo, hi } => (g.kind, g.a) = (2, [*mean, *std, *lo, *hi]),
            Dist::LogUniform { lo, hi } => (g.kind, g.a) = (3, [*lo, *hi, 0.0, 0.0]),
            Dist::Choice { values, weights } => {
                g.kind = 4;
                g.count = values.len() as u32;
                let w: Vec<f32> = weights.clone().unwrap_or_else(|| vec![1.0; values.len()]);
                let total: f32 = w.iter().sum();
                let mut acc = 0.0;
                for (j, v) in values.iter().enumerate() {
                    g.values[j] = *v;
                    acc += w[j] / total;
                    g.cumulative[j] = acc;
                }
                // Guard the top bin against rounding: u < 1 always picks something.
                g.cumulative[values.len() - 1] = 1.0;
            }
            Dist::Linspace { lo, hi, n } => (g.kind, g.count, g.a) = (5, *n, [*lo, *hi, 0.0, 0.0]),
        }
        g
    }

    /// One draw of the packed distribution `g` from stream `stream` of `key`.
    pub fn sample(g: &GpuDist, key: &RngKey, stream: u32) -> f32 {
        let a = g.a;
        match g.kind {
            0 => a[0],
            1 => a[0] + (a[1] - a[0]) * key.uniform(stream),
            2 => (a[0] + a[1] * key.normal(stream)).clamp(a[2], a[3]),
            3 => {
                let ll = a[0].ln();
                (ll + (a[1].ln() - ll) * key.uniform(stream)).exp()
            }
            4 => {
                let u = key.uniform(stream);
                let n = g.count as usize;
                let pick = (0..n).find(|&j| u < g.cumulative[j]).unwrap_or(n - 1);
                g.values[pick]
            }
            _ => {
                if g.count <= 1 {
                    return a[0];
                }
                let j = key.env % g.count;
                a[0] + (a[1] - a[0]) * j as f32 / (g.count - 1) as f32
            }
        }
    }
}

/// Distributions for every system parameter of one env, in the env's declared order, and
/// optionally a table or grid of rows over some of them.
///
/// Serialised (serde, TOML or JSON) in the form of a [`ParamFile`]; an env config reads it
/// back over its env's defaults with [`deserialize_over`].
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSet {
    specs: Vec<ParamSpec>,
    dists: Vec<Dist>,
    /// Draw new parameters at every reset (true) or keep ξ for the env's lifetime (false:
    /// the first draw, or what `set_xi` wrote, survives resets).
    pub resample_on_reset: bool,
    rows: Option<Rows>,
}

/// File form of a parameter configuration (TOML or JSON):
/// `resample_on_reset = false`, `[params] r3 = { kind = "choice", values = [3.0, 8.0] }`,
/// and at most one of `[table] columns = ["r5", "r6"], rows = [[1, 1], [4, 8]]` or
/// `[[grid]] param = "r5", values = [1, 2, 4, 8]` (one `[[grid]]` per axis).
#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ParamFile {
    #[serde(default)]
    pub resample_on_reset: Option<bool>,
    #[serde(default)]
    pub params: BTreeMap<String, Dist>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table: Option<Table>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<Grid>,
}

/// A set packed for the runners: the shader's `Dist` slots and the table's values
/// (row-major, `table_rows × table_cols`).
#[derive(Clone, Debug, PartialEq)]
pub struct PackedParams {
    pub dists: [GpuDist; MAX_PARAMS],
    pub table: Vec<f32>,
    pub table_rows: u32,
    pub table_cols: u32,
}

impl PackedParams {
    /// Samples every parameter of env `key.env` (its global index): stream
    /// `streams::PARAMS + j` for parameter `j`, as on the device.
    pub fn sample_into(&self, n: usize, key: &RngKey, out: &mut [f32; MAX_PARAMS]) {
        for (j, (d, x)) in self.dists.iter().zip(out.iter_mut()).take(n).enumerate() {
            *x = if d.kind == DIST_TABLE {
                let row = (key.env % self.table_rows) as usize;
                self.table[row * self.table_cols as usize + d.count as usize]
            } else {
                Dist::sample(d, key, streams::PARAMS + j as u32)
            };
        }
    }
}

impl Serialize for ParamSet {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let (table, grid) = match &self.rows {
            None => (None, None),
            Some(Rows::Table(t)) => (Some(t.clone()), None),
            Some(Rows::Grid(g)) => (None, Some(g.clone())),
        };
        ParamFile {
            resample_on_reset: Some(self.resample_on_reset),
            // A tabled parameter's distribution is unused and not written.
            params: self
                .specs
                .iter()
                .zip(&self.dists)
                .filter(|(spec, _)| !self.tabled().any(|c| c == spec.name))
                .map(|(spec, d)| (spec.name.to_string(), d.clone()))
                .collect(),
            table,
            grid,
        }
        .serialize(s)
    }
}

/// Reads a [`ParamFile`] and applies it over the defaults of `specs` (what an env config's
/// `params` field deserialises with).
pub fn deserialize_over<'de, D: serde::Deserializer<'de>>(
    d: D,
    specs: &[ParamSpec],
) -> std::result::Result<ParamSet, D::Error> {
    let file = ParamFile::deserialize(d)?;
    let mut set = ParamSet::defaults(specs);
    set.apply_file(&file).map_err(serde::de::Error::custom)?;
    Ok(set)
}

impl ParamSet {
    /// Every parameter fixed at its default.
    pub fn defaults(specs: &[ParamSpec]) -> Self {
        assert!(
            specs.len() <= MAX_PARAMS,
            "an env declares at most {MAX_PARAMS} parameters"
        );
        Self {
            specs: specs.to_vec(),
            dists: specs
                .iter()
                .map(|s| Dist::Fixed { value: s.default })
                .collect(),
            resample_on_reset: true,
            rows: None,
        }
    }

    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    pub fn dists(&self) -> &[Dist] {
        &self.dists
    }

    /// Index of a parameter by name, or an error listing the known names.
    pub fn index_of(&self, name: &str) -> Result<usize> {
        self.specs
            .iter()
            .position(|s| s.name == name)
            .ok_or_else(|| {
                let known: Vec<&str> = self.specs.iter().map(|s| s.name).collect();
                bad(
                    name,
                    format!("unknown parameter; this env has {}", known.join(", ")),
                )
            })
    }

    /// Sets one parameter's distribution after validating it. A parameter that a table or
    /// grid covers cannot take a distribution as well (remove the rows first).
    pub fn set(&mut self, name: &str, dist: Dist) -> Result<&mut Self> {
        let i = self.index_of(name)?;
        dist.validate(&self.specs[i])?;
        if self.tabled().any(|c| c == name) {
            return Err(bad(
                name,
                "the parameter is a column of this set's table/grid; a distribution for it \
                 would be ignored",
            ));
        }
        self.dists[i] = dist;
        Ok(self)
    }

    /// Names of the parameters the table or grid covers.
    fn tabled(&self) -> impl Iterator<Item = &str> {
        let cols: Vec<&str> = match &self.rows {
            None => Vec::new(),
            Some(Rows::Table(t)) => t.columns.iter().map(String::as_str).collect(),
            Some(Rows::Grid(g)) => g.axes.iter().map(|a| a.param.as_str()).collect(),
        };
        cols.into_iter()
    }

    /// Sets explicit rows over some parameters (env g takes row g mod rows), after checking
    /// every column name and value.
    pub fn set_table(&mut self, table: Table) -> Result<&mut Self> {
        self.check_table(&table)?;
        self.rows = Some(Rows::Table(table));
        Ok(self)
    }

    /// Sets a grid (the Cartesian product of its axes, last axis fastest).
    pub fn set_grid(&mut self, grid: Grid) -> Result<&mut Self> {
        self.check_table(&grid.to_table()?)?;
        self.rows = Some(Rows::Grid(grid));
        Ok(self)
    }

    /// Drops the table or grid (every parameter follows its distribution again).
    pub fn clear_rows(&mut self) -> &mut Self {
        self.rows = None;
        self
    }

    /// The rows over the tabled parameters (a grid expanded), if any.
    pub fn table(&self) -> Option<Table> {
        match &self.rows {
            None => None,
            Some(Rows::Table(t)) => Some(t.clone()),
            // Checked when it was set, so the expansion cannot fail.
            Some(Rows::Grid(g)) => g.to_table().ok(),
        }
    }

    /// Number of distinct rows (grid points) of the table, if any.
    pub fn table_rows(&self) -> Option<usize> {
        match &self.rows {
            None => None,
            Some(Rows::Table(t)) => Some(t.rows.len()),
            Some(Rows::Grid(g)) => Some(g.points()),
        }
    }

    fn check_table(&self, t: &Table) -> Result<()> {
        if t.columns.is_empty() || t.rows.is_empty() {
            return Err(bad(
                "table",
                "a table needs at least one column and one row",
            ));
        }
        if t.rows.len().saturating_mul(t.columns.len()) > MAX_TABLE_VALUES {
            return Err(bad(
                "table",
                format!(
                    "{} rows × {} columns exceed {MAX_TABLE_VALUES} values",
                    t.rows.len(),
                    t.columns.len()
                ),
            ));
        }
        let mut idx = Vec::with_capacity(t.columns.len());
        for (c, name) in t.columns.iter().enumerate() {
            if t.columns[..c].contains(name) {
                return Err(bad(name, "appears twice among the table's columns"));
            }
            idx.push(self.index_of(name)?);
        }
        for (r, row) in t.rows.iter().enumerate() {
            if row.len() != t.columns.len() {
                return Err(bad(
                    "table",
                    format!(
                        "row {r} has {} values for {} columns",
                        row.len(),
                        t.columns.len()
                    ),
                ));
            }
            for (&i, &v) in idx.iter().zip(row) {
                let spec = &self.specs[i];
                if !v.is_finite() || v < spec.min || v > spec.max {
                    return Err(bad(
                        spec.name,
                        format!(
                            "table row {r}: {v} is not in the valid range [{}, {}] {}",
                            spec.min, spec.max, spec.unit
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Builder form of [`ParamSet::set`].
    pub fn with(mut self, name: &str, dist: Dist) -> Result<Self> {
        self.set(name, dist)?;
        Ok(self)
    }

    /// Applies a parsed parameter file on top of this set: its table or grid replaces the
    /// set's, and a parameter may not have both a distribution and a column.
    pub fn apply_file(&mut self, file: &ParamFile) -> Result<()> {
        if file.table.is_some() && file.grid.is_some() {
            return Err(bad("table", "give a table or a grid, not both"));
        }
        if file.table.is_some() || file.grid.is_some() {
            self.rows = None;
        }
        for (name, dist) in &file.params {
            self.set(name, dist.clone())?;
        }
        if let Some(t) = &file.table {
            self.set_table(t.clone())?;
        }
        if let Some(g) = &file.grid {
            self.set_grid(g.clone())?;
        }
        for name in self.tabled().map(String::from).collect::<Vec<_>>() {
            if file.params.contains_key(&name) {
                return Err(bad(
                    &name,
                    "has both a distribution and a table/grid column; give one",
                ));
            }
        }
        if let Some(r) = file.resample_on_reset {
            self.resample_on_reset = r;
        }
        Ok(())
    }

    /// Whether `other` is a set over the same parameters (what a runner can switch to).
    pub fn same_params(&self, other: &ParamSet) -> bool {
        self.specs == other.specs
    }

    /// Reads a TOML (`.toml`) or JSON (anything else) parameter file and applies it.
    pub fn load_file(&mut self, path: &Path) -> Result<()> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Config {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        let file = parse_param_file(path, &text)?;
        self.apply_file(&file)
    }

    /// The shader's `Dist` slots (unused ones fixed at 0; tabled parameters point at their
    /// column) and the table's values.
    pub fn to_gpu(&self) -> PackedParams {
        let mut dists = [GpuDist::default(); MAX_PARAMS];
        for (slot, d) in dists.iter_mut().zip(&self.dists) {
            *slot = d.to_gpu();
        }
        let mut packed = PackedParams {
            dists,
            table: Vec::new(),
            table_rows: 0,
            table_cols: 0,
        };
        if let Some(t) = self.table() {
            for (c, name) in t.columns.iter().enumerate() {
                // Columns were checked against the specs when the table was set.
                if let Ok(i) = self.index_of(name) {
                    packed.dists[i] = GpuDist {
                        kind: DIST_TABLE,
                        count: c as u32,
                        ..GpuDist::default()
                    };
                }
            }
            packed.table_rows = t.rows.len() as u32;
            packed.table_cols = t.columns.len() as u32;
            packed.table = t.rows.concat();
        }
        packed
    }
}

fn parse_param_file(path: &Path, text: &str) -> Result<ParamFile> {
    let is_toml = path.extension().is_some_and(|e| e == "toml");
    let parsed = if is_toml {
        toml::from_str(text).map_err(|e| e.to_string())
    } else {
        serde_json::from_str(text).map_err(|e| e.to_string())
    };
    parsed.map_err(|msg| Error::Config {
        path: path.display().to_string(),
        msg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ParamSpec {
        ParamSpec {
            name: "mass",
            unit: "kg",
            doc: "",
            min: 0.1,
            max: 10.0,
            default: 2.0,
        }
    }

    #[test]
    fn rejects_inverted_nan_and_out_of_range() {
        let s = spec();
        let e = Dist::Uniform { lo: 3.0, hi: 1.0 }
            .validate(&s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mass") && e.contains("inverted"), "{e}");
        let e = Dist::Fixed { value: f32::NAN }
            .validate(&s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mass") && e.contains("NaN"), "{e}");
        let e = Dist::Fixed { value: -1.0 }
            .validate(&s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("-1") && e.contains("valid range"), "{e}");
        assert!(Dist::Normal {
            mean: 2.0,
            std: -1.0,
            lo: 1.0,
            hi: 3.0
        }
        .validate(&s)
        .is_err());
        assert!(Dist::Choice {
            values: vec![],
            weights: None
        }
        .validate(&s)
        .is_err());
        assert!(Dist::Uniform { lo: 1.0, hi: 3.0 }.validate(&s).is_ok());
    }

    #[test]
    fn samples_stay_in_support_and_match_their_moments() {
        let dists = [
            Dist::Uniform { lo: 1.0, hi: 3.0 },
            Dist::Normal {
                mean: 2.0,
                std: 0.5,
                lo: 1.0,
                hi: 3.0,
            },
            Dist::LogUniform { lo: 0.5, hi: 8.0 },
            Dist::Choice {
                values: vec![3.0, 8.0],
                weights: Some(vec![1.0, 3.0]),
            },
        ];
        for d in &dists {
            let g = d.to_gpu();
            let (lo, hi) = d.support();
            let xs: Vec<f32> = (0..20_000)
                .map(|i| Dist::sample(&g, &RngKey::new(3, i, 0), 1))
                .collect();
            assert!(xs.iter().all(|x| *x >= lo && *x <= hi), "{d:?}");
            let mean = xs.iter().sum::<f32>() / xs.len() as f32;
            let expect = match d {
                Dist::Uniform { .. } | Dist::Normal { .. } => 2.0,
                Dist::LogUniform { .. } => (8.0 - 0.5) / (16.0f32).ln(),
                _ => 0.25 * 3.0 + 0.75 * 8.0,
            };
            assert!(
                (mean - expect).abs() < 0.05,
                "{d:?}: mean {mean} vs {expect}"
            );
        }
    }

    #[test]
    fn linspace_covers_the_grid_by_env_index() {
        let g = Dist::Linspace {
            lo: 1.0,
            hi: 10.0,
            n: 10,
        }
        .to_gpu();
        let xs: Vec<f32> = (0..20)
            .map(|i| Dist::sample(&g, &RngKey::new(0, i, 9), 0))
            .collect();
        assert_eq!(xs[0], 1.0);
        assert_eq!(xs[9], 10.0);
        assert_eq!(xs[13], 4.0);
    }

    #[test]
    fn parses_toml_and_json_and_reports_bad_files() {
        let specs = [spec()];
        let mut set = ParamSet::defaults(&specs);
        let f = parse_param_file(
            Path::new("p.toml"),
            "resample_on_reset = false\n[params]\nmass = { kind = \"uniform\", lo = 1.0, hi = 2.5 }\n",
        )
        .unwrap();
        set.apply_file(&f).unwrap();
        assert_eq!(set.dists()[0], Dist::Uniform { lo: 1.0, hi: 2.5 });
        assert!(!set.resample_on_reset);
        let f = parse_param_file(
            Path::new("p.json"),
            r#"{"params":{"mass":{"kind":"fixed","value":3}}}"#,
        );
        set.apply_file(&f.unwrap()).unwrap();
        assert_eq!(set.dists()[0], Dist::Fixed { value: 3.0 });
        let e = parse_param_file(Path::new("p.json"), "{")
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.json"), "{e}");
        let f = parse_param_file(
            Path::new("p.json"),
            r#"{"params":{"nope":{"kind":"fixed","value":3}}}"#,
        );
        let e = set.apply_file(&f.unwrap()).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("mass"), "{e}");
        let e = set
            .load_file(Path::new("/nonexistent/params.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/params.toml"), "{e}");
    }
}
