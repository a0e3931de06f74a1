//! `paramix identify`: runs one or more identification methods on the signals a batch of
//! envs records and reports how well and how fast each recovers ξ: a one-line JSON summary
//! per method, a per-step CSV of estimates, the raw measurements of env 0 (to replay a
//! filter), and convergence figures.
//!
//! - Octorotor: flies with the nominal gains, applies faults mid-flight (`--fault 3:8@2`:
//!   motor 3 goes to 8 × R0 at t = 2 s) and identifies R1..R8 from the motor signals. The
//!   filters update every control step; the estimate is recorded every [`RECORD_STEPS`]
//!   steps (0.1 s).
//! - Assist: [`crate::app::identify_assist`].
//!
//! Every method sees the very same episodes (same seed; the estimate does not feed back
//! into what drives the envs).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

pub use crate::app::fault::{check_faults, fault_step, parse_fault, Fault};
use crate::app::progress;
use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::assist::Impairment;
use crate::envs::octorotor::{Decision, OctoConfig, Octorotor, NOMINAL_GAINS};
use crate::envs::EnvName;
use crate::error::{Error, Result};
use crate::report::plot::{line_panels, Panel, Scale, Series, SeriesLabelPosition};
use crate::report::{write_json, Csv};
use crate::sysid::assist::model::AssistNoise;
use crate::sysid::assist::pf::AssistPfConfig;
use crate::sysid::assist::ukf::AssistUkfConfig;
use crate::sysid::octorotor::model::SensorNoise;
use crate::sysid::octorotor::pf::{Pf, PfConfig};
use crate::sysid::octorotor::ukf::{Ukf, UkfConfig};
use crate::sysid::oracle::Oracle;
use crate::sysid::{Estimate, Estimator, Method};

/// Control steps between two recorded estimates (0.1 s).
pub const RECORD_STEPS: u32 = 10;
/// The band of the settling time: |error| < 5 % of the truth.
pub const SETTLE_BAND: f32 = 0.05;
/// Share of envs that must be inside the band.
pub const SETTLE_SHARE: f32 = 0.95;

/// What to identify.
#[derive(Clone, Debug)]
pub struct IdentifySpec {
    pub env: EnvName,
    pub methods: Vec<Method>,
    pub envs: usize,
    pub faults: Vec<Fault>,
    pub seconds: f32,
    pub seed: u64,
    pub noise: SensorNoise,
    /// σ of the noisy oracle, × R0 (the study's 0.5).
    pub oracle_sigma: f32,
    pub ukf: UkfConfig,
    pub pf: PfConfig,
    /// Envs whose estimates go to the per-step CSV.
    pub record_envs: usize,
    /// Assist: the preset ξ is drawn from.
    pub impairment: Impairment,
    /// Assist: sensor noise of the pose tracker and the force sensor.
    pub assist_noise: AssistNoise,
    pub assist_ukf: AssistUkfConfig,
    pub assist_pf: AssistPfConfig,
    /// Assist: probability per step that a human joint's excitation reverses.
    pub excitation_flip: f32,
    /// Assist: the excitation's magnitude, in action units (1: 0.05 rad per step).
    pub excitation_amp: f32,
    /// The search-parameter model (method spm).
    #[cfg(feature = "learn")]
    pub spm: crate::sysid::spm::SpmConfig,
}

impl Default for IdentifySpec {
    fn default() -> Self {
        Self {
            env: EnvName::Octorotor,
            methods: vec![Method::Ukf],
            envs: 1024,
            faults: Vec::new(),
            seconds: 5.0,
            seed: 0,
            noise: SensorNoise {
                w: 2.0,
                v: 0.0,
                i: 0.0,
            },
            oracle_sigma: 0.5,
            ukf: UkfConfig::default(),
            pf: PfConfig::default(),
            record_envs: 16,
            impairment: Impairment::General,
            assist_noise: AssistNoise::default(),
            assist_ukf: AssistUkfConfig::default(),
            assist_pf: AssistPfConfig::default(),
            excitation_flip: 0.1,
            excitation_amp: 1.0,
            #[cfg(feature = "learn")]
            spm: crate::sysid::spm::SpmConfig::default(),
        }
    }
}

/// A tolerance on an estimate's error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tol {
    /// A fraction of |truth|.
    Rel(f32),
    /// In the parameter's unit.
    Abs(f32),
}

