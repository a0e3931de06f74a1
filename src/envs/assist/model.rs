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

pub type V3 = [f32; 3];
pub type V4 = [f32; 4];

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

// ------------------------------------------------------------------------------------
// Small vector helpers; each is the WGSL built-in or operator of the same name, in the
// order the shader compiler evaluates it.

#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn scale(a: V3, s: f32) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn mul(a: V3, b: V3) -> V3 {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}
#[inline]
pub fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn length(a: V3) -> f32 {
    dot(a, a).sqrt()
}
#[inline]
pub fn select3(f: V3, t: V3, c: bool) -> V3 {
    if c {
        t
    } else {
        f
    }
}
#[inline]
fn clamp3(a: V3, lo: V3, hi: V3) -> V3 {
    [
        a[0].max(lo[0]).min(hi[0]),
        a[1].max(lo[1]).min(hi[1]),
        a[2].max(lo[2]).min(hi[2]),
    ]
}
/// `a` clamped to `[lo, hi]` by comparison and selection: the same as [`clamp3`] for
/// numbers, except that an `a` equal to a bound
/// keeps its own zero sign and a NaN stays NaN.
#[inline]
pub(crate) fn clamp_to(a: V3, lo: V3, hi: V3) -> V3 {
    std::array::from_fn(|j| {
        let above_lo = if a[j] < lo[j] { lo[j] } else { a[j] };
        if above_lo > hi[j] {
            hi[j]
        } else {
            above_lo
        }
    })
}
#[inline]
fn clamp4(a: V4, lo: V4, hi: V4) -> V4 {
    [
        a[0].max(lo[0]).min(hi[0]),
        a[1].max(lo[1]).min(hi[1]),
        a[2].max(lo[2]).min(hi[2]),
        a[3].max(lo[3]).min(hi[3]),
    ]
}

/// Solves the 3×3 system with columns `c0, c1, c2` by Cramer's rule in cross-product form
/// (the rows of the inverse are the cross products of the columns over the determinant).
pub fn solve3(c0: V3, c1: V3, c2: V3, b: V3) -> V3 {
    let r0 = cross(c1, c2);
    let r1 = cross(c2, c0);
    let r2 = cross(c0, c1);
    let inv_det = 1.0 / dot(c0, r0);
    scale([dot(r0, b), dot(r1, b), dot(r2, b)], inv_det)
}

