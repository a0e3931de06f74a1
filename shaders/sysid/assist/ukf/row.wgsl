// sysid/assist/ukf/row.wgsl — the assist env's UKF row: x = (strength, limit_scale | tremor1..3) a
// random walk. Per row: diffuse; the unscented update of (q, q̇) through the env's own human
// sub-steps (`predict` of sysid/assist/model.wgsl); per joint, ℓ from a clamped command or a lower
// bound on ℓ from a free one. Twins, op for op: ROW_TWINS in src/sysid/assist/ukf/kernel.rs. Run on the recorded
// rows by its own kernel (sysid/assist/ukf/kernel.wgsl) or inside the env's step kernel
// (sysid/assist/ukf/fused.wgsl); both keep a lane as LANE_FLOATS f32 from `state[b]` (`lane_load`,
// `lane_store`), the step count apart.
//
// Composed after the env's `cfg` (Consts::wgsl), engine/common.wgsl, envs/assist/arm.wgsl,
// sysid/assist/model.wgsl (and its `const`s) and these `const`s (src/sysid/assist/ukf/kernel.rs; as
// uniforms a software adapter would load them per lane): UKF_C, UKF_WM0, UKF_WC0, UKF_WI,
// WALK2, PRIOR_M, PRIOR_V (the last three `X5`s). Needs the kernel's `state` (f32).
//
// Every sigma point, moment and matrix row is a named value: llvmpipe keeps a
// function-local array indexed in a loop in per-lane memory.

const LANE_FLOATS: u32 = 34u;

struct Lane {
    m: X5,
    p: P5,
    q_prev: vec3<f32>,
    l_min: f32,
    step: u32,
}

fn y6_axpy(y: Y6, a: f32, x: Y6) -> Y6 {
    return Y6(y.q + a * x.q, y.v + a * x.v);
}

fn y6_div(a: Y6, s: f32) -> Y6 {
    return Y6(a.q / s, a.v / s);
}

fn y6_mask(a: Y6, m: Y6) -> Y6 {
    return Y6(a.q * m.q, a.v * m.v);
}

fn p5_sub(a: P5, b: P5) -> P5 {
    return P5(x5_sub(a.r0, b.r0), x5_sub(a.r1, b.r1), x5_sub(a.r2, b.r2), x5_sub(a.r3, b.r3), x5_sub(a.r4, b.r4));
}

// (P + Pᵀ)/2 (the diagonal is kept exactly).
fn p5_sym(p: P5) -> P5 {
    let c0 = X5(vec2<f32>(p.r0.sl.x, p.r1.sl.x), vec3<f32>(p.r2.sl.x, p.r3.sl.x, p.r4.sl.x));
    let c1 = X5(vec2<f32>(p.r0.sl.y, p.r1.sl.y), vec3<f32>(p.r2.sl.y, p.r3.sl.y, p.r4.sl.y));
    let c2 = X5(vec2<f32>(p.r0.t.x, p.r1.t.x), vec3<f32>(p.r2.t.x, p.r3.t.x, p.r4.t.x));
    let c3 = X5(vec2<f32>(p.r0.t.y, p.r1.t.y), vec3<f32>(p.r2.t.y, p.r3.t.y, p.r4.t.y));
    let c4 = X5(vec2<f32>(p.r0.t.z, p.r1.t.z), vec3<f32>(p.r2.t.z, p.r3.t.z, p.r4.t.z));
    return P5(x5_scale(x5_axpy(p.r0, 1.0, c0), 0.5), x5_scale(x5_axpy(p.r1, 1.0, c1), 0.5),
              x5_scale(x5_axpy(p.r2, 1.0, c2), 0.5), x5_scale(x5_axpy(p.r3, 1.0, c3), 0.5),
              x5_scale(x5_axpy(p.r4, 1.0, c4), 0.5));
}

// ---------------------------------------------------------------------------------------
// The innovation covariance's Cholesky factor, as chol5 (sysid/assist/model.wgsl).

struct Chol6 {
    c0: Y6,
    c1: Y6,
    c2: Y6,
    c3: Y6,
    c4: Y6,
    c5: Y6,
    ok: bool,
}

const M6_1: Y6 = Y6(vec3<f32>(0.0, 1.0, 1.0), vec3<f32>(1.0, 1.0, 1.0));
const M6_2: Y6 = Y6(vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(1.0, 1.0, 1.0));
const M6_3: Y6 = Y6(vec3<f32>(0.0, 0.0, 0.0), vec3<f32>(1.0, 1.0, 1.0));
const M6_4: Y6 = Y6(vec3<f32>(0.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 1.0));
const M6_5: Y6 = Y6(vec3<f32>(0.0, 0.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));

