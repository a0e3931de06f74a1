//! The CPU reference runner: the Rust twin of `shaders/runner.wgsl`, stepping every env
//! with its [`EnvModel`] CPU code, in parallel over envs with rayon (or serially).

use rayon::prelude::*;

use crate::env::rng::RngKey;
use crate::env::spec::{
    batch_from, rollout_from, EnvModel, EnvSpec, RolloutStats, Slot, Snapshot, StepBatch,
    TraceSink, VecEnv, MAX_ACTION,
};
use crate::error::{Error, Result};
use crate::randomize::{GpuDist, ParamSet, MAX_PARAMS};

/// Options shared by both runners.
#[derive(Clone, Debug, Default)]
pub struct RunnerOptions {
    /// Envs `[0, trace_envs)` record a trace row per inner step.
    pub trace_envs: usize,
    /// Trace rows kept per dispatch.
    pub trace_steps: usize,
    /// Reset draws a random start within the episode for every env (desynchronised starts,
    /// so a batch does not see every episode phase at once).
    pub desync: bool,
    /// Run on one thread (the scalar reference) instead of rayon.
    pub serial: bool,
    /// GPU only: most envs per chunk (buffers are split into chunks anyway when they exceed
    /// the adapter's binding limit).
    pub max_chunk_envs: Option<usize>,
}

/// Checks N and the trace request for both runners.
pub(crate) fn validate_size(n: usize, opts: &RunnerOptions) -> Result<()> {
    if n == 0 {
        return Err(Error::InvalidSize {
            n: 0,
            msg: "need at least one env".into(),
        });
    }
    if n > u32::MAX as usize / 2 {
        return Err(Error::InvalidSize {
            n: n as u64,
            msg: format!("at most {} envs", u32::MAX / 2),
        });
    }
    if opts.trace_envs > n {
        return Err(Error::config(
            "trace_envs",
            format!("{} traced envs but N = {n}", opts.trace_envs),
        ));
    }
    if opts.trace_envs > 0 && opts.trace_steps == 0 {
        return Err(Error::config(
            "trace_steps",
            "tracing needs trace_steps ≥ 1",
        ));
    }
    Ok(())
}

/// Sanitised, clipped action of one env (twin of `load_action`); returns the bad count.
pub(crate) fn load_action(spec: &EnvSpec, raw: &[f32]) -> ([f32; MAX_ACTION], u32) {
    let mut a = [0.0; MAX_ACTION];
    let mut bad = 0;
    for (j, f) in spec.action.iter().enumerate() {
        let mut x = raw[j];
        if !x.is_finite() {
            x = spec.action_default[j];
            bad += 1;
        }
        a[j] = x.clamp(f.lo, f.hi);
    }
    (a, bad)
}

pub(crate) fn check_actions(spec: &EnvSpec, n: usize, actions: &[f32]) -> Result<()> {
    let expected = n * spec.action_dim();
    if actions.len() != expected {
        return Err(Error::Shape {
            what: "actions [N, action_dim]".into(),
            expected,
            got: actions.len(),
        });
    }
    Ok(())
}

struct Lane<E: EnvModel> {
    state: E::State,
    params: E::Params,
    slot: Slot,
}

/// N envs stepped on the CPU with the env's Rust reference code.
pub struct CpuRunner<E: EnvModel> {
    env: E,
    spec: EnvSpec,
    table: [GpuDist; MAX_PARAMS],
    hold_params: bool,
    seed: u64,
    lanes: Vec<Lane<E>>,
    opts: RunnerOptions,
    trace: Vec<f32>,
    nan_actions: u64,
}

impl<E: EnvModel> CpuRunner<E> {
    pub fn new(env: E, n: usize, opts: RunnerOptions) -> Result<Self> {
        validate_size(n, &opts)?;
        let spec = env.spec();
        let set: &ParamSet = env.param_set();
        let table = set.to_gpu();
        let hold_params = !set.resample_on_reset;
        let lanes = (0..n)
            .map(|_| Lane {
                state: bytemuck::Zeroable::zeroed(),
                params: bytemuck::Zeroable::zeroed(),
                slot: Slot::default(),
            })
            .collect();
        Ok(Self {
            env,
            spec,
            table,
            hold_params,
            seed: 0,
            lanes,
            opts,
            trace: Vec::new(),
            nan_actions: 0,
        })
    }

