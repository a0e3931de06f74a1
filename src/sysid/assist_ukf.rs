//! The assist env's UKF: per env, the five impairment parameters
//! x = (strength, limit_scale, tremor1, tremor2, tremor3) as a random walk, observed through
//! the env's own human-arm model. Each 0.1 s step's measurement row (human joint angles q,
//! their mean velocity q̇, the voluntary PD targets q̂, the robot's contact force F and the
//! commanded targets c before the limits clamp them; see [`crate::env::assist`]):
//!
//! - (q, q̇) by the unscented update: every sigma point's parameters replay the step's five
//!   implicit sub-steps ([`Consts::human_advance`], the env's own function) from the
//!   previous measured pose toward q* = q̂ ± a (the tremor sign alternates each step, + on
//!   even steps since the reset), clamped to its scaled limits;
//! - the targets are algebraic in ℓ: a command the limits clamped (q̂ⱼ ≠ cⱼ) puts q̂ⱼ on
//!   the limit, so ℓ = (q̂ⱼ − restⱼ)/(limⱼ − restⱼ), a linear measurement (σ
//!   `target_sigma` on q̂); a command inside them bounds ℓ from below, which every sigma
//!   point and the mean respect. (Through the clamp of q alone the UKF could not learn ℓ:
//!   once all sigma points' limits lie beyond a held joint, none of them predicts the clamp
//!   and the update has no gain.)
//!
//! - **What each parameter is seen through.** Strength: the sag under gravity (shoulder
//!   pitch and elbow) and the joints' time constants. Tremor: the alternating part of q.
//!   Limit scale: only the clamps, so only once some joint's command has reached its
//!   scaled limit; until then the filter reports its prior (mean and standard deviation),
//!   raised to the lower bound the commands so far give.
//! - **Contact.** The filter does not know where the tool touches the arm; the contact
//!   torque is treated as noise, σ = `contact_sigma`·F on q (and /dt on q̇).
//! - **Noise.** q̇ is compared with (q_pred − q_prev,meas)/dt, so its variance includes the
//!   previous angle's, (σ_q/dt)².
//! - **Defaults.** Sigma points α = 1, β = 2, κ = 0 (λ = 0: no negative weight, and a spread
//!   of √5·σ that straddles the limits' kink rather than linearising at one side of it);
//!   the prior is the study's general preset (strength 0.66 ± 0.25, limit scale 0.425 ±
//!   0.2, tremor 0 ± 0.1 rad); per-step random walk σ 1e-3 (strength, limit scale) and
//!   2e-4 rad (tremor).
//! - The filter runs on the host in f64 over the recorded rows (read from the device for a
//!   wgpu batch); its row counter assumes each env starts its episode at step 0 (no
//!   desynchronised starts), which fixes the tremor's sign.

use rayon::prelude::*;

use crate::env::assist::model::{Consts, MEASURE_DIM};
use crate::env::rng::RngKey;
use crate::env::VecEnv;
use crate::error::{Error, Result};
use crate::randomize::MAX_PARAMS;
use crate::sysid::unscented::{update, Gauss, Scaling};
use crate::sysid::{check_positive, check_sigma, Estimate, Estimator, Method};

/// Estimated parameters, in ξ's order.
pub const NAMES: [&str; 5] = ["strength", "limit_scale", "tremor1", "tremor2", "tremor3"];
const N: usize = 5;
/// The valid box the sigma points are projected into.
const LO: [f64; N] = [0.02, 0.01, -0.5, -0.5, -0.5];
const HI: [f64; N] = [2.0, 1.0, 0.5, 0.5, 0.5];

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

    /// Per measurement signal, for [`crate::env::RunnerOptions::measure_sigma`].
    pub fn measure_sigma(&self) -> Vec<f32> {
        let mut v = vec![self.q; 3];
        v.extend([self.qdot; 3]);
        v.extend([0.0; 3]);
        v.push(self.force);
        v.extend([0.0; 3]);
        v
    }
}

/// The filter's tuning.
#[derive(Clone, Debug, PartialEq)]
pub struct AssistUkfConfig {
    pub scaling: Scaling,
    pub prior_mean: [f64; N],
    pub prior_std: [f64; N],
    /// Random-walk σ per 0.1 s step.
    pub walk_std: [f64; N],
    /// Contact torque as angle noise, rad per newton of contact force.
    pub contact_sigma: f64,
    /// σ of the clamped targets, rad: they are exact, this keeps the update well posed.
    pub target_sigma: f64,
}

