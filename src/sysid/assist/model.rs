//! The model both assist filters run on, in f32 (the UKF, [`crate::sysid::assist::ukf::row`], and the
//! particle filter, [`crate::sysid::assist::pf::row`]): the valid box of x = (strength,
//! limit_scale, tremor1..3), a step's prediction of y = (q, q̇) through the env's own human
//! sub-steps, a measurement row's signals and noise, what a command says about ℓ and the
//! estimate of a mean and covariance. The
//! twin, operation for operation, of `shaders/sysid/assist/model.wgsl` (vectors are arrays here
//! and structs of vec2/vec3 there; a vec3's `dot` is x + y + z from the left).

use rayon::prelude::*;

use crate::engine::rng::RngKey;
use crate::engine::VecEnv;
use crate::envs::assist::model::MEASURE_DIM;
use crate::envs::assist::model::{v3, Consts, Trig, V3};
use crate::error::{Error, Result};
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{twins, Twins};
use crate::gpu::wgsl::{f32_consts, f32_lit};
use crate::randomize::MAX_PARAMS;
use crate::sysid::{check_positive, check_sigma, Estimate};

/// The model both assist filters run on (this module's twin).
pub const WGSL: Wgsl = wgsl!("sysid/assist/model.wgsl");
/// How the separate kernels read a row from the measurement buffer.
pub const ROWS: Wgsl = wgsl!("sysid/assist/rows.wgsl");

/// The shader's X5 and Y6 (structs of vectors) are arrays here, so its `x5_*` and `y6_*`
/// are the generic array functions at 5 and 6.
pub(crate) const TWINS: Twins = twins!(WGSL;
    "x5_axpy" => axpy::<5>,
    "x5_sub" => sub::<5>,
    "x5_scale" => scale::<5>,
    "x5_div" => div::<5>,
    "x5_mask" => within(chol::<5>),
    "y6_sub" => sub::<6>,
    "dot6" => dot6,
    "pivot_ok" => pivot_ok,
    "project" => project,
    "chol5" => chol::<5>,
    "predict" => predict,
    "finite3" => within(read_row),
    "row_of" => read_row,
    "row_noise" => row_noise,
    "command_target" => command_target,
    "write_estimate" => estimate_of,
);

pub(crate) const ROWS_TWINS: Twins = twins!(ROWS;
    "meas3" => within(read_row),
    "read_row" => read_row,
);

/// Estimated parameters, in ξ's order.
pub const NAMES: [&str; 5] = ["strength", "limit_scale", "tremor1", "tremor2", "tremor3"];

pub(crate) const N: usize = 5;

/// The valid box the sigma points and particles are projected into.
pub(crate) const LO: [f64; N] = [0.02, 0.01, -0.5, -0.5, -0.5];

pub(crate) const HI: [f64; N] = [2.0, 1.0, 0.5, 0.5, 0.5];

/// Sensor noise of the assist measurements (σ per signal kind).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AssistNoise {
    /// Joint angles, rad.
    pub q: f32,
    /// Joint velocities, rad/s.
    pub qdot: f32,
    /// Contact force, N.
    pub force: f32,
}

impl Default for AssistNoise {
    /// A marker-based pose tracker: 0.5° on the angles, 0.05 rad/s on the velocities,
    /// 0.1 N on the force sensor; the targets are commanded, hence exact.
    fn default() -> Self {
        Self {
            q: 0.5f32.to_radians(),
            qdot: 0.05,
            force: 0.1,
        }
    }
}

impl AssistNoise {
    pub fn validate(&self) -> Result<()> {
        check_sigma("sigma_q", self.q)?;
        check_sigma("sigma_qdot", self.qdot)?;
        check_sigma("sigma_force", self.force)
    }

    /// Per measurement signal, for [`crate::engine::RunnerOptions::measure_sigma`].
    pub fn measure_sigma(&self) -> Vec<f32> {
        let mut v = vec![self.q; 3];
        v.extend([self.qdot; 3]);
        v.extend([0.0; 3]);
        v.push(self.force);
        v.extend([0.0; 3]);
        v
    }
}

