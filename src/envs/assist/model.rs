//! The assist env's physics in f32: the CPU twin of `shaders/envs/assist/assist.wgsl`, operation for
//! operation (robot tracking law and forward kinematics, human arm kinematics, capsule
//! contact, the implicit human joint step, the scratch rule, the reward and the scripted
//! controller), plus the packed constants written into the shader as `const cfg`.

use bytemuck::{Pod, Zeroable};

use crate::engine::rng::{streams, RngKey};
use crate::engine::spec::{StepOutcome, TraceSink, MAX_ACTION};
use crate::gpu::twins::{layout, Layout};
use crate::gpu::wgsl::{const_struct, f32_lit, Lit};
use crate::randomize::MAX_PARAMS;

pub use crate::engine::vector::{select, v3, v4, V3, V4};

/// Columns of one trace row (one per agent step).
pub const TRACE_DIM: usize = 16;
/// Observation entries.
pub const OBS_DIM: usize = 18;
/// Measurement signals per step: human joint angles, velocities and voluntary targets, the
/// robot's contact force sensor, and the commanded targets before the limits clamp them.
pub const MEASURE_DIM: usize = 13;
/// Stream of the first per-step noise draw (`STEP + 3·step + joint`).
pub const NOISE_STREAM: u32 = streams::STEP;
/// Where the last-scratch point starts: far from any contact, so the first touch counts.
pub const FAR: f32 = 1000.0;

/// `a` clamped to `[lo, hi]` by comparison and selection: the same as
/// `a.max(lo).min(hi)` for numbers, except that an `a` equal to a bound keeps its own zero
/// sign and a NaN stays NaN.
#[inline]
pub(crate) fn clamp_to(a: V3, lo: V3, hi: V3) -> V3 {
    V3::from(std::array::from_fn(|j| {
        let above_lo = if a[j] < lo[j] { lo[j] } else { a[j] };
        if above_lo > hi[j] {
            hi[j]
        } else {
            above_lo
        }
    }))
}

/// Solves the 3×3 system with columns `c0, c1, c2` by Cramer's rule in cross-product form
/// (the rows of the inverse are the cross products of the columns over the determinant).
pub fn solve3(c0: V3, c1: V3, c2: V3, b: V3) -> V3 {
    let r0 = c1.cross(c2);
    let r1 = c2.cross(c0);
    let r2 = c0.cross(c1);
    let inv_det = 1.0 / c0.dot(r0);
    v3(r0.dot(b), r1.dot(b), r2.dot(b)) * inv_det
}

/// Coefficients of the cosine series 1 + x²·(C2 + x²·(C4 + x²·(C6 + x²·C8))).
pub const COS_SERIES: V4 = v4(-0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0);
/// Coefficients of the sine series x·(1 + x²·(S3 + x²·(S5 + x²·(S7 + x²·S9)))).
pub const SIN_SERIES: V4 = v4(-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0);

/// Truncation error allowed in a rotation's series, relative: 2⁻²⁷, a quarter of the f32
/// resolution near 1, so a shortened series gives the full one's result up to rounding.
pub const SERIES_TOL: f64 = 1.0 / 134_217_728.0;

/// The cosine and sine series (as [`COS_SERIES`], [`SIN_SERIES`]) cut to the fewest terms
/// whose first dropped term stays below [`SERIES_TOL`] for angle changes up to `bound` rad,
/// the dropped coefficients set to zero (the shader compiler folds their terms away, and the
/// Rust twin's x·0 + c is c exactly). Beyond the full series' reach it is the full series.
pub fn series_for(bound: f32) -> (V4, V4) {
    let x = bound.abs() as f64;
    // Dropped term after keeping n coefficients: cos x^(2n+2)/(2n+2)!, sin (relative to x)
    // x^(2n+2)/(2n+3)!.
    let fact = |k: u32| (1..=k).map(f64::from).product::<f64>();
    let keep = |odd: u32| {
        (0..4)
            .find(|&n| x.powi(2 * n as i32 + 2) / fact(2 * n + 2 + odd) < SERIES_TOL)
            .unwrap_or(4) as usize
    };
    let cut = |series: V4, n: usize| {
        V4::from(std::array::from_fn(|j| if j < n { series[j] } else { 0.0 }))
    };
    (cut(COS_SERIES, keep(0)), cut(SIN_SERIES, keep(1)))
}

/// Cosines and sines of four angles, advanced through a step's sub-steps by rotation
/// instead of recomputed (twin of `Trig` in the shader): software adapters evaluate
/// `sin`/`cos` with a costly range reduction, and the angles change little per sub-step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trig {
    pub c: V4,
    pub s: V4,
}

