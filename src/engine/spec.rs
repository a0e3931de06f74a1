//! What every env declares (spaces, parameters, trace columns), what a batched step returns,
//! and the two traits the runners are built on: [`EnvModel`] (one env's physics, CPU twin of
//! its WGSL) and [`VecEnv`] (a batch of envs on some backend).

use bytemuck::{Pod, Zeroable};
use serde::Serialize;

use crate::engine::lanes::LANES;
use crate::engine::rng::RngKey;
use crate::error::Result;
use crate::gpu::shader::Wgsl;
use crate::randomize::{ParamSet, ParamSpec, MAX_PARAMS};

/// Most action entries an env may have (the shader's `MAX_ACTION`).
pub const MAX_ACTION: usize = 8;
/// Most observation entries an env may have (the shader's `MAX_OBS`).
pub const MAX_OBS: usize = 32;

/// One entry of an observation, action or trace vector.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Field {
    pub name: String,
    pub unit: &'static str,
    pub lo: f32,
    pub hi: f32,
    pub doc: &'static str,
}

impl Field {
    pub fn new(
        name: impl Into<String>,
        unit: &'static str,
        lo: f32,
        hi: f32,
        doc: &'static str,
    ) -> Self {
        Self {
            name: name.into(),
            unit,
            lo,
            hi,
            doc,
        }
    }
}

/// Everything a user (or a learner) needs to know about an env's interface.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvSpec {
    pub name: &'static str,
    pub obs: Vec<Field>,
    pub action: Vec<Field>,
    /// What a NaN or infinite action entry is replaced by.
    pub action_default: Vec<f32>,
    pub params: Vec<ParamSpec>,
    /// Columns of one trace row (written per inner step for traced envs).
    pub trace: Vec<Field>,
    /// Sensor signals the env can record per inner step for estimators (what a real
    /// system's sensors would see), see [`RunnerOptions::measure_steps`](crate::engine::RunnerOptions).
    pub measure: Vec<Field>,
    /// Name of the per-step metric summed into [`EpisodeEnd::metric_sum`].
    pub metric: &'static str,
    /// Name of the env's end-of-episode summary value, [`EpisodeEnd::aux`].
    pub aux: &'static str,
}

impl EnvSpec {
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }
    pub fn action_dim(&self) -> usize {
        self.action.len()
    }
    pub fn measure_dim(&self) -> usize {
        self.measure.len()
    }
    pub fn num_params(&self) -> usize {
        self.params.len()
    }
    /// Action entry `j` as every batch takes it: NaN or infinite becomes the entry's
    /// default, then the value is clamped to the entry's bounds; with whether the entry was
    /// replaced (the batch counts those). The rule of the runners' `load_action` (the
    /// kernels' twin, which keeps its own loop on the stepping path; a test holds the two
    /// equal), for the wrapping batches whose actions no runner loads.
    pub fn take_action(&self, j: usize, x: f32) -> (f32, bool) {
        let f = &self.action[j];
        if x.is_finite() {
            (x.clamp(f.lo, f.hi), false)
        } else {
            (self.action_default[j].clamp(f.lo, f.hi), true)
        }
    }
}

/// Result of one env's agent step (one action applied for the env's decision interval).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    /// Sum of the env's per-inner-step metric over this agent step.
    pub metric: f32,
    /// Inner (physics/control) steps taken.
    pub inner_steps: u32,
    /// The env's end-of-episode summary value (read when the episode ends).
    pub aux: f32,
    pub terminated: bool,
    pub truncated: bool,
}

/// Per-env bookkeeping shared by the runners, mirrored by `Slot` in `shaders/engine/runner.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Slot {
    pub episode: u32,
    pub ep_len: u32,
    pub ep_inner: u32,
    pub ep_return: f32,
    pub ep_metric: f32,
    /// Reward of the last agent step of the dispatch.
    pub reward: f32,
    /// Sum of rewards over the dispatch's agent steps.
    pub reward_sum: f32,
    /// Bit 0 terminated, bit 1 truncated (last agent step of the dispatch).
    pub flags: u32,
    pub episodes_done: u32,
    pub last_return: f32,
    pub last_len: u32,
    pub last_inner: u32,
    pub last_metric: f32,
    pub last_aux: f32,
    pub _pad: [u32; 2],
}

const _: () = assert!(std::mem::size_of::<Slot>() == 64);

