//! The octorotor env: an 8-rotor UAV with DC-motor models whose winding resistance rises
//! under a fault, flown by a cascade PD controller whose four position-loop gains are the
//! action. Model: `docs/envs/octorotor.md`.
//!
//! | obs index | meaning | unit |
//! |---|---|---|
//! | 0–7 | winding resistance Rᵢ of rotor i+1 as the oracle tells it: the R̂ the controller sees, which a `sysid` estimator (the noisy oracle among them) replaces | Ω |
//! | 8–10 | tracking error p_ref − p (only with `obs_error`) | m |
//!
//! | action index | meaning | range |
//! |---|---|---|
//! | 0, 1 | Kpx, Kdx (x position PD) | [0.1, 1] |
//! | 2, 3 | Kpy, Kdy (y position PD) | [0.1, 1] |
//!
//! Reward per 10 ms control step: (10 − e)/10 with e = ‖p − p_ref(t)‖ after the step; an
//! agent step sums it over its control steps. Terminated when e > 10 m; truncated at 20 s.
//! Start: hovering at rest at the origin, every rotor at the hover speed. Autoreset is
//! same-step. One agent step is the whole 20 s flight in [`Decision::Episode`] mode (the
//! study's form) or M control steps in [`Decision::Every`] mode.

mod batch;
pub mod fine;
pub mod model;
pub mod physics;

use glam::{DMat4, DVec4};
use serde::{Deserialize, Serialize};

use crate::engine::lanes::LANES;
use crate::engine::rng::RngKey;
use crate::envs::Env;
use crate::engine::spec::{EnvModel, EnvSpec, EpisodeEnd, Field, StepOutcome, TraceSink, MAX_ACTION};
use crate::error::{Error, Result};
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{twins, Twins};
use crate::randomize::{ParamSet, ParamSpec, MAX_PARAMS};
pub use model::{GpuConfig, Params, State, N_ROTORS, TRACE_DIM};

/// Nominal gains (Kpx, Kdx, Kpy, Kdy) of the study's position loop.
pub const NOMINAL_GAINS: [f32; 4] = [0.5, 0.1, 0.5, 0.1];
/// Nominal winding resistance R0, Ω.
pub const R0: f32 = 0.2371;

/// Airframe constants (SI); defaults from the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Airframe {
    /// Gravity, m/s² (9.81).
    pub g: f32,
    /// Mass, kg (2.0); the controller's value. The plant's comes from the `mass` parameter.
    pub mass: f32,
    /// Arm length l, m (1.0).
    pub arm: f32,
    /// Body inertia, kg·m² (0.0429, 0.0429, 0.0748).
    pub inertia: [f32; 3],
    /// Thrust coefficient b, N·s² (8.54858e-6).
    pub b: f32,
    /// Drag-torque coefficient d, N·m·s² (1.36787e-7).
    pub d: f32,
    /// Upper bound on commanded ω², rad²/s² (6e5).
    pub w2_max: f32,
}

impl Default for Airframe {
    fn default() -> Self {
        Self {
            g: 9.81,
            mass: 2.0,
            arm: 1.0,
            inertia: [0.0429, 0.0429, 0.0748],
            b: 8.54858e-6,
            d: 1.36787e-7,
            w2_max: 6.0e5,
        }
    }
}

/// Brushless DC motor and its speed loop; defaults from the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Motor {
    /// Nominal winding resistance R0, Ω (0.2371).
    pub r0: f32,
    /// Torque constant km (0.0107).
    pub km: f32,
    /// Back-EMF constant ke (0.0107).
    pub ke: f32,
    /// Rotor inertia, kg·m² (2e-5).
    pub izzm: f32,
    /// Speed-loop gain k_ω, V·s/rad (2).
    pub k_w: f32,
    /// Supply voltage, V (11.1).
    pub v_max: f32,
}

impl Default for Motor {
    fn default() -> Self {
        Self {
            r0: R0,
            km: 0.0107,
            ke: 0.0107,
            izzm: 2e-5,
            k_w: 2.0,
            v_max: 11.1,
        }
    }
}

/// Inner loops of the cascade controller; defaults from the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InnerLoops {
    /// Attitude P gain (100).
    pub kp_att: f32,
    /// Attitude D gain (20).
    pub kd_att: f32,
    /// Altitude P gain (144).
    pub kp_z: f32,
    /// Altitude D gain (24).
    pub kd_z: f32,
    /// Clip on the commanded roll and pitch, degrees (12).
    pub angle_clip_deg: f32,
}

