// engine/runner.wgsl — the batched runner shared by every env: bindings, reset, action
// sanitising, the K-agent-step loop with same-step autoreset, the per-env system parameters
// ξ (drawn, stored, settable), recorded measurements, and the outputs. The env file
// (concatenated before this one) defines State, Params, EnvConfig, TRACE_DIM and
// env_make_params / env_reset / env_step / env_observe; a filter file (engine/filter_none.wgsl or a
// fused estimator's, src/engine/fused.rs) defines FILTERING and the filter_* hooks. Rust twins
// (the CPU runner): RUNNER_TWINS in src/gpu/shader.rs.

const MAX_OBS: u32 = 32u;

// ACTION_DIM, OBS_DIM, NUM_PARAMS, XI_DIM, TRACING, MEASURE_DIM, MEASURING, MEASURE_NOISE,
// MEASURE_SIGMA, the STREAM_* bases of the RNG layout, and the env's `cfg`, are `const`s that the
// Rust runner writes in front of the shader (src/gpu/wgsl.rs). As compile-time constants they
// let the shader compiler fold the physics constants, unroll the per-entry loops and drop
// disabled paths: software adapters execute both sides of every branch under a lane mask
// and load uniforms per lane, so what is constant must be compiled in as a constant.

struct Engine {
    num_envs: u32,      // envs in this chunk
    env_offset: u32,    // global index of the chunk's first env
    seed_lo: u32,
    seed_hi: u32,
    k_steps: u32,       // agent steps in this dispatch
    trace_envs: u32,    // envs [0, trace_envs) of this chunk write trace rows
    trace_steps: u32,   // rows of trace capacity
    hold_params: u32,   // 1: parameters drawn once per env lifetime
    desync: u32,        // 1: reset draws a random start within the episode
    num_params: u32,
    action_dim: u32,
    obs_dim: u32,
    table_rows: u32,    // rows of the parameter table (0: none)
    table_cols: u32,
    measure_steps: u32, // rows of measurement capacity per dispatch
    _pad0: u32,
    action_lo: array<vec4<f32>, 2>,
    action_hi: array<vec4<f32>, 2>,
    action_default: array<vec4<f32>, 2>,
    dists: array<Dist, 16>,
}

struct Slot {
    episode: u32,
    ep_len: u32,
    ep_inner: u32,
    ep_return: f32,
    ep_metric: f32,
    reward: f32,
    reward_sum: f32,
    flags: u32,
    episodes_done: u32,
    last_return: f32,
    last_len: u32,
    last_inner: u32,
    last_metric: f32,
    last_aux: f32,
    _pad0: u32,
    _pad1: u32,
}

struct StepOutcome {
    reward: f32,
    metric: f32,
    inner_steps: u32,
    aux: f32,
    terminated: bool,
    truncated: bool,
}

// What env_step may use besides its state: the env's local index (for tracing) and its
// RNG key for the current episode.
struct StepCtx {
    local: u32,
    key: RngKey,
}

@group(0) @binding(0) var<uniform> engine: Engine;
@group(0) @binding(2) var<storage, read_write> states: array<State>;
@group(0) @binding(3) var<storage, read_write> params: array<Params>;
@group(0) @binding(4) var<storage, read> actions: array<f32>;
@group(0) @binding(5) var<storage, read_write> obs: array<f32>;
@group(0) @binding(6) var<storage, read_write> final_obs: array<f32>;
@group(0) @binding(7) var<storage, read_write> slots: array<Slot>;
@group(0) @binding(8) var<storage, read_write> counters: array<atomic<u32>>;
@group(0) @binding(9) var<storage, read_write> trace: array<f32>;
// ξ per env, [num_envs, XI_DIM], in the spec's units.
@group(0) @binding(10) var<storage, read_write> xi: array<f32>;
// The parameter table, [table_rows, table_cols], shared by every chunk (global env index).
@group(0) @binding(11) var<storage, read> table: array<f32>;
// Measurements, [measure_steps, num_envs, MEASURE_DIM] (inner step, env, signal).
@group(0) @binding(12) var<storage, read_write> measurements: array<f32>;

fn env_key(env: u32, episode: u32) -> RngKey {
    return RngKey(engine.seed_lo, engine.seed_hi, env, episode);
}

fn trace_enabled(local: u32, t: u32) -> bool {
    return TRACING && local < engine.trace_envs && t < engine.trace_steps;
}

