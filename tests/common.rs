//! Helpers shared by the integration tests.

use std::process::{Command, Output};
use std::sync::{Arc, OnceLock};

use paramix::{AdapterChoice, GpuContext};

/// The software adapter, created once per test binary; `None` (with the reason printed)
/// where this machine has no adapter at all.
pub fn gpu() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| {
        match GpuContext::new(&AdapterChoice::Software)
            .or_else(|_| GpuContext::new(&AdapterChoice::Auto))
        {
            Ok(c) => Some(c),
            Err(e) => {
                eprintln!("SKIP: no wgpu adapter: {e}");
                None
            }
        }
    })
    .clone()
}

/// Skips the calling test (returns) when there is no adapter.
#[macro_export]
macro_rules! gpu_or_skip {
    () => {
        match $crate::common::gpu() {
            Some(c) => c,
            None => {
                eprintln!("SKIP {}: no wgpu adapter", module_path!());
                return;
            }
        }
    };
}

/// Runs the `paramix` binary with `args`.
pub fn paramix(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_paramix"))
        .args(args)
        .output()
        .expect("run paramix")
}

/// Runs the `paramix` binary with `args` and the environment variables `vars`.
pub fn paramix_env(args: &[&str], vars: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_paramix"))
        .args(args)
        .envs(vars.iter().copied())
        .output()
        .expect("run paramix")
}

/// Asserts that `o` exited with 2 (bad input), no panic or abort, and that stderr names
/// every one of `needles`.
pub fn assert_refused(o: &Output, what: &str, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{what}: {err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
    for n in needles {
        assert!(err.contains(n), "{what}: `{n}` not in: {err}");
    }
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The first stdout line as JSON (a panic naming stderr when there is none).
pub fn json_line(o: &Output) -> serde_json::Value {
    let out = stdout(o);
    let line = out
        .lines()
        .next()
        .unwrap_or_else(|| panic!("no stdout; stderr: {}", stderr(o)));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"))
}