/// The layout of [`Slot`] against the runner's.
pub(crate) fn slot_layout() -> crate::gpu::twins::Layout {
    use crate::gpu::twins::layout;
    layout!(crate::gpu::shader::RUNNER, "Slot" = Slot {
        episode, ep_len, ep_inner, ep_return, ep_metric, reward, reward_sum, flags,
        episodes_done, last_return, last_len, last_inner, last_metric, last_aux,
        _pad => ["_pad0", "_pad1"],
    })
}

pub const FLAG_TERMINATED: u32 = 1;
pub const FLAG_TRUNCATED: u32 = 2;

/// Summary of an episode that ended.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EpisodeEnd {
    pub env: usize,
    pub episode_return: f32,
    /// Agent steps.
    pub length: u32,
    /// Inner (control) steps.
    pub inner_steps: u32,
    pub metric_sum: f32,
    /// The env's end-of-episode summary value (see [`EnvSpec::aux`]).
    pub aux: f32,
    pub terminated: bool,
}

/// What `step` returns for the whole batch. Autoreset is same-step: an env that ended has
/// already been reset, `obs` is its new first observation and `final_obs` its last one.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepBatch {
    /// `[N, obs_dim]`, row-major.
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// `[N, obs_dim]`: the last observation of envs that ended this step (rows of other envs
    /// are unspecified).
    pub final_obs: Vec<f32>,
    /// The episodes that ended this step.
    pub ended: Vec<EpisodeEnd>,
}

/// What `rollout` returns: K agent steps with held actions in one dispatch.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutStats {
    /// Per env, sum of rewards over the K steps.
    pub reward_sum: Vec<f32>,
    /// Per env, episodes that ended during the K steps.
    pub episodes_done: Vec<u32>,
    /// The last episode that ended in each env during the K steps, if any.
    pub last_episode: Vec<Option<EpisodeEnd>>,
}

impl Slot {
    fn last_episode(&self, env: usize) -> Option<EpisodeEnd> {
        (self.episodes_done > 0).then_some(EpisodeEnd {
            env,
            episode_return: self.last_return,
            length: self.last_len,
            inner_steps: self.last_inner,
            metric_sum: self.last_metric,
            aux: self.last_aux,
            terminated: self.flags & FLAG_TERMINATED != 0,
        })
    }
}

/// Builds a [`StepBatch`] from what a runner read back.
pub(crate) fn batch_from(obs: Vec<f32>, final_obs: Vec<f32>, slots: &[Slot]) -> StepBatch {
    let ended = slots
        .iter()
        .enumerate()
        .filter(|(_, s)| s.flags != 0)
        .filter_map(|(i, s)| s.last_episode(i))
        .collect();
    StepBatch {
        obs,
        reward: slots.iter().map(|s| s.reward).collect(),
        terminated: slots
            .iter()
            .map(|s| s.flags & FLAG_TERMINATED != 0)
            .collect(),
        truncated: slots
            .iter()
            .map(|s| s.flags & FLAG_TRUNCATED != 0)
            .collect(),
        final_obs,
        ended,
    }
}

/// Builds [`RolloutStats`] from what a runner read back.
pub(crate) fn rollout_from(slots: &[Slot]) -> RolloutStats {
    RolloutStats {
        reward_sum: slots.iter().map(|s| s.reward_sum).collect(),
        episodes_done: slots.iter().map(|s| s.episodes_done).collect(),
        last_episode: slots
            .iter()
            .enumerate()
            .map(|(i, s)| s.last_episode(i))
            .collect(),
    }
}

/// `k` steps of `env` under one held action, one [`VecEnv::step`] at a time: the `rollout`
/// of a batch that wraps another and must act on every step (a mixer's, an estimator's).
pub fn rollout_by_steps<V: VecEnv + ?Sized>(
    env: &mut V,
    actions: &[f32],
    k: u32,
) -> crate::error::Result<RolloutStats> {
    let n = env.num_envs();
    let mut stats = RolloutStats {
        reward_sum: vec![0.0; n],
        episodes_done: vec![0; n],
        last_episode: vec![None; n],
    };
    for _ in 0..k {
        let batch = env.step(actions)?;
        for (s, r) in stats.reward_sum.iter_mut().zip(&batch.reward) {
            *s += r;
        }
        for e in batch.ended {
            stats.episodes_done[e.env] += 1;
            stats.last_episode[e.env] = Some(e);
        }
    }
    Ok(stats)
}

