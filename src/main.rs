//! The paramix CLI: parse → validate → call the library → exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use paramix::app::{accuracy, bench, fly, fly_assist, identify, progress};
use paramix::engine::Backend;
use paramix::envs::octorotor::{Allocation, OctoConfig};
use paramix::envs::EnvName;
use paramix::gpu::context::{describe_adapters, ADAPTER_ENV};
use paramix::sysid::assist::model::AssistNoise;
use paramix::sysid::assist::pf::AssistPfConfig;
use paramix::sysid::octorotor::model::SensorNoise;
use paramix::sysid::octorotor::pf::PfConfig;
use paramix::sysid::octorotor::ukf::UkfConfig;
use paramix::sysid::Method;
use paramix::{AdapterChoice, GpuContext};

#[derive(Parser)]
#[command(
    name = "paramix",
    version,
    about = "Batched robot-control envs with randomised physics on wgpu"
)]
struct Cli {
    /// Adapter: auto (discrete GPU > integrated > software), gpu, software, or a name substring.
    #[arg(long, global = true, env = ADAPTER_ENV, default_value = "auto")]
    adapter: String,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BackendArg {
    Wgpu,
    Cpu,
    All,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AllocArg {
    Paired,
    Pinv,
}

#[derive(Subcommand)]
enum Cmd {
    /// List the adapters wgpu finds, the one chosen and its limits.
    Info {
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Print an env's observation, action and system-parameter tables.
    Spec {
        #[arg(long, default_value = "octorotor")]
        env: String,
        /// The spec as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Env-steps/s of the wgpu runner and the CPU twin (one JSON line per backend).
    // Negative numbers are values (refused by the option's own check), not flags.
    #[command(allow_negative_numbers = true)]
    Bench {
        #[arg(long, default_value = "octorotor")]
        env: String,
        /// Number of parallel envs.
        #[arg(long, default_value_t = 16384)]
        envs: usize,
        /// Env steps per env in total.
        #[arg(long, default_value_t = 1000)]
        steps: u64,
        /// Env steps per dispatch (K).
        #[arg(long, default_value_t = 100)]
        steps_per_dispatch: u32,
        #[arg(long, value_enum, default_value = "all")]
        backend: BackendArg,
        /// Octorotor rigid-body sub-steps per 10 ms control period.
        #[arg(long, default_value_t = OctoConfig::default().substeps)]
        substeps: u32,
        /// Record the env's measurement signals at every step (prices the sensors).
        #[arg(long)]
        measure: bool,
        /// Identify beside the env: none, or ukf-fused (octorotor and assist: the UKF fused
        /// into the step kernel on wgpu, its twin on recorded rows on the CPU).
        #[arg(long, default_value = "none")]
        filter: String,
        /// Octorotor motor steps per rigid-body sub-step.
        #[arg(long, default_value_t = OctoConfig::default().motor_substeps)]
        motor_substeps: u32,
        /// JSON lines only (no table).
        #[arg(long)]
        json: bool,
    },
    /// Accuracy of the production integrator against a fine-step f64 reference, per sub-step count.
    Accuracy {
        /// Sub-step counts to measure, comma-separated.
        #[arg(long, default_value = "1,2,3,4")]
        substeps: String,
        /// Fine reference step, s.
        #[arg(long, default_value_t = 1e-4)]
        fine_step: f64,
        /// Backward-Euler motor steps per body sub-step.
        #[arg(long, default_value_t = 1)]
        motor_substeps: u32,
        /// The production integrator: the CPU twin, or the WGSL kernel flying each flight
        /// as one env.
        #[arg(long, value_enum, default_value = "cpu")]
        backend: BackendArg,
        /// One JSON line per (flight, sub-steps).
        #[arg(long)]
        json: bool,
    },
    /// Run one of the study's experiments end to end (results, figures, report).
    Experiment {
        #[command(subcommand)]
        which: Experiment,
    },
    /// Domain-randomisation sweeps: a controller or policy over a grid, sample or table of
    /// parameters, sharded across processes or a Slurm job array (see docs/sweeps.md).
    Sweep {
        #[command(subcommand)]
        which: SweepCmd,
    },
    /// Fly octorotor envs with fixed gains for one episode and write the trajectory and a
    /// summary; or (--env assist) run the scripted scratching controller and report scratches.
    // Negative numbers are values (refused by the option's own check), not flags.
    #[command(allow_negative_numbers = true)]
    Fly {
        #[arg(long, default_value = "octorotor")]
        env: String,
        /// Fault as MOTOR:MULT[@T] (motor 1..8 at MULT × R0, from t = T s; default 0) or
        /// MOTOR:LO..HI[@T] (envs spread over LO..HI), repeatable.
        #[arg(long = "fault")]
        faults: Vec<String>,
        /// Octorotor: position-loop gains KPX,KDX,KPY,KDY (each in [0.1, 1]; default
        /// 0.5,0.1,0.5,0.1). A value starting with `-` is read as gains, not as a flag.
        #[arg(long, allow_hyphen_values = true)]
        gains: Option<String>,
        /// Flight length, s.
        #[arg(long, default_value_t = 20.0)]
        seconds: f32,
        /// Number of envs flown (parameters may differ per env through --params); default 1
        /// for the octorotor, 1000 for assist.
        #[arg(long)]
        envs: Option<usize>,
        /// Assist: impairment preset ξ is drawn from (none, weakness, limits, tremor, general;
        /// default none).
        #[arg(long)]
        impairment: Option<String>,
        /// Parameter distributions (TOML or JSON), applied before --fault.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Octorotor allocation: the study's paired inverse (default) or the pseudo-inverse.
        #[arg(long, value_enum)]
        allocation: Option<AllocArg>,
        /// Octorotor physics sub-steps per 10 ms control period (default 2).
        #[arg(long)]
        substeps: Option<u32>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Octorotor: trajectory CSV (t, x, y, z, φ, θ, ψ, rotor speeds per env).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Where to run.
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: BackendArg,
        /// One JSON summary line per env on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Identify the system parameters online from the recorded sensor signals (octorotor:
    /// R1..R8 from rotor speeds and applied voltages) with one or more methods, under faults
    /// that may appear mid-flight; prints one JSON line per method with --json.
    Identify {
        #[arg(long, default_value = "octorotor")]
        env: String,
        /// Methods, comma-separated: oracle, noisy, ukf, pf, spm (a build with
        /// --features learn; trained first on envs of its own).
        #[arg(long, default_value = "ukf")]
        method: String,
        #[arg(long, default_value_t = 1024)]
        envs: usize,
        /// Fault as MOTOR:MULT[@T] or MOTOR:LO..HI[@T] (envs spread over LO..HI), e.g.
        /// 3:8@2 (motor 3 at 8 × R0 from t = 2 s); repeatable.
        #[arg(long = "fault")]
        faults: Vec<String>,
        /// Assist impairment preset ξ is drawn from (default general).
        #[arg(long)]
        impairment: Option<String>,
        /// Assist: human joint-angle sensor noise σ, rad (default 0.5° = 0.0087).
        #[arg(long)]
        sigma_q: Option<f32>,
        /// Assist: human joint-velocity sensor noise σ, rad/s (default 0.05).
        #[arg(long)]
        sigma_qdot: Option<f32>,
        /// Assist: probability per step that the random human excitation reverses a joint
        /// (default 0.1).
        #[arg(long)]
        excitation_flip: Option<f32>,
        /// Assist: magnitude of the random human excitation, action units in [0, 1]
        /// (default 1: 0.05 rad of target per step).
        #[arg(long)]
        excitation_amp: Option<f32>,
        /// SPM: Adam steps of its training (default 2000 minibatches of 256).
        #[arg(long)]
        spm_steps: Option<usize>,
        /// SPM: envs whose episodes make its training windows (default 1000).
        #[arg(long)]
        spm_train_envs: Option<usize>,
        /// Envs whose estimates go to estimates.csv (the first ones).
        #[arg(long, default_value_t = 16)]
        record_envs: usize,
        /// Flight length, s.
        #[arg(long, default_value_t = 5.0)]
        seconds: f32,
        /// Octorotor: rotor-speed sensor noise σ, rad/s (default 2).
        #[arg(long)]
        sigma_w: Option<f32>,
        /// Octorotor: voltage sensor noise σ, V (default 0).
        #[arg(long)]
        sigma_v: Option<f32>,
        /// Current sensor noise σ, A (with --use-current; default 0.05).
        #[arg(long)]
        sigma_i: Option<f32>,
        /// The UKF also uses the current sensor.
        #[arg(long)]
        use_current: bool,
        /// σ of the noisy oracle, × R0 (method noisy; default 0.5).
        #[arg(long)]
        oracle_sigma: Option<f32>,
        /// Particles per env and rotor, assist: per env (method pf; default 128).
        #[arg(long)]
        particles: Option<u32>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Directory for summary.json, estimates.csv, measurements_env0.csv, convergence.png/svg.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: BackendArg,
        #[arg(long)]
        json: bool,
    },
    /// Train a PPO policy on an env (writes config.json, metrics.csv, checkpoint.bin).
    #[cfg(feature = "learn")]
    // Negative numbers are values (refused by the option's own check), not flags.
    #[command(allow_negative_numbers = true)]
    Train {
        /// Env to train on (its tuned preset is the starting configuration).
        #[arg(long, default_value = "pendulum")]
        env: String,
        /// Parallel envs N (overrides the preset and --config).
        #[arg(long)]
        envs: Option<usize>,
        /// Total env steps (overrides the preset and --config).
        #[arg(long)]
        steps: Option<u64>,
        /// TOML file of PpoConfig keys applied over the preset.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run directory (default runs/ENV).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue the run in this directory from its last checkpoint.
        #[arg(long, conflicts_with_all = ["env", "envs", "steps", "config", "out", "seed"])]
        resume: Option<PathBuf>,
        /// Seed (overrides the preset and --config).
        #[arg(long)]
        seed: Option<u64>,
        /// One JSON summary line on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate a trained policy deterministically; writes eval_episodes.csv and eval_summary.json.
    #[cfg(feature = "learn")]
    // Negative numbers are values (refused by the option's own check), not flags.
    #[command(allow_negative_numbers = true)]
    Eval {
        /// Run directory (or checkpoint file) of the policy.
        #[arg(long)]
        policy: PathBuf,
        /// Episodes (one per env, batched).
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Seed of the evaluation envs (recorded in the results).
        #[arg(long, default_value_t = 1_000_003)]
        seed: u64,
        /// Evaluate on this env config (TOML or JSON, same env) instead of the one the
        /// policy was trained on.
        #[arg(long)]
        env_config: Option<PathBuf>,
        /// One JSON summary line on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Draw a run's learning curve to DIR/learning_curve.png and .svg.
    #[cfg(feature = "learn")]
    Plot {
        /// Run directory.
        dir: PathBuf,
    },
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

/// A private runtime directory made for this process (removed on drop).
struct RuntimeDir(Option<PathBuf>);

impl RuntimeDir {
    /// Points XDG_RUNTIME_DIR at a fresh private directory when it is unset or unusable, so
    /// the Vulkan loader does not print its warning into user-facing output. The directory is
    /// created 0700 with an unpredictable name (`create` fails on an existing path, so no
    /// planted directory or link is followed) and removed when the process ends normally.
    fn quiet_vulkan() -> Self {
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

fn context(adapter: &str) -> Result<std::sync::Arc<GpuContext>> {
    let choice: AdapterChoice = adapter.parse()?;
    let ctx = GpuContext::new(&choice)?;
    eprintln!("adapter: {}", ctx.summary);
    Ok(ctx)
}

fn backends(arg: BackendArg, adapter: &str) -> Result<Vec<Backend>> {
    Ok(match arg {
        BackendArg::Wgpu => vec![Backend::Wgpu(context(adapter)?)],
        BackendArg::Cpu => vec![Backend::Cpu],
        BackendArg::All => vec![Backend::Wgpu(context(adapter)?), Backend::Cpu],
    })
}

/// The default run directory of `train --env ENV`.
#[cfg(feature = "learn")]
fn default_run_dir(env: &str) -> PathBuf {
    PathBuf::from("runs").join(env)
}

/// Checks every output location a command will write before it starts working (a directory
/// yet to be created is checked at its nearest existing ancestor; one that must already hold
/// inputs is checked only where it exists, its absence being reported by the load).
fn check_outputs(cmd: &Cmd) -> Result<()> {
    use paramix::report::{check_output_dir, check_output_file};
    let existing = |d: &std::path::Path| -> Result<()> {
        if d.is_dir() {
            check_output_dir(d)?;
        }
        Ok(())
    };
    match cmd {
        Cmd::Fly { out: Some(f), .. } => check_output_file(f)?,
        Cmd::Identify { out: Some(d), .. } => check_output_dir(d)?,
        Cmd::Experiment {
            which:
                Experiment::Ftc {
                    out, report_only, ..
                }
                | Experiment::Blend {
                    out, report_only, ..
                },
        } => {
            if *report_only {
                existing(out)?
            } else {
                check_output_dir(out)?
            }
        }
        Cmd::Sweep {
            which: SweepCmd::Run { out, .. } | SweepCmd::Slurm { out, .. },
        } => check_output_dir(out)?,
        Cmd::Sweep {
            which: SweepCmd::Merge { dir, .. } | SweepCmd::Report { dir, .. },
        } => existing(dir)?,
        #[cfg(feature = "learn")]
        Cmd::Train {
            env, out, resume, ..
        } => match (resume, out) {
            (Some(d), _) => existing(d)?,
            (None, Some(d)) => check_output_dir(d)?,
            (None, None) => check_output_dir(&default_run_dir(env))?,
        },
        #[cfg(feature = "learn")]
        Cmd::Eval { policy, .. } => existing(if policy.is_dir() {
            policy
        } else {
            policy.parent().unwrap_or(std::path::Path::new("."))
        })?,
        #[cfg(feature = "learn")]
        Cmd::Plot { dir } => existing(dir)?,
        _ => {}
    }
    Ok(())
}

fn run(cli: Cli) -> Result<ExitCode> {
    check_outputs(&cli.cmd)?;
    match cli.cmd {
        Cmd::Info { json } => {
            let all = describe_adapters();
            let chosen = GpuContext::new(&cli.adapter.parse()?);
            if json {
                let found: Vec<_> = all.iter().map(|(s, _)| s).collect();
                let chosen_v = match &chosen {
                    Ok(c) => serde_json::json!({
                        "adapter": c.summary,
                        "max_storage_buffer_binding_size": c.limits().max_storage_buffer_binding_size,
                        "max_buffer_size": c.limits().max_buffer_size,
                        "max_compute_workgroups_per_dimension": c.limits().max_compute_workgroups_per_dimension,
                        "memory_budget_mib": c.memory_budget >> 20,
                    }),
                    Err(e) => serde_json::json!({ "error": e.to_string() }),
                };
                println!(
                    "{}",
                    serde_json::json!({ "found": found, "chosen": chosen_v })
                );
            } else {
                println!("adapters found: {}", all.len());
                for (s, _) in &all {
                    println!("  - {s} [{}]", s.driver);
                }
                match &chosen {
                    Ok(c) => {
                        let l = c.limits();
                        println!("chosen ({}): {}", cli.adapter, c.summary);
                        println!(
                            "  max storage binding: {} MiB",
                            l.max_storage_buffer_binding_size >> 20
                        );
                        println!("  max buffer:          {} MiB", l.max_buffer_size >> 20);
                        println!(
                            "  max workgroups/dim:  {}",
                            l.max_compute_workgroups_per_dimension
                        );
                        println!("  memory budget:       {} MiB", c.memory_budget >> 20);
                    }
                    Err(e) => println!("chosen ({}): none — {e}", cli.adapter),
                }
            }
            Ok(if chosen.is_ok() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Cmd::Bench {
            env,
            envs,
            steps,
            steps_per_dispatch,
            backend,
            substeps,
            motor_substeps,
            measure,
            filter,
            json,
        } => {
            let spec = bench::BenchSpec {
                filter: filter.parse()?,
                env: env.parse::<EnvName>()?,
                motor_substeps,
                envs,
                steps,
                steps_per_dispatch,
                substeps,
                measure,
            };
            for b in backends(backend, &cli.adapter)? {
                let bar = progress(steps, &b.name());
                let r = bench::run(&spec, &b, &|k| bar.inc(k))?;
                bar.finish_and_clear();
                if json {
                    println!("{}", serde_json::to_string(&r)?);
                } else {
                    println!(
                        "{:>10} {:<28} N={:<8} K={:<4} {:>8.2} M env-steps/s",
                        r.backend,
                        r.adapter,
                        r.envs,
                        r.steps_per_dispatch,
                        r.env_steps_per_s / 1e6
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(feature = "learn")]
        cmd @ (Cmd::Train { .. } | Cmd::Eval { .. } | Cmd::Plot { .. }) => {
            run_learn(cmd, &cli.adapter)
        }
        Cmd::Spec { env, json } => {
            let spec = paramix::app::spec_of(env.parse()?)?;
            if json {
                println!("{}", serde_json::to_string(&spec)?);
            } else {
                print!("{}", paramix::app::spec_markdown(&spec));
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Accuracy {
            substeps,
            fine_step,
            motor_substeps,
            backend,
            json,
        } => {
            let backend = one_backend(backend, &cli.adapter, "accuracy")?;
            let subs: Vec<u32> = substeps
                .split(',')
                .map(|s| s.trim().parse::<u32>())
                .collect::<std::result::Result<_, _>>()
                .context("--substeps takes comma-separated whole numbers")?;
            if !(fine_step > 0.0 && fine_step <= 1e-3) {
                anyhow::bail!("--fine-step {fine_step} must be in (0, 1e-3] s");
            }
            let flights = accuracy::reference_flights();
            let bar = progress(flights.len() as u64, "flights");
            let mut worst = vec![0.0f64; subs.len()];
            for f in &flights {
                let fine = accuracy::fine_positions(f, fine_step);
                for (j, &k) in subs.iter().enumerate() {
                    let row = accuracy::deviation_on(f, k, motor_substeps, &fine, &backend)?;
                    worst[j] = worst[j].max(row.max_deviation_m);
                    if json {
                        println!("{}", serde_json::to_string(&row)?);
                    } else {
                        println!(
                            "{:<30} substeps {k}: max {:.2} cm, final {:.2} cm",
                            row.flight,
                            row.max_deviation_m * 100.0,
                            row.final_deviation_m * 100.0
                        );
                    }
                }
                bar.inc(1);
            }
            bar.finish_and_clear();
            if !json {
                for (k, w) in subs.iter().zip(worst) {
                    println!(
                        "substeps {k}: worst max deviation over {} flights {:.2} cm",
                        flights.len(),
                        w * 100.0
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep { which } => run_sweep(which, &cli.adapter),
        Cmd::Experiment {
            which:
                Experiment::Ftc {
                    quick,
                    out,
                    report_only,
                    backend,
                },
        } => {
            use paramix::experiments::{self, ftc_report};
            if !report_only {
                let b = one_backend(backend, &cli.adapter, "the study")?;
                let opts = experiments::FtcOptions::new(quick);
                let bar = progress(1, "ftc");
                experiments::run_ftc(&b, &opts, &out, &stages(&bar))?;
                bar.finish_and_clear();
            }
            let (episodes, results) = experiments::load(&out)?;
            ftc_report::regenerate(&out, &episodes, &results)?;
            for line in ftc_report::findings(&results) {
                println!("- {line}");
            }
            eprintln!(
                "results: {0}/summary.json, report: {0}/report.md, figures: {0}/figures/",
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Experiment {
            which:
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
                },
        } => blend(
            &cli.adapter,
            quick,
            out,
            report_only,
            sub_fixed,
            episodes,
            (mixer, seeds, mixer_train, setting),
            backend,
        ),
        Cmd::Identify {
            env,
            method,
            envs,
            faults,
            impairment,
            sigma_q,
            sigma_qdot,
            excitation_flip,
            excitation_amp,
            spm_steps,
            spm_train_envs,
            record_envs,
            seconds,
            sigma_w,
            sigma_v,
            sigma_i,
            use_current,
            oracle_sigma,
            particles,
            seed,
            out,
            backend,
            json,
        } => {
            let env: EnvName = env.parse()?;
            // Options of the other env would be silently ignored: refuse them.
            let assist_only = [
                (impairment.is_some(), "--impairment"),
                (sigma_q.is_some(), "--sigma-q"),
                (sigma_qdot.is_some(), "--sigma-qdot"),
                (excitation_flip.is_some(), "--excitation-flip"),
                (excitation_amp.is_some(), "--excitation-amp"),
            ];
            let octo_only = [
                (!faults.is_empty(), "--fault"),
                (sigma_w.is_some(), "--sigma-w"),
                (sigma_v.is_some(), "--sigma-v"),
                (sigma_i.is_some(), "--sigma-i"),
                (use_current, "--use-current"),
            ];
            let (foreign, owner) = match env {
                EnvName::Assist => (&octo_only[..], "octorotor"),
                EnvName::Octorotor | EnvName::Pendulum | EnvName::Dummy => {
                    (&assist_only[..], "assist")
                }
            };
            if let Some((_, flag)) = foreign.iter().find(|(given, _)| *given) {
                anyhow::bail!("{flag} applies to --env {owner}, not to {}", env.as_str());
            }
            let methods: Vec<Method> = method
                .split(',')
                .map(|m| m.trim().parse())
                .collect::<paramix::Result<_>>()?;
            // An option for a method that is not run would be silently ignored: refuse it.
            for (given, needs, flag) in [
                (particles.is_some(), Method::Pf, "--particles"),
                (oracle_sigma.is_some(), Method::Noisy, "--oracle-sigma"),
                (use_current, Method::Ukf, "--use-current"),
                (spm_steps.is_some(), Method::Spm, "--spm-steps"),
                (spm_train_envs.is_some(), Method::Spm, "--spm-train-envs"),
            ] {
                if given && !methods.contains(&needs) {
                    anyhow::bail!(
                        "{flag} applies to --method {needs}, which is not among {method}"
                    );
                }
            }
            if sigma_i.is_some() && !use_current {
                anyhow::bail!(
                    "--sigma-i applies with --use-current (the filters read no current otherwise)"
                );
            }
            let spec = identify::IdentifySpec {
                env,
                methods,
                envs,
                faults: faults
                    .iter()
                    .map(|f| identify::parse_fault(f))
                    .collect::<paramix::Result<_>>()?,
                seconds,
                seed,
                noise: SensorNoise {
                    w: sigma_w.unwrap_or(2.0),
                    v: sigma_v.unwrap_or(0.0),
                    i: sigma_i.unwrap_or(0.05),
                },
                // Octorotor: × R0 (the study's 0.5); assist: in each parameter's unit.
                oracle_sigma: oracle_sigma.unwrap_or(if env == EnvName::Assist {
                    0.1
                } else {
                    0.5
                }),
                impairment: impairment.as_deref().unwrap_or("general").parse()?,
                assist_noise: AssistNoise {
                    q: sigma_q.unwrap_or(AssistNoise::default().q),
                    qdot: sigma_qdot.unwrap_or(AssistNoise::default().qdot),
                    ..AssistNoise::default()
                },
                excitation_flip: excitation_flip.unwrap_or(0.1),
                excitation_amp: excitation_amp.unwrap_or(1.0),
                #[cfg(feature = "learn")]
                spm: {
                    let d = paramix::sysid::spm::SpmConfig::default();
                    paramix::sysid::spm::SpmConfig {
                        steps: spm_steps.unwrap_or(d.steps),
                        train_envs: spm_train_envs.unwrap_or(d.train_envs),
                        ..d
                    }
                },
                record_envs,
                ukf: UkfConfig {
                    use_current,
                    ..UkfConfig::default()
                },
                pf: PfConfig {
                    particles: particles.unwrap_or(PfConfig::default().particles),
                    ..PfConfig::default()
                },
                assist_pf: AssistPfConfig {
                    particles: particles.unwrap_or(AssistPfConfig::default().particles),
                    ..AssistPfConfig::default()
                },
                ..identify::IdentifySpec::default()
            };
            spec.validate()?;
            let backend = match backend {
                BackendArg::Cpu => Backend::Cpu,
                BackendArg::Wgpu => Backend::Wgpu(context(&cli.adapter)?),
                BackendArg::All => anyhow::bail!("identify runs on one backend: wgpu or cpu"),
            };
            let result = identify::identify(&spec, &backend, out.is_some())?;
            if let Some(dir) = &out {
                result.write(dir, spec.record_envs)?;
                let figure = if env == EnvName::Assist {
                    "convergence_<param>.png"
                } else {
                    "convergence.png"
                };
                eprintln!(
                    "results: {0}/summary.json, {0}/estimates.csv, {0}/measurements_env0.csv, figures: {0}/{figure}",
                    dir.display()
                );
            }
            for r in &result.runs {
                let s = &r.summary;
                if json {
                    println!("{}", serde_json::to_string(s)?);
                } else {
                    println!(
                        "{} on {} envs, {} s ({}): {:.0} env-steps/s",
                        s.method, s.envs, s.seconds, s.adapter, s.updates_per_s
                    );
                    for (name, p) in &s.params {
                        println!(
                            "  {name}: rmse {:.4} ({:.2} % of |truth|), within {}: {:.1} % of envs, settled {}",
                            p.rmse,
                            100.0 * p.rel_rmse,
                            p.band,
                            100.0 * p.within_band,
                            p.settle_time
                                .map(|t| format!("at {t:.1} s"))
                                .unwrap_or_else(|| "never".into())
                        );
                    }
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Fly {
            env,
            faults,
            gains,
            seconds,
            envs,
            impairment,
            params,
            allocation,
            substeps,
            seed,
            out,
            backend,
            json,
        } => {
            let b = || -> Result<Backend> {
                Ok(match backend {
                    BackendArg::Cpu => Backend::Cpu,
                    BackendArg::Wgpu => Backend::Wgpu(context(&cli.adapter)?),
                    BackendArg::All => anyhow::bail!("fly runs on one backend: wgpu or cpu"),
                })
            };
            let env: EnvName = env.parse()?;
            // An option of the other env would be silently ignored: refuse it.
            let octo_only = [
                (!faults.is_empty(), "--fault"),
                (gains.is_some(), "--gains"),
                (allocation.is_some(), "--allocation"),
                (substeps.is_some(), "--substeps"),
                (out.is_some(), "--out (assist writes no trajectory)"),
            ];
            let foreign = match env {
                EnvName::Octorotor => [(impairment.is_some(), "--impairment")]
                    .into_iter()
                    .find(|(given, _)| *given)
                    .map(|(_, flag)| (flag, "assist")),
                EnvName::Assist => octo_only
                    .into_iter()
                    .find(|(given, _)| *given)
                    .map(|(_, flag)| (flag, "octorotor")),
                other => anyhow::bail!(
                    "fly flies the octorotor or assist, not {} (try `paramix train --env {0}`)",
                    other.as_str()
                ),
            };
            if let Some((flag, owner)) = foreign {
                anyhow::bail!("{flag} applies to --env {owner}, not to {}", env.as_str());
            }
            if env == EnvName::Assist {
                let impairment = impairment.as_deref().unwrap_or("none");
                let mut spec =
                    fly_assist::ScratchSpec::new(impairment.parse()?, envs.unwrap_or(1000));
                spec.seed = seed;
                let steps = (seconds / spec.config.dt).round();
                if !(steps >= 1.0 && steps <= u32::MAX as f32) {
                    anyhow::bail!(
                        "invalid --seconds: {seconds} s is not 1..={} steps of {} s",
                        u32::MAX,
                        spec.config.dt
                    );
                }
                spec.config.episode_steps = steps as u32;
                if let Some(p) = &params {
                    spec.config.params.load_file(p)?;
                }
                print_scratches(&fly_assist::fly_assist(&spec, &b()?)?, json)?;
                return Ok(ExitCode::SUCCESS);
            }
            let envs = envs.unwrap_or(1);
            let mut config = OctoConfig {
                substeps: substeps.unwrap_or(2),
                allocation: match allocation.unwrap_or(AllocArg::Paired) {
                    AllocArg::Paired => Allocation::Paired,
                    AllocArg::Pinv => Allocation::PseudoInverse,
                },
                ..OctoConfig::default()
            };
            if let Some(p) = &params {
                config.params.load_file(p)?;
            }
            let spec = fly::FlySpec {
                faults: faults
                    .iter()
                    .map(|f| identify::parse_fault(f))
                    .collect::<paramix::Result<_>>()?,
                gains: fly::parse_gains(gains.as_deref().unwrap_or("0.5,0.1,0.5,0.1"))?,
                seconds,
                envs,
                seed,
                config,
            };
            let flight = fly::fly(&spec, &b()?)?;
            if let Some(path) = &out {
                flight.write_csv(path)?;
                eprintln!("trajectory: {}", path.display());
            }
            for s in &flight.summaries {
                if json {
                    println!("{}", serde_json::to_string(s)?);
                } else {
                    println!(
                        "env {}: mean tracking error {:.3} m, return {:.1}, final position ({:.3}, {:.3}, {:.3}) after {} steps{}",
                        s.env,
                        s.mean_tracking_error,
                        s.ret,
                        s.final_position[0],
                        s.final_position[1],
                        s.final_position[2],
                        s.steps,
                        if s.terminated { " (terminated: e > 10 m)" } else { "" }
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `paramix sweep ...`: parse, validate, call `paramix::sweep`, print.
fn run_sweep(which: SweepCmd, adapter: &str) -> Result<ExitCode> {
    use paramix::sweep::{self, slurm, Shard, Sweep};
    let one = |arg: BackendArg| one_backend(arg, adapter, "a sweep");
    match which {
        SweepCmd::Run {
            sweep: file,
            out,
            shard,
            shards,
            backend,
            json,
        } => {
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

/// A summary as one JSON line (`json`) or as its sentence.
fn print_summary<T: serde::Serialize>(json: bool, v: &T, text: String) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(v)?);
    } else {
        println!("{text}");
    }
    Ok(())
}

/// Prints the assist summary: one JSON line, or one sentence.
fn print_scratches(s: &fly_assist::ScratchSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
    } else {
        println!(
            "assist, {} impairment, {} envs: {:.1} ± {:.1} scratches per episode (min {}, max {}), \
             success (≥ 25) {:.0} %, mean return {:.1}",
            s.impairment,
            s.envs,
            s.mean_scratches,
            s.std_scratches,
            s.min_scratches,
            s.max_scratches,
            100.0 * s.success_rate,
            s.mean_return
        );
    }
    Ok(())
}

/// The GPU context a training config needs (only when it rolls out on the wgpu runner).
#[cfg(feature = "learn")]
fn learn_context(
    config: &paramix::ppo::PpoConfig,
    adapter: &str,
) -> Result<Option<std::sync::Arc<GpuContext>>> {
    Ok(match config.runner {
        paramix::ppo::RunnerKind::Wgpu => {
            let ctx = paramix::ppo::train::context_for(config, &adapter.parse()?)?;
            eprintln!("adapter: {}", ctx.summary);
            Some(ctx)
        }
        paramix::ppo::RunnerKind::Cpu => None,
    })
}

#[cfg(feature = "learn")]
fn run_learn(cmd: Cmd, adapter: &str) -> Result<ExitCode> {
    use paramix::ppo::{self, Checkpoint, PpoConfig};
    match cmd {
        Cmd::Train {
            env,
            envs,
            steps,
            config,
            out,
            resume,
            seed,
            json,
        } => {
            let (cfg, dir, resuming) = match resume {
                Some(dir) => (ppo::run::resume_config(&dir)?, dir, true),
                None => {
                    let name: EnvName = env.parse()?;
                    let mut cfg = match &config {
                        Some(p) => PpoConfig::from_toml_over(name, p)?,
                        None => PpoConfig::preset(name),
                    };
                    cfg.num_envs = envs.unwrap_or(cfg.num_envs);
                    cfg.total_steps = steps.unwrap_or(cfg.total_steps);
                    cfg.seed = seed.unwrap_or(cfg.seed);
                    let dir = out.unwrap_or_else(|| default_run_dir(name.as_str()));
                    (cfg, dir, false)
                }
            };
            cfg.validate()?;
            let gpu = learn_context(&cfg, adapter)?;
            let bar = progress(cfg.num_updates() as u64, "train");
            let summary = ppo::run::train(cfg, &dir, resuming, gpu.as_ref(), &mut |m, total| {
                bar.set_length(total as u64);
                // `m.update` counts the updates done, this one included.
                bar.set_position(m.update as u64);
                if m.episodic_return.is_finite() {
                    bar.set_message(format!(
                        "R {:>8.1} {:>6.0}k sps",
                        m.episodic_return,
                        m.sps / 1e3
                    ));
                }
            })?;
            bar.finish_and_clear();
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "{}: {} updates, {} env steps in {:.2} s ({:.0} env-steps/s, {} runner, {} device); last mean return {:.1}; run in {}",
                    summary.env,
                    summary.updates,
                    summary.global_step,
                    summary.seconds,
                    summary.env_steps_per_s,
                    summary.backend,
                    summary.device,
                    summary.last_return,
                    summary.dir.display()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Eval {
            policy,
            episodes,
            seed,
            env_config,
            json,
        } => {
            let mut ck = Checkpoint::load(&policy)?;
            if let Some(p) = &env_config {
                ppo::eval::override_env(&mut ck, paramix::envs::EnvConfig::load(p)?)?;
            }
            let gpu = learn_context(&ck.state.config, adapter)?;
            let (rows, summary) = ppo::evaluate(&ck, episodes, seed, gpu.as_ref())?;
            let dir = if policy.is_dir() {
                policy.clone()
            } else {
                policy.parent().map(PathBuf::from).unwrap_or_default()
            };
            ppo::eval::write_episodes_csv(&rows, &dir.join("eval_episodes.csv"))?;
            let line = serde_json::to_string(&summary)?;
            paramix::report::write_atomic(&dir.join("eval_summary.json"), line.as_bytes())?;
            if json {
                println!("{line}");
            } else {
                println!(
                    "{} episodes of {}: mean return {:.2} ± {:.2} (min {:.2}, max {:.2}); mean {} {:.4} ± {:.4}; seed {}",
                    summary.episodes,
                    summary.env,
                    summary.mean_return,
                    summary.std_return,
                    summary.min_return,
                    summary.max_return,
                    summary.metric,
                    summary.mean_metric,
                    summary.std_metric,
                    summary.seed
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Plot { dir } => {
            for p in ppo::plot::plot_run(&dir)? {
                println!("{}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        _ => unreachable!("run_learn only gets the learning commands"),
    }
}

fn main() -> ExitCode {
    // Parsing first: --help and usage errors exit inside it, before anything is created.
    let cli = Cli::parse();
    let _runtime = RuntimeDir::quiet_vulkan();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// The one backend `what` (a study, a sweep) runs on.
fn one_backend(arg: BackendArg, adapter: &str, what: &str) -> Result<Backend> {
    Ok(match arg {
        BackendArg::Cpu => Backend::Cpu,
        BackendArg::Wgpu => Backend::Wgpu(context(adapter)?),
        BackendArg::All => anyhow::bail!("{what} runs on one backend: wgpu or cpu"),
    })
}

/// A study's progress callback `(stage, done, total)` on `bar`.
fn stages(bar: &indicatif::ProgressBar) -> impl Fn(&str, usize, usize) + Sync + '_ {
    move |what, done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(what.to_string());
    }
}

/// The `--mixer`, `--seeds`, `--mixer-train` and `--setting` flags of `experiment blend`.
type BlendFlags = (Option<String>, Option<usize>, Option<String>, Option<String>);

/// `paramix experiment blend`.
#[cfg(feature = "learn")]
#[allow(clippy::too_many_arguments)]
fn blend(
    adapter: &str,
    quick: bool,
    out: PathBuf,
    report_only: bool,
    sub_fixed: bool,
    episodes: Option<usize>,
    (mixer, seeds, mixer_train, setting): BlendFlags,
    backend: BackendArg,
) -> Result<ExitCode> {
    use paramix::experiments::{blend, blend_report};
    let args = blend::BlendArgs {
        quick,
        sub_fixed,
        episodes,
        mixer,
        seeds,
        mixer_train,
        setting,
    };
    if report_only && args.any() {
        anyhow::bail!(
            "--quick, --sub-fixed, --episodes, --mixer, --seeds, --mixer-train and --setting choose what a run trains and evaluates; --report-only only redraws the saved results"
        );
    }
    // Checked before the output directory is touched.
    let opts = blend::BlendOptions::from_args(&args)?;
    if !report_only {
        let b = one_backend(backend, adapter, "the study")?;
        let bar = progress(1, "blend");
        blend::run_blend(&b, &opts, &out, &stages(&bar))?;
        bar.finish_and_clear();
    }
    let (episodes, results) = blend::load(&out)?;
    blend_report::regenerate(&out, &episodes, &results)?;
    for line in blend_report::findings(&results) {
        println!("- {line}");
    }
    eprintln!(
        "results: {0}/summary.json, per episode: {0}/episodes.csv, report: {0}/report.md, figures: {0}/figures/",
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "learn"))]
#[allow(clippy::too_many_arguments)]
fn blend(
    _: &str,
    _: bool,
    _: PathBuf,
    _: bool,
    _: bool,
    _: Option<usize>,
    _: BlendFlags,
    _: BackendArg,
) -> Result<ExitCode> {
    anyhow::bail!(
        "the blending study trains PPO policies: build with `--features learn` (or `learn-wgpu`)"
    )
}
