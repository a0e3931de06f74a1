//! What keeps the WGSL kernels and their Rust twins in step, stated as data the tests check
//! against naga's reading of the shaders, instead of as prose.
//!
//! - **Twin tables.** Every shader file has a [`Twins`] table, next to its `wgsl!` constant:
//!   each WGSL function it defines paired with the Rust code that evaluates the same
//!   operations, written as a path that must compile ([`twins!`]), so a renamed or deleted
//!   twin breaks the build. A function with no twin by nature (a binding's indexing, an
//!   entry point whose part a host loop plays) says so, and why, in a `none(..)` entry. The
//!   check ([`check_twins`]) lists the functions naga finds in a kernel that the file's text
//!   defines and fails on one without an entry and on an entry naming a function the WGSL no
//!   longer has.
//! - **Struct layouts.** Every `#[repr(C)]` struct a kernel reads from or writes to a buffer
//!   has a [`Layout`] made by [`layout!`] from its fields (a struct pattern without `..`:
//!   a field added to the struct and not to the list fails to compile), each field's offset
//!   by `offset_of!`. The check ([`check_layout`]) compares name, offset and size of every
//!   member and the struct's size with naga's. A Rust field that the WGSL spells otherwise
//!   (a vector the shader holds as scalars, a padding array as padding words) names its WGSL
//!   members in the list, the one place they may differ.
//!
//! [`kernels`] composes every kernel the crate builds (default settings) for the checks.

use std::collections::BTreeSet;

use crate::gpu::shader::Wgsl;

/// The Rust side of one WGSL function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rust {
    /// The function that evaluates it (its path, as written in the table).
    Fn(&'static str),
    /// Evaluated inside this Rust function (a closure, a loop body or a few lines of it).
    Within(&'static str),
    /// No twin by nature; what plays its part instead.
    None(&'static str),
}

/// One WGSL function and its Rust twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Twin {
    pub wgsl: &'static str,
    pub rust: Rust,
}

/// The twins of every function of one shader file.
#[derive(Clone, Copy, Debug)]
pub struct Twins {
    pub file: Wgsl,
    pub pairs: &'static [Twin],
}

/// A [`Twins`] table: `twins!(FILE; "wgsl_fn" => rust::path, "other" => within(path),
/// "entry" => none("why"), …)`. A Rust side is an expression naming the item (a function,
/// `Type::method`, `<T as Trait>::method`, `f::<5>`), evaluated and discarded, so it must
/// exist with that name; `within(..)` for a function whose operations live inside another,
/// `none("…")` for one with no twin.
macro_rules! twins {
    ($file:expr; $($body:tt)*) => {
        $crate::gpu::twins::Twins { file: $file, pairs: $crate::gpu::twins::twins!(@acc [] $($body)*) }
    };
    (@acc [$($out:tt)*]) => { &[$($out)*] };
    (@acc [$($out:tt)*] $w:literal => none($why:literal) $(, $($rest:tt)*)?) => {
        $crate::gpu::twins::twins!(@acc [$($out)* $crate::gpu::twins::Twin {
            wgsl: $w,
            rust: $crate::gpu::twins::Rust::None($why),
        },] $($($rest)*)?)
    };
    (@acc [$($out:tt)*] $w:literal => within($r:expr) $(, $($rest:tt)*)?) => {
        $crate::gpu::twins::twins!(@acc [$($out)* $crate::gpu::twins::Twin {
            wgsl: $w,
            rust: $crate::gpu::twins::Rust::Within({ let _ = $r; stringify!($r) }),
        },] $($($rest)*)?)
    };
    (@acc [$($out:tt)*] $w:literal => $r:expr $(, $($rest:tt)*)?) => {
        $crate::gpu::twins::twins!(@acc [$($out)* $crate::gpu::twins::Twin {
            wgsl: $w,
            rust: $crate::gpu::twins::Rust::Fn({ let _ = $r; stringify!($r) }),
        },] $($($rest)*)?)
    };
}
pub(crate) use twins;

/// One field of a Rust struct as the WGSL members it is: its own name, or the names of the
/// equal parts it is split into there (`[f32; 3]` as three `f32`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Field {
    pub rust: &'static str,
    pub offset: usize,
    pub size: usize,
    pub wgsl: &'static [&'static str],
}

