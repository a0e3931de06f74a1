//! The particle filter on the octorotor's motors, for comparison with the UKF: the same
//! per-rotor state (ω, θ = ln(R/R0)), process model and measurements, `particles` particles
//! per env and rotor, weights updated in the log domain, systematic resampling when the
//! effective sample size 1/Σw² falls below `ess_frac·particles`.
//!
//! A fault is a jump: when the measurement falls outside `gate` predictive standard
//! deviations, the next step's θ walk gets `jump_var` more variance (the particle twin of
//! the UKF's covariance inflation), so the cloud can reach the new R.
//!
//! Random draws: under `RngKey::new(seed, global env, row)` (row: the filter's own step
//! counter), rotor r uses streams `ESTIMATOR + r·(3P+1) + …`: j < P the θ walk of particle
//! j, P + j its ω noise, 2P the resampling offset, 2P + 1 + j its draw at a reset.

use serde::{Deserialize, Serialize};

use crate::env::octorotor::model::N_ROTORS;
use crate::env::rng::{streams, RngKey};
use crate::env::VecEnv;
use crate::error::{Error, Result};
use crate::sysid::gpu::{FilterKernel, Kind};
use crate::sysid::octo_model::{MotorModel, THETA_MAX, THETA_MIN};
use crate::sysid::ukf::{check_octorotor, host_rows, lane_estimate, resistance_names, SensorNoise};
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

/// Every constant one particle-filter row needs.
#[derive(Clone, Copy, Debug)]
pub struct PfParams {
    pub particles: u32,
    pub ess_min: f32,
    pub q_t2: f32,
    pub q_w: f32,
    pub p0_t: f32,
    pub r_w: f32,
    pub gate2: f32,
    pub jump_var: f32,
    /// Initial speed of every particle (the hover speed), rad/s.
    pub w0: f32,
    pub seed: u64,
    pub env_offset: u32,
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

/// One particle: (ω, θ, weight).
pub type Particle = [f32; 3];

fn stream_base(rotor: usize, p: u32) -> u32 {
    streams::ESTIMATOR + rotor as u32 * (3 * p + 1)
}

/// The prior cloud of one lane (twin of `pf_reset`): θ ~ Normal(0, p0), ω at hover.
pub fn pf_prior(parts: &mut [Particle], key: &RngKey, rotor: usize, p: &PfParams) {
    let base = stream_base(rotor, p.particles) + 2 * p.particles + 1;
    let w = 1.0 / p.particles as f32;
    for (j, x) in parts.iter_mut().enumerate() {
        let th = (p.p0_t * key.normal(base + j as u32)).clamp(THETA_MIN, THETA_MAX);
        *x = [p.w0, th, w];
    }
}

/// The lane's estimate after a row: (mean R/R0, its std, whether the next row jumps).
pub type LaneOut = [f32; 3];

/// One measurement row for one lane (twin of `pf_lane_row` in `shaders/sysid_octo.wgsl`);
/// `jump` is the previous row's gate flag (0 or 1).
pub fn pf_row(
    parts: &mut [Particle],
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
    let (mut sw, mut sww, mut lmax) = (0.0f32, 0.0f32, -1e30f32);
    for (j, x) in parts.iter_mut().enumerate() {
        let nt = key.normal(base + j as u32);
        let nw = key.normal(base + np + j as u32);
        let old_w = x[2];
        let th = (x[1] + sd_t * nt).clamp(THETA_MIN, THETA_MAX);
        let w = mm.predict_w(x[0], th, v) + p.q_w * nw;
        sw += old_w * w;
        sww += old_w * w * w;
        let e = z_w - w;
        let lw = old_w.max(1e-30).ln() - 0.5 * e * e / p.r_w;
        lmax = lmax.max(lw);
        // A non-finite row keeps the old weights (the cloud still moved).
        *x = [w, th, if finite { lw } else { old_w }];
    }
    let var = (sww - sw * sw).max(0.0);
    let e = z_w - sw;
    let nis = e * e / (var + p.r_w);
    let next_jump = if finite && nis > p.gate2 && p.jump_var > 0.0 {
        1.0
    } else {
        0.0
    };
    let lmax = if finite { lmax } else { 0.0 };
    let mut sum = 0.0f32;
    for x in parts.iter_mut() {
        if finite {
            x[2] = (x[2] - lmax).exp();
        }
        sum += x[2];
    }
    let sum = if finite { sum } else { 1.0 };
    let mut s2 = 0.0f32;
    for x in parts.iter_mut() {
        x[2] /= sum;
        s2 += x[2] * x[2];
    }
    let out = pf_moments(parts, next_jump);
    if finite && 1.0 / s2 < p.ess_min {
        systematic_resample(parts, key.uniform(base + 2 * np));
    }
    out
}

/// Weighted mean and std of R/R0 = e^θ.
fn pf_moments(parts: &[Particle], jump: f32) -> LaneOut {
    let (mut mk, mut mkk) = (0.0f32, 0.0f32);
    for x in parts {
        let k = x[1].exp();
        mk += x[2] * k;
        mkk += x[2] * k * k;
    }
    [mk, (mkk - mk * mk).max(0.0).sqrt(), jump]
}

/// Systematic resampling with offset `u0` ∈ [0, 1): particle k copies the first j whose
/// cumulative weight reaches (u0 + k)/P; every weight becomes 1/P.
pub fn systematic_resample(parts: &mut [Particle], u0: f32) {
    let np = parts.len();
    let old: Vec<Particle> = parts.to_vec();
    let mut j = 0usize;
    let mut cdf = old[0][2];
    let w = 1.0 / np as f32;
    for (k, x) in parts.iter_mut().enumerate() {
        let u = (u0 + k as f32) / np as f32;
        while cdf < u && j < np - 1 {
            j += 1;
            cdf += old[j][2];
        }
        *x = [old[j][0], old[j][1], w];
    }
}

/// Index of particle j's field f of lane (env, rotor) in `[env][half][j][f][lane]`.
pub(crate) fn particle_index(env: usize, rotor: usize, j: usize, f: usize, np: usize) -> usize {
    (((env * 2 + rotor / 4) * np + j) * 3 + f) * 4 + rotor % 4
}

struct HostCloud {
    parts: Vec<f32>,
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
        config: &crate::env::octorotor::OctoConfig,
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
        config: &crate::env::octorotor::OctoConfig,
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
        config: &crate::env::octorotor::OctoConfig,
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

    fn key(&self, env: usize, row: u32) -> RngKey {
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
            self.est[crate::sysid::ukf::lane_index(e, r, f, 3)] = *v;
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
                        pf_prior(&mut lane, key, r, &self.params);
                        h.put_lane(e, r, &lane);
                        h.put_est(e, r, pf_moments(&lane, 0.0));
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
                    let jump = h.est[crate::sysid::ukf::lane_index(e, r, 2, 3)];
                    let out = pf_row(&mut lanes[e * 8 + r], jump, &key, r, zw, volt, &p, &mm);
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
