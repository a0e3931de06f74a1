//! Policy blending for the octorotor (feature `learn`): gain sub-policies trained each at
//! one fixed fault, and a mixer that sees R̂ and chooses among their gains at every
//! decision (every [`SCHEDULE_EVERY`] control steps) — the FTC study's `blend` controller.
//!
//! - **Sub-policies**: the nominal gains (a valid sub-policy: what the study flies), and
//!   one episode-level PPO agent (the study's `hybrid_episode` recipe) per fixed fault:
//!   healthy (1×), motor 3 at 3×, 6×, 8× and 10×, motors 5/6 at 4×/8×. With its fault fixed
//!   and told exactly, such an agent sees one observation, so its policy is one gain
//!   vector: the mixer blends those vectors.
//! - **Mixer**: PPO on [`GainMixEnv`]; observation R̂₁..R̂₈ (Ω), action w ∈ [0, 1]ᴷ, gains
//!   Σᵢ wᵢ·gᵢ / Σᵢ wᵢ (the nominal gains where Σw = 0). Unlike a softmax these weights
//!   reach exactly one sub-policy (w = eᵢ, at the action bounds), so the mixer can fly the
//!   nominal gains themselves where they are best. It trains on one of three conditions
//!   per episode — healthy, motor 3 at Uniform(1×, 10×), motor 5 at 4× with motor 6 at
//!   Uniform(1×, 10×) — with R̂ the true R, as an episode-level bandit (one weight vector
//!   per 20 s flight, the recipe that trains `hybrid_episode`); in the evaluation it acts
//!   every [`SCHEDULE_EVERY`] control steps on the R̂ of that moment (from the oracle, the
//!   UKF or the particle filter), so a fault appearing mid-flight changes the gains at the
//!   next decision. A mixer seeing only R̂ chooses by R̂ alone, so one trained on whole
//!   flights applies at every decision. (`per_decision` trains it on the scheduled batch
//!   instead, where a share `onset_share` of the faults appears at t = 5 s.)

use super::ftc::GainPolicy;
use super::ftc_train::{gain_recipe, SCHEDULE_EVERY};
use super::{key_of, BlendTrain, Partial, TrainingRecord};
use crate::blend::MixtureEnv;
use crate::engine::rng::RngKey;
use crate::engine::spec::{EnvSpec, Field, RolloutStats, StepBatch, VecEnv};
use crate::engine::{Backend, RunnerOptions};
use crate::envs::octorotor::{Decision, OctoConfig, NOMINAL_GAINS, R0};
use crate::envs::{EnvConfig, EnvName};
use crate::error::{Error, Result};
use crate::ppo::eval::Policy;
use crate::ppo::{Checkpoint, Learner, PpoConfig};
use crate::randomize::{Dist, ParamSet};

/// The controller's name in the FTC summary.
pub const NAME: &str = "blend";

/// Salt of the onset draws' keys.
const ONSET_SALT: u64 = 0x0e5e_7000_0000_0000;
/// Stream of the onset draw.
const ONSET_STREAM: u32 = 91;

/// The fixed faults of the trained sub-policies: (name, resistance multipliers).
pub fn sub_faults() -> Vec<(&'static str, [f32; 8])> {
    let m3 = |k: f32| {
        let mut m = [1.0; 8];
        m[2] = k;
        m
    };
    let mut dual = [1.0; 8];
    dual[4] = 4.0;
    dual[5] = 8.0;
    vec![
        ("healthy", [1.0; 8]),
        ("motor3_3x", m3(3.0)),
        ("motor3_6x", m3(6.0)),
        ("motor3_8x", m3(8.0)),
        ("motor3_10x", m3(10.0)),
        ("dual_4x_8x", dual),
    ]
}

