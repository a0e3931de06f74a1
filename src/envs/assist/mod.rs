//! The assist env: a simplified itch-scratching task (model: `docs/envs/assist.md`). A
//! 4-joint position-controlled robot arm must reach and rub an itch on a 3-joint human arm
//! that is PD-driven under gravity and impaired by weakness, a reduced range of motion and
//! tremor — the system parameters ξ = [strength, limit_scale, tremor1..3].
//!
//! # Bodies
//!
//! World frame: z up, metres. **Robot**: base yaw about z at `base` = (−0.6, 0, 0.8), then
//! shoulder, elbow and wrist pitch in the yawed vertical plane, links 0.35, 0.30, 0.10 m; the
//! tool tip (a sphere of radius 1 cm) is the end of the last link. Each step the action adds
//! 0.05 rad·clip(a, −1, 1) to each joint target (targets clamped to the joint limits); every
//! sub-step a joint moves at `clamp(20/s·(target − q), ±2 rad/s)`.
//!
//! **Human** (seated, right arm forward along +y): shoulder at (−0.2, −0.25, 0.95). Joint 0
//! is shoulder pitch θ1 (flexion: 0 hangs straight down, 90° points forward), joint 1 the
//! shoulder yaw ψ (about the vertical through the shoulder; it turns the arm's vertical
//! plane), joint 2 the elbow pitch θ3 (0 straight). Upper arm: capsule 0.279 m × r 0.043 m,
//! 2.0 kg at its midpoint; forearm: 0.257 m × r 0.033 m, 1.5 kg at its midpoint. Resting
//! pose (θ1, ψ, θ3) = (30°, 0°, 60°): upper arm 30° forward of vertical, forearm level.
//!
//! Human joint dynamics, per joint j, with massless limbs (the joints are dominated by
//! muscle and tissue damping, which keeps the 0.02 s sub-step stable and lets a tremor of a
//! few hertz be followed):
//!
//! `(b_j + s·Kd_j)·q̇_j = s·Kp_j·(q*_j − q_j) + (1 − s·c)·τ_gravity,j(q) + τ_contact,j(q)`
//!
//! s is the strength, c = 1 the fraction of the gravity load the muscles compensate at full
//! strength, q* the PD target (voluntary target + tremor). Kp = (30, 20, 10) N·m/rad,
//! Kd = (0.15, 0.1, 0.05), b = (0.3, 0.2, 0.1) N·m·s/rad: the time constant is 15 ms at
//! s = 1 and 45 ms at s = 0.25 (weakness lags). At s = 1 gravity is fully compensated (no
//! sag); at s = 0.25 the arm settles ≈ 17° (shoulder) and ≈ 24° (elbow) below its resting
//! pose; at s = 0.05 it nearly hangs. The step is backward Euler in the PD stiffness and in
//! the contact stiffness (diagonal plus one rank-one term per touching capsule, solved by the
//! Woodbury identity, so the 1000 N/m contact spring cannot destabilise the light arm),
//! explicit in gravity; joint angles are clamped to the (scaled) limits. Each 0.1 s step
//! evaluates the joints' sines and cosines once and rotates them through its sub-steps by
//! the angle changes (8th/9th-order series, error < 3e-7 for changes up to 1 rad; the
//! robot's series is cut to the terms its speed limit needs, 4th/5th order by default).
//! Joint limits (full range): θ1 ∈ [−40°, 150°], ψ ∈ [−45°, 90°], θ3 ∈ [0°, 145°].
//!
//! # Itch, contact, scratch
//!
//! The itch is drawn at reset on the robot-facing half of a limb's cylindrical surface
//! (outward normal with a non-positive component along the lateral axis, which points away
//! from the robot), between 15 % and 90 % of the limb's length, uniform in length and angle;
//! the limb is the upper arm with probability equal to its share of that area (0.59). It is
//! fixed in the limb frame. The sampler never proposes an itch the robot cannot reach: every
//! itch of the resting pose is within reach (tested by inverse kinematics). Contact: a
//! capsule penetrated by the tool sphere pushes back with F = k·depth, k = 1000 N/m (1 cm →
//! 10 N). A **scratch** counts at the end of a step when the tool's contact point on the
//! itch's limb lies within 0.025 m of the itch, has moved more than 0.01 m *relative to the
//! skin* (in the limb frame, so the arm's own tremor is not rubbing) since the last counted
//! scratch, and the force at the target is below 10 N.
//!
//! # Observation (18)
//!
//! | index | meaning | unit |
//! |---|---|---|
//! | 0–2 | tool tip − robot base | m |
//! | 3–5 | tool tip − itch | m |
//! | 6–8 | itch − robot base | m |
//! | 9–12 | robot joint angles (base yaw, shoulder, elbow, wrist) | rad |
//! | 13–15 | human joint angles (shoulder pitch, shoulder yaw, elbow) | rad |
//! | 16 | contact force within 0.025 m of the itch | N |
//! | 17 | contact force on the whole arm | N |
//!
//! # Action (4, or 7 in co-optimisation mode), each in [−1, 1], default 0
//!
//! | index | meaning |
//! |---|---|
//! | 0–3 | robot joint target change / 0.05 rad (base yaw, shoulder, elbow, wrist) |
//! | 4–6 | co-optimisation only: human target change / 0.05 rad (shoulder pitch, yaw, elbow) |
//!
//! With the scripted controller (`scripted: Some(..)`) the shader computes actions 0–3 itself
//! from the state; the given robot actions are ignored, the human ones still apply.
//!
//! # Reward per 0.1 s step (terms as in the study; all measured after the step)
//!
//! | term | weight |
//! |---|---|
//! | −‖p_itch − p_tool‖ (m) | 1.0 |
//! | −‖a‖ (all action entries in use) | 0.01 |
//! | +[scratch this step] | 5 |
//! | −‖v_tool‖ (m/s, mean over the step) | 0.25 |
//! | −max(0, F_target − 10 N) (N) | 0.05 |
//!
//! The per-step metric is the scratch count, so an episode's `metric_sum` is its number of
//! scratches (binary success at ≥ 25); the episode's summary value (`aux`) is the episode time
//! of its first scratch, s (its end time if there was none).
//!
//! # Episode
//!
//! 200 steps of 0.1 s, each 5 sub-steps of 0.02 s; truncated at the end, never terminated.
//! Start: robot at its home pose (0°, 100°, −120°, −70°), human at rest with targets at
//! rest, the itch drawn as above. Autoreset is same-step.
//!
//! # System parameters ξ
//!
//! | name | meaning | unit | study's sampling (preset) |
//! |---|---|---|---|
//! | strength | scales the human PD torque and gravity compensation | – | Normal(0.66, 0.2) clip [0.05, 1] (`weakness`) |
//! | limit_scale | scales every human joint range about the resting pose | – | Uniform(0.1, 0.75) (`limits`) |
//! | tremor1..3 | tremor amplitude on shoulder pitch, yaw, elbow: ±a added to the PD target, alternating each step | rad | Normal(0, 5°) clip ±20° (`tremor`) |
//!
//! `general` draws all three, `none` fixes s = 1, ℓ = 1, a = 0. Optional involuntary
//! motion: `action_noise_std` adds Normal(0, σ) to the human actions every step (in robot-only
//! mode to a zero action), streams `1000 + 3·step + joint`.

