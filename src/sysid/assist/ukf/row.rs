//! The assist UKF's row in f32: the twin, operation for operation, of
//! `shaders/sysid/assist/ukf/row.wgsl` (paired function by function in its kernel module's
//! `ROW_TWINS`; the CPU batches' filter and the kernel's parity reference),
//! on the model of [`crate::sysid::assist::model`].
//!
//! x = (strength, limit_scale, tremor1..3), y = (q, q̇). Vectors are arrays here and structs
//! of vec2/vec3 in the shader; every sum runs in the shader's order (its `dot` of a vec3 is
//! x + y + z from the left, a 6-vector's dot is its q part's plus its q̇ part's).
//!
//! Numerics (why f32 holds): α = 1, κ = 0 give λ = 0, so every weight is non-negative (no
//! W₀ ≈ −10⁶ cancelling); the moments are taken about the weighted means of the projected
//! sigma points (two passes, never E[yyᵀ] − ȳȳᵀ); the updated P is P − K·Pxyᵀ made exactly
//! symmetric, ((P + Pᵀ)/2, diagonal untouched); and any of P, S or the updated P whose
//! Cholesky factor has a pivot that is not positive and finite refuses the update (the
//! lane keeps its prediction, whose random walk adds to the diagonal every row).

use crate::envs::assist::model::{Consts, V3};
use crate::sysid::assist::model::{
    axpy, chol, command_target, div, dot6, estimate_of, pivot_ok, predict, project, read_row,
    row_noise, scale, sub, ModelConsts, P5, X5, Y6,
};

/// The constants of a row (the shader's WGSL `const`s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coefficients {
    /// √(n + λ) and the weights W₀ᵐ, W₀ᶜ, Wᵢ.
    pub c: f32,
    pub wm0: f32,
    pub wc0: f32,
    pub wi: f32,
    /// Random-walk variance per row.
    pub walk2: X5,
    pub prior_mean: X5,
    pub prior_var: X5,
    /// The model's constants (noise, box).
    pub model: ModelConsts,
}

/// One env's filter: mean, covariance, previous measured pose, lower bound on ℓ, rows
/// since the reset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lane {
    pub m: X5,
    pub p: P5,
    pub q_prev: V3,
    pub l_min: f32,
    pub step: u32,
}

/// f32 per lane in the kernel's state buffer: m, P, q_prev, l_min (the step is a u32 buffer).
pub const LANE_FLOATS: usize = 34;

impl Lane {
    pub fn prior(k: &Coefficients, rest: V3) -> Self {
        let mut p = [[0.0; 5]; 5];
        for (j, row) in p.iter_mut().enumerate() {
            row[j] = k.prior_var[j];
        }
        Self {
            m: k.prior_mean,
            p,
            q_prev: rest,
            l_min: 0.0,
            step: 0,
        }
    }

    /// The lane as the kernel stores it (without the step).
    pub fn floats(&self) -> [f32; LANE_FLOATS] {
        let mut out = [0.0; LANE_FLOATS];
        out[..5].copy_from_slice(&self.m);
        for (a, row) in self.p.iter().enumerate() {
            out[5 + 5 * a..10 + 5 * a].copy_from_slice(row);
        }
        out[30..33].copy_from_slice(&self.q_prev.to_array());
        out[33] = self.l_min;
        out
    }

    /// Mean and standard deviation per parameter.
    pub fn estimate(&self) -> [f32; 10] {
        estimate_of(&self.m, &self.p)
    }
}

pub(crate) fn p5_sym(p: P5) -> P5 {
    std::array::from_fn(|a| {
        let col: X5 = std::array::from_fn(|b| p[b][a]);
        scale(axpy(p[a], 1.0, col), 0.5)
    })
}

/// S⁻¹·b from S's factor by columns (the shader's `cho_solve6`).
pub(crate) fn cho_solve6(c: &[Y6; 6], b: Y6) -> Y6 {
    let mut w = b;
    let mut z = [0.0f32; 6];
    for j in 0..6 {
        z[j] = w[j] / c[j][j];
        if j < 5 {
            w = axpy(w, -z[j], c[j]);
        }
    }
    let mut x = [0.0f32; 6];
    x[5] = z[5] / c[5][5];
    for i in (0..5).rev() {
        x[i] = (z[i] - dot6(c[i], x)) / c[i][i];
    }
    x
}

/// The eleven projected sigma points and their weighted mean.
pub(crate) fn sigma_points(k: &Coefficients, m: X5, l: &P5, l_min: f32) -> ([X5; 11], X5) {
    let mut s = [[0.0f32; 5]; 11];
    let b = &k.model;
    s[0] = project(b, m, l_min);
    for i in 0..5 {
        s[1 + i] = project(b, axpy(m, k.c, l[i]), l_min);
        s[6 + i] = project(b, axpy(m, -k.c, l[i]), l_min);
    }
    let mut xb = scale(s[0], k.wm0);
    for x in &s[1..] {
        xb = axpy(xb, k.wi, *x);
    }
    (s, xb)
}