/// (cos a, sin a) for |a| ≤ 100 rad in plain f32 operations: the nearest quarter turn k
/// (ties to even) taken out in three parts (k·P1 and k·P2
/// exact for |k| < 2¹²), the rest (|r| ≤ π/4) by Taylor polynomials to r⁹ and r¹⁰
/// (truncation below 2e-9), then rotated by k quarter turns (the shader reads k mod 4 from
/// the bits of k + 1.5·2²³; the same quadrant). Within one f32 step of 1 of f64 (8.2e-8 over
/// ±100 rad, tested); the shader evaluates the same operations, so kernel and twin start
/// from the same bits.
pub fn cos_sin(a: f32) -> (f32, f32) {
    const P1: f32 = 1.570_312_5;
    const P2: f32 = 4.838_705_062_866_2e-4;
    const P3: f32 = -4.371_138_8e-8;
    let k = (a * 0.636_619_75).round_ties_even();
    let r = ((a - k * P1) - k * P2) - k * P3;
    let z = r * r;
    let sr = r + r
        * z
        * (-0.166_666_67 + z * (0.008_333_334 + z * (-0.000_198_412_7 + z * 2.755_731_9e-6)));
    let cr = 1.0
        + z * (-0.5
            + z * (0.041_666_668
                + z * (-0.001_388_888_9 + z * (2.480_158_8e-5 + z * -2.755_731_9e-7))));
    let q = (k as i32) & 3;
    let (c1, s1) = if q & 1 != 0 { (sr, cr) } else { (cr, sr) };
    (
        if q == 1 || q == 2 { -c1 } else { c1 },
        if q >= 2 { -s1 } else { s1 },
    )
}

impl Trig {
    pub fn of(a: V4) -> Self {
        let cs = a.to_array().map(cos_sin);
        Self {
            c: V4::from(cs.map(|x| x.0)),
            s: V4::from(cs.map(|x| x.1)),
        }
    }

    /// Rotates every angle by `d`: the angle-addition formulas with cos d and sin d from
    /// their Taylor series to the 8th and 9th order (error below 3e-7 for |d| ≤ 1 rad and
    /// below 3e-10 for |d| ≤ 0.5 rad, far more than a sub-step moves a joint).
    pub fn rotate(&self, d: V4) -> Self {
        self.rotate_with(d, COS_SERIES, SIN_SERIES)
    }

    /// [`Trig::rotate`] with the series coefficients `cc`, `ss` (those of [`series_for`]
    /// where the angle changes have a known bound).
    pub fn rotate_with(&self, d: V4, cc: V4, ss: V4) -> Self {
        // Estrin's form, as the shader.
        let d2 = d * d;
        let d4 = d2 * d2;
        let cd = (1.0 + d2 * cc.x) + d4 * ((cc.y + d2 * cc.z) + d4 * cc.w);
        let sd = d * ((1.0 + d2 * ss.x) + d4 * ((ss.y + d2 * ss.z) + d4 * ss.w));
        Self {
            c: self.c * cd - self.s * sd,
            s: self.s * cd + self.c * sd,
        }
    }
}

// ------------------------------------------------------------------------------------
// Constants and per-env structs.

/// Mirrors the shader's `EnvConfig` (generated from this struct by [`Consts::wgsl`]):
/// everything that is the same for every env, in SI units and radians.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Consts {
    pub base: V3,
    pub link1: f32,
    pub link2: f32,
    pub link3: f32,
    pub robot_lo: V4,
    pub robot_hi: V4,
    pub robot_home: V4,
    pub track_gain: f32,
    pub max_speed: f32,
    pub robot_step: f32,
    /// Series coefficients rotating the robot's trigonometry: [`series_for`] the largest
    /// change of its cumulative pitch angle per sub-step, 3·max_speed·h.
    pub robot_cos: V4,
    pub robot_sin: V4,
    pub shoulder: V3,
    pub facing: f32,
    pub upper_len: f32,
    pub upper_radius: f32,
    pub fore_len: f32,
    pub fore_radius: f32,
    /// g·(m_upper·l_upper/2 + m_fore·l_upper), N·m: shoulder gravity load per sin θ1.
    pub grav_upper: f32,
    /// g·m_fore·l_fore/2, N·m: the forearm's gravity load per sin(θ1 + θ3).
    pub grav_fore: f32,
    pub rest: V3,
    pub human_lo: V3,
    pub human_hi: V3,
    pub kp: V3,
    pub kd: V3,
    pub damping: V3,
    pub gravity_comp: f32,
    pub human_step: f32,
    pub tool_radius: f32,
    pub stiffness: f32,
    /// h·k, the contact stiffness term of the implicit human step.
    pub hk: f32,
    pub scratch_radius: f32,
    pub scratch_move: f32,
    pub scratch_force: f32,
    pub w_dist: f32,
    pub w_action: f32,
    pub w_scratch: f32,
    pub w_vel: f32,
    pub w_force: f32,
    pub force_limit: f32,
    pub dt: f32,
    pub h: f32,
    pub noise_std: f32,
    pub p_upper: f32,
    pub along_lo: f32,
    pub along_hi: f32,
    pub hover: f32,
    pub press: f32,
    pub rub_amp: f32,
    pub capture: f32,
    pub dls_lambda2: f32,
    pub substeps: u32,
    pub max_steps: u32,
    pub coop: u32,
    pub scripted: u32,
    pub rub_period: u32,
}