pub mod model;

use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::engine::rng::RngKey;
use crate::envs::Env;
use crate::engine::spec::{EnvModel, EnvSpec, Field, StepOutcome, TraceSink, MAX_ACTION};
use crate::error::{Error, Result};
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{twins, Twins};
use crate::randomize::{Dist, ParamSet, ParamSpec, MAX_PARAMS};
use model::series_for;
pub use model::{Consts, Params, State, OBS_DIM, TRACE_DIM};

/// The robot arm; defaults as in the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotArm {
    /// Base (yaw axis and shoulder pivot), world frame, m ((−0.6, 0, 0.8)).
    pub base: [f32; 3],
    /// Link lengths shoulder→elbow, elbow→wrist, wrist→tool tip, m (0.35, 0.30, 0.10).
    pub links: [f32; 3],
    /// Lower joint limits (base yaw, shoulder, elbow, wrist), degrees ((−170, −90, −160, −160)).
    pub lo_deg: [f32; 4],
    /// Upper joint limits, degrees ((170, 110, 160, 160)).
    pub hi_deg: [f32; 4],
    /// Starting joint angles, degrees ((0, 100, −120, −70)).
    pub home_deg: [f32; 4],
    /// Gain of the first-order tracking law, 1/s (20).
    pub track_gain: f32,
    /// Joint speed limit, rad/s (2).
    pub max_speed: f32,
    /// Joint target change per unit action, rad (0.05).
    pub action_scale: f32,
}

impl Default for RobotArm {
    fn default() -> Self {
        Self {
            base: [-0.6, 0.0, 0.8],
            links: [0.35, 0.30, 0.10],
            lo_deg: [-170.0, -90.0, -160.0, -160.0],
            hi_deg: [170.0, 110.0, 160.0, 160.0],
            home_deg: [0.0, 100.0, -120.0, -70.0],
            track_gain: 20.0,
            max_speed: 2.0,
            action_scale: 0.05,
        }
    }
}

