//! The fault-tolerant octorotor study (docs/envs/octorotor.md §5–7): controllers that set
//! the four position-loop gains (the fixed nominal gains, or a learned policy that sees the
//! estimated resistances) evaluated over single faults, a fault-size sweep, dual faults and
//! noisy estimates, 100 episodes per condition.

use serde::{Deserialize, Serialize};

use crate::engine::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::envs::octorotor::{
    Decision, OctoConfig, Octorotor, Reference, NOMINAL_GAINS, R0, TRACE_DIM,
};
use crate::error::{Error, Result};
use crate::randomize::Dist;
use crate::sysid::octorotor::model::{resistance_names, SensorNoise};
use crate::sysid::octorotor::pf::{Pf, PfConfig};
use crate::sysid::octorotor::ukf::{Ukf, UkfConfig};
use crate::sysid::oracle::Oracle;
use crate::sysid::{Estimator, Method};

/// The study's robustness test: R̂ ~ Normal(R, 0.5·R0).
pub const NOISE_SIGMA: f32 = 0.5;

/// When the fault of an onset condition appears, s (the vehicle is near the target then).
pub const ONSET_SECONDS: f32 = 5.0;

/// Under an onset condition a controller that decides once per episode keeps its first
/// gains but is stepped this many control steps at a time (so the fault lands on time).
const ONSET_EVERY: u32 = 50;

/// Sensor noise the online estimators see in the study (σ_ω = 2 rad/s).
pub const SENSORS: SensorNoise = SensorNoise {
    w: 2.0,
    v: 0.0,
    i: 0.0,
};

/// The textbook settling band: ±2 % of the step around x's final value.
pub const SETTLE_2PCT: f32 = 0.02;

/// Something that sets the four gains from the observation, for a whole batch at once.
pub trait GainPolicy {
    /// `nominal`, `hybrid_episode` or `hybrid_scheduled`.
    fn name(&self) -> &str;
    /// How often it acts.
    fn decision(&self) -> Decision;
    /// Whether it needs the tracking error in the observation.
    fn obs_error(&self) -> bool;
    /// Gains `[N, 4]` (Kpx, Kdx, Kpy, Kdy) for observations `[N, obs_dim]`.
    fn act(&mut self, obs: &[f32], obs_dim: usize) -> Result<Vec<f32>>;
}

/// A fingerprint of what a controller does: the gains it gives on a fixed set of probe
/// observations (healthy, motor 3 at 3× and 8×, motors 5/6 at 4×/8×; tracking errors 0 and
/// 1 m), as the FNV-1a of their bits.
pub fn identity(policy: &mut dyn GainPolicy) -> Result<String> {
    let od = if policy.obs_error() { 11 } else { 8 };
    let faults: [&[(usize, f32)]; 4] = [&[], &[(2, 3.0)], &[(2, 8.0)], &[(4, 4.0), (5, 8.0)]];
    let mut obs = Vec::new();
    for f in faults {
        for err in [0.0f32, 1.0] {
            let mut row = vec![R0; od];
            for &(j, k) in f {
                row[j] = k * R0;
            }
            for x in row.iter_mut().skip(8) {
                *x = err;
            }
            obs.extend(row);
        }
    }
    let gains = policy.act(&obs, od)?;
    let bits: Vec<u8> = gains
        .iter()
        .flat_map(|g| g.to_bits().to_le_bytes())
        .collect();
    Ok(format!(
        "{}_{}",
        policy.name(),
        crate::hash::fnv1a_hex(&[&bits])
    ))
}

/// The fixed nominal controller of the study.
pub struct Nominal;

impl GainPolicy for Nominal {
    fn name(&self) -> &str {
        "nominal"
    }
    fn decision(&self) -> Decision {
        Decision::Episode
    }
    fn obs_error(&self) -> bool {
        false
    }
    fn act(&mut self, obs: &[f32], obs_dim: usize) -> Result<Vec<f32>> {
        Ok(NOMINAL_GAINS.repeat(obs.len() / obs_dim))
    }
}

