// sysid/assist/pf/kernel.wgsl — the assist env's particle filter on the device, from the
// measurement buffer the runner wrote (`[S, n, 13]`). One thread per env; its PF_P
// particles x = (strength, limit_scale | tremor1..3) live in this chunk's storage buffers.
// Per row: the random walk; the tempered likelihood of (q, q̇) through the env's own
// human sub-steps (`predict` of sysid/assist/model.wgsl), each stage the largest β (bisection)
// keeping the effective sample size at ESS_MIN, with systematic resampling and Liu–West
// shrinkage between stages; ℓ drawn from a clamped command's reading; a last resampling
// if the cloud is left degenerate. Twins, op for op: TWINS in src/sysid/assist/pf/kernel.rs
// (the algorithm: src/sysid/assist/pf/mod.rs).
//
// Composed after the env's `cfg` (Consts::wgsl), engine/common.wgsl, envs/assist/arm.wgsl, sysid/fmath.wgsl,
// sysid/assist/model.wgsl (and its `const`s) and these `const`s (PfConsts::wgsl; as uniforms a
// software adapter would load them per lane): PF_P, PF_MAX_STAGES, STREAM_ESTIMATOR, ESS_MIN,
// SHRINK_A, SHRINK_B, SHRINK_H, EQUAL_LW, WALK, PRIOR_M, PRIOR_S (the last three `X5`s).
//
// The loops over particles hold no branch: llvmpipe runs an `if`'s body under a lane mask
// whether or not a lane takes it, so per-particle work is straight-line and a pass a lane
// does not need is a loop it leaves at once (a loop costs its first trip, no more).
//
// A row is three kinds of dispatch, in one submission (src/sysid/assist/pf/kernel.rs):
// `pf_begin` (the walk), PF_MAX_STAGES × `pf_stage` (one tempering stage each, for the envs
// with likelihood left to take) and `pf_end` (the commands, a last resampling, the
// estimate). llvmpipe ends every loop of an invocation once all its loops together have
// run 65 535 trips (gallivm's loop limiter), and a stage alone takes about 77 trips a
// particle, so one dispatch per stage is what keeps a row's work whole there.