/// The human arm; defaults as in the module docs (limb sizes: male dimensions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanArm {
    /// Shoulder joint, world frame, m ((−0.2, −0.25, 0.95)).
    pub shoulder: [f32; 3],
    /// Heading of the arm's forward direction at yaw 0, degrees from +y towards −x (0).
    pub facing_deg: f32,
    /// Upper-arm capsule length and radius, m (0.279, 0.043).
    pub upper: [f32; 2],
    /// Forearm capsule length and radius, m (0.257, 0.033).
    pub fore: [f32; 2],
    /// Upper-arm and forearm masses at their midpoints, kg (2.0, 1.5).
    pub masses: [f32; 2],
    /// Gravity, m/s² (9.81).
    pub gravity: f32,
    /// Resting pose (shoulder pitch, shoulder yaw, elbow), degrees ((30, 0, 60)).
    pub rest_deg: [f32; 3],
    /// Full-range lower joint limits, degrees ((−40, −45, 0)).
    pub lo_deg: [f32; 3],
    /// Full-range upper joint limits, degrees ((150, 90, 145)).
    pub hi_deg: [f32; 3],
    /// PD stiffness at strength 1, N·m/rad ((30, 20, 10)).
    pub kp: [f32; 3],
    /// PD damping at strength 1, N·m·s/rad ((0.15, 0.1, 0.05)).
    pub kd: [f32; 3],
    /// Passive joint damping (not scaled by strength), N·m·s/rad ((0.3, 0.2, 0.1)).
    pub damping: [f32; 3],
    /// Fraction of the gravity load the muscles compensate at strength 1 (1.0); at strength
    /// s they compensate s times that.
    pub gravity_comp: f32,
    /// Human target change per unit action (co-optimisation), rad (0.05).
    pub action_scale: f32,
}

impl Default for HumanArm {
    fn default() -> Self {
        Self {
            shoulder: [-0.2, -0.25, 0.95],
            facing_deg: 0.0,
            upper: [0.279, 0.043],
            fore: [0.257, 0.033],
            masses: [2.0, 1.5],
            gravity: 9.81,
            rest_deg: [30.0, 0.0, 60.0],
            lo_deg: [-40.0, -45.0, 0.0],
            hi_deg: [150.0, 90.0, 145.0],
            kp: [30.0, 20.0, 10.0],
            kd: [0.15, 0.1, 0.05],
            damping: [0.3, 0.2, 0.1],
            gravity_comp: 1.0,
            action_scale: 0.05,
        }
    }
}

/// Tool contact and the scratch rule; defaults from the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Contact {
    /// Radius of the tool-tip sphere, m (0.01).
    pub tool_radius: f32,
    /// Contact spring constant, N/m (1000: 1 cm depth ≈ 10 N).
    pub stiffness: f32,
    /// A scratch needs the contact point within this distance of the itch, m (0.025).
    pub scratch_radius: f32,
    /// ... moved more than this since the last scratch, m (0.01) ...
    pub scratch_move: f32,
    /// ... and the force at the target below this, N (10).
    pub scratch_force: f32,
}

impl Default for Contact {
    fn default() -> Self {
        Self {
            tool_radius: 0.01,
            stiffness: 1000.0,
            scratch_radius: 0.025,
            scratch_move: 0.01,
            scratch_force: 10.0,
        }
    }
}

/// Reward weights; defaults from the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardWeights {
    /// Per metre of tool-to-itch distance (1.0).
    pub distance: f32,
    /// Per unit of action norm (0.01).
    pub action: f32,
    /// Per scratch (5).
    pub scratch: f32,
    /// Per m/s of tool speed (0.25).
    pub velocity: f32,
    /// Per newton of target force above `force_limit` (0.05).
    pub force: f32,
    /// Force above which the penalty applies, N (10).
    pub force_limit: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            distance: 1.0,
            action: 0.01,
            scratch: 5.0,
            velocity: 0.25,
            force: 0.05,
            force_limit: 10.0,
        }
    }
}

/// The scripted baseline controller (inverse-kinematics reach, then rubbing), run inside the
/// shader when enabled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scripted {
    /// Hover point: this far out along the itch's outward normal, m (0.05).
    pub hover: f32,
    /// Pressing depth into the skin while rubbing, m (0.003 → 3 N).
    pub press: f32,
    /// Rubbing amplitude along the limb axis, m (0.008).
    pub rub_amp: f32,
    /// Steps per rubbing stroke (2).
    pub rub_period: u32,
    /// Descend once the tool is this close to the itch's normal line, m (0.02).
    pub capture: f32,
    /// Damping of the least-squares inverse kinematics, m (0.05).
    pub dls_lambda: f32,
}

impl Default for Scripted {
    fn default() -> Self {
        Self {
            hover: 0.05,
            press: 0.003,
            rub_amp: 0.008,
            rub_period: 2,
            capture: 0.02,
            dls_lambda: 0.05,
        }
    }
}

