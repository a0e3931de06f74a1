//! The assist particle filter's row in f32: the twin, operation for operation, of
//! `shaders/sysid/assist/pf/kernel.wgsl` (paired function by function in its kernel
//! module's `TWINS`; the CPU batches' filter and the kernel's parity
//! reference), on the model of [`crate::sysid::assist::model`]. The algorithm is described in
//! [`crate::sysid::assist::pf`]; exp, ln and the normals are [`crate::sysid::fmath`]'s, which the kernel
//! has op for op.
//!
//! Log weights are kept normalised (the largest is at least −ln P), a weight below e^−40 of
//! the largest counts as 0 ([`fmath::weight`]), and every weighted sum is divided by the
//! sum of the weights it used, so rounding in the weights moves no mean out of the box.

use crate::engine::rng::{streams, RngKey};
use crate::envs::assist::model::{Consts, Trig, V3};
use crate::gpu::wgsl::{f32_consts, u32_lit};
use crate::sysid::assist::model::{
    axpy, chol, command_target, div, estimate_of, predict, project, read_row, row_noise, scale,
    sub, x5_const, ModelConsts, Row, RowNoise, P5, X5,
};
use crate::sysid::fmath::{self, weight};

/// The constants of a row (the shader's WGSL `const`s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PfConsts {
    pub particles: u32,
    /// Resampling threshold on the effective sample size, particles.
    pub ess_min: f32,
    pub max_stages: u32,
    /// Liu–West: a copy is a·x + b·x̄ + h·L·ε (b = 1 − a).
    pub shrink_a: f32,
    pub shrink_b: f32,
    pub shrink_h: f32,
    /// −ln P, the log weight of every particle after a resampling.
    pub equal_lw: f32,
    /// Random-walk σ per row.
    pub walk: X5,
    pub prior_mean: X5,
    pub prior_std: X5,
    pub model: ModelConsts,
}

impl PfConsts {
    /// The WGSL `const`s the shader (and sysid/assist/model.wgsl) expects in front of it.
    pub fn wgsl(&self) -> String {
        let mut out = self.model.wgsl();
        for (name, v) in [
            ("PF_P", self.particles),
            ("PF_MAX_STAGES", self.max_stages),
            ("STREAM_ESTIMATOR", streams::ESTIMATOR),
        ] {
            out.push_str(&format!("const {name}: u32 = {};\n", u32_lit(v)));
        }
        out.push_str(&f32_consts(&[
            ("ESS_MIN", self.ess_min),
            ("SHRINK_A", self.shrink_a),
            ("SHRINK_B", self.shrink_b),
            ("SHRINK_H", self.shrink_h),
            ("EQUAL_LW", self.equal_lw),
        ]));
        for (name, v) in [
            ("WALK", &self.walk),
            ("PRIOR_M", &self.prior_mean),
            ("PRIOR_S", &self.prior_std),
        ] {
            out.push_str(&x5_const(name, v));
        }
        out
    }
}

/// One env's cloud: particles, their normalised log weights and the last stage's log
/// likelihoods; the previous measured pose, the lower bound on ℓ, rows since the reset
/// (the tremor's sign) and since the filter was made (the RNG clock).
#[derive(Clone, Debug)]
pub struct Cloud {
    pub x: Vec<X5>,
    pub lw: Vec<f32>,
    pub ll: Vec<f32>,
    pub q_prev: V3,
    pub l_min: f32,
    pub step: u32,
    pub rows: u32,
}

/// Where in the row key's streams (`ESTIMATOR + …`) each draw lies; a stream is a normal
/// pair ([`fmath::normal_pair`]): 3i + k (k < 3) particle i's walk (the first five
/// normals) and its ℓ draw from a clamped reading (the sixth); 3P + 3i + k its prior draw
/// at a reset; 6P + s·(3P + 1) + 3i + k its jitter at resampling s of the row, and
/// 6P + s·(3P + 1) + 3P that resampling's offset (a uniform).
pub(crate) fn walk_stream(i: usize) -> u32 {
    streams::ESTIMATOR + 3 * i as u32
}