/// The model both assist filters (this UKF and [`crate::sysid::assist::pf`]) run on: the
/// prior, the random walk and the noise of the parts of a step the filter does not model.
#[derive(Clone, Debug, PartialEq)]
pub struct AssistFilterModel {
    pub prior_mean: [f64; N],
    pub prior_std: [f64; N],
    /// Random-walk σ per 0.1 s step.
    pub walk_std: [f64; N],
    /// Contact torque as angle noise, rad per newton of contact force.
    pub contact_sigma: f64,
    /// σ of the clamped targets, rad: they are exact, this keeps the update well posed.
    pub target_sigma: f64,
}

impl Default for AssistFilterModel {
    fn default() -> Self {
        Self {
            prior_mean: [0.66, 0.425, 0.0, 0.0, 0.0],
            prior_std: [0.25, 0.2, 0.1, 0.1, 0.1],
            walk_std: [1e-3, 1e-3, 2e-4, 2e-4, 2e-4],
            contact_sigma: 0.02,
            target_sigma: 1e-3,
        }
    }
}

impl AssistFilterModel {
    pub fn validate(&self) -> Result<()> {
        for j in 0..N {
            let m = self.prior_mean[j];
            if !(m.is_finite() && (LO[j]..=HI[j]).contains(&m)) {
                return Err(Error::config(
                    "prior_mean",
                    format!(
                        "{} prior mean {m} is outside [{}, {}]",
                        NAMES[j], LO[j], HI[j]
                    ),
                ));
            }
            check_positive("prior_std", self.prior_std[j] as f32)?;
            check_sigma("walk_std", self.walk_std[j] as f32)?;
        }
        check_sigma("contact_sigma", self.contact_sigma as f32)?;
        check_positive("target_sigma", self.target_sigma as f32)
    }
}

/// Checks that `env` is an assist batch recording its measurements and that the beliefs of
/// `filter`, `bytes` per env, fit in memory.
pub(crate) fn check_batch(env: &dyn VecEnv, filter: &str, bytes: u64) -> Result<()> {
    let spec = env.spec();
    if spec.name != "assist" || spec.measure_dim() != MEASURE_DIM {
        return Err(Error::config(
            "method",
            format!(
                "the assist {filter} needs an assist batch (measurements of {MEASURE_DIM} signals), not {}",
                spec.name
            ),
        ));
    }
    crate::gpu::context::check_alloc(
        "envs",
        &format!("assist {filter} beliefs of {} envs", env.num_envs()),
        env.num_envs() as u64 * bytes,
        crate::gpu::context::Memory::Host,
    )
}

/// The batch's last measurements, checked to hold `rows` rows of each of `n` envs.
pub(crate) fn recorded_rows(env: &mut dyn VecEnv, n: usize, rows: usize) -> Result<Vec<f32>> {
    let m = env.measurements()?;
    if m.len() < rows * n * MEASURE_DIM {
        return Err(Error::InvalidSize {
            n: rows as u64,
            msg: format!(
                "the batch recorded {} measurement rows per env, fewer than the {rows} asked for",
                m.len() / (n * MEASURE_DIM)
            ),
        });
    }
    Ok(m)
}

/// Runs the first `rows` rows of `m` (`[rows, n, MEASURE_DIM]`) through every env's lane,
/// envs in parallel: `step(env, lane, row)`.
pub(crate) fn run_rows<L: Send>(
    lanes: &mut [L],
    m: &[f32],
    rows: usize,
    step: impl Fn(usize, &mut L, &[f32]) + Sync,
) {
    let n = lanes.len();
    let d = MEASURE_DIM;
    lanes.par_iter_mut().enumerate().for_each(|(e, lane)| {
        for t in 0..rows {
            let base = (t * n + e) * d;
            step(e, lane, &m[base..base + d]);
        }
    });
}

/// The [`Estimate`] of `n` envs' rows `[env][10]` (mean 5, std 5), as both assist
/// filters' kernels write them.
pub(crate) fn estimate_from_rows(n: usize, est: &[f32]) -> Estimate {
    let (mut mean, mut std) = (Vec::with_capacity(n * N), Vec::with_capacity(n * N));
    for e in est.chunks_exact(2 * N) {
        mean.extend_from_slice(&e[..N]);
        std.extend_from_slice(&e[N..]);
    }
    Estimate {
        names: NAMES.iter().map(|s| s.to_string()).collect(),
        n,
        mean,
        std,
    }
}

pub type X5 = [f32; 5];
pub type Y6 = [f32; 6];
/// Rows of a symmetric 5 × 5 matrix.
pub type P5 = [X5; 5];

