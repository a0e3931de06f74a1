//! Shader assembly and loading: an env's WGSL is `engine/common.wgsl` + the env file + a fused
//! filter's hooks + `engine/runner.wgsl`, validated with naga first so a bad shader is a typed error with the
//! offending line, never a panic inside wgpu.

use std::borrow::Cow;
use std::path::Path;

use crate::engine::fused::{self, FusedFilter};
use crate::engine::rng::RngKey;
use crate::engine::spec::{TraceSink, VecEnv};
use crate::engine::CpuRunner;
use crate::envs::dummy::Dummy;
use crate::error::{Error, Result};
use crate::gpu::twins::{twins, Twins};

/// One WGSL file of `shaders/`: its path there, which `PARAMIX_SHADER_DIR` reads instead,
/// and its text as built into the binary. Every shader file is named once, by [`wgsl!`],
/// in the module it belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wgsl {
    /// Relative to `shaders/` (and to `PARAMIX_SHADER_DIR`).
    pub path: &'static str,
    pub text: &'static str,
}

impl Wgsl {
    /// The built-in text, or with `dir` the file's text there.
    pub fn read(&self, dir: Option<&Path>) -> Result<Cow<'static, str>> {
        match dir {
            None => Ok(Cow::Borrowed(self.text)),
            Some(d) => {
                let p = d.join(self.path);
                std::fs::read_to_string(&p)
                    .map(Cow::Owned)
                    .map_err(|e| Error::io(p.display(), e))
            }
        }
    }
}

/// The [`Wgsl`] of `shaders/<path>`, its text built in.
macro_rules! wgsl {
    ($path:literal) => {
        $crate::gpu::shader::Wgsl {
            path: $path,
            text: include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $path)),
        }
    };
}
pub(crate) use wgsl;

/// Shared WGSL: RNG, distributions, helpers.
pub const COMMON: Wgsl = wgsl!("engine/common.wgsl");
/// Shared WGSL: bindings, autoreset and the K-step loop that call the env's functions.
pub const RUNNER: Wgsl = wgsl!("engine/runner.wgsl");

/// The twins of `engine/common.wgsl`: the RNG (bit for bit), the distributions and the
/// octorotor's trigonometry (op for op).
pub(crate) const COMMON_TWINS: Twins = twins!(COMMON;
    "mix32" => crate::engine::rng::mix32,
    "rng_u32" => RngKey::u32,
    "rng_uniform" => RngKey::uniform,
    "rng_index" => RngKey::index,
    "rng_normal" => RngKey::normal,
    "dist_sample" => crate::randomize::Dist::sample,
    "is_finite" => f32::is_finite,
    "copysign" => f32::copysign,
    "poly_atan2" => crate::engine::lanes::atan2::<f32>,
    "poly_asin" => crate::engine::lanes::asin::<f32>,
    "quat_mul" => crate::envs::octorotor::model::quat_mul,
    "quat_rotate_z" => crate::envs::octorotor::model::quat_rotate_z::<f32>,
);

/// The twins of `engine/runner.wgsl`: the CPU runner, one env's part of it (a dispatch's
/// env is any [`EnvModel`](crate::engine::EnvModel); the dummy names one here).
pub(crate) const RUNNER_TWINS: Twins = twins!(RUNNER;
    "env_key" => RngKey::new,
    "trace_enabled" => TraceSink::enabled,
    "trace_put" => TraceSink::push,
    "measure_enabled" => TraceSink::measuring,
    "measure_put" => TraceSink::measure,
    "measure_put3" => within(TraceSink::measure),
    "measure_put4" => within(TraceSink::measure),
    "measure_end" => none("a fused filter's hook; on a CPU batch the filter's twin runs on the recorded rows after the dispatch"),
    "params_key" => CpuRunner::<Dummy>::params_key,
    "load_params" => CpuRunner::<Dummy>::load_params,
    "write_obs" => CpuRunner::<Dummy>::observe_all,
    "write_final_obs" => within(CpuRunner::<Dummy>::record),
    "reset_main" => <CpuRunner<Dummy> as VecEnv>::reset,
    "load_action" => crate::engine::cpu_runner::load_action,
    "step_main" => CpuRunner::<Dummy>::agent_steps,
    "params_main" => <CpuRunner<Dummy> as VecEnv>::set_xi,
);

/// Environment variable naming a directory to load shaders from at run time instead of
/// the copies built into the binary (for shader development without a rebuild).
pub const SHADER_DIR_ENV: &str = "PARAMIX_SHADER_DIR";

/// The full source of an env's shader: generated constants, common, the env's files, the
/// fused filter's files and `shaders/engine/fused_flags.wgsl` (`shaders/engine/filter_none.wgsl`
/// without a filter), runner. With `PARAMIX_SHADER_DIR` set, every one of those files is
/// read from that directory instead of the built-in copies.
pub fn compose(env: &[Wgsl], consts: &str, filter: Option<&FusedFilter>) -> Result<String> {
    let dir = std::env::var_os(SHADER_DIR_ENV).map(std::path::PathBuf::from);
    compose_from(dir.as_deref(), env, consts, filter)
}

/// [`compose`] with the override directory given.
pub fn compose_from(
    dir: Option<&Path>,
    env: &[Wgsl],
    consts: &str,
    filter: Option<&FusedFilter>,
) -> Result<String> {
    // A fused filter's files, then the reset flags every such filter shares.
    let (filter_consts, filter_files) = match filter {
        Some(f) => (f.consts.as_str(), [&f.wgsl[..], &[fused::FLAGS]].concat()),
        None => ("", vec![fused::NONE]),
    };
    let mut body = String::new();
    for f in env.iter().chain(&filter_files) {
        body.push_str(&f.read(dir)?);
    }
    Ok(format!(
        "{consts}\n{filter_consts}\n{}\n{body}\n{}",
        COMMON.read(dir)?,
        RUNNER.read(dir)?
    ))
}