/// One evaluation condition: resistance multipliers per rotor and the estimate's noise.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Condition {
    /// e.g. `motor3_8x`, `motor3_8x_noisy`, `dual_4x_6x`.
    pub name: String,
    /// `none`, `single` (motor 3) or `dual` (motors 5 and 6).
    pub family: String,
    pub mult: [f32; 8],
    /// The swept fault size (×R0): motor 3's, or motor 6's in the dual family.
    pub fault: f32,
    /// Noise on R̂, ×R0.
    pub noise: f32,
    /// When the fault appears, s (0: from the start).
    #[serde(default)]
    pub onset: f32,
}

fn fmt_mult(k: f32) -> String {
    let s = format!("{k:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    format!("{s}x")
}

impl Condition {
    pub fn none(noise: f32) -> Self {
        Self::build("none".into(), "none", [1.0; 8], 1.0, noise)
    }

    /// Motor 3 at `k`·R0.
    pub fn single(k: f32, noise: f32) -> Self {
        let mut mult = [1.0; 8];
        mult[2] = k;
        Self::build(format!("motor3_{}", fmt_mult(k)), "single", mult, k, noise)
    }

    /// Motor 5 at `k5`·R0 and motor 6 at `k6`·R0.
    pub fn dual(k5: f32, k6: f32, noise: f32) -> Self {
        let mut mult = [1.0; 8];
        mult[4] = k5;
        mult[5] = k6;
        Self::build(
            format!("dual_{}_{}", fmt_mult(k5), fmt_mult(k6)),
            "dual",
            mult,
            k6,
            noise,
        )
    }

    fn build(name: String, family: &str, mult: [f32; 8], fault: f32, noise: f32) -> Self {
        let name = if noise > 0.0 {
            format!("{name}_noisy")
        } else {
            name
        };
        Self {
            name,
            family: family.into(),
            mult,
            fault,
            noise,
            onset: 0.0,
        }
    }

    /// The same fault appearing mid-flight at `at` s (family `onset`).
    pub fn at(self, at: f32) -> Self {
        Self {
            name: format!("{}_at{at}s", self.name),
            family: "onset".into(),
            onset: at,
            ..self
        }
    }

    /// The octorotor configuration of this condition for `policy`.
    pub fn config(&self, decision: Decision, obs_error: bool) -> Result<OctoConfig> {
        let mut cfg = OctoConfig {
            decision,
            obs_error,
            ..OctoConfig::default()
        };
        for (i, k) in self.mult.iter().enumerate() {
            // An onset condition starts healthy; the fault arrives by set_xi.
            let k = if self.onset > 0.0 { 1.0 } else { *k };
            cfg.params
                .set(&format!("r{}", i + 1), Dist::Fixed { value: k })?;
        }
        Ok(cfg)
    }
}

/// The fault sizes of the sweep: 1×…10× R0, dense above 6.25× where the speed loop stops
/// compensating a hover command.
pub fn sweep_sizes(quick: bool) -> Vec<f32> {
    if quick {
        vec![1.0, 4.0, 6.0, 6.5, 7.0, 7.5, 8.0, 9.0, 10.0]
    } else {
        let mut v = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        v.extend((0..=15).map(|i| 6.25 + 0.25 * i as f32)); // 6.25 … 10.0
        v
    }
}

/// Every condition of the study: no fault, the single motor-3 sweep (with the study's 3×,
/// 1.7 Ω and 1.9 Ω points), the dual sweep with motor 5 at 4×, each with exact and noisy R̂.
pub fn conditions(quick: bool) -> Vec<Condition> {
    let mut singles = sweep_sizes(quick);
    for k in [0.7 / R0, 1.7 / R0, 1.9 / R0, 8.0] {
        if !singles.iter().any(|s| (s - k).abs() < 1e-3) {
            singles.push(k);
        }
    }
    singles.sort_by(f32::total_cmp);
    let mut out = Vec::new();
    for noise in [0.0, NOISE_SIGMA] {
        out.push(Condition::none(noise));
        out.extend(singles.iter().map(|&k| Condition::single(k, noise)));
        out.extend(
            sweep_sizes(quick)
                .iter()
                .map(|&k| Condition::dual(4.0, k, noise)),
        );
    }
    out
}

/// The mid-flight faults: motor 3 at 3× and 8×, and motors 5/6 at 4×/6×, from t = 5 s.
pub fn onset_conditions() -> Vec<Condition> {
    vec![
        Condition::single(3.0, 0.0).at(ONSET_SECONDS),
        Condition::single(8.0, 0.0).at(ONSET_SECONDS),
        Condition::dual(4.0, 6.0, 0.0).at(ONSET_SECONDS),
    ]
}

/// One evaluation episode.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpisodeRow {
    pub condition: String,
    pub controller: String,
    pub episode: usize,
    pub seed: u64,
    pub tracking_error: f32,
    #[serde(rename = "return")]
    pub ret: f32,
    pub x_settling_time: Option<f32>,
    pub terminated: bool,
    pub gains: [f32; 4],
    /// What told the controller R̂: `oracle` (the true R, noisy in `_noisy` conditions),
    /// `ukf`, `pf`, or `none` (the nominal controller ignores it).
    #[serde(default = "oracle_name")]
    pub estimator: String,
    /// Textbook settling time: x stays within ±2 % of the step around its final value
    /// from then on, s (None if the episode terminated).
    #[serde(default)]
    pub x_settle_2pct: Option<f32>,
    /// Overshoot of x beyond its final value, % of the step.
    #[serde(default)]
    pub x_overshoot_pct: f32,
}

