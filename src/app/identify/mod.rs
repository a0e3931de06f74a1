//! `paramix identify`: runs one or more identification methods on the signals a batch of
//! envs records and reports how well and how fast each recovers ξ: a one-line JSON summary
//! per method, a per-step CSV of estimates, the raw measurements of env 0 (to replay a
//! filter), and convergence figures.
//!
//! This module is the generic driver: the spec and its checks, the SPM (trained on the
//! env's own driver), the scores and the files. What differs by env is its
//! [`EnvIdentification`], one module per env that identifies, listed in [`IDENTIFYING`]:
//! - [`octorotor`]: flies with the nominal gains, applies faults mid-flight and identifies
//!   R1..R8 from the motor signals.
//! - [`assist`]: the human's impairments in co-optimisation mode, under a random human
//!   excitation.
//!
//! Every method sees the very same episodes (same seed; the estimate does not feed back
//! into what drives the envs).

mod args;
pub mod assist;
pub mod octorotor;

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

pub use self::args::IdentifyArgs;
pub use self::octorotor::{OCTO_BANDS, RECORD_STEPS};
pub use crate::app::fault::{check_faults, fault_step, parse_fault, Fault};
use crate::engine::{Backend, RunnerOptions, VecEnv};
use crate::envs::assist::Impairment;
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::report::plot::Series;
use crate::report::{write_json, Csv};
use crate::sysid::assist::model::AssistNoise;
use crate::sysid::assist::pf::AssistPfConfig;
use crate::sysid::assist::ukf::AssistUkfConfig;
use crate::sysid::octorotor::model::SensorNoise;
use crate::sysid::octorotor::pf::PfConfig;
use crate::sysid::octorotor::ukf::UkfConfig;
use crate::sysid::{Estimate, Estimator, Method};

/// What an env's identification provides to the generic driver and to the CLI.
pub trait EnvIdentification: Sync {
    /// The env identified.
    fn env(&self) -> EnvName;
    /// The parameters identified, in the estimates' order.
    fn param_names(&self) -> Vec<String>;
    /// The SPM's search ranges (lo, hi, logarithmic), in the order of `param_names`.
    fn spm_ranges(&self) -> Vec<(f32, f32, bool)>;
    /// The CLI options only this env takes (refused for the others).
    fn options(&self) -> &'static [&'static str];
    /// σ of the noisy oracle when the CLI is given none, in the parameters' unit.
    fn default_oracle_sigma(&self) -> f32;
    /// Checks what of `spec` is this env's own (before the checks of every spec).
    fn validate(&self, spec: &IdentifySpec) -> Result<()>;
    /// Method `method`'s estimator for a batch: every method but the SPM (which the
    /// driver trains and makes).
    fn estimator(
        &self,
        spec: &IdentifySpec,
        method: Method,
        env: &mut dyn VecEnv,
    ) -> Result<Box<dyn Estimator>>;
    /// Runs every method of `spec` on `backend` with the estimators `make` makes, keeping
    /// env 0's measurement rows with `keep_env0`.
    fn run(
        &self,
        spec: &IdentifySpec,
        backend: &Backend,
        keep_env0: bool,
        make: &MakeEstimator,
    ) -> Result<Identification>;
    /// Writes the convergence figures of `id` into `dir`.
    fn figures(&self, id: &Identification, dir: &Path) -> Result<()>;
    /// The figure files, as the CLI names them.
    fn figure_files(&self) -> &'static str;
    /// A batch of `n` envs of `config` (this env's, as `paramix bench` sets it up) with the
    /// env's UKF at its default settings beside it, as `bench --filter ukf-fused` prices
    /// it: on wgpu fused into the step kernel, else its twin on the rows recorded at every
    /// one of the `k` steps of a dispatch.
    fn bench_ukf(
        &self,
        config: EnvConfig,
        n: usize,
        backend: &Backend,
        opts: RunnerOptions,
        k: usize,
    ) -> Result<(Box<dyn VecEnv>, Box<dyn Estimator>)>;
}