// The innovation covariance S (rows s0..s5).
struct Moments {
    s0: Y6,
    s1: Y6,
    s2: Y6,
    s3: Y6,
    s4: Y6,
    s5: Y6,
    // Rows of the cross covariance Pxy, one per parameter.
    x0: Y6,
    x1: Y6,
    x2: Y6,
    x3: Y6,
    x4: Y6,
}

fn chol6(s: Moments) -> Chol6 {
    let d0 = s.s0.q.x;
    let c0 = y6_div(s.s0, sqrt(d0));
    let v1 = y6_axpy(s.s1, -c0.q.y, c0);
    let d1 = v1.q.y;
    let c1 = y6_div(y6_mask(v1, M6_1), sqrt(d1));
    let v2 = y6_axpy(y6_axpy(s.s2, -c0.q.z, c0), -c1.q.z, c1);
    let d2 = v2.q.z;
    let c2 = y6_div(y6_mask(v2, M6_2), sqrt(d2));
    let v3 = y6_axpy(y6_axpy(y6_axpy(s.s3, -c0.v.x, c0), -c1.v.x, c1), -c2.v.x, c2);
    let d3 = v3.v.x;
    let c3 = y6_div(y6_mask(v3, M6_3), sqrt(d3));
    let v4 = y6_axpy(y6_axpy(y6_axpy(y6_axpy(s.s4, -c0.v.y, c0), -c1.v.y, c1), -c2.v.y, c2), -c3.v.y, c3);
    let d4 = v4.v.y;
    let c4 = y6_div(y6_mask(v4, M6_4), sqrt(d4));
    let v5 = y6_axpy(y6_axpy(y6_axpy(y6_axpy(y6_axpy(s.s5, -c0.v.z, c0), -c1.v.z, c1), -c2.v.z, c2), -c3.v.z, c3), -c4.v.z, c4);
    let d5 = v5.v.z;
    let c5 = y6_div(y6_mask(v5, M6_5), sqrt(d5));
    let ok = pivot_ok(d0) && pivot_ok(d1) && pivot_ok(d2) && pivot_ok(d3) && pivot_ok(d4) && pivot_ok(d5);
    return Chol6(c0, c1, c2, c3, c4, c5, ok);
}

// S⁻¹·b with S = L·Lᵀ: forward by columns, then back by dot products with the part of x
// already solved (zero elsewhere).
fn cho_solve6(c: Chol6, b: Y6) -> Y6 {
    var w = b;
    let z0 = w.q.x / c.c0.q.x;
    w = y6_axpy(w, -z0, c.c0);
    let z1 = w.q.y / c.c1.q.y;
    w = y6_axpy(w, -z1, c.c1);
    let z2 = w.q.z / c.c2.q.z;
    w = y6_axpy(w, -z2, c.c2);
    let z3 = w.v.x / c.c3.v.x;
    w = y6_axpy(w, -z3, c.c3);
    let z4 = w.v.y / c.c4.v.y;
    w = y6_axpy(w, -z4, c.c4);
    let z5 = w.v.z / c.c5.v.z;
    var x = Y6(vec3<f32>(0.0), vec3<f32>(0.0, 0.0, z5 / c.c5.v.z));
    x.v.y = (z4 - dot6(c.c4, x)) / c.c4.v.y;
    x.v.x = (z3 - dot6(c.c3, x)) / c.c3.v.x;
    x.q.z = (z2 - dot6(c.c2, x)) / c.c2.q.z;
    x.q.y = (z1 - dot6(c.c1, x)) / c.c1.q.y;
    x.q.x = (z0 - dot6(c.c0, x)) / c.c0.q.x;
    return x;
}

// ---------------------------------------------------------------------------------------
// Sigma points: χ0 = m, χ(1+i) = m + c·Lᵢ, χ(6+i) = m − c·Lᵢ, each projected; and their
// weighted mean.

struct Sigma {
    x0: X5,
    x1: X5,
    x2: X5,
    x3: X5,
    x4: X5,
    x5: X5,
    x6: X5,
    x7: X5,
    x8: X5,
    x9: X5,
    x10: X5,
    mean: X5,
}