impl Default for InnerLoops {
    fn default() -> Self {
        Self {
            kp_att: 100.0,
            kd_att: 20.0,
            kp_z: 144.0,
            kd_z: 24.0,
            angle_clip_deg: 12.0,
        }
    }
}

/// Control allocation from (T, τ) to rotor ω².
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Allocation {
    /// The study's paired-rotor exact inverse (default; it decides the faulted results).
    #[default]
    Paired,
    /// The least-squares (minimum-norm) pseudo-inverse of A.
    PseudoInverse,
}

/// How often the agent acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    /// One action (four gains) for the whole flight, simulated in one dispatch.
    Episode,
    /// A new action every M control steps.
    Every(u32),
}

/// The position reference the vehicle tracks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reference {
    /// A step to a fixed point, m (the study's (5, 5, 0)).
    Step([f32; 3]),
    /// Linear interpolation between (t s, x, y, z) waypoints (at most 16, times increasing),
    /// held at the ends.
    Waypoints(Vec<[f32; 4]>),
    /// A lemniscate of Gerono around `centre`: x = A·sin(2πt/T), y = A·sin·cos.
    Lemniscate {
        centre: [f32; 3],
        amplitude: f32,
        period: f32,
    },
}

/// Everything about an octorotor batch except its size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OctoConfig {
    pub airframe: Airframe,
    pub motor: Motor,
    pub inner: InnerLoops,
    /// Control period, s (0.01).
    pub dt: f32,
    /// Rigid-body (RK4) sub-steps per control period (2; see the accuracy table, docs/envs/octorotor.md §13).
    pub substeps: u32,
    /// Backward-Euler motor steps per rigid-body sub-step (1); the body sees their mean force.
    pub motor_substeps: u32,
    /// Episode length, s (20).
    pub episode_seconds: f32,
    pub decision: Decision,
    /// Append the tracking error to the observation.
    pub obs_error: bool,
    /// Termination distance, m (10).
    pub term_dist: f32,
    /// Band of the x settling time reported per episode (|x − x_ref| < band from then on), m (0.1).
    pub settle_band: f32,
    pub allocation: Allocation,
    pub reference: Reference,
    /// System parameters: `r1`..`r8`, `mass`.
    #[serde(deserialize_with = "deserialize_params")]
    pub params: ParamSet,
}

fn deserialize_params<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ParamSet, D::Error> {
    crate::randomize::deserialize_over(d, &param_specs())
}

/// The system parameters, in the order `env_make_params` reads them.
pub fn param_specs() -> Vec<ParamSpec> {
    const R_DOC: &str = "winding resistance multiplier k (R = k·R0); a fault raises it";
    let names = ["r1", "r2", "r3", "r4", "r5", "r6", "r7", "r8"];
    let mut v: Vec<ParamSpec> = names
        .iter()
        .map(|&name| ParamSpec {
            name,
            unit: "×R0",
            doc: R_DOC,
            min: 0.05,
            max: 100.0,
            default: 1.0,
        })
        .collect();
    v.push(ParamSpec {
        name: "mass",
        unit: "kg",
        doc: "plant mass (the controller keeps the nominal)",
        min: 0.1,
        max: 100.0,
        default: 2.0,
    });
    v
}

impl Default for OctoConfig {
    fn default() -> Self {
        Self {
            airframe: Airframe::default(),
            motor: Motor::default(),
            inner: InnerLoops::default(),
            dt: 0.01,
            substeps: 2,
            motor_substeps: 1,
            episode_seconds: 20.0,
            decision: Decision::Episode,
            obs_error: false,
            term_dist: 10.0,
            settle_band: 0.1,
            allocation: Allocation::Paired,
            reference: Reference::Step([5.0, 5.0, 0.0]),
            params: ParamSet::defaults(&param_specs()),
        }
    }
}

impl OctoConfig {
    /// Control steps per episode.
    pub fn max_steps(&self) -> u32 {
        (self.episode_seconds / self.dt).round() as u32
    }

    /// Sets a fault: motor `motor` (1-based, as in the study) at `mult` × R0.
    pub fn with_fault(mut self, motor: usize, mult: f32) -> Result<Self> {
        if !(1..=N_ROTORS).contains(&motor) {
            return Err(Error::config(
                "fault",
                format!("motor {motor} is not in 1..=8"),
            ));
        }
        self.params.set(
            &format!("r{motor}"),
            crate::randomize::Dist::Fixed { value: mult },
        )?;
        Ok(self)
    }

