//! The assist env's identification (`paramix identify --env assist`): identifies the human's impairments (strength,
//! limit_scale, tremor1..3) online in co-optimisation mode. The scripted robot controller
//! drives the robot; the human's three joint targets are driven by a random excitation: per
//! joint a telegraph signal, ±1 (full speed, 0.05 rad of target per 0.1 s step) whose sign
//! reverses with probability `excitation_flip` (0.1) at each step, drawn from
//! `RngKey::new(seed, env, 0).uniform(EXCITATION + 3·step + j)` (the first sign from
//! step 0's draw). So the targets sweep the arm through its range, and into its limits,
//! with runs of 10 steps (0.5 rad) on average; the joint then shows its sag (strength), its
//! alternating part (tremor) and, at a limit, the clamp (limit scale).
//!
//! One episode covers the whole run (no reset redraws ξ). Every method sees the same
//! episodes; the estimate is recorded every 0.1 s step.
//!
//! Observability: the summary's `observability` object gives, per parameter, a situation
//! in which it should not be seen, the number of envs in it, and the RMSE and mean reported
//! standard deviation inside and outside it:
//! - limit scale: no command ever reached a scaled limit (recorded command ≠ target);
//! - tremorⱼ: joint j lay at a limit (measured angle within 2σ_q of it) in at least half the
//!   steps, where the clamp swallows a half-cycle of the tremor;
//! - strength: the shoulder pitch and the elbow (the joints gravity loads) both did.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use super::{
    score, Bands, EnvIdentification, Identification, IdentifySpec, IdentifySummary, MakeEstimator,
    MethodRun, Tol,
};
use crate::app::cli::progress;
use crate::engine::rng::{streams, RngKey};
use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::assist::model::MEASURE_DIM;
use crate::envs::assist::{Assist, AssistConfig, Impairment, Mode, Scripted};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::report::plot::{line_panels, Panel, Scale};
use crate::sysid::assist::model::{AssistNoise, NAMES};
use crate::sysid::assist::pf::AssistPf;
use crate::sysid::assist::ukf::{AssistUkf, AssistUkfConfig};
use crate::sysid::oracle::Oracle;
use crate::sysid::{Estimate, Estimator, Method};

/// The targets of the assist identification (three times better than the study's own
/// estimator): strength and limit scale within 0.03, each tremor amplitude within 0.75°.
pub fn bands() -> Vec<Bands> {
    let tremor = Tol::Abs(0.75f32.to_radians());
    let b = |t| Bands {
        settle: t,
        target: t,
    };
    vec![
        b(Tol::Abs(0.03)),
        b(Tol::Abs(0.03)),
        b(tremor),
        b(tremor),
        b(tremor),
    ]
}

/// One parameter's scores inside and outside a situation where it should not be seen.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Observability {
    pub situation: String,
    pub envs_in: usize,
    pub rmse_in: Option<f32>,
    /// Mean reported standard deviation.
    pub std_in: Option<f32>,
    pub rmse_out: Option<f32>,
    pub std_out: Option<f32>,
}

/// The env of an assist identification run of `steps` steps.
pub fn config(spec: &IdentifySpec, steps: u32) -> AssistConfig {
    AssistConfig {
        mode: Mode::CoOptimisation,
        scripted: Some(Scripted::default()),
        // One episode covers the run, so no reset redraws ξ.
        episode_steps: steps + 1,
        ..AssistConfig::default().with_impairment(spec.impairment)
    }
}

/// The human excitation of step `step`: per env, 7 actions (the robot's are the scripted
/// controller's), the human's three from the telegraph signals in `signs`.
fn excite(spec: &IdentifySpec, signs: &mut [f32], step: u32, actions: &mut [f32]) {
    let n = signs.len() / 3;
    for e in 0..n {
        let key = RngKey::new(spec.seed, e as u32, 0);
        for j in 0..3 {
            let u = key.uniform(streams::EXCITATION + 3 * step + j as u32);
            let s = &mut signs[e * 3 + j];
            if step == 0 {
                *s = if u < 0.5 { 1.0 } else { -1.0 };
            } else if u < spec.excitation_flip {
                *s = -*s;
            }
            actions[e * 7 + 4 + j] = spec.excitation_amp * *s;
        }
    }
}