/// The octorotor's parameters with every resistance at `mult`.
fn faulted(mult: &[f32; 8]) -> Result<ParamSet> {
    let mut set = OctoConfig::default().params;
    for (i, k) in mult.iter().enumerate() {
        set.set(&format!("r{}", i + 1), Dist::Fixed { value: *k })?;
    }
    Ok(set)
}

/// The mixer's training conditions (one drawn per episode).
pub fn mixer_conditions() -> Result<Vec<(String, ParamSet)>> {
    let healthy = faulted(&[1.0; 8])?;
    let u = Dist::Uniform { lo: 1.0, hi: 10.0 };
    Ok(vec![
        ("healthy".into(), healthy.clone()),
        ("motor3".into(), healthy.clone().with("r3", u.clone())?),
        (
            "dual".into(),
            healthy
                .with("r5", Dist::Fixed { value: 4.0 })?
                .with("r6", u)?,
        ),
    ])
}

/// Trains one fixed-fault sub-policy (episode-level, the study's recipe) and returns its
/// gain vector (the policy's mean at that fault), its record and its checkpoint.
pub fn train_sub(
    backend: &Backend,
    name: &str,
    mult: &[f32; 8],
    updates: usize,
    envs: usize,
    seed: u64,
    on_update: &mut dyn FnMut(usize),
) -> Result<([f32; 4], TrainingRecord, Checkpoint)> {
    let start = std::time::Instant::now();
    let mut config = PpoConfig::preset(EnvName::Octorotor);
    config.num_envs = envs;
    config.seed = seed;
    config.total_steps = (updates * envs) as u64;
    let mut cfg = OctoConfig {
        decision: Decision::Episode,
        ..OctoConfig::default()
    };
    cfg.params = faulted(mult)?;
    config.env = EnvConfig::Octorotor(cfg);
    let env = config.env.make(envs, backend, RunnerOptions::default())?;
    let mut learner = Learner::with_env(config, env)?;
    let mut curve = Vec::new();
    while !learner.finished() {
        let m = learner.step(start)?;
        curve.push((
            m.global_step * 2000,
            start.elapsed().as_secs_f64(),
            m.episodic_return,
        ));
        on_update(learner.update);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let ck = Checkpoint::of(&mut learner, elapsed)?;
    let gains = sub_gains(&ck)?;
    let record = TrainingRecord {
        controller: format!("{NAME}_sub_{name}"),
        schedule: format!("fixed fault {name}"),
        env_steps: learner.global_step * 2000,
        wall_seconds: elapsed,
        converged: super::ftc_train::plateaued(&curve),
        curve,
    };
    Ok((gains, record, ck))
}

/// A fixed-fault sub-policy's gains: its mean action at its own fault (the one
/// observation it trained on).
pub fn sub_gains(ck: &Checkpoint) -> Result<[f32; 4]> {
    let mut env = ck
        .state
        .config
        .env
        .make(1, &Backend::Cpu, RunnerOptions::default())?;
    let spec = env.spec().clone();
    let obs = env.reset(0)?;
    let g = Policy::from_checkpoint(ck, spec)?.act(&obs)?;
    Ok([g[0], g[1], g[2], g[3]])
}

/// The mixer's batch over a scheduled octorotor batch: observation R̂ (the true R, Ω),
/// action the weights of the gain sub-policies, gains their weighted mean.
///
/// | index | observation | unit |
/// |---|---|---|
/// | 0..8 | R̂₁..R̂₈ | Ω |
///
/// | index | action | range |
/// |---|---|---|
/// | 0..K | wᵢ, the weight of gain vector i | [0, 1] |
pub struct GainMixEnv {
    inner: Box<dyn VecEnv>,
    gains: Vec<[f32; 4]>,
    spec: EnvSpec,
    onset_share: f32,
    /// Decisions at which a held-back fault appears (t = 5 s).
    onset_decision: u32,
    seed: u64,
    /// Per env: decisions taken in the episode, episodes begun, and the held-back fault.
    decisions: Vec<u32>,
    episodes: Vec<u32>,
    pending: Vec<Option<Vec<f32>>>,
    obs: Vec<f32>,
}

const SNAPSHOT_MAGIC: &[u8; 8] = b"PMXGMIX1";

/// The gains of weights `w` over `gains`: Σ wᵢ·gᵢ / Σ wᵢ, or the first (nominal) gains
/// where every weight is 0.
pub fn mix_gains(gains: &[[f32; 4]], w: &[f32]) -> [f32; 4] {
    let total: f32 = w.iter().sum();
    if !(total > 1e-6) {
        return gains[0];
    }
    let mut out = [0.0f32; 4];
    for (g, &wi) in gains.iter().zip(w) {
        for j in 0..4 {
            out[j] += wi * g[j];
        }
    }
    out.map(|x| x / total)
}

impl GainMixEnv {
    /// The mixer's batch over `inner` (a scheduled octorotor batch observing R̂ only) and
    /// the sub-policies' `gains` (the nominal gains first). Not reset yet.
    pub fn new(inner: Box<dyn VecEnv>, gains: Vec<[f32; 4]>, onset_share: f32) -> Result<Self> {
        let ispec = inner.spec().clone();
        if ispec.obs_dim() != 8 || ispec.action_dim() != 4 || gains.is_empty() {
            return Err(Error::config(
                "blend",
                "the gain mixer needs an octorotor batch observing R̂ only and at least one gain vector",
            ));
        }
        if !(0.0..=1.0).contains(&onset_share) {
            return Err(Error::config(
                "onset_share",
                format!("{onset_share} is not a share in [0, 1]"),
            ));
        }
        let action: Vec<Field> = (0..gains.len())
            .map(|i| Field::new(format!("w{i}"), "", 0.0, 1.0, "weight of gain vector i"))
            .collect();
        let mut default = vec![0.0; gains.len()];
        default[0] = 1.0;
        let spec = EnvSpec {
            action,
            action_default: default,
            ..ispec
        };
        let n = inner.num_envs();
        Ok(Self {
            inner,
            gains,
            spec,
            onset_share,
            onset_decision: (super::ftc::ONSET_SECONDS / 0.01).round() as u32 / SCHEDULE_EVERY,
            seed: 0,
            decisions: vec![0; n],
            episodes: vec![0; n],
            pending: vec![None; n],
            obs: Vec::new(),
        })
    }

    /// R̂ = the true R of every env (Ω) written into the observation.
    fn observe(&mut self, obs: &mut [f32]) -> Result<()> {
        // (After an autoreset the inner batch's first observation shows the resistances of
        // the episode that ended; ξ already holds the new episode's.)
        let xi = self.inner.xi()?;
        let p = self.inner.spec().num_params();
        for e in 0..self.num_envs() {
            for j in 0..8 {
                obs[e * 8 + j] = xi[e * p + j] * R0;
            }
        }
        Ok(())
    }

    /// A new episode in `envs`: with probability `onset_share` its fault is held back
    /// (healthy until t = 5 s).
    fn begin(&mut self, envs: &[usize]) -> Result<()> {
        let p = self.inner.spec().num_params();
        let xi = self.inner.xi()?;
        let (mut hold, mut rows) = (Vec::new(), Vec::new());
        for &e in envs {
            let key = RngKey::new(self.seed ^ ONSET_SALT, e as u32, self.episodes[e]);
            self.episodes[e] += 1;
            self.decisions[e] = 0;
            self.pending[e] = None;
            let row = &xi[e * p..(e + 1) * p];
            if key.uniform(ONSET_STREAM) < self.onset_share && row[..8].iter().any(|&k| k != 1.0) {
                self.pending[e] = Some(row.to_vec());
                let mut healthy = row.to_vec();
                healthy[..8].iter_mut().for_each(|k| *k = 1.0);
                hold.push(e);
                rows.extend(healthy);
            }
        }
        if !hold.is_empty() {
            self.inner.set_xi(&hold, &rows)?;
        }
        Ok(())
    }
}

impl VecEnv for GainMixEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn backend_name(&self) -> String {
        self.inner.backend_name()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let mut obs = self.inner.reset(seed)?;
        self.seed = seed;
        self.episodes.iter_mut().for_each(|e| *e = 0);
        let all: Vec<usize> = (0..self.num_envs()).collect();
        self.begin(&all)?;
        self.observe(&mut obs)?;
        self.obs = obs.clone();
        Ok(obs)
    }
    fn step(&mut self, weights: &[f32]) -> Result<StepBatch> {
        let k = self.gains.len();
        let n = self.num_envs();
        if weights.len() != n * k {
            return Err(Error::Shape {
                what: "gain-mixer weights".into(),
                expected: n * k,
                got: weights.len(),
            });
        }
        let mut gains = Vec::with_capacity(n * 4);
        for e in 0..n {
            let w: Vec<f32> = weights[e * k..(e + 1) * k]
                .iter()
                .enumerate()
                .map(|(i, &x)| self.spec.take_action(i, x).0)
                .collect();
            gains.extend(mix_gains(&self.gains, &w));
        }
        let mut batch = self.inner.step(&gains)?;
        let ended: Vec<usize> = batch.ended.iter().map(|e| e.env).collect();
        // The fault held back appears at its decision.
        let (mut now, mut rows) = (Vec::new(), Vec::new());
        for e in 0..n {
            self.decisions[e] += 1;
            if ended.contains(&e) {
                continue;
            }
            if self.decisions[e] == self.onset_decision {
                if let Some(row) = self.pending[e].take() {
                    now.push(e);
                    rows.extend(row);
                }
            }
        }
        if !now.is_empty() {
            self.inner.set_xi(&now, &rows)?;
        }
        // (An ended episode's final observation is the inner batch's: its own R.)
        self.begin(&ended)?;
        self.observe(&mut batch.obs)?;
        self.obs = batch.obs.clone();
        Ok(batch)
    }
    fn rollout(&mut self, weights: &[f32], k: u32) -> Result<RolloutStats> {
        crate::engine::spec::rollout_by_steps(self, weights, k)
    }
    crate::engine::spec::delegate_to_inner!();
    fn snapshot(&mut self) -> Result<Vec<u8>> {
        let p = self.inner.spec().num_params();
        let mut out = crate::engine::spec::wrap_snapshot(SNAPSHOT_MAGIC, &self.inner.snapshot()?);
        out.extend_from_slice(&self.seed.to_le_bytes());
        for e in 0..self.num_envs() {
            out.extend_from_slice(&self.decisions[e].to_le_bytes());
            out.extend_from_slice(&self.episodes[e].to_le_bytes());
            match &self.pending[e] {
                Some(row) => {
                    out.push(1);
                    out.extend_from_slice(bytemuck::cast_slice(row));
                }
                None => {
                    out.push(0);
                    out.extend_from_slice(&vec![0u8; 4 * p]);
                }
            }
        }
        out.extend_from_slice(bytemuck::cast_slice(&self.obs));
        Ok(out)
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let bad = |msg: &str| Error::Checkpoint {
            path: "gain-mixer env snapshot".into(),
            msg: msg.into(),
        };
        let (inner, rest) =
            crate::engine::spec::unwrap_snapshot(SNAPSHOT_MAGIC, bytes, "gain-mixer")?;
        let (n, p) = (self.num_envs(), self.inner.spec().num_params());
        let per = 4 + 4 + 1 + 4 * p;
        if rest.len() != 8 + n * per + 4 * n * 8 {
            return Err(bad("the mixer part has the wrong size"));
        }
        self.inner.restore(inner)?;
        // The inverse of the snapshot's `cast_slice`.
        let f32s = |b: &[u8]| -> Vec<f32> { bytemuck::pod_collect_to_vec(b) };
        let u32_at =
            |o: usize| u32::from_le_bytes([rest[o], rest[o + 1], rest[o + 2], rest[o + 3]]);
        self.seed = u64::from_le_bytes(rest[..8].try_into().map_err(|_| bad("truncated"))?);
        for e in 0..n {
            let o = 8 + e * per;
            self.decisions[e] = u32_at(o);
            self.episodes[e] = u32_at(o + 4);
            self.pending[e] = (rest[o + 8] == 1).then(|| f32s(&rest[o + 9..o + 9 + 4 * p]));
        }
        self.obs = f32s(&rest[8 + n * per..]);
        Ok(())
    }
}

