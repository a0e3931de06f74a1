// sysid_octo.wgsl — identification of the octorotor's winding resistances on the device,
// from the measurement buffer the runner wrote (`[S, n, 24]`: ω1..8, v1..8, i1..8 per row),
// as kernels of their own after the step (the UKF can also ride inside the step:
// ukf_fused.wgsl). One thread per (env, half); the four rotors of a half are the lanes of a
// vec4 and each lane is an independent filter on (ω, θ = ln(R/R0)). Twins:
// src/sysid/ukf.rs (ukf_row), src/sysid/pf.rs (pf_row, systematic_resample). Composed after
// common.wgsl, the env's `cfg`, motor.wgsl, octo_filter.wgsl (the model and the UKF's row)
// and the constants PF_P, STREAM_ESTIMATOR, ESS_MIN and Q_W besides those octo_filter.wgsl
// names, all WGSL `const`s written in front of the shader (src/sysid/gpu.rs): as uniforms,
// a software adapter would load them per lane.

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

// ---------------------------------------------------------------------------------------
// UKF (its row in octo_filter.wgsl)

fn ukf_write_est(i: u32, h: u32, st: UkfLanes) {
    let e = (i * 2u + h) * 3u;
    est[e] = ukf_mean(st);
    est[e + 1u] = ukf_std(st);
    est[e + 2u] = vec4<f32>(0.0);
}

@compute @workgroup_size(64)
fn ukf_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var x = gid.x; x < 2u * args.n; x += args.stride) {
        let i = x / 2u;
        let h = x % 2u;
        let base = (i * 2u + h) * 5u;
        var st = UkfLanes(state[base], state[base + 1u], state[base + 2u], state[base + 3u], state[base + 4u]);
        for (var t = 0u; t < args.rows; t++) {
            st = ukf_row(st, meas4(t, i, 4u * h), meas4(t, i, 8u + 4u * h), meas4(t, i, 16u + 4u * h));
        }
        state[base] = st.mw;
        state[base + 1u] = st.mt;
        state[base + 2u] = st.pww;
        state[base + 3u] = st.pwt;
        state[base + 4u] = st.ptt;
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
        let st = ukf_prior();
        let base = (i * 2u + h) * 5u;
        state[base] = st.mw;
        state[base + 1u] = st.mt;
        state[base + 2u] = st.pww;
        state[base + 3u] = st.pwt;
        state[base + 4u] = st.ptt;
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
