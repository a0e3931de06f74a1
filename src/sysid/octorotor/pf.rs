//! The particle filter on the octorotor's motors, for comparison with the UKF: the same
//! per-rotor state (ω, θ = ln(R/R0)), process model and measurements, `particles` particles
//! per env and rotor, weights kept as log weights over a per-lane normaliser and updated in
//! one pass per row (a running log-sum-exp), systematic resampling when the effective sample
//! size 1/Σw² falls below `ess_frac·particles`. Its exp, ln and normals are
//! [`crate::sysid::fmath`]'s, which the kernel has op for op (the shader compiler may still
//! re-associate inside the kernel, so kernel and twin agree to rounding, not to the bit).
//!
//! A fault is a jump: when the measurement falls outside `gate` predictive standard
//! deviations, the next step's θ walk gets `jump_var` more variance (the particle twin of
//! the UKF's covariance inflation), so the cloud can reach the new R.
//!
//! Random draws: under `RngKey::new(seed, global env, row)` (row: the filter's own step
//! counter), rotor r uses streams `ESTIMATOR + r·(2P+1) + …`: j < P the normal pair (θ walk,
//! ω noise) of particle j, P the resampling offset, P + 1 + j its draw at a reset.

use serde::{Deserialize, Serialize};

use crate::engine::rng::{streams, RngKey};
use crate::engine::VecEnv;
use crate::envs::octorotor::model::N_ROTORS;
use crate::error::{Error, Result};
use crate::sysid::fmath::{self, weight};
use crate::sysid::octorotor::kernels::{lane_estimate, lane_index, FilterKernel, Kind, PfParams};
use crate::sysid::octorotor::model::{check_octorotor, host_rows, resistance_names, SensorNoise};
use crate::sysid::octorotor::model::{MotorModel, THETA_MAX, THETA_MIN};
use crate::sysid::{check_envs, check_positive, check_sigma, Estimate, Estimator, Method};

/// Most particles per env and rotor (the kernel keeps one lane's cloud in private memory
/// while it resamples).
pub const MAX_PARTICLES: u32 = 1024;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PfConfig {
    /// Particles per env and rotor.
    pub particles: u32,
    /// Resample when the effective sample size falls below this fraction of the particles.
    pub ess_frac: f32,
    /// Random-walk std of θ per step.
    pub q_theta: f32,
    /// Process-noise std of ω per step, rad/s.
    pub q_w: f32,
    /// Prior std of θ around the nominal R0.
    pub p0_theta: f32,
    /// Gate on the predictive innovation, in standard deviations (0: no jumps).
    pub gate: f32,
    /// Variance added to the next θ walk when the gate trips.
    pub jump_var: f32,
}

impl Default for PfConfig {
    fn default() -> Self {
        Self {
            particles: 128,
            ess_frac: 0.5,
            q_theta: 0.004,
            q_w: 0.5,
            p0_theta: 0.3,
            gate: 4.0,
            jump_var: 0.04,
        }
    }
}

impl PfConfig {
    pub fn validate(&self) -> Result<()> {
        if self.particles == 0 || self.particles > MAX_PARTICLES {
            return Err(Error::config(
                "pf.particles",
                format!(
                    "{} particles: need 1..={MAX_PARTICLES} per env and rotor",
                    self.particles
                ),
            ));
        }
        if !(self.ess_frac > 0.0 && self.ess_frac <= 1.0) {
            return Err(Error::config(
                "pf.ess_frac",
                format!("{} must lie in (0, 1]", self.ess_frac),
            ));
        }
        check_sigma("pf.q_theta", self.q_theta)?;
        check_sigma("pf.q_w", self.q_w)?;
        check_positive("pf.p0_theta", self.p0_theta)?;
        check_sigma("pf.gate", self.gate)?;
        check_sigma("pf.jump_var", self.jump_var)
    }