    fn validate(&self) -> Result<()> {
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
        let a = &self.airframe;
        for (n, v) in [
            ("g", a.g),
            ("mass", a.mass),
            ("arm", a.arm),
            ("b", a.b),
            ("d", a.d),
            ("w2_max", a.w2_max),
        ] {
            pos(&format!("airframe.{n}"), v)?;
        }
        for (i, v) in a.inertia.iter().enumerate() {
            pos(&format!("airframe.inertia[{i}]"), *v)?;
        }
        let m = &self.motor;
        for (n, v) in [
            ("r0", m.r0),
            ("km", m.km),
            ("ke", m.ke),
            ("izzm", m.izzm),
            ("k_w", m.k_w),
            ("v_max", m.v_max),
        ] {
            pos(&format!("motor.{n}"), v)?;
        }
        let g = &self.inner;
        for (n, v) in [
            ("kp_att", g.kp_att),
            ("kd_att", g.kd_att),
            ("kp_z", g.kp_z),
            ("kd_z", g.kd_z),
            ("angle_clip_deg", g.angle_clip_deg),
        ] {
            pos(&format!("inner.{n}"), v)?;
        }
        pos("dt", self.dt)?;
        pos("episode_seconds", self.episode_seconds)?;
        pos("term_dist", self.term_dist)?;
        pos("settle_band", self.settle_band)?;
        if self.substeps == 0 || self.substeps > 1000 {
            return Err(Error::config(
                "substeps",
                format!("{} is not in 1..=1000", self.substeps),
            ));
        }
        if self.motor_substeps == 0 || self.motor_substeps > 100 {
            return Err(Error::config(
                "motor_substeps",
                format!("{} is not in 1..=100", self.motor_substeps),
            ));
        }
        if self.max_steps() == 0 {
            return Err(Error::config(
                "episode_seconds",
                "shorter than one control period",
            ));
        }
        if let Decision::Every(0) = self.decision {
            return Err(Error::config("decision", "act every M ≥ 1 control steps"));
        }
        match &self.reference {
            Reference::Waypoints(w) => {
                if w.is_empty() || w.len() > 16 {
                    return Err(Error::config(
                        "reference",
                        format!("1..=16 waypoints, got {}", w.len()),
                    ));
                }
                if w.iter().flatten().any(|x| !x.is_finite())
                    || w.windows(2).any(|p| p[1][0] <= p[0][0])
                {
                    return Err(Error::config(
                        "reference",
                        "waypoint times must be finite and increasing",
                    ));
                }
            }
            Reference::Lemniscate {
                centre,
                amplitude,
                period,
            } => {
                pos("reference.period", *period)?;
                if !amplitude.is_finite() || centre.iter().any(|x| !x.is_finite()) {
                    return Err(Error::config(
                        "reference",
                        "lemniscate centre and amplitude must be finite",
                    ));
                }
            }
            Reference::Step(p) => {
                if p.iter().any(|x| !x.is_finite()) {
                    return Err(Error::config(
                        "reference",
                        format!("step target {p:?} is not finite"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The mixer matrix A (4×8): rows T, τx, τy, τz over rotors' ω².
    pub fn mixer(&self) -> [[f64; 8]; 4] {
        let (b, d, l) = (
            self.airframe.b as f64,
            self.airframe.d as f64,
            self.airframe.arm as f64,
        );
        let mut a = [[0.0; 8]; 4];
        for i in 0..N_ROTORS {
            a[0][i] = b;
            a[1][i] = b * l * model::ROLL_ARM[i] as f64;
            a[2][i] = b * l * model::PITCH_ARM[i] as f64;
            a[3][i] = d * model::YAW_SIGN[i] as f64;
        }
        a
    }

    /// The 8×4 allocation P with ω² = P·u (A·P = I for both options).
    pub fn allocation_matrix(&self) -> [[f64; 4]; 8] {
        let mut p = [[0.0; 4]; 8];
        match self.allocation {
            Allocation::Paired => {
                let (b, d, l) = (
                    self.airframe.b as f64,
                    self.airframe.d as f64,
                    self.airframe.arm as f64,
                );
                let s2 = std::f64::consts::SQRT_2;
                // A_F rows as in the spec; glam matrices are built from columns.
                let rows = [
                    [2.0 * b, 2.0 * b, 2.0 * b, 2.0 * b],
                    [b * l, 0.0, -b * l, 0.0],
                    [-b * l, -s2 * b * l, b * l, s2 * b * l],
                    [-2.0 * d, 2.0 * d, -2.0 * d, 2.0 * d],
                ];
                let af = DMat4::from_cols_array_2d(&rows).transpose();
                let inv = af.inverse();
                // Pairs (1,3), (2,4), (5,7), (6,8) share one command each.
                let pair_of = [0, 1, 0, 1, 2, 3, 2, 3];
                for (i, row) in p.iter_mut().enumerate() {
                    let r: DVec4 = inv.row(pair_of[i]);
                    *row = r.to_array();
                }
            }
            Allocation::PseudoInverse => {
                let a = self.mixer();
                // A⁺ = Aᵀ (A Aᵀ)⁻¹
                let mut aat = [[0.0; 4]; 4];
                for (r, row) in aat.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v = (0..8).map(|k| a[r][k] * a[c][k]).sum();
                    }
                }
                let inv = DMat4::from_cols_array_2d(&aat).transpose().inverse();
                for (i, row) in p.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v = (0..4).map(|r| a[r][i] * inv.row(r)[c]).sum();
                    }
                }
            }
        }
        p
    }

    /// Packs the configuration into the shader's uniform.
    pub fn to_gpu(&self) -> GpuConfig {
        let (a, m, g) = (&self.airframe, &self.motor, &self.inner);
        let max_steps = self.max_steps();
        let mut c = GpuConfig {
            g: a.g,
            mass: a.mass,
            arm: a.arm,
            b: a.b,
            d: a.d,
            w2_max: a.w2_max,
            ixx: a.inertia[0],
            iyy: a.inertia[1],
            izz: a.inertia[2],
            r0: m.r0,
            km: m.km,
            ke: m.ke,
            izzm: m.izzm,
            k_w: m.k_w,
            v_max: m.v_max,
            kp_att: g.kp_att,
            kd_att: g.kd_att,
            kp_z: g.kp_z,
            kd_z: g.kd_z,
            angle_clip: g.angle_clip_deg.to_radians(),
            dt: self.dt,
            h: self.dt / self.substeps as f32,
            term_dist: self.term_dist,
            lem_amp: 0.0,
            lem_period: 1.0,
            inv_k_w: 1.0 / m.k_w,
            inv_ixx: 1.0 / a.inertia[0],
            inv_iyy: 1.0 / a.inertia[1],
            inv_izz: 1.0 / a.inertia[2],
            settle_band: self.settle_band,
            h_motor: self.dt / (self.substeps * self.motor_substeps) as f32,
            motor_substeps: self.motor_substeps,
            _pad: [0; 2],
            substeps: self.substeps,
            max_steps,
            decision: match self.decision {
                Decision::Episode => max_steps,
                Decision::Every(m) => m,
            },
            obs_error: u32::from(self.obs_error),
            ref_kind: model::REF_STEP,
            n_waypoints: 0,
            goal: [0.0; 4],
            alloc_lo: [[0.0; 4]; 4],
            alloc_hi: [[0.0; 4]; 4],
            waypoints: [[0.0; 4]; 16],
        };
        let p = self.allocation_matrix();
        for col in 0..4 {
            for r in 0..4 {
                c.alloc_lo[col][r] = p[r][col] as f32;
                c.alloc_hi[col][r] = p[4 + r][col] as f32;
            }
        }
        match &self.reference {
            Reference::Step(p) => c.goal = [p[0], p[1], p[2], 0.0],
            Reference::Waypoints(w) => {
                c.ref_kind = model::REF_WAYPOINTS;
                c.n_waypoints = w.len() as u32;
                c.waypoints[..w.len()].copy_from_slice(w);
            }
            Reference::Lemniscate {
                centre,
                amplitude,
                period,
            } => {
                c.ref_kind = model::REF_LEMNISCATE;
                c.goal = [centre[0], centre[1], centre[2], 0.0];
                c.lem_amp = *amplitude;
                c.lem_period = *period;
            }
        }
        c
    }
}

/// The octorotor env model: a validated configuration and its packed uniform.
#[derive(Clone, Debug)]
pub struct Octorotor {
    pub config: OctoConfig,
    pub gpu: GpuConfig,
}

impl Octorotor {
    pub fn new(config: OctoConfig) -> Result<Self> {
        config.validate()?;
        let gpu = config.to_gpu();
        Ok(Self { config, gpu })
    }
}

/// The motor step.
pub const MOTOR: Wgsl = wgsl!("envs/octorotor/motor.wgsl");
/// The env: controller, motors, rigid body, reference, reward.
pub const OCTOROTOR: Wgsl = wgsl!("envs/octorotor/octorotor.wgsl");
/// The env's WGSL: the motor step (which the identification kernels share) and the env
/// itself.
pub const WGSL: [Wgsl; 2] = [MOTOR, OCTOROTOR];

pub(crate) const MOTOR_TWINS: Twins = twins!(MOTOR;
    "motor_root" => GpuConfig::motor_root::<f32>,
);

pub(crate) const OCTOROTOR_TWINS: Twins = twins!(OCTOROTOR;
    "reference_at" => GpuConfig::reference_at::<f32>,
    "euler_of" => model::euler_of::<f32>,
    "controller" => GpuConfig::controller_at::<f32>,
    "speed_law_v0" => GpuConfig::speed_law_v0::<f32>,
    "motor_plan" => GpuConfig::motor_plan::<f32>,
    "motor_step" => GpuConfig::motor_step_planned::<f32>,
    "quat_rate2" => within(GpuConfig::body_rk4::<f32>),
    "omega_rate" => within(GpuConfig::body_rk4::<f32>),
    "rk_stage" => within(GpuConfig::body_rk4::<f32>),
    "body_rk4" => GpuConfig::body_rk4::<f32>,
    // The sub-step loop of a control period, unrolled in the shader; its thrust and
    // torques are GpuConfig::forces.
    "substep" => within(GpuConfig::integrate::<f32>),
    "substeps2" => within(GpuConfig::integrate::<f32>),
    "substeps4" => within(GpuConfig::integrate::<f32>),
    "substeps8" => within(GpuConfig::integrate::<f32>),
    "substeps" => within(GpuConfig::integrate::<f32>),
    "control_step" => GpuConfig::control_step_to,
    "motor_voltage" => GpuConfig::motor_voltage,
    "write_measure" => GpuConfig::measure_row,
    "write_trace" => GpuConfig::trace_row,
    "env_make_params" => GpuConfig::make_params,
    "env_reset" => GpuConfig::reset,
    "env_step" => GpuConfig::step,
    "env_observe" => GpuConfig::observe,
);

impl Env for Octorotor {
    type Config = OctoConfig;

    fn from_config(config: OctoConfig) -> Result<Self> {
        Self::new(config)
    }
    fn params(config: &OctoConfig) -> &ParamSet {
        &config.params
    }
    fn params_mut(config: &mut OctoConfig) -> &mut ParamSet {
        &mut config.params
    }
    /// A flight is one agent step with `decision = "episode"`, else one per M control steps.
    fn held_steps(config: &OctoConfig) -> u32 {
        match config.decision {
            Decision::Episode => 1,
            Decision::Every(m) => config.max_steps().div_ceil(m.max(1)),
        }
    }
    /// A held action is one set of gains for the whole flight: one agent step.
    fn hold_actions(config: &mut OctoConfig) {
        config.decision = Decision::Episode;
    }
    /// Its control periods (an agent step may be a whole flight).
    fn env_steps(end: &EpisodeEnd) -> u64 {
        end.inner_steps as u64
    }

    const PPO_PRESET: &'static str = include_str!("ppo.toml");
    const SWEEP_METRICS: &'static [&'static str] = &[
        "tracking_error",
        "tracking_error_std",
        "return",
        "settling_time",
        "settled_fraction",
        "terminated_fraction",
    ];
    const OWN_METRICS: &'static [&'static str] = &[
        "tracking_error",
        "tracking_error_std",
        "settling_time",
        "settled_fraction",
    ];
}

impl EnvModel for Octorotor {
    type State = State;
    type Params = Params;