fn trace_put(local: u32, t: u32, j: u32, v: f32) {
    trace[(t * engine.trace_envs + local) * TRACE_DIM + j] = v;
}

// Whether inner step t's measurements are wanted: recorded (the first measure_steps of a
// dispatch) or consumed by a fused filter (every one).
fn measure_enabled(t: u32) -> bool {
    return (MEASURING && t < engine.measure_steps) || FILTERING;
}

// The row being measured, for a fused filter (compiled out without one).
var<private> measure_row: array<f32, MEASURE_DIM>;

// Signal j of inner step t (the env's `step`-th of its episode), with Gaussian sensor noise
// from stream STREAM_SENSOR + step·MEASURE_DIM + j of the episode's key: recorded while t is
// within measure_steps, kept in measure_row for a fused filter.
fn measure_put(local: u32, t: u32, j: u32, v: f32, key: RngKey, step: u32) {
    var x = v;
    let sigma = MEASURE_SIGMA;
    // A noiseless signal draws nothing (σ and j are constants once inlined).
    if (MEASURE_NOISE && sigma[j] != 0.0) {
        x = x + sigma[j] * rng_normal(key, STREAM_SENSOR + step * MEASURE_DIM + j);
    }
    if (FILTERING) {
        measure_row[j] = x;
    }
    if (MEASURING && t < engine.measure_steps) {
        measurements[(t * engine.num_envs + local) * MEASURE_DIM + j] = x;
    }
}

// Signals j..j+2 of a row (j a constant: each signal's σ is then known at compile time; in a
// loop over j the compiler may keep j a variable, and every signal then draws its noise).
fn measure_put3(local: u32, t: u32, j: u32, v: vec3<f32>, key: RngKey, step: u32) {
    measure_put(local, t, j, v.x, key, step);
    measure_put(local, t, j + 1u, v.y, key, step);
    measure_put(local, t, j + 2u, v.z, key, step);
}

// Signals j..j+3 of a row (j a constant, as for measure_put3).
fn measure_put4(local: u32, t: u32, j: u32, v: vec4<f32>, key: RngKey, step: u32) {
    measure_put(local, t, j, v.x, key, step);
    measure_put(local, t, j + 1u, v.y, key, step);
    measure_put(local, t, j + 2u, v.z, key, step);
    measure_put(local, t, j + 3u, v.w, key, step);
}

// The env calls this after the last signal of a row: a fused filter consumes the row.
fn measure_end() {
    if (FILTERING) {
        filter_row();
    }
}

// The key ξ and the params of `episode` are made with (episode 0 when held for the lifetime).
fn params_key(env: u32, episode: u32) -> RngKey {
    return env_key(env, select(episode, 0u, engine.hold_params != 0u));
}

// ξ of env i (global `env`) for `episode`: drawn and stored when `fresh` or when parameters
// are resampled at every reset, else the stored row (the first draw or what set_xi wrote).
fn load_params(i: u32, env: u32, episode: u32, fresh: bool) -> Params {
    let k = params_key(env, episode);
    let draw = fresh || engine.hold_params == 0u;
    var x: array<f32, MAX_PARAMS>;
    for (var j = 0u; j < NUM_PARAMS; j = j + 1u) {
        if (draw) {
            let d = engine.dists[j];
            var v: f32;
            if (d.kind == DIST_TABLE) {
                v = table[(env % engine.table_rows) * engine.table_cols + d.count];
            } else {
                v = dist_sample(d, k, STREAM_PARAMS + j);
            }
            xi[i * XI_DIM + j] = v;
            x[j] = v;
        } else {
            x[j] = xi[i * XI_DIM + j];
        }
    }
    return env_make_params(x, k);
}

fn write_obs(local: u32, p: Params, s: State) {
    let o = env_observe(p, s);
    let base = local * OBS_DIM;
    for (var j = 0u; j < OBS_DIM; j = j + 1u) {
        obs[base + j] = o[j];
    }
}

fn write_final_obs(local: u32, p: Params, s: State) {
    let o = env_observe(p, s);
    let base = local * OBS_DIM;
    for (var j = 0u; j < OBS_DIM; j = j + 1u) {
        final_obs[base + j] = o[j];
    }
}