/// Row by row, `a`'s row (`da` wide) then `b`'s (`db` wide), for `n` rows: a wrapping
/// batch's observation built from two per-env blocks (s and ξ̂, say).
pub fn concat_rows(a: &[f32], da: usize, b: &[f32], db: usize, n: usize) -> Vec<f32> {
    debug_assert!(a.len() >= n * da && b.len() >= n * db);
    let mut out = Vec::with_capacity(n * (da + db));
    for e in 0..n {
        out.extend_from_slice(&a[e * da..(e + 1) * da]);
        out.extend_from_slice(&b[e * db..(e + 1) * db]);
    }
    out
}

/// A wrapping batch's snapshot: `magic`, the inner batch's snapshot with its length, then
/// the wrapper's own state (appended by the caller).
pub fn wrap_snapshot(magic: &[u8; 8], inner: &[u8]) -> Vec<u8> {
    let mut out = magic.to_vec();
    out.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    out.extend_from_slice(inner);
    out
}

/// Splits a [`wrap_snapshot`] into the inner batch's snapshot and the wrapper's own state;
/// `what` names the wrapper in the error of a foreign or truncated snapshot.
pub fn unwrap_snapshot<'a>(
    magic: &[u8; 8],
    bytes: &'a [u8],
    what: &str,
) -> crate::error::Result<(&'a [u8], &'a [u8])> {
    let bad = |msg: String| crate::error::Error::Checkpoint {
        path: format!("{what} env snapshot"),
        msg,
    };
    if bytes.len() < 16 || &bytes[..8] != magic {
        return Err(bad(format!("not a {what} batch snapshot")));
    }
    let len = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes")) as usize;
    let inner = 16usize
        .checked_add(len)
        .and_then(|end| bytes.get(16..end))
        .ok_or_else(|| bad("truncated".into()))?;
    Ok((inner, &bytes[16 + len..]))
}

/// The [`VecEnv`] methods a wrapping batch hands to its `inner` batch unchanged: trace,
/// measurements, ξ and its distributions, the NaN-action count. Used inside the wrapper's
/// `impl VecEnv`. (Its users, the learner's wrappers, need the `learn` feature.)
#[cfg_attr(not(feature = "learn"), allow(unused_macros))]
macro_rules! delegate_to_inner {
    () => {
        fn trace(&mut self) -> $crate::error::Result<Vec<f32>> {
            self.inner.trace()
        }
        fn measurements(&mut self) -> $crate::error::Result<Vec<f32>> {
            self.inner.measurements()
        }
        fn xi(&mut self) -> $crate::error::Result<Vec<f32>> {
            self.inner.xi()
        }
        fn set_xi(&mut self, envs: &[usize], rows: &[f32]) -> $crate::error::Result<()> {
            self.inner.set_xi(envs, rows)
        }
        fn param_set(&self) -> &$crate::randomize::ParamSet {
            self.inner.param_set()
        }
        fn set_param_set(&mut self, set: $crate::randomize::ParamSet) -> $crate::error::Result<()> {
            self.inner.set_param_set(set)
        }
        fn nan_actions(&mut self) -> $crate::error::Result<u64> {
            self.inner.nan_actions()
        }
    };
}
#[cfg_attr(not(feature = "learn"), allow(unused_imports))]
pub(crate) use delegate_to_inner;

/// One env's measurement rows for a dispatch, `[capacity, dim]` (inner step, signal), and
/// the sensor noise added to them.
pub struct MeasureSink<'a> {
    pub rows: &'a mut [f32],
    pub capacity: u32,
    pub dim: usize,
    /// Noise standard deviation per signal (empty: none).
    pub sigma: &'a [f32],
}

/// Writes inner-step trace rows for traced envs, in the device layout
/// `trace[(t · trace_envs + env) · dim + j]`, and measurement rows for measured envs.
/// `t` is the clock of both: the inner step within the dispatch.
pub struct TraceSink<'a> {
    pub rows: Option<&'a mut [f32]>,
    /// Next row (inner step within the dispatch).
    pub t: u32,
    pub capacity: u32,
    pub env: usize,
    pub trace_envs: usize,
    pub dim: usize,
    pub measure: Option<MeasureSink<'a>>,
}

