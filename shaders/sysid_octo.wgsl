// sysid_octo.wgsl — identification of the octorotor's winding resistances on the device,
// from the measurement buffer the runner wrote (`[S, n, 24]`: ω1..8, v1..8, i1..8 per row).
// One thread per (env, half); the four rotors of a half are the lanes of a vec4 and each
// lane is an independent filter on (ω, θ = ln(R/R0)). Twins: src/sysid/octo_model.rs
// (predict_w, current_of), src/sysid/ukf.rs (ukf_row), src/sysid/pf.rs (pf_row,
// systematic_resample). Composed after common.wgsl, the env's `cfg`, motor.wgsl and the
// constants N_SUB, SAT_BAND, THETA_MIN, THETA_MAX, PF_P, STREAM_ESTIMATOR and the
// coefficients below.

// The filter's coefficients (UKF_C, UKF_WM0, UKF_WC0, UKF_WI, R_W, R_I, Q_W2, Q_T2, GATE2,
// JUMP_VAR, ESS_MIN, P0_T, W0, P0_W2, Q_W, USE_CURRENT) are `const`s written in front of
// the shader (src/sysid/gpu.rs): as uniforms, a software adapter loads them per lane.
struct FilterArgs {
    n: u32,
    rows: u32,
    env_offset: u32,
    seed_lo: u32,
    seed_hi: u32,
    stride: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> args: FilterArgs;
@group(0) @binding(1) var<storage, read> measurements: array<f32>;
// UKF: [env][half][5] (m_ω, m_θ, P_ωω, P_ωθ, P_θθ); PF: [env][half][PF_P][3] (ω, θ, w).
@group(0) @binding(2) var<storage, read_write> state: array<vec4<f32>>;
// [env][half][3]: mean R/R0, its std, the PF's jump flag.
@group(0) @binding(3) var<storage, read_write> est: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> reset_flags: array<u32>;
@group(0) @binding(5) var<storage, read_write> row_counter: array<u32>;

const MEASURE_DIM: u32 = 24u;

fn meas4(t: u32, i: u32, first: u32) -> vec4<f32> {
    let b = (t * args.n + i) * MEASURE_DIM + first;
    return vec4<f32>(measurements[b], measurements[b + 1u], measurements[b + 2u], measurements[b + 3u]);
}

fn finite4(x: vec4<f32>) -> vec4<bool> {
    // Not NaN and not ±∞ (the largest f32 is 3.4e38).
    return (x == x) & (abs(x) <= vec4<f32>(3.4e38));
}

fn clamp_theta(t: vec4<f32>) -> vec4<f32> {
    return clamp(t, vec4<f32>(THETA_MIN), vec4<f32>(THETA_MAX));
}

// ω at the end of a control period that began at `w`, under the measured voltage `v`.
fn predict_w(w: vec4<f32>, th: vec4<f32>, v_in: vec4<f32>) -> vec4<f32> {
    let v = clamp(v_in, vec4<f32>(0.0), vec4<f32>(cfg.v_max));
    let g = cfg.km / (cfg.r0 * exp(th));
    let a = cfg.izzm / cfg.h_motor;
    let sat = (v >= vec4<f32>(cfg.v_max - SAT_BAND)) | (v <= vec4<f32>(SAT_BAND));
    var out = motor_root(g * cfg.ke, g * v);
    // The held-voltage steps only where a lane is saturated (rare in flight).
    if (any(sat)) {
        var held = max(w, vec4<f32>(0.0));
        for (var j = 0u; j < N_SUB; j++) {
            held = motor_root(a + g * cfg.ke, a * held + g * v);
        }
        out = select(out, held, sat);
    }
    return out;
}

fn current_of(w: vec4<f32>, th: vec4<f32>, v_in: vec4<f32>) -> vec4<f32> {
    return (clamp(v_in, vec4<f32>(0.0), vec4<f32>(cfg.v_max)) - cfg.ke * w) / (cfg.r0 * exp(th));
}

// ---------------------------------------------------------------------------------------
// UKF

fn ukf_row(st: ptr<function, array<vec4<f32>, 5>>, z_w: vec4<f32>, v: vec4<f32>, z_i: vec4<f32>) {
    let ok = finite4(z_w) & finite4(v) & finite4(z_i);
    let mw = (*st)[0];
    let mt = (*st)[1];
    // The prediction's five sigma points written out (no array indexed in a loop: a
    // software adapter keeps such arrays in memory, per lane): as in `sigma_points` of
    // src/sysid/ukf.rs, (m_ω, m_θ), (m_ω ± c·L11, m_θ ± c·L21), (m_ω, m_θ ± c·L22).
    let l11 = sqrt(max((*st)[2], vec4<f32>(1e-12)));
    let l21 = (*st)[3] / l11;
    let l22 = sqrt(max((*st)[4] - l21 * l21, vec4<f32>(1e-12)));
    let t1 = mt + UKF_C * l21;
    let t2 = mt + UKF_C * l22;
    let t3 = mt - UKF_C * l21;
    let t4 = mt - UKF_C * l22;
    let wf0 = predict_w(mw, clamp_theta(mt), v);
    let wf1 = predict_w(mw + UKF_C * l11, clamp_theta(t1), v);
    let wf2 = predict_w(mw, clamp_theta(t2), v);
    let wf3 = predict_w(mw - UKF_C * l11, clamp_theta(t3), v);
    let wf4 = predict_w(mw, clamp_theta(t4), v);
    let mean_w = UKF_WM0 * wf0 + UKF_WI * (wf1 + wf2 + wf3 + wf4);
    var qww = UKF_WC0 * (wf0 - mean_w) * (wf0 - mean_w);
    var qwt = vec4<f32>(0.0);
    let d1 = wf1 - mean_w;
    qww += UKF_WI * d1 * d1;
    qwt += UKF_WI * d1 * (t1 - mt);
    let d2 = wf2 - mean_w;
    qww += UKF_WI * d2 * d2;
    qwt += UKF_WI * d2 * (t2 - mt);
    let d3 = wf3 - mean_w;
    qww += UKF_WI * d3 * d3;
    qwt += UKF_WI * d3 * (t3 - mt);
    let d4 = wf4 - mean_w;
    qww += UKF_WI * d4 * d4;
    qwt += UKF_WI * d4 * (t4 - mt);
    let pww = qww + Q_W2;
    let pwt = qwt;
    let ptt = (*st)[4] + Q_T2;
    // The update's sigma points, redrawn around (m̄_ω, m_θ), written out as above; the
    // current's terms only with a current sensor (USE_CURRENT is a constant).
    let use_i = USE_CURRENT;
    var zhat_i = vec4<f32>(0.0);
    var s_wi = vec4<f32>(0.0);
    var s_ii = vec4<f32>(0.0);
    var c_ti = vec4<f32>(0.0);
    if (use_i) {
        let u11 = sqrt(max(pww, vec4<f32>(1e-12)));
        let u21 = pwt / u11;
        let u22 = sqrt(max(ptt - u21 * u21, vec4<f32>(1e-12)));
        let w1 = mean_w + UKF_C * u11;
        let w3 = mean_w - UKF_C * u11;
        let r1 = mt + UKF_C * u21;
        let r2 = mt + UKF_C * u22;
        let r3 = mt - UKF_C * u21;
        let r4 = mt - UKF_C * u22;
        let z0 = current_of(mean_w, clamp_theta(mt), v);
        let z1 = current_of(w1, clamp_theta(r1), v);
        let z2 = current_of(mean_w, clamp_theta(r2), v);
        let z3 = current_of(w3, clamp_theta(r3), v);
        let z4 = current_of(mean_w, clamp_theta(r4), v);
        zhat_i = UKF_WM0 * z0 + UKF_WI * (z1 + z2 + z3 + z4);
        let e0 = z0 - zhat_i;
        s_wi += UKF_WC0 * (mean_w - mean_w) * e0;
        s_ii += UKF_WC0 * e0 * e0;
        c_ti += UKF_WC0 * (mt - mt) * e0;
        let e1 = z1 - zhat_i;
        s_wi += UKF_WI * (w1 - mean_w) * e1;
        s_ii += UKF_WI * e1 * e1;
        c_ti += UKF_WI * (r1 - mt) * e1;
        let e2 = z2 - zhat_i;
        s_wi += UKF_WI * (mean_w - mean_w) * e2;
        s_ii += UKF_WI * e2 * e2;
        c_ti += UKF_WI * (r2 - mt) * e2;
        let e3 = z3 - zhat_i;
        s_wi += UKF_WI * (w3 - mean_w) * e3;
        s_ii += UKF_WI * e3 * e3;
        c_ti += UKF_WI * (r3 - mt) * e3;
        let e4 = z4 - zhat_i;
        s_wi += UKF_WI * (mean_w - mean_w) * e4;
        s_ii += UKF_WI * e4 * e4;
        c_ti += UKF_WI * (r4 - mt) * e4;
    }
    let a = pww + R_W;
    let b = s_wi;
    let d = select(vec4<f32>(1.0), s_ii + R_I, use_i);
    let det = a * d - b * b;
    let ia = d / det;
    let ib = -b / det;
    let id = a / det;
    let nu_w = z_w - mean_w;
    let nu_i = select(vec4<f32>(0.0), z_i - zhat_i, use_i);
    let k_ww = pww * ia + s_wi * ib;
    let k_wi = pww * ib + s_wi * id;
    let k_tw = pwt * ia + c_ti * ib;
    let k_ti = pwt * ib + c_ti * id;
    let nis = nu_w * nu_w / a;
    let new_ww0 = pww - (k_ww * pww + k_wi * s_wi);
    let new_wt = pwt - (k_ww * pwt + k_wi * c_ti);
    var new_tt = ptt - (k_tw * pwt + k_ti * c_ti);
    new_tt += select(vec4<f32>(0.0), vec4<f32>(JUMP_VAR), nis > vec4<f32>(GATE2));
    let reach = UKF_C * sqrt(ptt);
    let new_ww = max(new_ww0, vec4<f32>(1e-6));
    new_tt = max(new_tt, vec4<f32>(1e-12));
    let lim = 0.999 * sqrt(new_ww * new_tt);
    (*st)[0] = select(mw, mean_w + k_ww * nu_w + k_wi * nu_i, ok);
    (*st)[1] = select(mt, clamp_theta(mt + clamp(k_tw * nu_w + k_ti * nu_i, -reach, reach)), ok);
    (*st)[2] = select((*st)[2], new_ww, ok);
    (*st)[3] = select((*st)[3], clamp(new_wt, -lim, lim), ok);
    (*st)[4] = select((*st)[4], new_tt, ok);
}

fn ukf_write_est(i: u32, h: u32, st: array<vec4<f32>, 5>) {
    let k = exp(st[1]);
    let e = (i * 2u + h) * 3u;
    est[e] = k;
    est[e + 1u] = k * sqrt(max(st[4], vec4<f32>(0.0)));
    est[e + 2u] = vec4<f32>(0.0);
}

@compute @workgroup_size(64)
fn ukf_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var x = gid.x; x < 2u * args.n; x += args.stride) {
        let i = x / 2u;
        let h = x % 2u;
        let base = (i * 2u + h) * 5u;
        var st: array<vec4<f32>, 5>;
        for (var f = 0u; f < 5u; f++) {
            st[f] = state[base + f];
        }
        for (var t = 0u; t < args.rows; t++) {
            ukf_row(&st, meas4(t, i, 4u * h), meas4(t, i, 8u + 4u * h), meas4(t, i, 16u + 4u * h));
        }
        for (var f = 0u; f < 5u; f++) {
            state[base + f] = st[f];
        }
        ukf_write_est(i, h, st);
    }
}

