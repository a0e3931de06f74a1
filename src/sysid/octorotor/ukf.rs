//! The unscented Kalman filter on the octorotor's motors: per env and rotor a two-state
//! filter on x = (ω, θ), θ = ln(R/R0) a random walk (log keeps R positive and makes the
//! walk relative, natural for faults of 1–10 ×), the process model of
//! [`crate::sysid::octorotor::model`], and the measured rotor speed (optionally the current) as the
//! measurement. Scaled sigma points (Wan & van der Merwe), redrawn after the prediction
//! so the process noise is seen by the update.
//!
//! Defaults α = 1, β = 2, κ = 3 − n = 1: λ = 1, sigma points at ±√3 σ (the spread that
//! matches a Gaussian's fourth moment) and every weight positive (W₀ = 1/3, Wᵢ = 1/6). The
//! textbook α = 10⁻³ gives W₀ ≈ −10⁶ and cancels catastrophically in the f32 the kernels use.
//!
//! A fault is a jump, not a walk: when the normalised innovation squared exceeds `gate²`
//! the filter adds `jump_var` to θ's variance (covariance inflation), so it re-converges in
//! tens of steps after a fault yet keeps a small walk — and a tight estimate — otherwise.

use serde::{Deserialize, Serialize};

use crate::engine::FusedFilter;
use crate::engine::VecEnv;
use crate::envs::octorotor::model::N_ROTORS;
use crate::error::{Error, Result};
use crate::sysid::fused::{on_wgpu, FusedLanes};
use crate::sysid::octorotor::kernels::{
    self, lane_estimate, lane_index, FilterKernel, Kind, UkfParams, UKF_FIELDS,
};
use crate::sysid::octorotor::model::{
    check_octorotor, host_rows, resistance_names, MotorModel, SensorNoise, THETA_MAX, THETA_MIN,
};
use crate::sysid::{check_envs, check_positive, check_sigma, Estimate, Estimator, Method};

/// Filter settings (all per 10 ms control step).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UkfConfig {
    pub alpha: f32,
    pub beta: f32,
    pub kappa: f32,
    /// Random-walk std of θ = ln(R/R0) per step.
    pub q_theta: f32,
    /// Process-noise std of ω per step, rad/s (covers the unsaturated loop's residual).
    pub q_w: f32,
    /// Prior std of θ (around the nominal R0).
    pub p0_theta: f32,
    /// Prior std of ω around the hover speed, rad/s.
    pub p0_w: f32,
    /// Innovation gate, in standard deviations (0: no inflation).
    pub gate: f32,
    /// Variance added to θ when the gate trips.
    pub jump_var: f32,
    /// Use the current sensor as well (R is then nearly algebraic).
    pub use_current: bool,
}

impl Default for UkfConfig {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 2.0,
            kappa: 1.0,
            q_theta: 0.002,
            q_w: 0.5,
            p0_theta: 0.3,
            p0_w: 5.0,
            gate: 4.0,
            jump_var: 0.25,
            use_current: false,
        }
    }
}

impl UkfConfig {
    pub fn validate(&self) -> Result<()> {
        check_positive("ukf.alpha", self.alpha)?;
        if !self.beta.is_finite() {
            return Err(Error::config(
                "ukf.beta",
                format!("{} is not finite", self.beta),
            ));
        }
        if !self.kappa.is_finite() || self.kappa <= -2.0 {
            return Err(Error::config(
                "ukf.kappa",
                format!("{}: n + κ must be positive (n = 2)", self.kappa),
            ));
        }
        check_sigma("ukf.q_theta", self.q_theta)?;
        check_sigma("ukf.q_w", self.q_w)?;
        check_positive("ukf.p0_theta", self.p0_theta)?;
        check_positive("ukf.p0_w", self.p0_w)?;
        check_sigma("ukf.gate", self.gate)?;
        check_sigma("ukf.jump_var", self.jump_var)?;
        let p = self.params(&SensorNoise {
            w: 1.0,
            v: 0.0,
            i: 0.0,
        });
        if p.wc0 < 0.0 || p.wi <= 0.0 {
            return Err(Error::config(
                "ukf",
                format!(
                    "α = {}, β = {}, κ = {} give a negative covariance weight ({}, {})",
                    self.alpha, self.beta, self.kappa, p.wc0, p.wi
                ),
            ));
        }
        Ok(())
    }

