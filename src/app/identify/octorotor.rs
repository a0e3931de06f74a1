//! The octorotor's identification: flies with the nominal gains, applies faults mid-flight
//! (`--fault 3:8@2`: motor 3 goes to 8 × R0 at t = 2 s) and identifies R1..R8 from the
//! motor signals. The filters update every control step; the estimate is recorded every
//! [`RECORD_STEPS`] steps (0.1 s).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use super::{
    fault_step, score, Bands, EnvIdentification, Identification, IdentifySpec, IdentifySummary,
    MakeEstimator, MethodRun, Tol, SETTLE_BAND,
};
use crate::app::cli::progress;
use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::octorotor::{Decision, OctoConfig, Octorotor, NOMINAL_GAINS};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::report::plot::{line_panels, Panel, Scale, SeriesLabelPosition};
use crate::sysid::octorotor::model::SensorNoise;
use crate::sysid::octorotor::pf::Pf;
use crate::sysid::octorotor::ukf::{Ukf, UkfConfig};
use crate::sysid::oracle::Oracle;
use crate::sysid::{Estimator, Method};

/// Control steps between two recorded estimates (0.1 s).
pub const RECORD_STEPS: u32 = 10;

/// The rotor-speed sensor noise the benched UKF assumes, rad/s.
pub const BENCH_SPEED_SIGMA: f32 = 2.0;

/// Octorotor: settled within 5 % of R, the target 3 %.
pub const OCTO_BANDS: Bands = Bands {
    settle: Tol::Rel(SETTLE_BAND),
    target: Tol::Rel(0.03),
};

/// The octorotor's winding resistances R1..R8.
pub struct OctorotorIdentification;

/// The env of an identification run: decisions every control step, no reset, no
/// termination.
fn config(spec: &IdentifySpec) -> OctoConfig {
    OctoConfig {
        decision: Decision::Every(1),
        // Longer than the flight, so no env resets (and redraws ξ) at its end.
        episode_seconds: spec.seconds + 1.0,
        // Identification watches the flight, it does not judge it: no termination.
        term_dist: 1e6,
        ..OctoConfig::default()
    }
}

/// The truth `[N, 8]` (× R0) at control step `step`: faults whose time has come applied.
fn truth_at(spec: &IdentifySpec, step: u32, dt: f32) -> Vec<f32> {
    let n = spec.envs;
    let mut t = vec![1.0f32; n * 8];
    for f in &spec.faults {
        // A fault due at step s acts from step s + 1 (set_xi before that step).
        if fault_step(f, dt) < step {
            for e in 0..n {
                t[e * 8 + f.motor - 1] = f.mult(e, n);
            }
        }
    }
    t
}

impl EnvIdentification for OctorotorIdentification {
    fn env(&self) -> EnvName {
        EnvName::Octorotor
    }

    fn param_names(&self) -> Vec<String> {
        crate::sysid::octorotor::model::resistance_names()
    }

    /// The resistances over 0.5–11 × R0 in ln (the faults' 1–10 and some margin).
    fn spm_ranges(&self) -> Vec<(f32, f32, bool)> {
        vec![(0.5, 11.0, true); 8]
    }

