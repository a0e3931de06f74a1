//! `paramix sweep`: domain-randomisation sweeps run, sharded, merged, reported and put on a
//! Slurm cluster ([`crate::sweep`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};

use crate::app::cli::{
    check_input_dir, check_output_dir, one_backend, print_summary, progress, BackendArg,
};
use crate::sweep::{self, slurm, Shard, Sweep};

/// Domain-randomisation sweeps: a controller or policy over a grid, sample or table of
/// parameters, sharded across processes or a Slurm job array (see docs/sweeps.md).
#[derive(Args)]
pub struct SweepArgs {
    #[command(subcommand)]
    which: SweepCmd,
}

#[derive(Subcommand)]
enum SweepCmd {
    /// Evaluate a sweep file's points (or shard k of K of them) into DIR; rerun to resume.
    Run {
        /// The sweep file (TOML).
        sweep: PathBuf,
        /// Output directory (one sweep per directory).
        #[arg(long)]
        out: PathBuf,
        /// Shard k of K (0-based), e.g. 2/8; default: the whole sweep.
        #[arg(long, conflicts_with = "shards")]
        shard: Option<String>,
        /// K shards, this process's k read from SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX.
        #[arg(long)]
        shards: Option<usize>,
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: BackendArg,
        /// One JSON summary line on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Check that DIR holds every shard of its sweep, unmodified, and write DIR/results.csv.
    Merge {
        dir: PathBuf,
        /// Merge the shards of this K (default: the one K present).
        #[arg(long)]
        shards: Option<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Summary table (DIR/report.md) and figures (DIR/figures/, PNG and SVG) of a merged sweep.
    Report {
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Write (and with --submit submit) a Slurm job array of K shards and a merge job.
    Slurm {
        sweep: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Array tasks (shards).
        #[arg(long)]
        shards: usize,
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per task, HH:MM:SS.
        #[arg(long)]
        time: Option<String>,
        /// Submit with sbatch (array, then the merge job with --dependency=afterok).
        #[arg(long)]
        submit: bool,
        /// Where the tasks run.
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: BackendArg,
        #[arg(long)]
        json: bool,
    },
}

impl SweepArgs {
    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        let one = |arg: BackendArg| one_backend(arg, adapter, "a sweep");
        match self.which {
            SweepCmd::Run {
                sweep: file,
                out,
                shard,
                shards,
                backend,
                json,
            } => {
                check_output_dir(&out)?;
                let sweep = Sweep::load(&file)?;
                let shard = match (shard, shards) {
                    (Some(s), _) => s.parse::<Shard>()?,
                    (None, Some(k)) => Shard::from_task(k, |v| std::env::var(v).ok())?,
                    (None, None) => Shard::ALL,
                };
                let b = one(backend)?;
                let total = sweep.plan.shard_points(shard).len() as u64;
                let bar = progress(total, "points");
                let s = sweep::run(&sweep, &out, shard, &b, &mut |done, _| {
                    bar.set_position(done as u64)
                })?;
                bar.finish_and_clear();
                let text = format!(
                    "sweep {} shard {}/{}: points {}..{} ({} chunks, {} cached), {} env steps in \
                     {:.2} s ({:.0} env-steps/s, {:.1} points/s) on {}; {}",
                    s.sweep,
                    s.shard,
                    s.shards,
                    s.points[0],
                    s.points[1],
                    s.chunks,
                    s.chunks_cached,
                    s.env_steps,
                    s.seconds,
                    s.env_steps_per_s,
                    s.points_per_s,
                    s.adapter,
                    match &s.results {
                        Some(r) => format!("results in {}", r.display()),
                        None => format!("shard files {}", s.files[0].display()),
                    }
                );
                print_summary(json, &s, text)?;
            }
            SweepCmd::Merge { dir, shards, json } => {
                check_input_dir(&dir)?;
                let m = sweep::merge(&dir, shards)?;
                let text = format!(
                    "sweep {}: {} points from {} shards in {}",
                    m.sweep,
                    m.points,
                    m.shards,
                    m.results.display()
                );
                print_summary(json, &m, text)?;
            }
            SweepCmd::Report { dir, json } => {
                check_input_dir(&dir)?;
                let r = sweep::report(&dir)?;
                let mut text = format!("sweep {}: {} points\n", r.sweep, r.points);
                for m in &r.metrics {
                    let f = |v: Option<f64>| v.map(|x| format!("{x:.4}")).unwrap_or("–".into());
                    text += &format!(
                        "  {:<22} min {:>10}  mean {:>10}  max {:>10}\n",
                        m.metric,
                        f(m.min),
                        f(m.mean),
                        f(m.max)
                    );
                }
                text += &format!("report: {}", r.report.display());
                for p in &r.figures {
                    text += &format!("\n{}", p.display());
                }
                print_summary(json, &r, text)?;
            }
            SweepCmd::Slurm {
                sweep: file,
                out,
                shards,
                partition,
                time,
                submit,
                backend,
                json,
            } => {
                check_output_dir(&out)?;
                let sweep = Sweep::load(&file)?;
                if backend == BackendArg::All {
                    anyhow::bail!("a sweep runs on one backend: wgpu or cpu");
                }
                let mut args = vec![
                    "--backend".to_string(),
                    if backend == BackendArg::Cpu {
                        "cpu"
                    } else {
                        "wgpu"
                    }
                    .to_string(),
                ];
                if adapter != "auto" {
                    args.extend(["--adapter".to_string(), adapter.to_string()]);
                }
                let opts = slurm::SlurmOptions {
                    shards,
                    partition,
                    time,
                    paramix: std::env::current_exe().context("the paramix binary's path")?,
                    args,
                };
                let mut job = slurm::write_scripts(&sweep, &out, &opts)?;
                if submit {
                    slurm::submit(&mut job)?;
                }
                let text = match (&job.array_job, &job.merge_job) {
                    (Some(a), Some(m)) => format!(
                        "submitted array job {a} ({shards} tasks) and merge job {m} (afterok:{a}); \
                         results in {}",
                        out.join("results.csv").display()
                    ),
                    _ => format!(
                        "wrote {} and {}; submit with\n  id=$(sbatch --parsable {})\n  sbatch \
                         --dependency=afterok:$id {}",
                        job.array_script.display(),
                        job.merge_script.display(),
                        job.array_script.display(),
                        job.merge_script.display()
                    ),
                };
                print_summary(json, &job, text)?;
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}