fn sigma_points(m: X5, l: Chol5, l_min: f32) -> Sigma {
    var s: Sigma;
    s.x0 = project(m, l_min);
    s.x1 = project(x5_axpy(m, UKF_C, l.c0), l_min);
    s.x2 = project(x5_axpy(m, UKF_C, l.c1), l_min);
    s.x3 = project(x5_axpy(m, UKF_C, l.c2), l_min);
    s.x4 = project(x5_axpy(m, UKF_C, l.c3), l_min);
    s.x5 = project(x5_axpy(m, UKF_C, l.c4), l_min);
    s.x6 = project(x5_axpy(m, -UKF_C, l.c0), l_min);
    s.x7 = project(x5_axpy(m, -UKF_C, l.c1), l_min);
    s.x8 = project(x5_axpy(m, -UKF_C, l.c2), l_min);
    s.x9 = project(x5_axpy(m, -UKF_C, l.c3), l_min);
    s.x10 = project(x5_axpy(m, -UKF_C, l.c4), l_min);
    var xb = x5_scale(s.x0, UKF_WM0);
    xb = x5_axpy(xb, UKF_WI, s.x1);
    xb = x5_axpy(xb, UKF_WI, s.x2);
    xb = x5_axpy(xb, UKF_WI, s.x3);
    xb = x5_axpy(xb, UKF_WI, s.x4);
    xb = x5_axpy(xb, UKF_WI, s.x5);
    xb = x5_axpy(xb, UKF_WI, s.x6);
    xb = x5_axpy(xb, UKF_WI, s.x7);
    xb = x5_axpy(xb, UKF_WI, s.x8);
    xb = x5_axpy(xb, UKF_WI, s.x9);
    xb = x5_axpy(xb, UKF_WI, s.x10);
    s.mean = xb;
    return s;
}

// Adds sigma point k's weighted outer products: S += w·dy·dyᵀ, Pxy += w·dx·dyᵀ.
fn accumulate(m: Moments, w: f32, dx: X5, dy: Y6) -> Moments {
    return Moments(
        y6_axpy(m.s0, w * dy.q.x, dy), y6_axpy(m.s1, w * dy.q.y, dy), y6_axpy(m.s2, w * dy.q.z, dy),
        y6_axpy(m.s3, w * dy.v.x, dy), y6_axpy(m.s4, w * dy.v.y, dy), y6_axpy(m.s5, w * dy.v.z, dy),
        y6_axpy(m.x0, w * dx.sl.x, dy), y6_axpy(m.x1, w * dx.sl.y, dy), y6_axpy(m.x2, w * dx.t.x, dy),
        y6_axpy(m.x3, w * dx.t.y, dy), y6_axpy(m.x4, w * dx.t.z, dy));
}

// Row a of K·Pxyᵀ from K's row k.
fn k_pxy(k: Y6, m: Moments) -> X5 {
    return X5(vec2<f32>(dot6(k, m.x0), dot6(k, m.x1)), vec3<f32>(dot6(k, m.x2), dot6(k, m.x3), dot6(k, m.x4)));
}