/// Coefficients of the cosine series 1 + x²·(C2 + x²·(C4 + x²·(C6 + x²·C8))).
pub const COS_SERIES: V4 = [-0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0];
/// Coefficients of the sine series x·(1 + x²·(S3 + x²·(S5 + x²·(S7 + x²·S9)))).
pub const SIN_SERIES: V4 = [-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0];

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
    let cut = |series: V4, n: usize| std::array::from_fn(|j| if j < n { series[j] } else { 0.0 });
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
        let cs = a.map(cos_sin);
        Self {
            c: cs.map(|x| x.0),
            s: cs.map(|x| x.1),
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
        let mut out = *self;
        for (j, dj) in d.into_iter().enumerate() {
            // Estrin's form, as the shader.
            let d2 = dj * dj;
            let d4 = d2 * d2;
            let cd = (1.0 + d2 * cc[0]) + d4 * ((cc[1] + d2 * cc[2]) + d4 * cc[3]);
            let sd = dj * ((1.0 + d2 * ss[0]) + d4 * ((ss[1] + d2 * ss[2]) + d4 * ss[3]));
            out.c[j] = self.c[j] * cd - self.s[j] * sd;
            out.s[j] = self.s[j] * cd + self.c[j] * sd;
        }
        out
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
            ("base", V3(self.base)),
            ("link1", F(self.link1)),
            ("link2", F(self.link2)),
            ("link3", F(self.link3)),
            ("robot_lo", V4(self.robot_lo)),
            ("robot_hi", V4(self.robot_hi)),
            ("robot_home", V4(self.robot_home)),
            ("track_gain", F(self.track_gain)),
            ("max_speed", F(self.max_speed)),
            ("robot_step", F(self.robot_step)),
            ("robot_cos", V4(self.robot_cos)),
            ("robot_sin", V4(self.robot_sin)),
            ("shoulder", V3(self.shoulder)),
            ("facing", F(self.facing)),
            ("upper_len", F(self.upper_len)),
            ("upper_radius", F(self.upper_radius)),
            ("fore_len", F(self.fore_len)),
            ("fore_radius", F(self.fore_radius)),
            ("grav_upper", F(self.grav_upper)),
            ("grav_fore", F(self.grav_fore)),
            ("rest", V3(self.rest)),
            ("human_lo", V3(self.human_lo)),
            ("human_hi", V3(self.human_hi)),
            ("kp", V3(self.kp)),
            ("kd", V3(self.kd)),
            ("damping", V3(self.damping)),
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
        let v4 = |v: V4| format!("vec4<f32>({})", v.map(f32_lit).join(", "));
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
    pub rq: V4,
    /// Robot joint targets, rad.
    pub rt: V4,
    /// Human joint angles (shoulder pitch, shoulder yaw, elbow pitch), rad.
    pub hq: V3,
    /// Human voluntary joint targets (before tremor), rad.
    pub ht: V3,
    /// Tool tip, world frame, m.
    pub tool: V3,
    /// Itch point, world frame, m.
    pub itch: V3,
    /// 0: the itch is on the upper arm, 1: on the forearm.
    pub itch_limb: f32,
    /// Distance of the itch along its limb's axis from the limb's proximal joint, m.
    pub itch_along: f32,
    /// Outward normal of the itch in the limb frame: component along the lateral axis.
    pub itch_lat: f32,
    /// Outward normal of the itch in the limb frame: component along the anterior axis.
    pub itch_perp: f32,
    /// Contact point of the last counted scratch, in the itch limb's frame, m.
    pub last: V3,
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
    pub skp: V3,
    /// 1 / (b + s·Kd + h·s·Kp) per human joint: the inverse diagonal of the implicit
    /// step, rad/(N·m·s).
    pub dinv: V3,
    /// Human joint limits, scaled about the resting pose by limit_scale, rad.
    pub lo: V3,
    pub hi: V3,
    /// Tremor amplitude per human joint, rad.
    pub tremor: V3,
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
        let a12 = q[1] + q[2];
        Trig::of([q[0], q[1], a12, a12 + q[3]])
    }

    /// Tool tip from the robot's trigonometry.
    pub fn tool_of(&self, t: &Trig) -> V3 {
        let l = [self.link1, self.link2, self.link3];
        let r = dot(l, [t.c[1], t.c[2], t.c[3]]);
        let z = dot(l, [t.s[1], t.s[2], t.s[3]]);
        add(self.base, [r * t.c[0], r * t.s[0], z])
    }

    /// Tool tip position for robot joint angles `q`.
    pub fn robot_tool(&self, q: V4) -> V3 {
        self.tool_of(&self.robot_trig(q))
    }

    /// Tool tip and the Jacobian's four columns.
    pub fn robot_jacobian(&self, q: V4) -> (V3, [V3; 4]) {
        let t = self.robot_trig(q);
        let (cb, sb) = (t.c[0], t.s[0]);
        let r3 = self.link3 * t.c[3];
        let z3 = self.link3 * t.s[3];
        let r2 = self.link2 * t.c[2] + r3;
        let z2 = self.link2 * t.s[2] + z3;
        let r1 = self.link1 * t.c[1] + r2;
        let z1 = self.link1 * t.s[1] + z2;
        let tool = add(self.base, [r1 * cb, r1 * sb, z1]);
        let cols = [
            [-r1 * sb, r1 * cb, 0.0],
            [-z1 * cb, -z1 * sb, r1],
            [-z2 * cb, -z2 * sb, r2],
            [-z3 * cb, -z3 * sb, r3],
        ];
        (tool, cols)
    }

    /// Cosines and sines of the human's heading (facing + ψ), θ1 and θ1 + θ3 at
    /// `q` = (θ1, ψ, θ3).
    pub fn human_trig(&self, q: V3) -> Trig {
        Trig::of([self.facing + q[1], q[0], q[0] + q[2], 0.0])
    }

    /// The human arm's pose from its trigonometry.
    pub fn frame_of(&self, t: &Trig) -> HumanFrame {
        let (cy, sy) = (t.c[0], t.s[0]);
        let (c1, s1) = (t.c[1], t.s[1]);
        let (c13, s13) = (t.c[2], t.s[2]);
        let d1 = [-sy * s1, cy * s1, -c1];
        let d2 = [-sy * s13, cy * s13, -c13];
        let elbow = add(self.shoulder, scale(d1, self.upper_len));
        let wrist = add(elbow, scale(d2, self.fore_len));
        HumanFrame {
            elbow,
            wrist,
            d1,
            d2,
            lat: [cy, sy, 0.0],
            a1: [-sy * c1, cy * c1, s1],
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
            select3(self.shoulder, f.elbow, fore),
            select3(f.d1, f.d2, fore),
            if fore {
                self.fore_radius
            } else {
                self.upper_radius
            },
        )
    }

    /// Itch point and its outward unit normal in the world frame.
    pub fn itch_world(&self, f: &HumanFrame, s: &State) -> (V3, V3) {
        let (o, d, radius) = self.itch_limb(f, s);
        let perp = cross(f.lat, d);
        let n = add(scale(f.lat, s.itch_lat), scale(perp, s.itch_perp));
        (add(add(o, scale(d, s.itch_along)), scale(n, radius)), n)
    }

    /// The tool tip against the capsule from `a` along unit `d`.
    pub fn touch(&self, p: V3, a: V3, d: V3, len: f32, radius: f32) -> Touch {
        let pa = sub(p, a);
        let t = dot(pa, d).max(0.0).min(len);
        let c = add(a, scale(d, t));
        let delta = sub(pa, scale(d, t));
        let dist = dot(delta, delta).sqrt();
        let depth = radius + self.tool_radius - dist;
        let inv = 1.0 / dist.max(1e-6);
        let n = scale(delta, inv);
        Touch {
            delta,
            inv,
            n,
            axis: c,
            point: add(c, scale(n, radius)),
            depth,
            force: self.stiffness * depth.max(0.0),
        }
    }

    // ----------------------------------------------------------------------------------
    // Dynamics.

    /// The robot's joint speeds: first-order tracking of `target` with a speed limit (twin
    /// of `robot_speed`).
    pub fn robot_speed(&self, q: V4, target: V4) -> V4 {
        std::array::from_fn(|j| {
            ((target[j] - q[j]) * self.track_gain)
                .max(-self.max_speed)
                .min(self.max_speed)
        })
    }

    /// Gravity torques on (θ1, ψ, θ3) left to the PD after the muscles' compensation: the
    /// negative gradient of the limbs' potential energy, × `grav_res`.
    pub fn gravity(&self, f: &HumanFrame, grav_res: f32) -> V3 {
        scale(
            [
                -(self.grav_upper * f.s1 + self.grav_fore * f.s13),
                0.0,
                -self.grav_fore * f.s13,
            ],
            grav_res,
        )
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
        let m1 = cross(sub(t1.axis, self.shoulder), t1.delta);
        let m2 = cross(sub(t2.axis, self.shoulder), t2.delta);
        let p1 = f.lat[0] * m1[0] + f.lat[1] * m1[1];
        let p2 = f.lat[0] * m2[0] + f.lat[1] * m2[1];
        let g1 = scale([p1, m1[2], 0.0], t1.inv);
        let g2 = scale(
            [p2, m2[2], p2 - self.upper_len * dot(t2.delta, f.a1)],
            t2.inv,
        );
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
        let contact = add(scale(g1, -t1.force), scale(g2, -t2.force));
        let tau = add(self.human_torque(p, q, f, qstar), contact);
        // (D + w1·g1·g1ᵀ + w2·g2·g2ᵀ)·dq = h·τ, D diagonal.
        let y = mul(scale(tau, self.h), p.dinv);
        let u1 = mul(g1, p.dinv);
        let u2 = mul(g2, p.dinv);
        let g12 = dot(g1, u2);
        let m00 = 1.0 + w1 * dot(g1, u1);
        let m01 = w1 * g12;
        let m10 = w2 * g12;
        let m11 = 1.0 + w2 * dot(g2, u2);
        let r1 = w1 * dot(g1, y);
        let r2 = w2 * dot(g2, y);
        let inv_det = 1.0 / (m00 * m11 - m01 * m10);
        let z1 = (m11 * r1 - m01 * r2) * inv_det;
        let z2 = (m00 * r2 - m10 * r1) * inv_det;
        let dq = sub(sub(y, scale(u1, z1)), scale(u2, z2));
        clamp3(add(q, dq), p.lo, p.hi)
    }

    /// One robot sub-step, with the trigonometry carried along:
    /// it turns by the step v·h itself, not by the difference of the rounded angles (a
    /// shader compiler may fold (q + v·h) − q into v·h).
    pub fn robot_advance(&self, q: V4, target: V4, t: &Trig) -> (V4, Trig) {
        let v = self.robot_speed(q, target);
        let v12 = v[1] + v[2];
        let d = [v[0], v[1], v12, v12 + v[3]].map(|x| x * self.h);
        let q1 = std::array::from_fn(|j| q[j] + v[j] * self.h);
        (q1, t.rotate_with(d, self.robot_cos, self.robot_sin))
    }

    /// The joints moved from `q` to `q1`, their trigonometry rotated along.
    pub(crate) fn human_moved(q: V3, t: &Trig, q1: V3) -> (V3, Trig) {
        let d1 = q1[0] - q[0];
        let d = [q1[1] - q[1], d1, d1 + (q1[2] - q[2]), 0.0];
        (q1, t.rotate(d))
    }

    /// One human sub-step, with the trigonometry carried along.
    pub fn human_advance(&self, p: &Params, q: V3, t: &Trig, qstar: V3, tool: V3) -> (V3, Trig) {
        let q1 = self.human_substep(p, q, &self.frame_of(t), qstar, tool);
        Self::human_moved(q, t, q1)
    }

    /// The joint torques of the PD and the uncompensated gravity.
    pub fn human_torque(&self, p: &Params, q: V3, f: &HumanFrame, qstar: V3) -> V3 {
        add(mul(p.skp, sub(qstar, q)), self.gravity(f, p.grav_res))
    }

    /// [`Self::human_advance`] with no contact (the UKF's model): both contact weights and
    /// forces are zero there, so the
    /// Woodbury terms vanish exactly and this gives the same values.
    pub fn human_free_advance(&self, p: &Params, q: V3, t: &Trig, qstar: V3) -> (V3, Trig) {
        let y = mul(
            scale(self.human_torque(p, q, &self.frame_of(t), qstar), self.h),
            p.dinv,
        );
        Self::human_moved(q, t, clamp_to(add(q, y), p.lo, p.hi))
    }

    /// Contact forces and the scratch candidate at the end of a step.
    pub fn measure(&self, s: &State, f: &HumanFrame) -> Measure {
        let (itch, _) = self.itch_world(f, s);
        let t1 = self.touch(
            s.tool,
            self.shoulder,
            f.d1,
            self.upper_len,
            self.upper_radius,
        );
        let t2 = self.touch(s.tool, f.elbow, f.d2, self.fore_len, self.fore_radius);
        // Squared distances against the squared radius: no square roots (as the shader).
        let (e1, e2) = (sub(t1.point, itch), sub(t2.point, itch));
        let r2 = self.scratch_radius * self.scratch_radius;
        let near1 = t1.depth > 0.0 && dot(e1, e1) < r2;
        let near2 = t2.depth > 0.0 && dot(e2, e2) < r2;
        let f_target = (if near1 { t1.force } else { 0.0 }) + (if near2 { t2.force } else { 0.0 });
        let fore = s.itch_limb > 0.5;
        let (o, d, _) = self.itch_limb(f, s);
        let cp = select3(t1.point, t2.point, fore);
        let rel = sub(cp, o);
        let local = [dot(rel, d), dot(rel, f.lat), dot(rel, cross(f.lat, d))];
        Measure {
            itch,
            f_target,
            f_total: t1.force + t2.force,
            local,
            touching: if fore { near2 } else { near1 },
        }
    }

    // ----------------------------------------------------------------------------------
    // Per-env parameters, reset, step, observation.

    pub fn make_params(&self, xi: &[f32; MAX_PARAMS], _key: &RngKey) -> Params {
        let s = xi[0];
        let l = xi[1];
        let skp = scale(self.kp, s);
        let den = add(add(self.damping, scale(self.kd, s)), scale(skp, self.h));
        let dinv = [1.0 / den[0], 1.0 / den[1], 1.0 / den[2]];
        Params {
            strength: s,
            grav_res: 1.0 - s * self.gravity_comp,
            skp,
            dinv,
            lo: add(self.rest, scale(sub(self.human_lo, self.rest), l)),
            hi: add(self.rest, scale(sub(self.human_hi, self.rest), l)),
            tremor: [xi[2], xi[3], xi[4]],
        }
    }

    pub fn reset(&self, _p: &Params, key: &RngKey, desync: bool) -> State {
        let fore = key.uniform(streams::RESET + 64) >= self.p_upper;
        let frac =
            self.along_lo + (self.along_hi - self.along_lo) * key.uniform(streams::RESET + 65);
        let phi = std::f32::consts::PI * (key.uniform(streams::RESET + 66) - 0.5);
        let mut s = State {
            rq: self.robot_home,
            rt: self.robot_home,
            hq: self.rest,
            ht: self.rest,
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
        s.tool = self.robot_tool(s.rq);
        let m = self.measure(&s, &self.human_frame(s.hq));
        s.itch = m.itch;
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
        let f = self.human_frame(s.hq);
        let (itch, n) = self.itch_world(&f, s);
        let (_, d, _) = self.itch_limb(&f, s);
        let e = sub(s.tool, itch);
        let et = sub(e, scale(n, dot(e, n)));
        let near = dot(et, et) < self.capture * self.capture;
        let sign = if (s.step / self.rub_period) & 1 == 0 {
            1.0
        } else {
            -1.0
        };
        let press = add(
            add(itch, scale(n, self.tool_radius - self.press)),
            scale(d, self.rub_amp * sign),
        );
        let hover = add(itch, scale(n, self.hover));
        let goal = select3(hover, press, near);
        let (tool_t, j) = self.robot_jacobian(s.rt);
        let err = sub(goal, tool_t);
        let l2 = self.dls_lambda2;
        let outer = |k: usize| {
            add(
                add(
                    add(scale(j[0], j[0][k]), scale(j[1], j[1][k])),
                    scale(j[2], j[2][k]),
                ),
                scale(j[3], j[3][k]),
            )
        };
        let m0 = add(outer(0), [l2, 0.0, 0.0]);
        let m1 = add(outer(1), [0.0, l2, 0.0]);
        let m2 = add(outer(2), [0.0, 0.0, l2]);
        let y = solve3(m0, m1, m2, err);
        let inv = 1.0 / self.robot_step;
        let a = [
            dot(j[0], y) * inv,
            dot(j[1], y) * inv,
            dot(j[2], y) * inv,
            dot(j[3], y) * inv,
        ];
        let big = a[0].abs().max(a[1].abs()).max(a[2].abs().max(a[3].abs()));
        let k = 1.0 / big.max(1.0);
        [a[0] * k, a[1] * k, a[2] * k, a[3] * k]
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
            [a[0], a[1], a[2], a[3]]
        };
        let rt = clamp4(
            [
                s.rt[0] + ar[0] * self.robot_step,
                s.rt[1] + ar[1] * self.robot_step,
                s.rt[2] + ar[2] * self.robot_step,
                s.rt[3] + ar[3] * self.robot_step,
            ],
            self.robot_lo,
            self.robot_hi,
        );
        let ah = if self.coop != 0 {
            [a[4], a[5], a[6]]
        } else {
            [0.0; 3]
        };
        let mut an = ah;
        if self.noise_std > 0.0 {
            let base = NOISE_STREAM + 3 * s.step;
            let z = [key.normal(base), key.normal(base + 1), key.normal(base + 2)];
            an = clamp3(add(ah, scale(z, self.noise_std)), [-1.0; 3], [1.0; 3]);
        }
        let command = add(s.ht, scale(an, self.human_step));
        let ht = clamp_to(command, p.lo, p.hi);
        let sign = if s.step & 1 == 0 { 1.0 } else { -1.0 };
        let qstar = add(ht, scale(p.tremor, sign));
        let tool0 = s.tool;
        let mut rq = s.rq;
        let hq_start = s.hq;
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
        s.rq = rq;
        s.rt = rt;
        s.hq = hq;
        s.ht = ht;
        s.tool = tool;
        let m = self.measure(s, &self.frame_of(&htrig));
        let moved = sub(m.local, s.last);
        let scratch = m.touching
            && dot(moved, moved) > self.scratch_move * self.scratch_move
            && m.f_target < self.scratch_force;
        s.last = select3(s.last, m.local, scratch);
        s.itch = m.itch;
        s.f_target = m.f_target;
        s.f_total = m.f_total;
        s.step += 1;
        let now = s.step as f32 * self.dt;
        if scratch && s.first_scratch < 0.0 {
            s.first_scratch = now;
        }
        let dist = length(sub(m.itch, tool));
        let a_norm =
            (dot([ar[0], ar[1], ar[2]], [ar[0], ar[1], ar[2]]) + ar[3] * ar[3] + dot(ah, ah))
                .sqrt();
        let speed = length(sub(tool, tool0)) * (1.0 / self.dt);
        let sc = if scratch { 1.0 } else { 0.0 };
        if trace.measuring() {
            let vel = scale(sub(hq, hq_start), 1.0 / self.dt);
            let mut row = [0.0; MEASURE_DIM];
            row[..3].copy_from_slice(&hq);
            row[3..6].copy_from_slice(&vel);
            row[6..9].copy_from_slice(&ht);
            row[9] = m.f_total;
            row[10..].copy_from_slice(&command);
            trace.measure(&row, key, s.step);
        }
        let reward = -self.w_dist * dist - self.w_action * a_norm + self.w_scratch * sc
            - self.w_vel * speed
            - self.w_force * (m.f_target - self.force_limit).max(0.0);
        if trace.enabled() {
            trace.push(&[
                now, tool[0], tool[1], tool[2], m.itch[0], m.itch[1], m.itch[2], hq[0], hq[1],
                hq[2], dist, speed, m.f_target, m.f_total, sc, reward,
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
        let b = self.base;
        obs[0..3].copy_from_slice(&sub(s.tool, b));
        obs[3..6].copy_from_slice(&sub(s.tool, s.itch));
        obs[6..9].copy_from_slice(&sub(s.itch, b));
        obs[9..13].copy_from_slice(&s.rq);
        obs[13..16].copy_from_slice(&s.hq);
        obs[16] = s.f_target;
        obs[17] = s.f_total;
    }
}