    fn spec(&self) -> EnvSpec {
        let mut obs: Vec<Field> = (1..=8)
            .map(|i| {
                Field::new(
                    format!("r_hat{i}"),
                    "Ω",
                    f32::NEG_INFINITY,
                    f32::INFINITY,
                    "estimated resistance",
                )
            })
            .collect();
        if self.config.obs_error {
            for ax in ["x", "y", "z"] {
                obs.push(Field::new(
                    format!("err_{ax}"),
                    "m",
                    -self.config.term_dist,
                    self.config.term_dist,
                    "p_ref − p",
                ));
            }
        }
        let gain = |n: &str, doc| Field::new(n, "", 0.1, 1.0, doc);
        let mut trace = vec![Field::new("t", "s", 0.0, f32::INFINITY, "time")];
        for n in ["x", "y", "z"] {
            trace.push(Field::new(
                n,
                "m",
                f32::NEG_INFINITY,
                f32::INFINITY,
                "position",
            ));
        }
        for n in ["phi", "theta", "psi"] {
            trace.push(Field::new(
                n,
                "rad",
                -std::f32::consts::PI,
                std::f32::consts::PI,
                "ZYX Euler angle",
            ));
        }
        for i in 1..=8 {
            trace.push(Field::new(
                format!("w{i}"),
                "rad/s",
                0.0,
                f32::INFINITY,
                "rotor speed",
            ));
        }
        let mut measure = Vec::with_capacity(model::MEASURE_DIM);
        for i in 1..=8 {
            measure.push(Field::new(
                format!("w{i}"),
                "rad/s",
                0.0,
                f32::INFINITY,
                "rotor speed at the end of the control step",
            ));
        }
        for i in 1..=8 {
            measure.push(Field::new(
                format!("v{i}"),
                "V",
                0.0,
                self.config.motor.v_max,
                "voltage the speed controller applied (last motor sub-step)",
            ));
        }
        for i in 1..=8 {
            measure.push(Field::new(
                format!("i{i}"),
                "A",
                f32::NEG_INFINITY,
                f32::INFINITY,
                "motor current (V − ke·ω)/R (last motor sub-step)",
            ));
        }
        EnvSpec {
            name: "octorotor",
            measure,
            obs,
            action: vec![
                gain("kpx", "x position P gain"),
                gain("kdx", "x velocity D gain"),
                gain("kpy", "y position P gain"),
                gain("kdy", "y velocity D gain"),
            ],
            action_default: NOMINAL_GAINS.to_vec(),
            params: self.config.params.specs().to_vec(),
            trace,
            metric: "tracking_error_m",
            aux: "x_settling_time_s",
        }
    }