// The unscented update of (q, q̇) = y with noise variances var_q, var_qd. A covariance that
// is not positive definite (P, S or the updated P) refuses the update: the lane keeps its
// prediction.
fn pose_update(l: Lane, y: Y6, var_q: f32, var_qd: f32, ht: vec3<f32>, sign: f32) -> Lane {
    let ch = chol5(l.p);
    if (!ch.ok) {
        return l;
    }
    let s = sigma_points(l.m, ch, l.l_min);
    let t0 = human_trig(l.q_prev);
    let y0 = predict(s.x0, l.q_prev, t0, ht, sign);
    let y1 = predict(s.x1, l.q_prev, t0, ht, sign);
    let y2 = predict(s.x2, l.q_prev, t0, ht, sign);
    let y3 = predict(s.x3, l.q_prev, t0, ht, sign);
    let y4 = predict(s.x4, l.q_prev, t0, ht, sign);
    let y5 = predict(s.x5, l.q_prev, t0, ht, sign);
    let y6 = predict(s.x6, l.q_prev, t0, ht, sign);
    let y7 = predict(s.x7, l.q_prev, t0, ht, sign);
    let y8 = predict(s.x8, l.q_prev, t0, ht, sign);
    let y9 = predict(s.x9, l.q_prev, t0, ht, sign);
    let y10 = predict(s.x10, l.q_prev, t0, ht, sign);
    var yb = Y6(y0.q * UKF_WM0, y0.v * UKF_WM0);
    yb = y6_axpy(yb, UKF_WI, y1);
    yb = y6_axpy(yb, UKF_WI, y2);
    yb = y6_axpy(yb, UKF_WI, y3);
    yb = y6_axpy(yb, UKF_WI, y4);
    yb = y6_axpy(yb, UKF_WI, y5);
    yb = y6_axpy(yb, UKF_WI, y6);
    yb = y6_axpy(yb, UKF_WI, y7);
    yb = y6_axpy(yb, UKF_WI, y8);
    yb = y6_axpy(yb, UKF_WI, y9);
    yb = y6_axpy(yb, UKF_WI, y10);
    let z = Y6(vec3<f32>(0.0), vec3<f32>(0.0));
    var mo = Moments(z, z, z, z, z, z, z, z, z, z, z);
    mo = accumulate(mo, UKF_WC0, x5_sub(s.x0, s.mean), y6_sub(y0, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x1, s.mean), y6_sub(y1, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x2, s.mean), y6_sub(y2, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x3, s.mean), y6_sub(y3, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x4, s.mean), y6_sub(y4, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x5, s.mean), y6_sub(y5, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x6, s.mean), y6_sub(y6, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x7, s.mean), y6_sub(y7, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x8, s.mean), y6_sub(y8, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x9, s.mean), y6_sub(y9, yb));
    mo = accumulate(mo, UKF_WI, x5_sub(s.x10, s.mean), y6_sub(y10, yb));
    mo.s0.q.x += var_q;
    mo.s1.q.y += var_q;
    mo.s2.q.z += var_q;
    mo.s3.v.x += var_qd;
    mo.s4.v.y += var_qd;
    mo.s5.v.z += var_qd;
    let cs = chol6(mo);
    if (!cs.ok) {
        return l;
    }
    let k0 = cho_solve6(cs, mo.x0);
    let k1 = cho_solve6(cs, mo.x1);
    let k2 = cho_solve6(cs, mo.x2);
    let k3 = cho_solve6(cs, mo.x3);
    let k4 = cho_solve6(cs, mo.x4);
    let nu = y6_sub(y, yb);
    let gain = X5(vec2<f32>(dot6(k0, nu), dot6(k1, nu)), vec3<f32>(dot6(k2, nu), dot6(k3, nu), dot6(k4, nu)));
    let kp = P5(k_pxy(k0, mo), k_pxy(k1, mo), k_pxy(k2, mo), k_pxy(k3, mo), k_pxy(k4, mo));
    let p = p5_sym(p5_sub(l.p, kp));
    if (!chol5(p).ok) {
        return l;
    }
    var out = l;
    out.m = project(x5_axpy(s.mean, 1.0, gain), l.l_min);
    out.p = p;
    return out;
}

// The unscented update of ℓ = y (variance r) from a clamped command, sigma points projected
// into the box only (as the mean after it).
fn limit_update(l: Lane, y: f32, r: f32) -> Lane {
    let ch = chol5(l.p);
    if (!ch.ok) {
        return l;
    }
    let s = sigma_points(l.m, ch, 0.0);
    var yb = s.x0.sl.y * UKF_WM0;
    yb = yb + UKF_WI * s.x1.sl.y;
    yb = yb + UKF_WI * s.x2.sl.y;
    yb = yb + UKF_WI * s.x3.sl.y;
    yb = yb + UKF_WI * s.x4.sl.y;
    yb = yb + UKF_WI * s.x5.sl.y;
    yb = yb + UKF_WI * s.x6.sl.y;
    yb = yb + UKF_WI * s.x7.sl.y;
    yb = yb + UKF_WI * s.x8.sl.y;
    yb = yb + UKF_WI * s.x9.sl.y;
    yb = yb + UKF_WI * s.x10.sl.y;
    var syy = 0.0;
    var sxy = X5(vec2<f32>(0.0), vec3<f32>(0.0));
    var dy = s.x0.sl.y - yb;
    syy = syy + UKF_WC0 * dy * dy;
    sxy = x5_axpy(sxy, UKF_WC0 * dy, x5_sub(s.x0, s.mean));
    dy = s.x1.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x1, s.mean));
    dy = s.x2.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x2, s.mean));
    dy = s.x3.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x3, s.mean));
    dy = s.x4.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x4, s.mean));
    dy = s.x5.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x5, s.mean));
    dy = s.x6.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x6, s.mean));
    dy = s.x7.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x7, s.mean));
    dy = s.x8.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x8, s.mean));
    dy = s.x9.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x9, s.mean));
    dy = s.x10.sl.y - yb;
    syy = syy + UKF_WI * dy * dy;
    sxy = x5_axpy(sxy, UKF_WI * dy, x5_sub(s.x10, s.mean));
    syy = syy + r;
    if (!pivot_ok(syy)) {
        return l;
    }
    let k = x5_div(sxy, syy);
    let kp = P5(x5_scale(sxy, k.sl.x), x5_scale(sxy, k.sl.y), x5_scale(sxy, k.t.x), x5_scale(sxy, k.t.y), x5_scale(sxy, k.t.z));
    let p = p5_sym(p5_sub(l.p, kp));
    if (!chol5(p).ok) {
        return l;
    }
    var out = l;
    out.m = project(x5_axpy(s.mean, y - yb, k), 0.0);
    out.p = p;
    return out;
}