impl TraceSink<'_> {
    pub fn off() -> TraceSink<'static> {
        TraceSink {
            rows: None,
            t: 0,
            capacity: 0,
            env: 0,
            trace_envs: 0,
            dim: 0,
            measure: None,
        }
    }

    /// Whether the current inner step's measurements are recorded.
    pub fn measuring(&self) -> bool {
        self.measure.as_ref().is_some_and(|m| self.t < m.capacity)
    }

    /// Records the measurement row of the current inner step (call before [`Self::push`]
    /// advances the clock); `step` is the env's inner step within its episode, which picks
    /// the sensor-noise stream `streams::SENSOR + step·M + j` of `key`.
    pub fn measure(&mut self, row: &[f32], key: &RngKey, step: u32) {
        let t = self.t;
        if let Some(m) = self.measure.as_mut() {
            if t < m.capacity {
                let base = t as usize * m.dim;
                let dim = m.dim as u32;
                for (j, v) in row[..m.dim].iter().enumerate() {
                    let noise = match m.sigma.get(j) {
                        Some(&s) if s != 0.0 => {
                            s * key
                                .normal(crate::engine::rng::streams::SENSOR + step * dim + j as u32)
                        }
                        _ => 0.0,
                    };
                    m.rows[base + j] = v + noise;
                }
            }
        }
    }

    /// Records one row (the env's trace columns) and advances.
    pub fn push(&mut self, row: &[f32]) {
        if let Some(buf) = self.rows.as_deref_mut() {
            if self.t < self.capacity {
                let base = (self.t as usize * self.trace_envs + self.env) * self.dim;
                buf[base..base + self.dim].copy_from_slice(&row[..self.dim]);
            }
        }
        self.t += 1;
    }

    pub fn enabled(&self) -> bool {
        self.rows.is_some() && self.t < self.capacity
    }
}

/// One env's physics: the CPU twin of its WGSL functions (`env_make_params`, `env_reset`,
/// `env_step`, `env_observe`) plus what the GPU runner needs to build its shader.
pub trait EnvModel: Clone + Send + Sync + 'static {
    /// Mirrors the shader's `State`.
    type State: Pod + Send + Sync;
    /// Mirrors the shader's `Params`.
    type Params: Pod + Send + Sync;

    fn spec(&self) -> EnvSpec;
    fn param_set(&self) -> &ParamSet;
    /// The env's WGSL files, in order (structs and `env_*` functions; the runner adds the
    /// rest): built in, or read from `PARAMIX_SHADER_DIR`.
    fn wgsl(&self) -> &'static [Wgsl];
    /// WGSL `const` declarations of everything constant across envs (at least
    /// `const cfg: EnvConfig = ...;`), written in front of the env's shader.
    fn wgsl_consts(&self) -> String;

    /// Builds an env's parameters from its system-parameter values `xi` (sampled at reset
    /// or written by [`VecEnv::set_xi`]).
    fn make_params(&self, xi: &[f32; MAX_PARAMS], key: &RngKey) -> Self::Params;
    /// The initial state; `desync` draws a random start within the episode.
    fn reset(&self, p: &Self::Params, key: &RngKey, desync: bool) -> Self::State;
    /// One agent step with a sanitised, clipped action; `key` is the episode's RNG key.
    fn step(
        &self,
        p: &Self::Params,
        s: &mut Self::State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome;
    fn observe(&self, p: &Self::Params, s: &Self::State, obs: &mut [f32]);

    /// One agent step of each of `LANES` envs that are neither traced nor measured, with
    /// their sanitised actions and episode keys; must give, env by env, what [`Self::step`]
    /// gives. The default steps them one at a time; an env may override it to step them
    /// together (structure-of-arrays lanes the compiler vectorises).
    fn step_lanes(
        &self,
        p: &[Self::Params; LANES],
        s: &mut [Self::State; LANES],
        a: &[[f32; MAX_ACTION]; LANES],
        keys: &[RngKey; LANES],
    ) -> [StepOutcome; LANES] {
        std::array::from_fn(|j| self.step(&p[j], &mut s[j], &a[j], &keys[j], &mut TraceSink::off()))
    }
}