/// A `#[repr(C)]` Rust struct and the WGSL struct it mirrors.
#[derive(Clone, Debug)]
pub struct Layout {
    pub rust: &'static str,
    /// The WGSL struct's name.
    pub wgsl: &'static str,
    /// The file declaring the WGSL struct.
    pub file: Wgsl,
    pub size: usize,
    pub fields: Vec<Field>,
}

impl Layout {
    /// The WGSL members the Rust fields say there are: (name, offset, size).
    pub fn members(&self) -> Vec<(&'static str, usize, usize)> {
        let mut out = Vec::new();
        for f in &self.fields {
            let n = f.wgsl.len();
            for (i, name) in f.wgsl.iter().enumerate() {
                out.push((*name, f.offset + i * f.size / n, f.size / n));
            }
        }
        out.sort_by_key(|m| m.1);
        out
    }
}

/// Byte size of the field a projection `|v: &T| &v.f` selects.
pub fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    size_of::<F>()
}

/// The [`Layout`] of struct `T` mirroring `Wgsl` of file `FILE`:
/// `layout!(FILE, "Wgsl" = T { a, b => "b_wgsl", v => ["v0", "v1", "v2"], … })`, every
/// field of `T` listed (a struct pattern checks that), in any order.
macro_rules! layout {
    (@names $f:ident) => { &[stringify!($f)] };
    (@names $f:ident $n:literal) => { &[$n] };
    (@names $f:ident [$($n:literal),+ $(,)?]) => { &[$($n),+] };
    ($file:expr, $wgsl:literal = $ty:ident { $($field:ident $(=> $names:tt)?),* $(,)? }) => {{
        #[allow(unused)]
        fn every_field_is_listed(v: &$ty) {
            let $ty { $($field: _),* } = v;
        }
        $crate::gpu::twins::Layout {
            rust: stringify!($ty),
            wgsl: $wgsl,
            file: $file,
            size: size_of::<$ty>(),
            fields: vec![$($crate::gpu::twins::Field {
                rust: stringify!($field),
                offset: std::mem::offset_of!($ty, $field),
                size: $crate::gpu::twins::field_size(|v: &$ty| &v.$field),
                wgsl: $crate::gpu::twins::layout!(@names $field $($names)?),
            }),*],
        }
    }};
}
pub(crate) use layout;

/// A WGSL struct of a kernel's buffers that no Rust struct mirrors, and what reads it.
#[derive(Clone, Copy, Debug)]
pub struct Unmirrored {
    pub wgsl: &'static str,
    pub file: Wgsl,
    pub why: &'static str,
}

/// Every shader file's twin table.
pub fn tables() -> Vec<&'static Twins> {
    vec![
        &crate::gpu::shader::COMMON_TWINS,
        &crate::gpu::shader::RUNNER_TWINS,
        &crate::engine::fused::NONE_TWINS,
        &crate::engine::fused::FLAGS_TWINS,
        &crate::envs::dummy::TWINS,
        &crate::envs::pendulum::TWINS,
        &crate::envs::assist::ARM_TWINS,
        &crate::envs::assist::ASSIST_TWINS,
        &crate::envs::octorotor::MOTOR_TWINS,
        &crate::envs::octorotor::OCTOROTOR_TWINS,
        &crate::gpu::noise::TWINS,
        &crate::sysid::fmath::TWINS,
        &crate::sysid::assist::model::TWINS,
        &crate::sysid::assist::model::ROWS_TWINS,
        &crate::sysid::assist::ukf::kernel::KERNEL_TWINS,
        &crate::sysid::assist::ukf::kernel::ROW_TWINS,
        &crate::sysid::assist::ukf::kernel::FUSED_TWINS,
        &crate::sysid::assist::pf::kernel::TWINS,
        &crate::sysid::octorotor::kernels::KERNELS_TWINS,
        &crate::sysid::octorotor::kernels::FILTER_TWINS,
        &crate::sysid::octorotor::kernels::UKF_FUSED_TWINS,
    ]
}

