//! `paramix experiment`: one of the studies end to end (results, figures, report), or only
//! its figures and report regenerated from the results a run saved.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Subcommand};

use crate::app::cli::{check_study_dir, one_backend, progress, stages, BackendArg};

/// Run one of the study's experiments end to end (results, figures, report).
#[derive(Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    which: Experiment,
}

#[derive(Subcommand)]
enum Experiment {
    /// The fault-tolerant octorotor study: nominal vs learned gains over faults and noise.
    Ftc {
        /// Fewer sweep points, episodes and training steps (≤ 10 min on 2 cores).
        #[arg(long)]
        quick: bool,
        /// Output directory.
        #[arg(long, default_value = "runs/ftc")]
        out: PathBuf,
        /// Only regenerate the figures and the report from results saved in --out.
        #[arg(long)]
        report_only: bool,
        /// Where the envs run.
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: BackendArg,
    },
    /// Policy blending vs domain randomization on the assist env (build with `learn`).
    Blend {
        /// Smaller training budgets (≤ 10 min on 2 cores).
        #[arg(long)]
        quick: bool,
        /// Output directory.
        #[arg(long, default_value = "runs/blend")]
        out: PathBuf,
        /// Only regenerate the figures and the report from results saved in --out.
        #[arg(long)]
        report_only: bool,
        /// Train each sub-policy at one fixed impairment value instead of its preset's
        /// distribution.
        #[arg(long)]
        sub_fixed: bool,
        /// Evaluation episodes per condition, method and training seed (default 100).
        #[arg(long)]
        episodes: Option<usize>,
        /// Mixers over each bank, comma-separated: linear, convex, gated, product (default all).
        #[arg(long)]
        mixer: Option<String>,
        /// Training seeds of every method (default 3 with --quick, 5 without).
        #[arg(long)]
        seeds: Option<usize>,
        /// What the mixers and their baselines train on: general, mixture, or both
        /// comma-separated (default general with --quick, both without).
        #[arg(long)]
        mixer_train: Option<String>,
        /// Settings to run: co_optimisation, robot_only, or both comma-separated (default
        /// co_optimisation with --quick, both without).
        #[arg(long)]
        setting: Option<String>,
        /// Where the evaluated envs run (training runs on the CPU twin).
        #[arg(long, value_enum, default_value = "cpu")]
        backend: BackendArg,
    },
}

impl ExperimentArgs {
    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        match self.which {
            Experiment::Ftc {
                quick,
                out,
                report_only,
                backend,
            } => {
                check_study_dir(&out, report_only)?;
                ftc(adapter, quick, &out, report_only, backend)?;
            }
            Experiment::Blend {
                quick,
                out,
                report_only,
                sub_fixed,
                episodes,
                mixer,
                seeds,
                mixer_train,
                setting,
                backend,
            } => {
                check_study_dir(&out, report_only)?;
                let args = crate::experiments::BlendArgs {
                    quick,
                    sub_fixed,
                    episodes,
                    mixer,
                    seeds,
                    mixer_train,
                    setting,
                };
                blend(adapter, &out, report_only, args, backend)?;
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// `paramix experiment ftc`.
fn ftc(
    adapter: &str,
    quick: bool,
    out: &Path,
    report_only: bool,
    backend: BackendArg,
) -> Result<()> {
    use crate::experiments::{self, ftc_report};
    let results = if report_only {
        experiments::regenerate_report(out)?
    } else {
        let b = one_backend(backend, adapter, "the study")?;
        let opts = experiments::FtcOptions::new(quick);
        let bar = progress(1, "ftc");
        let results = experiments::run_ftc(&b, &opts, out, &stages(&bar))?;
        bar.finish_and_clear();
        results
    };
    for line in ftc_report::findings(&results) {
        println!("- {line}");
    }
    eprintln!(
        "results: {0}/summary.json, report: {0}/report.md, figures: {0}/figures/",
        out.display()
    );
    Ok(())
}

/// `paramix experiment blend`: the study trains PPO policies, so it needs the learner.
#[cfg_attr(not(feature = "learn"), allow(unused_variables))]
fn blend(
    adapter: &str,
    out: &Path,
    report_only: bool,
    args: crate::experiments::BlendArgs,
    backend: BackendArg,
) -> Result<()> {
    #[cfg(not(feature = "learn"))]
    anyhow::bail!(
        "the blending study trains PPO policies: build with `--features learn` (or `learn-wgpu`)"
    );
    #[cfg(feature = "learn")]
    {
        use crate::experiments::{blend, blend_report};
        if report_only && args.any() {
            anyhow::bail!(
                "--quick, --sub-fixed, --episodes, --mixer, --seeds, --mixer-train and --setting choose what a run trains and evaluates; --report-only only redraws the saved results"
            );
        }
        let results = if report_only {
            blend::regenerate_report(out)?
        } else {
            // Checked before anything is trained.
            let opts = blend::BlendOptions::from_args(&args)?;
            let b = one_backend(backend, adapter, "the study")?;
            let bar = progress(1, "blend");
            let results = blend::run_blend(&b, &opts, out, &stages(&bar))?;
            bar.finish_and_clear();
            results
        };
        for line in blend_report::findings(&results) {
            println!("- {line}");
        }
        eprintln!(
            "results: {0}/summary.json, per episode: {0}/episodes.csv, report: {0}/report.md, figures: {0}/figures/",
            out.display()
        );
        Ok(())
    }
}