struct FilterArgs {
    n: u32,
    // The measurement row this dispatch works on.
    row: u32,
    stride: u32,
    // Global index of the chunk's first env (the RNG key's env), and the seed.
    env_offset: u32,
    seed_lo: u32,
    seed_hi: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> args: FilterArgs;
@group(0) @binding(1) var<storage, read> measurements: array<f32>;
// [slot][PF_P][5][n]: two copies of the cloud (resampling reads one, writes the other).
@group(0) @binding(2) var<storage, read_write> parts: array<f32>;
// [PF_P][2][n]: normalised log weight, the last stage's log likelihood.
@group(0) @binding(3) var<storage, read_write> wts: array<f32>;
// [n][8]: q_prev, l_min, the share of the row's likelihood left (−1: a row skipped), unused.
@group(0) @binding(4) var<storage, read_write> lanes: array<f32>;
// [n][4]: rows since the reset (the tremor's sign), since the filter was made (the RNG
// clock: the row's key is that of rows − 1 once pf_begin counted it), the slot holding the
// cloud, the row's tempering stages so far.
@group(0) @binding(5) var<storage, read_write> clocks: array<u32>;
// [n][10]: mean 5, std 5.
@group(0) @binding(6) var<storage, read_write> est: array<f32>;
@group(0) @binding(7) var<storage, read_write> reset_flags: array<u32>;

const BISECTIONS: u32 = 30u;

struct Lane {
    q_prev: vec3<f32>,
    l_min: f32,
    left: f32,
    step: u32,
    rows: u32,
    slot: u32,
    stage: u32,
}

fn part_at(slot: u32, j: u32, i: u32) -> u32 {
    return (slot * PF_P + j) * 5u * args.n + i;
}

fn load_part(slot: u32, j: u32, i: u32) -> X5 {
    let b = part_at(slot, j, i);
    let n = args.n;
    return X5(vec2<f32>(parts[b], parts[b + n]), vec3<f32>(parts[b + 2u * n], parts[b + 3u * n], parts[b + 4u * n]));
}

fn store_part(slot: u32, j: u32, i: u32, x: X5) {
    let b = part_at(slot, j, i);
    let n = args.n;
    parts[b] = x.sl.x;
    parts[b + n] = x.sl.y;
    parts[b + 2u * n] = x.t.x;
    parts[b + 3u * n] = x.t.y;
    parts[b + 4u * n] = x.t.z;
}

fn lw_at(j: u32, i: u32) -> u32 {
    return 2u * j * args.n + i;
}

fn ll_at(j: u32, i: u32) -> u32 {
    return (2u * j + 1u) * args.n + i;
}

fn load_lane(i: u32) -> Lane {
    let b = 8u * i;
    let c = 4u * i;
    return Lane(vec3<f32>(lanes[b], lanes[b + 1u], lanes[b + 2u]), lanes[b + 3u], lanes[b + 4u],
                clocks[c], clocks[c + 1u], clocks[c + 2u], clocks[c + 3u]);
}

fn store_lane(i: u32, l: Lane) {
    let b = 8u * i;
    let c = 4u * i;
    lanes[b] = l.q_prev.x;
    lanes[b + 1u] = l.q_prev.y;
    lanes[b + 2u] = l.q_prev.z;
    lanes[b + 3u] = l.l_min;
    lanes[b + 4u] = l.left;
    clocks[c] = l.step;
    clocks[c + 1u] = l.rows;
    clocks[c + 2u] = l.slot;
    clocks[c + 3u] = l.stage;
}

// e^d of a log weight relative to the largest, 0 below e^−40 (subnormals are slow on a CPU
// adapter, and so small a weight counts for nothing).
fn weight_of(d: f32) -> f32 {
    return select(poly_exp(d), 0.0, d < -40.0);
}

// Five standard normals from streams s, s + 1, s + 2 (sysid/fmath.wgsl's pairs).
fn normals5(k: RngKey, s: u32) -> X5 {
    let a = rng_normal_pair(k, s);
    let b = rng_normal_pair(k, s + 1u);
    let c = rng_normal_pair(k, s + 2u);
    return X5(a, vec3<f32>(b, c.x));
}

// x + s ⊙ z.
fn x5_add_scaled(x: X5, s: X5, z: X5) -> X5 {
    return X5(x.sl + s.sl * z.sl, x.t + s.t * z.t);
}

fn x5_select(f: X5, t: X5, c: bool) -> X5 {
    return X5(select(f.sl, t.sl, c), select(f.t, t.t, c));
}

// ---------------------------------------------------------------------------------------
// The draws of a row's key (RngKey(seed, env, rows)), stream ESTIMATOR + …: 3j + k (k < 3)
// particle j's walk (five normals) and its ℓ draw (the sixth); 3P + 3j + k its prior draw
// at a reset; 6P + s·(3P + 1) + 3j + k its jitter at resampling s, + 3P that resampling's
// offset.

fn walk_stream(j: u32) -> u32 {
    return STREAM_ESTIMATOR + 3u * j;
}

fn resample_base(stage: u32) -> u32 {
    return STREAM_ESTIMATOR + 6u * PF_P + stage * (3u * PF_P + 1u);
}

fn filter_key(i: u32, rows: u32) -> RngKey {
    return RngKey(args.seed_lo, args.seed_hi, args.env_offset + i, rows);
}

// ---------------------------------------------------------------------------------------
// Weights: Σ over the particles of t = e^(v − m) and t², v = lw + β·ll, m the largest v.

struct Stats {
    m: f32,
    s: f32,
    s2: f32,
}

fn stats(i: u32, beta: f32) -> Stats {
    var m = -1e30;
    for (var j = 0u; j < PF_P; j++) {
        m = max(m, wts[lw_at(j, i)] + beta * wts[ll_at(j, i)]);
    }
    var s = 0.0;
    var s2 = 0.0;
    for (var j = 0u; j < PF_P; j++) {
        let w = weight_of(wts[lw_at(j, i)] + beta * wts[ll_at(j, i)] - m);
        s += w;
        s2 += w * w;
    }
    return Stats(m, s, s2);
}

fn stats_finite(st: Stats) -> bool {
    return is_finite(st.m) && st.m > -1e30;
}

// The effective sample size (Σt)²/Σt²; 0 when no log weight is finite.
fn ess(st: Stats) -> f32 {
    return select(0.0, st.s * st.s / st.s2, stats_finite(st));
}

// lw ← lw + β·ll, normalised by st (the sums at β); equal weights if none is finite.
fn normalise(i: u32, beta: f32, st: Stats) {
    let ok = stats_finite(st);
    let shift = st.m + poly_ln(st.s);
    for (var j = 0u; j < PF_P; j++) {
        let v = wts[lw_at(j, i)] + beta * wts[ll_at(j, i)] - shift;
        wts[lw_at(j, i)] = select(EQUAL_LW, v, ok);
    }
}

// ---------------------------------------------------------------------------------------
// Resampling.

struct Moments {
    mean: X5,
    cov: P5,
    sw: f32,
}

// Weighted mean and covariance (rows) of the cloud in `slot`, and the sum of its weights.
fn moments(i: u32, slot: u32) -> Moments {
    var sw = 0.0;
    var m = X5(vec2<f32>(0.0), vec3<f32>(0.0));
    for (var j = 0u; j < PF_P; j++) {
        let w = weight_of(wts[lw_at(j, i)]);
        sw += w;
        m = x5_axpy(m, w, load_part(slot, j, i));
    }
    let mean = x5_div(m, sw);
    let z = X5(vec2<f32>(0.0), vec3<f32>(0.0));
    var c = P5(z, z, z, z, z);
    for (var j = 0u; j < PF_P; j++) {
        let w = weight_of(wts[lw_at(j, i)]);
        let d = x5_sub(load_part(slot, j, i), mean);
        c.r0 = x5_axpy(c.r0, w * d.sl.x, d);
        c.r1 = x5_axpy(c.r1, w * d.sl.y, d);
        c.r2 = x5_axpy(c.r2, w * d.t.x, d);
        c.r3 = x5_axpy(c.r3, w * d.t.y, d);
        c.r4 = x5_axpy(c.r4, w * d.t.z, d);
    }
    let cov = P5(x5_div(c.r0, sw), x5_div(c.r1, sw), x5_div(c.r2, sw), x5_div(c.r3, sw), x5_div(c.r4, sw));
    return Moments(mean, cov, sw);
}

// A lower factor L of cov by columns: Cholesky with 1e-12 on the diagonal (a cloud collapsed
// onto fewer dimensions), the diagonal's roots if even that is not positive definite.
fn factor(cov: P5) -> Chol5 {
    let e = 1e-12;
    let a = P5(X5(cov.r0.sl + vec2<f32>(e, 0.0), cov.r0.t), X5(cov.r1.sl + vec2<f32>(0.0, e), cov.r1.t),
               X5(cov.r2.sl, cov.r2.t + vec3<f32>(e, 0.0, 0.0)), X5(cov.r3.sl, cov.r3.t + vec3<f32>(0.0, e, 0.0)),
               X5(cov.r4.sl, cov.r4.t + vec3<f32>(0.0, 0.0, e)));
    let ch = chol5(a);
    let z2 = vec2<f32>(0.0);
    let z3 = vec3<f32>(0.0);
    let d0 = X5(vec2<f32>(sqrt(max(a.r0.sl.x, 0.0)), 0.0), z3);
    let d1 = X5(vec2<f32>(0.0, sqrt(max(a.r1.sl.y, 0.0))), z3);
    let d2 = X5(z2, vec3<f32>(sqrt(max(a.r2.t.x, 0.0)), 0.0, 0.0));
    let d3 = X5(z2, vec3<f32>(0.0, sqrt(max(a.r3.t.y, 0.0)), 0.0));
    let d4 = X5(z2, vec3<f32>(0.0, 0.0, sqrt(max(a.r4.t.z, 0.0))));
    return Chol5(x5_select(d0, ch.c0, ch.ok), x5_select(d1, ch.c1, ch.ok), x5_select(d2, ch.c2, ch.ok),
                 x5_select(d3, ch.c3, ch.ok), x5_select(d4, ch.c4, ch.ok), true);
}

// Systematic resampling and Liu–West's kernel with the draws of resampling `stage`: copy k
// of the first particle j whose cumulative weight exceeds (u0 + k)/P of the total, spread
// as a·x_j + b·x̄ + h·L·ε and projected, into the other slot. Returns that slot.
fn resample(i: u32, l: Lane, key: RngKey, stage: u32) -> u32 {
    let mo = moments(i, l.slot);
    let f = factor(mo.cov);
    let base = resample_base(stage);
    let u0 = rng_uniform(key, base + 3u * PF_P);
    let dst = 1u - l.slot;
    var j = 0u;
    var cdf = weight_of(wts[lw_at(0u, i)]);
    for (var k = 0u; k < PF_P; k++) {
        let u = (u0 + f32(k)) / f32(PF_P) * mo.sw;
        while (cdf <= u && j + 1u < PF_P) {
            j += 1u;
            cdf += weight_of(wts[lw_at(j, i)]);
        }
        let z = normals5(key, base + 3u * k);
        let lz = x5_axpy(x5_axpy(x5_axpy(x5_axpy(x5_scale(f.c0, z.sl.x), z.sl.y, f.c1), z.t.x, f.c2), z.t.y, f.c3), z.t.z, f.c4);
        let spread = x5_axpy(x5_axpy(x5_scale(load_part(l.slot, j, i), SHRINK_A), SHRINK_B, mo.mean), SHRINK_H, lz);
        store_part(dst, k, i, project(spread, l.l_min));
    }
    for (var k = 0u; k < PF_P; k++) {
        wts[lw_at(k, i)] = EQUAL_LW;
    }
    return dst;
}

// ---------------------------------------------------------------------------------------
// A row.

// Log likelihood of the row's (q, q̇) at every particle, into ll.
fn weigh(i: u32, l: Lane, r: Row, nz: RowNoise, t0: Trig) {
    let inv_q = 1.0 / nz.var_q;
    let inv_qd = 1.0 / nz.var_qd;
    for (var j = 0u; j < PF_P; j++) {
        let d = y6_sub(Y6(r.q, r.qd), predict(load_part(l.slot, j, i), l.q_prev, t0, r.ht, nz.sign));
        wts[ll_at(j, i)] = -0.5 * (dot(d.q, d.q) * inv_q + dot(d.v, d.v) * inv_qd);
    }
}

// One tempering stage of the row's (q, q̇): the largest β of what is left that keeps the
// effective sample size at ESS_MIN (all of it at the last stage), then a resampling if any
// is left.
fn temper_stage(lane: Lane, i: u32, key: RngKey, r: Row) -> Lane {
    var l = lane;
    let nz = row_noise(r.force, l.step);
    let left = l.left;
    weigh(i, l, r, nz, human_trig(l.q_prev));
    let last = l.stage + 1u >= PF_MAX_STAGES;
    var st = stats(i, left);
    let need = !last && ess(st) < ESS_MIN;
    // ESS falls with β: bisect for the threshold (a lane that does not need it leaves the
    // loop at once).
    var lo = 0.0;
    var hi = left;
    for (var it = 0u; need && it < BISECTIONS; it++) {
        let mid = 0.5 * (lo + hi);
        let ok = ess(stats(i, mid)) >= ESS_MIN;
        lo = select(lo, mid, ok);
        hi = select(mid, hi, ok);
    }
    var beta = left;
    if (need) {
        beta = max(lo, left * 1e-6);
        st = stats(i, beta);
    }
    normalise(i, beta, st);
    l.left = left - beta;
    if (l.left > 0.0) {
        l.slot = resample(i, l, key, l.stage);
    }
    l.stage += 1u;
    return l;
}

// What joint j's command adds: a clamped one's precision-weighted reading of ℓ, a free
// one's lower bound.
struct Reading {
    prec: f32,
    wsum: f32,
    l_min: f32,
}

fn read_command(a: Reading, ht: f32, cmd: f32, rest: f32, lo: f32, hi: f32) -> Reading {
    let tg = command_target(ht, cmd, rest, lo, hi);
    let clamped = tg.valid && tg.clamped;
    return Reading(select(a.prec, a.prec + 1.0 / tg.variance, clamped), select(a.wsum, a.wsum + tg.ratio / tg.variance, clamped),
                   select(a.l_min, max(a.l_min, tg.ratio), tg.valid && !tg.clamped));
}

// The commands: a clamped one's reading redraws every particle's ℓ; a free one raises the
// bound, which every particle then respects.
fn commands(lane: Lane, i: u32, key: RngKey, r: Row) -> Lane {
    var l = lane;
    var a = Reading(0.0, 0.0, l.l_min);
    a = read_command(a, r.ht.x, r.cmd.x, cfg.rest.x, cfg.human_lo.x, cfg.human_hi.x);
    a = read_command(a, r.ht.y, r.cmd.y, cfg.rest.y, cfg.human_lo.y, cfg.human_hi.y);
    a = read_command(a, r.ht.z, r.cmd.z, cfg.rest.z, cfg.human_lo.z, cfg.human_hi.z);
    let has = a.prec > 0.0;
    let raised = a.l_min > l.l_min;
    l.l_min = a.l_min;
    let mean = a.wsum / a.prec;
    let sd = sqrt(1.0 / a.prec);
    for (var j = 0u; (has || raised) && j < PF_P; j++) {
        var x = load_part(l.slot, j, i);
        let z = rng_normal_pair(key, walk_stream(j) + 2u).y;
        x.sl.y = select(x.sl.y, mean + sd * z, has);
        store_part(l.slot, j, i, project(x, l.l_min));
    }
    return l;
}

// The start of row args.row: the RNG clock counted, the random walk. A row with a
// non-finite value only advances the step count (and the clock); it is marked left = −1.
fn begin_row(lane: Lane, i: u32) -> Lane {
    var l = lane;
    let key = filter_key(i, l.rows);
    l.rows = l.rows + 1u;
    l.stage = 0u;
    let r = read_row(args.row, i);
    if (!r.ok) {
        l.step = l.step + 1u;
        l.left = -1.0;
        return l;
    }
    for (var j = 0u; j < PF_P; j++) {
        let z = normals5(key, walk_stream(j));
        store_part(l.slot, j, i, project(x5_add_scaled(load_part(l.slot, j, i), WALK, z), l.l_min));
    }
    l.left = 1.0;
    return l;
}

// The end of a row whose likelihood is all taken: the commands, a last resampling if the
// cloud is left degenerate, the pose the next row starts from.
fn end_row(lane: Lane, i: u32, key: RngKey, r: Row) -> Lane {
    var l = commands(lane, i, key, r);
    if (ess(stats(i, 0.0)) < ESS_MIN) {
        l.slot = resample(i, l, key, l.stage);
    }
    l.q_prev = r.q;
    l.step = l.step + 1u;
    l.left = -1.0;
    return l;
}

fn write_est(i: u32, l: Lane) {
    let mo = moments(i, l.slot);
    write_estimate(i, mo.mean, mo.cov);
}

@compute @workgroup_size(64)
fn pf_begin(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        store_lane(i, begin_row(load_lane(i), i));
    }
}