    fn param_set(&self) -> &ParamSet {
        &self.config.params
    }

    fn wgsl(&self) -> &'static [Wgsl] {
        &WGSL
    }

    fn wgsl_consts(&self) -> String {
        self.gpu.wgsl_const()
    }

    fn make_params(&self, xi: &[f32; MAX_PARAMS], key: &RngKey) -> Params {
        self.gpu.make_params(xi, key)
    }

    fn reset(&self, p: &Params, key: &RngKey, desync: bool) -> State {
        self.gpu.reset(p, key, desync)
    }

    fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        self.gpu.step(p, s, a, key, trace)
    }

    fn observe(&self, p: &Params, s: &State, obs: &mut [f32]) {
        self.gpu.observe(p, s, obs)
    }

    fn step_lanes(
        &self,
        p: &[Params; LANES],
        s: &mut [State; LANES],
        a: &[[f32; MAX_ACTION]; LANES],
        _keys: &[RngKey; LANES],
    ) -> [StepOutcome; LANES] {
        // The key only seeds sensor noise, and lane-stepped envs are not measured.
        self.gpu.step_lanes(p, s, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_allocations_invert_the_mixer() {
        for alloc in [Allocation::Paired, Allocation::PseudoInverse] {
            let cfg = OctoConfig {
                allocation: alloc,
                ..OctoConfig::default()
            };
            let (a, p) = (cfg.mixer(), cfg.allocation_matrix());
            for r in 0..4 {
                for c in 0..4 {
                    let v: f64 = (0..8).map(|k| a[r][k] * p[k][c]).sum();
                    let expect = if r == c { 1.0 } else { 0.0 };
                    assert!((v - expect).abs() < 1e-6, "{alloc:?} (A·P)[{r}][{c}] = {v}");
                }
            }
        }
    }

    #[test]
    fn invalid_configs_name_the_field() {
        let e = Octorotor::new(OctoConfig {
            substeps: 0,
            ..OctoConfig::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("substeps"), "{e}");
        let mut c = OctoConfig::default();
        c.airframe.mass = f32::NAN;
        assert!(Octorotor::new(c)
            .unwrap_err()
            .to_string()
            .contains("airframe.mass"));
        let e = OctoConfig::default()
            .with_fault(9, 2.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("motor 9"), "{e}");
        let e = OctoConfig::default()
            .with_fault(3, -1.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("r3"), "{e}");
    }
}
