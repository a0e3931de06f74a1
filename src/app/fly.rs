//! `paramix fly`: flies one or many octorotor envs with fixed gains for one episode and
//! returns each env's trajectory and summary. Faults may appear mid-flight (`3:8@2`): the
//! flight is then stepped in segments between the fault times, in one dispatch each. With
//! `--env assist` the command runs the assist env's scripted controller instead
//! ([`crate::app::fly_assist`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use serde::Serialize;

use crate::app::cli::{check_output_file, one_backend, refuse_foreign_options, BackendArg};
use crate::app::fault::{check_faults, fault_step, parse_fault, Fault};
use crate::app::fly_assist::{self, ScratchSpec, ScratchSummary};
use crate::engine::spec::EpisodeEnd;
use crate::engine::{make_vec_env, Backend, RunnerOptions};
use crate::envs::octorotor::{
    Allocation, Decision, OctoConfig, Octorotor, NOMINAL_GAINS, TRACE_DIM,
};
use crate::envs::EnvName;
use crate::error::{Error, Result};
use crate::gpu::context::{check_alloc, Memory};
use crate::report::Csv;

/// Fly octorotor envs with fixed gains for one episode and write the trajectory and a
/// summary; or (--env assist) run the scripted scratching controller and report scratches.
// Negative numbers are values (refused by the option's own check), not flags.
#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct FlyArgs {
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
}

/// `--allocation`.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AllocArg {
    Paired,
    Pinv,
}

/// An env `fly` flies: the options only it takes, and how it flies.
struct Flies {
    env: EnvName,
    options: &'static [&'static str],
    fly: fn(&FlyArgs, &str) -> anyhow::Result<()>,
}

/// The envs `fly` flies.
const FLYING: [Flies; 2] = [
    Flies {
        env: EnvName::Octorotor,
        options: &[
            "--fault",
            "--gains",
            "--allocation",
            "--substeps",
            "--out (assist writes no trajectory)",
        ],
        fly: FlyArgs::fly_octorotor,
    },
    Flies {
        env: EnvName::Assist,
        options: &["--impairment"],
        fly: FlyArgs::fly_assist,
    },
];