    fn options(&self) -> &'static [&'static str] {
        &[
            "--fault",
            "--sigma-w",
            "--sigma-v",
            "--sigma-i",
            "--use-current",
        ]
    }

    /// × R0 (the study's 0.5).
    fn default_oracle_sigma(&self) -> f32 {
        0.5
    }

    /// Its faults, noise and filters are fields of every spec, checked by the driver.
    fn validate(&self, _spec: &IdentifySpec) -> Result<()> {
        Ok(())
    }

    fn estimator(
        &self,
        spec: &IdentifySpec,
        method: Method,
        env: &mut dyn VecEnv,
    ) -> Result<Box<dyn Estimator>> {
        let cfg = config(spec);
        let names = self.param_names();
        let names: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
        Ok(match method {
            Method::Oracle => Box::new(Oracle::new(env, &names, 0.0, spec.seed, 0)?),
            Method::Noisy => Box::new(Oracle::new(env, &names, spec.oracle_sigma, spec.seed, 0)?),
            Method::Ukf => Box::new(Ukf::new(env, &cfg, spec.ukf.clone(), spec.noise)?),
            Method::Pf => Box::new(Pf::new(
                env,
                &cfg,
                spec.pf.clone(),
                spec.noise,
                spec.seed,
                0,
            )?),
            Method::Spm => unreachable!("the SPM is made by identify"),
        })
    }

    fn run(
        &self,
        spec: &IdentifySpec,
        backend: &Backend,
        keep_env0: bool,
        make: &MakeEstimator,
    ) -> Result<Identification> {
        // Every record keeps the estimate, its std and the truth of every env, per method.
        let records = (spec.seconds / 0.01 / RECORD_STEPS as f32).ceil() as u64 + 1;
        crate::gpu::context::check_alloc(
            "envs",
            &format!("{} records of {} envs", records, spec.envs),
            records * spec.envs as u64 * 8 * 3 * 4 * spec.methods.len() as u64,
            crate::gpu::context::Memory::Host,
        )?;
        let mut runs = Vec::new();
        let mut env0_rows = Vec::new();
        for (mi, &method) in spec.methods.iter().enumerate() {
            let cfg = config(spec);
            let model = Octorotor::new(cfg.clone())?;
            let dt = cfg.dt;
            let steps = (spec.seconds / dt).round() as u32;
            // On a wgpu batch the UKF runs inside the step kernel: nothing is recorded for it
            // (only env 0's rows for the CSV, when asked).
            let filter = match method {
                Method::Ukf => Ukf::fused_filter_for(backend, &cfg, &spec.ukf, spec.noise)?,
                _ => None,
            };
            let record = filter.is_none() || (keep_env0 && mi == 0);
            let opts = RunnerOptions {
                measure_steps: if record { RECORD_STEPS as usize } else { 0 },
                measure_sigma: spec.noise.measure_sigma(),
                filter,
                ..RunnerOptions::default()
            };
            let mut env = make_vec_env(model, spec.envs, backend, opts)?;
            let n = spec.envs;
            let bar = progress(steps as u64, &format!("identify {method}"));
            let started = Instant::now();
            env.reset(spec.seed)?;
            let mut est = make(method, env.as_mut())?;
            let p = env.spec().num_params();
            let gains = NOMINAL_GAINS.repeat(n);
            let mut applied = vec![false; spec.faults.len()];
            let mut step = 0u32;
            let (mut times, mut estimates, mut truth) = (Vec::new(), Vec::new(), Vec::new());
            loop {
                // Faults due now take effect from the next step.
                if spec
                    .faults
                    .iter()
                    .enumerate()
                    .any(|(k, f)| !applied[k] && fault_step(f, dt) <= step)
                {
                    let mut xi = env.xi()?;
                    for (k, f) in spec.faults.iter().enumerate() {
                        if !applied[k] && fault_step(f, dt) <= step {
                            applied[k] = true;
                            for e in 0..n {
                                xi[e * p + f.motor - 1] = f.mult(e, n);
                            }
                        }
                    }
                    let all: Vec<usize> = (0..n).collect();
                    env.set_xi(&all, &xi)?;
                }
                if step >= steps {
                    break;
                }
                let next_record = (step / RECORD_STEPS + 1) * RECORD_STEPS;
                let next_fault = spec
                    .faults
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| !applied[*k])
                    .map(|(_, f)| fault_step(f, dt))
                    .min()
                    .unwrap_or(u32::MAX);
                let k = next_record.min(next_fault).min(steps) - step;
                env.rollout(&gains, k)?;
                est.update(env.as_mut(), k as usize)?;
                if keep_env0 && mi == 0 {
                    let m = env.measurements()?;
                    for t in 0..k as usize {
                        let base = t * n * 24;
                        env0_rows.push(m[base..base + 24].to_vec());
                    }
                }
                step += k;
                bar.set_position(step as u64);
                if step.is_multiple_of(RECORD_STEPS) || step == steps {
                    times.push(step as f32 * dt);
                    estimates.push(est.estimate(env.as_mut())?);
                    truth.push(truth_at(spec, step, dt));
                }
            }
            bar.finish_and_clear();
            let wall = started.elapsed().as_secs_f64();
            let env_steps = n as u64 * steps as u64;
            let summary = IdentifySummary {
                env: "octorotor".into(),
                method,
                envs: n,
                seconds: spec.seconds,
                adapter: env.backend_name(),
                updates_per_s: env_steps as f64 / wall,
                wall_s: wall,
                env_steps,
                faults: spec.faults.clone(),
                impairment: None,
                params: score(&times, &estimates, &truth, &[OCTO_BANDS; 8]),
                observability: BTreeMap::new(),
                training: None,
            };
            runs.push(MethodRun {
                summary,
                times,
                estimates,
                truth,
            });
        }
        let mut measure_names = Vec::new();
        for s in ["w", "v", "i"] {
            measure_names.extend((1..=8).map(|i| format!("{s}{i}")));
        }
        Ok(Identification {
            env: EnvName::Octorotor,
            runs,
            measure_names,
            measure_dt: 0.01,
            env0_rows,
            bands: vec![OCTO_BANDS; 8],
        })
    }

    /// `convergence.{png,svg}`: per env, the worst rotor's relative error (the faulted one,
    /// once faulted).
    fn figures(&self, id: &Identification, dir: &Path) -> Result<()> {
        let series = id.convergence_series(|est, truth, e| {
            (0..est.dim())
                .map(|j| {
                    let i = e * est.dim() + j;
                    100.0 * (est.mean[i] - truth[i]).abs() / truth[i]
                })
                .fold(0.0, f32::max)
        });
        // The legend upper left, clear of the fault's spike and the settled lines.
        let panel = Panel {
            y_scale: Scale::Log,
            legend: Some(SeriesLabelPosition::UpperLeft),
            ..Panel::new("time (s)", "|R̂ − R| / R (%, log scale)", series)
        };
        line_panels(
            &dir.join("convergence"),
            "Resistance identification: worst rotor per env",
            &[panel],
        )?;
        Ok(())
    }

    fn figure_files(&self) -> &'static str {
        "convergence.png"
    }

    /// The UKF assumes a rotor-speed sensor noise of [`BENCH_SPEED_SIGMA`].
    fn bench_ukf(
        &self,
        config: EnvConfig,
        n: usize,
        backend: &Backend,
        mut opts: RunnerOptions,
        k: usize,
    ) -> Result<(Box<dyn VecEnv>, Box<dyn Estimator>)> {
        let EnvConfig::Octorotor(c) = &config else {
            return Err(Error::config(
                "env",
                "the octorotor's UKF needs an octorotor config",
            ));
        };
        let noise = SensorNoise {
            w: BENCH_SPEED_SIGMA,
            v: 0.0,
            i: 0.0,
        };
        let ukf = UkfConfig::default();
        opts.measure_sigma = noise.measure_sigma();
        opts.filter = Ukf::fused_filter_for(backend, c, &ukf, noise)?;
        if opts.filter.is_none() {
            opts.measure_steps = k;
        }
        let mut env = config.make(n, backend, opts)?;
        let f = Ukf::new(env.as_mut(), c, ukf, noise)?;
        Ok((env, Box::new(f)))
    }
}
