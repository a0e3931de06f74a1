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

/// The runner's compile-time constants.
pub fn runner_consts(
    action_dim: usize,
    obs_dim: usize,
    num_params: usize,
    tracing: bool,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "const ACTION_DIM: u32 = {}u;", action_dim);
    let _ = writeln!(s, "const OBS_DIM: u32 = {}u;", obs_dim);
    let _ = writeln!(s, "const NUM_PARAMS: u32 = {}u;", num_params);
    let _ = writeln!(s, "const TRACING: bool = {tracing};");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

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
