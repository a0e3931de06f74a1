// sysid/octorotor/kernels.wgsl — identification of the octorotor's winding resistances on the device,
// from the measurement buffer the runner wrote (`[S, n, 24]`: ω1..8, v1..8, i1..8 per row),
// as kernels of their own after the step (the UKF can also ride inside the step:
// sysid/octorotor/ukf_fused.wgsl). One thread per (env, half); the four rotors of a half are the lanes of a
// vec4 and each lane is an independent filter on (ω, θ = ln(R/R0)). Twins:
// KERNELS_TWINS in src/sysid/octorotor/kernels.rs. Composed after
// engine/common.wgsl, the env's `cfg`, envs/octorotor/motor.wgsl, sysid/octorotor/filter.wgsl (the model and the UKF's row),
// sysid/fmath.wgsl and the constants PF_P, STREAM_ESTIMATOR, ESS_MIN, Q_W and HALF_INV_RW besides
// those sysid/octorotor/filter.wgsl
// names, all WGSL `const`s written in front of the shader (src/sysid/octorotor/kernels.rs): as uniforms,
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
// UKF: [env][half][5] (m_ω, m_θ, P_ωω, P_ωθ, P_θθ); PF: [env][half] (L, [PF_P][3] (ω, θ, ℓ)).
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
// UKF (its row in sysid/octorotor/filter.wgsl)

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
// Particle filter: per lane a cloud of (ω, θ, ℓ), ℓ an unnormalised log weight, and the
// lane's log normaliser L (the weights are e^(ℓ − L)), updated in one pass per row with a
// running log-sum-exp; exp, ln and the normals by sysid/fmath.wgsl.

// Lane block of (env i, half h): [L, particle 0's (ω, θ, ℓ), particle 1's, …].
fn pf_lane(i: u32, h: u32) -> u32 {
    return (i * 2u + h) * (3u * PF_P + 1u);
}

fn pidx(i: u32, h: u32, j: u32, f: u32) -> u32 {
    return pf_lane(i, h) + 1u + 3u * j + f;
}

// Stream block of each lane (rotor 4h + l): ESTIMATOR + rotor·(2P + 1); in it j < P the
// normal pair (θ walk, ω noise) of particle j, P the resampling offset, P + 1 + j the
// prior draw of particle j.
fn pf_bases(h: u32) -> vec4<u32> {
    let r = vec4<u32>(4u * h, 4u * h + 1u, 4u * h + 2u, 4u * h + 3u);
    return vec4<u32>(STREAM_ESTIMATOR) + r * (2u * PF_P + 1u);
}

struct Pair4 {
    c: vec4<f32>,
    s: vec4<f32>,
}

fn normal_pair4(k: RngKey, s: vec4<u32>) -> Pair4 {
    let a = rng_normal_pair(k, s.x);
    let b = rng_normal_pair(k, s.y);
    let c = rng_normal_pair(k, s.z);
    let d = rng_normal_pair(k, s.w);
    return Pair4(vec4<f32>(a.x, b.x, c.x, d.x), vec4<f32>(a.y, b.y, c.y, d.y));
}

// e^d for a log weight relative to the largest, 0 below e^−40: a weight that small counts
// for nothing, and its products would be subnormal (slow on a CPU without flush-to-zero).
fn pf_weight(d: vec4<f32>) -> vec4<f32> {
    return select(poly_exp4(d), vec4<f32>(0.0), d < vec4<f32>(-40.0));
}

// Running sums over a cloud relative to the largest log weight m so far: Σt, Σt², Σt·k,
// Σt·k² with t = e^(ℓ − m) and k = R/R0 (rescaled when m grows).
struct PfAcc {
    m: vec4<f32>,
    s: vec4<f32>,
    q: vec4<f32>,
    a1: vec4<f32>,
    a2: vec4<f32>,
}

