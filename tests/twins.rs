//! The kernels and their Rust twins, kept in step by tables the code states
//! (`paramix::gpu::twins`): every WGSL function of every shader file has a twin entry and
//! every entry a function, and every `#[repr(C)]` struct a kernel's buffers hold matches
//! its WGSL struct member by member, all read by naga from the kernels as the crate
//! composes them.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use paramix::gpu::shader;
use paramix::gpu::twins::{self, Field, Layout, Rust, Twin, Twins};

/// Every kernel the crate composes, validated.
fn modules() -> Vec<(twins::Kernel, naga::Module)> {
    twins::kernels()
        .unwrap()
        .into_iter()
        .map(|k| {
            let m = shader::validate(&k.name, &k.source).unwrap_or_else(|e| panic!("{e}"));
            (k, m)
        })
        .collect()
}

/// Every `.wgsl` file under `shaders/`, relative to it.
fn shader_files() -> Vec<String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut out = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "wgsl") {
                out.push(rel(&root, &p));
            }
        }
    }
    out.sort();
    out
}

fn rel(root: &Path, p: &Path) -> String {
    p.strip_prefix(root).unwrap().to_string_lossy().into_owned()
}

#[test]
fn every_wgsl_function_has_a_twin_entry_and_every_entry_a_function() {
    let kernels = modules();
    let tables = twins::tables();
    // One table per shader file.
    let mut paths: Vec<String> = tables.iter().map(|t| t.file.path.to_string()).collect();
    paths.sort();
    assert_eq!(paths, shader_files(), "twin tables and shader files differ");
    let mut bad = Vec::new();
    let mut entries = 0;
    for table in &tables {
        let mut composed = false;
        for (k, m) in &kernels {
            match twins::check_twins(m, &k.source, table) {
                None => {}
                Some(Ok(n)) => {
                    composed = true;
                    entries = entries.max(n);
                }
                Some(Err(e)) => {
                    composed = true;
                    bad.push(format!("{e} (kernel {})", k.name));
                }
            }
        }
        assert!(composed, "no kernel composes {}", table.file.path);
    }
    assert!(
        bad.is_empty(),
        "twin tables out of step:\n{}",
        bad.join("\n")
    );
    // The tables cover the ~220 functions of the shaders.
    let total: usize = tables.iter().map(|t| t.pairs.len()).sum();
    assert!(total > 200, "{total} entries");
    // Every `none` says what plays the function's part.
    for t in &tables {
        for p in t.pairs {
            if let Rust::None(why) = p.rust {
                assert!(why.len() > 20, "{}: {} has no reason", t.file.path, p.wgsl);
            }
        }
    }
}

#[test]
fn the_twin_check_finds_a_missing_and_a_stale_entry() {
    let kernels = modules();
    let table = twins::tables()
        .into_iter()
        .find(|t| t.file.path == "envs/assist/arm.wgsl")
        .unwrap();
    let (k, m) = kernels.iter().find(|(k, _)| k.name == "assist").unwrap();
    assert_eq!(
        twins::check_twins(m, &k.source, table),
        Some(Ok(table.pairs.len()))
    );
    // `touch` left out, and an entry for a function the WGSL does not have.
    let mut pairs: Vec<Twin> = table
        .pairs
        .iter()
        .filter(|p| p.wgsl != "touch")
        .copied()
        .collect();
    pairs.push(Twin {
        wgsl: "touch_old",
        rust: Rust::Fn("Consts::touch"),
    });
    let edited = Twins {
        file: table.file,
        pairs: pairs.leak(),
    };
    let e = twins::check_twins(m, &k.source, &edited)
        .unwrap()
        .unwrap_err();
    assert!(
        e.contains("no twin entry for [\"touch\"]") && e.contains("touch_old"),
        "{e}"
    );
    // A file the kernel does not compose is not checked against it.
    let octo = twins::tables()
        .into_iter()
        .find(|t| t.file.path == "envs/octorotor/motor.wgsl")
        .unwrap();
    assert!(twins::check_twins(m, &k.source, octo).is_none());
}