impl Tol {
    pub fn holds(self, err: f32, truth: f32) -> bool {
        match self {
            Tol::Rel(f) => err.abs() <= f * truth.abs(),
            Tol::Abs(b) => err.abs() <= b,
        }
    }
    /// |err| in units of the tolerance.
    pub fn ratio(self, err: f32, truth: f32) -> f32 {
        match self {
            Tol::Rel(f) => err.abs() / (f * truth.abs()).max(1e-12),
            Tol::Abs(b) => err.abs() / b,
        }
    }
    pub fn describe(self) -> String {
        match self {
            Tol::Rel(f) => format!("{} % of the truth", 100.0 * f),
            Tol::Abs(b) => format!("{}", (b as f64 * 1e4).round() / 1e4),
        }
    }
}

/// The bands one parameter is judged by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bands {
    /// Settled once 95 % of envs stay inside it.
    pub settle: Tol,
    /// The accuracy target at the end.
    pub target: Tol,
}

/// Octorotor: settled within 5 % of R, the target 3 %.
pub const OCTO_BANDS: Bands = Bands {
    settle: Tol::Rel(SETTLE_BAND),
    target: Tol::Rel(0.03),
};

/// How well one parameter was identified.
#[derive(Clone, Debug, Serialize)]
pub struct ParamScore {
    /// RMSE over envs at the end, in the parameter's unit (× R0).
    pub rmse: f32,
    /// RMSE / mean |truth|.
    pub rel_rmse: f32,
    /// First record time (s, every 0.1 s) from which at least 95 % of envs stay within the
    /// settling band of the truth; None if they never do.
    pub settle_time: Option<f32>,
    /// The settling band (octorotor: 5 % of the truth; assist: absolute).
    pub settle_band: String,
    /// Share of envs within the target band of the truth at the end.
    pub within_band: f32,
    /// The target band (octorotor: 3 % of the truth; assist: the RMSE targets).
    pub band: String,
}

/// One method's run (one JSON line).
#[derive(Clone, Debug, Serialize)]
pub struct IdentifySummary {
    pub env: String,
    pub method: Method,
    pub envs: usize,
    pub seconds: f32,
    pub adapter: String,
    /// Filtered env-steps per second of wall time (the flight and the filter together).
    pub updates_per_s: f64,
    pub wall_s: f64,
    pub env_steps: u64,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<Fault>,
    /// Assist: the impairment preset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub impairment: Option<String>,
    pub params: BTreeMap<String, ParamScore>,
    /// Assist: the scores split by whether the parameter could be seen (see
    /// [`crate::app::identify_assist`]).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub observability: BTreeMap<String, crate::app::identify_assist::Observability>,
    /// SPM: its settings and training (windows, Adam steps, loss, held-out accuracy, s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub training: Option<serde_json::Value>,
}

/// One method's estimates over time.
pub struct MethodRun {
    pub summary: IdentifySummary,
    /// Record times, s.
    pub times: Vec<f32>,
    /// Per record: the estimate and the truth `[N, 8]`.
    pub estimates: Vec<Estimate>,
    pub truth: Vec<Vec<f32>>,
}

/// All methods, and env 0's raw measurement rows (every control step).
pub struct Identification {
    pub env: EnvName,
    pub runs: Vec<MethodRun>,
    /// Names of the measured signals (the columns after `time`).
    pub measure_names: Vec<String>,
    /// Seconds between two measurement rows.
    pub measure_dt: f32,
    pub env0_rows: Vec<Vec<f32>>,
    /// Each parameter's bands, in the estimates' order.
    pub bands: Vec<Bands>,
}