/// Parses and validates WGSL with naga; returns the module for layout checks.
pub fn validate(name: &str, source: &str) -> Result<naga::Module> {
    let module = naga::front::wgsl::parse_str(source).map_err(|e| Error::Shader {
        name: name.to_string(),
        msg: e.emit_to_string(source),
    })?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Shader {
        name: name.to_string(),
        msg: e.emit_to_string(source),
    })?;
    Ok(module)
}

/// Validates, then creates the wgpu shader module.
pub fn load(device: &wgpu::Device, name: &str, source: &str) -> Result<wgpu::ShaderModule> {
    validate(name, source)?;
    let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(Error::Shader {
            name: name.to_string(),
            msg: e.to_string(),
        });
    }
    Ok(module)
}

/// Byte size of a named struct in a validated module (for Rust/WGSL layout tests).
pub fn struct_size(module: &naga::Module, name: &str) -> Option<u32> {
    module.types.iter().find_map(|(_, ty)| match &ty.inner {
        naga::TypeInner::Struct { span, .. } if ty.name.as_deref() == Some(name) => Some(*span),
        _ => None,
    })
}

/// The members of the struct constant `name` in a parsed module, each with its scalars in
/// declaration order (vectors by component, matrices column by column, arrays by element):
/// what the shader actually holds, read back for layout tests against the Rust side.
pub fn const_struct_values(module: &naga::Module, name: &str) -> Option<Vec<(String, Vec<f64>)>> {
    let c = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))?
        .1;
    let naga::TypeInner::Struct { members, .. } = &module.types[c.ty].inner else {
        return None;
    };
    let naga::Expression::Compose { components, .. } = &module.global_expressions[c.init] else {
        return None;
    };
    members
        .iter()
        .zip(components)
        .map(|(m, &e)| {
            let mut out = Vec::new();
            scalars(module, e, &mut out)?;
            Some((m.name.clone().unwrap_or_default(), out))
        })
        .collect()
}

/// Appends the scalars of a constant expression (literals, compositions, splats, zeros).
fn scalars(
    module: &naga::Module,
    e: naga::Handle<naga::Expression>,
    out: &mut Vec<f64>,
) -> Option<()> {
    use naga::{Expression as E, Literal as L};
    match &module.global_expressions[e] {
        E::Literal(l) => out.push(match *l {
            L::F32(x) => x as f64,
            L::U32(x) => x as f64,
            L::I32(x) => x as f64,
            L::F64(x) | L::AbstractFloat(x) => x,
            L::AbstractInt(x) => x as f64,
            L::Bool(b) => f64::from(u8::from(b)),
            _ => return None,
        }),
        E::Compose { components, .. } => {
            for &c in components {
                scalars(module, c, out)?;
            }
        }
        E::Splat { size, value } => {
            let mut one = Vec::new();
            scalars(module, *value, &mut one)?;
            for _ in 0..*size as usize {
                out.extend_from_slice(&one);
            }
        }
        E::ZeroValue(ty) => {
            let n = match module.types[*ty].inner {
                naga::TypeInner::Scalar(_) => 1,
                naga::TypeInner::Vector { size, .. } => size as usize,
                naga::TypeInner::Matrix { columns, rows, .. } => columns as usize * rows as usize,
                _ => return None,
            };
            out.extend(std::iter::repeat_n(0.0, n));
        }
        E::Constant(h) => scalars(module, module.constants[*h].init, out)?,
        _ => return None,
    }
    Some(())
}

/// Checks every member of struct constant `name` against `expected` (a serde value of the
/// Rust struct the constant is generated from, looked up by member name): the test that
/// fails if a field list pairs a name with another field's value.
pub fn check_const_struct(
    module: &naga::Module,
    name: &str,
    expected: &serde_json::Value,
) -> std::result::Result<usize, String> {
    let members = const_struct_values(module, name).ok_or(format!("no struct constant {name}"))?;
    for (member, got) in &members {
        let want = expected
            .get(member)
            .ok_or(format!("{name}.{member}: no Rust field of that name"))?;
        let mut flat = Vec::new();
        flatten_json(want, &mut flat);
        if flat.len() != got.len()
            || flat
                .iter()
                .zip(got)
                .any(|(a, b)| (*a as f32) != (*b as f32))
        {
            return Err(format!(
                "{name}.{member}: shader holds {got:?}, Rust field is {flat:?}"
            ));
        }
    }
    Ok(members.len())
}

fn flatten_json(v: &serde_json::Value, out: &mut Vec<f64>) {
    match v {
        serde_json::Value::Array(a) => a.iter().for_each(|x| flatten_json(x, out)),
        serde_json::Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::Bool(b) => out.push(f64::from(u8::from(*b))),
        _ => out.push(f64::NAN),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_syntax_error_is_reported_with_its_line() {
        let e = validate("broken", "fn f() -> f32 { return 1.0 + ; }")
            .unwrap_err()
            .to_string();
        assert!(e.contains("broken") && e.contains("1.0 +"), "{e}");
    }

    #[test]
    fn a_type_error_is_reported() {
        let e = validate("typed", "fn f() -> u32 { return 1.5; }")
            .unwrap_err()
            .to_string();
        assert!(e.contains("typed"), "{e}");
    }
}
