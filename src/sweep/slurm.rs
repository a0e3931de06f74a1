//! `paramix sweep slurm`: a Slurm job array whose task i runs shard i of K
//! (`SLURM_ARRAY_TASK_ID`), and a merge job that runs once every task has succeeded
//! (`--dependency=afterok`); written to `DIR/slurm/` and, with `submit`, handed to
//! `sbatch`. The same shards run as a Kubernetes Indexed Job (`JOB_COMPLETION_INDEX`, see
//! `examples/sweeps/k8s-indexed-job.yaml`).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::report::write_atomic;
use crate::sweep::run::prepare_dir;
use crate::sweep::Sweep;

/// How the jobs are asked for.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// K: array tasks (shards).
    pub shards: usize,
    pub partition: Option<String>,
    /// Time limit per task, `[D-]HH:MM:SS`.
    pub time: Option<String>,
    /// The paramix binary the tasks run (an absolute path on a shared file system).
    pub paramix: PathBuf,
    /// Global options passed on to every task (e.g. `--adapter software`, `--backend cpu`).
    pub args: Vec<String>,
}

/// The scripts written, and the job ids once submitted.
#[derive(Clone, Debug, Serialize)]
pub struct SlurmJob {
    pub array_script: PathBuf,
    pub merge_script: PathBuf,
    pub shards: usize,
    pub array_job: Option<String>,
    pub merge_job: Option<String>,
}

fn bad(field: &str, msg: String) -> Error {
    Error::config(field, msg)
}

/// Checks `[D-]HH:MM:SS`.
pub fn check_time(t: &str) -> Result<()> {
    let err = || {
        bad(
            "--time",
            format!("`{t}` is not HH:MM:SS (or D-HH:MM:SS), e.g. 01:30:00"),
        )
    };
    let (days, hms) = match t.split_once('-') {
        Some((d, rest)) => (d.parse::<u32>().map_err(|_| err())?, rest),
        None => (0, t),
    };
    let parts: Vec<&str> = hms.split(':').collect();
    if parts.len() != 3 || parts.iter().any(|p| p.is_empty() || p.len() > 3) {
        return Err(err());
    }
    let n: Vec<u32> = parts
        .iter()
        .map(|p| p.parse::<u32>().map_err(|_| err()))
        .collect::<Result<_>>()?;
    if n[1] >= 60 || n[2] >= 60 || (days == 0 && n.iter().all(|x| *x == 0)) {
        return Err(err());
    }
    Ok(())
}

/// A word for the shell: single-quoted (a `'` inside closes, escapes and reopens).
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn absolute(p: &Path) -> Result<PathBuf> {
    std::path::absolute(p).map_err(|e| Error::io(p.display(), e))
}

/// Writes the array and merge scripts for `sweep` into `dir/slurm/` (after setting `dir` up
/// for the sweep, so that a directory of another sweep is refused now, not in the tasks).
pub fn write_scripts(sweep: &Sweep, dir: &Path, opts: &SlurmOptions) -> Result<SlurmJob> {
    if opts.shards == 0 {
        return Err(bad("--shards", "K must be ≥ 1".into()));
    }
    if let Some(p) = &opts.partition {
        if p.is_empty()
            || !p
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.,".contains(c))
        {
            return Err(bad(
                "--partition",
                format!("`{p}` is not a partition name (letters, digits, `_-.,`)"),
            ));
        }
    }
    if let Some(t) = &opts.time {
        check_time(t)?;
    }
    prepare_dir(sweep, dir)?;
    let (dir, source, bin) = (
        absolute(dir)?,
        absolute(&sweep.source)?,
        absolute(&opts.paramix)?,
    );
    let logs = dir.join("slurm");
    let q = |p: &Path| quote(&p.display().to_string());
    let args: String = opts.args.iter().map(|a| format!(" {}", quote(a))).collect();
    let mut head = String::new();
    if let Some(p) = &opts.partition {
        head += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(t) = &opts.time {
        head += &format!("#SBATCH --time={t}\n");
    }
    let k = opts.shards;
    let array = format!(
        "#!/bin/bash\n\
         # paramix sweep `{name}` (hash {hash}): array task i runs shard i of {k}\n\
         # (paramix reads i from SLURM_ARRAY_TASK_ID). Submitted by `paramix sweep slurm --submit`,\n\
         # or by hand: sbatch --parsable THIS, then the merge script with --dependency=afterok:ID.\n\
         #SBATCH --job-name=paramix-{name}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --output={logs}/shard-%a-of-{k}.out\n\
         {head}\
         set -euo pipefail\n\
         exec {bin} sweep run {source} --out {dir} --shards {k}{args}\n",
        name = sweep.name,
        hash = sweep.hash,
        last = k - 1,
        logs = logs.display(),
        bin = q(&bin),
        source = q(&source),
        dir = q(&dir),
    );
    let merge = format!(
        "#!/bin/bash\n\
         # paramix sweep `{name}`: merges the {k} shards once every array task succeeded, then\n\
         # writes the report.\n\
         #SBATCH --job-name=paramix-{name}-merge\n\
         #SBATCH --output={logs}/merge.out\n\
         {head}\
         set -euo pipefail\n\
         {bin} sweep merge {dir} --shards {k}\n\
         exec {bin} sweep report {dir}\n",
        name = sweep.name,
        logs = logs.display(),
        bin = q(&bin),
        dir = q(&dir),
    );
    let array_script = logs.join("array.sbatch");
    let merge_script = logs.join("merge.sbatch");
    write_atomic(&array_script, array.as_bytes())?;
    write_atomic(&merge_script, merge.as_bytes())?;
    Ok(SlurmJob {
        array_script,
        merge_script,
        shards: k,
        array_job: None,
        merge_job: None,
    })
}

/// `sbatch --parsable ARGS SCRIPT`: the job id.
fn sbatch(args: &[String], script: &Path) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .map_err(|e| Error::Sweep {
            dir: script.display().to_string(),
            msg: format!("cannot run sbatch ({e}); is Slurm installed and on PATH?"),
        })?;
    if !out.status.success() {
        return Err(Error::Sweep {
            dir: script.display().to_string(),
            msg: format!(
                "sbatch failed ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        });
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `--parsable` prints `ID` or `ID;CLUSTER`.
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(Error::Sweep {
            dir: script.display().to_string(),
            msg: format!("sbatch printed `{}`, not a job id", text.trim()),
        });
    }
    Ok(id)
}

/// Submits the array, then the merge job depending on it (`--dependency=afterok:ID`).
pub fn submit(job: &mut SlurmJob) -> Result<()> {
    let array = sbatch(&[], &job.array_script)?;
    let merge = sbatch(
        &[format!("--dependency=afterok:{array}")],
        &job.merge_script,
    )?;
    job.array_job = Some(array);
    job.merge_job = Some(merge);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_and_quotes() {
        for ok in ["01:30:00", "0:05:00", "2-00:00:00", "100:00:00"] {
            check_time(ok).unwrap();
        }
        for bad in [
            "1:30",
            "00:60:00",
            "00:00:00",
            "x",
            "1-2-03:00:00",
            "01:30:00\n#SBATCH",
        ] {
            let e = check_time(bad).unwrap_err().to_string();
            assert!(e.contains("--time"), "{e}");
        }
        assert_eq!(quote("a b"), "'a b'");
        assert_eq!(quote("it's"), r"'it'\''s'");
    }
}