impl IdentifySpec {
    pub fn validate(&self) -> Result<()> {
        match self.env {
            EnvName::Octorotor => {}
            EnvName::Assist => {
                if !self.faults.is_empty() {
                    return Err(Error::config(
                        "fault",
                        "faults are motor faults of the octorotor; assist draws its impairments from --impairment",
                    ));
                }
                self.assist_noise.validate()?;
                self.assist_ukf.validate()?;
                self.assist_pf.validate()?;
                if !(self.excitation_flip.is_finite()
                    && (0.0..=1.0).contains(&self.excitation_flip))
                {
                    return Err(Error::config(
                        "excitation_flip",
                        format!("{} is not a probability", self.excitation_flip),
                    ));
                }
                if !(self.excitation_amp.is_finite() && (0.0..=1.0).contains(&self.excitation_amp))
                {
                    return Err(Error::config(
                        "excitation_amp",
                        format!("{} is outside the action range [0, 1]", self.excitation_amp),
                    ));
                }
            }
            other => {
                return Err(Error::config(
                    "env",
                    format!(
                        "identify supports octorotor and assist, not {}",
                        other.as_str()
                    ),
                ))
            }
        }
        #[cfg(not(feature = "learn"))]
        if self.methods.contains(&Method::Spm) {
            return Err(Error::config(
                "method",
                "spm is a burn network: it needs a build with --features learn",
            ));
        }
        #[cfg(feature = "learn")]
        if self.methods.contains(&Method::Spm) {
            self.spm.validate()?;
        }
        if self.methods.is_empty() {
            return Err(Error::config("method", "name at least one method"));
        }
        if self.envs == 0 {
            return Err(Error::InvalidSize {
                n: 0,
                msg: "identify needs at least one env".into(),
            });
        }
        if !self.seconds.is_finite() || self.seconds < 0.01 {
            return Err(Error::config(
                "seconds",
                format!("{} s is not a flight length (≥ 0.01 s)", self.seconds),
            ));
        }
        check_faults(&self.faults, self.seconds)?;
        self.noise.validate()?;
        crate::sysid::check_sigma("oracle sigma", self.oracle_sigma)?;
        self.ukf.validate()?;
        self.pf.validate()
    }