fn oracle_name() -> String {
    "oracle".into()
}

/// Textbook step-response figures of one x(t): (settling time, overshoot %) with the band
/// ±`SETTLE_2PCT`·step around the final value; `dt` between samples (the first at `dt`).
pub fn step_response(x: &[f32], step: f32, dt: f32) -> (Option<f32>, f32) {
    let Some(&xf) = x.last() else {
        return (None, 0.0);
    };
    let band = SETTLE_2PCT * step.abs();
    let settle = match x.iter().rposition(|v| (v - xf).abs() > band) {
        None => 0.0,
        Some(k) => (k + 2) as f32 * dt,
    };
    let peak = x.iter().copied().fold(f32::MIN, f32::max);
    let over = if step.abs() > 0.0 {
        100.0 * (peak - xf).max(0.0) / step.abs()
    } else {
        0.0
    };
    (Some(settle), over)
}

/// x(t), y(t) of one flight.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Trajectory {
    pub condition: String,
    pub controller: String,
    pub t: Vec<f32>,
    pub x: Vec<f32>,
    pub y: Vec<f32>,
}

/// Flies `episodes` episodes of `cond` under `policy` in one batch (one env per episode),
/// the controller told the env's own R̂, and records env 0's trajectory.
pub fn evaluate(
    backend: &Backend,
    policy: &mut dyn GainPolicy,
    cond: &Condition,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<EpisodeRow>, Trajectory)> {
    evaluate_with(backend, policy, cond, Method::Oracle, episodes, seed)
}