@compute @workgroup_size(64)
fn ukf_reset(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var x = gid.x; x < 2u * args.n; x += args.stride) {
        if (reset_flags[x] == 0u) {
            continue;
        }
        reset_flags[x] = 0u;
        let i = x / 2u;
        let h = x % 2u;
        var st: array<vec4<f32>, 5>;
        st[0] = vec4<f32>(W0);
        st[1] = vec4<f32>(0.0);
        st[2] = vec4<f32>(P0_W2);
        st[3] = vec4<f32>(0.0);
        st[4] = vec4<f32>(P0_T * P0_T);
        let base = (i * 2u + h) * 5u;
        for (var f = 0u; f < 5u; f++) {
            state[base + f] = st[f];
        }
        ukf_write_est(i, h, st);
    }
}

// ---------------------------------------------------------------------------------------
// Particle filter

fn pidx(i: u32, h: u32, j: u32, f: u32) -> u32 {
    return ((i * 2u + h) * PF_P + j) * 3u + f;
}

// Stream base of each lane (rotor 4h + l): ESTIMATOR + rotor·(3P + 1).
fn pf_bases(h: u32) -> vec4<u32> {
    let r = vec4<u32>(4u * h, 4u * h + 1u, 4u * h + 2u, 4u * h + 3u);
    return vec4<u32>(STREAM_ESTIMATOR) + r * (3u * PF_P + 1u);
}