@compute @workgroup_size(64)
fn pf_stage(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        let l = load_lane(i);
        if (l.left > 0.0) {
            store_lane(i, temper_stage(l, i, filter_key(i, l.rows - 1u), read_row(args.row, i)));
        }
    }
}

@compute @workgroup_size(64)
fn pf_end(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        var l = load_lane(i);
        if (l.left == 0.0) {
            l = end_row(l, i, filter_key(i, l.rows - 1u), read_row(args.row, i));
            store_lane(i, l);
        }
        write_est(i, l);
    }
}

// Back to the prior: every particle drawn from it (under the key of the next row), equal
// weights.
@compute @workgroup_size(64)
fn pf_reset(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        if (reset_flags[i] == 0u) {
            continue;
        }
        reset_flags[i] = 0u;
        var l = load_lane(i);
        let key = filter_key(i, l.rows);
        for (var j = 0u; j < PF_P; j++) {
            let z = normals5(key, STREAM_ESTIMATOR + 3u * PF_P + 3u * j);
            store_part(l.slot, j, i, project(x5_add_scaled(PRIOR_M, PRIOR_S, z), 0.0));
            wts[lw_at(j, i)] = EQUAL_LW;
        }
        l.q_prev = cfg.rest;
        l.l_min = 0.0;
        l.left = -1.0;
        l.step = 0u;
        store_lane(i, l);
        write_est(i, l);
    }
}