/// A batch of N envs on some backend (GPU runner, CPU reference), driven in lock-step.
pub trait VecEnv {
    fn spec(&self) -> &EnvSpec;
    fn num_envs(&self) -> usize;
    /// Where it runs: the adapter's name, or `cpu`.
    fn backend_name(&self) -> String;
    /// Resets every env with `seed`; returns obs `[N, obs_dim]`.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>>;
    /// One agent step for every env; `actions` is `[N, action_dim]`.
    fn step(&mut self, actions: &[f32]) -> Result<StepBatch>;
    /// K agent steps with the actions held, in one dispatch (no host round trip per step).
    fn rollout(&mut self, actions: &[f32], k: u32) -> Result<RolloutStats>;
    /// Trace rows of the last dispatch, `[t, trace_envs, trace_dim]`.
    fn trace(&mut self) -> Result<Vec<f32>>;
    /// Measurement rows of the last dispatch, `[measure_steps, N, measure_dim]` (inner step,
    /// env, signal; rows past an env's inner steps are 0); empty unless measuring.
    fn measurements(&mut self) -> Result<Vec<f32>>;
    /// Every env's system parameters ξ, `[N, P]` in the spec's units and order.
    fn xi(&mut self) -> Result<Vec<f32>>;
    /// Overwrites ξ of the envs `envs` with `rows` (`[envs.len(), P]`); the physics uses
    /// the new values from the next step on, without a reset (a fault appearing mid-flight).
    /// Values must lie in each parameter's valid range. A later reset draws ξ afresh unless
    /// the parameter set holds it (`resample_on_reset = false`).
    fn set_xi(&mut self, envs: &[usize], rows: &[f32]) -> Result<()>;
    /// The parameter distributions the next draws use.
    fn param_set(&self) -> &ParamSet;
    /// Replaces the distributions (same env, same parameters) without rebuilding anything:
    /// each env draws from the new set at its next reset.
    fn set_param_set(&mut self, set: ParamSet) -> Result<()>;
    /// NaN or infinite action entries replaced so far.
    fn nan_actions(&mut self) -> Result<u64>;
    /// Every env's state, parameters and bookkeeping, the seed and the NaN count, as bytes in
    /// one layout for every backend (see [`Snapshot`]); what a checkpoint stores to resume.
    fn snapshot(&mut self) -> Result<Vec<u8>>;
    /// Puts back what [`VecEnv::snapshot`] returned, for a batch of the same env and size.
    fn restore(&mut self, bytes: &[u8]) -> Result<()>;
    /// Stepping with device-resident actions and observations, where the batch runs on a
    /// wgpu device (`None` for the CPU runners).
    fn device_io(&mut self) -> Option<&mut dyn crate::engine::DeviceIo> {
        None
    }
}

/// A batch's complete runner state: the layout of [`VecEnv::snapshot`] is a header (magic,
/// the env's name in 16 bytes, then seed, NaN count, N, the three record sizes and the ξ
/// width as u64 little-endian) followed by N states, N params, N slots as their `Pod`
/// bytes and N rows of ξ (f32).
pub struct Snapshot<S: Pod, P: Pod> {
    pub env: &'static str,
    pub seed: u64,
    pub nan_actions: u64,
    pub states: Vec<S>,
    pub params: Vec<P>,
    pub slots: Vec<Slot>,
    /// `[N, xi_dim]`.
    pub xi: Vec<f32>,
    pub xi_dim: usize,
}

const SNAPSHOT_MAGIC: u64 = u64::from_le_bytes(*b"PMXENV02");
const SNAPSHOT_HEAD: usize = 8 + 16 + 7 * 8;

fn name_bytes(name: &str) -> [u8; 16] {
    let mut b = [0u8; 16];
    for (d, s) in b.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    b
}