impl Consts {
    /// Every field of the shader's `EnvConfig`, by name (the one list both the WGSL
    /// declaration and its values come from).
    pub fn fields(&self) -> Vec<(&'static str, Lit)> {
        use Lit::*;
        vec![
            ("base", V3(self.base.into())),
            ("link1", F(self.link1)),
            ("link2", F(self.link2)),
            ("link3", F(self.link3)),
            ("robot_lo", V4(self.robot_lo.into())),
            ("robot_hi", V4(self.robot_hi.into())),
            ("robot_home", V4(self.robot_home.into())),
            ("track_gain", F(self.track_gain)),
            ("max_speed", F(self.max_speed)),
            ("robot_step", F(self.robot_step)),
            ("robot_cos", V4(self.robot_cos.into())),
            ("robot_sin", V4(self.robot_sin.into())),
            ("shoulder", V3(self.shoulder.into())),
            ("facing", F(self.facing)),
            ("upper_len", F(self.upper_len)),
            ("upper_radius", F(self.upper_radius)),
            ("fore_len", F(self.fore_len)),
            ("fore_radius", F(self.fore_radius)),
            ("grav_upper", F(self.grav_upper)),
            ("grav_fore", F(self.grav_fore)),
            ("rest", V3(self.rest.into())),
            ("human_lo", V3(self.human_lo.into())),
            ("human_hi", V3(self.human_hi.into())),
            ("kp", V3(self.kp.into())),
            ("kd", V3(self.kd.into())),
            ("damping", V3(self.damping.into())),
            ("gravity_comp", F(self.gravity_comp)),
            ("human_step", F(self.human_step)),
            ("tool_radius", F(self.tool_radius)),
            ("stiffness", F(self.stiffness)),
            ("hk", F(self.hk)),
            ("scratch_radius", F(self.scratch_radius)),
            ("scratch_move", F(self.scratch_move)),
            ("scratch_force", F(self.scratch_force)),
            ("w_dist", F(self.w_dist)),
            ("w_action", F(self.w_action)),
            ("w_scratch", F(self.w_scratch)),
            ("w_vel", F(self.w_vel)),
            ("w_force", F(self.w_force)),
            ("force_limit", F(self.force_limit)),
            ("dt", F(self.dt)),
            ("h", F(self.h)),
            ("noise_std", F(self.noise_std)),
            ("p_upper", F(self.p_upper)),
            ("along_lo", F(self.along_lo)),
            ("along_hi", F(self.along_hi)),
            ("hover", F(self.hover)),
            ("press", F(self.press)),
            ("rub_amp", F(self.rub_amp)),
            ("capture", F(self.capture)),
            ("dls_lambda2", F(self.dls_lambda2)),
            ("substeps", U(self.substeps)),
            ("max_steps", U(self.max_steps)),
            ("coop", U(self.coop)),
            ("scripted", U(self.scripted)),
            ("rub_period", U(self.rub_period)),
        ]
    }

    /// The WGSL `struct EnvConfig` and `const cfg: EnvConfig = EnvConfig(...)`, both
    /// generated from one field list so the shader's declaration and the values cannot
    /// drift apart.
    pub fn wgsl(&self) -> String {
        let v4 = |v: V4| format!("vec4<f32>({})", v.to_array().map(f32_lit).join(", "));
        format!(
            "{}const COS_SERIES: vec4<f32> = {};\nconst SIN_SERIES: vec4<f32> = {};\n",
            const_struct("EnvConfig", "cfg", &self.fields()),
            v4(COS_SERIES),
            v4(SIN_SERIES)
        )
    }
}

/// Mirrors `State` in the shader (124 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct State {
    /// Robot joint angles (base yaw, shoulder, elbow, wrist pitch), rad.
    pub rq: [f32; 4],
    /// Robot joint targets, rad.
    pub rt: [f32; 4],
    /// Human joint angles (shoulder pitch, shoulder yaw, elbow pitch), rad.
    pub hq: [f32; 3],
    /// Human voluntary joint targets (before tremor), rad.
    pub ht: [f32; 3],
    /// Tool tip, world frame, m.
    pub tool: [f32; 3],
    /// Itch point, world frame, m.
    pub itch: [f32; 3],
    /// 0: the itch is on the upper arm, 1: on the forearm.
    pub itch_limb: f32,
    /// Distance of the itch along its limb's axis from the limb's proximal joint, m.
    pub itch_along: f32,
    /// Outward normal of the itch in the limb frame: component along the lateral axis.
    pub itch_lat: f32,
    /// Outward normal of the itch in the limb frame: component along the anterior axis.
    pub itch_perp: f32,
    /// Contact point of the last counted scratch, in the itch limb's frame, m.
    pub last: [f32; 3],
    /// Contact force within the scratch radius of the itch, N.
    pub f_target: f32,
    /// Contact force on the whole arm, N.
    pub f_total: f32,
    /// Episode time of the first scratch, s (−1 until then).
    pub first_scratch: f32,
    /// Agent steps taken in this episode.
    pub step: u32,
}

