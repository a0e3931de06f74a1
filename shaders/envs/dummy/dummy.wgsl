// envs/dummy/dummy.wgsl — a trivial env (EnvPool's `dummy`) on which the runner's plumbing is tested:
// ξ = (gain, length); reward gain·a; terminated when a reaches +1, truncated after `length`
// steps. See src/envs/dummy/mod.rs for the tables. Rust twins: TWINS in src/envs/dummy/mod.rs.

const TRACE_DIM: u32 = 2u;

struct State {
    step: u32,    // steps taken in this episode
    start: f32,   // a uniform draw of the reset stream (tests the RNG layout)
    last_a: f32,  // the last action
    _pad0: u32,
}

struct Params {
    gain: f32,
    length: u32,
    _pad0: u32,
    _pad1: u32,
}

fn env_make_params(xi: array<f32, MAX_PARAMS>, k: RngKey) -> Params {
    var p: Params;
    p.gain = xi[0];
    p.length = u32(round(xi[1]));
    return p;
}

fn env_reset(p: Params, k: RngKey, desync: bool) -> State {
    var s: State;
    s.start = rng_uniform(k, STREAM_RESET);
    if (desync) {
        s.step = rng_index(k, STREAM_RESET + 1u, p.length);
    }
    return s;
}

fn env_step(p: Params, s: ptr<function, State>, a: array<f32, MAX_ACTION>, ctx: StepCtx,
            trace_t: ptr<function, u32>) -> StepOutcome {
    (*s).step = (*s).step + 1u;
    (*s).last_a = a[0];
    var out: StepOutcome;
    out.reward = p.gain * a[0];
    if (measure_enabled(*trace_t)) {
        measure_put(ctx.local, *trace_t, 0u, p.gain, ctx.key, (*s).step);
        measure_put(ctx.local, *trace_t, 1u, f32((*s).step), ctx.key, (*s).step);
        measure_end();
    }
    if (trace_enabled(ctx.local, *trace_t)) {
        trace_put(ctx.local, *trace_t, 0u, f32((*s).step));
        trace_put(ctx.local, *trace_t, 1u, out.reward);
    }
    *trace_t = *trace_t + 1u;
    out.metric = a[0];
    out.inner_steps = 1u;
    out.aux = f32((*s).step);
    out.terminated = a[0] >= 1.0;
    out.truncated = !out.terminated && (*s).step >= p.length;
    return out;
}

fn env_observe(p: Params, s: State) -> array<f32, MAX_OBS> {
    var o: array<f32, MAX_OBS>;
    o[0] = p.gain;
    o[1] = f32(s.step);
    o[2] = s.last_a;
    o[3] = s.start;
    return o;
}