/// As [`evaluate`], with R̂ from `estimator`, written into the observation at every
/// decision: `Oracle` (and `Noisy`) tell the true R plus the condition's noise
/// (`sysid::oracle`, Normal(R, σ·R0) drawn once per env and episode); `Ukf` and `Pf` run
/// online on the recorded rotor speeds and voltages (σ_ω = 2 rad/s). An onset condition's
/// fault is set mid-flight with `set_xi`.
pub fn evaluate_with(
    backend: &Backend,
    policy: &mut dyn GainPolicy,
    cond: &Condition,
    estimator: Method,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<EpisodeRow>, Trajectory)> {
    if estimator == Method::Spm {
        return Err(Error::config(
            "estimator",
            "the FTC study feeds R̂ from the oracle, the UKF or the particle filter, not the SPM",
        ));
    }
    let once = matches!(policy.decision(), Decision::Episode);
    let online = matches!(estimator, Method::Ukf | Method::Pf);
    // Onset faults and online estimates need the flight cut into decisions.
    let decision = match policy.decision() {
        Decision::Episode if cond.onset > 0.0 || online => Decision::Every(ONSET_EVERY),
        d => d,
    };
    let cfg = cond.config(decision, policy.obs_error())?;
    let step_x = match &cfg.reference {
        Reference::Step(g) => g[0],
        _ => 0.0,
    };
    let dt = cfg.dt;
    let model = Octorotor::new(cfg.clone())?;
    let max_steps = model.config.max_steps() as usize;
    let per_call = match decision {
        Decision::Episode => max_steps,
        Decision::Every(m) => m as usize,
    };
    let onset_step = (cond.onset / dt).round() as usize;
    if cond.onset > 0.0 && (!onset_step.is_multiple_of(per_call) || onset_step >= max_steps) {
        return Err(Error::config(
            "onset",
            format!(
                "a fault at {} s must fall inside the flight on a decision boundary (every {per_call} steps)",
                cond.onset
            ),
        ));
    }
    // On a wgpu batch the UKF runs inside the step kernel and needs no recorded rows.
    let filter = match estimator {
        Method::Ukf => Ukf::fused_filter_for(backend, &cfg, &UkfConfig::default(), SENSORS)?,
        _ => None,
    };
    let record = online && filter.is_none();
    let opts = RunnerOptions {
        trace_envs: episodes,
        trace_steps: per_call,
        filter,
        measure_steps: if record { per_call } else { 0 },
        measure_sigma: if online {
            SENSORS.measure_sigma()
        } else {
            Vec::new()
        },
        ..RunnerOptions::default()
    };
    let mut env: Box<dyn VecEnv> = make_vec_env(model, episodes, backend, opts)?;
    let od = env.spec().obs_dim();
    let mut obs = env.reset(seed)?;
    let mut est: Option<Box<dyn Estimator>> = match estimator {
        Method::Ukf => Some(Box::new(Ukf::new(
            env.as_mut(),
            &cfg,
            UkfConfig::default(),
            SENSORS,
        )?)),
        Method::Pf => Some(Box::new(Pf::new(
            env.as_mut(),
            &cfg,
            PfConfig::default(),
            SENSORS,
            seed,
            0,
        )?)),
        Method::Oracle | Method::Noisy => {
            let names = resistance_names();
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            Some(Box::new(Oracle::new(
                env.as_ref(),
                &names,
                cond.noise,
                seed,
                0,
            )?))
        }
        Method::Spm => None,
    };
    let est_name = if policy.name() == "nominal" {
        "none".to_string()
    } else {
        estimator.to_string()
    };
    let mut rows: Vec<Option<EpisodeRow>> = vec![None; episodes];
    let mut first_gains: Vec<[f32; 4]> = Vec::new();
    let mut held: Option<Vec<f32>> = None;
    let mut xs: Vec<Vec<f32>> = vec![Vec::new(); episodes];
    let mut y0: Vec<f32> = Vec::new();
    let mut traj = Trajectory {
        condition: cond.name.clone(),
        controller: policy.name().to_string(),
        ..Default::default()
    };
    for call in 0..max_steps.div_ceil(per_call) + 1 {
        if cond.onset > 0.0 && call * per_call == onset_step {
            let p = env.spec().num_params();
            let mut xi = env.xi()?;
            for e in 0..episodes {
                xi[e * p..e * p + 8].copy_from_slice(&cond.mult);
            }
            env.set_xi(&(0..episodes).collect::<Vec<_>>(), &xi)?;
        }
        if let Some(f) = est.as_mut() {
            let r = f.estimate(env.as_mut())?;
            for e in 0..episodes {
                for j in 0..8 {
                    obs[e * od + j] = r.mean[e * 8 + j] * R0;
                }
            }
        }
        let gains = match (&held, once) {
            (Some(g), true) => g.clone(),
            _ => policy.act(&obs, od)?,
        };
        if call == 0 {
            first_gains = gains.chunks(4).map(|g| [g[0], g[1], g[2], g[3]]).collect();
            held = Some(gains.clone());
        }
        let batch = env.step(&gains)?;
        if let Some(f) = est.as_mut() {
            f.update(env.as_mut(), per_call)?;
        }
        let trace = env.trace()?;
        for (e, x) in xs.iter_mut().enumerate() {
            if rows[e].is_none() {
                x.extend((0..per_call).map(|t| trace[(t * episodes + e) * TRACE_DIM + 1]));
            }
        }
        if rows[0].is_none() {
            y0.extend((0..per_call).map(|t| trace[t * episodes * TRACE_DIM + 2]));
        }
        let mut ended = Vec::new();
        for end in &batch.ended {
            ended.push(end.env);
            if rows[end.env].is_some() {
                continue;
            }
            let x = &mut xs[end.env];
            x.truncate(end.inner_steps as usize);
            let (settle, over) = step_response(x, step_x, dt);
            rows[end.env] = Some(EpisodeRow {
                condition: cond.name.clone(),
                controller: policy.name().to_string(),
                episode: end.env,
                seed,
                tracking_error: end.metric_sum / end.inner_steps.max(1) as f32,
                ret: end.episode_return,
                x_settling_time: (end.aux >= 0.0).then_some(end.aux),
                terminated: end.terminated,
                gains: first_gains[end.env],
                estimator: est_name.clone(),
                x_settle_2pct: if end.terminated { None } else { settle },
                x_overshoot_pct: over,
            });
            if end.env == 0 {
                traj.t = (1..=x.len()).map(|k| k as f32 * dt).collect();
                traj.x = x.clone();
                y0.truncate(x.len());
                traj.y = y0.clone();
            }
        }
        if let Some(f) = est.as_mut() {
            f.reset(&ended)?;
        }
        obs = batch.obs;
        if rows.iter().all(Option::is_some) {
            break;
        }
    }
    let rows = rows
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::EpisodeDidNotEnd {
            what: format!("{} under {}", policy.name(), cond.name),
            steps: max_steps as u64,
        })?;
    Ok((rows, traj))
}