/// Who acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The policy drives the robot's 4 joints; the human holds its resting pose.
    #[default]
    RobotOnly,
    /// The policy also drives the human's 3 joint targets (7 actions).
    CoOptimisation,
}

/// The study's impairment conditions as named presets of the system parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Impairment {
    /// s = 1, ℓ = 1, no tremor.
    None,
    /// strength ~ Normal(0.66, 0.2) clipped to [0.05, 1].
    Weakness,
    /// limit_scale ~ Uniform(0.1, 0.75).
    Limits,
    /// tremor_j ~ Normal(0, 5°) per joint, clipped to ±20°.
    Tremor,
    /// All three at once.
    General,
}

impl Impairment {
    pub const ALL: [Impairment; 5] = [
        Impairment::None,
        Impairment::Weakness,
        Impairment::Limits,
        Impairment::Tremor,
        Impairment::General,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Impairment::None => "none",
            Impairment::Weakness => "weakness",
            Impairment::Limits => "limits",
            Impairment::Tremor => "tremor",
            Impairment::General => "general",
        }
    }

    /// The preset's distributions over ξ.
    pub fn param_set(self) -> ParamSet {
        let mut set = ParamSet::defaults(&param_specs());
        let weak = Dist::Normal {
            mean: 0.66,
            std: 0.2,
            lo: 0.05,
            hi: 1.0,
        };
        let limits = Dist::Uniform { lo: 0.1, hi: 0.75 };
        let five = 5f32.to_radians();
        let tremor = Dist::Normal {
            mean: 0.0,
            std: five,
            lo: -4.0 * five,
            hi: 4.0 * five,
        };
        let (w, l, t) = match self {
            Impairment::None => (false, false, false),
            Impairment::Weakness => (true, false, false),
            Impairment::Limits => (false, true, false),
            Impairment::Tremor => (false, false, true),
            Impairment::General => (true, true, true),
        };
        // The distributions above lie inside every parameter's valid range.
        let put = |set: &mut ParamSet, name: &str, d: &Dist| {
            set.set(name, d.clone())
                .expect("preset distributions are valid");
        };
        if w {
            put(&mut set, "strength", &weak);
        }
        if l {
            put(&mut set, "limit_scale", &limits);
        }
        if t {
            for name in ["tremor1", "tremor2", "tremor3"] {
                put(&mut set, name, &tremor);
            }
        }
        set
    }
}

impl FromStr for Impairment {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Impairment::ALL
            .into_iter()
            .find(|i| i.as_str() == s.trim())
            .ok_or_else(|| {
                Error::config(
                    "impairment",
                    format!("`{s}` is not one of none, weakness, limits, tremor, general"),
                )
            })
    }
}

/// The system parameters ξ, in the order `env_make_params` reads them.
pub fn param_specs() -> Vec<ParamSpec> {
    let tremor = |name, doc| ParamSpec {
        name,
        unit: "rad",
        doc,
        min: -0.5,
        max: 0.5,
        default: 0.0,
    };
    vec![
        ParamSpec {
            name: "strength",
            unit: "",
            doc: "human strength s: scales the PD torque and gravity compensation",
            min: 0.0,
            max: 2.0,
            default: 1.0,
        },
        ParamSpec {
            name: "limit_scale",
            unit: "",
            doc: "scales every human joint range about the resting pose",
            min: 0.0,
            max: 1.0,
            default: 1.0,
        },
        tremor(
            "tremor1",
            "tremor amplitude on the shoulder pitch (±a on the PD target, alternating each step)",
        ),
        tremor("tremor2", "tremor amplitude on the shoulder yaw"),
        tremor("tremor3", "tremor amplitude on the elbow"),
    ]
}

/// Everything about an assist batch except its size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssistConfig {
    pub robot: RobotArm,
    pub human: HumanArm,
    pub contact: Contact,
    pub reward: RewardWeights,
    /// Agent step, s (0.1).
    pub dt: f32,
    /// Physics sub-steps per agent step (5).
    pub substeps: u32,
    /// Agent steps per episode (200).
    pub episode_steps: u32,
    pub mode: Mode,
    /// Run the scripted controller inside the shader instead of taking robot actions.
    pub scripted: Option<Scripted>,
    /// Std of the Gaussian noise on the human joint actions (involuntary motion), action
    /// units (0: off).
    pub action_noise_std: f32,
    /// Itch sampler: fraction of a limb's length where the itch may lie ((0.15, 0.9)).
    pub itch_along: [f32; 2],
    /// Distributions of ξ = [strength, limit_scale, tremor1, tremor2, tremor3].
    #[serde(deserialize_with = "deserialize_params")]
    pub params: ParamSet,
}

fn deserialize_params<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ParamSet, D::Error> {
    crate::randomize::deserialize_over(d, &param_specs())
}

