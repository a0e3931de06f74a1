//! The octorotor's motor model as the filters see it: per rotor the state (ω, θ) with
//! θ = ln(R/R0), the recorded applied voltage as a known input and the rotor speed (and
//! optionally the current) as the measurement. Rotors are independent (the motor ODE does
//! not depend on the body), so a filter per env is eight independent two-state filters.
//!
//! Process model over one control period, from the env's own motor ODE
//! `Izzm·ω̇ = (km/R)·(v − ke·ω) − d·ω²` with its backward-Euler step:
//! - the voltage the speed controller applied is clipped at 0 or V_max (saturated): it was
//!   that all period, so the env's backward-Euler sub-steps with the voltage held are exact;
//! - otherwise the speed loop is unsaturated and settles far faster than the period
//!   (≈ 0.22 ms against 10 ms), so the period ends near the equilibrium of the measured
//!   voltage, `d·ω² + (km/R)·ke·ω = (km/R)·v` — the same root with no inertia term. Exact
//!   while the command holds; in the period of a command jump Δ the two 5 ms backward-Euler
//!   steps leave a residual that the low open-loop sensitivity (τ ≈ 32 ms with v held) turns
//!   into ≈ 0.26·Δ of speed error at R0 (0.8 rad/s for a 3 rad/s jump, tested). The
//!   filters' ω process noise `q_w` covers it: in the step flight the commands move by
//!   well under 1 rad/s per period after the first second.
//!
//! The speed controller knows only R0, which is why (ω, v) reveals R: at equilibrium
//! `R = km·(v − ke·ω)/(d·ω²)`.

use serde::{Deserialize, Serialize};

use crate::engine::VecEnv;
use crate::envs::octorotor::model::{GpuConfig, N_ROTORS};
use crate::envs::octorotor::OctoConfig;
use crate::error::{Error, Result};
use crate::gpu::wgsl::{f32_lit, u32_lit};
use crate::sysid::check_sigma;

/// Lowest and highest θ = ln(R/R0) the filters allow: the `r1..r8` range 0.05–100 × R0.
pub const THETA_MIN: f32 = -2.995_732_3;
pub const THETA_MAX: f32 = 4.605_17;

/// The octorotor constants the filters need (from the env's packed config).
#[derive(Clone, Copy, Debug)]
pub struct MotorModel {
    pub gpu: GpuConfig,
    /// Backward-Euler motor steps per control period.
    pub n_sub: u32,
    /// A measured voltage within this of 0 or V_max counts as saturated, V.
    pub sat_band: f32,
}

impl MotorModel {
    /// The model of `config`'s motors; `sigma_v` is the voltage sensor's noise (V), which
    /// widens the saturation test.
    pub fn new(config: &OctoConfig, sigma_v: f32) -> Result<Self> {
        let gpu = config.to_gpu();
        Ok(Self {
            gpu,
            n_sub: gpu.substeps * gpu.motor_substeps,
            sat_band: (3.0 * sigma_v).max(1e-4 * gpu.v_max),
        })
    }

    /// Winding resistance for θ, Ω.
    pub fn resistance(&self, theta: f32) -> f32 {
        self.gpu.r0 * theta.exp()
    }

    /// ω at the end of a control period that began at `w` with the measured voltage `v`,
    /// for θ = ln(R/R0).
    pub fn predict_w(&self, w: f32, theta: f32, v: f32) -> f32 {
        self.predict_w_e(w, theta.exp(), v)
    }

    /// [`Self::predict_w`] for R/R0 = `e_theta` given.
    pub fn predict_w_e(&self, w: f32, e_theta: f32, v: f32) -> f32 {
        let c = &self.gpu;
        let v = v.clamp(0.0, c.v_max);
        let g = c.km / (c.r0 * e_theta);
        let a = c.izzm / c.h_motor;
        let saturated = v >= c.v_max - self.sat_band || v <= self.sat_band;
        if saturated {
            let mut held = w.max(0.0);
            for _ in 0..self.n_sub {
                held = c.motor_root(a + g * c.ke, a * held + g * v);
            }
            held
        } else {
            c.motor_root(g * c.ke, g * v)
        }
    }

    /// The motor current at speed `w` and voltage `v`, A.
    pub fn current(&self, w: f32, theta: f32, v: f32) -> f32 {
        let c = &self.gpu;
        (v.clamp(0.0, c.v_max) - c.ke * w) / (c.r0 * theta.exp())
    }

    /// WGSL constants of the separate identification kernels: the env's `EnvConfig` and
    /// [`Self::filter_consts`].
    pub fn wgsl_consts(&self) -> String {
        format!("{}\n{}", self.gpu.wgsl_const(), self.filter_consts())
    }

    /// The model's own WGSL constants (what a filter fused into the env's kernel, which has
    /// the `EnvConfig` already, adds): N_SUB, SAT_BAND and θ's range.
    pub fn filter_consts(&self) -> String {
        format!(
            "const N_SUB: u32 = {};\nconst SAT_BAND: f32 = {};\nconst THETA_MIN: f32 = {};\nconst THETA_MAX: f32 = {};\n",
            u32_lit(self.n_sub),
            f32_lit(self.sat_band),
            f32_lit(THETA_MIN),
            f32_lit(THETA_MAX),
        )
    }
}