fn prior_stream(k: &PfConsts, i: usize) -> u32 {
    streams::ESTIMATOR + 3 * k.particles + 3 * i as u32
}

pub(crate) fn resample_base(k: &PfConsts, stage: u32) -> u32 {
    streams::ESTIMATOR + 6 * k.particles + stage * (3 * k.particles + 1)
}

/// Five standard normals from streams `s`, `s + 1`, `s + 2` (the shader's `normals5`).
pub(crate) fn normals5(key: &RngKey, s: u32) -> X5 {
    let a = fmath::normal_pair(key, s);
    let b = fmath::normal_pair(key, s + 1);
    let c = fmath::normal_pair(key, s + 2);
    [a.0, a.1, b.0, b.1, c.0]
}

/// x + s ⊙ z.
pub(crate) fn add_scaled(x: X5, s: X5, z: X5) -> X5 {
    std::array::from_fn(|f| x[f] + s[f] * z[f])
}

impl Cloud {
    /// A cloud of `k.particles` at the prior (its RNG clock at 0).
    pub fn new(k: &PfConsts, rest: V3, key: &RngKey) -> Self {
        let np = k.particles as usize;
        let mut c = Self {
            x: vec![[0.0; 5]; np],
            lw: vec![k.equal_lw; np],
            ll: vec![0.0; np],
            q_prev: rest,
            l_min: 0.0,
            step: 0,
            rows: 0,
        };
        c.prior(k, rest, key);
        c
    }

    /// Back to the prior: every particle drawn from it, equal weights.
    pub fn prior(&mut self, k: &PfConsts, rest: V3, key: &RngKey) {
        for (i, x) in self.x.iter_mut().enumerate() {
            let z = normals5(key, prior_stream(k, i));
            *x = project(&k.model, add_scaled(k.prior_mean, k.prior_std, z), 0.0);
        }
        self.lw.fill(k.equal_lw);
        self.q_prev = rest;
        self.l_min = 0.0;
        self.step = 0;
    }

    /// Mean and standard deviation per parameter (the kernel's `write_est`).
    pub fn estimate(&self) -> [f32; 10] {
        let m = self.moments();
        estimate_of(&m.mean, &m.cov)
    }

    /// Weighted mean and covariance (rows) of the cloud, and the sum of its weights.
    pub(crate) fn moments(&self) -> Moments {
        let mut sw = 0.0f32;
        let mut mean = [0.0f32; 5];
        for (x, &lw) in self.x.iter().zip(&self.lw) {
            let w = weight(lw);
            sw += w;
            mean = axpy(mean, w, *x);
        }
        let mean = div(mean, sw);
        let mut cov = [[0.0f32; 5]; 5];
        for (x, &lw) in self.x.iter().zip(&self.lw) {
            let w = weight(lw);
            let d = sub(*x, mean);
            for a in 0..5 {
                cov[a] = axpy(cov[a], w * d[a], d);
            }
        }
        Moments {
            mean,
            cov: cov.map(|r| div(r, sw)),
            sw,
        }
    }

    /// The effective-sample-size sums of the log weights lw + β·ll (the shader's `stats`).
    pub(crate) fn stats(&self, beta: f32) -> Stats {
        let mut m = -1e30f32;
        for (&lw, &ll) in self.lw.iter().zip(&self.ll) {
            m = m.max(lw + beta * ll);
        }
        let (mut s, mut s2) = (0.0f32, 0.0f32);
        for (&lw, &ll) in self.lw.iter().zip(&self.ll) {
            let w = weight(lw + beta * ll - m);
            s += w;
            s2 += w * w;
        }
        Stats { m, s, s2 }
    }

    /// lw ← lw + β·ll, normalised by `st` (its sums at β); equal weights if they are all
    /// −∞ or NaN.
    pub(crate) fn normalise(&mut self, k: &PfConsts, beta: f32, st: &Stats) {
        let ok = st.finite();
        let shift = st.m + fmath::ln(st.s);
        for (lw, &ll) in self.lw.iter_mut().zip(&self.ll) {
            *lw = if ok {
                *lw + beta * ll - shift
            } else {
                k.equal_lw
            };
        }
    }