fn normal4(k: RngKey, s: vec4<u32>) -> vec4<f32> {
    return vec4<f32>(rng_normal(k, s.x), rng_normal(k, s.y), rng_normal(k, s.z), rng_normal(k, s.w));
}

// Weighted mean and std of e^θ over the cloud.
fn pf_moments(i: u32, h: u32, jump: vec4<f32>) {
    var mk = vec4<f32>(0.0);
    var mkk = vec4<f32>(0.0);
    for (var j = 0u; j < PF_P; j++) {
        let k = exp(state[pidx(i, h, j, 1u)]);
        let w = state[pidx(i, h, j, 2u)];
        mk += w * k;
        mkk += w * k * k;
    }
    let e = (i * 2u + h) * 3u;
    est[e] = mk;
    est[e + 1u] = sqrt(max(mkk - mk * mk, vec4<f32>(0.0)));
    est[e + 2u] = jump;
}

// Systematic resampling of lane l with offset u0 ∈ [0, 1).
fn pf_resample(i: u32, h: u32, l: u32, u0: f32) {
    var old: array<vec3<f32>, PF_P>;
    for (var j = 0u; j < PF_P; j++) {
        old[j] = vec3<f32>(state[pidx(i, h, j, 0u)][l], state[pidx(i, h, j, 1u)][l], state[pidx(i, h, j, 2u)][l]);
    }
    var j = 0u;
    var cdf = old[0].z;
    let w = 1.0 / f32(PF_P);
    for (var k = 0u; k < PF_P; k++) {
        let u = (u0 + f32(k)) / f32(PF_P);
        while (cdf < u && j < PF_P - 1u) {
            j += 1u;
            cdf += old[j].z;
        }
        state[pidx(i, h, k, 0u)][l] = old[j].x;
        state[pidx(i, h, k, 1u)][l] = old[j].y;
        state[pidx(i, h, k, 2u)][l] = w;
    }
}