pub const STATE_BYTES: usize = 124;
const _: () = assert!(std::mem::size_of::<State>() == STATE_BYTES);

/// Mirrors `Params` in the shader (68 bytes): the impairments ξ turned into what the
/// hot loop needs.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Params {
    /// Strength s (scales the human torque).
    pub strength: f32,
    /// 1 − s·gravity_comp: the fraction of the gravity load the muscles leave uncompensated.
    pub grav_res: f32,
    /// s·Kp per human joint, N·m/rad.
    pub skp: [f32; 3],
    /// 1 / (b + s·Kd + h·s·Kp) per human joint: the inverse diagonal of the implicit
    /// step, rad/(N·m·s).
    pub dinv: [f32; 3],
    /// Human joint limits, scaled about the resting pose by limit_scale, rad.
    pub lo: [f32; 3],
    pub hi: [f32; 3],
    /// Tremor amplitude per human joint, rad.
    pub tremor: [f32; 3],
}

pub const PARAMS_BYTES: usize = 68;
const _: () = assert!(std::mem::size_of::<Params>() == PARAMS_BYTES);

/// The layouts of [`State`] and [`Params`] against the shader's, which holds every vector
/// as scalars.
pub(crate) fn layouts() -> Vec<Layout> {
    vec![
        layout!(super::ASSIST, "State" = State {
            rq => ["rq0", "rq1", "rq2", "rq3"],
            rt => ["rt0", "rt1", "rt2", "rt3"],
            hq => ["hq0", "hq1", "hq2"],
            ht => ["ht0", "ht1", "ht2"],
            tool => ["tool_x", "tool_y", "tool_z"],
            itch => ["itch_x", "itch_y", "itch_z"],
            itch_limb, itch_along, itch_lat, itch_perp,
            last => ["last_a", "last_b", "last_c"],
            f_target, f_total, first_scratch, step,
        }),
        layout!(super::ARM, "Params" = Params {
            strength, grav_res,
            skp => ["skp0", "skp1", "skp2"],
            dinv => ["dinv0", "dinv1", "dinv2"],
            lo => ["lo0", "lo1", "lo2"],
            hi => ["hi0", "hi1", "hi2"],
            tremor => ["trem0", "trem1", "trem2"],
        }),
    ]
}

/// The human arm's pose: joint positions, limb axes and the lateral (pitch) axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HumanFrame {
    pub elbow: V3,
    pub wrist: V3,
    /// Unit axis of the upper arm (shoulder → elbow).
    pub d1: V3,
    /// Unit axis of the forearm (elbow → wrist).
    pub d2: V3,
    /// Unit pitch axis (horizontal, normal to the arm's vertical plane).
    pub lat: V3,
    /// Unit anterior axis of the upper arm, lat × d1.
    pub a1: V3,
    /// sin θ1 and sin(θ1 + θ3), for the gravity torques.
    pub s1: f32,
    pub s13: f32,
}

/// The tool tip against one capsule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Touch {
    /// From the closest axis point to the tool tip (unnormalised normal), m.
    pub delta: V3,
    /// 1 / |delta| (|delta| taken as at least 1e-6 m).
    pub inv: f32,
    /// Unit normal from the capsule axis towards the tool tip, delta · inv.
    pub n: V3,
    /// Closest point of the capsule axis to the tool tip.
    pub axis: V3,
    /// Closest point of the capsule surface to the tool tip.
    pub point: V3,
    /// Penetration depth (negative when apart), m.
    pub depth: f32,
    /// Spring force k·max(depth, 0), N.
    pub force: f32,
}

/// What the end of a step measures: contact forces and the scratch candidate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measure {
    pub itch: V3,
    pub f_target: f32,
    pub f_total: f32,
    /// Contact point on the itch's limb, in that limb's frame.
    pub local: V3,
    /// Contact on the itch's limb within the scratch radius of the itch.
    pub touching: bool,
}

impl Consts {
    // ----------------------------------------------------------------------------------
    // Kinematics.

    /// Cosines and sines of the robot's base yaw and cumulative pitch angles at `q` (twin
    /// of `robot_trig`).
    pub fn robot_trig(&self, q: V4) -> Trig {
        let a12 = q.y + q.z;
        Trig::of(v4(q.x, q.y, a12, a12 + q.w))
    }

    /// Tool tip from the robot's trigonometry.
    pub fn tool_of(&self, t: &Trig) -> V3 {
        let l = v3(self.link1, self.link2, self.link3);
        let r = l.dot(t.c.yzw());
        let z = l.dot(t.s.yzw());
        self.base + v3(r * t.c.x, r * t.s.x, z)
    }