/// Mean ± sd of one (condition, controller).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SummaryRow {
    pub condition: String,
    pub family: String,
    pub fault: f32,
    pub noise: f32,
    pub controller: String,
    pub episodes: usize,
    pub mean_tracking_error: f64,
    pub std_tracking_error: f64,
    pub mean_return: f64,
    pub std_return: f64,
    /// Mean over the episodes whose x settled (|x − x_ref| < 0.1 m for good); null if none did.
    pub x_settling_time: Option<f64>,
    pub settled_fraction: f64,
    pub terminated_fraction: f64,
    /// What told the controller R̂ (see [`EpisodeRow::estimator`]).
    #[serde(default = "oracle_name")]
    pub estimator: String,
    /// Mean textbook settling time (±2 % of the step around the final x) over the
    /// episodes that did not terminate, s.
    #[serde(default)]
    pub x_settle_2pct: Option<f64>,
    /// Mean overshoot of x beyond its final value, % of the step.
    #[serde(default)]
    pub mean_overshoot_pct: f64,
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

pub fn summarise(cond: &Condition, rows: &[EpisodeRow]) -> SummaryRow {
    let te: Vec<f64> = rows.iter().map(|r| r.tracking_error as f64).collect();
    let ret: Vec<f64> = rows.iter().map(|r| r.ret as f64).collect();
    let settled: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.x_settling_time.map(f64::from))
        .collect();
    let settle2: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.x_settle_2pct.map(f64::from))
        .collect();
    let over: Vec<f64> = rows.iter().map(|r| r.x_overshoot_pct as f64).collect();
    let (mte, ste) = mean_sd(&te);
    let (mr, sr) = mean_sd(&ret);
    let n = rows.len().max(1) as f64;
    SummaryRow {
        condition: cond.name.clone(),
        family: cond.family.clone(),
        fault: cond.fault,
        noise: cond.noise,
        controller: rows
            .first()
            .map(|r| r.controller.clone())
            .unwrap_or_default(),
        episodes: rows.len(),
        mean_tracking_error: mte,
        std_tracking_error: ste,
        mean_return: mr,
        std_return: sr,
        x_settling_time: (!settled.is_empty()).then(|| mean_sd(&settled).0),
        settled_fraction: settled.len() as f64 / n,
        terminated_fraction: rows.iter().filter(|r| r.terminated).count() as f64 / n,
        estimator: rows
            .first()
            .map(|r| r.estimator.clone())
            .unwrap_or_else(oracle_name),
        x_settle_2pct: (!settle2.is_empty()).then(|| mean_sd(&settle2).0),
        mean_overshoot_pct: mean_sd(&over).0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn condition_names_follow_the_study() {
        assert_eq!(Condition::single(8.0, 0.0).name, "motor3_8x");
        assert_eq!(Condition::single(8.0, 0.5).name, "motor3_8x_noisy");
        assert_eq!(Condition::dual(4.0, 6.0, 0.0).name, "dual_4x_6x");
        assert_eq!(Condition::single(6.25, 0.0).name, "motor3_6.25x");
        let all = conditions(false);
        let names: std::collections::BTreeSet<_> = all.iter().map(|c| c.name.clone()).collect();
        assert_eq!(names.len(), all.len(), "names are unique");
        assert!(
            sweep_sizes(false).iter().filter(|k| **k > 6.25).count() >= 12,
            "dense above 6.25×"
        );
    }

    #[test]
    fn step_response_reads_settling_and_overshoot() {
        // x rises to 6 (20 % over a 5 m step), then sits at 5.05 from sample 10 on.
        let mut x: Vec<f32> = (0..5).map(|k| k as f32 * 1.5).collect();
        x.extend([5.5, 5.2, 5.11, 4.9, 5.12]);
        x.extend([5.05; 10]);
        let (settle, over) = step_response(&x, 5.0, 0.01);
        // The last sample outside ±0.1 m of 5.05 is index 8 (4.9): settled from t = 0.10 s.
        assert!((settle.unwrap() - 0.10).abs() < 1e-6, "{settle:?}");
        assert!((over - 100.0 * (6.0 - 5.05) / 5.0).abs() < 1e-3, "{over}");
        assert_eq!(step_response(&[], 5.0, 0.01), (None, 0.0));
    }

    /// The nominal gains, keeping the R̂ it was told.
    struct Told(Vec<f32>);

    impl GainPolicy for Told {
        fn name(&self) -> &str {
            "told"
        }
        fn decision(&self) -> Decision {
            Decision::Episode
        }
        fn obs_error(&self) -> bool {
            false
        }
        fn act(&mut self, obs: &[f32], obs_dim: usize) -> Result<Vec<f32>> {
            self.0
                .extend(obs.chunks(obs_dim).flat_map(|o| o[..8].to_vec()));
            Nominal.act(obs, obs_dim)
        }
    }

    #[test]
    fn a_noisy_condition_tells_the_noisy_oracle_s_estimate() {
        let backend = Backend::Cpu;
        let exact = Condition::single(8.0, 0.0);
        let noisy = Condition::single(8.0, NOISE_SIGMA);
        let truth = |k: usize| if k % 8 == 2 { 8.0 * R0 } else { R0 };
        let mut told = Told(Vec::new());
        evaluate(&backend, &mut told, &exact, 64, 3).unwrap();
        assert!(told.0.iter().enumerate().all(|(k, &r)| r == truth(k)));
        let mut told = Told(Vec::new());
        let (rows, _) = evaluate(&backend, &mut told, &noisy, 64, 3).unwrap();
        assert_eq!(told.0.len(), 64 * 8);
        let err: Vec<f32> = told
            .0
            .iter()
            .enumerate()
            .map(|(k, &r)| (r - truth(k)) / R0)
            .collect();
        let n = err.len() as f32;
        let mean = err.iter().sum::<f32>() / n;
        let sd = (err.iter().map(|e| (e - mean).powi(2)).sum::<f32>() / (n - 1.0)).sqrt();
        // 512 draws of Normal(0, 0.5): the mean within 4 standard errors, the sd within 15 %.
        assert!(mean.abs() < 4.0 * NOISE_SIGMA / n.sqrt(), "mean {mean}");
        assert!((sd - NOISE_SIGMA).abs() < 0.15 * NOISE_SIGMA, "sd {sd}");
        assert!(rows.iter().all(|r| r.estimator == "oracle"));
        // Same seed, same draws.
        let mut again = Told(Vec::new());
        evaluate(&backend, &mut again, &noisy, 64, 3).unwrap();
        assert_eq!(told.0, again.0);
    }

    #[test]
    fn nominal_evaluation_is_deterministic_and_faults_hurt() {
        let backend = Backend::Cpu;
        let (a, _) = evaluate(&backend, &mut Nominal, &Condition::none(0.0), 4, 1).unwrap();
        let (b, traj) = evaluate(
            &backend,
            &mut Nominal,
            &Condition::single(1.7 / R0, 0.0),
            4,
            1,
        )
        .unwrap();
        assert!(a
            .iter()
            .all(|r| (r.tracking_error - a[0].tracking_error).abs() < 1e-6));
        assert!(b[0].tracking_error > a[0].tracking_error + 0.5);
        assert_eq!(traj.t.len(), 2000);
        let max_x = traj.x.iter().copied().fold(f32::MIN, f32::max);
        assert!((max_x - 8.9).abs() < 0.15, "the 1.7 Ω overshoot: {max_x}");
        let s = summarise(&Condition::none(0.0), &a);
        assert_eq!(s.episodes, 4);
        assert!(s.std_tracking_error < 1e-6 && s.x_settling_time.is_some());
    }
}
