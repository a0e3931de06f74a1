//! Writing Rust values as WGSL `const` declarations. Configuration that is the same for
//! every env is compiled into the shader instead of read from a uniform: the compiler then
//! folds it, unrolls loops over it and drops the branches it switches off.

use std::fmt::Write;

/// An f32 as a WGSL f32 literal that parses back to exactly the same value.
pub fn f32_lit(x: f32) -> String {
    debug_assert!(x.is_finite(), "WGSL has no literal for {x}");
    // `{:?}` is Rust's shortest round-trip form; the `f` suffix makes WGSL parse it as f32
    // directly (no rounding through an abstract float).
    let s = format!("{x:?}");
    if s.contains('e') || s.contains('.') {
        format!("{s}f")
    } else {
        format!("{s}.0f")
    }
}

/// `const NAME: f32 = value;` lines, one per entry.
pub fn f32_consts(items: &[(&str, f32)]) -> String {
    items
        .iter()
        .map(|(name, v)| format!("const {name}: f32 = {};\n", f32_lit(*v)))
        .collect()
}

pub fn u32_lit(x: u32) -> String {
    format!("{x}u")
}

pub fn vec4_lit(v: &[f32; 4]) -> String {
    format!("vec4<f32>({})", v.map(f32_lit).join(", "))
}

/// A column-major 4×4 matrix from its columns.
pub fn mat4_lit(cols: &[[f32; 4]; 4]) -> String {
    format!(
        "mat4x4<f32>({})",
        cols.iter().map(vec4_lit).collect::<Vec<_>>().join(", ")
    )
}

pub fn vec4_array_lit(rows: &[[f32; 4]]) -> String {
    format!(
        "array<vec4<f32>, {}>({})",
        rows.len(),
        rows.iter().map(vec4_lit).collect::<Vec<_>>().join(", ")
    )
}

/// One field of a generated WGSL struct constant.
#[derive(Clone, Debug, PartialEq)]
pub enum Lit {
    F(f32),
    U(u32),
    V3([f32; 3]),
    V4([f32; 4]),
    /// A column-major 4×4 matrix, from its columns.
    Mat4([[f32; 4]; 4]),
    /// An array of vec4.
    V4Array(Vec<[f32; 4]>),
}

impl Lit {
    fn ty(&self) -> String {
        match self {
            Lit::F(_) => "f32".into(),
            Lit::U(_) => "u32".into(),
            Lit::V3(_) => "vec3<f32>".into(),
            Lit::V4(_) => "vec4<f32>".into(),
            Lit::Mat4(_) => "mat4x4<f32>".into(),
            Lit::V4Array(v) => format!("array<vec4<f32>, {}>", v.len()),
        }
    }

    fn value(&self) -> String {
        match self {
            Lit::F(x) => f32_lit(*x),
            Lit::U(x) => u32_lit(*x),
            Lit::V3(v) => format!("vec3<f32>({})", v.map(f32_lit).join(", ")),
            Lit::V4(v) => vec4_lit(v),
            Lit::Mat4(m) => mat4_lit(m),
            Lit::V4Array(v) => vec4_array_lit(v),
        }
    }

    /// The scalars of the value in declaration order (matrices column by column).
    pub fn scalars(&self) -> Vec<f64> {
        match self {
            Lit::F(x) => vec![*x as f64],
            Lit::U(x) => vec![*x as f64],
            Lit::V3(v) => v.iter().map(|x| *x as f64).collect(),
            Lit::V4(v) => v.iter().map(|x| *x as f64).collect(),
            Lit::Mat4(m) => m.iter().flatten().map(|x| *x as f64).collect(),
            Lit::V4Array(v) => v.iter().flatten().map(|x| *x as f64).collect(),
        }
    }
}

/// `struct {ty} {...}` and `const {name}: {ty} = {ty}(...);`, both generated from one field
/// list, so the shader's declaration and the values written into it cannot drift apart.
pub fn const_struct(ty: &str, name: &str, fields: &[(&str, Lit)]) -> String {
    let mut s = format!("struct {ty} {{\n");
    for (field, lit) in fields {
        let _ = writeln!(s, "    {field}: {},", lit.ty());
    }
    s.push_str("}\n");
    let values: Vec<String> = fields.iter().map(|(_, l)| l.value()).collect();
    let _ = writeln!(s, "const {name}: {ty} = {ty}({});", values.join(", "));
    s
}

/// What the runner compiles in besides the env's own constants.
#[derive(Clone, Debug, Default)]
pub struct RunnerConsts {
    pub action_dim: usize,
    pub obs_dim: usize,
    pub num_params: usize,
    pub tracing: bool,
    /// Measurement signals per inner step (0 when the env declares none).
    pub measure_dim: usize,
    /// Record measurements.
    pub measuring: bool,
    /// Sensor-noise standard deviation per signal (length `measure_dim`).
    pub measure_sigma: Vec<f32>,
}

/// The runner's compile-time constants: sizes, switches and the RNG stream bases.
pub fn runner_consts(c: &RunnerConsts) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "const ACTION_DIM: u32 = {}u;", c.action_dim);
    let _ = writeln!(s, "const OBS_DIM: u32 = {}u;", c.obs_dim);
    let _ = writeln!(s, "const NUM_PARAMS: u32 = {}u;", c.num_params);
    // The xi buffer keeps at least one column so that its row stride is never zero.
    let _ = writeln!(s, "const XI_DIM: u32 = {}u;", c.num_params.max(1));
    let _ = writeln!(s, "const TRACING: bool = {};", c.tracing);
    let m = c.measure_dim.max(1);
    let _ = writeln!(s, "const MEASURE_DIM: u32 = {m}u;");
    let _ = writeln!(s, "const MEASURING: bool = {};", c.measuring);
    let mut sigma = c.measure_sigma.clone();
    sigma.resize(m, 0.0);
    let noisy = sigma.iter().any(|x| *x != 0.0);
    let _ = writeln!(s, "const MEASURE_NOISE: bool = {noisy};");
    let _ = writeln!(
        s,
        "const MEASURE_SIGMA: array<f32, {m}> = array<f32, {m}>({});",
        sigma
            .iter()
            .map(|x| f32_lit(*x))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for (name, v) in crate::engine::rng::streams::ALL {
        let _ = writeln!(s, "const {name}: u32 = {v}u;");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn const_struct_declares_what_it_fills() {
        let s = const_struct("C", "c", &[("a", Lit::F(1.5)), ("n", Lit::U(3))]);
        assert_eq!(
            s,
            "struct C {\n    a: f32,\n    n: u32,\n}\nconst c: C = C(1.5f, 3u);\n"
        );
    }

    #[test]
    fn f32_literals_round_trip_exactly() {
        for x in [
            8.54858e-6f32,
            0.2371,
            2.0,
            -0.5,
            1e-5,
            6.0e5,
            1.0 / 3.0,
            f32::MIN_POSITIVE,
            123456789.0,
        ] {
            let lit = f32_lit(x);
            let back: f32 = lit.trim_end_matches('f').parse().unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{x} → {lit}");
        }
        assert_eq!(f32_lit(2.0), "2.0f");
    }
}