/// The human's impairments: strength, limit scale, tremor1..3.
pub struct AssistIdentification;

impl EnvIdentification for AssistIdentification {
    fn env(&self) -> EnvName {
        EnvName::Assist
    }

    fn param_names(&self) -> Vec<String> {
        NAMES.iter().map(|s| s.to_string()).collect()
    }

    /// The presets' supports: strength 0–1.1, limit scale 0.05–1, tremor ±0.36 rad ≈
    /// ±20.6°.
    fn spm_ranges(&self) -> Vec<(f32, f32, bool)> {
        vec![
            (0.0, 1.1, false),
            (0.05, 1.0, false),
            (-0.36, 0.36, false),
            (-0.36, 0.36, false),
            (-0.36, 0.36, false),
        ]
    }

    fn options(&self) -> &'static [&'static str] {
        &[
            "--impairment",
            "--sigma-q",
            "--sigma-qdot",
            "--excitation-flip",
            "--excitation-amp",
        ]
    }

    /// In each parameter's unit.
    fn default_oracle_sigma(&self) -> f32 {
        0.1
    }

    fn validate(&self, spec: &IdentifySpec) -> Result<()> {
        if !spec.faults.is_empty() {
            return Err(Error::config(
                "fault",
                "faults are motor faults of the octorotor; assist draws its impairments from --impairment",
            ));
        }
        spec.assist_noise.validate()?;
        spec.assist_ukf.validate()?;
        spec.assist_pf.validate()?;
        if !(spec.excitation_flip.is_finite() && (0.0..=1.0).contains(&spec.excitation_flip)) {
            return Err(Error::config(
                "excitation_flip",
                format!("{} is not a probability", spec.excitation_flip),
            ));
        }
        if !(spec.excitation_amp.is_finite() && (0.0..=1.0).contains(&spec.excitation_amp)) {
            return Err(Error::config(
                "excitation_amp",
                format!("{} is outside the action range [0, 1]", spec.excitation_amp),
            ));
        }
        Ok(())
    }

    fn estimator(
        &self,
        spec: &IdentifySpec,
        method: Method,
        env: &mut dyn VecEnv,
    ) -> Result<Box<dyn Estimator>> {
        let steps = ((spec.seconds / AssistConfig::default().dt).round() as u32).max(1);
        let model = Assist::new(config(spec, steps))?;
        Ok(match method {
            Method::Oracle => Box::new(Oracle::new(env, &NAMES, 0.0, spec.seed, 0)?),
            Method::Noisy => Box::new(Oracle::new(env, &NAMES, spec.oracle_sigma, spec.seed, 0)?),
            Method::Ukf => Box::new(AssistUkf::new(
                env,
                model.consts,
                spec.assist_ukf.clone(),
                spec.assist_noise,
            )?),
            Method::Pf => Box::new(AssistPf::new(
                env,
                model.consts,
                spec.assist_pf.clone(),
                spec.assist_noise,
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
        let n = spec.envs;
        let dt = AssistConfig::default().dt;
        let steps = ((spec.seconds / dt).round() as u32).max(1);
        crate::gpu::context::check_alloc(
            "envs",
            &format!("{} records of {n} envs", steps + 1),
            (steps as u64 + 1) * n as u64 * 5 * 3 * 4 * spec.methods.len() as u64,
            crate::gpu::context::Memory::Host,
        )?;
        let bands = bands();
        let mut runs = Vec::new();
        let mut env0_rows = Vec::new();
        let mut measure_names = Vec::new();
        for (mi, &method) in spec.methods.iter().enumerate() {
            let model = Assist::new(config(spec, steps))?;
            let (lo, hi) = (model.consts.human_lo, model.consts.human_hi);
            let rest = model.consts.rest;
            // On a wgpu batch the UKF runs inside the step kernel; the rows are still recorded
            // for the observability split below (and env 0's CSV).
            let filter = match method {
                Method::Ukf => AssistUkf::fused_filter_for(
                    backend,
                    &model.consts,
                    &spec.assist_ukf,
                    spec.assist_noise,
                )?,
                _ => None,
            };
            let opts = RunnerOptions {
                measure_steps: 1,
                measure_sigma: spec.assist_noise.measure_sigma(),
                filter,
                ..RunnerOptions::default()
            };
            let mut env = make_vec_env(model.clone(), n, backend, opts)?;
            let bar = progress(steps as u64, &format!("identify {method}"));
            let started = Instant::now();
            env.reset(spec.seed)?;
            let mut est = make(method, env.as_mut())?;
            let p = env.spec().num_params();
            measure_names = env
                .spec()
                .measure
                .iter()
                .map(|f| f.name.to_string())
                .collect();
            let xi = env.xi()?;
            let truth_row: Vec<f32> = (0..n).flat_map(|e| xi[e * p..e * p + 5].to_vec()).collect();
            let mut signs = vec![0.0f32; n * 3];
            let mut actions = vec![0.0f32; n * 7];
            // Per env: whether a command was clamped; per joint, steps spent at a limit.
            let mut clamped = vec![false; n];
            let mut at_limit = vec![0u32; n * 3];
            let band = 2.0 * spec.assist_noise.q;
            let (mut times, mut estimates, mut truth) = (Vec::new(), Vec::new(), Vec::new());
            for step in 0..steps {
                excite(spec, &mut signs, step, &mut actions);
                env.rollout(&actions, 1)?;
                est.update(env.as_mut(), 1)?;
                let m = env.measurements()?;
                for e in 0..n {
                    let row = &m[e * MEASURE_DIM..(e + 1) * MEASURE_DIM];
                    let l = truth_row[e * 5 + 1];
                    for j in 0..3 {
                        clamped[e] |= (row[10 + j] - row[6 + j]).abs() > 1e-6;
                        let a = rest[j] + (lo[j] - rest[j]) * l;
                        let b = rest[j] + (hi[j] - rest[j]) * l;
                        at_limit[e * 3 + j] += (row[j] <= a + band || row[j] >= b - band) as u32;
                    }
                }
                if keep_env0 && mi == 0 {
                    env0_rows.push(m[..MEASURE_DIM].to_vec());
                }
                bar.set_position(step as u64 + 1);
                times.push((step + 1) as f32 * dt);
                estimates.push(est.estimate(env.as_mut())?);
                truth.push(truth_row.clone());
            }
            bar.finish_and_clear();
            let wall = started.elapsed().as_secs_f64();
            let env_steps = n as u64 * steps as u64;
            let half = steps.div_ceil(2);
            let pinned = |e: usize, j: usize| at_limit[e * 3 + j] >= half;
            let situations: Vec<(String, Vec<bool>)> = vec![
                (
                    "both gravity-loaded joints (shoulder pitch, elbow) at a limit in ≥ half the steps"
                        .into(),
                    (0..n).map(|e| pinned(e, 0) && pinned(e, 2)).collect(),
                ),
                (
                    "no command reached a scaled limit".into(),
                    clamped.iter().map(|c| !c).collect(),
                ),
                (
                    "shoulder pitch at a limit in ≥ half the steps".into(),
                    (0..n).map(|e| pinned(e, 0)).collect(),
                ),
                (
                    "shoulder yaw at a limit in ≥ half the steps".into(),
                    (0..n).map(|e| pinned(e, 1)).collect(),
                ),
                (
                    "elbow at a limit in ≥ half the steps".into(),
                    (0..n).map(|e| pinned(e, 2)).collect(),
                ),
            ];
            let observability = observability(estimates.last().unwrap(), &truth_row, &situations);
            let summary = IdentifySummary {
                env: "assist".into(),
                method,
                envs: n,
                seconds: steps as f32 * dt,
                adapter: env.backend_name(),
                updates_per_s: env_steps as f64 / wall,
                wall_s: wall,
                env_steps,
                faults: Vec::new(),
                impairment: Some(spec.impairment.as_str().into()),
                params: score(&times, &estimates, &truth, &bands),
                observability,
                training: None,
            };
            runs.push(MethodRun {
                summary,
                times,
                estimates,
                truth,
            });
        }
        Ok(Identification {
            env: EnvName::Assist,
            runs,
            measure_names,
            measure_dt: dt,
            env0_rows,
            bands,
        })
    }

    /// `convergence_<param>.{png,svg}`: per parameter, |error| in units of its target.
    fn figures(&self, id: &Identification, dir: &Path) -> Result<()> {
        let names = id.runs.first().map(|r| r.estimates[0].names.clone());
        for (j, name) in names.unwrap_or_default().iter().enumerate() {
            let band = id.bands[j].target;
            let series = id.convergence_series(|est, truth, e| {
                let i = e * est.dim() + j;
                band.ratio(est.mean[i] - truth[i], truth[i])
            });
            let panel = Panel {
                y_scale: Scale::Log,
                ..Panel::new(
                    "time (s)",
                    format!(
                        "|error| / {} (log scale; 1: at the target)",
                        band.describe()
                    ),
                    series,
                )
            };
            line_panels(
                &dir.join(format!("convergence_{name}")),
                &format!("{name}: |error| over envs"),
                &[panel],
            )?;
        }
        Ok(())
    }

    fn figure_files(&self) -> &'static str {
        "convergence_<param>.png"
    }

    /// The env in co-optimisation mode with the scripted controller and the general
    /// impairment, as its identification runs it; the UKF with the default sensor noise.
    fn bench_ukf(
        &self,
        config: EnvConfig,
        n: usize,
        backend: &Backend,
        mut opts: RunnerOptions,
        k: usize,
    ) -> Result<(Box<dyn VecEnv>, Box<dyn Estimator>)> {
        let EnvConfig::Assist(c) = config else {
            return Err(Error::config(
                "env",
                "the assist UKF needs an assist config",
            ));
        };
        let c = AssistConfig {
            mode: Mode::CoOptimisation,
            scripted: Some(Scripted::default()),
            ..c.with_impairment(Impairment::General)
        };
        let noise = AssistNoise::default();
        let ukf = AssistUkfConfig::default();
        let consts = Assist::new(c.clone())?.consts;
        opts.measure_sigma = noise.measure_sigma();
        opts.filter = AssistUkf::fused_filter_for(backend, &consts, &ukf, noise)?;
        if opts.filter.is_none() {
            opts.measure_steps = k;
        }
        let mut env = EnvConfig::Assist(c).make(n, backend, opts)?;
        let f = AssistUkf::new(env.as_mut(), consts, ukf, noise)?;
        Ok((env, Box::new(f)))
    }
}

/// Per parameter j, RMSE and mean reported std over the envs in its situation
/// `situations[j]` and over the others.
fn observability(
    last: &Estimate,
    truth: &[f32],
    situations: &[(String, Vec<bool>)],
) -> BTreeMap<String, Observability> {
    let d = last.dim();
    let mut out = BTreeMap::new();
    for (j, name) in last.names.iter().enumerate() {
        let inside = &situations[j].1;
        let stats = |want: bool| {
            let envs: Vec<usize> = (0..last.n).filter(|&e| inside[e] == want).collect();
            if envs.is_empty() {
                return (None, None);
            }
            let k = envs.len() as f64;
            let se: f64 = envs
                .iter()
                .map(|&e| ((last.mean[e * d + j] - truth[e * d + j]) as f64).powi(2))
                .sum();
            let sd: f64 = envs.iter().map(|&e| last.std[e * d + j] as f64).sum();
            (Some((se / k).sqrt() as f32), Some((sd / k) as f32))
        };
        let (rmse_in, std_in) = stats(true);
        let (rmse_out, std_out) = stats(false);
        out.insert(
            name.clone(),
            Observability {
                situation: situations[j].0.clone(),
                envs_in: inside.iter().filter(|&&r| r).count(),
                rmse_in,
                std_in,
                rmse_out,
                std_out,
            },
        );
    }
    out
}
