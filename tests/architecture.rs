//! The layout's rules, checked on the sources (docs/architecture.md): identification methods
//! import their env's model and the shared code, never a sibling method; no match over the
//! envs falls back to a wildcard arm; every shader file is named by the code.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every file under `dir` whose name ends with `ext`, sorted.
fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().ends_with(ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// `text` without its `//` comments (doc comments included) and string literals, so that
/// only code is searched.
fn code_of(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for c in chars.by_ref() {
                    if c == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '"' => {
                let mut escaped = false;
                for c in chars.by_ref() {
                    if c == '"' && !escaped {
                        break;
                    }
                    escaped = c == '\\' && !escaped;
                }
                out.push_str("\"\"");
            }
            _ => out.push(c),
        }
    }
    out
}

/// The identification method a file of `src/sysid/` belongs to (`ukf`, `pf`), or `None` for
/// shared code (the top level, an env's `model` and `kernels`, the folders' `mod.rs`).
fn method_of(rel: &Path) -> Option<String> {
    let parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    match parts.as_slice() {
        // sysid/<env>/<method>.rs or sysid/<env>/<method>/...
        [env, method, ..]
            if env != "mod" && !["model", "kernels", "mod"].contains(&method.as_str()) =>
        {
            Some(format!("{env}::{method}"))
        }
        _ => None,
    }
}

#[test]
fn no_identification_method_imports_a_sibling_method() {
    let sysid = root().join("src/sysid");
    let mut bad = Vec::new();
    let mut methods_seen = std::collections::BTreeSet::new();
    for f in files(&sysid, ".rs") {
        let rel = f.strip_prefix(&sysid).unwrap();
        let own = method_of(rel);
        if let Some(m) = &own {
            methods_seen.insert(m.clone());
        }
        let code = code_of(&std::fs::read_to_string(&f).unwrap());
        // Every `crate::sysid::<env>::<module>` the code names, and what it belongs to.
        for (i, _) in code.match_indices("crate::sysid::") {
            let path: String = code[i + "crate::sysid::".len()..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
            // Only `<env>::<module>` paths, an env being a folder of src/sysid.
            let named = match segs.as_slice() {
                [env, module, ..] if sysid.join(env).is_dir() => {
                    method_of(Path::new(env).join(module).as_path())
                }
                _ => None,
            };
            if let Some(named) = named {
                if own.as_deref() != Some(named.as_str()) {
                    bad.push(format!(
                        "{} ({}) uses crate::sysid::{path}",
                        rel.display(),
                        own.as_deref().unwrap_or("shared code")
                    ));
                }
            }
        }
    }
    // The check sees the methods it guards (it would pass vacuously on a moved tree).
    for m in [
        "octorotor::ukf",
        "octorotor::pf",
        "assist::ukf",
        "assist::pf",
    ] {
        assert!(
            methods_seen.contains(m),
            "no files of method {m}: {methods_seen:?}"
        );
    }
    assert!(
        bad.is_empty(),
        "methods import each other:\n{}",
        bad.join("\n")
    );
    // And the detector finds such an import.
    let m = method_of(Path::new("octorotor/pf.rs"));
    assert_eq!(m.as_deref(), Some("octorotor::pf"));
    assert_eq!(method_of(Path::new("assist/model.rs")), None);
}

/// The arms of every `match` in `code` that has an arm on `EnvName::` or `EnvConfig::`:
/// the line numbers of those with a wildcard `_ =>` arm.
fn wildcard_env_matches(code: &str) -> Vec<usize> {
    let bytes = code.as_bytes();
    let mut found = Vec::new();
    for (i, _) in code.match_indices("match ") {
        // The match's body: from its first `{` to the matching `}`.
        let Some(open) = code[i..].find('{').map(|o| i + o) else {
            continue;
        };
        let (mut depth, mut end) = (0usize, open);
        for (j, b) in bytes.iter().enumerate().skip(open) {
            match b {
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = j;
                        break;
                    }
                }
                _ => {}
            }
        }
        // Top-level arms only (depth 1 inside the body).
        let body = &code[open + 1..end];
        let mut depth = 0i32;
        let mut top = String::new();
        for c in body.chars() {
            match c {
                '{' | '(' | '[' => depth += 1,
                '}' | ')' | ']' => depth -= 1,
                _ if depth == 0 => top.push(c),
                _ => {}
            }
        }
        let on_envs = top.contains("EnvName::") || top.contains("EnvConfig::");
        let wildcard = top
            .split([',', '\n'])
            .any(|arm| arm.trim_start().starts_with("_ =>"));
        if on_envs && wildcard {
            found.push(code[..i].matches('\n').count() + 1);
        }
    }
    found
}