/// Every Rust struct that mirrors a WGSL struct of a kernel's buffers.
pub fn layouts() -> Vec<Layout> {
    let mut out = vec![
        crate::engine::gpu_runner::engine_layout(),
        crate::engine::spec::slot_layout(),
        crate::randomize::dist_layout(),
        crate::gpu::noise::args_layout(),
        crate::sysid::octorotor::kernels::args_layout(),
        crate::sysid::octorotor::kernels::ukf_lanes_layout(),
        crate::sysid::assist::ukf::kernel::args_layout(),
        crate::sysid::assist::pf::kernel::args_layout(),
    ];
    out.extend(crate::envs::dummy::layouts());
    out.extend(crate::envs::pendulum::layouts());
    out.extend(crate::envs::assist::model::layouts());
    out.extend(crate::envs::octorotor::model::layouts());
    out
}

/// The structs of kernels' buffers without a Rust mirror (none today: every one has a
/// [`Layout`], the fused octorotor UKF's `UkfLanes` that of the index the host reads it by).
pub fn unmirrored() -> Vec<Unmirrored> {
    Vec::new()
}

/// One kernel as the crate composes it.
#[derive(Clone, Debug)]
pub struct Kernel {
    pub name: String,
    pub source: String,
}

/// Every kernel the crate builds, composed with default settings: each env's step kernel
/// (and the two with a fused UKF), the octorotor's identification kernels (UKF and
/// particle filter), the assist UKF and particle filter kernels, and the noise kernel.
pub fn kernels() -> crate::Result<Vec<Kernel>> {
    use crate::engine::EnvModel;
    use crate::envs::assist::{Assist, AssistConfig};
    use crate::envs::dummy::Dummy;
    use crate::envs::octorotor::{OctoConfig, Octorotor};
    use crate::envs::pendulum::Pendulum;
    use crate::gpu::shader;
    use crate::gpu::wgsl::{runner_consts, RunnerConsts};

    fn step<E: EnvModel>(
        name: &str,
        model: &E,
        filter: Option<&crate::engine::FusedFilter>,
    ) -> crate::Result<Kernel> {
        let spec = model.spec();
        let m = spec.measure_dim();
        let consts = format!(
            "{}\n{}",
            runner_consts(&RunnerConsts {
                action_dim: spec.action_dim(),
                obs_dim: spec.obs_dim(),
                num_params: spec.num_params(),
                tracing: true,
                measure_dim: m,
                measuring: m > 0,
                measure_sigma: vec![0.01; m],
            }),
            model.wgsl_consts()
        );
        Ok(Kernel {
            name: name.into(),
            source: shader::compose_from(None, model.wgsl(), &consts, filter)?,
        })
    }

    let octo_config = OctoConfig::default();
    let octo = Octorotor::new(octo_config.clone())?;
    let assist = Assist::new(AssistConfig::default())?;
    let octo_noise = crate::sysid::octorotor::model::SensorNoise {
        w: 2.0,
        v: 0.0,
        i: 0.0,
    };
    let assist_noise = crate::sysid::assist::model::AssistNoise::default();
    let octo_ukf = crate::sysid::octorotor::ukf::Ukf::fused_filter(
        &octo_config,
        &Default::default(),
        octo_noise,
    )?;
    let assist_ukf = crate::sysid::assist::ukf::AssistUkf::fused_filter(
        &assist.consts,
        &Default::default(),
        assist_noise,
    )?;
    let mut out = vec![
        step("dummy", &Dummy::default(), None)?,
        step("pendulum", &Pendulum::default(), None)?,
        step("assist", &assist, None)?,
        step("octorotor", &octo, None)?,
        step("octorotor + fused UKF", &octo, Some(&octo_ukf))?,
        step("assist + fused UKF", &assist, Some(&assist_ukf))?,
    ];
    out.extend(crate::sysid::octorotor::kernels::default_sources(
        &octo_config,
        octo_noise,
    )?);
    let dt = assist.consts.dt;
    out.push(Kernel {
        name: "assist UKF".into(),
        source: crate::sysid::assist::ukf::kernel::source(
            &assist.consts,
            &crate::sysid::assist::ukf::AssistUkfConfig::default().coefficients(dt, &assist_noise),
        ),
    });
    out.push(Kernel {
        name: "assist particle filter".into(),
        source: crate::sysid::assist::pf::kernel::source(
            &assist.consts,
            &crate::sysid::assist::pf::AssistPfConfig::default().consts(dt, &assist_noise),
        ),
    });
    out.push(Kernel {
        name: "noise".into(),
        source: crate::gpu::noise::source(),
    });
    Ok(out)
}