    /// Tool tip position for robot joint angles `q`.
    pub fn robot_tool(&self, q: V4) -> V3 {
        self.tool_of(&self.robot_trig(q))
    }

    /// Tool tip and the Jacobian's four columns.
    pub fn robot_jacobian(&self, q: V4) -> (V3, [V3; 4]) {
        let t = self.robot_trig(q);
        let (cb, sb) = (t.c.x, t.s.x);
        let r3 = self.link3 * t.c.w;
        let z3 = self.link3 * t.s.w;
        let r2 = self.link2 * t.c.z + r3;
        let z2 = self.link2 * t.s.z + z3;
        let r1 = self.link1 * t.c.y + r2;
        let z1 = self.link1 * t.s.y + z2;
        let tool = self.base + v3(r1 * cb, r1 * sb, z1);
        let cols = [
            v3(-r1 * sb, r1 * cb, 0.0),
            v3(-z1 * cb, -z1 * sb, r1),
            v3(-z2 * cb, -z2 * sb, r2),
            v3(-z3 * cb, -z3 * sb, r3),
        ];
        (tool, cols)
    }

    /// Cosines and sines of the human's heading (facing + ψ), θ1 and θ1 + θ3 at
    /// `q` = (θ1, ψ, θ3).
    pub fn human_trig(&self, q: V3) -> Trig {
        Trig::of(v4(self.facing + q.y, q.x, q.x + q.z, 0.0))
    }

    /// The human arm's pose from its trigonometry.
    pub fn frame_of(&self, t: &Trig) -> HumanFrame {
        let (cy, sy) = (t.c.x, t.s.x);
        let (c1, s1) = (t.c.y, t.s.y);
        let (c13, s13) = (t.c.z, t.s.z);
        let d1 = v3(-sy * s1, cy * s1, -c1);
        let d2 = v3(-sy * s13, cy * s13, -c13);
        let elbow = self.shoulder + d1 * self.upper_len;
        let wrist = elbow + d2 * self.fore_len;
        HumanFrame {
            elbow,
            wrist,
            d1,
            d2,
            lat: v3(cy, sy, 0.0),
            a1: v3(-sy * c1, cy * c1, s1),
            s1,
            s13,
        }
    }

    /// The human arm's pose at joint angles `q` = (θ1, ψ, θ3).
    pub fn human_frame(&self, q: V3) -> HumanFrame {
        self.frame_of(&self.human_trig(q))
    }

    /// Proximal joint, axis, radius and length of the itch's limb.
    pub fn itch_limb(&self, f: &HumanFrame, s: &State) -> (V3, V3, f32) {
        let fore = s.itch_limb > 0.5;
        (
            select(self.shoulder, f.elbow, fore),
            select(f.d1, f.d2, fore),
            select(self.upper_radius, self.fore_radius, fore),
        )
    }

    /// Itch point and its outward unit normal in the world frame.
    pub fn itch_world(&self, f: &HumanFrame, s: &State) -> (V3, V3) {
        let (o, d, radius) = self.itch_limb(f, s);
        let perp = f.lat.cross(d);
        let n = f.lat * s.itch_lat + perp * s.itch_perp;
        (o + d * s.itch_along + n * radius, n)
    }

    /// The tool tip against the capsule from `a` along unit `d`.
    pub fn touch(&self, p: V3, a: V3, d: V3, len: f32, radius: f32) -> Touch {
        let pa = p - a;
        let t = pa.dot(d).max(0.0).min(len);
        let c = a + d * t;
        let delta = pa - d * t;
        let dist = delta.dot(delta).sqrt();
        let depth = radius + self.tool_radius - dist;
        let inv = 1.0 / dist.max(1e-6);
        let n = delta * inv;
        Touch {
            delta,
            inv,
            n,
            axis: c,
            point: c + n * radius,
            depth,
            force: self.stiffness * depth.max(0.0),
        }
    }

    // ----------------------------------------------------------------------------------
    // Dynamics.

    /// The robot's joint speeds: first-order tracking of `target` with a speed limit (twin
    /// of `robot_speed`).
    pub fn robot_speed(&self, q: V4, target: V4) -> V4 {
        ((target - q) * self.track_gain)
            .max(V4::splat(-self.max_speed))
            .min(V4::splat(self.max_speed))
    }

    /// Gravity torques on (θ1, ψ, θ3) left to the PD after the muscles' compensation: the
    /// negative gradient of the limbs' potential energy, × `grav_res`.
    pub fn gravity(&self, f: &HumanFrame, grav_res: f32) -> V3 {
        v3(
            -(self.grav_upper * f.s1 + self.grav_fore * f.s13),
            0.0,
            -self.grav_fore * f.s13,
        ) * grav_res
    }

