//! The CPU reference runner: the Rust twin of `shaders/engine/runner.wgsl`, stepping every env
//! with its [`EnvModel`] CPU code, in parallel over envs with rayon (or serially).

use rayon::prelude::*;

use crate::engine::fused::FusedFilter;
use crate::engine::lanes::LANES;
use crate::engine::rng::RngKey;
use crate::engine::spec::{
    batch_from, rollout_from, EnvModel, EnvSpec, MeasureSink, RolloutStats, Slot, Snapshot,
    StepBatch, StepOutcome, TraceSink, VecEnv, MAX_ACTION,
};
use crate::error::{Error, Result};
use crate::randomize::{PackedParams, ParamSet, MAX_PARAMS};

/// Options shared by both runners.
#[derive(Clone, Debug, Default)]
pub struct RunnerOptions {
    /// Global index of this batch's first env: RNG keys and table/grid rows use
    /// `env_offset + i`, so envs g..g+n of a batch built with offset g are the same envs as
    /// those of one big batch (shards of a sweep).
    pub env_offset: usize,
    /// Inner steps per dispatch whose measurements (the spec's `measure` signals) every env
    /// records (0: off, no cost). Read them with [`VecEnv::measurements`] or on the device.
    pub measure_steps: usize,
    /// Sensor-noise standard deviation per measurement signal, in the signal's unit (empty:
    /// noiseless); Normal(0, σ) from stream `streams::SENSOR + step·M + j`.
    pub measure_sigma: Vec<f32>,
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
    /// GPU only: a filter compiled into the step kernel that consumes every measurement row
    /// as it is taken (with `measure_sigma`'s noise), see [`crate::engine::fused`]. Its
    /// estimator reads the result on the device; `measure_steps` may stay 0.
    pub filter: Option<FusedFilter>,
}

/// Checks N, the offset, and the trace and measurement requests for both runners.
pub(crate) fn validate_size(n: usize, spec: &EnvSpec, opts: &RunnerOptions) -> Result<()> {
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
    if opts.env_offset.saturating_add(n) > u32::MAX as usize / 2 {
        return Err(Error::config(
            "env_offset",
            format!(
                "envs {}..{} leave the global index range (at most {})",
                opts.env_offset,
                opts.env_offset.saturating_add(n),
                u32::MAX / 2
            ),
        ));
    }
    let m = spec.measure_dim();
    if opts.measure_steps > 0 && m == 0 {
        return Err(Error::config(
            "measure_steps",
            format!("env {} declares no measurement signals", spec.name),
        ));
    }
    if opts.measure_steps > u32::MAX as usize / 2 {
        return Err(Error::config(
            "measure_steps",
            format!(
                "{} rows is more than a dispatch can hold",
                opts.measure_steps
            ),
        ));
    }
    if !opts.measure_sigma.is_empty() {
        if opts.measure_steps == 0 && opts.filter.is_none() {
            return Err(Error::config(
                "measure_sigma",
                "sensor noise is set but nothing is measured (measure_steps = 0)",
            ));
        }
        if opts.measure_sigma.len() != m {
            return Err(Error::config(
                "measure_sigma",
                format!(
                    "{} values for the {m} measurement signals of {}",
                    opts.measure_sigma.len(),
                    spec.name
                ),
            ));
        }
        if let Some((j, s)) = opts
            .measure_sigma
            .iter()
            .enumerate()
            .find(|(_, s)| !(s.is_finite() && **s >= 0.0))
        {
            return Err(Error::config(
                "measure_sigma",
                format!(
                    "σ of `{}` = {s} must be a finite number ≥ 0",
                    spec.measure[j].name
                ),
            ));
        }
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

/// Sanitised, clipped action of one env; returns the bad count.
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

/// An untraced env of a dispatch: its index among them, lane, final-obs row, measurement rows.
type RestEnv<'a, E> = (usize, ((&'a mut Lane<E>, &'a mut [f32]), &'a mut [f32]));

pub(crate) struct Lane<E: EnvModel> {
    state: E::State,
    params: E::Params,
    slot: Slot,
    xi: [f32; MAX_PARAMS],
}

/// N envs stepped on the CPU with the env's Rust reference code.
pub struct CpuRunner<E: EnvModel> {
    env: E,
    spec: EnvSpec,
    set: ParamSet,
    packed: PackedParams,
    seed: u64,
    lanes: Vec<Lane<E>>,
    opts: RunnerOptions,
    trace: Vec<f32>,
    /// `[N, measure_steps, M]` (transposed to `[t, N, M]` when read).
    measure: Vec<f32>,
    nan_actions: u64,
}