@compute @workgroup_size(64)
fn reset_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= engine.num_envs) { return; }
    let env = engine.env_offset + i;
    let p = load_params(i, env, 0u, true);
    let s = env_reset(p, env_key(env, 0u), engine.desync != 0u);
    var slot: Slot;
    params[i] = p;
    states[i] = s;
    slots[i] = slot;
    write_obs(i, p, s);
    if (FILTERING) {
        filter_prior();
        filter_end(i);
    }
}

// Loads env i's action, replacing NaN/inf entries by the default and clipping to bounds.
fn load_action(i: u32) -> array<f32, MAX_ACTION> {
    var a: array<f32, MAX_ACTION>;
    var bad = 0u;
    for (var j = 0u; j < ACTION_DIM; j = j + 1u) {
        var x = actions[i * ACTION_DIM + j];
        if (!is_finite(x)) {
            x = engine.action_default[j / 4u][j % 4u];
            bad = bad + 1u;
        }
        a[j] = clamp(x, engine.action_lo[j / 4u][j % 4u], engine.action_hi[j / 4u][j % 4u]);
    }
    if (bad > 0u) { atomicAdd(&counters[0], bad); }
    return a;
}

// K agent steps with same-step autoreset. The inner loop steps until this env's episode
// ends (or K is reached); the reset runs outside it, so the costly reset path is entered
// once per episode end instead of being carried, masked, through every step.
@compute @workgroup_size(64)
fn step_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= engine.num_envs) { return; }
    let env = engine.env_offset + i;
    var s = states[i];
    var p = params[i];
    var slot = slots[i];
    let a = load_action(i);
    var trace_t = 0u;
    if (FILTERING) { filter_begin(i); }
    slot.reward_sum = 0.0;
    slot.episodes_done = 0u;
    var k = 0u;
    var aux = 0.0;
    loop {
        if (k >= engine.k_steps) { break; }
        let key = env_key(env, slot.episode);
        var ended = false;
        loop {
            if (k >= engine.k_steps) { break; }
            let out = env_step(p, &s, a, StepCtx(i, key), &trace_t);
            k = k + 1u;
            slot.reward = out.reward;
            slot.reward_sum = slot.reward_sum + out.reward;
            slot.ep_return = slot.ep_return + out.reward;
            slot.ep_metric = slot.ep_metric + out.metric;
            slot.ep_len = slot.ep_len + 1u;
            slot.ep_inner = slot.ep_inner + out.inner_steps;
            slot.flags = select(0u, 1u, out.terminated) | select(0u, 2u, out.truncated);
            if (slot.flags != 0u) {
                ended = true;
                aux = out.aux;
                break;
            }
        }
        if (ended) {
            if (k == engine.k_steps) { write_final_obs(i, p, s); }
            slot.last_return = slot.ep_return;
            slot.last_len = slot.ep_len;
            slot.last_inner = slot.ep_inner;
            slot.last_metric = slot.ep_metric;
            slot.last_aux = aux;
            slot.episodes_done = slot.episodes_done + 1u;
            slot.episode = slot.episode + 1u;
            slot.ep_return = 0.0;
            slot.ep_metric = 0.0;
            slot.ep_len = 0u;
            slot.ep_inner = 0u;
            p = load_params(i, env, slot.episode, false);
            s = env_reset(p, env_key(env, slot.episode), false);
            // A new episode: the fused filter starts again from its prior.
            if (FILTERING) { filter_prior(); }
        }
    }
    // Rows past this env's inner steps of the dispatch read 0 (no stale rows, no clear).
    if (MEASURING) {
        for (var t = trace_t; t < engine.measure_steps; t = t + 1u) {
            for (var j = 0u; j < MEASURE_DIM; j = j + 1u) {
                measurements[(t * engine.num_envs + i) * MEASURE_DIM + j] = 0.0;
            }
        }
    }
    states[i] = s;
    params[i] = p;
    slots[i] = slot;
    write_obs(i, p, s);
    if (FILTERING) { filter_end(i); }
}

// Rebuilds every env's Params from its stored ξ (after set_xi): the physics uses the new
// values from the next step on, without a reset.
@compute @workgroup_size(64)
fn params_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= engine.num_envs) { return; }
    let env = engine.env_offset + i;
    var x: array<f32, MAX_PARAMS>;
    for (var j = 0u; j < NUM_PARAMS; j = j + 1u) {
        x[j] = xi[i * XI_DIM + j];
    }
    params[i] = env_make_params(x, params_key(env, slots[i].episode));
}