    /// Generalised contact directions g = ∂depth/∂q of the two capsule contacts:
    /// g_j = n · (a_j × (x − o_j)) for pitch (lateral axis through the
    /// shoulder), yaw (z through the shoulder) and the elbow (lateral axis through the
    /// elbow; the upper arm does not move with it). As n·(a × r) = a·(r × n) and r × n is
    /// the same for the axis point as for the surface point, one cross product per contact
    /// serves all three joints; the elbow's term follows from the shoulder's with
    /// r_elbow = r − l1·d1.
    pub fn contact_dirs(&self, f: &HumanFrame, t1: &Touch, t2: &Touch) -> (V3, V3) {
        // From the unnormalised delta, scaled by 1/|delta| last (as the shader).
        let m1 = (t1.axis - self.shoulder).cross(t1.delta);
        let m2 = (t2.axis - self.shoulder).cross(t2.delta);
        let p1 = f.lat.x * m1.x + f.lat.y * m1.y;
        let p2 = f.lat.x * m2.x + f.lat.y * m2.y;
        let g1 = v3(p1, m1.z, 0.0) * t1.inv;
        let g2 = v3(p2, m2.z, p2 - self.upper_len * t2.delta.dot(f.a1)) * t2.inv;
        (g1, g2)
    }

    /// One sub-step of the human arm: massless limbs driven by
    /// PD torques toward `qstar`, the uncompensated gravity load and the tool's spring
    /// contact; backward Euler in the PD and contact stiffness, gravity explicit. The
    /// implicit matrix is diagonal plus one rank-one term per contact, so the Woodbury
    /// identity solves it with a 2×2 system.
    pub fn human_substep(&self, p: &Params, q: V3, f: &HumanFrame, qstar: V3, tool: V3) -> V3 {
        let t1 = self.touch(tool, self.shoulder, f.d1, self.upper_len, self.upper_radius);
        let t2 = self.touch(tool, f.elbow, f.d2, self.fore_len, self.fore_radius);
        let (g1, g2) = self.contact_dirs(f, &t1, &t2);
        let w1 = if t1.depth > 0.0 { self.hk } else { 0.0 };
        let w2 = if t2.depth > 0.0 { self.hk } else { 0.0 };
        let contact = g1 * -t1.force + g2 * -t2.force;
        let tau = self.human_torque(p, q, f, qstar) + contact;
        // (D + w1·g1·g1ᵀ + w2·g2·g2ᵀ)·dq = h·τ, D diagonal.
        let dinv = V3::from(p.dinv);
        let y = tau * self.h * dinv;
        let u1 = g1 * dinv;
        let u2 = g2 * dinv;
        let g12 = g1.dot(u2);
        let m00 = 1.0 + w1 * g1.dot(u1);
        let m01 = w1 * g12;
        let m10 = w2 * g12;
        let m11 = 1.0 + w2 * g2.dot(u2);
        let r1 = w1 * g1.dot(y);
        let r2 = w2 * g2.dot(y);
        let inv_det = 1.0 / (m00 * m11 - m01 * m10);
        let z1 = (m11 * r1 - m01 * r2) * inv_det;
        let z2 = (m00 * r2 - m10 * r1) * inv_det;
        let dq = y - u1 * z1 - u2 * z2;
        (q + dq).max(p.lo.into()).min(p.hi.into())
    }

    /// One robot sub-step, with the trigonometry carried along:
    /// it turns by the step v·h itself, not by the difference of the rounded angles (a
    /// shader compiler may fold (q + v·h) − q into v·h).
    pub fn robot_advance(&self, q: V4, target: V4, t: &Trig) -> (V4, Trig) {
        let v = self.robot_speed(q, target);
        let v12 = v.y + v.z;
        let d = v4(v.x, v.y, v12, v12 + v.w) * self.h;
        (q + v * self.h, t.rotate_with(d, self.robot_cos, self.robot_sin))
    }

    /// The joints moved from `q` to `q1`, their trigonometry rotated along.
    pub(crate) fn human_moved(q: V3, t: &Trig, q1: V3) -> (V3, Trig) {
        let d1 = q1.x - q.x;
        (q1, t.rotate(v4(q1.y - q.y, d1, d1 + (q1.z - q.z), 0.0)))
    }

    /// One human sub-step, with the trigonometry carried along.
    pub fn human_advance(&self, p: &Params, q: V3, t: &Trig, qstar: V3, tool: V3) -> (V3, Trig) {
        let q1 = self.human_substep(p, q, &self.frame_of(t), qstar, tool);
        Self::human_moved(q, t, q1)
    }

    /// The joint torques of the PD and the uncompensated gravity.
    pub fn human_torque(&self, p: &Params, q: V3, f: &HumanFrame, qstar: V3) -> V3 {
        V3::from(p.skp) * (qstar - q) + self.gravity(f, p.grav_res)
    }

    /// [`Self::human_advance`] with no contact (the UKF's model): both contact weights and
    /// forces are zero there, so the
    /// Woodbury terms vanish exactly and this gives the same values.
    pub fn human_free_advance(&self, p: &Params, q: V3, t: &Trig, qstar: V3) -> (V3, Trig) {
        let y = self.human_torque(p, q, &self.frame_of(t), qstar) * self.h * V3::from(p.dinv);
        Self::human_moved(q, t, clamp_to(q + y, p.lo.into(), p.hi.into()))
    }