    fn config(&self) -> OctoConfig {
        OctoConfig {
            decision: Decision::Every(1),
            // Longer than the flight, so no env resets (and redraws ξ) at its end.
            episode_seconds: self.seconds + 1.0,
            // Identification watches the flight, it does not judge it: no termination.
            term_dist: 1e6,
            ..OctoConfig::default()
        }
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

/// Makes method `method`'s estimator for a batch (the drivers call it once per method).
pub(crate) type MakeEstimator<'a> =
    dyn Fn(Method, &mut dyn VecEnv) -> Result<Box<dyn Estimator>> + 'a;

/// The parameters identified, by env.
pub fn param_names(env: EnvName) -> Vec<String> {
    match env {
        EnvName::Assist => crate::sysid::assist::model::NAMES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        EnvName::Octorotor => crate::sysid::octorotor::model::resistance_names(),
        EnvName::Pendulum | EnvName::Dummy => Vec::new(),
    }
}

/// The SPM's search ranges (lo, hi, logarithmic), by env, in the order of
/// [`param_names`]: the octorotor's resistances over 0.5–11 × R0 in ln (the faults' 1–10
/// and some margin), the assist presets' supports (strength 0–1.1, limit scale 0.05–1,
/// tremor ±0.36 rad ≈ ±20.6°).
pub fn spm_ranges(env: EnvName) -> Vec<(f32, f32, bool)> {
    match env {
        EnvName::Assist => vec![
            (0.0, 1.1, false),
            (0.05, 1.0, false),
            (-0.36, 0.36, false),
            (-0.36, 0.36, false),
            (-0.36, 0.36, false),
        ],
        EnvName::Octorotor => vec![(0.5, 11.0, true); 8],
        EnvName::Pendulum | EnvName::Dummy => Vec::new(),
    }
}

fn make_estimator(
    spec: &IdentifySpec,
    method: Method,
    env: &mut dyn VecEnv,
    cfg: &OctoConfig,
) -> Result<Box<dyn Estimator>> {
    let names = param_names(EnvName::Octorotor);
    let names: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
    Ok(match method {
        Method::Oracle => Box::new(Oracle::new(env, &names, 0.0, spec.seed, 0)?),
        Method::Noisy => Box::new(Oracle::new(env, &names, spec.oracle_sigma, spec.seed, 0)?),
        Method::Ukf => Box::new(Ukf::new(env, cfg, spec.ukf.clone(), spec.noise)?),
        Method::Pf => Box::new(Pf::new(
            env,
            cfg,
            spec.pf.clone(),
            spec.noise,
            spec.seed,
            0,
        )?),
        Method::Spm => unreachable!("the SPM is made by identify"),
    })
}

/// Runs every method of `spec` on `backend` (the SPM trained first, on envs of its own).
pub fn identify(spec: &IdentifySpec, backend: &Backend, keep_env0: bool) -> Result<Identification> {
    spec.validate()?;
    #[cfg(feature = "learn")]
    let spm = if spec.methods.contains(&Method::Spm) {
        Some(train_spm(spec, backend)?)
    } else {
        None
    };
    let make = |method: Method, env: &mut dyn VecEnv| -> Result<Box<dyn Estimator>> {
        #[cfg(feature = "learn")]
        if method == Method::Spm {
            let model = spm.clone().expect("trained above");
            return Ok(Box::new(crate::sysid::spm::Spm::new(env, model)?));
        }
        match spec.env {
            EnvName::Assist => crate::app::identify_assist::make_estimator(spec, method, env),
            EnvName::Octorotor | EnvName::Pendulum | EnvName::Dummy => {
                make_estimator(spec, method, env, &spec.config())
            }
        }
    };
    #[cfg_attr(not(feature = "learn"), allow(unused_mut))]
    let mut id = run(spec, backend, keep_env0, &make)?;
    #[cfg(feature = "learn")]
    if let Some(model) = &spm {
        for r in id
            .runs
            .iter_mut()
            .filter(|r| r.summary.method == Method::Spm)
        {
            r.summary.training = Some(serde_json::json!({
                "config": model.cfg,
                "result": model.training,
            }));
        }
    }
    Ok(id)
}

/// Trains the SPM of `spec` on `spec.spm.train_envs` envs of the same driver (same
/// faults or impairment preset) on another seed.
#[cfg(feature = "learn")]
pub(crate) fn train_spm(
    spec: &IdentifySpec,
    backend: &Backend,
) -> Result<std::rc::Rc<crate::sysid::spm::SpmModel>> {
    use crate::sysid::spm::{Collector, Searched, SpmModel};
    let train = IdentifySpec {
        methods: vec![Method::Spm],
        envs: spec.spm.train_envs,
        seed: spec.seed ^ 0x5b3_7a1e_u64,
        ..spec.clone()
    };
    let names = param_names(spec.env);
    let names: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
    let ranges = spm_ranges(spec.env);
    let data = std::cell::RefCell::new(None);
    let signals = std::cell::Cell::new(0);
    let collect = |_: Method, env: &mut dyn VecEnv| -> Result<Box<dyn Estimator>> {
        let searched = Searched::of(env, &names, &ranges)?;
        let c = Collector::new(env, searched.clone(), &spec.spm);
        *data.borrow_mut() = Some((c.data.clone(), searched));
        signals.set(env.spec().measure_dim());
        Ok(Box::new(c))
    };
    run(&train, backend, false, &collect)?;
    let (set, searched) = data.into_inner().expect("the driver made the collector");
    let set = set.borrow();
    Ok(std::rc::Rc::new(SpmModel::train(
        &set,
        signals.get(),
        searched,
        spec.spm.clone(),
    )?))
}

/// Runs every method of `spec` with the estimators `make` makes.
pub(crate) fn run(
    spec: &IdentifySpec,
    backend: &Backend,
    keep_env0: bool,
    make: &MakeEstimator,
) -> Result<Identification> {
    if spec.env == EnvName::Assist {
        return crate::app::identify_assist::identify(spec, backend, keep_env0, make);
    }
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
        let cfg = spec.config();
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

/// Per parameter: end RMSE, relative RMSE, settling time, share within the target band.
pub(crate) fn score(
    times: &[f32],
    est: &[Estimate],
    truth: &[Vec<f32>],
    bands: &[Bands],
) -> BTreeMap<String, ParamScore> {
    let mut out = BTreeMap::new();
    let Some(last) = est.last() else {
        return out;
    };
    let (n, d) = (last.n, last.dim());
    for (j, name) in last.names.iter().enumerate() {
        let tr = truth.last().unwrap();
        let (mut se, mut abs_t, mut within) = (0.0f64, 0.0f64, 0usize);
        for e in 0..n {
            let err = last.mean[e * d + j] - tr[e * d + j];
            se += (err as f64).powi(2);
            abs_t += tr[e * d + j].abs() as f64;
            within += bands[j].target.holds(err, tr[e * d + j]) as usize;
        }
        let rmse = (se / n as f64).sqrt() as f32;
        // Settled from the record after the last one with too few envs inside the band.
        let inside = |k: usize| {
            let c = (0..n)
                .filter(|&e| {
                    let i = e * d + j;
                    bands[j]
                        .settle
                        .holds(est[k].mean[i] - truth[k][i], truth[k][i])
                })
                .count();
            c as f32 >= SETTLE_SHARE * n as f32
        };
        let settle_time = match (0..est.len()).rev().find(|&k| !inside(k)) {
            None => Some(0.0),
            Some(k) if k + 1 < est.len() => Some(times[k + 1]),
            Some(_) => None,
        };
        out.insert(
            name.clone(),
            ParamScore {
                rmse,
                rel_rmse: rmse / (abs_t / n as f64).max(1e-12) as f32,
                settle_time,
                settle_band: bands[j].settle.describe(),
                within_band: within as f32 / n as f32,
                band: bands[j].target.describe(),
            },
        );
    }
    out
}

/// Quantile `q` of `v` (sorted copy, nearest rank).
fn quantile(v: &mut [f32], q: f32) -> f32 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f32 * q).round() as usize]
}