/// `text` without its `//` comments.
fn code_of(text: &str) -> String {
    text.lines()
        .map(|l| l.find("//").map_or(l, |i| &l[..i]))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The names the text declares as functions (`fn name(`), comments left out.
pub fn declared_in(text: &str) -> BTreeSet<String> {
    let code = code_of(text);
    let mut out = BTreeSet::new();
    let bytes = code.as_bytes();
    for (i, _) in code.match_indices("fn ") {
        let starts_word = i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        if !starts_word {
            continue;
        }
        let rest = code[i + 3..].trim_start();
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if !name.is_empty() && rest[name.len()..].trim_start().starts_with('(') {
            out.insert(name);
        }
    }
    out
}

/// The names the text declares as structs (`struct Name {`), comments left out.
pub fn declared_structs(text: &str) -> BTreeSet<String> {
    let code = code_of(text);
    code.lines()
        .filter_map(|l| l.trim_start().strip_prefix("struct "))
        .map(|rest| {
            rest.chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect()
        })
        .collect()
}

/// Every function and entry point of a module.
pub fn functions(module: &naga::Module) -> BTreeSet<String> {
    module
        .functions
        .iter()
        .filter_map(|(_, f)| f.name.clone())
        .chain(module.entry_points.iter().map(|e| e.name.clone()))
        .collect()
}

/// The functions of `module` that `file` defines (by its own text), if the module holds the
/// file; an error if the file declares a function naga does not list.
pub fn defined_in(
    module: &naga::Module,
    source: &str,
    file: &Wgsl,
) -> Option<Result<BTreeSet<String>, String>> {
    if !source.contains(file.text) {
        return None;
    }
    let all = functions(module);
    let declared = declared_in(file.text);
    let unseen: Vec<&String> = declared.difference(&all).collect();
    if !unseen.is_empty() {
        return Some(Err(format!(
            "{}: declares {unseen:?}, which naga does not list",
            file.path
        )));
    }
    Some(Ok(declared))
}

/// Checks `table` against the functions its file defines in `module` (composed from
/// `source`); the number of entries checked, or what is missing and what is stale.
pub fn check_twins(
    module: &naga::Module,
    source: &str,
    table: &Twins,
) -> Option<Result<usize, String>> {
    let defined = match defined_in(module, source, &table.file)? {
        Ok(d) => d,
        Err(e) => return Some(Err(e)),
    };
    let mut named = BTreeSet::new();
    let mut twice = Vec::new();
    for t in table.pairs {
        if !named.insert(t.wgsl.to_string()) {
            twice.push(t.wgsl);
        }
    }
    let missing: Vec<&String> = defined.difference(&named).collect();
    let stale: Vec<&String> = named.difference(&defined).collect();
    if missing.is_empty() && stale.is_empty() && twice.is_empty() {
        return Some(Ok(table.pairs.len()));
    }
    let mut msg = format!("{}:", table.file.path);
    if !missing.is_empty() {
        msg += &format!(" no twin entry for {missing:?};");
    }
    if !stale.is_empty() {
        msg += &format!(" entries for functions the WGSL does not have: {stale:?};");
    }
    if !twice.is_empty() {
        msg += &format!(" entered twice: {twice:?};");
    }
    Some(Err(msg))
}

/// The members (name, offset, size) and size of struct `name` of `module`.
pub fn wgsl_struct(
    module: &naga::Module,
    name: &str,
) -> Option<(Vec<(String, usize, usize)>, usize)> {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).ok()?;
    module.types.iter().find_map(|(_, ty)| match &ty.inner {
        naga::TypeInner::Struct { members, span } if ty.name.as_deref() == Some(name) => Some((
            members
                .iter()
                .map(|m| {
                    (
                        m.name.clone().unwrap_or_default(),
                        m.offset as usize,
                        layouter[m.ty].size as usize,
                    )
                })
                .collect(),
            *span as usize,
        )),
        _ => None,
    })
}