    pub fn params(&self, noise: &SensorNoise) -> UkfParams {
        let n = 2.0f32;
        let lambda = self.alpha * self.alpha * (n + self.kappa) - n;
        let wm0 = lambda / (n + lambda);
        UkfParams {
            c: (n + lambda).sqrt(),
            wm0,
            wc0: wm0 + 1.0 - self.alpha * self.alpha + self.beta,
            wi: 1.0 / (2.0 * (n + lambda)),
            r_w: SensorNoise::floored(noise.w, 0.01).powi(2),
            r_i: SensorNoise::floored(noise.i, 0.01).powi(2),
            q_w2: self.q_w * self.q_w,
            q_t2: self.q_theta * self.q_theta,
            gate2: self.gate * self.gate,
            jump_var: if self.gate > 0.0 { self.jump_var } else { 0.0 },
            use_current: self.use_current,
        }
    }

    /// The prior of one lane: (m_ω, m_θ, P_ωω, P_ωθ, P_θθ).
    pub fn prior(&self, w0: f32) -> [f32; 5] {
        [
            w0,
            0.0,
            self.p0_w * self.p0_w,
            0.0,
            self.p0_theta * self.p0_theta,
        ]
    }
}

/// Two sigma-point sets (ω, θ) of a mean and covariance (the lower Cholesky factor).
fn sigma_points(m: [f32; 2], pww: f32, pwt: f32, ptt: f32, c: f32) -> [[f32; 2]; 5] {
    let l11 = pww.max(1e-12).sqrt();
    let l21 = pwt / l11;
    let l22 = (ptt - l21 * l21).max(1e-12).sqrt();
    [
        m,
        [m[0] + c * l11, m[1] + c * l21],
        [m[0], m[1] + c * l22],
        [m[0] - c * l11, m[1] - c * l21],
        [m[0], m[1] - c * l22],
    ]
}

/// One measurement row for one lane: `st` = (m_ω, m_θ, P_ωω, P_ωθ, P_θθ); `z_w` the
/// measured speed, `v` the measured voltage, `z_i` the measured current. A non-finite measurement leaves the lane as it was.
pub fn ukf_row(st: &mut [f32; 5], z_w: f32, v: f32, z_i: f32, p: &UkfParams, mm: &MotorModel) {
    if !(z_w.is_finite() && v.is_finite() && z_i.is_finite()) {
        return;
    }
    let [mw, mt, pww, pwt, ptt] = *st;
    // Predict: ω through the motor model, θ unchanged (its walk is added to P).
    let s = sigma_points([mw, mt], pww, pwt, ptt, p.c);
    let mut wf = [0.0f32; 5];
    for k in 0..5 {
        wf[k] = mm.predict_w(s[k][0], s[k][1].clamp(THETA_MIN, THETA_MAX), v);
    }
    let mean_w = p.wm0 * wf[0] + p.wi * (wf[1] + wf[2] + wf[3] + wf[4]);
    let mut qww = p.wc0 * (wf[0] - mean_w) * (wf[0] - mean_w);
    let mut qwt = 0.0;
    for k in 1..5 {
        let dw = wf[k] - mean_w;
        qww += p.wi * dw * dw;
        qwt += p.wi * dw * (s[k][1] - mt);
    }
    let (pww, pwt, ptt) = (qww + p.q_w2, qwt, ptt + p.q_t2);
    // Update on redrawn sigma points, with z = (ω, i) (i masked out when unused).
    let s = sigma_points([mean_w, mt], pww, pwt, ptt, p.c);
    let mut zi = [0.0f32; 5];
    if p.use_current {
        for k in 0..5 {
            zi[k] = mm.current(s[k][0], s[k][1].clamp(THETA_MIN, THETA_MAX), v);
        }
    }
    let zhat_i = p.wm0 * zi[0] + p.wi * (zi[1] + zi[2] + zi[3] + zi[4]);
    let weight = |k: usize| if k == 0 { p.wc0 } else { p.wi };
    // s_ωi = Σ W (ω − m_ω)(i − î) is both Pzz's and Pxz's cross term; c_θi is Pxz's.
    let (mut s_wi, mut s_ii, mut c_ti) = (0.0f32, 0.0f32, 0.0f32);
    if p.use_current {
        for k in 0..5 {
            let di = zi[k] - zhat_i;
            let w = weight(k);
            s_wi += w * (s[k][0] - mean_w) * di;
            s_ii += w * di * di;
            c_ti += w * (s[k][1] - mt) * di;
        }
    }
    // Pzz = [[P_ωω + r_ω, s_ωi], [s_ωi, s_ii + r_i]] (the i row is [0, 1] when unused);
    // Pxz = [[P_ωω, s_ωi], [P_ωθ, c_θi]].
    let (a, b, d) = (
        pww + p.r_w,
        s_wi,
        if p.use_current { s_ii + p.r_i } else { 1.0 },
    );
    let det = a * d - b * b;
    let (ia, ib, id) = (d / det, -b / det, a / det);
    let nu_w = z_w - mean_w;
    let nu_i = if p.use_current { z_i - zhat_i } else { 0.0 };
    // K = Pxz · Pzz⁻¹.
    let k_ww = pww * ia + s_wi * ib;
    let k_wi = pww * ib + s_wi * id;
    let k_tw = pwt * ia + c_ti * ib;
    let k_ti = pwt * ib + c_ti * id;
    // The gate looks at the speed innovation alone (linear in the state, so its variance
    // is exact); the current's, nonlinear in θ, would feed back through the inflation.
    let nis = nu_w * nu_w / a;
    // P − K·Pzz·Kᵀ = P − K·Pxzᵀ.
    let new_ww = pww - (k_ww * pww + k_wi * s_wi);
    let new_wt = pwt - (k_ww * pwt + k_wi * c_ti);
    let mut new_tt = ptt - (k_tw * pwt + k_ti * c_ti);
    if nis > p.gate2 {
        new_tt += p.jump_var;
    }
    // Trust region: θ moves at most as far as its outer sigma points per row, where the
    // unscented regression of a strongly nonlinear current (i ∝ e^−θ) is still valid.
    let reach = p.c * ptt.sqrt();
    let dt = (k_tw * nu_w + k_ti * nu_i).clamp(-reach, reach);
    let new_ww = new_ww.max(1e-6);
    let new_tt = new_tt.max(1e-12);
    let lim = 0.999 * (new_ww * new_tt).sqrt();
    *st = [
        mean_w + k_ww * nu_w + k_wi * nu_i,
        (mt + dt).clamp(THETA_MIN, THETA_MAX),
        new_ww,
        new_wt.clamp(-lim, lim),
        new_tt,
    ];
}