/// The model's constants in f32 (the shaders' WGSL `const`s of the same names).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelConsts {
    /// σ_q², σ_q̇².
    pub sq2: f32,
    pub qd2: f32,
    /// Contact torque as angle noise, rad/N.
    pub contact_sigma: f32,
    pub inv_dt: f32,
    pub inv_dt2: f32,
    /// σ of a clamped target, rad.
    pub target_sigma: f32,
    /// The valid box.
    pub lo: X5,
    pub hi: X5,
}

impl ModelConsts {
    /// `model`'s constants for the step `dt` (s) and the sensors `noise`.
    pub fn new(model: &AssistFilterModel, dt: f32, noise: &AssistNoise) -> Self {
        Self {
            sq2: noise.q * noise.q,
            qd2: noise.qdot * noise.qdot,
            contact_sigma: model.contact_sigma as f32,
            inv_dt: 1.0 / dt,
            inv_dt2: 1.0 / (dt * dt),
            target_sigma: model.target_sigma as f32,
            lo: LO.map(|x| x as f32),
            hi: HI.map(|x| x as f32),
        }
    }

    /// The WGSL `const`s `sysid/assist/model.wgsl` expects in front of it.
    pub fn wgsl(&self) -> String {
        let mut out = f32_consts(&[
            ("SQ2", self.sq2),
            ("QD2", self.qd2),
            ("CONTACT_SIGMA", self.contact_sigma),
            ("INV_DT", self.inv_dt),
            ("INV_DT2", self.inv_dt2),
            ("TARGET_SIGMA", self.target_sigma),
        ]);
        out.push_str(&x5_const("X_LO", &self.lo));
        out.push_str(&x5_const("X_HI", &self.hi));
        out
    }
}

/// `const NAME: X5 = …;` (an `X5` of `sysid/assist/model.wgsl`).
pub fn x5_const(name: &str, x: &X5) -> String {
    format!(
        "const {name}: X5 = X5(vec2<f32>({}, {}), vec3<f32>({}, {}, {}));\n",
        f32_lit(x[0]),
        f32_lit(x[1]),
        f32_lit(x[2]),
        f32_lit(x[3]),
        f32_lit(x[4])
    )
}

pub(crate) fn axpy<const D: usize>(y: [f32; D], a: f32, x: [f32; D]) -> [f32; D] {
    std::array::from_fn(|i| y[i] + a * x[i])
}

pub(crate) fn sub<const D: usize>(a: [f32; D], b: [f32; D]) -> [f32; D] {
    std::array::from_fn(|i| a[i] - b[i])
}

pub(crate) fn scale<const D: usize>(a: [f32; D], s: f32) -> [f32; D] {
    a.map(|v| v * s)
}

pub(crate) fn div<const D: usize>(a: [f32; D], s: f32) -> [f32; D] {
    a.map(|v| v / s)
}

/// A 6-vector's dot: its q part's plus its q̇ part's (the shader's `dot6`).
pub(crate) fn dot6(a: Y6, b: Y6) -> f32 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) + (a[3] * b[3] + a[4] * b[4] + a[5] * b[5])
}

pub(crate) fn pivot_ok(d: f32) -> bool {
    d > 0.0 && d < 3.4e38
}

/// Into the valid box, with ℓ ≥ `l_min` (WGSL `clamp` is min(max(x, lo), hi)).
pub fn project(k: &ModelConsts, x: X5, l_min: f32) -> X5 {
    let mut o: X5 = std::array::from_fn(|j| x[j].max(k.lo[j]).min(k.hi[j]));
    o[1] = o[1].max(l_min.min(k.hi[1]));
    o
}

/// Lower Cholesky factor by columns (`c[j][i]` = L_ij, zero above the diagonal), and
/// whether every pivot is positive and finite (the shader's `chol5`, `chol6`).
pub(crate) fn chol<const D: usize>(rows: &[[f32; D]; D]) -> ([[f32; D]; D], bool) {
    let mut c = [[0.0f32; D]; D];
    let mut ok = true;
    for j in 0..D {
        let mut v = rows[j];
        for ck in c.iter().take(j) {
            v = axpy(v, -ck[j], *ck);
        }
        let d = v[j];
        if j > 0 {
            for vi in v.iter_mut().take(j) {
                *vi *= 0.0;
            }
        }
        c[j] = div(v, d.sqrt());
        ok &= pivot_ok(d);
    }
    (c, ok)
}