    pub fn params(&self, noise: &SensorNoise, w0: f32, seed: u64, env_offset: u32) -> PfParams {
        PfParams {
            particles: self.particles,
            ess_min: self.ess_frac * self.particles as f32,
            q_t2: self.q_theta * self.q_theta,
            q_w: self.q_w,
            p0_t: self.p0_theta,
            r_w: SensorNoise::floored(noise.w, 0.01).powi(2),
            gate2: self.gate * self.gate,
            jump_var: if self.gate > 0.0 { self.jump_var } else { 0.0 },
            w0,
            seed,
            env_offset,
        }
    }
}

/// One particle: (ω, θ, ℓ), ℓ its log weight before the lane's normaliser (its weight is
/// e^(ℓ − L)).
pub type Particle = [f32; 3];

pub(crate) fn stream_base(rotor: usize, p: u32) -> u32 {
    streams::ESTIMATOR + rotor as u32 * (2 * p + 1)
}

/// Running sums over a cloud relative to its largest log weight m so far (twin of `PfAcc`):
/// Σt, Σt², Σt·k, Σt·k² with t = e^(ℓ − m), k = R/R0.
#[derive(Clone, Copy)]
pub(crate) struct Acc {
    m: f32,
    s: f32,
    q: f32,
    a1: f32,
    a2: f32,
}

impl Acc {
    pub(crate) fn new() -> Self {
        Self {
            m: -1e30,
            s: 0.0,
            q: 0.0,
            a1: 0.0,
            a2: 0.0,
        }
    }

    pub(crate) fn push(self, lw: f32, k: f32) -> Self {
        let m = self.m.max(lw);
        let sc = weight(self.m - m);
        let t = weight(lw - m);
        Self {
            m,
            s: self.s * sc + t,
            q: self.q * sc * sc + t * t,
            a1: self.a1 * sc + t * k,
            a2: self.a2 * sc + t * k * k,
        }
    }

    /// The lane's (mean R/R0, its std, `jump`) and its log normaliser L.
    pub(crate) fn finish(self, jump: f32) -> (LaneOut, f32) {
        let mk = self.a1 / self.s;
        let mkk = self.a2 / self.s;
        (
            [mk, (mkk - mk * mk).max(0.0).sqrt(), jump],
            self.m + fmath::ln(self.s),
        )
    }
}

/// The prior cloud of one lane: θ ~ Normal(0, p0), ω at hover, equal
/// weights; returns the estimate and the log normaliser.
pub fn pf_prior(
    parts: &mut [Particle],
    key: &RngKey,
    rotor: usize,
    p: &PfParams,
) -> (LaneOut, f32) {
    let base = stream_base(rotor, p.particles) + p.particles + 1;
    let mut acc = Acc::new();
    for (j, x) in parts.iter_mut().enumerate() {
        let th = (p.p0_t * fmath::normal_pair(key, base + j as u32).0).clamp(THETA_MIN, THETA_MAX);
        *x = [p.w0, th, 0.0];
        acc = acc.push(0.0, fmath::exp(th));
    }
    acc.finish(0.0)
}

/// The lane's estimate after a row: (mean R/R0, its std, whether the next row jumps).
pub type LaneOut = [f32; 3];

