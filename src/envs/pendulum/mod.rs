//! The pendulum env: Gymnasium's `Pendulum-v1`, step for step, as the known-answer task for
//! the learner. The CPU twin of `shaders/envs/pendulum/pendulum.wgsl` (`TWINS`).
//!
//! | obs index | meaning | range | unit |
//! |---|---|---|---|
//! | 0 | cos θ | [−1, 1] | |
//! | 1 | sin θ | [−1, 1] | |
//! | 2 | θ̇ | [−8, 8] | rad/s |
//!
//! | action index | meaning | range | unit |
//! |---|---|---|---|
//! | 0 | torque u (clipped) | [−2, 2] | N·m |
//!
//! Dynamics (dt = 0.05 s, semi-implicit Euler): θ̇' = clip(θ̇ + (3g/(2l)·sin θ + 3/(m l²)·u)·dt,
//! ±8), θ' = θ + θ̇'·dt; θ = 0 is upright. Reward −(norm(θ)² + 0.1·θ̇² + 0.001·u²) with
//! norm(θ) ∈ [−π, π), computed on the state before the step. Start: θ ~ U(−π, π),
//! θ̇ ~ U(−1, 1). Never terminated; truncated after 200 steps. Autoreset is same-step. The
//! episode's summary value (`aux`) is |norm(θ)| at its end: how far from upright it finished.
//! System parameters `g`, `mass`, `length` default to Gymnasium's 10, 1, 1 and may be
//! randomised like any other.

use bytemuck::{Pod, Zeroable};

use crate::engine::rng::{streams, RngKey};
use crate::envs::Env;
use crate::engine::spec::{EnvModel, EnvSpec, Field, StepOutcome, TraceSink, MAX_ACTION};
use crate::error::{Error, Result};
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::gpu::wgsl::{const_struct, Lit};
use crate::randomize::{deserialize_over, ParamSet, ParamSpec, MAX_PARAMS};
use serde::{Deserialize, Serialize};

/// The env's WGSL.
pub const WGSL: [Wgsl; 1] = [wgsl!("envs/pendulum/pendulum.wgsl")];

pub(crate) const TWINS: Twins = twins!(WGSL[0];
    "angle_normalize" => angle_normalize,
    "env_make_params" => <Pendulum as EnvModel>::make_params,
    "env_reset" => <Pendulum as EnvModel>::reset,
    "env_step" => <Pendulum as EnvModel>::step,
    "env_observe" => <Pendulum as EnvModel>::observe,
);

/// The layouts of [`State`] and [`Params`] against the shader's.
pub(crate) fn layouts() -> Vec<Layout> {
    vec![
        layout!(WGSL[0], "State" = State { th, thdot, step, _pad => "_pad0" }),
        layout!(WGSL[0], "Params" = Params { grav, torque, _pad => ["_pad0", "_pad1"] }),
    ]
}
/// Trace columns: t, θ, θ̇, u.
pub const TRACE_DIM: usize = 4;

/// Everything about a pendulum batch except its size; defaults are Pendulum-v1's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PendulumConfig {
    /// Integration step, s (0.05).
    pub dt: f32,
    /// Speed clip, rad/s (8).
    pub max_speed: f32,
    /// Torque clip, N·m (2).
    pub max_torque: f32,
    /// Steps per episode before truncation (200, Gymnasium's TimeLimit).
    pub max_steps: u32,
    /// System parameters: `g`, `mass`, `length`.
    #[serde(deserialize_with = "deserialize_params")]
    pub params: ParamSet,
}

fn deserialize_params<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ParamSet, D::Error> {
    deserialize_over(d, &param_specs())
}

impl PendulumConfig {
    /// Every field of the shader's `EnvConfig`, by name.
    pub fn fields(&self) -> Vec<(&'static str, Lit)> {
        vec![
            ("dt", Lit::F(self.dt)),
            ("max_speed", Lit::F(self.max_speed)),
            ("max_torque", Lit::F(self.max_torque)),
            ("max_steps", Lit::U(self.max_steps)),
        ]
    }
}

