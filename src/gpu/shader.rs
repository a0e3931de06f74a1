//! Shader assembly and loading: an env's WGSL is `common.wgsl` + the env file +
//! `runner.wgsl`, validated with naga first so a bad shader is a typed error with the
//! offending line, never a panic inside wgpu.

use crate::error::{Error, Result};

/// Shared WGSL: RNG, distributions, helpers.
pub const COMMON_WGSL: &str = include_str!("../../shaders/common.wgsl");
/// Shared WGSL: bindings, autoreset and the K-step loop that call the env's functions.
pub const RUNNER_WGSL: &str = include_str!("../../shaders/runner.wgsl");

/// Environment variable naming a directory to load shaders from at run time instead of
/// the copies built into the binary (for shader development without a rebuild).
pub const SHADER_DIR_ENV: &str = "PARAMIX_SHADER_DIR";

/// The full source of env `name`'s shader: generated constants, common, the env, runner.
pub fn compose(name: &str, consts: &str, env_wgsl: &str) -> Result<String> {
    if let Some(dir) = std::env::var_os(SHADER_DIR_ENV) {
        let dir = std::path::PathBuf::from(dir);
        let read = |f: &str| {
            let p = dir.join(f);
            std::fs::read_to_string(&p).map_err(|e| Error::io(p.display(), e))
        };
        return Ok(format!(
            "{consts}\n{}\n{}\n{}",
            read("common.wgsl")?,
            read(&format!("{name}.wgsl"))?,
            read("runner.wgsl")?
        ));
    }
    Ok(format!(
        "{consts}\n{COMMON_WGSL}\n{env_wgsl}\n{RUNNER_WGSL}"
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
