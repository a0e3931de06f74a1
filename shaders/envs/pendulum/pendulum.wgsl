// envs/pendulum/pendulum.wgsl — Gymnasium's Pendulum-v1 (see src/envs/pendulum/mod.rs for the tables):
// semi-implicit Euler at dt = 0.05 s, speed clip ±8, torque clip ±2 (the runner clips the
// action to the declared bounds), reward −(norm(θ)² + 0.1·θ̇² + 0.001·u²) on the state before
// the step, truncated after 200 steps, never terminated. Rust twins: TWINS in src/envs/pendulum/mod.rs.

const TRACE_DIM: u32 = 4u;

// Constant across envs: `struct EnvConfig { dt, max_speed, max_torque, max_steps }` and
// `const cfg` are generated in front of this file from the Rust config
// (PendulumConfig::fields in src/envs/pendulum/mod.rs).

struct State {
    th: f32,      // angle from upright, rad (unwrapped)
    thdot: f32,   // rad/s
    step: u32,    // steps taken in this episode
    _pad0: u32,
}

struct Params {
    grav: f32,    // 3g / (2l)
    torque: f32,  // 3 / (m l²)
    _pad0: f32,
    _pad1: f32,
}

// ((x + π) mod 2π) − π with a non-negative modulus (NumPy's `%`).
fn angle_normalize(x: f32) -> f32 {
    let y = x + PI;
    return y - 2.0 * PI * floor(y / (2.0 * PI)) - PI;
}

fn env_make_params(xi: array<f32, MAX_PARAMS>, k: RngKey) -> Params {
    var p: Params;
    p.grav = 3.0 * xi[0] / (2.0 * xi[2]);
    p.torque = 3.0 / (xi[1] * xi[2] * xi[2]);
    return p;
}

fn env_reset(p: Params, k: RngKey, desync: bool) -> State {
    var s: State;
    s.th = -PI + 2.0 * PI * rng_uniform(k, STREAM_RESET);
    s.thdot = -1.0 + 2.0 * rng_uniform(k, STREAM_RESET + 1u);
    if (desync) {
        s.step = rng_index(k, STREAM_RESET + 2u, cfg.max_steps);
    }
    return s;
}

fn env_step(p: Params, s: ptr<function, State>, a: array<f32, MAX_ACTION>, ctx: StepCtx,
            trace_t: ptr<function, u32>) -> StepOutcome {
    let u = a[0];
    let th = (*s).th;
    let thdot = (*s).thdot;
    let an = angle_normalize(th);
    let cost = an * an + 0.1 * thdot * thdot + 0.001 * u * u;
    let newthdot = clamp(thdot + (p.grav * sin(th) + p.torque * u) * cfg.dt, -cfg.max_speed, cfg.max_speed);
    (*s).th = th + newthdot * cfg.dt;
    (*s).thdot = newthdot;
    (*s).step = (*s).step + 1u;
    if (measure_enabled(*trace_t)) {
        measure_put(ctx.local, *trace_t, 0u, (*s).th, ctx.key, (*s).step);
        measure_put(ctx.local, *trace_t, 1u, newthdot, ctx.key, (*s).step);
        measure_end();
    }
    if (trace_enabled(ctx.local, *trace_t)) {
        trace_put(ctx.local, *trace_t, 0u, f32((*s).step) * cfg.dt);
        trace_put(ctx.local, *trace_t, 1u, (*s).th);
        trace_put(ctx.local, *trace_t, 2u, newthdot);
        trace_put(ctx.local, *trace_t, 3u, u);
    }
    *trace_t = *trace_t + 1u;
    var out: StepOutcome;
    out.reward = -cost;
    out.metric = cost;
    out.inner_steps = 1u;
    out.aux = abs(angle_normalize((*s).th));
    out.terminated = false;
    out.truncated = (*s).step >= cfg.max_steps;
    return out;
}

fn env_observe(p: Params, s: State) -> array<f32, MAX_OBS> {
    var o: array<f32, MAX_OBS>;
    o[0] = cos(s.th);
    o[1] = sin(s.th);
    o[2] = s.thdot;
    return o;
}