fn pf_lane_row(i: u32, h: u32, key: RngKey, z_w: vec4<f32>, v: vec4<f32>) {
    let base = pf_bases(h);
    let e = (i * 2u + h) * 3u;
    let jump = est[e + 2u];
    let sd_t = sqrt(Q_T2 + jump * JUMP_VAR);
    let ok = finite4(z_w) & finite4(v);
    var sw = vec4<f32>(0.0);
    var sww = vec4<f32>(0.0);
    var lmax = vec4<f32>(-1e30);
    for (var j = 0u; j < PF_P; j++) {
        let nt = normal4(key, base + vec4<u32>(j));
        let nw = normal4(key, base + vec4<u32>(PF_P + j));
        let old_w = state[pidx(i, h, j, 2u)];
        let th = clamp_theta(state[pidx(i, h, j, 1u)] + sd_t * nt);
        let w = predict_w(state[pidx(i, h, j, 0u)], th, v) + Q_W * nw;
        sw += old_w * w;
        sww += old_w * w * w;
        let err = z_w - w;
        let lw = log(max(old_w, vec4<f32>(1e-30))) - 0.5 * err * err / R_W;
        lmax = max(lmax, lw);
        state[pidx(i, h, j, 0u)] = w;
        state[pidx(i, h, j, 1u)] = th;
        // A non-finite row keeps the old weights (the cloud still moved).
        state[pidx(i, h, j, 2u)] = select(old_w, lw, ok);
    }
    let var_w = max(sww - sw * sw, vec4<f32>(0.0));
    let err = z_w - sw;
    let nis = err * err / (var_w + R_W);
    let next_jump = select(vec4<f32>(0.0), vec4<f32>(1.0), ok & (nis > vec4<f32>(GATE2)) & vec4<bool>(JUMP_VAR > 0.0));
    lmax = select(vec4<f32>(0.0), lmax, ok);
    var sum = vec4<f32>(0.0);
    for (var j = 0u; j < PF_P; j++) {
        let lw = state[pidx(i, h, j, 2u)];
        let w = select(lw, exp(lw - lmax), ok);
        state[pidx(i, h, j, 2u)] = w;
        sum += w;
    }
    sum = select(vec4<f32>(1.0), sum, ok);
    var s2 = vec4<f32>(0.0);
    for (var j = 0u; j < PF_P; j++) {
        let w = state[pidx(i, h, j, 2u)] / sum;
        state[pidx(i, h, j, 2u)] = w;
        s2 += w * w;
    }
    pf_moments(i, h, next_jump);
    let resample = ok & (vec4<f32>(1.0) / s2 < vec4<f32>(ESS_MIN));
    for (var l = 0u; l < 4u; l++) {
        if (resample[l]) {
            pf_resample(i, h, l, rng_uniform(key, base[l] + 2u * PF_P));
        }
    }
}