/// Sensor noise the filters assume, per signal kind (the runner's `measure_sigma`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// Rotor speed, rad/s.
    pub w: f32,
    /// Applied voltage, V.
    pub v: f32,
    /// Current, A.
    pub i: f32,
}

impl SensorNoise {
    /// The σ the filters use for a signal: the sensor's, floored so a noiseless sensor
    /// does not make the update singular.
    pub fn floored(s: f32, floor: f32) -> f32 {
        s.max(floor)
    }

    pub fn validate(&self) -> Result<()> {
        check_sigma("sensor sigma of w", self.w)?;
        check_sigma("sensor sigma of v", self.v)?;
        check_sigma("sensor sigma of i", self.i)
    }

    /// The runner's `measure_sigma` for the octorotor's 24 signals.
    pub fn measure_sigma(&self) -> Vec<f32> {
        let mut s = vec![self.w; 8];
        s.extend([self.v; 8]);
        s.extend([self.i; 8]);
        s
    }
}

/// Refuses a batch that is not an octorotor batch recording its measurements.
pub(crate) fn check_octorotor(env: &mut dyn VecEnv) -> Result<()> {
    let spec = env.spec();
    if spec.name != "octorotor" {
        return Err(Error::config(
            "env",
            format!(
                "the motor filters identify octorotor envs, not {}",
                spec.name
            ),
        ));
    }
    Ok(())
}

/// Runs `row` over every lane of `rows` measurement rows `[S, N, 24]` on the host.
pub(crate) fn host_rows(
    meas: &[f32],
    n: usize,
    rows: usize,
    mut row: impl FnMut(usize, usize, usize, f32, f32, f32),
) -> Result<()> {
    let m = 3 * N_ROTORS;
    if meas.len() < rows * n * m {
        return Err(Error::config(
            "measurements",
            format!(
                "{rows} rows of {n} envs need the batch to record at least {rows} steps (measure_steps); it holds {}",
                meas.len() / (n * m).max(1)
            ),
        ));
    }
    for t in 0..rows {
        for e in 0..n {
            let base = (t * n + e) * m;
            for r in 0..N_ROTORS {
                row(
                    t,
                    e,
                    r,
                    meas[base + r],
                    meas[base + 8 + r],
                    meas[base + 16 + r],
                );
            }
        }
    }
    Ok(())
}

pub(crate) fn resistance_names() -> Vec<String> {
    (1..=N_ROTORS).map(|i| format!("r{i}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::octorotor::model::State;
    use crate::envs::octorotor::{OctoConfig, Octorotor};

    /// The process model reproduces the env's motors for the true R, both unsaturated
    /// (hover at 1× and 3×) and saturated (8×, whose speed falls slowly).
    #[test]
    fn predict_matches_the_env_motor() {
        for mult in [1.0f32, 3.0, 8.0] {
            let model = Octorotor::new(OctoConfig::default()).unwrap();
            let mm = MotorModel::new(&model.config, 0.0).unwrap();
            let c = &model.gpu;
            let g = c.km / (mult * c.r0);
            let w_ref = c.hover_speed(c.mass) + 3.0;
            let mut s = State {
                rotor: [c.hover_speed(c.mass); 8],
                ..State::default()
            };
            let theta = mult.ln();
            for step in 0..50 {
                let before = s.rotor[0];
                let mut w = before;
                for _ in 0..mm.n_sub {
                    w = c.motor_step(w, w_ref, g);
                }
                s.rotor[0] = w;
                let v = c.motor_voltage(w, w_ref);
                let pred = mm.predict_w(before, theta, v);
                // Unsaturated: the period of the command jump leaves the loop's residual
                // (≈ 0.26 of the jump at R0, ≈ 2.8 rad/s from hover at 3 ×), later periods end
                // at the equilibrium; saturated: the very same steps.
                let tol = match (mult < 6.0, step) {
                    (true, 0) => 3.5,
                    (true, _) => 0.05,
                    (false, _) => 1e-3,
                };
                assert!(
                    (pred - w).abs() < tol,
                    "{mult}× step {step}: predicted {pred}, env {w} (v = {v})"
                );
                if mult > 6.0 {
                    assert!(v >= c.v_max - 1e-4, "8× at hover saturates");
                }
            }
        }
    }

    /// At equilibrium the measured pair gives R algebraically, and the current is i = (v − ke ω)/R.
    #[test]
    fn equilibrium_gives_resistance() {
        let cfg = OctoConfig::default();
        let mm = MotorModel::new(&cfg, 0.0).unwrap();
        let c = &mm.gpu;
        let theta = 3.0f32.ln();
        let v = 8.0;
        let w = mm.predict_w(500.0, theta, v);
        let r = c.km * (v - c.ke * w) / (c.d * w * w);
        assert!((r - 3.0 * c.r0).abs() < 1e-3 * r, "R {r}");
        let i = mm.current(w, theta, v);
        assert!((i - (v - c.ke * w) / (3.0 * c.r0)).abs() < 1e-4);
    }
}