fn pf_acc() -> PfAcc {
    return PfAcc(vec4<f32>(-1e30), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
}

fn pf_push(acc: PfAcc, lw: vec4<f32>, k: vec4<f32>) -> PfAcc {
    let m = max(acc.m, lw);
    let sc = pf_weight(acc.m - m);
    let t = pf_weight(lw - m);
    return PfAcc(m, acc.s * sc + t, acc.q * sc * sc + t * t, acc.a1 * sc + t * k, acc.a2 * sc + t * k * k);
}

// The lane's estimate (mean and std of R/R0, the jump flag) and its log normaliser.
fn pf_finish(i: u32, h: u32, acc: PfAcc, jump: vec4<f32>) {
    let mk = acc.a1 / acc.s;
    let mkk = acc.a2 / acc.s;
    let e = (i * 2u + h) * 3u;
    est[e] = mk;
    est[e + 1u] = sqrt(max(mkk - mk * mk, vec4<f32>(0.0)));
    est[e + 2u] = jump;
    state[pf_lane(i, h)] = acc.m + vec4<f32>(poly_ln(acc.s.x), poly_ln(acc.s.y), poly_ln(acc.s.z), poly_ln(acc.s.w));
}

// Systematic resampling of lane l with offset u0 ∈ [0, 1): particle k copies the first j
// whose cumulative weight reaches (u0 + k)/P; the weights become equal (ℓ = 0, L = ln P).
fn pf_resample(i: u32, h: u32, l: u32, u0: f32) {
    let norm = state[pf_lane(i, h)][l];
    var old: array<vec3<f32>, PF_P>;
    for (var j = 0u; j < PF_P; j++) {
        let w = pf_weight(vec4<f32>(state[pidx(i, h, j, 2u)][l] - norm)).x;
        old[j] = vec3<f32>(state[pidx(i, h, j, 0u)][l], state[pidx(i, h, j, 1u)][l], w);
    }
    var j = 0u;
    var cdf = old[0].z;
    for (var k = 0u; k < PF_P; k++) {
        let u = (u0 + f32(k)) / f32(PF_P);
        while (cdf < u && j < PF_P - 1u) {
            j += 1u;
            cdf += old[j].z;
        }
        state[pidx(i, h, k, 0u)][l] = old[j].x;
        state[pidx(i, h, k, 1u)][l] = old[j].y;
        state[pidx(i, h, k, 2u)][l] = 0.0;
    }
    state[pf_lane(i, h)][l] = poly_ln(f32(PF_P));
}

fn pf_lane_row(i: u32, h: u32, key: RngKey, z_w: vec4<f32>, v: vec4<f32>) {
    let base = pf_bases(h);
    let e = (i * 2u + h) * 3u;
    let jump = est[e + 2u];
    let sd_t = sqrt(Q_T2 + jump * JUMP_VAR);
    let ok = finite4(z_w) & finite4(v);
    let l_old = state[pf_lane(i, h)];
    var sw = vec4<f32>(0.0);
    var sww = vec4<f32>(0.0);
    var acc = pf_acc();
    for (var j = 0u; j < PF_P; j++) {
        let n = normal_pair4(key, base + vec4<u32>(j));
        // The old normalised log weight and weight.
        let lo = state[pidx(i, h, j, 2u)] - l_old;
        let w_old = pf_weight(lo);
        let th = clamp_theta(state[pidx(i, h, j, 1u)] + sd_t * n.c);
        let k = poly_exp4(th);
        let w = predict_w_e(state[pidx(i, h, j, 0u)], k, v) + Q_W * n.s;
        sw += w_old * w;
        sww += w_old * w * w;
        let err = z_w - w;
        // A non-finite row keeps the old weights (the cloud still moved).
        let lw = select(lo, lo - err * err * HALF_INV_RW, ok);
        acc = pf_push(acc, lw, k);
        state[pidx(i, h, j, 0u)] = w;
        state[pidx(i, h, j, 1u)] = th;
        state[pidx(i, h, j, 2u)] = lw;
    }
    let var_w = max(sww - sw * sw, vec4<f32>(0.0));
    let err = z_w - sw;
    let nis = err * err / (var_w + R_W);
    let next_jump = select(vec4<f32>(0.0), vec4<f32>(1.0), ok & (nis > vec4<f32>(GATE2)) & vec4<bool>(JUMP_VAR > 0.0));
    pf_finish(i, h, acc, next_jump);
    // Effective sample size (Σt)²/Σt² of the normalised weights.
    let resample = ok & (acc.s * acc.s / acc.q < vec4<f32>(ESS_MIN));
    for (var l = 0u; l < 4u; l++) {
        if (resample[l]) {
            pf_resample(i, h, l, rng_uniform(key, base[l] + PF_P));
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

// The prior cloud: θ ~ Normal(0, P0_T) (clamped), ω at hover, equal weights.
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
        let base = pf_bases(h) + vec4<u32>(PF_P + 1u);
        var acc = pf_acc();
        for (var j = 0u; j < PF_P; j++) {
            let th = clamp_theta(P0_T * normal_pair4(key, base + vec4<u32>(j)).c);
            state[pidx(i, h, j, 0u)] = vec4<f32>(W0);
            state[pidx(i, h, j, 1u)] = th;
            state[pidx(i, h, j, 2u)] = vec4<f32>(0.0);
            acc = pf_push(acc, vec4<f32>(0.0), poly_exp4(th));
        }
        pf_finish(i, h, acc, vec4<f32>(0.0));
    }
}