/// The system parameters, in the order `env_make_params` reads them.
pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: "g",
            unit: "m/s²",
            doc: "gravity",
            min: 0.0,
            max: 100.0,
            default: 10.0,
        },
        ParamSpec {
            name: "mass",
            unit: "kg",
            doc: "point mass at the tip",
            min: 0.01,
            max: 100.0,
            default: 1.0,
        },
        ParamSpec {
            name: "length",
            unit: "m",
            doc: "rod length",
            min: 0.01,
            max: 100.0,
            default: 1.0,
        },
    ]
}

impl Default for PendulumConfig {
    fn default() -> Self {
        Self {
            dt: 0.05,
            max_speed: 8.0,
            max_torque: 2.0,
            max_steps: 200,
            params: ParamSet::defaults(&param_specs()),
        }
    }
}

/// Mirrors `State` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct State {
    /// Angle from upright, rad (not wrapped, as in Gymnasium).
    pub th: f32,
    pub thdot: f32,
    /// Steps taken in this episode.
    pub step: u32,
    pub _pad: u32,
}

/// Mirrors `Params` in the shader: the two coefficients of the angular acceleration.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Params {
    /// 3g / (2l), 1/s².
    pub grav: f32,
    /// 3 / (m l²), 1/(kg·m²).
    pub torque: f32,
    pub _pad: [f32; 2],
}

const _: () = assert!(size_of::<State>() == 16 && size_of::<Params>() == 16);

/// ((x + π) mod 2π) − π with a non-negative modulus, as NumPy's `%` gives.
pub fn angle_normalize(x: f32) -> f32 {
    let two_pi = 2.0 * std::f32::consts::PI;
    let y = x + std::f32::consts::PI;
    y - two_pi * (y / two_pi).floor() - std::f32::consts::PI
}

/// The pendulum env model.
#[derive(Clone, Debug, Default)]
pub struct Pendulum {
    pub config: PendulumConfig,
}

impl Pendulum {
    pub fn new(config: PendulumConfig) -> Result<Self> {
        let pos = |name: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    name,
                    format!("{v} must be a positive finite number"),
                ))
            }
        };
        pos("dt", config.dt)?;
        pos("max_speed", config.max_speed)?;
        pos("max_torque", config.max_torque)?;
        if config.max_steps == 0 {
            return Err(Error::config(
                "max_steps",
                "an episode needs at least one step",
            ));
        }
        Ok(Self { config })
    }
}

impl Env for Pendulum {
    type Config = PendulumConfig;

    fn from_config(config: PendulumConfig) -> Result<Self> {
        Self::new(config)
    }
    fn params(config: &PendulumConfig) -> &ParamSet {
        &config.params
    }
    fn params_mut(config: &mut PendulumConfig) -> &mut ParamSet {
        &mut config.params
    }
    fn held_steps(config: &PendulumConfig) -> u32 {
        config.max_steps
    }
    fn twin_set() -> Result<crate::gpu::twins::TwinSet> {
        Ok(crate::gpu::twins::TwinSet {
            tables: vec![&TWINS],
            layouts: layouts(),
            kernels: vec![crate::engine::twins::check_kernel(
                "pendulum",
                &Pendulum::default(),
                None,
            )?],
            ..Default::default()
        })
    }

    const PPO_PRESET: &'static str = include_str!("ppo.toml");
}

impl EnvModel for Pendulum {
    type State = State;
    type Params = Params;