/// P less the rows `kp` (K·Pxyᵀ), symmetrised, if it stays positive definite.
pub(crate) fn downdate(p: &P5, kp: &P5) -> Option<P5> {
    let p = p5_sym(std::array::from_fn(|a| sub(p[a], kp[a])));
    chol(&p).1.then_some(p)
}

/// What a row gives the pose update: y = (q, q̇), its noise variances, the targets and the
/// tremor's sign.
pub(crate) struct Obs {
    y: Y6,
    var_q: f32,
    var_qd: f32,
    ht: V3,
    sign: f32,
}

pub(crate) fn pose_update(c: &Consts, k: &Coefficients, l: &mut Lane, o: &Obs) {
    let (ch, ok) = chol(&l.p);
    if !ok {
        return;
    }
    let (s, xb) = sigma_points(k, l.m, &ch, l.l_min);
    let t0 = c.human_trig(l.q_prev);
    let ys: [Y6; 11] =
        std::array::from_fn(|i| predict(c, &k.model, s[i], l.q_prev, &t0, o.ht, o.sign));
    let mut yb = scale(ys[0], k.wm0);
    for yi in &ys[1..] {
        yb = axpy(yb, k.wi, *yi);
    }
    let mut syy = [[0.0f32; 6]; 6];
    let mut sxy = [[0.0f32; 6]; 5];
    for i in 0..11 {
        let w = if i == 0 { k.wc0 } else { k.wi };
        let (dx, dy) = (sub(s[i], xb), sub(ys[i], yb));
        for r in 0..6 {
            syy[r] = axpy(syy[r], w * dy[r], dy);
        }
        for a in 0..5 {
            sxy[a] = axpy(sxy[a], w * dx[a], dy);
        }
    }
    for (r, row) in syy.iter_mut().enumerate() {
        row[r] += if r < 3 { o.var_q } else { o.var_qd };
    }
    let (cs, ok) = chol(&syy);
    if !ok {
        return;
    }
    let gain_rows: [Y6; 5] = std::array::from_fn(|a| cho_solve6(&cs, sxy[a]));
    let nu = sub(o.y, yb);
    let gain: X5 = std::array::from_fn(|a| dot6(gain_rows[a], nu));
    let kp: P5 = std::array::from_fn(|a| std::array::from_fn(|b| dot6(gain_rows[a], sxy[b])));
    if let Some(p) = downdate(&l.p, &kp) {
        l.m = project(&k.model, axpy(xb, 1.0, gain), l.l_min);
        l.p = p;
    }
}

pub(crate) fn limit_update(k: &Coefficients, l: &mut Lane, y: f32, r: f32) {
    let (ch, ok) = chol(&l.p);
    if !ok {
        return;
    }
    let (s, xb) = sigma_points(k, l.m, &ch, 0.0);
    let mut yb = s[0][1] * k.wm0;
    for x in &s[1..] {
        yb += k.wi * x[1];
    }
    let (mut syy, mut sxy) = (0.0f32, [0.0f32; 5]);
    for (i, x) in s.iter().enumerate() {
        let w = if i == 0 { k.wc0 } else { k.wi };
        let dy = x[1] - yb;
        syy += w * dy * dy;
        sxy = axpy(sxy, w * dy, sub(*x, xb));
    }
    syy += r;
    if !pivot_ok(syy) {
        return;
    }
    let gain = div(sxy, syy);
    let kp: P5 = std::array::from_fn(|a| scale(sxy, gain[a]));
    if let Some(p) = downdate(&l.p, &kp) {
        l.m = project(&k.model, axpy(xb, y - yb, gain), 0.0);
        l.p = p;
    }
}

pub(crate) fn target_update(
    c: &Consts,
    k: &Coefficients,
    l: &mut Lane,
    j: usize,
    ht: f32,
    cmd: f32,
) {
    let Some(t) = command_target(c, &k.model, j, ht, cmd) else {
        return;
    };
    if t.clamped {
        limit_update(k, l, t.ratio, t.variance);
    } else {
        l.l_min = l.l_min.max(t.ratio);
        l.m = project(&k.model, l.m, l.l_min);
    }
}

/// One measurement row (13 signals) through one lane. A row with a
/// non-finite value only advances the step count.
pub fn ukf_row(c: &Consts, k: &Coefficients, l: &mut Lane, row: &[f32]) {
    let Some(r) = read_row(row) else {
        l.step += 1;
        return;
    };
    let nz = row_noise(&k.model, r.force, l.step);
    for j in 0..5 {
        l.p[j][j] += k.walk2[j];
    }
    let o = Obs {
        y: r.y,
        var_q: nz.var_q,
        var_qd: nz.var_qd,
        ht: r.ht,
        sign: nz.sign,
    };
    pose_update(c, k, l, &o);
    for j in 0..3 {
        target_update(c, k, l, j, r.ht[j], r.cmd[j]);
    }
    l.q_prev = r.q;
    l.step += 1;
}
