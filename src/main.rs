//! The paramix CLI: parse, run the command (`paramix::app`), map its error to an exit code.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use paramix::app::cli::RuntimeDir;
use paramix::app::{accuracy, bench, experiment, fly, identify, info, spec, sweep};
use paramix::gpu::context::ADAPTER_ENV;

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

// The commands; each one's options, help and run are in its `paramix::app` module. The
// learner's commands exist only in a build with `--features learn`.
#[derive(Subcommand)]
enum Cmd {
    Info(info::InfoArgs),
    Spec(spec::SpecArgs),
    Bench(bench::BenchArgs),
    Accuracy(accuracy::AccuracyArgs),
    Experiment(experiment::ExperimentArgs),
    Sweep(sweep::SweepArgs),
    Fly(fly::FlyArgs),
    Identify(identify::IdentifyArgs),
    #[cfg(feature = "learn")]
    Train(paramix::app::train::TrainArgs),
    #[cfg(feature = "learn")]
    Eval(paramix::app::train::EvalArgs),
    #[cfg(feature = "learn")]
    Plot(paramix::app::train::PlotArgs),
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let adapter = cli.adapter.as_str();
    match cli.cmd {
        Cmd::Info(c) => c.run(adapter),
        Cmd::Spec(c) => c.run(),
        Cmd::Bench(c) => c.run(adapter),
        Cmd::Accuracy(c) => c.run(adapter),
        Cmd::Experiment(c) => c.run(adapter),
        Cmd::Sweep(c) => c.run(adapter),
        Cmd::Fly(c) => c.run(adapter),
        Cmd::Identify(c) => c.run(adapter),
        #[cfg(feature = "learn")]
        Cmd::Train(c) => c.run(adapter),
        #[cfg(feature = "learn")]
        Cmd::Eval(c) => c.run(adapter),
        #[cfg(feature = "learn")]
        Cmd::Plot(c) => c.run(),
    }
}

fn main() -> ExitCode {
    // Parsing first: --help and usage errors exit inside it, before anything is created.
    let cli = Cli::parse();
    let _runtime = RuntimeDir::quiet_vulkan();
    match run(cli) {
        Ok(code) => code,
        // Bad input and failed runs alike: the message on stderr, exit code 2.
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