#[test]
fn no_match_over_the_envs_has_a_wildcard_arm() {
    let mut bad = Vec::new();
    for dir in ["src", "benches", "examples"] {
        for f in files(&root().join(dir), ".rs") {
            let code = code_of(&std::fs::read_to_string(&f).unwrap());
            for line in wildcard_env_matches(&code) {
                bad.push(format!(
                    "{}:{line}",
                    f.strip_prefix(root()).unwrap().display()
                ));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "a new env would silently take another's behaviour at:\n{}",
        bad.join("\n")
    );
    // The detector finds one.
    let sample = "fn f(e: EnvName) -> u32 {\n    match e {\n        EnvName::Assist => 1,\n        _ => 2,\n    }\n}\n";
    assert_eq!(wildcard_env_matches(sample), vec![2]);
    assert!(wildcard_env_matches("match m { Metric::Return => 1, _ => 2 }").is_empty());
}

#[test]
fn every_shader_file_is_named_once_by_the_code() {
    let shaders = root().join("shaders");
    let on_disk: Vec<String> = files(&shaders, ".wgsl")
        .iter()
        .map(|f| {
            f.strip_prefix(&shaders)
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let mut named = Vec::new();
    for f in files(&root().join("src"), ".rs") {
        let text = std::fs::read_to_string(&f).unwrap();
        for (i, _) in text.match_indices("wgsl!(\"") {
            let rest = &text[i + "wgsl!(\"".len()..];
            let path = &rest[..rest.find('"').unwrap()];
            if path != "$path" {
                named.push(path.to_string());
            }
        }
    }
    named.sort();
    let mut unique = named.clone();
    unique.dedup();
    assert_eq!(unique, named, "a shader file named twice");
    assert_eq!(
        named, on_disk,
        "shader files on disk and named by the code differ"
    );
}

#[test]
fn main_rs_is_thin() {
    let text = std::fs::read_to_string(root().join("src/main.rs")).unwrap();
    let lines = text.lines().count();
    assert!(
        lines <= 200,
        "src/main.rs has {lines} lines; a command's code belongs in src/app/<command>.rs"
    );
}

#[test]
fn the_dummy_env_is_registered_by_one_line_outside_its_folder() {
    // Outside src/envs/dummy/ and shaders/envs/dummy/, the crate's sources name the dummy
    // env's module only in its one line of `envs!`.
    let mut outside = Vec::new();
    for f in files(&root().join("src"), ".rs") {
        if f.starts_with(root().join("src/envs/dummy")) {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        for (n, line) in code_of(&text).lines().enumerate() {
            if line.contains("dummy::") || line.contains("mod dummy") {
                outside.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    assert_eq!(
        outside.len(),
        1,
        "the dummy env is named outside its folder at:\n{}",
        outside.join("\n")
    );
    assert!(
        outside[0].contains("dummy::Dummy as Dummy"),
        "{}",
        outside[0]
    );
}

#[test]
fn each_layer_imports_only_the_layers_below_it() {
    // (folder, what its code must not name): docs/architecture.md, "What may import what".
    let above_envs = [
        "crate::sysid",
        "crate::ppo",
        "crate::blend",
        "crate::experiments",
        "crate::sweep",
        "crate::app",
    ];
    let rules: [(&str, Vec<&str>); 3] = [
        ("src/gpu", [&["crate::envs"][..], &above_envs[..]].concat()),
        (
            "src/engine",
            [&["crate::envs"][..], &above_envs[..]].concat(),
        ),
        ("src/envs", above_envs.to_vec()),
    ];
    let mut bad = Vec::new();
    for (dir, banned) in &rules {
        for f in files(&root().join(dir), ".rs") {
            let code = code_of(&std::fs::read_to_string(&f).unwrap());
            for (n, line) in code.lines().enumerate() {
                for b in banned {
                    if line.contains(b) {
                        bad.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
                    }
                }
            }
        }
    }
    assert!(
        bad.is_empty(),
        "a layer imports one above it:\n{}",
        bad.join("\n")
    );
}
