//! Parameter distributions: what each env's system parameters are drawn from at reset.
//!
//! A [`ParamSet`] maps every system parameter of an env (declared by the env as a
//! [`ParamSpec`]) to a [`Dist`]. It is validated against the parameter's physical range,
//! packed into the shader's `Dist` table and sampled on the device; [`Dist::sample`] is the
//! CPU twin of `dist_sample` in `shaders/common.wgsl`.

use std::collections::BTreeMap;
use std::path::Path;

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use crate::env::rng::RngKey;
use crate::error::{Error, Result};

/// Most system parameters an env may declare (the shader's `MAX_PARAMS`).
pub const MAX_PARAMS: usize = 16;
/// Most values a [`Dist::Choice`] may hold.
pub const MAX_CHOICES: usize = 8;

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

    /// CPU twin of `dist_sample` (shaders/common.wgsl): same draws, same arithmetic.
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

/// Distributions for every system parameter of one env, in the env's declared order.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSet {
    specs: Vec<ParamSpec>,
    dists: Vec<Dist>,
    /// Draw new parameters at every reset (true) or keep the first draw for the env's
    /// lifetime (false).
    pub resample_on_reset: bool,
}

/// File form of a parameter configuration (TOML or JSON):
/// `resample_on_reset = false` and `[params] r3 = { kind = "choice", values = [3.0, 8.0] }`.
#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ParamFile {
    #[serde(default)]
    pub resample_on_reset: Option<bool>,
    #[serde(default)]
    pub params: BTreeMap<String, Dist>,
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

    /// Sets one parameter's distribution after validating it.
    pub fn set(&mut self, name: &str, dist: Dist) -> Result<&mut Self> {
        let i = self.index_of(name)?;
        dist.validate(&self.specs[i])?;
        self.dists[i] = dist;
        Ok(self)
    }

    /// Builder form of [`ParamSet::set`].
    pub fn with(mut self, name: &str, dist: Dist) -> Result<Self> {
        self.set(name, dist)?;
        Ok(self)
    }

    /// Applies a parsed parameter file on top of this set.
    pub fn apply_file(&mut self, file: &ParamFile) -> Result<()> {
        for (name, dist) in &file.params {
            self.set(name, dist.clone())?;
        }
        if let Some(r) = file.resample_on_reset {
            self.resample_on_reset = r;
        }
        Ok(())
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

    /// The shader's `Dist` table (unused slots fixed at 0).
    pub fn to_gpu(&self) -> [GpuDist; MAX_PARAMS] {
        let mut out = [GpuDist::default(); MAX_PARAMS];
        for (slot, d) in out.iter_mut().zip(&self.dists) {
            *slot = d.to_gpu();
        }
        out
    }

    /// Samples every parameter for one env: stream `j` for parameter `j`, as on the device.
    pub fn sample_into(
        table: &[GpuDist; MAX_PARAMS],
        n: usize,
        key: &RngKey,
        out: &mut [f32; MAX_PARAMS],
    ) {
        for j in 0..n {
            out[j] = Dist::sample(&table[j], key, j as u32);
        }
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