/// One measurement row for one lane: `norm` is the lane's log normaliser L (updated),
/// `jump` the previous row's gate flag (0 or 1). One pass: each particle's θ walks, ω follows the motor model, the log weight
/// takes the measurement's log likelihood, and a running log-sum-exp gives the normaliser,
/// the estimate and the effective sample size; systematic resampling below `ess_min`.
#[allow(clippy::too_many_arguments)]
pub fn pf_row(
    parts: &mut [Particle],
    norm: &mut f32,
    jump: f32,
    key: &RngKey,
    rotor: usize,
    z_w: f32,
    v: f32,
    p: &PfParams,
    mm: &MotorModel,
) -> LaneOut {
    let np = p.particles;
    let base = stream_base(rotor, np);
    let sd_t = (p.q_t2 + jump * p.jump_var).sqrt();
    let finite = z_w.is_finite() && v.is_finite();
    let l_old = *norm;
    // The log likelihood of an error e is −e²·half_inv_rw (twin of `HALF_INV_RW`).
    let half_inv_rw = 0.5 / p.r_w;
    let (mut sw, mut sww) = (0.0f32, 0.0f32);
    let mut acc = Acc::new();
    for (j, x) in parts.iter_mut().enumerate() {
        let (nt, nw) = fmath::normal_pair(key, base + j as u32);
        let lo = x[2] - l_old;
        let w_old = weight(lo);
        let th = (x[1] + sd_t * nt).clamp(THETA_MIN, THETA_MAX);
        let k = fmath::exp(th);
        let w = mm.predict_w_e(x[0], k, v) + p.q_w * nw;
        sw += w_old * w;
        sww += w_old * w * w;
        let e = z_w - w;
        // A non-finite row keeps the old weights (the cloud still moved).
        let lw = if finite { lo - e * e * half_inv_rw } else { lo };
        acc = acc.push(lw, k);
        *x = [w, th, lw];
    }
    let var = (sww - sw * sw).max(0.0);
    let e = z_w - sw;
    let nis = e * e / (var + p.r_w);
    let next_jump = if finite && nis > p.gate2 && p.jump_var > 0.0 {
        1.0
    } else {
        0.0
    };
    let (out, l_new) = acc.finish(next_jump);
    *norm = l_new;
    if finite && acc.s * acc.s / acc.q < p.ess_min {
        *norm = systematic_resample(parts, l_new, key.uniform(base + np));
    }
    out
}

/// Systematic resampling with offset `u0` ∈ [0, 1) of a cloud with log normaliser `norm`:
/// particle k copies the first j whose cumulative weight reaches (u0 + k)/P; the weights
/// become equal (ℓ = 0). Returns the new normaliser, ln P.
pub fn systematic_resample(parts: &mut [Particle], norm: f32, u0: f32) -> f32 {
    let np = parts.len();
    let old: Vec<Particle> = parts
        .iter()
        .map(|x| [x[0], x[1], weight(x[2] - norm)])
        .collect();
    let mut j = 0usize;
    let mut cdf = old[0][2];
    for (k, x) in parts.iter_mut().enumerate() {
        let u = (u0 + k as f32) / np as f32;
        while cdf < u && j < np - 1 {
            j += 1;
            cdf += old[j][2];
        }
        *x = [old[j][0], old[j][1], 0.0];
    }
    fmath::ln(np as f32)
}

/// Index of particle j's field f of lane (env, rotor) in `[env][half][j][f][lane]`.
pub(crate) fn particle_index(env: usize, rotor: usize, j: usize, f: usize, np: usize) -> usize {
    (((env * 2 + rotor / 4) * np + j) * 3 + f) * 4 + rotor % 4
}

struct HostCloud {
    parts: Vec<f32>,
    /// Each lane's log normaliser, `[env][rotor]`.
    norm: Vec<f32>,
    /// `[env][half][3][lane]`: mean, std, jump flag.
    est: Vec<f32>,
    /// Rows each env's filter has consumed (the RNG counter).
    rows: Vec<u32>,
}

enum Store {
    Host(HostCloud),
    Device(Box<FilterKernel>),
}

/// The particle filter over a batch of octorotor envs.
pub struct Pf {
    model: MotorModel,
    params: PfParams,
    n: usize,
    store: Store,
}

impl Pf {
    pub fn new(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: PfConfig,
        noise: SensorNoise,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        Self::build(env, config, cfg, noise, seed, env_offset, false)
    }

    /// The Rust twin on the host whatever the batch's backend: the kernel's parity reference.
    pub fn on_host(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: PfConfig,
        noise: SensorNoise,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        Self::build(env, config, cfg, noise, seed, env_offset, true)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: PfConfig,
        noise: SensorNoise,
        seed: u64,
        env_offset: usize,
        host: bool,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        check_octorotor(env)?;
        let model = MotorModel::new(config, noise.v)?;
        let w0 = model.gpu.hover_speed(model.gpu.mass);
        let params = cfg.params(&noise, w0, seed, env_offset as u32);
        let n = env.num_envs();
        let io = if host { None } else { env.device_io() };
        let store = match io {
            Some(io) => Store::Device(Box::new(FilterKernel::new(
                io,
                Kind::Pf { params },
                &model,
                seed,
                env_offset as u32,
            )?)),
            None => {
                let np = cfg.particles as usize;
                crate::gpu::context::check_alloc(
                    "pf.particles",
                    &format!("{n} envs × 8 rotors × {np} particles"),
                    (n * 8 * np * 3 * 4) as u64,
                    crate::gpu::context::Memory::Host,
                )?;
                Store::Host(HostCloud {
                    parts: vec![0.0; n * 8 * np * 3],
                    norm: vec![0.0; n * 8],
                    est: vec![0.0; n * 2 * 3 * 4],
                    rows: vec![0; n],
                })
            }
        };
        let mut pf = Self {
            model,
            params,
            n,
            store,
        };
        let all: Vec<usize> = (0..n).collect();
        pf.reset(&all)?;
        Ok(pf)
    }

