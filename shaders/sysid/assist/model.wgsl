// sysid/assist/model.wgsl — the model both assist filters run on (the UKF, sysid/assist/ukf/kernel.wgsl, and
// the particle filter, sysid/assist/pf/kernel.wgsl): x = (strength, limit_scale | tremor1..3) and
// y = (q | q̇) as structs of vectors, the valid box, a step's prediction through the env's
// own human sub-steps (`human_free_advance` of envs/assist/arm.wgsl: no contact), a row's
// signals and noise, what a command says about ℓ, and the estimate a kernel writes. Twins,
// op for op: TWINS in src/sysid/assist/model.rs.
//
// Composed after the env's `cfg` (Consts::wgsl), engine/common.wgsl, envs/assist/arm.wgsl and the
// `const`s SQ2, QD2, CONTACT_SIGMA, INV_DT, INV_DT2, TARGET_SIGMA, X_LO, X_HI (the last two
// `X5`s; ModelConsts::wgsl). `write_estimate` needs the kernel's `est` ([env][10]: mean 5,
// std 5); where a row comes from is the kernel's (sysid/assist/rows.wgsl reads the measurement
// buffer, sysid/assist/ukf/fused.wgsl the step kernel's row).
//
// Vectors are structs of vec2/vec3 and every matrix row is a named value: llvmpipe keeps a
// function-local array indexed in a loop in per-lane memory.

// x = (strength, limit_scale | tremor1, tremor2, tremor3); y = (q | q̇).
struct X5 {
    sl: vec2<f32>,
    t: vec3<f32>,
}

struct Y6 {
    q: vec3<f32>,
    v: vec3<f32>,
}

// Rows of a symmetric 5 × 5 matrix.
struct P5 {
    r0: X5,
    r1: X5,
    r2: X5,
    r3: X5,
    r4: X5,
}

fn x5_axpy(y: X5, a: f32, x: X5) -> X5 {
    return X5(y.sl + a * x.sl, y.t + a * x.t);
}

fn x5_sub(a: X5, b: X5) -> X5 {
    return X5(a.sl - b.sl, a.t - b.t);
}

fn x5_scale(a: X5, s: f32) -> X5 {
    return X5(a.sl * s, a.t * s);
}

fn x5_div(a: X5, s: f32) -> X5 {
    return X5(a.sl / s, a.t / s);
}

fn x5_mask(a: X5, m: X5) -> X5 {
    return X5(a.sl * m.sl, a.t * m.t);
}

fn y6_sub(a: Y6, b: Y6) -> Y6 {
    return Y6(a.q - b.q, a.v - b.v);
}

fn dot6(a: Y6, b: Y6) -> f32 {
    return dot(a.q, b.q) + dot(a.v, b.v);
}

fn pivot_ok(d: f32) -> bool {
    return d > 0.0 && d < 3.4e38;
}

// Into the valid box, with ℓ ≥ l_min.
fn project(x: X5, l_min: f32) -> X5 {
    let sl = clamp(x.sl, X_LO.sl, X_HI.sl);
    return X5(vec2<f32>(sl.x, max(sl.y, min(l_min, X_HI.sl.y))), clamp(x.t, X_LO.t, X_HI.t));
}

// ---------------------------------------------------------------------------------------
// The lower Cholesky factor of a 5 × 5 matrix, column by column (left-looking): column j
// is row j less the earlier columns' outer products, masked below the diagonal and divided
// by its pivot's root. `ok` is false unless every pivot is positive and finite.

struct Chol5 {
    c0: X5,
    c1: X5,
    c2: X5,
    c3: X5,
    c4: X5,
    ok: bool,
}

const M5_1: X5 = X5(vec2<f32>(0.0, 1.0), vec3<f32>(1.0, 1.0, 1.0));
const M5_2: X5 = X5(vec2<f32>(0.0, 0.0), vec3<f32>(1.0, 1.0, 1.0));
const M5_3: X5 = X5(vec2<f32>(0.0, 0.0), vec3<f32>(0.0, 1.0, 1.0));
const M5_4: X5 = X5(vec2<f32>(0.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));

fn chol5(p: P5) -> Chol5 {
    let d0 = p.r0.sl.x;
    let c0 = x5_div(p.r0, sqrt(d0));
    let v1 = x5_axpy(p.r1, -c0.sl.y, c0);
    let d1 = v1.sl.y;
    let c1 = x5_div(x5_mask(v1, M5_1), sqrt(d1));
    let v2 = x5_axpy(x5_axpy(p.r2, -c0.t.x, c0), -c1.t.x, c1);
    let d2 = v2.t.x;
    let c2 = x5_div(x5_mask(v2, M5_2), sqrt(d2));
    let v3 = x5_axpy(x5_axpy(x5_axpy(p.r3, -c0.t.y, c0), -c1.t.y, c1), -c2.t.y, c2);
    let d3 = v3.t.y;
    let c3 = x5_div(x5_mask(v3, M5_3), sqrt(d3));
    let v4 = x5_axpy(x5_axpy(x5_axpy(x5_axpy(p.r4, -c0.t.z, c0), -c1.t.z, c1), -c2.t.z, c2), -c3.t.z, c3);
    let d4 = v4.t.z;
    let c4 = x5_div(x5_mask(v4, M5_4), sqrt(d4));
    let ok = pivot_ok(d0) && pivot_ok(d1) && pivot_ok(d2) && pivot_ok(d3) && pivot_ok(d4);
    return Chol5(c0, c1, c2, c3, c4, ok);
}