// What joint j's command says about ℓ: on the limit when the limit clamped it (q̂ ≠ c), a
// lower bound otherwise.
fn target_update(l: Lane, ht: f32, cmd: f32, rest: f32, lo: f32, hi: f32) -> Lane {
    let tg = command_target(ht, cmd, rest, lo, hi);
    if (!tg.valid) {
        return l;
    }
    if (tg.clamped) {
        return limit_update(l, tg.ratio, tg.variance);
    }
    var out = l;
    out.l_min = max(out.l_min, tg.ratio);
    out.m = project(out.m, out.l_min);
    return out;
}

fn diffuse(p: P5) -> P5 {
    var d = p;
    d.r0.sl.x += WALK2.sl.x;
    d.r1.sl.y += WALK2.sl.y;
    d.r2.t.x += WALK2.t.x;
    d.r3.t.y += WALK2.t.y;
    d.r4.t.z += WALK2.t.z;
    return d;
}

// One measurement row. A row with a non-finite value only advances the step count.
fn ukf_row(lane: Lane, r: Row) -> Lane {
    var l = lane;
    if (!r.ok) {
        l.step = l.step + 1u;
        return l;
    }
    let nz = row_noise(r.force, l.step);
    l.p = diffuse(l.p);
    l = pose_update(l, Y6(r.q, r.qd), nz.var_q, nz.var_qd, r.ht, nz.sign);
    l = target_update(l, r.ht.x, r.cmd.x, cfg.rest.x, cfg.human_lo.x, cfg.human_hi.x);
    l = target_update(l, r.ht.y, r.cmd.y, cfg.rest.y, cfg.human_lo.y, cfg.human_hi.y);
    l = target_update(l, r.ht.z, r.cmd.z, cfg.rest.z, cfg.human_lo.z, cfg.human_hi.z);
    l.q_prev = r.q;
    l.step = l.step + 1u;
    return l;
}

// ---------------------------------------------------------------------------------------
// A lane as f32 from state[b]: mean 5, P 25 (rows), q_prev 3, l_min; the prior.

fn load_x5(b: u32) -> X5 {
    return X5(vec2<f32>(state[b], state[b + 1u]), vec3<f32>(state[b + 2u], state[b + 3u], state[b + 4u]));
}

fn store_x5(b: u32, x: X5) {
    state[b] = x.sl.x;
    state[b + 1u] = x.sl.y;
    state[b + 2u] = x.t.x;
    state[b + 3u] = x.t.y;
    state[b + 4u] = x.t.z;
}

fn lane_load(b: u32, step: u32) -> Lane {
    let p = P5(load_x5(b + 5u), load_x5(b + 10u), load_x5(b + 15u), load_x5(b + 20u), load_x5(b + 25u));
    return Lane(load_x5(b), p, vec3<f32>(state[b + 30u], state[b + 31u], state[b + 32u]), state[b + 33u], step);
}

fn lane_store(b: u32, l: Lane) {
    store_x5(b, l.m);
    store_x5(b + 5u, l.p.r0);
    store_x5(b + 10u, l.p.r1);
    store_x5(b + 15u, l.p.r2);
    store_x5(b + 20u, l.p.r3);
    store_x5(b + 25u, l.p.r4);
    state[b + 30u] = l.q_prev.x;
    state[b + 31u] = l.q_prev.y;
    state[b + 32u] = l.q_prev.z;
    state[b + 33u] = l.l_min;
}

// The prior: PRIOR_M, the diagonal PRIOR_V, the resting pose, no bound on ℓ, step 0.
fn ukf_prior() -> Lane {
    let z = vec3<f32>(0.0);
    let p = P5(X5(vec2<f32>(PRIOR_V.sl.x, 0.0), z), X5(vec2<f32>(0.0, PRIOR_V.sl.y), z),
               X5(vec2<f32>(0.0), vec3<f32>(PRIOR_V.t.x, 0.0, 0.0)),
               X5(vec2<f32>(0.0), vec3<f32>(0.0, PRIOR_V.t.y, 0.0)),
               X5(vec2<f32>(0.0), vec3<f32>(0.0, 0.0, PRIOR_V.t.z)));
    return Lane(PRIOR_M, p, cfg.rest, 0.0, 0u);
}