/// The blended controller: the mixer's weights on R̂ at every decision, and the gains they
/// give.
pub struct BlendGains {
    mixer: Policy,
    gains: Vec<[f32; 4]>,
}

impl BlendGains {
    pub fn new(mixer: Policy, gains: Vec<[f32; 4]>) -> Self {
        Self { mixer, gains }
    }

    /// The sub-policies' gain vectors (the nominal gains first).
    pub fn gains(&self) -> &[[f32; 4]] {
        &self.gains
    }
}

impl GainPolicy for BlendGains {
    fn name(&self) -> &str {
        NAME
    }
    fn decision(&self) -> Decision {
        Decision::Every(SCHEDULE_EVERY)
    }
    fn obs_error(&self) -> bool {
        false
    }
    fn act(&mut self, obs: &[f32], obs_dim: usize) -> Result<Vec<f32>> {
        let rhat: Vec<f32> = obs.chunks(obs_dim).flat_map(|o| o[..8].to_vec()).collect();
        let w = self.mixer.act(&rhat)?;
        let k = self.gains.len();
        Ok(w.chunks(k)
            .flat_map(|w| mix_gains(&self.gains, w))
            .collect())
    }
}

/// The mixer's PPO config: the episode-level recipe (a bandit over whole flights), or with
/// `per_decision` the scheduled controller's recipe.
fn mixer_config(t: &BlendTrain, seed: u64) -> PpoConfig {
    let (mut config, decision) = gain_recipe(t.per_decision, t.mixer_envs, t.mixer_updates, seed);
    config.env = EnvConfig::Octorotor(OctoConfig {
        decision,
        obs_error: false,
        ..OctoConfig::default()
    });
    config
}