    pub(crate) fn key(&self, env: usize, row: u32) -> RngKey {
        RngKey::new(self.params.seed, self.params.env_offset + env as u32, row)
    }
}

impl HostCloud {
    fn lane(&self, e: usize, r: usize, np: usize) -> Vec<Particle> {
        (0..np)
            .map(|j| std::array::from_fn(|f| self.parts[particle_index(e, r, j, f, np)]))
            .collect()
    }
    fn put_lane(&mut self, e: usize, r: usize, lane: &[Particle]) {
        let np = lane.len();
        for (j, x) in lane.iter().enumerate() {
            for (f, v) in x.iter().enumerate() {
                self.parts[particle_index(e, r, j, f, np)] = *v;
            }
        }
    }
    fn put_est(&mut self, e: usize, r: usize, out: LaneOut) {
        for (f, v) in out.iter().enumerate() {
            self.est[lane_index(e, r, f, 3)] = *v;
        }
    }
}

impl Estimator for Pf {
    fn method(&self) -> Method {
        Method::Pf
    }

    fn names(&self) -> Vec<String> {
        resistance_names()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.n)?;
        let np = self.params.particles as usize;
        let keys: Vec<RngKey> = match &self.store {
            Store::Host(h) => envs.iter().map(|&e| self.key(e, h.rows[e])).collect(),
            Store::Device(_) => Vec::new(),
        };
        match &mut self.store {
            Store::Host(h) => {
                let mut lane = vec![[0.0; 3]; np];
                for (&e, key) in envs.iter().zip(&keys) {
                    for r in 0..N_ROTORS {
                        let (out, norm) = pf_prior(&mut lane, key, r, &self.params);
                        h.put_lane(e, r, &lane);
                        h.put_est(e, r, out);
                        h.norm[e * N_ROTORS + r] = norm;
                    }
                }
                Ok(())
            }
            Store::Device(k) => k.reset(envs),
        }
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let np = self.params.particles as usize;
        let (p, mm, n) = (self.params, self.model, self.n);
        match &mut self.store {
            Store::Host(h) => {
                let meas = env.measurements()?;
                let mut lanes: Vec<Vec<Particle>> = (0..n * N_ROTORS)
                    .map(|l| h.lane(l / 8, l % 8, np))
                    .collect();
                let start = h.rows.clone();
                // Row by row (the RNG counter is per env and row).
                host_rows(&meas, n, rows, |t, e, r, zw, volt, _zi| {
                    let key = RngKey::new(p.seed, p.env_offset + e as u32, start[e] + t as u32);
                    let jump = h.est[lane_index(e, r, 2, 3)];
                    let norm = &mut h.norm[e * N_ROTORS + r];
                    let out = pf_row(
                        &mut lanes[e * 8 + r],
                        norm,
                        jump,
                        &key,
                        r,
                        zw,
                        volt,
                        &p,
                        &mm,
                    );
                    h.put_est(e, r, out);
                })?;
                for (l, lane) in lanes.iter().enumerate() {
                    h.put_lane(l / 8, l % 8, lane);
                }
                for c in h.rows.iter_mut() {
                    *c += rows as u32;
                }
                Ok(())
            }
            Store::Device(k) => k.update(rows),
        }
    }

    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let est = match &mut self.store {
            Store::Host(h) => h.est.clone(),
            Store::Device(k) => k.read_estimates()?,
        };
        Ok(lane_estimate(self.n, &est))
    }
}