    pub fn model(&self) -> &E {
        &self.env
    }

    /// Every env's physical state (for parity tests and trajectories).
    pub fn states(&self) -> Vec<E::State> {
        self.lanes.iter().map(|l| l.state).collect()
    }

    pub fn params(&self) -> Vec<E::Params> {
        self.lanes.iter().map(|l| l.params).collect()
    }

    fn draw_params(&self, env: u32, episode: u32) -> E::Params {
        draw_params(
            &self.env,
            &self.table,
            self.seed,
            self.hold_params,
            env,
            episode,
        )
    }

    fn observe_all(&self) -> Vec<f32> {
        let d = self.spec.obs_dim();
        let mut obs = vec![0.0; self.lanes.len() * d];
        for (l, o) in self.lanes.iter().zip(obs.chunks_mut(d)) {
            self.env.observe(&l.params, &l.state, o);
        }
        obs
    }

    /// K agent steps for every env; final observations land in `final_obs`.
    fn run(&mut self, actions: &[f32], k: u32, final_obs: &mut [f32]) -> Result<()> {
        check_actions(&self.spec, self.lanes.len(), actions)?;
        let (ad, od) = (self.spec.action_dim(), self.spec.obs_dim());
        let trace_dim = self.spec.trace.len();
        let (trace_envs, trace_steps) = (self.opts.trace_envs, self.opts.trace_steps);
        let mut trace = vec![0.0; trace_envs * trace_steps * trace_dim];
        let mut lanes = std::mem::take(&mut self.lanes);
        let this = &*self;
        let step_one =
            |i: usize, lane: &mut Lane<E>, fo: &mut [f32], sink: &mut TraceSink| -> u32 {
                let (a, bad) = load_action(&this.spec, &actions[i * ad..(i + 1) * ad]);
                this.agent_steps(i as u32, lane, &a, k, sink, fo);
                bad
            };
        // Traced envs run first and serially (they share the trace buffer); the rest in parallel.
        let (traced, rest) = lanes.split_at_mut(trace_envs);
        let (fo_traced, fo_rest) = final_obs.split_at_mut(trace_envs * od);
        let mut bad = 0u32;
        for (i, (lane, fo)) in traced.iter_mut().zip(fo_traced.chunks_mut(od)).enumerate() {
            let mut sink = TraceSink {
                rows: Some(&mut trace),
                t: 0,
                capacity: trace_steps as u32,
                env: i,
                trace_envs,
                dim: trace_dim,
            };
            bad += step_one(i, lane, fo, &mut sink);
        }
        let rest_iter = rest.iter_mut().zip(fo_rest.chunks_mut(od));
        bad += if self.opts.serial {
            rest_iter
                .enumerate()
                .map(|(j, (l, fo))| step_one(trace_envs + j, l, fo, &mut TraceSink::off()))
                .sum::<u32>()
        } else {
            rest_iter
                .collect::<Vec<_>>()
                .into_par_iter()
                .enumerate()
                .map(|(j, (l, fo))| step_one(trace_envs + j, l, fo, &mut TraceSink::off()))
                .sum::<u32>()
        };
        self.lanes = lanes;
        self.trace = trace;
        self.nan_actions += bad as u64;
        Ok(())
    }