/// The envs that identify.
pub const IDENTIFYING: &[&dyn EnvIdentification] = &[
    &octorotor::OctorotorIdentification,
    &assist::AssistIdentification,
];

/// The identification of env `env`, or an error naming the envs that identify.
pub fn identification(env: EnvName) -> Result<&'static dyn EnvIdentification> {
    IDENTIFYING
        .iter()
        .copied()
        .find(|i| i.env() == env)
        .ok_or_else(|| {
            Error::config(
                "env",
                format!(
                    "identify supports {}, not {}",
                    identifying_envs(),
                    env.as_str()
                ),
            )
        })
}

/// The envs that identify, in words (`octorotor and assist`).
pub fn identifying_envs() -> String {
    let names: Vec<&str> = IDENTIFYING.iter().map(|i| i.env().as_str()).collect();
    match names.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} and {last}", rest.join(", ")),
        _ => names.concat(),
    }
}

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
    /// [`assist`]).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub observability: BTreeMap<String, assist::Observability>,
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
    /// Checks the spec: the env's own checks first, then those of every spec (the
    /// octorotor's faults, noise and filters are fields of every spec).
    pub fn validate(&self) -> Result<()> {
        identification(self.env)?.validate(self)?;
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
}

/// Makes method `method`'s estimator for a batch (the drivers call it once per method).
pub(crate) type MakeEstimator<'a> =
    dyn Fn(Method, &mut dyn VecEnv) -> Result<Box<dyn Estimator>> + 'a;

/// The parameters identified, by env (none for an env that does not identify).
pub fn param_names(env: EnvName) -> Vec<String> {
    identification(env)
        .map(|i| i.param_names())
        .unwrap_or_default()
}

/// The SPM's search ranges (lo, hi, logarithmic), by env, in the order of [`param_names`]
/// (none for an env that does not identify).
pub fn spm_ranges(env: EnvName) -> Vec<(f32, f32, bool)> {
    identification(env)
        .map(|i| i.spm_ranges())
        .unwrap_or_default()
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
        identification(spec.env)?.estimator(spec, method, env)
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
    let id = identification(spec.env)?;
    let names = id.param_names();
    let names: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
    let ranges = id.spm_ranges();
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

/// Runs every method of `spec` with the estimators `make` makes, on its env's driver.
pub(crate) fn run(
    spec: &IdentifySpec,
    backend: &Backend,
    keep_env0: bool,
    make: &MakeEstimator,
) -> Result<Identification> {
    identification(spec.env)?.run(spec, backend, keep_env0, make)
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
    /// `measurements_env0.csv` and the env's convergence figures into `dir` (octorotor
    /// `convergence.{png,svg}`, worst rotor per env; assist `convergence_<param>.{png,svg}`).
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
        identification(self.env)?.figures(self, dir)
    }

    /// Per method, the median and the 10 % and 90 % quantiles over envs of `err(estimate,
    /// truth, env)` at each record, for a log axis (a 1000 % transient and a 0.5 % steady
    /// state in one figure), floored at 0.001 (an exact estimate has no logarithm).
    pub(crate) fn convergence_series(
        &self,
        err: impl Fn(&Estimate, &[f32], usize) -> f32,
    ) -> Vec<Series> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Each env that identifies is found, with as many SPM ranges as parameters; every
    /// other env is refused with the list of those that identify.
    #[test]
    fn the_lookup_finds_the_identifying_envs_and_names_them_for_the_others() {
        for i in IDENTIFYING {
            assert_eq!(identification(i.env()).unwrap().env(), i.env());
            assert_eq!(i.param_names().len(), i.spm_ranges().len());
        }
        let others: Vec<EnvName> = EnvName::ALL
            .iter()
            .copied()
            .filter(|e| IDENTIFYING.iter().all(|i| i.env() != *e))
            .collect();
        assert!(!others.is_empty());
        for e in others {
            let msg = identification(e).err().unwrap().to_string();
            assert_eq!(
                msg,
                format!(
                    "invalid env: identify supports octorotor and assist, not {}",
                    e.as_str()
                )
            );
            assert!(param_names(e).is_empty() && spm_ranges(e).is_empty());
        }
    }
}