impl Default for AssistUkfConfig {
    fn default() -> Self {
        Self {
            scaling: Scaling {
                alpha: 1.0,
                beta: 2.0,
                kappa: 0.0,
            },
            prior_mean: [0.66, 0.425, 0.0, 0.0, 0.0],
            prior_std: [0.25, 0.2, 0.1, 0.1, 0.1],
            walk_std: [1e-3, 1e-3, 2e-4, 2e-4, 2e-4],
            contact_sigma: 0.02,
            target_sigma: 1e-3,
        }
    }
}

impl AssistUkfConfig {
    pub fn validate(&self) -> Result<()> {
        self.scaling.validate()?;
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

/// One env's filter: the belief, the previous measured pose, the steps since reset and the
/// lower bound on ℓ the unclamped commands give.
#[derive(Clone, Debug)]
struct Lane {
    g: Gauss,
    q_prev: [f32; 3],
    step: u32,
    l_min: f64,
}

/// The host-side assist UKF over a batch.
pub struct AssistUkf {
    consts: Consts,
    cfg: AssistUkfConfig,
    noise: AssistNoise,
    lanes: Vec<Lane>,
}

/// Projects `x` into the valid box, with ℓ ≥ `l_min`.
fn project(x: &mut [f64], l_min: f64) {
    for j in 0..N {
        x[j] = x[j].clamp(LO[j], HI[j]);
    }
    x[1] = x[1].max(l_min.min(HI[1]));
}

/// The end-of-step (q, q̇) of one step from `q_prev` toward the targets `ht`, with tremor
/// sign `sign`, under parameters `x`: the env's own sub-steps without contact.
pub fn predict_step(c: &Consts, x: &[f64], q_prev: [f32; 3], ht: [f32; 3], sign: f32) -> [f64; 6] {
    let mut xi = [0.0f32; MAX_PARAMS];
    for j in 0..N {
        xi[j] = x[j] as f32;
    }
    let p = c.make_params(&xi, &RngKey::new(0, 0, 0));
    let qstar = [
        ht[0] + sign * p.tremor[0],
        ht[1] + sign * p.tremor[1],
        ht[2] + sign * p.tremor[2],
    ];
    // The tool far away: the filter models no contact.
    let tool = [crate::env::assist::model::FAR; 3];
    let mut q = q_prev;
    let mut t = c.human_trig(q);
    for _ in 0..c.substeps {
        (q, t) = c.human_advance(&p, q, &t, qstar, tool);
    }
    let inv = 1.0 / c.dt as f64;
    [
        q[0] as f64,
        q[1] as f64,
        q[2] as f64,
        (q[0] - q_prev[0]) as f64 * inv,
        (q[1] - q_prev[1]) as f64 * inv,
        (q[2] - q_prev[2]) as f64 * inv,
    ]
}

impl AssistUkf {
    pub fn new(
        env: &dyn VecEnv,
        consts: Consts,
        cfg: AssistUkfConfig,
        noise: AssistNoise,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        let spec = env.spec();
        if spec.name != "assist" || spec.measure_dim() != MEASURE_DIM {
            return Err(Error::config(
                "method",
                format!(
                    "the assist UKF needs an assist batch (measurements of {MEASURE_DIM} signals), not {}",
                    spec.name
                ),
            ));
        }
        crate::gpu::context::check_alloc(
            "envs",
            &format!("assist UKF beliefs of {} envs", env.num_envs()),
            env.num_envs() as u64 * (std::mem::size_of::<Lane>() + 8 * N * (N + 1)) as u64,
            crate::gpu::context::Memory::Host,
        )?;
        let lane = Lane {
            g: Gauss::diagonal(&cfg.prior_mean, &cfg.prior_std),
            q_prev: consts.rest,
            step: 0,
            l_min: 0.0,
        };
        Ok(Self {
            lanes: vec![lane; env.num_envs()],
            consts,
            cfg,
            noise,
        })
    }

    /// Runs one measurement row through one env's filter.
    fn step_lane(&self, lane: &mut Lane, row: &[f32]) {
        let c = &self.consts;
        lane.g.diffuse(&self.cfg.walk_std);
        let q: [f32; 3] = [row[0], row[1], row[2]];
        let ht: [f32; 3] = [row[6], row[7], row[8]];
        let force = row[9].max(0.0) as f64;
        let cmd: [f32; 3] = [row[10], row[11], row[12]];
        let sign = if lane.step & 1 == 0 { 1.0 } else { -1.0 };
        let q_prev = lane.q_prev;
        let sq = self.noise.q as f64;
        let sc = self.cfg.contact_sigma * force;
        let dt = c.dt as f64;
        // A first step starts from the exact resting pose; later ones from a measured one.
        let prev_var = if lane.step == 0 { 0.0 } else { sq * sq };
        let var_q = sq * sq + sc * sc;
        let var_qd = (self.noise.qdot as f64).powi(2) + (prev_var + sc * sc) / (dt * dt);
        let y: Vec<f64> = row[..6].iter().map(|&v| v as f64).collect();
        let r = [var_q, var_q, var_q, var_qd, var_qd, var_qd];
        let scaling = self.cfg.scaling;
        // A refused update (a covariance no longer positive definite) keeps the prediction.
        let _ = update(
            &mut lane.g,
            &scaling,
            |x| predict_step(c, x, q_prev, ht, sign).to_vec(),
            |x| project(x, lane.l_min),
            &y,
            &r,
        );
        // The targets: ℓ from each clamped command, a lower bound from the others.
        for j in 0..3 {
            let (lo, hi, rest) = (c.human_lo[j], c.human_hi[j], c.rest[j]);
            let clamped = (cmd[j] - ht[j]).abs() > 1e-6;
            let span = if cmd[j] > rest { hi - rest } else { lo - rest } as f64;
            if span.abs() < 1e-9 {
                continue;
            }
            let ratio = (ht[j] - rest) as f64 / span;
            if clamped {
                let s = self.cfg.target_sigma / span.abs();
                let _ = update(
                    &mut lane.g,
                    &scaling,
                    |x| vec![x[1]],
                    |x| project(x, 0.0),
                    &[ratio],
                    &[s * s],
                );
            } else {
                lane.l_min = lane.l_min.max(ratio);
                project(&mut lane.g.mean, lane.l_min);
            }
        }
        lane.q_prev = q;
        lane.step += 1;
    }
}

impl Estimator for AssistUkf {
    fn method(&self) -> Method {
        Method::Ukf
    }

    fn names(&self) -> Vec<String> {
        NAMES.iter().map(|s| s.to_string()).collect()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        for &e in envs {
            let lane = self.lanes.get_mut(e).ok_or_else(|| Error::InvalidSize {
                n: e as u64,
                msg: "reset of an env outside the batch".into(),
            })?;
            lane.g = Gauss::diagonal(&self.cfg.prior_mean, &self.cfg.prior_std);
            lane.q_prev = self.consts.rest;
            lane.step = 0;
            lane.l_min = 0.0;
        }
        Ok(())
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let m = env.measurements()?;
        let n = self.lanes.len();
        let d = MEASURE_DIM;
        if m.len() < rows * n * d {
            return Err(Error::InvalidSize {
                n: rows as u64,
                msg: format!(
                    "the batch recorded {} measurement rows per env, fewer than the {rows} asked for",
                    m.len() / (n * d)
                ),
            });
        }
        let mut lanes = std::mem::take(&mut self.lanes);
        lanes.par_iter_mut().enumerate().for_each(|(e, lane)| {
            for t in 0..rows {
                let base = (t * n + e) * d;
                self.step_lane(lane, &m[base..base + d]);
            }
        });
        self.lanes = lanes;
        Ok(())
    }

    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let n = self.lanes.len();
        let mut mean = Vec::with_capacity(n * N);
        let mut std = Vec::with_capacity(n * N);
        for lane in &self.lanes {
            for j in 0..N {
                mean.push(lane.g.mean[j] as f32);
                std.push(lane.g.std(j) as f32);
            }
        }
        Ok(Estimate {
            names: self.names(),
            n,
            mean,
            std,
        })
    }
}