impl Default for AssistConfig {
    fn default() -> Self {
        Self {
            robot: RobotArm::default(),
            human: HumanArm::default(),
            contact: Contact::default(),
            reward: RewardWeights::default(),
            dt: 0.1,
            substeps: 5,
            episode_steps: 200,
            mode: Mode::RobotOnly,
            scripted: None,
            action_noise_std: 0.0,
            itch_along: [0.15, 0.9],
            params: ParamSet::defaults(&param_specs()),
        }
    }
}

fn check(ok: bool, field: &str, msg: impl FnOnce() -> String) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::config(field, msg()))
    }
}

fn positive(field: &str, v: f32) -> Result<()> {
    check(v.is_finite() && v > 0.0, field, || {
        format!("{v} must be a positive finite number")
    })
}

fn non_negative(field: &str, v: f32) -> Result<()> {
    check(v.is_finite() && v >= 0.0, field, || {
        format!("{v} must be a finite number ≥ 0")
    })
}

fn finite(field: &str, v: &[f32]) -> Result<()> {
    check(v.iter().all(|x| x.is_finite()), field, || {
        format!("{v:?} must be finite")
    })
}

/// Checks lo ≤ home ≤ hi per joint.
fn ordered(field: &str, lo: &[f32], mid: &[f32], hi: &[f32]) -> Result<()> {
    finite(field, lo)?;
    finite(field, mid)?;
    finite(field, hi)?;
    for j in 0..lo.len() {
        check(lo[j] <= mid[j] && mid[j] <= hi[j], field, || {
            format!(
                "joint {j}: {} must lie in [{}, {}] degrees",
                mid[j], lo[j], hi[j]
            )
        })?;
    }
    Ok(())
}

impl AssistConfig {
    /// The config with ξ drawn from an impairment preset.
    pub fn with_impairment(mut self, preset: Impairment) -> Self {
        self.params = preset.param_set();
        self
    }

    /// Robot-only (4) or co-optimisation (7) actions.
    pub fn action_dim(&self) -> usize {
        match self.mode {
            Mode::RobotOnly => 4,
            Mode::CoOptimisation => 7,
        }
    }

    fn validate(&self) -> Result<()> {
        let r = &self.robot;
        finite("robot.base", &r.base)?;
        for (i, l) in r.links.iter().enumerate() {
            positive(&format!("robot.links[{i}]"), *l)?;
        }
        ordered("robot.home_deg", &r.lo_deg, &r.home_deg, &r.hi_deg)?;
        positive("robot.track_gain", r.track_gain)?;
        positive("robot.max_speed", r.max_speed)?;
        // A sub-step advances the joints' trigonometry by a series in the angle change.
        let sub_h = self.dt / self.substeps.max(1) as f32;
        check(r.max_speed * sub_h <= 0.5, "robot.max_speed", || {
            format!(
                "{} rad/s moves a joint {} rad per sub-step; at most 0.5",
                r.max_speed,
                r.max_speed * sub_h
            )
        })?;
        positive("robot.action_scale", r.action_scale)?;
        let h = &self.human;
        finite("human.shoulder", &h.shoulder)?;
        finite("human.facing_deg", &[h.facing_deg])?;
        for (name, v) in [
            ("human.upper", h.upper),
            ("human.fore", h.fore),
            ("human.masses", h.masses),
        ] {
            positive(&format!("{name}[0]"), v[0])?;
            positive(&format!("{name}[1]"), v[1])?;
        }
        positive("human.gravity", h.gravity)?;
        ordered("human.rest_deg", &h.lo_deg, &h.rest_deg, &h.hi_deg)?;
        for (name, v) in [
            ("human.kp", h.kp),
            ("human.kd", h.kd),
            ("human.damping", h.damping),
        ] {
            for (j, x) in v.iter().enumerate() {
                non_negative(&format!("{name}[{j}]"), *x)?;
            }
        }
        for (j, b) in h.damping.iter().enumerate() {
            positive(&format!("human.damping[{j}]"), *b)?;
        }
        non_negative("human.gravity_comp", h.gravity_comp)?;
        positive("human.action_scale", h.action_scale)?;
        let c = &self.contact;
        for (n, v) in [
            ("contact.tool_radius", c.tool_radius),
            ("contact.stiffness", c.stiffness),
            ("contact.scratch_radius", c.scratch_radius),
            ("contact.scratch_force", c.scratch_force),
        ] {
            positive(n, v)?;
        }
        non_negative("contact.scratch_move", c.scratch_move)?;
        let w = &self.reward;
        for (n, v) in [
            ("reward.distance", w.distance),
            ("reward.action", w.action),
            ("reward.scratch", w.scratch),
            ("reward.velocity", w.velocity),
            ("reward.force", w.force),
            ("reward.force_limit", w.force_limit),
        ] {
            non_negative(n, v)?;
        }
        positive("dt", self.dt)?;
        check((1..=100).contains(&self.substeps), "substeps", || {
            format!("{} is not in 1..=100", self.substeps)
        })?;
        check(
            (1..=1_000_000).contains(&self.episode_steps),
            "episode_steps",
            || format!("{} is not in 1..=1000000", self.episode_steps),
        )?;
        non_negative("action_noise_std", self.action_noise_std)?;
        let [lo, hi] = self.itch_along;
        check(
            lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 1.0,
            "itch_along",
            || format!("[{lo}, {hi}] must satisfy 0 ≤ lo ≤ hi ≤ 1"),
        )?;
        if let Some(s) = &self.scripted {
            positive("scripted.hover", s.hover)?;
            non_negative("scripted.press", s.press)?;
            non_negative("scripted.rub_amp", s.rub_amp)?;
            positive("scripted.capture", s.capture)?;
            positive("scripted.dls_lambda", s.dls_lambda)?;
            check(s.rub_period >= 1, "scripted.rub_period", || {
                "must be ≥ 1".into()
            })?;
        }
        check(
            self.params.specs() == param_specs().as_slice(),
            "params",
            || "the parameter set must be built from assist::param_specs()".into(),
        )
    }