impl Identification {
    /// Writes `summary.json`, `estimates.csv` (the first `record_envs` envs),
    /// `measurements_env0.csv` and the convergence figures into `dir`: octorotor
    /// `convergence.{png,svg}` (worst rotor per env), assist `convergence_<param>.{png,svg}`.
    pub fn write(&self, dir: &Path, record_envs: usize) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
        let summaries: Vec<&IdentifySummary> = self.runs.iter().map(|r| &r.summary).collect();
        write_json(&dir.join("summary.json"), &summaries)?;
        let mut csv = Csv::new(&["time", "method", "env", "param", "truth", "estimate", "std"])?;
        for r in &self.runs {
            for (k, est) in r.estimates.iter().enumerate() {
                for e in 0..est.n.min(record_envs) {
                    for (j, name) in est.names.iter().enumerate() {
                        let i = e * est.dim() + j;
                        csv.row([
                            format!("{:.2}", r.times[k]),
                            r.summary.method.to_string(),
                            e.to_string(),
                            name.clone(),
                            r.truth[k][i].to_string(),
                            est.mean[i].to_string(),
                            est.std[i].to_string(),
                        ])?;
                    }
                }
            }
        }
        csv.save(&dir.join("estimates.csv"))?;
        let header: Vec<&str> = std::iter::once("time")
            .chain(self.measure_names.iter().map(|s| s.as_str()))
            .collect();
        let mut m = Csv::new(&header)?;
        for (t, row) in self.env0_rows.iter().enumerate() {
            m.row(
                std::iter::once(format!("{:.2}", (t + 1) as f32 * self.measure_dt))
                    .chain(row.iter().map(|v| v.to_string())),
            )?;
        }
        m.save(&dir.join("measurements_env0.csv"))?;
        match self.env {
            EnvName::Assist => {
                let names = self.runs.first().map(|r| r.estimates[0].names.clone());
                for (j, name) in names.unwrap_or_default().iter().enumerate() {
                    let band = self.bands[j].target;
                    let series = self.convergence_series(|est, truth, e| {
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
            }
            EnvName::Octorotor | EnvName::Pendulum | EnvName::Dummy => {
                // Per env, the worst rotor's relative error (the faulted one, once faulted).
                let series = self.convergence_series(|est, truth, e| {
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
            }
        }
        Ok(())
    }

    /// Per method, the median and the 10 % and 90 % quantiles over envs of `err(estimate,
    /// truth, env)` at each record, for a log axis (a 1000 % transient and a 0.5 % steady
    /// state in one figure), floored at 0.001 (an exact estimate has no logarithm).
    fn convergence_series(&self, err: impl Fn(&Estimate, &[f32], usize) -> f32) -> Vec<Series> {
        let mut series = Vec::new();
        for (mi, r) in self.runs.iter().enumerate() {
            let (mut med, mut lo, mut hi) = (Vec::new(), Vec::new(), Vec::new());
            for (k, est) in r.estimates.iter().enumerate() {
                let mut v: Vec<f32> = (0..est.n).map(|e| err(est, &r.truth[k], e)).collect();
                let t = r.times[k] as f64;
                let mut at = |q: f32| quantile(&mut v, q).max(1e-3) as f64;
                med.push((t, at(0.5)));
                lo.push((t, at(0.1)));
                hi.push((t, at(0.9)));
            }
            // One colour per method: the median solid, the 10 % and 90 % quantiles dashed.
            let name = r.summary.method.to_string();
            let mut s = Series::new(format!("{name} median"), med);
            s.color = Some(mi);
            series.push(s);
            for (q, pts) in [("10 %", lo), ("90 %", hi)] {
                let mut s = Series::new(format!("{name} {q}"), pts);
                s.dashed = true;
                s.color = Some(mi);
                series.push(s);
            }
        }
        series
    }
}