    /// Contact forces and the scratch candidate at the end of a step.
    pub fn measure(&self, s: &State, f: &HumanFrame) -> Measure {
        let tool = V3::from(s.tool);
        let (itch, _) = self.itch_world(f, s);
        let t1 = self.touch(tool, self.shoulder, f.d1, self.upper_len, self.upper_radius);
        let t2 = self.touch(tool, f.elbow, f.d2, self.fore_len, self.fore_radius);
        // Squared distances against the squared radius: no square roots (as the shader).
        let (e1, e2) = (t1.point - itch, t2.point - itch);
        let r2 = self.scratch_radius * self.scratch_radius;
        let near1 = t1.depth > 0.0 && e1.dot(e1) < r2;
        let near2 = t2.depth > 0.0 && e2.dot(e2) < r2;
        let f_target = select(0.0, t1.force, near1) + select(0.0, t2.force, near2);
        let fore = s.itch_limb > 0.5;
        let (o, d, _) = self.itch_limb(f, s);
        let cp = select(t1.point, t2.point, fore);
        let rel = cp - o;
        let local = v3(rel.dot(d), rel.dot(f.lat), rel.dot(f.lat.cross(d)));
        Measure {
            itch,
            f_target,
            f_total: t1.force + t2.force,
            local,
            touching: select(near1, near2, fore),
        }
    }

    // ----------------------------------------------------------------------------------
    // Per-env parameters, reset, step, observation.

    pub fn make_params(&self, xi: &[f32; MAX_PARAMS], _key: &RngKey) -> Params {
        let s = xi[0];
        let l = xi[1];
        let skp = self.kp * s;
        let dinv = 1.0 / (self.damping + self.kd * s + skp * self.h);
        Params {
            strength: s,
            grav_res: 1.0 - s * self.gravity_comp,
            skp: skp.into(),
            dinv: dinv.into(),
            lo: (self.rest + (self.human_lo - self.rest) * l).into(),
            hi: (self.rest + (self.human_hi - self.rest) * l).into(),
            tremor: [xi[2], xi[3], xi[4]],
        }
    }

    pub fn reset(&self, _p: &Params, key: &RngKey, desync: bool) -> State {
        let fore = key.uniform(streams::RESET + 64) >= self.p_upper;
        let frac =
            self.along_lo + (self.along_hi - self.along_lo) * key.uniform(streams::RESET + 65);
        let phi = std::f32::consts::PI * (key.uniform(streams::RESET + 66) - 0.5);
        let mut s = State {
            rq: self.robot_home.into(),
            rt: self.robot_home.into(),
            hq: self.rest.into(),
            ht: self.rest.into(),
            itch_limb: if fore { 1.0 } else { 0.0 },
            itch_along: frac * if fore { self.fore_len } else { self.upper_len },
            itch_lat: -phi.cos(),
            itch_perp: phi.sin(),
            last: [FAR; 3],
            first_scratch: -1.0,
            ..State::default()
        };
        if desync {
            s.step = key.index(streams::RESET + 80, self.max_steps);
        }
        s.tool = self.robot_tool(self.robot_home).into();
        let m = self.measure(&s, &self.human_frame(self.rest));
        s.itch = m.itch.into();
        s.f_target = m.f_target;
        s.f_total = m.f_total;
        s
    }

    /// The scripted controller's robot action from the state at the start of a step:
    /// hover above the itch along its outward normal, descend
    /// to press `press` into the skin once the tool is within `capture` of the normal
    /// line, rub ±`rub_amp` along the limb, switching every `rub_period` steps; joint
    /// deltas by damped least squares on the commanded pose, scaled into the action box.
    pub fn scripted_action(&self, s: &State) -> V4 {
        let f = self.human_frame(s.hq.into());
        let (itch, n) = self.itch_world(&f, s);
        let (_, d, _) = self.itch_limb(&f, s);
        let e = V3::from(s.tool) - itch;
        let et = e - n * e.dot(n);
        let near = et.dot(et) < self.capture * self.capture;
        let sign = if (s.step / self.rub_period) & 1 == 0 {
            1.0
        } else {
            -1.0
        };
        let press = itch + n * (self.tool_radius - self.press) + d * (self.rub_amp * sign);
        let hover = itch + n * self.hover;
        let goal = select(hover, press, near);
        let (tool_t, j) = self.robot_jacobian(s.rt.into());
        let err = goal - tool_t;
        let l2 = self.dls_lambda2;
        let outer = |k: usize| j[0] * j[0][k] + j[1] * j[1][k] + j[2] * j[2][k] + j[3] * j[3][k];
        let m0 = outer(0) + v3(l2, 0.0, 0.0);
        let m1 = outer(1) + v3(0.0, l2, 0.0);
        let m2 = outer(2) + v3(0.0, 0.0, l2);
        let y = solve3(m0, m1, m2, err);
        let inv = 1.0 / self.robot_step;
        let a = v4(j[0].dot(y) * inv, j[1].dot(y) * inv, j[2].dot(y) * inv, j[3].dot(y) * inv);
        let big = a.x.abs().max(a.y.abs()).max(a.z.abs().max(a.w.abs()));
        a * (1.0 / big.max(1.0))
    }