impl<S: Pod, P: Pod> Snapshot<S, P> {
    pub fn to_bytes(&self) -> Vec<u8> {
        let n = self.states.len();
        let mut out = Vec::with_capacity(
            SNAPSHOT_HEAD
                + n * (size_of::<S>() + size_of::<P>() + size_of::<Slot>() + 4 * self.xi_dim),
        );
        out.extend_from_slice(&SNAPSHOT_MAGIC.to_le_bytes());
        out.extend_from_slice(&name_bytes(self.env));
        for v in [
            self.seed,
            self.nan_actions,
            n as u64,
            size_of::<S>() as u64,
            size_of::<P>() as u64,
            size_of::<Slot>() as u64,
            self.xi_dim as u64,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(bytemuck::cast_slice(&self.states));
        out.extend_from_slice(bytemuck::cast_slice(&self.params));
        out.extend_from_slice(bytemuck::cast_slice(&self.slots));
        out.extend_from_slice(bytemuck::cast_slice(&self.xi));
        out
    }

    /// Parses a snapshot of `n` envs of env `env` with `xi_dim` parameters; any mismatch
    /// (another env, another N, other record sizes, truncation) is an error that says what
    /// differs, with both sides' values.
    pub fn from_bytes(bytes: &[u8], env: &'static str, n: usize, xi_dim: usize) -> Result<Self> {
        let bad = |msg: String| crate::error::Error::Snapshot { msg };
        let head = bytes
            .get(..SNAPSHOT_HEAD)
            .ok_or_else(|| bad(format!("{} bytes, shorter than its header", bytes.len())))?;
        if head[..8] != SNAPSHOT_MAGIC.to_le_bytes() {
            return Err(bad(
                "not a paramix env snapshot (or one of an older format)".into(),
            ));
        }
        let theirs = String::from_utf8_lossy(&head[8..24])
            .trim_end_matches('\0')
            .to_string();
        if head[8..24] != name_bytes(env) {
            return Err(bad(format!(
                "a snapshot of env `{theirs}` cannot be restored into env `{env}`"
            )));
        }
        let u: Vec<u64> = head[24..]
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap_or_default()))
            .collect();
        let ours = [
            size_of::<S>() as u64,
            size_of::<P>() as u64,
            size_of::<Slot>() as u64,
            xi_dim as u64,
        ];
        if u[2] != n as u64 {
            return Err(bad(format!(
                "the snapshot holds N = {} envs, this batch has N = {n}",
                u[2]
            )));
        }
        if u[3..7] != ours {
            return Err(bad(format!(
                "record sizes (state, params, slot, ξ width) differ: snapshot {:?}, this env {ours:?}",
                &u[3..7]
            )));
        }
        let body = &bytes[SNAPSHOT_HEAD..];
        let (ls, lp, lo) = (
            n * ours[0] as usize,
            n * ours[1] as usize,
            n * ours[2] as usize,
        );
        let lx = n * 4 * xi_dim;
        if body.len() != ls + lp + lo + lx {
            return Err(bad(format!(
                "{} body bytes, expected {}",
                body.len(),
                ls + lp + lo + lx
            )));
        }
        Ok(Self {
            env,
            seed: u[0],
            nan_actions: u[1],
            states: bytemuck::pod_collect_to_vec(&body[..ls]),
            params: bytemuck::pod_collect_to_vec(&body[ls..ls + lp]),
            slots: bytemuck::pod_collect_to_vec(&body[ls + lp..ls + lp + lo]),
            xi: bytemuck::pod_collect_to_vec(&body[ls + lp + lo..]),
            xi_dim,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn concat_rows_interleaves_each_envs_blocks() {
        let s = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let xi = [10.0, 20.0];
        assert_eq!(
            concat_rows(&s, 3, &xi, 1, 2),
            [1.0, 2.0, 3.0, 10.0, 4.0, 5.0, 6.0, 20.0]
        );
        assert_eq!(concat_rows(&xi, 1, &s, 3, 2)[4..], [20.0, 4.0, 5.0, 6.0]);
        assert!(concat_rows(&s, 0, &xi, 1, 2) == xi);
    }

    #[test]
    fn take_action_is_the_runners_load_action_entry_by_entry() {
        // Three entries of different bounds, each default inside its own (the engine layer
        // names no env).
        let spec = EnvSpec {
            name: "probe",
            obs: Vec::new(),
            action: vec![
                Field::new("a", "", -1.0, 1.0, ""),
                Field::new("b", "", 0.0, 10.0, ""),
                Field::new("c", "", -4.0, 0.5, ""),
            ],
            action_default: vec![0.25, 10.0, -4.0],
            params: Vec::new(),
            trace: Vec::new(),
            measure: Vec::new(),
            metric: "",
            aux: "",
        };
        let ad = spec.action_dim();
        let probes = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -100.0,
            100.0,
            0.3,
            -1.0,
        ];
        // Each probe in each entry, beside in-range values.
        for k in 0..ad {
            for &x in &probes {
                let raw: Vec<f32> = (0..ad)
                    .map(|j| if j == k { x } else { spec.action_default[j] })
                    .collect();
                let (a, bad) = crate::engine::cpu_runner::load_action(&spec, &raw);
                let mut want_bad = 0;
                for j in 0..ad {
                    let (v, replaced) = spec.take_action(j, raw[j]);
                    assert_eq!(a[j].to_bits(), v.to_bits(), "probe {x} in {k}, entry {j}");
                    want_bad += u32::from(replaced);
                }
                assert_eq!(bad, want_bad, "probe {x} in {k}");
                assert_eq!(bad, u32::from(!x.is_finite()), "probe {x} in {k}");
            }
        }
    }
}