#[test]
fn functions_are_attributed_to_the_file_that_defines_them() {
    let kernels = modules();
    let (k, m) = kernels.iter().find(|(k, _)| k.name == "assist").unwrap();
    let arm = twins::defined_in(m, &k.source, &paramix::envs::assist::ARM)
        .unwrap()
        .unwrap();
    let env = twins::defined_in(m, &k.source, &paramix::envs::assist::ASSIST)
        .unwrap()
        .unwrap();
    assert!(arm.contains("touch") && !arm.contains("env_step"));
    assert!(env.contains("env_step") && !env.contains("touch"));
    // Both parts of the kernel, and the runner's, are all naga lists.
    let runner = twins::defined_in(m, &k.source, &shader::RUNNER)
        .unwrap()
        .unwrap();
    let common = twins::defined_in(m, &k.source, &shader::COMMON)
        .unwrap()
        .unwrap();
    let none = twins::defined_in(m, &k.source, &paramix::engine::fused::NONE)
        .unwrap()
        .unwrap();
    let union: BTreeSet<String> = [arm, env, runner, common, none]
        .into_iter()
        .flatten()
        .collect();
    assert_eq!(union, twins::functions(m));
}

#[test]
fn every_mirrored_struct_matches_its_wgsl_struct_member_by_member() {
    let kernels = modules();
    let layouts = twins::layouts();
    let mut bad = Vec::new();
    for l in &layouts {
        let mut checked = 0;
        for (k, m) in &kernels {
            if !k.source.contains(l.file.text) {
                continue;
            }
            match twins::check_layout(m, l) {
                Ok(_) => checked += 1,
                Err(e) => bad.push(format!("{e} (kernel {})", k.name)),
            }
        }
        assert!(
            checked > 0 || !bad.is_empty(),
            "{} ({}) is in no kernel",
            l.rust,
            l.file.path
        );
    }
    assert!(bad.is_empty(), "layouts differ:\n{}", bad.join("\n"));
    // Every struct a kernel's buffers hold is mirrored, or says why not.
    let unmirrored = twins::unmirrored();
    for (k, m) in &kernels {
        for s in twins::buffer_structs(m) {
            let declared_by = |file: &paramix::gpu::shader::Wgsl| {
                k.source.contains(file.text) && twins::declared_structs(file.text).contains(&s)
            };
            let mirrored = layouts.iter().any(|l| l.wgsl == s && declared_by(&l.file));
            let exempt = unmirrored
                .iter()
                .any(|u| u.wgsl == s && declared_by(&u.file));
            assert!(
                mirrored || exempt,
                "kernel {}: buffer struct {s} has no Rust layout",
                k.name
            );
        }
    }
}

/// `layout` with the offsets of its fields `a` and `b` exchanged (as if the Rust struct
/// declared them the other way round).
fn swapped(layout: &Layout, a: &str, b: &str) -> Layout {
    let mut out = layout.clone();
    let ia = out.fields.iter().position(|f| f.rust == a).unwrap();
    let ib = out.fields.iter().position(|f| f.rust == b).unwrap();
    let (oa, ob) = (out.fields[ia].offset, out.fields[ib].offset);
    out.fields[ia].offset = ob;
    out.fields[ib].offset = oa;
    out
}

#[test]
fn the_layout_check_finds_swapped_renamed_and_missing_fields() {
    let kernels = modules();
    let (_, m) = kernels.iter().find(|(k, _)| k.name == "assist").unwrap();
    let layouts = twins::layouts();
    let state = layouts
        .iter()
        .find(|l| l.rust == "State" && l.file.path == "envs/assist/assist.wgsl")
        .unwrap();
    let n = twins::check_layout(m, state).unwrap();
    assert_eq!(n, 31, "the shader's State holds 31 scalars");
    // f_target and f_total exchanged.
    let e = twins::check_layout(m, &swapped(state, "f_target", "f_total")).unwrap_err();
    assert!(e.contains("f_target") && e.contains("f_total"), "{e}");
    // A name the WGSL spells otherwise, without the table saying so.
    let mut renamed = state.clone();
    renamed
        .fields
        .iter_mut()
        .find(|f| f.rust == "tool")
        .unwrap()
        .wgsl = &["tool"];
    let e = twins::check_layout(m, &renamed).unwrap_err();
    assert!(e.contains("tool_x"), "{e}");
    // A field the WGSL struct lacks.
    let mut extra = state.clone();
    extra.fields.push(Field {
        rust: "spare",
        offset: state.size,
        size: 4,
        wgsl: &["spare"],
    });
    extra.size += 4;
    let e = twins::check_layout(m, &extra).unwrap_err();
    assert!(e.contains("spare"), "{e}");
}