    /// Packs the configuration into the shader's constants.
    pub fn to_consts(&self) -> Consts {
        let (r, h, c, w) = (&self.robot, &self.human, &self.contact, &self.reward);
        let rad4 = |v: [f32; 4]| v.map(f32::to_radians);
        let rad3 = |v: [f32; 3]| v.map(f32::to_radians);
        let sub_h = self.dt / self.substeps as f32;
        let g = h.gravity;
        let (l1, l2) = (h.upper[0], h.fore[0]);
        let (m1, m2) = (h.masses[0], h.masses[1]);
        let s = self.scripted.clone().unwrap_or_default();
        // Area of the sampled strip of each limb ∝ radius × length.
        let (a1, a2) = (h.upper[1] * l1, h.fore[1] * l2);
        // A joint moves at most max_speed·h per sub-step; the wrist's cumulative pitch
        // angle, the sum of three joints, three times that.
        let robot_series = series_for(3.0 * r.max_speed * sub_h);
        Consts {
            base: r.base.into(),
            link1: r.links[0],
            link2: r.links[1],
            link3: r.links[2],
            robot_lo: rad4(r.lo_deg).into(),
            robot_hi: rad4(r.hi_deg).into(),
            robot_home: rad4(r.home_deg).into(),
            track_gain: r.track_gain,
            max_speed: r.max_speed,
            robot_step: r.action_scale,
            robot_cos: robot_series.0,
            robot_sin: robot_series.1,
            shoulder: h.shoulder.into(),
            facing: h.facing_deg.to_radians(),
            upper_len: l1,
            upper_radius: h.upper[1],
            fore_len: l2,
            fore_radius: h.fore[1],
            grav_upper: g * (m1 * l1 * 0.5 + m2 * l1),
            grav_fore: g * m2 * l2 * 0.5,
            rest: rad3(h.rest_deg).into(),
            human_lo: rad3(h.lo_deg).into(),
            human_hi: rad3(h.hi_deg).into(),
            kp: h.kp.into(),
            kd: h.kd.into(),
            damping: h.damping.into(),
            gravity_comp: h.gravity_comp,
            human_step: h.action_scale,
            tool_radius: c.tool_radius,
            stiffness: c.stiffness,
            hk: sub_h * c.stiffness,
            scratch_radius: c.scratch_radius,
            scratch_move: c.scratch_move,
            scratch_force: c.scratch_force,
            w_dist: w.distance,
            w_action: w.action,
            w_scratch: w.scratch,
            w_vel: w.velocity,
            w_force: w.force,
            force_limit: w.force_limit,
            dt: self.dt,
            h: sub_h,
            noise_std: self.action_noise_std,
            p_upper: a1 / (a1 + a2),
            along_lo: self.itch_along[0],
            along_hi: self.itch_along[1],
            hover: s.hover,
            press: s.press,
            rub_amp: s.rub_amp,
            capture: s.capture,
            dls_lambda2: s.dls_lambda * s.dls_lambda,
            substeps: self.substeps,
            max_steps: self.episode_steps,
            coop: u32::from(self.mode == Mode::CoOptimisation),
            scripted: u32::from(self.scripted.is_some()),
            rub_period: s.rub_period,
        }
    }
}

/// The assist env model: a validated configuration and its packed constants.
#[derive(Clone, Debug)]
pub struct Assist {
    pub config: AssistConfig,
    pub consts: Consts,
}

impl Assist {
    pub fn new(config: AssistConfig) -> Result<Self> {
        config.validate()?;
        let consts = config.to_consts();
        Ok(Self { config, consts })
    }
}