    pub fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        let ar = if self.scripted != 0 {
            self.scripted_action(s)
        } else {
            v4(a[0], a[1], a[2], a[3])
        };
        let rt = (V4::from(s.rt) + ar * self.robot_step)
            .max(self.robot_lo)
            .min(self.robot_hi);
        let ah = if self.coop != 0 {
            v3(a[4], a[5], a[6])
        } else {
            V3::splat(0.0)
        };
        let mut an = ah;
        if self.noise_std > 0.0 {
            let base = NOISE_STREAM + 3 * s.step;
            let z = v3(key.normal(base), key.normal(base + 1), key.normal(base + 2));
            an = (ah + z * self.noise_std)
                .max(V3::splat(-1.0))
                .min(V3::splat(1.0));
        }
        let command = V3::from(s.ht) + an * self.human_step;
        let ht = clamp_to(command, p.lo.into(), p.hi.into());
        let sign = if s.step & 1 == 0 { 1.0 } else { -1.0 };
        let qstar = ht + V3::from(p.tremor) * sign;
        let tool0 = V3::from(s.tool);
        let mut rq = V4::from(s.rq);
        let hq_start = V3::from(s.hq);
        let mut hq = hq_start;
        let mut tool = tool0;
        // Trigonometry once per step; the sub-steps rotate it by their angle changes.
        let mut rtrig = self.robot_trig(rq);
        let mut htrig = self.human_trig(hq);
        for _ in 0..self.substeps {
            (rq, rtrig) = self.robot_advance(rq, rt, &rtrig);
            tool = self.tool_of(&rtrig);
            (hq, htrig) = self.human_advance(p, hq, &htrig, qstar, tool);
        }
        s.rq = rq.into();
        s.rt = rt.into();
        s.hq = hq.into();
        s.ht = ht.into();
        s.tool = tool.into();
        let m = self.measure(s, &self.frame_of(&htrig));
        let last = V3::from(s.last);
        let moved = m.local - last;
        let scratch = m.touching
            && moved.dot(moved) > self.scratch_move * self.scratch_move
            && m.f_target < self.scratch_force;
        s.last = select(last, m.local, scratch).into();
        s.itch = m.itch.into();
        s.f_target = m.f_target;
        s.f_total = m.f_total;
        s.step += 1;
        let now = s.step as f32 * self.dt;
        if scratch && s.first_scratch < 0.0 {
            s.first_scratch = now;
        }
        let dist = (m.itch - tool).length();
        let a_norm = (ar.xyz().dot(ar.xyz()) + ar.w * ar.w + ah.dot(ah)).sqrt();
        let speed = (tool - tool0).length() * (1.0 / self.dt);
        let sc = select(0.0, 1.0, scratch);
        if trace.measuring() {
            let vel = (hq - hq_start) * (1.0 / self.dt);
            let mut row = [0.0; MEASURE_DIM];
            row[..3].copy_from_slice(&hq.to_array());
            row[3..6].copy_from_slice(&vel.to_array());
            row[6..9].copy_from_slice(&ht.to_array());
            row[9] = m.f_total;
            row[10..].copy_from_slice(&command.to_array());
            trace.measure(&row, key, s.step);
        }
        let reward = -self.w_dist * dist - self.w_action * a_norm + self.w_scratch * sc
            - self.w_vel * speed
            - self.w_force * (m.f_target - self.force_limit).max(0.0);
        if trace.enabled() {
            trace.push(&[
                now, tool.x, tool.y, tool.z, m.itch.x, m.itch.y, m.itch.z, hq.x, hq.y, hq.z,
                dist, speed, m.f_target, m.f_total, sc, reward,
            ]);
        } else {
            trace.t += 1;
        }
        StepOutcome {
            reward,
            metric: sc,
            inner_steps: self.substeps,
            aux: if s.first_scratch >= 0.0 {
                s.first_scratch
            } else {
                now
            },
            terminated: false,
            truncated: s.step >= self.max_steps,
        }
    }

    pub fn observe(&self, s: &State, obs: &mut [f32]) {
        let (tool, itch, b) = (V3::from(s.tool), V3::from(s.itch), self.base);
        obs[0..3].copy_from_slice(&(tool - b).to_array());
        obs[3..6].copy_from_slice(&(tool - itch).to_array());
        obs[6..9].copy_from_slice(&(itch - b).to_array());
        obs[9..13].copy_from_slice(&s.rq);
        obs[13..16].copy_from_slice(&s.hq);
        obs[16] = s.f_target;
        obs[17] = s.f_total;
    }
}