/// One env's measurement sink over its `[capacity, dim]` rows (none when not measuring).
fn measure_sink<'a>(
    rows: &'a mut [f32],
    capacity: usize,
    dim: usize,
    sigma: &'a [f32],
) -> Option<MeasureSink<'a>> {
    (capacity > 0).then_some(MeasureSink {
        rows,
        capacity: capacity as u32,
        dim,
        sigma,
    })
}

/// Checks that `rows` for `envs` are a valid `set_xi` request for `n` envs of `spec`.
pub(crate) fn check_xi(spec: &EnvSpec, n: usize, envs: &[usize], rows: &[f32]) -> Result<()> {
    let p = spec.num_params();
    if rows.len() != envs.len() * p {
        return Err(Error::Shape {
            what: format!("set_xi rows [{} envs, {p} parameters]", envs.len()),
            expected: envs.len() * p,
            got: rows.len(),
        });
    }
    for (r, &e) in envs.iter().enumerate() {
        if e >= n {
            return Err(Error::config(
                "set_xi",
                format!("env {e} is not in this batch of N = {n}"),
            ));
        }
        for (j, ps) in spec.params.iter().enumerate() {
            let v = rows[r * p + j];
            if !(v.is_finite() && v >= ps.min && v <= ps.max) {
                return Err(Error::InvalidParam {
                    param: ps.name.to_string(),
                    msg: format!(
                        "set_xi for env {e}: {v} is not in the valid range [{}, {}] {}",
                        ps.min, ps.max, ps.unit
                    ),
                });
            }
        }
    }
    Ok(())
}