/// The human arm.
pub const ARM: Wgsl = wgsl!("envs/assist/arm.wgsl");
/// The env: the robot, the contact and scratch measures, the step.
pub const ASSIST: Wgsl = wgsl!("envs/assist/assist.wgsl");
/// The env's WGSL: the human arm (which the identification kernels replay) and the env
/// itself.
pub const WGSL: [Wgsl; 2] = [ARM, ASSIST];

pub(crate) const ARM_TWINS: Twins = twins!(ARM;
    "trig_of" => model::Trig::of,
    "rotate" => model::Trig::rotate,
    "rotate_with" => model::Trig::rotate_with,
    "human_trig" => Consts::human_trig,
    "frame_of" => Consts::frame_of,
    "human_frame" => Consts::human_frame,
    "touch" => Consts::touch,
    "gravity" => Consts::gravity,
    "contact_dirs" => Consts::contact_dirs,
    "human_substep" => Consts::human_substep,
    "clamp_to" => model::clamp_to,
    "human_moved" => Consts::human_moved,
    "human_advance" => Consts::human_advance,
    "human_torque" => Consts::human_torque,
    "human_free_advance" => Consts::human_free_advance,
    "env_make_params" => Consts::make_params,
);

pub(crate) const ASSIST_TWINS: Twins = twins!(ASSIST;
    "solve3" => model::solve3,
    "robot_trig" => Consts::robot_trig,
    "tool_of" => Consts::tool_of,
    "robot_tool" => Consts::robot_tool,
    "robot_jacobian" => Consts::robot_jacobian,
    "robot_speed" => Consts::robot_speed,
    "robot_advance" => Consts::robot_advance,
    // The sub-step loop of a step, unrolled in the shader.
    "substep" => within(Consts::step),
    "substeps2" => within(Consts::step),
    "substeps4" => within(Consts::step),
    "substeps8" => within(Consts::step),
    "substeps" => within(Consts::step),
    "itch_origin" => within(Consts::itch_limb),
    "itch_axis" => within(Consts::itch_limb),
    "itch_normal" => within(Consts::itch_world),
    "itch_point" => within(Consts::itch_world),
    "measure" => Consts::measure,
    "scripted_action" => Consts::scripted_action,
    "env_reset" => Consts::reset,
    "env_step" => Consts::step,
    "env_observe" => Consts::observe,
);

fn obs_fields(c: &Consts) -> Vec<Field> {
    let inf = f32::INFINITY;
    let mut v = Vec::with_capacity(OBS_DIM);
    for ax in ["x", "y", "z"] {
        v.push(Field::new(
            format!("tool_{ax}"),
            "m",
            -2.0,
            2.0,
            "tool tip − robot base",
        ));
    }
    for ax in ["x", "y", "z"] {
        v.push(Field::new(
            format!("tool_to_itch_{ax}"),
            "m",
            -3.0,
            3.0,
            "tool tip − itch",
        ));
    }
    for ax in ["x", "y", "z"] {
        v.push(Field::new(
            format!("itch_{ax}"),
            "m",
            -2.0,
            2.0,
            "itch − robot base",
        ));
    }
    for (j, n) in ["base_yaw", "shoulder", "elbow", "wrist"]
        .iter()
        .enumerate()
    {
        v.push(Field::new(
            format!("robot_{n}"),
            "rad",
            c.robot_lo[j],
            c.robot_hi[j],
            "robot joint angle",
        ));
    }
    for (j, n) in ["shoulder_pitch", "shoulder_yaw", "elbow"]
        .iter()
        .enumerate()
    {
        v.push(Field::new(
            format!("human_{n}"),
            "rad",
            c.human_lo[j],
            c.human_hi[j],
            "human joint angle",
        ));
    }
    v.push(Field::new(
        "force_target",
        "N",
        0.0,
        inf,
        "contact force within the scratch radius of the itch",
    ));
    v.push(Field::new(
        "force_total",
        "N",
        0.0,
        inf,
        "contact force on the whole arm",
    ));
    v
}

/// What a camera-based pose tracker would see of the human arm each 0.1 s step, and the
/// robot's own force sensor.
fn measure_fields() -> Vec<Field> {
    let inf = f32::INFINITY;
    let joints = ["shoulder_pitch", "shoulder_yaw", "elbow"];
    let mut v = Vec::with_capacity(model::MEASURE_DIM);
    for n in joints {
        v.push(Field::new(
            format!("q_{n}"),
            "rad",
            -inf,
            inf,
            "human joint angle after the step",
        ));
    }
    for n in joints {
        v.push(Field::new(
            format!("qdot_{n}"),
            "rad/s",
            -inf,
            inf,
            "human joint velocity, mean over the step",
        ));
    }
    for n in joints {
        v.push(Field::new(
            format!("target_{n}"),
            "rad",
            -inf,
            inf,
            "voluntary PD target of the step (before tremor)",
        ));
    }
    v.push(Field::new(
        "force_total",
        "N",
        0.0,
        inf,
        "contact force on the whole arm at the end of the step (robot force sensor)",
    ));
    for n in joints {
        v.push(Field::new(
            format!("command_{n}"),
            "rad",
            -inf,
            inf,
            "commanded target of the step before the scaled limits clamp it (the policy's or the excitation's, with any involuntary motion)",
        ));
    }
    v
}