impl FlyArgs {
    /// Whether each option that only one env takes was given, by flag.
    fn env_options(&self) -> [(bool, &'static str); 6] {
        [
            (!self.faults.is_empty(), "--fault"),
            (self.gains.is_some(), "--gains"),
            (self.allocation.is_some(), "--allocation"),
            (self.substeps.is_some(), "--substeps"),
            (self.out.is_some(), "--out (assist writes no trajectory)"),
            (self.impairment.is_some(), "--impairment"),
        ]
    }

    pub fn run(self, adapter: &str) -> anyhow::Result<ExitCode> {
        if let Some(f) = &self.out {
            check_output_file(f)?;
        }
        let env: EnvName = self.env.parse()?;
        let Some(flies) = FLYING.iter().find(|f| f.env == env) else {
            anyhow::bail!(
                "fly flies the octorotor or assist, not {} (try `paramix train --env {0}`)",
                env.as_str()
            );
        };
        // An option of the other env would be silently ignored: refuse it.
        let owners = FLYING.map(|f| (f.env, f.options));
        refuse_foreign_options(env, &self.env_options(), &owners)?;
        (flies.fly)(&self, adapter)?;
        Ok(ExitCode::SUCCESS)
    }

    fn backend(&self, adapter: &str) -> anyhow::Result<Backend> {
        one_backend(self.backend, adapter, "fly")
    }

    /// The assist env's scripted controller; prints its summary.
    fn fly_assist(&self, adapter: &str) -> anyhow::Result<()> {
        let impairment = self.impairment.as_deref().unwrap_or("none");
        let mut spec = ScratchSpec::new(impairment.parse()?, self.envs.unwrap_or(1000));
        spec.seed = self.seed;
        let seconds = self.seconds;
        let steps = (seconds / spec.config.dt).round();
        if !(steps >= 1.0 && steps <= u32::MAX as f32) {
            anyhow::bail!(
                "invalid --seconds: {seconds} s is not 1..={} steps of {} s",
                u32::MAX,
                spec.config.dt
            );
        }
        spec.config.episode_steps = steps as u32;
        if let Some(p) = &self.params {
            spec.config.params.load_file(p)?;
        }
        print_scratches(
            &fly_assist::fly_assist(&spec, &self.backend(adapter)?)?,
            self.json,
        )
    }

    /// Octorotor envs with fixed gains; writes the trajectory and prints each summary.
    fn fly_octorotor(&self, adapter: &str) -> anyhow::Result<()> {
        let mut config = OctoConfig {
            substeps: self.substeps.unwrap_or(2),
            allocation: match self.allocation.unwrap_or(AllocArg::Paired) {
                AllocArg::Paired => Allocation::Paired,
                AllocArg::Pinv => Allocation::PseudoInverse,
            },
            ..OctoConfig::default()
        };
        if let Some(p) = &self.params {
            config.params.load_file(p)?;
        }
        let spec = FlySpec {
            faults: self
                .faults
                .iter()
                .map(|f| parse_fault(f))
                .collect::<Result<_>>()?,
            gains: parse_gains(self.gains.as_deref().unwrap_or("0.5,0.1,0.5,0.1"))?,
            seconds: self.seconds,
            envs: self.envs.unwrap_or(1),
            seed: self.seed,
            config,
        };
        let flight = fly(&spec, &self.backend(adapter)?)?;
        if let Some(path) = &self.out {
            flight.write_csv(path)?;
            eprintln!("trajectory: {}", path.display());
        }
        for s in &flight.summaries {
            if self.json {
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
        Ok(())
    }
}

/// Prints the assist summary: one JSON line, or one sentence.
fn print_scratches(s: &ScratchSummary, json: bool) -> anyhow::Result<()> {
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

/// Most envs `fly` records trajectories for.
pub const MAX_FLY_ENVS: usize = 1024;

/// What to fly.
#[derive(Clone, Debug)]
pub struct FlySpec {
    /// Faults, each from its own time (see [`crate::app::fault`]).
    pub faults: Vec<Fault>,
    pub gains: [f32; 4],
    pub seconds: f32,
    pub envs: usize,
    pub seed: u64,
    pub config: OctoConfig,
}

impl Default for FlySpec {
    fn default() -> Self {
        Self {
            faults: Vec::new(),
            gains: NOMINAL_GAINS,
            seconds: 20.0,
            envs: 1,
            seed: 0,
            config: OctoConfig::default(),
        }
    }
}

/// One env's flight summary (one JSON line with `--json`).
#[derive(Clone, Debug, Serialize)]
pub struct FlySummary {
    pub env: usize,
    pub mean_tracking_error: f32,
    #[serde(rename = "return")]
    pub ret: f32,
    pub final_position: [f32; 3],
    pub steps: u32,
    pub terminated: bool,
    /// First time after which |x − x_ref| stays below 0.1 m; None if never.
    pub x_settling_time: Option<f32>,
    pub gains: [f32; 4],
    pub adapter: String,
}

/// Trajectories `[t, env, TRACE_DIM]` and summaries.
pub struct Flight {
    pub envs: usize,
    pub steps: usize,
    pub trace: Vec<f32>,
    pub summaries: Vec<FlySummary>,
}

/// Parses `KPX,KDX,KPY,KDY`.
pub fn parse_gains(s: &str) -> Result<[f32; 4]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::config(
                "gains",
                format!("`{s}` is not four comma-separated numbers"),
            )
        })?;
    let g: [f32; 4] = v
        .try_into()
        .map_err(|_| Error::config("gains", format!("`{s}` needs exactly four gains")))?;
    if g.iter().any(|x| !x.is_finite() || !(0.1..=1.0).contains(x)) {
        return Err(Error::config(
            "gains",
            format!("{g:?}: each gain must lie in [0.1, 1]"),
        ));
    }
    Ok(g)
}

pub fn fly(spec: &FlySpec, backend: &Backend) -> Result<Flight> {
    if spec.envs == 0 || spec.envs > MAX_FLY_ENVS {
        return Err(Error::InvalidSize {
            n: spec.envs as u64,
            msg: format!("fly records 1..={MAX_FLY_ENVS} envs"),
        });
    }
    check_faults(&spec.faults, spec.seconds)?;
    // One control step per agent step, so a fault can land on any 10 ms boundary; each
    // segment between faults is one dispatch.
    let cfg = OctoConfig {
        decision: Decision::Every(1),
        episode_seconds: spec.seconds,
        ..spec.config.clone()
    };
    if !(spec.seconds.is_finite() && spec.seconds / cfg.dt >= 0.5) {
        return Err(Error::config(
            "--seconds",
            format!(
                "{} s is not a flight of at least one control period ({} s)",
                spec.seconds, cfg.dt
            ),
        ));
    }
    if spec.seconds / cfg.dt > u32::MAX as f32 {
        return Err(Error::config(
            "--seconds",
            format!(
                "{} s is more than {} control periods of {} s",
                spec.seconds,
                u32::MAX,
                cfg.dt
            ),
        ));
    }
    let model = Octorotor::new(cfg)?;
    let dt = model.config.dt;
    let steps = model.config.max_steps();
    let n = spec.envs;
    check_trace(n, steps, backend)?;
    let opts = RunnerOptions {
        trace_envs: n,
        trace_steps: steps as usize,
        ..RunnerOptions::default()
    };
    let mut env = make_vec_env(model, n, backend, opts)?;
    env.reset(spec.seed)?;
    let p = env.spec().num_params();
    let gains = spec.gains.repeat(n);
    let mut bounds: Vec<u32> = spec
        .faults
        .iter()
        .map(|f| fault_step(f, dt))
        .filter(|&s| s > 0 && s < steps)
        .collect();
    bounds.push(steps);
    bounds.sort_unstable();
    bounds.dedup();
    let mut trace = Vec::with_capacity(steps as usize * n * TRACE_DIM);
    let mut ends: Vec<Option<EpisodeEnd>> = vec![None; n];
    let mut at = 0u32;
    for b in bounds {
        let due: Vec<&Fault> = spec
            .faults
            .iter()
            .filter(|f| fault_step(f, dt) == at)
            .collect();
        if !due.is_empty() {
            let mut xi = env.xi()?;
            for f in due {
                for e in 0..n {
                    xi[e * p + f.motor - 1] = f.mult(e, n);
                }
            }
            env.set_xi(&(0..n).collect::<Vec<_>>(), &xi)?;
        }
        let stats = env.rollout(&gains, b - at)?;
        // The trace buffer holds `steps` rows; this segment wrote its first b − at.
        let rows = env.trace()?;
        trace.extend_from_slice(&rows[..(b - at) as usize * n * TRACE_DIM]);
        for (e, end) in stats.last_episode.into_iter().enumerate() {
            if ends[e].is_none() {
                ends[e] = end;
            }
        }
        at = b;
    }
    let adapter = env.backend_name();
    let mut summaries = Vec::with_capacity(n);
    for (env_i, end) in ends.into_iter().enumerate() {
        let end = end.ok_or_else(|| Error::EpisodeDidNotEnd {
            what: format!("fly env {env_i}"),
            steps: steps as u64,
        })?;
        let last = end.inner_steps.max(1) as usize - 1;
        let row = (last * n + env_i) * TRACE_DIM;
        summaries.push(FlySummary {
            env: env_i,
            mean_tracking_error: end.metric_sum / end.inner_steps.max(1) as f32,
            ret: end.episode_return,
            final_position: [trace[row + 1], trace[row + 2], trace[row + 3]],
            steps: end.inner_steps,
            terminated: end.terminated,
            x_settling_time: (end.aux >= 0.0).then_some(end.aux),
            gains: spec.gains,
            adapter: adapter.clone(),
        });
    }
    Ok(Flight {
        envs: n,
        steps: steps as usize,
        trace,
        summaries,
    })
}

/// Refuses a flight whose trajectory (`n` envs × `steps` rows) would not fit: one device
/// buffer on the wgpu backend, and the host copies (the runner's readback or its own trace,
/// and the flight's) on every backend.
fn check_trace(n: usize, steps: u32, backend: &Backend) -> Result<()> {
    let bytes = (n as u64)
        .saturating_mul(steps as u64)
        .saturating_mul(4 * TRACE_DIM as u64);
    let what = format!("the trajectory of {n} env(s) × {steps} control steps");
    if let Backend::Wgpu(ctx) = backend {
        check_alloc("--seconds/--envs", &what, bytes, Memory::DeviceBinding(ctx))?;
    }
    check_alloc(
        "--seconds/--envs",
        &format!("two host copies of {what}"),
        bytes.saturating_mul(2),
        Memory::Host,
    )
}

impl Flight {
    /// Writes every env's trajectory as CSV (env, t, x, y, z, φ, θ, ψ, w1..w8), skipping
    /// rows after an env's episode ended.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut header = vec!["env", "t", "x", "y", "z", "phi", "theta", "psi"];
        let ws = ["w1", "w2", "w3", "w4", "w5", "w6", "w7", "w8"];
        header.extend(ws);
        let mut csv = Csv::new(&header)?;
        for s in &self.summaries {
            for t in 0..s.steps as usize {
                let row = &self.trace[(t * self.envs + s.env) * TRACE_DIM..][..TRACE_DIM];
                csv.row(
                    std::iter::once(s.env.to_string()).chain(row.iter().map(|v| v.to_string())),
                )?;
            }
        }
        csv.save(path)
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: FlyArgs,
    }

    /// Every option of one env's is claimed by exactly one env `fly` flies, and every
    /// claimed option is one of them.
    #[test]
    fn every_env_option_has_one_owner() {
        let args = Cli::parse_from(["fly"]).args;
        let flags: Vec<&str> = args.env_options().iter().map(|(_, f)| *f).collect();
        for flag in &flags {
            let owners = FLYING.iter().filter(|f| f.options.contains(flag)).count();
            assert_eq!(owners, 1, "{flag}");
        }
        for f in &FLYING {
            for flag in f.options {
                assert!(flags.contains(flag), "{flag} of {}", f.env.as_str());
            }
        }
    }
}