    fn spec(&self) -> EnvSpec {
        let c = &self.config;
        EnvSpec {
            name: "pendulum",
            obs: vec![
                Field::new("cos_th", "", -1.0, 1.0, "cos θ (θ = 0 upright)"),
                Field::new("sin_th", "", -1.0, 1.0, "sin θ"),
                Field::new(
                    "thdot",
                    "rad/s",
                    -c.max_speed,
                    c.max_speed,
                    "angular velocity",
                ),
            ],
            action: vec![Field::new(
                "torque",
                "N·m",
                -c.max_torque,
                c.max_torque,
                "torque at the joint",
            )],
            action_default: vec![0.0],
            params: c.params.specs().to_vec(),
            trace: vec![
                Field::new("t", "s", 0.0, f32::INFINITY, "time"),
                Field::new(
                    "th",
                    "rad",
                    f32::NEG_INFINITY,
                    f32::INFINITY,
                    "angle (unwrapped)",
                ),
                Field::new(
                    "thdot",
                    "rad/s",
                    -c.max_speed,
                    c.max_speed,
                    "angular velocity",
                ),
                Field::new("u", "N·m", -c.max_torque, c.max_torque, "applied torque"),
            ],
            measure: vec![
                Field::new(
                    "th",
                    "rad",
                    f32::NEG_INFINITY,
                    f32::INFINITY,
                    "angle after the step",
                ),
                Field::new(
                    "thdot",
                    "rad/s",
                    -c.max_speed,
                    c.max_speed,
                    "angular velocity after the step",
                ),
            ],
            metric: "cost",
            aux: "final_abs_angle_rad",
        }
    }

    fn param_set(&self) -> &ParamSet {
        &self.config.params
    }

    fn wgsl(&self) -> &'static [Wgsl] {
        &WGSL
    }

    fn wgsl_consts(&self) -> String {
        const_struct("EnvConfig", "cfg", &self.config.fields())
    }

    fn make_params(&self, xi: &[f32; MAX_PARAMS], _key: &RngKey) -> Params {
        let (g, m, l) = (xi[0], xi[1], xi[2]);
        Params {
            grav: 3.0 * g / (2.0 * l),
            torque: 3.0 / (m * l * l),
            _pad: [0.0; 2],
        }
    }

    fn reset(&self, _p: &Params, key: &RngKey, desync: bool) -> State {
        let pi = std::f32::consts::PI;
        let mut s = State {
            th: -pi + 2.0 * pi * key.uniform(streams::RESET),
            thdot: -1.0 + 2.0 * key.uniform(streams::RESET + 1),
            ..State::default()
        };
        if desync {
            s.step = key.index(streams::RESET + 2, self.config.max_steps);
        }
        s
    }

    fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        let c = &self.config;
        let u = a[0];
        let an = angle_normalize(s.th);
        let cost = an * an + 0.1 * s.thdot * s.thdot + 0.001 * u * u;
        let newthdot = (s.thdot + (p.grav * s.th.sin() + p.torque * u) * c.dt)
            .clamp(-c.max_speed, c.max_speed);
        s.th += newthdot * c.dt;
        s.thdot = newthdot;
        s.step += 1;
        if trace.measuring() {
            trace.measure(&[s.th, s.thdot], key, s.step);
        }
        if trace.enabled() {
            trace.push(&[s.step as f32 * c.dt, s.th, s.thdot, u]);
        } else {
            trace.t += 1;
        }
        StepOutcome {
            aux: angle_normalize(s.th).abs(),
            reward: -cost,
            metric: cost,
            inner_steps: 1,
            terminated: false,
            truncated: s.step >= c.max_steps,
        }
    }

    fn observe(&self, _p: &Params, s: &State, obs: &mut [f32]) {
        obs[0] = s.th.cos();
        obs[1] = s.th.sin();
        obs[2] = s.thdot;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_normalize_matches_numpy_modulo() {
        let pi = std::f32::consts::PI;
        for (x, want) in [
            (0.0, 0.0),
            (pi / 2.0, pi / 2.0),
            (-pi / 2.0, -pi / 2.0),
            (3.0 * pi / 2.0, -pi / 2.0),
            (-7.0, -7.0 + 2.0 * pi),
            (10.0, 10.0 - 4.0 * pi),
        ] {
            assert!(
                (angle_normalize(x) - want).abs() < 1e-5,
                "{x} → {} want {want}",
                angle_normalize(x)
            );
        }
        assert!(
            (angle_normalize(pi) + pi).abs() < 1e-5,
            "π maps to −π as in NumPy"
        );
    }

    #[test]
    fn invalid_config_names_the_field() {
        let e = Pendulum::new(PendulumConfig {
            dt: -1.0,
            ..Default::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("dt"), "{e}");
        let e = Pendulum::new(PendulumConfig {
            max_steps: 0,
            ..Default::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("max_steps"), "{e}");
    }
}