// ---------------------------------------------------------------------------------------
// The measurement model: the env's human sub-steps from the previous measured pose toward
// q* = q̂ ± a under parameters x, without contact (the filters model none).

struct ArmConst {
    p: Params,
    skp: vec3<f32>,
    dinv: vec3<f32>,
    lo: vec3<f32>,
    hi: vec3<f32>,
    qstar: vec3<f32>,
}

fn predict(x: X5, q_prev: vec3<f32>, t0: Trig, ht: vec3<f32>, sign: f32) -> Y6 {
    var xi: array<f32, MAX_PARAMS>;
    xi[0] = x.sl.x;
    xi[1] = x.sl.y;
    xi[2] = x.t.x;
    xi[3] = x.t.y;
    xi[4] = x.t.z;
    let p = env_make_params(xi, RngKey(0u, 0u, 0u, 0u));
    let c = ArmConst(p, vec3<f32>(p.skp0, p.skp1, p.skp2), vec3<f32>(p.dinv0, p.dinv1, p.dinv2),
                     vec3<f32>(p.lo0, p.lo1, p.lo2), vec3<f32>(p.hi0, p.hi1, p.hi2),
                     ht + vec3<f32>(p.trem0, p.trem1, p.trem2) * sign);
    var h = HumanStep(q_prev, t0);
    for (var k = 0u; k < cfg.substeps; k = k + 1u) {
        h = human_free_advance(c.p, c.skp, c.dinv, c.lo, c.hi, h.q, h.t, c.qstar);
    }
    return Y6(h.q, (h.q - q_prev) * INV_DT);
}

// ---------------------------------------------------------------------------------------
// A measurement row (`[S, n, 13]`: q, q̇, the PD targets q̂, contact force F, the commands
// c) and its noise.

struct Row {
    q: vec3<f32>,
    qd: vec3<f32>,
    ht: vec3<f32>,
    force: f32,
    cmd: vec3<f32>,
    // Every signal is finite.
    ok: bool,
}

fn finite3(v: vec3<f32>) -> bool {
    return all(v == v) && all(abs(v) <= vec3<f32>(3.4e38));
}

// The row of signals q, q̇, q̂, F, c.
fn row_of(q: vec3<f32>, qd: vec3<f32>, ht: vec3<f32>, force: f32, cmd: vec3<f32>) -> Row {
    let ok = finite3(q) && finite3(qd) && finite3(ht) && finite3(vec3<f32>(force)) && finite3(cmd);
    return Row(q, qd, ht, force, cmd, ok);
}

// The noise variances of the measured q and q̇ of the `step`-th row since the reset, and
// the tremor's sign there (+ on even steps). The contact torque is angle noise
// CONTACT_SIGMA·F; q̇ is compared with (q_pred − q_prev,meas)/dt, so its variance includes
// the previous angle's (none on a first step, which starts from the exact resting pose).
struct RowNoise {
    var_q: f32,
    var_qd: f32,
    sign: f32,
}

fn row_noise(force: f32, step: u32) -> RowNoise {
    let sc = CONTACT_SIGMA * max(force, 0.0);
    let prev_var = select(SQ2, 0.0, step == 0u);
    let var_q = SQ2 + sc * sc;
    let var_qd = QD2 + (prev_var + sc * sc) * INV_DT2;
    return RowNoise(var_q, var_qd, select(-1.0, 1.0, (step & 1u) == 0u));
}

// What joint j's command says about ℓ (`valid` unless the limit on its side is the rest
// pose): ratio = (q̂ − rest)/(limit − rest) toward the side the command points to; when the
// limit clamped the command (q̂ ≠ c) ℓ = ratio with `variance`, otherwise ℓ ≥ ratio.
struct Target {
    ratio: f32,
    variance: f32,
    clamped: bool,
    valid: bool,
}

fn command_target(ht: f32, cmd: f32, rest: f32, lo: f32, hi: f32) -> Target {
    let span = select(lo - rest, hi - rest, cmd > rest);
    let s = TARGET_SIGMA / abs(span);
    return Target((ht - rest) / span, s * s, abs(cmd - ht) > 1e-6, abs(span) >= 1e-9);
}

// Env i's estimate: the mean and the standard deviations on the covariance's diagonal.
fn write_estimate(i: u32, m: X5, p: P5) {
    let e = i * 10u;
    est[e] = m.sl.x;
    est[e + 1u] = m.sl.y;
    est[e + 2u] = m.t.x;
    est[e + 3u] = m.t.y;
    est[e + 4u] = m.t.z;
    est[e + 5u] = sqrt(max(p.r0.sl.x, 0.0));
    est[e + 6u] = sqrt(max(p.r1.sl.y, 0.0));
    est[e + 7u] = sqrt(max(p.r2.t.x, 0.0));
    est[e + 8u] = sqrt(max(p.r3.t.y, 0.0));
    est[e + 9u] = sqrt(max(p.r4.t.z, 0.0));
}
