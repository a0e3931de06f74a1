//! The fault-tolerant octorotor study (shared/spec/octorotor.md §5–7): controllers that set
//! the four position-loop gains (the fixed nominal gains, or a learned policy that sees the
//! estimated resistances) evaluated over single faults, a fault-size sweep, dual faults and
//! noisy estimates, 100 episodes per condition.

use serde::{Deserialize, Serialize};

use crate::env::octorotor::{Decision, OctoConfig, Octorotor, NOMINAL_GAINS, R0, TRACE_DIM};
use crate::env::{make_vec_env, Backend, RunnerOptions, VecEnv};
use crate::error::{Error, Result};
use crate::randomize::Dist;

/// The study's robustness test: R̂ ~ Normal(R, 0.5·R0).
pub const NOISE_SIGMA: f32 = 0.5;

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
            cfg.params
                .set(&format!("r{}", i + 1), Dist::Fixed { value: *k })?;
        }
        cfg.params
            .set("rhat_sigma", Dist::Fixed { value: self.noise })?;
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

/// Flies `episodes` episodes of `cond` under `policy` in one batch (one env per episode)
/// and records env 0's trajectory.
pub fn evaluate(
    backend: &Backend,
    policy: &mut dyn GainPolicy,
    cond: &Condition,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<EpisodeRow>, Trajectory)> {
    let cfg = cond.config(policy.decision(), policy.obs_error())?;
    let model = Octorotor::new(cfg)?;
    let max_steps = model.config.max_steps() as usize;
    let per_call = match policy.decision() {
        Decision::Episode => max_steps,
        Decision::Every(m) => m as usize,
    };
    let opts = RunnerOptions {
        trace_envs: 1,
        trace_steps: per_call,
        ..RunnerOptions::default()
    };
    let mut env: Box<dyn VecEnv> = make_vec_env(model, episodes, backend, opts)?;
    let od = env.spec().obs_dim();
    let mut obs = env.reset(seed)?;
    let mut rows: Vec<Option<EpisodeRow>> = vec![None; episodes];
    let mut first_gains: Vec<[f32; 4]> = Vec::new();
    let mut traj = Trajectory {
        condition: cond.name.clone(),
        controller: policy.name().to_string(),
        ..Default::default()
    };
    let mut env0_done = false;
    for call in 0..max_steps.div_ceil(per_call) + 1 {
        let gains = policy.act(&obs, od)?;
        if call == 0 {
            first_gains = gains.chunks(4).map(|g| [g[0], g[1], g[2], g[3]]).collect();
        }
        let batch = env.step(&gains)?;
        if !env0_done {
            // Rows of env 0 (trace_envs = 1) until its episode ends (time stops increasing).
            for row in env.trace()?.chunks(TRACE_DIM).take(per_call) {
                if row[0] <= traj.t.last().copied().unwrap_or(0.0) {
                    break;
                }
                traj.t.push(row[0]);
                traj.x.push(row[1]);
                traj.y.push(row[2]);
            }
        }
        for e in &batch.ended {
            if e.env == 0 {
                env0_done = true;
            }
            if rows[e.env].is_none() {
                rows[e.env] = Some(EpisodeRow {
                    condition: cond.name.clone(),
                    controller: policy.name().to_string(),
                    episode: e.env,
                    seed,
                    tracking_error: e.metric_sum / e.inner_steps.max(1) as f32,
                    ret: e.episode_return,
                    x_settling_time: (e.aux >= 0.0).then_some(e.aux),
                    terminated: e.terminated,
                    gains: first_gains[e.env],
                });
            }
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