    /// Systematic resampling and Liu–West's kernel with the draws of resampling `stage` of
    /// the row: copy k of the first particle j whose cumulative weight
    /// exceeds (u0 + k)/P of the total, spread as a·x_j + b·x̄ + h·L·ε and projected.
    pub(crate) fn resample(&mut self, k: &PfConsts, key: &RngKey, stage: u32) {
        let np = self.x.len();
        let m = self.moments();
        let l = factor(&m.cov);
        let base = resample_base(k, stage);
        let u0 = key.uniform(base + 3 * k.particles);
        let old = self.x.clone();
        let mut j = 0usize;
        let mut cdf = weight(self.lw[0]);
        for (i, x) in self.x.iter_mut().enumerate() {
            let u = (u0 + i as f32) / np as f32 * m.sw;
            while cdf <= u && j + 1 < np {
                j += 1;
                cdf += weight(self.lw[j]);
            }
            let z = normals5(key, base + 3 * i as u32);
            let mut lz = scale(l[0], z[0]);
            for c in 1..5 {
                lz = axpy(lz, z[c], l[c]);
            }
            let spread = axpy(
                axpy(scale(old[j], k.shrink_a), k.shrink_b, m.mean),
                k.shrink_h,
                lz,
            );
            *x = project(&k.model, spread, self.l_min);
        }
        self.lw.fill(k.equal_lw);
    }

    /// Log likelihood of the row's (q, q̇) at every particle, into `ll`.
    pub(crate) fn weigh(&mut self, c: &Consts, k: &PfConsts, r: &Row, nz: &RowNoise, t0: &Trig) {
        let (inv_q, inv_qd) = (1.0 / nz.var_q, 1.0 / nz.var_qd);
        for (x, ll) in self.x.iter().zip(self.ll.iter_mut()) {
            let d = sub(
                r.y,
                predict(c, &k.model, *x, self.q_prev, t0, r.ht, nz.sign),
            );
            let dq = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let dv = d[3] * d[3] + d[4] * d[4] + d[5] * d[5];
            *ll = -0.5 * (dq * inv_q + dv * inv_qd);
        }
    }

