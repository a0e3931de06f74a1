//! The `paramix identify` command: its options, their checks, and the printed results.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use super::{identification, identify, parse_fault, IdentifySpec, IDENTIFYING};
use crate::app::cli::{check_output_dir, one_backend, refuse_foreign_options, BackendArg};
use crate::envs::EnvName;
use crate::sysid::assist::model::AssistNoise;
use crate::sysid::assist::pf::AssistPfConfig;
use crate::sysid::octorotor::model::SensorNoise;
use crate::sysid::octorotor::pf::PfConfig;
use crate::sysid::octorotor::ukf::UkfConfig;
use crate::sysid::Method;

/// Identify the system parameters online from the recorded sensor signals (octorotor:
/// R1..R8 from rotor speeds and applied voltages) with one or more methods, under faults
/// that may appear mid-flight; prints one JSON line per method with --json.
#[derive(Args)]
pub struct IdentifyArgs {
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
}

impl IdentifyArgs {
    /// Whether each option that only some envs take was given, by flag.
    fn env_options(&self) -> [(bool, &'static str); 10] {
        [
            (self.impairment.is_some(), "--impairment"),
            (self.sigma_q.is_some(), "--sigma-q"),
            (self.sigma_qdot.is_some(), "--sigma-qdot"),
            (self.excitation_flip.is_some(), "--excitation-flip"),
            (self.excitation_amp.is_some(), "--excitation-amp"),
            (!self.faults.is_empty(), "--fault"),
            (self.sigma_w.is_some(), "--sigma-w"),
            (self.sigma_v.is_some(), "--sigma-v"),
            (self.sigma_i.is_some(), "--sigma-i"),
            (self.use_current, "--use-current"),
        ]
    }

    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        if let Some(d) = &self.out {
            check_output_dir(d)?;
        }
        let env: EnvName = self.env.parse()?;
        // Options of another env would be silently ignored: refuse them.
        let owners: Vec<(EnvName, &[&str])> =
            IDENTIFYING.iter().map(|i| (i.env(), i.options())).collect();
        refuse_foreign_options(env, &self.env_options(), &owners)?;
        let method = &self.method;
        let methods: Vec<Method> = method
            .split(',')
            .map(|m| m.trim().parse())
            .collect::<crate::Result<_>>()?;
        // An option for a method that is not run would be silently ignored: refuse it.
        for (given, needs, flag) in [
            (self.particles.is_some(), Method::Pf, "--particles"),
            (self.oracle_sigma.is_some(), Method::Noisy, "--oracle-sigma"),
            (self.use_current, Method::Ukf, "--use-current"),
            (self.spm_steps.is_some(), Method::Spm, "--spm-steps"),
            (
                self.spm_train_envs.is_some(),
                Method::Spm,
                "--spm-train-envs",
            ),
        ] {
            if given && !methods.contains(&needs) {
                anyhow::bail!("{flag} applies to --method {needs}, which is not among {method}");
            }
        }
        if self.sigma_i.is_some() && !self.use_current {
            anyhow::bail!(
                "--sigma-i applies with --use-current (the filters read no current otherwise)"
            );
        }
        let faults = self
            .faults
            .iter()
            .map(|f| parse_fault(f))
            .collect::<crate::Result<_>>()?;
        let id = identification(env)?;
        let spec = IdentifySpec {
            env,
            methods,
            envs: self.envs,
            faults,
            seconds: self.seconds,
            seed: self.seed,
            noise: SensorNoise {
                w: self.sigma_w.unwrap_or(2.0),
                v: self.sigma_v.unwrap_or(0.0),
                i: self.sigma_i.unwrap_or(0.05),
            },
            oracle_sigma: self.oracle_sigma.unwrap_or(id.default_oracle_sigma()),
            impairment: self.impairment.as_deref().unwrap_or("general").parse()?,
            assist_noise: AssistNoise {
                q: self.sigma_q.unwrap_or(AssistNoise::default().q),
                qdot: self.sigma_qdot.unwrap_or(AssistNoise::default().qdot),
                ..AssistNoise::default()
            },
            excitation_flip: self.excitation_flip.unwrap_or(0.1),
            excitation_amp: self.excitation_amp.unwrap_or(1.0),
            #[cfg(feature = "learn")]
            spm: {
                let d = crate::sysid::spm::SpmConfig::default();
                crate::sysid::spm::SpmConfig {
                    steps: self.spm_steps.unwrap_or(d.steps),
                    train_envs: self.spm_train_envs.unwrap_or(d.train_envs),
                    ..d
                }
            },
            record_envs: self.record_envs,
            ukf: UkfConfig {
                use_current: self.use_current,
                ..UkfConfig::default()
            },
            pf: PfConfig {
                particles: self.particles.unwrap_or(PfConfig::default().particles),
                ..PfConfig::default()
            },
            assist_pf: AssistPfConfig {
                particles: self
                    .particles
                    .unwrap_or(AssistPfConfig::default().particles),
                ..AssistPfConfig::default()
            },
            ..IdentifySpec::default()
        };
        spec.validate()?;
        let backend = one_backend(self.backend, adapter, "identify")?;
        let result = identify(&spec, &backend, self.out.is_some())?;
        if let Some(dir) = &self.out {
            result.write(dir, spec.record_envs)?;
            eprintln!(
                "results: {0}/summary.json, {0}/estimates.csv, {0}/measurements_env0.csv, figures: {0}/{1}",
                dir.display(),
                id.figure_files()
            );
        }
        for r in &result.runs {
            let s = &r.summary;
            if self.json {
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
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: IdentifyArgs,
    }

    /// Every option of one env's is claimed by exactly one env that identifies (a flag spelt
    /// differently would never be refused), and every claimed option is one of them.
    #[test]
    fn every_env_option_has_one_owner() {
        let args = Cli::parse_from(["identify"]).args;
        let flags: Vec<&str> = args.env_options().iter().map(|(_, f)| *f).collect();
        for flag in &flags {
            let owners = IDENTIFYING
                .iter()
                .filter(|i| i.options().contains(flag))
                .count();
            assert_eq!(owners, 1, "{flag}");
        }
        for i in IDENTIFYING {
            for flag in i.options() {
                assert!(flags.contains(flag), "{flag} of {}", i.env().as_str());
            }
        }
    }
}