/// Checks that `set` can replace the parameter set of a batch of env `spec`.
pub(crate) fn check_param_set(spec: &EnvSpec, set: &ParamSet) -> Result<()> {
    if set.specs() != spec.params.as_slice() {
        let names: Vec<&str> = set.specs().iter().map(|p| p.name).collect();
        return Err(Error::config(
            "param set",
            format!(
                "a set over [{}] cannot drive env {}, whose parameters are [{}]",
                names.join(", "),
                spec.name,
                spec.params
                    .iter()
                    .map(|p| p.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    Ok(())
}

impl<E: EnvModel> CpuRunner<E> {
    pub fn new(env: E, n: usize, opts: RunnerOptions) -> Result<Self> {
        let spec = env.spec();
        validate_size(n, &spec, &opts)?;
        if let Some(f) = &opts.filter {
            return Err(Error::config(
                "filter",
                format!(
                    "{} is fused into the wgpu runner's kernel; on a CPU batch its estimator runs its Rust twin on the recorded rows (measure_steps) instead",
                    f.name
                ),
            ));
        }
        Self::check_memory(n, &spec, &opts)?;
        let set: ParamSet = env.param_set().clone();
        let packed = set.to_gpu();
        let lanes = (0..n)
            .map(|_| Lane {
                state: bytemuck::Zeroable::zeroed(),
                params: bytemuck::Zeroable::zeroed(),
                slot: Slot::default(),
                xi: [0.0; MAX_PARAMS],
            })
            .collect();
        Ok(Self {
            env,
            spec,
            set,
            packed,
            seed: 0,
            lanes,
            opts,
            trace: Vec::new(),
            measure: Vec::new(),
            nan_actions: 0,
        })
    }

    /// Refuses a batch whose lanes, measurement and trace rows and per-step outputs would not
    /// fit the host memory budget, before anything is allocated.
    fn check_memory(n: usize, spec: &EnvSpec, opts: &RunnerOptions) -> Result<()> {
        let per_env = size_of::<Lane<E>>() as u64
            + (4 * opts.measure_steps as u64).saturating_mul(spec.measure_dim() as u64)
            + 4 * (3 * spec.obs_dim() + spec.action_dim()) as u64;
        let trace = (opts.trace_envs as u64)
            .saturating_mul(opts.trace_steps as u64)
            .saturating_mul(4 * spec.trace.len() as u64);
        let need = (n as u64).saturating_mul(per_env).saturating_add(trace);
        let budget = crate::gpu::context::host_memory_budget()?;
        if need > budget {
            return Err(Error::OutOfMemory {
                n: n as u64,
                need_mib: need >> 20,
                budget_mib: budget >> 20,
                adapter: "the CPU runner (host memory)".into(),
            });
        }
        Ok(())
    }

    /// Global index of local env `i`.
    fn global(&self, i: usize) -> u32 {
        (self.opts.env_offset + i) as u32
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

    /// ξ of global env `env` for `episode` into `xi`, drawn when `fresh` or when parameters
    /// are resampled at every reset; its Params.
    pub(crate) fn load_params(
        &self,
        xi: &mut [f32; MAX_PARAMS],
        env: u32,
        episode: u32,
        fresh: bool,
    ) -> E::Params {
        let key = self.params_key(env, episode);
        if fresh || self.set.resample_on_reset {
            self.packed.sample_into(self.spec.num_params(), &key, xi);
        }
        self.env.make_params(xi, &key)
    }

    pub(crate) fn params_key(&self, env: u32, episode: u32) -> RngKey {
        let hold = !self.set.resample_on_reset;
        RngKey::new(self.seed, env, if hold { 0 } else { episode })
    }

    pub(crate) fn observe_all(&self) -> Vec<f32> {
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
        let (md, ms) = (self.spec.measure_dim(), self.opts.measure_steps);
        let mut measure = std::mem::take(&mut self.measure);
        measure.clear();
        measure.resize(self.lanes.len() * ms * md, 0.0);
        let mut lanes = std::mem::take(&mut self.lanes);
        let this = &*self;
        let sigma = self.opts.measure_sigma.as_slice();
        let step_one =
            |i: usize, lane: &mut Lane<E>, fo: &mut [f32], sink: &mut TraceSink| -> u32 {
                let (a, bad) = load_action(&this.spec, &actions[i * ad..(i + 1) * ad]);
                this.agent_steps(i, lane, &a, k, sink, fo);
                bad
            };
        // Measurement rows of each env: [measure_steps, M] (empty slices when off).
        let m_rows: Vec<&mut [f32]> = if ms * md > 0 {
            measure.chunks_mut(ms * md).collect()
        } else {
            (0..lanes.len()).map(|_| <&mut [f32]>::default()).collect()
        };
        let mut m_rows = m_rows.into_iter();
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
                measure: m_rows.next().and_then(|r| measure_sink(r, ms, md, sigma)),
            };
            bad += step_one(i, lane, fo, &mut sink);
        }
        bad += if self.opts.serial || ms * md > 0 {
            let rest_iter = rest.iter_mut().zip(fo_rest.chunks_mut(od)).zip(m_rows);
            let run_rest = |(j, ((l, fo), mr)): RestEnv<'_, E>| {
                let mut sink = TraceSink {
                    measure: measure_sink(mr, ms, md, sigma),
                    ..TraceSink::off()
                };
                step_one(trace_envs + j, l, fo, &mut sink)
            };
            if self.opts.serial {
                rest_iter.enumerate().map(run_rest).sum::<u32>()
            } else {
                rest_iter
                    .collect::<Vec<_>>()
                    .into_par_iter()
                    .enumerate()
                    .map(run_rest)
                    .sum::<u32>()
            }
        } else {
            // Unmeasured envs in parallel chunks of LANES stepped together by the env.
            rest.par_chunks_mut(LANES)
                .zip(fo_rest.par_chunks_mut(LANES * od))
                .enumerate()
                .map(|(c, (chunk, fo))| {
                    let first = trace_envs + c * LANES;
                    if let Ok(full) = <&mut [Lane<E>; LANES]>::try_from(&mut *chunk) {
                        this.lane_steps(first, full, actions, k, fo)
                    } else {
                        chunk
                            .iter_mut()
                            .zip(fo.chunks_mut(od))
                            .enumerate()
                            .map(|(j, (l, fo))| step_one(first + j, l, fo, &mut TraceSink::off()))
                            .sum::<u32>()
                    }
                })
                .sum::<u32>()
        };
        self.lanes = lanes;
        self.trace = trace;
        self.measure = measure;
        self.nan_actions += bad as u64;
        Ok(())
    }

    /// The K agent steps of local env `i` (same-step autoreset in [`Self::record`]).
    pub(crate) fn agent_steps(
        &self,
        i: usize,
        l: &mut Lane<E>,
        a: &[f32; MAX_ACTION],
        k: u32,
        sink: &mut TraceSink,
        fo: &mut [f32],
    ) {
        let env = self.global(i);
        l.slot.reward_sum = 0.0;
        l.slot.episodes_done = 0;
        for kk in 0..k {
            let key = RngKey::new(self.seed, env, l.slot.episode);
            let out = self.env.step(&l.params, &mut l.state, a, &key, sink);
            self.record(env, l, &out, kk + 1 == k, fo);
        }
    }

    /// [`Self::agent_steps`] for the `LANES` untraced, unmeasured envs from local env `i`,
    /// stepped together by [`EnvModel::step_lanes`]; returns their bad action entries.
    fn lane_steps(
        &self,
        i: usize,
        lanes: &mut [Lane<E>; LANES],
        actions: &[f32],
        k: u32,
        fo: &mut [f32],
    ) -> u32 {
        let (ad, od) = (self.spec.action_dim(), self.spec.obs_dim());
        let mut bad = 0;
        let a: [[f32; MAX_ACTION]; LANES] = std::array::from_fn(|j| {
            let (a, b) = load_action(&self.spec, &actions[(i + j) * ad..(i + j + 1) * ad]);
            bad += b;
            a
        });
        for l in lanes.iter_mut() {
            l.slot.reward_sum = 0.0;
            l.slot.episodes_done = 0;
        }
        for kk in 0..k {
            let p = std::array::from_fn(|j| lanes[j].params);
            let mut s = std::array::from_fn(|j| lanes[j].state);
            let keys = std::array::from_fn(|j| {
                RngKey::new(self.seed, self.global(i + j), lanes[j].slot.episode)
            });
            let outs = self.env.step_lanes(&p, &mut s, &a, &keys);
            for (j, (l, fo)) in lanes.iter_mut().zip(fo.chunks_mut(od)).enumerate() {
                l.state = s[j];
                self.record(self.global(i + j), l, &outs[j], kk + 1 == k, fo);
            }
        }
        bad
    }

    /// Books one agent step's outcome into global env `env`'s slot; at an episode end, its
    /// final observation (on the dispatch's `last` step) and the same-step autoreset.
    pub(crate) fn record(
        &self,
        env: u32,
        l: &mut Lane<E>,
        out: &StepOutcome,
        last: bool,
        fo: &mut [f32],
    ) {
        let slot = &mut l.slot;
        slot.reward = out.reward;
        slot.reward_sum += out.reward;
        slot.ep_return += out.reward;
        slot.ep_metric += out.metric;
        slot.ep_len += 1;
        slot.ep_inner += out.inner_steps;
        slot.flags = u32::from(out.terminated) | (u32::from(out.truncated) << 1);
        if slot.flags != 0 {
            if last {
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
            l.params = self.load_params(&mut l.xi, env, slot.episode, false);
            l.state = self
                .env
                .reset(&l.params, &RngKey::new(self.seed, env, slot.episode), false);
        }
    }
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
            let env = self.global(i);
            let key = RngKey::new(seed, env, 0);
            l.params = self.load_params(&mut l.xi, env, 0, true);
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

    fn measurements(&mut self) -> Result<Vec<f32>> {
        let (n, md, ms) = (
            self.lanes.len(),
            self.spec.measure_dim(),
            self.opts.measure_steps,
        );
        if ms == 0 || self.measure.is_empty() {
            return Ok(Vec::new());
        }
        let mut out = vec![0.0; n * ms * md];
        for (i, rows) in self.measure.chunks(ms * md).enumerate() {
            for (t, row) in rows.chunks(md).enumerate() {
                out[(t * n + i) * md..(t * n + i + 1) * md].copy_from_slice(row);
            }
        }
        Ok(out)
    }

    fn xi(&mut self) -> Result<Vec<f32>> {
        let p = self.spec.num_params();
        Ok(self.lanes.iter().flat_map(|l| l.xi[..p].to_vec()).collect())
    }

    fn set_xi(&mut self, envs: &[usize], rows: &[f32]) -> Result<()> {
        check_xi(&self.spec, self.lanes.len(), envs, rows)?;
        let p = self.spec.num_params();
        for (r, &e) in envs.iter().enumerate() {
            let env = self.global(e);
            let episode = self.lanes[e].slot.episode;
            let key = self.params_key(env, episode);
            let l = &mut self.lanes[e];
            l.xi[..p].copy_from_slice(&rows[r * p..(r + 1) * p]);
            l.params = self.env.make_params(&l.xi, &key);
        }
        Ok(())
    }

    fn param_set(&self) -> &ParamSet {
        &self.set
    }

    fn set_param_set(&mut self, set: ParamSet) -> Result<()> {
        check_param_set(&self.spec, &set)?;
        self.packed = set.to_gpu();
        self.set = set;
        Ok(())
    }

    fn nan_actions(&mut self) -> Result<u64> {
        Ok(self.nan_actions)
    }

    fn snapshot(&mut self) -> Result<Vec<u8>> {
        let xi = self.xi()?;
        let snap = Snapshot::<E::State, E::Params> {
            env: self.spec.name,
            seed: self.seed,
            nan_actions: self.nan_actions,
            states: self.lanes.iter().map(|l| l.state).collect(),
            params: self.lanes.iter().map(|l| l.params).collect(),
            slots: self.lanes.iter().map(|l| l.slot).collect(),
            xi,
            xi_dim: self.spec.num_params(),
        };
        Ok(snap.to_bytes())
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let p = self.spec.num_params();
        let snap = Snapshot::<E::State, E::Params>::from_bytes(
            bytes,
            self.spec.name,
            self.lanes.len(),
            p,
        )?;
        self.seed = snap.seed;
        self.nan_actions = snap.nan_actions;
        for (i, l) in self.lanes.iter_mut().enumerate() {
            (l.state, l.params, l.slot) = (snap.states[i], snap.params[i], snap.slots[i]);
            l.xi[..p].copy_from_slice(&snap.xi[i * p..(i + 1) * p]);
        }
        Ok(())
    }
}
