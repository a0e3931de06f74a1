//! Helpers shared by the integration tests.

use std::process::{Command, Output};
use std::sync::{Arc, OnceLock};

use paramix::{AdapterChoice, GpuContext};

/// The variable that turns a missing adapter from a skip into a failure (`.ci/run` sets it).
pub const REQUIRE_ADAPTER: &str = "PARAMIX_REQUIRE_ADAPTER";

/// A new context on the adapter `PARAMIX_ADAPTER` names where it is set (so that
/// `scripts/gpu-check.sh` tests a real GPU), else on the software adapter, else on any.
fn open_gpu() -> Result<Arc<GpuContext>, String> {
    let named =
        std::env::var(paramix::gpu::context::ADAPTER_ENV).is_ok_and(|v| !v.trim().is_empty());
    if named {
        GpuContext::from_env()
    } else {
        GpuContext::new(&AdapterChoice::Software).or_else(|_| GpuContext::new(&AdapterChoice::Auto))
    }
    .map_err(|e| e.to_string())
}

/// [`open_gpu`]'s context, created once per test binary, or why there is none.
fn shared_gpu() -> Result<Arc<GpuContext>, String> {
    static CTX: OnceLock<Result<Arc<GpuContext>, String>> = OnceLock::new();
    CTX.get_or_init(open_gpu).clone()
}

/// What every GPU test does when it finds no adapter: with `PARAMIX_REQUIRE_ADAPTER=1` it
/// fails, naming `test`; without, it prints one `SKIP` line naming `test` and `part` (what
/// of it does not run) and the caller returns or goes on without the GPU.
pub fn no_adapter(test: &str, part: &str, reason: &str) {
    // libtest runs each test on a thread named after it; `test` (the caller's function path)
    // names a helper function rather than the test when a helper asks.
    let test = match std::thread::current().name() {
        Some(name) if name != "main" => name.to_string(),
        _ => test.to_string(),
    };
    if std::env::var(REQUIRE_ADAPTER).is_ok_and(|v| v == "1") {
        panic!("{test}: no wgpu adapter, and {REQUIRE_ADAPTER}=1 requires one: {reason}");
    }
    // Straight to stderr, not through eprintln!, which libtest captures and shows only for
    // failed tests: every skip is seen in the run's output.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIP {test} ({part}): no wgpu adapter: {reason}"
    );
}

/// The shared adapter for `test`, or `None` after [`no_adapter`].
pub fn gpu_for(test: &str, part: &str) -> Option<Arc<GpuContext>> {
    shared_gpu()
        .map_err(|reason| no_adapter(test, part, &reason))
        .ok()
}

/// A fresh context of the test's own (unshared, so `Arc::get_mut` may change its settings),
/// or `None` after [`no_adapter`].
pub fn own_gpu_for(test: &str) -> Option<Arc<GpuContext>> {
    open_gpu()
        .map_err(|reason| no_adapter(test, "whole test", &reason))
        .ok()
}

/// The path of the calling test function (`main::engine::a_test`).
#[macro_export]
macro_rules! test_name {
    () => {{
        fn f() {}
        fn name_of<T>(_: T) -> &'static str {
            std::any::type_name::<T>()
        }
        name_of(f).trim_end_matches("::f")
    }};
}

/// The shared adapter, or the calling test returns after [`no_adapter`] (a `SKIP` line, or
/// a failure under `PARAMIX_REQUIRE_ADAPTER=1`).
#[macro_export]
macro_rules! gpu_or_skip {
    () => {
        match $crate::common::gpu_for($crate::test_name!(), "whole test") {
            Some(c) => c,
            None => return,
        }
    };
}

/// `Some(adapter)` for a test whose wgpu part is optional; `None` after [`no_adapter`]
/// (the test goes on with its CPU part).
#[macro_export]
macro_rules! gpu_part {
    () => {
        $crate::common::gpu_for($crate::test_name!(), "its wgpu part")
    };
}

/// The `paramix` binary under test: `PARAMIX_BIN` where set (a test binary copied to another
/// machine by `scripts/gpu-check.sh --build-only`), else the one cargo built beside it.
pub fn bin() -> std::path::PathBuf {
    std::env::var_os("PARAMIX_BIN")
        .map(Into::into)
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_paramix").into())
}

/// Runs the `paramix` binary with `args`.
pub fn paramix(args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .output()
        .expect("run paramix")
}

/// Runs the `paramix` binary with `args` and the environment variables `vars`.
pub fn paramix_env(args: &[&str], vars: &[(&str, &str)]) -> Output {
    Command::new(bin())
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