    /// Twin of the loop in `step_main`.
    fn agent_steps(
        &self,
        env: u32,
        l: &mut Lane<E>,
        a: &[f32; MAX_ACTION],
        k: u32,
        sink: &mut TraceSink,
        fo: &mut [f32],
    ) {
        let slot = &mut l.slot;
        slot.reward_sum = 0.0;
        slot.episodes_done = 0;
        for kk in 0..k {
            let key = RngKey::new(self.seed, env, slot.episode);
            let out = self.env.step(&l.params, &mut l.state, a, &key, sink);
            slot.reward = out.reward;
            slot.reward_sum += out.reward;
            slot.ep_return += out.reward;
            slot.ep_metric += out.metric;
            slot.ep_len += 1;
            slot.ep_inner += out.inner_steps;
            slot.flags = u32::from(out.terminated) | (u32::from(out.truncated) << 1);
            if slot.flags != 0 {
                if kk + 1 == k {
                    self.env.observe(&l.params, &l.state, fo);
                }
                slot.last_return = slot.ep_return;
                slot.last_len = slot.ep_len;
                slot.last_inner = slot.ep_inner;
                slot.last_metric = slot.ep_metric;
                slot.last_aux = out.aux;
                slot.episodes_done += 1;
                slot.episode += 1;
                slot.ep_return = 0.0;
                slot.ep_metric = 0.0;
                slot.ep_len = 0;
                slot.ep_inner = 0;
                l.params = self.draw_params(env, slot.episode);
                l.state =
                    self.env
                        .reset(&l.params, &RngKey::new(self.seed, env, slot.episode), false);
            }
        }
    }
}

/// Twin of `draw_params` in the runner shader.
pub(crate) fn draw_params<E: EnvModel>(
    env_model: &E,
    table: &[GpuDist; MAX_PARAMS],
    seed: u64,
    hold: bool,
    env: u32,
    episode: u32,
) -> E::Params {
    let key = RngKey::new(seed, env, if hold { 0 } else { episode });
    let mut xi = [0.0; MAX_PARAMS];
    ParamSet::sample_into(table, env_model.spec().params.len(), &key, &mut xi);
    env_model.make_params(&xi, &key)
}

impl<E: EnvModel> VecEnv for CpuRunner<E> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.lanes.len()
    }

    fn backend_name(&self) -> String {
        if self.opts.serial {
            "cpu-serial".into()
        } else {
            format!("cpu-rayon-{}", rayon::current_num_threads())
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        self.seed = seed;
        let desync = self.opts.desync;
        let mut lanes = std::mem::take(&mut self.lanes);
        lanes.par_iter_mut().enumerate().for_each(|(i, l)| {
            let key = RngKey::new(seed, i as u32, 0);
            l.params = self.draw_params(i as u32, 0);
            l.state = self.env.reset(&l.params, &key, desync);
            l.slot = Slot::default();
        });
        self.lanes = lanes;
        Ok(self.observe_all())
    }

    fn step(&mut self, actions: &[f32]) -> Result<StepBatch> {
        let mut final_obs = vec![0.0; self.lanes.len() * self.spec.obs_dim()];
        self.run(actions, 1, &mut final_obs)?;
        let slots: Vec<Slot> = self.lanes.iter().map(|l| l.slot).collect();
        Ok(batch_from(self.observe_all(), final_obs, &slots))
    }

    fn rollout(&mut self, actions: &[f32], k: u32) -> Result<RolloutStats> {
        if k == 0 {
            return Err(Error::config("steps per dispatch", "K must be ≥ 1"));
        }
        let mut final_obs = vec![0.0; self.lanes.len() * self.spec.obs_dim()];
        self.run(actions, k, &mut final_obs)?;
        let slots: Vec<Slot> = self.lanes.iter().map(|l| l.slot).collect();
        Ok(rollout_from(&slots))
    }

    fn trace(&mut self) -> Result<Vec<f32>> {
        Ok(self.trace.clone())
    }

    fn nan_actions(&mut self) -> Result<u64> {
        Ok(self.nan_actions)
    }

    fn snapshot(&mut self) -> Result<Vec<u8>> {
        let snap = Snapshot::<E::State, E::Params> {
            seed: self.seed,
            nan_actions: self.nan_actions,
            states: self.lanes.iter().map(|l| l.state).collect(),
            params: self.lanes.iter().map(|l| l.params).collect(),
            slots: self.lanes.iter().map(|l| l.slot).collect(),
        };
        Ok(snap.to_bytes())
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let snap = Snapshot::<E::State, E::Params>::from_bytes(bytes, self.lanes.len())?;
        self.seed = snap.seed;
        self.nan_actions = snap.nan_actions;
        for (i, l) in self.lanes.iter_mut().enumerate() {
            (l.state, l.params, l.slot) = (snap.states[i], snap.params[i], snap.slots[i]);
        }
        Ok(())
    }
}
