//! What the commands share: the backend option and the backends it selects, the adapter's
//! context, progress bars, the checks of output locations, the refusal of another env's
//! options, one-line summaries, and the private runtime directory `main` keeps while it runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::engine::Backend;
use crate::envs::EnvName;
use crate::gpu::{AdapterChoice, GpuContext};

/// Where a command runs: `--backend wgpu|cpu|all`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    Wgpu,
    Cpu,
    All,
}

/// The context of adapter `adapter` (a `--adapter` value), announced on stderr.
pub fn context(adapter: &str) -> Result<Arc<GpuContext>> {
    let choice: AdapterChoice = adapter.parse()?;
    let ctx = GpuContext::new(&choice)?;
    eprintln!("adapter: {}", ctx.summary);
    Ok(ctx)
}

/// Every backend `arg` names (wgpu first).
pub fn backends(arg: BackendArg, adapter: &str) -> Result<Vec<Backend>> {
    Ok(match arg {
        BackendArg::Wgpu => vec![Backend::Wgpu(context(adapter)?)],
        BackendArg::Cpu => vec![Backend::Cpu],
        BackendArg::All => vec![Backend::Wgpu(context(adapter)?), Backend::Cpu],
    })
}

/// The one backend `what` (a study, a sweep, a command) runs on.
pub fn one_backend(arg: BackendArg, adapter: &str, what: &str) -> Result<Backend> {
    Ok(match arg {
        BackendArg::Cpu => Backend::Cpu,
        BackendArg::Wgpu => Backend::Wgpu(context(adapter)?),
        BackendArg::All => anyhow::bail!("{what} runs on one backend: wgpu or cpu"),
    })
}

/// A progress bar on stderr (hidden when stderr is not a terminal), so stdout stays clean.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta} {per_sec}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// A study's progress callback `(stage, done, total)` on `bar`.
pub fn stages(bar: &ProgressBar) -> impl Fn(&str, usize, usize) + Sync + '_ {
    move |what, done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(what.to_string());
    }
}

/// A summary as one JSON line (`json`) or as its sentence.
pub fn print_summary<T: Serialize>(json: bool, v: &T, text: String) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(v)?);
    } else {
        println!("{text}");
    }
    Ok(())
}

/// Checks a directory a command will create or write (at its nearest existing ancestor when
/// it does not exist yet).
pub fn check_output_dir(dir: &Path) -> Result<()> {
    Ok(crate::report::check_output_dir(dir)?)
}

/// Checks a file a command will write.
pub fn check_output_file(file: &Path) -> Result<()> {
    Ok(crate::report::check_output_file(file)?)
}

/// Checks a directory that must already hold a command's inputs, where it exists (its
/// absence is reported by the load that reads it).
pub fn check_input_dir(dir: &Path) -> Result<()> {
    if dir.is_dir() {
        crate::report::check_output_dir(dir)?;
    }
    Ok(())
}

/// Checks the output directory of a study: written afresh, or with `report_only` one that
/// already holds the saved results.
pub fn check_study_dir(dir: &Path, report_only: bool) -> Result<()> {
    if report_only {
        check_input_dir(dir)
    } else {
        check_output_dir(dir)
    }
}

/// Refuses the first option in `given` (given or not, its flag) that belongs to an env other
/// than `env`, `owners` naming each env's own options: an option of another env would be
/// silently ignored.
pub fn refuse_foreign_options(
    env: EnvName,
    given: &[(bool, &str)],
    owners: &[(EnvName, &[&str])],
) -> Result<()> {
    for &(is_given, flag) in given {
        if !is_given {
            continue;
        }
        let owner = owners.iter().find(|(_, own)| own.contains(&flag));
        if let Some(&(owner, _)) = owner.filter(|(owner, _)| *owner != env) {
            anyhow::bail!(
                "{flag} applies to --env {}, not to {}",
                owner.as_str(),
                env.as_str()
            );
        }
    }
    Ok(())
}

/// A private runtime directory made for this process (removed on drop).
pub struct RuntimeDir(Option<PathBuf>);

impl RuntimeDir {
    /// Points XDG_RUNTIME_DIR at a fresh private directory when it is unset or unusable, so
    /// the Vulkan loader does not print its warning into user-facing output. The directory is
    /// created 0700 with an unpredictable name (`create` fails on an existing path, so no
    /// planted directory or link is followed) and removed when the process ends normally.
    ///
    /// It sets an environment variable: call it first thing in `main`, before any thread
    /// exists.
    pub fn quiet_vulkan() -> Self {
        use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
        let ok = std::env::var_os("XDG_RUNTIME_DIR")
            .and_then(|d| std::fs::metadata(d).ok())
            .is_some_and(|m| m.is_dir() && m.permissions().mode() & 0o777 == 0o700);
        if ok {
            return Self(None);
        }
        for _ in 0..8 {
            let dir = std::env::temp_dir().join(format!(
                "paramix-runtime-{}-{:016x}",
                std::process::id(),
                rand::random::<u64>()
            ));
            match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => {
                    // Safety: called in main right after parsing, before any thread exists.
                    unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
                    return Self(Some(dir));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(_) => break,
            }
        }
        Self(None)
    }
}

impl Drop for RuntimeDir {
    fn drop(&mut self) {
        if let Some(d) = &self.0 {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_envs_option_is_refused_naming_its_owner() {
        let owners: [(EnvName, &[&str]); 2] = [
            (EnvName::Octorotor, &["--fault"]),
            (EnvName::Assist, &["--impairment"]),
        ];
        let given = [(true, "--fault"), (false, "--impairment"), (true, "--seed")];
        // Its own option, one not given and one no env owns pass.
        refuse_foreign_options(EnvName::Octorotor, &given, &owners).unwrap();
        let e = refuse_foreign_options(EnvName::Assist, &given, &owners).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--fault applies to --env octorotor, not to assist"
        );
        let e = refuse_foreign_options(EnvName::Pendulum, &given, &owners).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--fault applies to --env octorotor, not to pendulum"
        );
    }
}