    /// The tempered update by the row's (q, q̇): stages of the largest β (bisection) that
    /// keeps the effective sample size at `ess_min`, each but the last followed by a
    /// resampling; returns the stages taken.
    pub(crate) fn temper(
        &mut self,
        c: &Consts,
        k: &PfConsts,
        key: &RngKey,
        r: &Row,
        nz: &RowNoise,
    ) -> u32 {
        let t0 = c.human_trig(self.q_prev);
        let mut left = 1.0f32;
        let mut stage = 0;
        while left > 0.0 {
            self.weigh(c, k, r, nz, &t0);
            let last = stage + 1 >= k.max_stages;
            let mut st = self.stats(left);
            let mut beta = left;
            if !last && st.ess() < k.ess_min {
                // ESS falls with β: bisect for the threshold.
                let (mut lo, mut hi) = (0.0f32, left);
                for _ in 0..BISECTIONS {
                    let mid = 0.5 * (lo + hi);
                    if self.stats(mid).ess() >= k.ess_min {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                beta = lo.max(left * 1e-6);
                st = self.stats(beta);
            }
            self.normalise(k, beta, &st);
            left -= beta;
            if left > 0.0 {
                self.resample(k, key, stage);
            }
            stage += 1;
        }
        stage
    }

    /// The commands: a clamped one's reading of ℓ redraws every particle's ℓ from the
    /// precision-weighted reading of the row's clamped joints; a free one raises the
    /// bound.
    pub(crate) fn commands(&mut self, c: &Consts, k: &PfConsts, key: &RngKey, r: &Row) {
        let (mut prec, mut wsum, l0) = (0.0f32, 0.0f32, self.l_min);
        for j in 0..3 {
            let Some(t) = command_target(c, &k.model, j, r.ht[j], r.cmd[j]) else {
                continue;
            };
            if t.clamped {
                prec += 1.0 / t.variance;
                wsum += t.ratio / t.variance;
            } else {
                self.l_min = self.l_min.max(t.ratio);
            }
        }
        let has = prec > 0.0;
        if !has && self.l_min <= l0 {
            // Every particle already lies inside the box and above the bound.
            return;
        }
        let (mean, sd) = (wsum / prec, (1.0 / prec).sqrt());
        for (i, x) in self.x.iter_mut().enumerate() {
            if has {
                x[1] = mean + sd * fmath::normal_pair(key, walk_stream(i) + 2).1;
            }
            *x = project(&k.model, *x, self.l_min);
        }
    }
}

/// Bisection steps for a stage's β.
const BISECTIONS: u32 = 30;

pub(crate) struct Moments {
    mean: X5,
    cov: P5,
    sw: f32,
}

/// Σ over the particles of t = e^(v − m) (flushed) and t², m the largest v.
pub(crate) struct Stats {
    m: f32,
    s: f32,
    s2: f32,
}

impl Stats {
    pub(crate) fn finite(&self) -> bool {
        self.m.is_finite() && self.m > -1e30
    }

    /// The effective sample size (Σt)²/Σt²; 0 when no log weight is finite.
    pub(crate) fn ess(&self) -> f32 {
        if self.finite() {
            self.s * self.s / self.s2
        } else {
            0.0
        }
    }
}

/// A lower factor L of `cov` by columns (L·Lᵀ = cov): Cholesky with 1e-12 on the diagonal
/// for a cloud collapsed onto fewer dimensions; the diagonal's roots if even that is not
/// positive definite.
pub(crate) fn factor(cov: &P5) -> P5 {
    let mut a = *cov;
    for (j, row) in a.iter_mut().enumerate() {
        row[j] += 1e-12;
    }
    let (c, ok) = chol(&a);
    if ok {
        return c;
    }
    std::array::from_fn(|j| {
        let mut col = [0.0; 5];
        col[j] = a[j][j].max(0.0).sqrt();
        col
    })
}

/// One measurement row (13 signals) through the cloud of global env `env`, its draws under `RngKey::new(seed, env, rows)`: the random walk, the tempered
/// likelihood, the commands and, if the cloud is left degenerate, a last resampling. A row
/// with a non-finite value only advances the step count (and the clock).
pub fn pf_row(c: &Consts, k: &PfConsts, cl: &mut Cloud, row: &[f32], seed: u64, env: u32) {
    let key = &RngKey::new(seed, env, cl.rows);
    cl.rows = cl.rows.wrapping_add(1);
    let Some(r) = read_row(row) else {
        cl.step += 1;
        return;
    };
    let nz = row_noise(&k.model, r.force, cl.step);
    for (i, x) in cl.x.iter_mut().enumerate() {
        let z = normals5(key, walk_stream(i));
        *x = project(&k.model, add_scaled(*x, k.walk, z), cl.l_min);
    }
    let stages = cl.temper(c, k, key, &r, &nz);
    cl.commands(c, k, key, &r);
    if cl.stats(0.0).ess() < k.ess_min {
        cl.resample(k, key, stages);
    }
    cl.q_prev = r.q;
    cl.step += 1;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::assist::{Assist, AssistConfig};
    use crate::sysid::assist::model::AssistNoise;
    use crate::sysid::assist::pf::AssistPfConfig;

    fn consts(particles: u32) -> (Consts, PfConsts) {
        let c = Assist::new(AssistConfig::default()).unwrap().consts;
        let cfg = AssistPfConfig {
            particles,
            ..AssistPfConfig::default()
        };
        let k = cfg.consts(c.dt, &AssistNoise::default());
        (c, k)
    }

    /// Systematic resampling copies each particle about P·w times (⌊P·w⌋ or ⌈P·w⌉,
    /// whatever the offset), and with δ = 1 (a = 1, h = 0) a copy is its source exactly.
    #[test]
    fn resampling_copies_each_particle_in_proportion_to_its_weight() {
        let (c, mut k) = consts(8);
        (k.shrink_a, k.shrink_b, k.shrink_h) = (1.0, 0.0, 0.0);
        let w = [0.5f32, 0.25, 0.125, 0.0625, 0.0625, 0.0, 0.0, 0.0];
        for seed in 0..20 {
            let key = RngKey::new(seed, 0, 0);
            let mut cl = Cloud::new(&k, c.rest, &key);
            // Distinct particles: ℓ = 0.1·(i + 1), the rest at the prior's draws.
            for (i, x) in cl.x.iter_mut().enumerate() {
                x[1] = 0.1 * (i + 1) as f32;
            }
            let before = cl.x.clone();
            cl.lw = w
                .iter()
                .map(|&v| if v > 0.0 { v.ln() } else { -1e3 })
                .collect();
            cl.resample(&k, &key, 0);
            for (i, &wi) in w.iter().enumerate() {
                let copies = cl.x.iter().filter(|x| **x == before[i]).count() as f32;
                let want = 8.0 * wi;
                assert!(
                    copies >= want.floor() && copies <= want.ceil(),
                    "seed {seed}: particle {i} copied {copies} times, weight {wi}"
                );
            }
            assert!(cl.lw.iter().all(|&v| v == k.equal_lw));
        }
    }

    /// A resampling keeps the cloud's weighted mean and spread (Liu–West with δ = 0.5): over
    /// many particles the copies' mean and variance match the cloud's before it.
    #[test]
    fn liu_west_keeps_the_mean_and_the_variance() {
        let (c, k) = consts(4096);
        let key = RngKey::new(3, 1, 0);
        let mut cl = Cloud::new(&k, c.rest, &key);
        // Uneven weights: a tilt along strength.
        for (x, lw) in cl.x.iter().zip(cl.lw.iter_mut()) {
            *lw = 2.0 * x[0];
        }
        let st = cl.stats(0.0);
        cl.normalise(&k, 0.0, &st);
        let before = cl.moments();
        cl.resample(&k, &key, 0);
        let after = cl.moments();
        for j in [0, 2] {
            let sd = before.cov[j][j].sqrt();
            assert!(
                (after.mean[j] - before.mean[j]).abs() < 0.1 * sd,
                "parameter {j}: mean {} → {}",
                before.mean[j],
                after.mean[j]
            );
            let ratio = after.cov[j][j] / before.cov[j][j];
            assert!(
                (0.85..1.15).contains(&ratio),
                "parameter {j}: variance × {ratio}"
            );
        }
    }

    /// Tempering never leaves fewer effective particles than the threshold after a
    /// stage that did not have to take the rest: a first row against a 5-D prior needs
    /// several stages, and ends with weights that are finite and normalised.
    #[test]
    fn a_first_row_is_taken_in_stages() {
        let (c, k) = consts(128);
        let key = RngKey::new(0, 0, 0);
        let mut cl = Cloud::new(&k, c.rest, &key);
        // The arm moved a little toward a raised target (no contact, no clamp).
        let mut row = [0.0f32; 13];
        row[..3].copy_from_slice(&[c.rest[0] + 0.02, c.rest[1], c.rest[2] + 0.03]);
        row[3..6].copy_from_slice(&[0.2, 0.0, 0.3]);
        row[6..9].copy_from_slice(&[c.rest[0] + 0.05, c.rest[1], c.rest[2] + 0.05]);
        row[10..13].copy_from_slice(&[c.rest[0] + 0.05, c.rest[1], c.rest[2] + 0.05]);
        let r = read_row(&row).unwrap();
        let nz = row_noise(&k.model, 0.0, 0);
        let stages = cl.temper(&c, &k, &key, &r, &nz);
        assert!(stages > 1 && stages <= k.max_stages, "{stages} stages");
        let sum: f32 = cl.lw.iter().map(|&v| weight(v)).sum();
        assert!((sum - 1.0).abs() < 1e-4, "Σw = {sum}");
    }
}