/// Control steps per agent step of a mixer config (an octorotor config by construction;
/// any other env is an error naming it).
fn control_steps(config: &PpoConfig) -> Result<u64> {
    let EnvConfig::Octorotor(c) = &config.env else {
        return Err(Error::config(
            "env",
            format!(
                "the FTC blend's mixer flies the octorotor, not {}",
                config.env.name().as_str()
            ),
        ));
    };
    Ok(match c.decision {
        Decision::Every(m) => m as u64,
        Decision::Episode => c.max_steps() as u64,
    })
}

/// The mixer's batch for `config` over `gains`.
fn mixer_batch(
    config: &PpoConfig,
    backend: &Backend,
    gains: &[[f32; 4]],
    onset_share: f32,
) -> Result<Box<dyn VecEnv>> {
    let inner = config.env.make(
        config.num_envs,
        backend,
        RunnerOptions {
            desync: config.desync,
            ..RunnerOptions::default()
        },
    )?;
    let mixed = MixtureEnv::new(inner, mixer_conditions()?)?;
    Ok(Box::new(GainMixEnv::new(
        Box::new(mixed),
        gains.to_vec(),
        onset_share,
    )?))
}

/// Trains the mixer over `gains` (the nominal gains first); returns the controller, its
/// record and its checkpoint.
pub fn train_mixer(
    backend: &Backend,
    t: &BlendTrain,
    gains: Vec<[f32; 4]>,
    seed: u64,
    on_update: &mut dyn FnMut(usize),
) -> Result<(BlendGains, TrainingRecord, Checkpoint)> {
    let start = std::time::Instant::now();
    let config = mixer_config(t, seed);
    let per_step = control_steps(&config)?;
    let onset = if t.per_decision { t.onset_share } else { 0.0 };
    let env = mixer_batch(&config, backend, &gains, onset)?;
    let mut learner = Learner::with_env(config, env)?;
    let mut curve = Vec::new();
    while !learner.finished() {
        let m = learner.step(start)?;
        curve.push((
            m.global_step * per_step,
            start.elapsed().as_secs_f64(),
            m.episodic_return,
        ));
        on_update(learner.update);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let spec = learner.spec().clone();
    let ck = Checkpoint::of(&mut learner, elapsed)?;
    let policy = Policy::from_checkpoint(&ck, spec)?;
    let record = TrainingRecord {
        controller: format!("{NAME}_mixer"),
        schedule: if t.per_decision {
            format!(
                "per decision; healthy, motor 3 U(1×, 10×) or dual 4×/U(1×, 10×) per episode, {:.0} % of the faults at 5 s",
                100.0 * t.onset_share
            )
        } else {
            "whole flights; healthy, motor 3 U(1×, 10×) or dual 4×/U(1×, 10×) per episode".into()
        },
        env_steps: learner.global_step * per_step,
        wall_seconds: elapsed,
        converged: super::ftc_train::plateaued(&curve),
        curve,
    };
    Ok((BlendGains::new(policy, gains), record, ck))
}

/// The controller of a saved mixer checkpoint over `gains`.
pub fn from_checkpoint(ck: &Checkpoint, gains: Vec<[f32; 4]>) -> Result<BlendGains> {
    let mut config = ck.state.config.clone();
    config.num_envs = 1;
    let env = mixer_batch(&config, &Backend::Cpu, &gains, 0.0)?;
    Ok(BlendGains::new(
        Policy::from_checkpoint(ck, env.spec().clone())?,
        gains,
    ))
}

/// The blend of the FTC study, trained into `partial` (each sub-policy and the mixer kept
/// as it finishes, keyed by what determines it) or read from there; returns the
/// controller and the training records (sub-policies, then the mixer).
pub fn cached(
    backend: &Backend,
    t: &BlendTrain,
    seed: u64,
    partial: &Partial,
    progress: &dyn Fn(&str, usize, usize),
) -> Result<(BlendGains, Vec<TrainingRecord>)> {
    let mut records = Vec::new();
    let mut subs = Vec::new();
    for (i, (name, mult)) in sub_faults().iter().enumerate() {
        let s = seed + 500 + i as u64;
        let key = format!("blend_sub_{name}_{}_{}_{s}", t.sub_updates, t.sub_envs);
        let (ck_path, rec_path) = (partial.file(&key, "ckpt"), partial.file(&key, "json"));
        let what = format!("train blend sub-policy {name}");
        if ck_path.exists() && rec_path.exists() {
            progress(&format!("cached: {what}"), t.sub_updates, t.sub_updates);
            records.push(crate::report::read_json(&rec_path)?);
            subs.push(sub_gains(&Checkpoint::load(&ck_path)?)?);
            continue;
        }
        let (g, record, ck) = train_sub(
            backend,
            name,
            mult,
            t.sub_updates,
            t.sub_envs,
            s,
            &mut |u| progress(&what, u, t.sub_updates),
        )?;
        ck.save(&ck_path)?;
        crate::report::write_json(&rec_path, &record)?;
        records.push(record);
        subs.push(g);
    }
    let gains = bank(&subs);
    let bits: Vec<[u32; 4]> = gains.iter().map(|g| g.map(f32::to_bits)).collect();
    let key = format!("blend_mixer_{}", key_of(&(t, &bits, seed + 600))?);
    let (ck_path, rec_path) = (partial.file(&key, "ckpt"), partial.file(&key, "json"));
    if ck_path.exists() && rec_path.exists() {
        progress(
            "cached: train blend mixer",
            t.mixer_updates,
            t.mixer_updates,
        );
        records.push(crate::report::read_json(&rec_path)?);
        let ctrl = from_checkpoint(&Checkpoint::load(&ck_path)?, gains)?;
        return Ok((ctrl, records));
    }
    let (ctrl, record, ck) = train_mixer(backend, t, gains, seed + 600, &mut |u| {
        progress("train blend mixer", u, t.mixer_updates)
    })?;
    ck.save(&ck_path)?;
    crate::report::write_json(&rec_path, &record)?;
    records.push(record);
    Ok((ctrl, records))
}

/// The nominal gains and the sub-policies' gains, the nominal first.
pub fn bank(subs: &[[f32; 4]]) -> Vec<[f32; 4]> {
    std::iter::once(NOMINAL_GAINS)
        .chain(subs.iter().copied())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gain_mixing_selects_exactly_and_stays_in_the_hull() {
        let gains = vec![NOMINAL_GAINS, [1.0, 0.3, 0.9, 0.2], [0.2, 0.5, 0.3, 0.6]];
        assert_eq!(mix_gains(&gains, &[1.0, 0.0, 0.0]), NOMINAL_GAINS);
        assert_eq!(mix_gains(&gains, &[0.0, 0.0, 0.0]), NOMINAL_GAINS);
        assert_eq!(mix_gains(&gains, &[0.0, 1.0, 0.0]), gains[1]);
        let g = mix_gains(&gains, &[0.5, 0.5, 1.0]);
        // (0.5·g0 + 0.5·g1 + g2)/2
        let want = [
            (0.25 + 0.5 + 0.2) / 2.0,
            (0.05 + 0.15 + 0.5) / 2.0,
            (0.25 + 0.45 + 0.3) / 2.0,
            (0.05 + 0.1 + 0.6) / 2.0,
        ];
        for j in 0..4 {
            assert!((g[j] - want[j]).abs() < 1e-6, "{g:?}");
        }
    }

    #[test]
    fn the_mixer_batch_holds_faults_back_and_resumes_from_a_snapshot() {
        let t = BlendTrain {
            onset_share: 1.0,
            per_decision: true,
            ..BlendTrain::tiny()
        };
        let mut config = mixer_config(&t, 4);
        config.num_envs = 24;
        config.desync = false;
        let gains = bank(&[[1.0, 0.3, 1.0, 0.3]]);
        let mut env = mixer_batch(&config, &Backend::Cpu, &gains, t.onset_share).unwrap();
        let obs = env.reset(3).unwrap();
        // Every env starts healthy (its fault held back), and the mixer sees R̂ = R0.
        assert!(obs.iter().all(|&r| (r - R0).abs() < 1e-6), "{obs:?}");
        let w = [1.0f32, 0.0].repeat(24);
        let decisions = (super::super::ftc::ONSET_SECONDS / 0.01) as u32 / SCHEDULE_EVERY;
        let mut after = Vec::new();
        for _ in 0..decisions {
            after = env.step(&w).unwrap().obs;
        }
        // At 5 s the faults appear: three quarters of the conditions are faults.
        let faulted = after
            .chunks(8)
            .filter(|o| o.iter().any(|&r| (r - R0).abs() > 1e-4))
            .count();
        assert!(faulted >= 8, "{faulted} of 24 faulted after 5 s");
        let snap = env.snapshot().unwrap();
        let a: Vec<Vec<f32>> = (0..45).map(|_| env.step(&w).unwrap().obs).collect();
        env.restore(&snap).unwrap();
        let b: Vec<Vec<f32>> = (0..45).map(|_| env.step(&w).unwrap().obs).collect();
        assert_eq!(a, b);
    }
}