/// Checks a Rust struct's layout against its WGSL struct in `module`, member by member
/// (name, offset, size) and in size; the number of members checked.
pub fn check_layout(module: &naga::Module, layout: &Layout) -> Result<usize, String> {
    let who = format!("{} (WGSL {})", layout.rust, layout.wgsl);
    let (wgsl, span) =
        wgsl_struct(module, layout.wgsl).ok_or(format!("{who}: no such WGSL struct"))?;
    let rust = layout.members();
    for (i, w) in wgsl.iter().enumerate() {
        let Some(r) = rust.get(i) else {
            return Err(format!(
                "{who}: WGSL member {} (offset {}) has no Rust field",
                w.0, w.1
            ));
        };
        if (r.0, r.1, r.2) != (w.0.as_str(), w.1, w.2) {
            return Err(format!(
                "{who}: member {i} is {} at offset {} ({} bytes) in WGSL, {} at {} ({} bytes) in Rust",
                w.0, w.1, w.2, r.0, r.1, r.2
            ));
        }
    }
    if let Some(r) = rust.get(wgsl.len()) {
        return Err(format!(
            "{who}: Rust field {} (offset {}) has no WGSL member",
            r.0, r.1
        ));
    }
    if span != layout.size {
        return Err(format!(
            "{who}: {span} bytes in WGSL, {} in Rust",
            layout.size
        ));
    }
    Ok(wgsl.len())
}

/// The struct types a module's buffers hold (a binding's type, or its array's element),
/// by name.
pub fn buffer_structs(module: &naga::Module) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (_, g) in module.global_variables.iter() {
        if !matches!(
            g.space,
            naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. }
        ) {
            continue;
        }
        let mut ty = g.ty;
        if let naga::TypeInner::Array { base, .. } = module.types[ty].inner {
            ty = base;
        }
        let t = &module.types[ty];
        if let (naga::TypeInner::Struct { members, .. }, Some(name)) = (&t.inner, &t.name) {
            out.insert(name.clone());
            // Structs inside it (the engine uniform's distributions).
            for m in members {
                let mut mt = m.ty;
                if let naga::TypeInner::Array { base, .. } = module.types[mt].inner {
                    mt = base;
                }
                let inner = &module.types[mt];
                if let (naga::TypeInner::Struct { .. }, Some(n)) = (&inner.inner, &inner.name) {
                    out.insert(n.clone());
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declared_functions_are_read_from_code_not_comments() {
        let text = "// fn commented(x)\nfn a(x: f32) -> f32 { return x; }\n@compute @workgroup_size(64)\nfn main_entry (@builtin(global_invocation_id) g: vec3<u32>) {}\nfn  spaced  () {}\nconst define_fn = 1u;\n";
        let got: Vec<String> = declared_in(text).into_iter().collect();
        assert_eq!(got, ["a", "main_entry", "spaced"]);
    }
}