/// The end-of-step (q, q̇) under `x` from `q_prev` (trigonometry `t0`) toward q̂ ± a: the
/// env's own sub-steps without contact ([`Consts::human_free_advance`]).
pub fn predict(c: &Consts, k: &ModelConsts, x: X5, q_prev: V3, t0: &Trig, ht: V3, sign: f32) -> Y6 {
    let mut xi = [0.0f32; MAX_PARAMS];
    xi[..5].copy_from_slice(&x);
    let p = c.make_params(&xi, &RngKey::new(0, 0, 0));
    let qstar = ht + V3::from(p.tremor) * sign;
    let (mut q, mut t) = (q_prev, *t0);
    for _ in 0..c.substeps {
        (q, t) = c.human_free_advance(&p, q, &t, qstar);
    }
    let v = (q - q_prev) * k.inv_dt;
    [q.x, q.y, q.z, v.x, v.y, v.z]
}

/// One measurement row (13 signals: q, q̇, the PD targets q̂, contact force F, the
/// commands c), or `None` when a signal is not finite.
pub(crate) struct Row {
    pub q: V3,
    pub y: Y6,
    pub ht: V3,
    pub force: f32,
    pub cmd: V3,
}

pub(crate) fn read_row(row: &[f32]) -> Option<Row> {
    row[..13].iter().all(|v| v.is_finite()).then(|| Row {
        q: v3(row[0], row[1], row[2]),
        y: std::array::from_fn(|j| row[j]),
        ht: v3(row[6], row[7], row[8]),
        force: row[9],
        cmd: v3(row[10], row[11], row[12]),
    })
}

/// The noise variances of a row's measured q and q̇, and the tremor's sign there (the
/// shader's `row_noise`).
pub(crate) struct RowNoise {
    pub var_q: f32,
    pub var_qd: f32,
    pub sign: f32,
}

/// The noise of the `step`-th row since the reset with contact force `force`: the contact
/// torque is angle noise `contact_sigma`·F; q̇ is compared with (q_pred − q_prev,meas)/dt,
/// so its variance includes the previous angle's (none on a first step, which starts from
/// the exact resting pose). The tremor's sign is + on even steps.
pub(crate) fn row_noise(k: &ModelConsts, force: f32, step: u32) -> RowNoise {
    let sc = k.contact_sigma * force.max(0.0);
    let prev_var = if step == 0 { 0.0 } else { k.sq2 };
    RowNoise {
        var_q: k.sq2 + sc * sc,
        var_qd: k.qd2 + (prev_var + sc * sc) * k.inv_dt2,
        sign: if step & 1 == 0 { 1.0 } else { -1.0 },
    }
}

/// What a joint's command says about ℓ (the shader's `command_target`, when `valid`).
pub(crate) struct Target {
    /// (q̂ − rest)/(limit − rest) toward the side the command points to.
    pub ratio: f32,
    /// The limit clamped the command (q̂ ≠ c): ℓ = ratio with variance `variance`; otherwise
    /// ℓ ≥ ratio.
    pub clamped: bool,
    pub variance: f32,
}

/// Joint `j`'s target `ht` and command `cmd`; `None` when the limit on its side is the
/// rest pose.
pub(crate) fn command_target(
    c: &Consts,
    k: &ModelConsts,
    j: usize,
    ht: f32,
    cmd: f32,
) -> Option<Target> {
    let (rest, lo, hi) = (c.rest[j], c.human_lo[j], c.human_hi[j]);
    let span = if cmd > rest { hi - rest } else { lo - rest };
    let s = k.target_sigma / span.abs();
    (span.abs() >= 1e-9).then(|| Target {
        ratio: (ht - rest) / span,
        clamped: (cmd - ht).abs() > 1e-6,
        variance: s * s,
    })
}

/// Mean and standard deviation per parameter of a mean `m` and covariance `p` (the
/// shader's `write_estimate`).
pub(crate) fn estimate_of(m: &X5, p: &P5) -> [f32; 10] {
    let mut e = [0.0; 10];
    e[..5].copy_from_slice(m);
    for j in 0..5 {
        e[5 + j] = p[j][j].max(0.0).sqrt();
    }
    e
}