/// Where the lanes' state is kept.
enum Store {
    /// On the host, `[env][half][field][lane]`.
    Host(Vec<f32>),
    /// In a kernel of its own on the batch's device, run after each dispatch.
    Device(Box<FilterKernel>),
    /// Inside the batch's step kernel ([`Ukf::fused_filter`]): the batch holds the state.
    Fused(FusedLanes),
}

/// The UKF over a batch of octorotor envs.
pub struct Ukf {
    model: MotorModel,
    cfg: UkfConfig,
    params: UkfParams,
    n: usize,
    w0: f32,
    store: Store,
}

impl Ukf {
    /// A filter for every env of `env` (an octorotor batch of `config`), on the batch's
    /// device when it has one; every lane starts at the prior.
    pub fn new(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: UkfConfig,
        noise: SensorNoise,
    ) -> Result<Self> {
        Self::build(env, config, cfg, noise, false)
    }

    /// The Rust twin on the host whatever the batch's backend (it then reads the
    /// measurements back each update): the parity reference of the kernel.
    pub fn on_host(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: UkfConfig,
        noise: SensorNoise,
    ) -> Result<Self> {
        Self::build(env, config, cfg, noise, true)
    }

    fn build(
        env: &mut dyn VecEnv,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: UkfConfig,
        noise: SensorNoise,
        host: bool,
    ) -> Result<Self> {
        cfg.validate()?;
        noise.validate()?;
        check_octorotor(env)?;
        let model = MotorModel::new(config, noise.v)?;
        let params = cfg.params(&noise);
        let n = env.num_envs();
        let w0 = model.gpu.hover_speed(model.gpu.mass);
        let io = if host { None } else { env.device_io() };
        let want = kernels::fused_ukf(&model, params, cfg.prior(w0));
        let fused = match &io {
            Some(io) => FusedLanes::attach(&**io, &want, "Ukf::fused_filter")?,
            None => None,
        };
        let store = match (fused, io) {
            (Some(lanes), _) => Store::Fused(lanes),
            (None, Some(io)) => Store::Device(Box::new(FilterKernel::new(
                io,
                Kind::Ukf {
                    params,
                    prior: cfg.prior(w0),
                },
                &model,
                0,
                0,
            )?)),
            (None, None) => {
                let mut v = vec![0.0; n * 2 * UKF_FIELDS * 4];
                let prior = cfg.prior(w0);
                for e in 0..n {
                    for r in 0..N_ROTORS {
                        for (f, x) in prior.iter().enumerate() {
                            v[lane_index(e, r, f, UKF_FIELDS)] = *x;
                        }
                    }
                }
                Store::Host(v)
            }
        };
        Ok(Self {
            model,
            cfg,
            params,
            n,
            w0,
            store,
        })
    }