fn filter_key(i: u32, row: u32) -> RngKey {
    return RngKey(args.seed_lo, args.seed_hi, args.env_offset + i, row);
}

@compute @workgroup_size(64)
fn pf_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var x = gid.x; x < 2u * args.n; x += args.stride) {
        let i = x / 2u;
        let h = x % 2u;
        let start = row_counter[x];
        for (var t = 0u; t < args.rows; t++) {
            pf_lane_row(i, h, filter_key(i, start + t), meas4(t, i, 4u * h), meas4(t, i, 8u + 4u * h));
        }
        row_counter[x] = start + args.rows;
    }
}

@compute @workgroup_size(64)
fn pf_reset(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var x = gid.x; x < 2u * args.n; x += args.stride) {
        if (reset_flags[x] == 0u) {
            continue;
        }
        reset_flags[x] = 0u;
        let i = x / 2u;
        let h = x % 2u;
        let key = filter_key(i, row_counter[x]);
        let base = pf_bases(h) + vec4<u32>(2u * PF_P + 1u);
        let w = 1.0 / f32(PF_P);
        for (var j = 0u; j < PF_P; j++) {
            state[pidx(i, h, j, 0u)] = vec4<f32>(W0);
            state[pidx(i, h, j, 1u)] = clamp_theta(P0_T * normal4(key, base + vec4<u32>(j)));
            state[pidx(i, h, j, 2u)] = vec4<f32>(w);
        }
        pf_moments(i, h, vec4<f32>(0.0));
    }
}