fn trace_fields() -> Vec<Field> {
    let inf = f32::INFINITY;
    let mut v = vec![Field::new(
        "t",
        "s",
        0.0,
        inf,
        "time at the end of the step",
    )];
    for ax in ["x", "y", "z"] {
        v.push(Field::new(
            format!("tool_{ax}"),
            "m",
            -inf,
            inf,
            "tool tip, world frame",
        ));
    }
    for ax in ["x", "y", "z"] {
        v.push(Field::new(
            format!("itch_{ax}"),
            "m",
            -inf,
            inf,
            "itch, world frame",
        ));
    }
    for n in ["shoulder_pitch", "shoulder_yaw", "elbow"] {
        v.push(Field::new(
            format!("human_{n}"),
            "rad",
            -inf,
            inf,
            "human joint angle",
        ));
    }
    v.push(Field::new(
        "distance",
        "m",
        0.0,
        inf,
        "‖p_itch − p_tool‖ (reward term)",
    ));
    v.push(Field::new(
        "tool_speed",
        "m/s",
        0.0,
        inf,
        "‖v_tool‖ (reward term)",
    ));
    v.push(Field::new(
        "force_target",
        "N",
        0.0,
        inf,
        "force at the target (reward term)",
    ));
    v.push(Field::new(
        "force_total",
        "N",
        0.0,
        inf,
        "contact force on the arm",
    ));
    v.push(Field::new(
        "scratch",
        "",
        0.0,
        1.0,
        "1 if a scratch counted this step (reward term)",
    ));
    v.push(Field::new("reward", "", -inf, inf, "step reward"));
    v
}

impl Env for Assist {
    type Config = AssistConfig;

    fn from_config(config: AssistConfig) -> Result<Self> {
        Self::new(config)
    }
    fn params(config: &AssistConfig) -> &ParamSet {
        &config.params
    }
    fn params_mut(config: &mut AssistConfig) -> &mut ParamSet {
        &mut config.params
    }
    fn held_steps(config: &AssistConfig) -> u32 {
        config.episode_steps
    }

    const PPO_PRESET: &'static str = include_str!("ppo.toml");
    const SWEEP_METRICS: &'static [&'static str] =
        &["scratches", "success_fraction", "return", "return_std"];
    const OWN_METRICS: &'static [&'static str] = &["scratches", "success_fraction"];
}

impl EnvModel for Assist {
    type State = State;
    type Params = Params;

    fn spec(&self) -> EnvSpec {
        let mut action: Vec<Field> = ["base_yaw", "shoulder", "elbow", "wrist"]
            .iter()
            .map(|n| {
                Field::new(
                    format!("d_robot_{n}"),
                    "×0.05 rad",
                    -1.0,
                    1.0,
                    "robot joint target change",
                )
            })
            .collect();
        if self.config.mode == Mode::CoOptimisation {
            for n in ["shoulder_pitch", "shoulder_yaw", "elbow"] {
                action.push(Field::new(
                    format!("d_human_{n}"),
                    "×0.05 rad",
                    -1.0,
                    1.0,
                    "human joint target change",
                ));
            }
        }
        let dim = action.len();
        EnvSpec {
            name: "assist",
            measure: measure_fields(),
            obs: obs_fields(&self.consts),
            action,
            action_default: vec![0.0; dim],
            params: self.config.params.specs().to_vec(),
            trace: trace_fields(),
            metric: "scratches",
            aux: "first_scratch_s",
        }
    }

    fn param_set(&self) -> &ParamSet {
        &self.config.params
    }

    fn wgsl(&self) -> &'static [Wgsl] {
        &WGSL
    }

    fn wgsl_consts(&self) -> String {
        self.consts.wgsl()
    }

    fn make_params(&self, xi: &[f32; MAX_PARAMS], key: &RngKey) -> Params {
        self.consts.make_params(xi, key)
    }

    fn reset(&self, p: &Params, key: &RngKey, desync: bool) -> State {
        self.consts.reset(p, key, desync)
    }

    fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        self.consts.step(p, s, a, key, trace)
    }

    fn observe(&self, _p: &Params, s: &State, obs: &mut [f32]) {
        self.consts.observe(s, obs)
    }
}

#[cfg(test)]
mod tests;