    /// The filter to build an octorotor batch of `config` with
    /// ([`RunnerOptions::filter`](crate::engine::RunnerOptions::filter), a wgpu batch) so that
    /// the UKF of these settings runs inside its step kernel: every measurement row is
    /// filtered as it is taken, nothing is recorded or read back, and [`Ukf::new`] on that
    /// batch reads the estimates the kernel leaves. Its envs' filters start from the prior
    /// at every env reset (a new episode).
    pub fn fused_filter(
        config: &crate::envs::octorotor::OctoConfig,
        cfg: &UkfConfig,
        noise: SensorNoise,
    ) -> Result<FusedFilter> {
        cfg.validate()?;
        noise.validate()?;
        let model = MotorModel::new(config, noise.v)?;
        let w0 = model.gpu.hover_speed(model.gpu.mass);
        Ok(kernels::fused_ukf(
            &model,
            cfg.params(&noise),
            cfg.prior(w0),
        ))
    }

    /// [`Self::fused_filter`] where `backend` runs batches on a wgpu device (which compiles
    /// it into the step kernel), `None` on the CPU (where the twin runs on recorded rows).
    pub fn fused_filter_for(
        backend: &crate::engine::Backend,
        config: &crate::envs::octorotor::OctoConfig,
        cfg: &UkfConfig,
        noise: SensorNoise,
    ) -> Result<Option<FusedFilter>> {
        on_wgpu(backend, || Self::fused_filter(config, cfg, noise))
    }

    /// Whether this filter runs inside the batch's step kernel.
    pub fn is_fused(&self) -> bool {
        matches!(self.store, Store::Fused(_))
    }

    /// The lanes' raw state `[env][half][field][lane]` (for parity tests).
    pub fn raw_state(&mut self, env: &mut dyn VecEnv) -> Result<Vec<f32>> {
        match &mut self.store {
            Store::Host(v) => Ok(v.clone()),
            Store::Device(k) => k.read_state(),
            Store::Fused(lanes) => lanes.state(env),
        }
    }
}

impl Estimator for Ukf {
    fn method(&self) -> Method {
        Method::Ukf
    }

    fn names(&self) -> Vec<String> {
        resistance_names()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.n)?;
        let prior = self.cfg.prior(self.w0);
        match &mut self.store {
            Store::Host(v) => {
                for &e in envs {
                    for r in 0..N_ROTORS {
                        for (f, x) in prior.iter().enumerate() {
                            v[lane_index(e, r, f, UKF_FIELDS)] = *x;
                        }
                    }
                }
                Ok(())
            }
            Store::Device(k) => k.reset(envs),
            Store::Fused(lanes) => {
                lanes.reset(envs);
                Ok(())
            }
        }
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        match &mut self.store {
            Store::Host(v) => {
                let meas = env.measurements()?;
                let (p, mm) = (&self.params, &self.model);
                host_rows(&meas, self.n, rows, |_, e, r, zw, volt, zi| {
                    let mut st = [0.0; 5];
                    for (f, x) in st.iter_mut().enumerate() {
                        *x = v[lane_index(e, r, f, UKF_FIELDS)];
                    }
                    ukf_row(&mut st, zw, volt, zi, p, mm);
                    for (f, x) in st.iter().enumerate() {
                        v[lane_index(e, r, f, UKF_FIELDS)] = *x;
                    }
                })
            }
            Store::Device(k) => k.update(rows),
            // The step kernel filtered every row of the dispatch.
            Store::Fused(lanes) => {
                lanes.updated();
                Ok(())
            }
        }
    }

    fn estimate(&mut self, env: &mut dyn VecEnv) -> Result<Estimate> {
        // The kernel writes the estimates beside its state; on the host they follow from it.
        let est = match &mut self.store {
            Store::Device(k) => k.read_estimates()?,
            Store::Fused(lanes) => lanes.estimates(env)?,
            Store::Host(v) => {
                let mut est = vec![0.0; self.n * 2 * 3 * 4];
                for e in 0..self.n {
                    for r in 0..N_ROTORS {
                        let k = v[lane_index(e, r, 1, UKF_FIELDS)].exp();
                        let ptt = v[lane_index(e, r, 4, UKF_FIELDS)];
                        est[lane_index(e, r, 0, 3)] = k;
                        est[lane_index(e, r, 1, 3)] = k * ptt.max(0.0).sqrt();
                    }
                }
                est
            }
        };
        Ok(lane_estimate(self.n, &est))
    }
}
