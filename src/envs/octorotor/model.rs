//! The octorotor's production integrator in f32: the CPU twin of `shaders/envs/octorotor/octorotor.wgsl`,
//! operation for operation (controller, allocation, backward-Euler motors, quaternion RK4
//! rigid body, reference trajectories, reward).

use bytemuck::{Pod, Zeroable};

use crate::engine::lanes::Real;
use crate::engine::rng::{streams, RngKey};
use crate::engine::spec::{StepOutcome, TraceSink, MAX_ACTION};
use crate::gpu::twins::{layout, Layout};
use crate::gpu::wgsl::{const_struct, Lit};
use crate::randomize::MAX_PARAMS;

use crate::engine::vector::{v3, v4, V3, V4};

pub use super::physics::{euler_of, quat_rotate_z, Body};

pub const N_ROTORS: usize = 8;
pub const TRACE_DIM: usize = 15;
/// Measurement signals per control step: 8 rotor speeds, 8 voltages, 8 currents.
pub const MEASURE_DIM: usize = 24;
pub(crate) const C45: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Rotor lever arms in units of l (rows 2 and 3 of the mixer matrix A) and yaw signs (row 4).
pub const ROLL_ARM: [f32; 8] = [1.0, C45, 0.0, -C45, -1.0, -C45, 0.0, C45];
pub const PITCH_ARM: [f32; 8] = [0.0, -C45, -1.0, -C45, 0.0, C45, 1.0, C45];
pub const YAW_SIGN: [f32; 8] = [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0];

pub const REF_STEP: u32 = 0;
pub const REF_WAYPOINTS: u32 = 1;
pub const REF_LEMNISCATE: u32 = 2;

/// Everything constant across envs, packed; the shader's `EnvConfig` is generated from it
/// ([`GpuConfig::fields`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, serde::Serialize)]
pub struct GpuConfig {
    pub g: f32,
    pub mass: f32,
    pub arm: f32,
    pub b: f32,
    pub d: f32,
    pub w2_max: f32,
    pub ixx: f32,
    pub iyy: f32,
    pub izz: f32,
    pub r0: f32,
    pub km: f32,
    pub ke: f32,
    pub izzm: f32,
    pub k_w: f32,
    pub v_max: f32,
    pub kp_att: f32,
    pub kd_att: f32,
    pub kp_z: f32,
    pub kd_z: f32,
    pub angle_clip: f32,
    pub dt: f32,
    pub h: f32,
    pub term_dist: f32,
    pub lem_amp: f32,
    pub lem_period: f32,
    pub inv_k_w: f32,
    pub inv_ixx: f32,
    pub inv_iyy: f32,
    pub inv_izz: f32,
    pub settle_band: f32,
    /// Motor sub-step, h / motor_substeps, s.
    pub h_motor: f32,
    pub substeps: u32,
    /// Backward-Euler motor steps per rigid-body sub-step.
    pub motor_substeps: u32,
    pub max_steps: u32,
    pub decision: u32,
    pub obs_error: u32,
    pub ref_kind: u32,
    pub n_waypoints: u32,
    pub _pad: [u32; 2],
    pub goal: [f32; 4],
    /// Columns of the 4×4 map (T, τx, τy, τz) → (ω²_1..4).
    pub alloc_lo: [[f32; 4]; 4],
    /// Columns of the 4×4 map (T, τx, τy, τz) → (ω²_5..8).
    pub alloc_hi: [[f32; 4]; 4],
    pub waypoints: [[f32; 4]; 16],
}

pub const GPU_CONFIG_BYTES: usize = 560;
const _: () = assert!(std::mem::size_of::<GpuConfig>() == GPU_CONFIG_BYTES);

/// Mirrors `State` in the shader (92 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct State {
    pub px: f32,
    pub py: f32,
    pub pz: f32,
    pub vx: f32,
    pub vy: f32,
    pub vz: f32,
    pub qw: f32,
    pub qx: f32,
    pub qy: f32,
    pub qz: f32,
    pub wx: f32,
    pub wy: f32,
    pub wz: f32,
    pub rotor: [f32; 8],
    pub step: u32,
    /// Last control step after which |x − x_ref| ≥ the settling band.
    pub x_unsettled: u32,
}

/// Mirrors `Params` in the shader (80 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Params {
    /// km / R per rotor, with R the winding resistance (what the motor model uses).
    pub g: [f32; 8],
    /// R per rotor, Ω: the R̂ the observation tells, as the oracle tells it (an estimator of
    /// `sysid`, noisy oracle included, replaces it in the observation).
    pub r: [f32; 8],
    /// The plant's mass, kg.
    pub mass: f32,
    pub inv_mass: f32,
    pub _pad: [f32; 2],
}

/// The layouts of [`State`] and [`Params`] against the shader's.
pub(crate) fn layouts() -> Vec<Layout> {
    vec![
        layout!(super::OCTOROTOR, "State" = State {
            px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, rotor, step, x_unsettled,
        }),
        layout!(super::OCTOROTOR, "Params" = Params {
            g, r, mass, inv_mass, _pad => ["_pad0", "_pad1"],
        }),
    ]
}

impl Params {
    /// Winding resistance of rotor `i`, Ω.
    pub fn resistance(&self, km: f32, i: usize) -> f32 {
        km / self.g[i]
    }
}

impl State {
    pub fn position(&self) -> [f32; 3] {
        [self.px, self.py, self.pz]
    }
    pub fn quat(&self) -> [f32; 4] {
        [self.qw, self.qx, self.qy, self.qz]
    }
    /// ZYX Euler angles (φ, θ, ψ).
    pub fn euler(&self) -> [f32; 3] {
        euler_of(self.quat().into()).into()
    }
}

/// Hamilton product of quaternions (w, x, y, z), each w in `x` as in the shader.
pub fn quat_mul(a: V4, b: V4) -> V4 {
    v4(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x,
    )
}

/// The rigid-body part of a state.
pub(crate) fn body_of(s: &State) -> Body<f32> {
    Body {
        p: v3(s.px, s.py, s.pz),
        v: v3(s.vx, s.vy, s.vz),
        q: s.quat().into(),
        w: v3(s.wx, s.wy, s.wz),
    }
}

/// Writes the rigid-body part of a state.
pub(crate) fn set_body(s: &mut State, x: &Body<f32>) {
    [s.px, s.py, s.pz] = x.p.into();
    [s.vx, s.vy, s.vz] = x.v.into();
    [s.qw, s.qx, s.qy, s.qz] = x.q.into();
    [s.wx, s.wy, s.wz] = x.w.into();
}

impl GpuConfig {
    /// Every field of the shader's `EnvConfig`, by name (the one list both the WGSL
    /// declaration and its values come from; padding is not part of it).
    pub fn fields(&self) -> Vec<(&'static str, Lit)> {
        use Lit::*;
        vec![
            ("g", F(self.g)),
            ("mass", F(self.mass)),
            ("arm", F(self.arm)),
            ("b", F(self.b)),
            ("d", F(self.d)),
            ("w2_max", F(self.w2_max)),
            ("ixx", F(self.ixx)),
            ("iyy", F(self.iyy)),
            ("izz", F(self.izz)),
            ("r0", F(self.r0)),
            ("km", F(self.km)),
            ("ke", F(self.ke)),
            ("izzm", F(self.izzm)),
            ("k_w", F(self.k_w)),
            ("v_max", F(self.v_max)),
            ("kp_att", F(self.kp_att)),
            ("kd_att", F(self.kd_att)),
            ("kp_z", F(self.kp_z)),
            ("kd_z", F(self.kd_z)),
            ("angle_clip", F(self.angle_clip)),
            ("dt", F(self.dt)),
            ("h", F(self.h)),
            ("term_dist", F(self.term_dist)),
            ("lem_amp", F(self.lem_amp)),
            ("lem_period", F(self.lem_period)),
            ("inv_k_w", F(self.inv_k_w)),
            ("inv_ixx", F(self.inv_ixx)),
            ("inv_iyy", F(self.inv_iyy)),
            ("inv_izz", F(self.inv_izz)),
            ("settle_band", F(self.settle_band)),
            ("h_motor", F(self.h_motor)),
            ("substeps", U(self.substeps)),
            ("motor_substeps", U(self.motor_substeps)),
            ("max_steps", U(self.max_steps)),
            ("decision", U(self.decision)),
            ("obs_error", U(self.obs_error)),
            ("ref_kind", U(self.ref_kind)),
            ("n_waypoints", U(self.n_waypoints)),
            ("goal", V4(self.goal)),
            ("alloc_lo", Mat4(self.alloc_lo)),
            ("alloc_hi", Mat4(self.alloc_hi)),
            ("waypoints", V4Array(self.waypoints.to_vec())),
        ]
    }

    /// `struct EnvConfig` and `const cfg: EnvConfig = EnvConfig(...);`, from [`Self::fields`].
    pub fn wgsl_const(&self) -> String {
        const_struct("EnvConfig", "cfg", &self.fields())
    }

    /// Cascade PD and allocation: the rotor speed references.
    pub fn controller(&self, s: &State, gains: &[f32; MAX_ACTION]) -> [f32; 8] {
        let g = [gains[0], gains[1], gains[2], gains[3]];
        self.controller_at(&body_of(s), s.step as f32 * self.dt, &g)
    }

    /// The positive root ω of d·ω² + bq·ω − c = 0 (bq, c ≥ 0), in the cancellation-free
    /// form: one backward-Euler motor step.
    #[inline(always)]
    pub fn motor_root<R: Real>(&self, bq: R, c: R) -> R {
        c * 2.0 / (bq + (bq * bq + c * (4.0 * self.d)).sqrt())
    }

    /// One backward-Euler step of the motor with its speed controller at the new ω;
    /// `g` = km / R ([`Self::motor_plan`] and [`Self::motor_step_planned`] in one).
    pub fn motor_step(&self, w: f32, w_ref: f32, g: f32) -> f32 {
        self.motor_step_planned(w, &self.motor_plan(w_ref, g))
    }

    /// One 10 ms control period; returns the tracking error after it.
    pub fn control_step(&self, p: &Params, s: &mut State, gains: &[f32; MAX_ACTION]) -> f32 {
        let w_ref = self.controller(s, gains);
        self.control_step_to(p, s, &w_ref)
    }

    /// The voltage the speed controller applies at speed `w` (reference `w_ref`): the linear
    /// law clipped to [0, V_max], as inside [`Self::motor_step`].
    pub fn motor_voltage(&self, w: f32, w_ref: f32) -> f32 {
        (self.speed_law_v0(w_ref) - self.k_w * w).clamp(0.0, self.v_max)
    }

    /// The measurement row after a control step: rotor speeds, then the voltages and the
    /// currents of the last motor sub-step.
    pub fn measure_row(&self, p: &Params, s: &State, w_ref: &[f32; 8]) -> [f32; MEASURE_DIM] {
        let mut row = [0.0; MEASURE_DIM];
        for i in 0..N_ROTORS {
            let w = s.rotor[i];
            let v = self.motor_voltage(w, w_ref[i]);
            row[i] = w;
            row[8 + i] = v;
            row[16 + i] = p.g[i] * (v - self.ke * w) / self.km;
        }
        row
    }

    /// One control period towards the speed references `w_ref`.
    pub fn control_step_to(&self, p: &Params, s: &mut State, w_ref: &[f32; 8]) -> f32 {
        let mut x = body_of(s);
        self.integrate(&p.g, p.inv_mass, &mut x, &mut s.rotor, w_ref);
        set_body(s, &x);
        s.step += 1;
        (x.p - self.reference_at(s.step as f32 * self.dt)).length()
    }

    pub fn trace_row(&self, s: &State) -> [f32; TRACE_DIM] {
        let eta = s.euler();
        let mut row = [0.0; TRACE_DIM];
        row[0] = s.step as f32 * self.dt;
        row[1..4].copy_from_slice(&s.position());
        row[4..7].copy_from_slice(&eta);
        row[7..].copy_from_slice(&s.rotor);
        row
    }

    pub fn make_params(&self, xi: &[f32; MAX_PARAMS], _key: &RngKey) -> Params {
        let mut p = Params::default();
        for i in 0..N_ROTORS {
            let r = xi[i] * self.r0;
            p.g[i] = self.km / r;
            p.r[i] = r;
        }
        p.mass = xi[8];
        p.inv_mass = 1.0 / xi[8];
        p
    }

    /// Hover speed of every rotor for a plant of mass `mass`.
    pub fn hover_speed(&self, mass: f32) -> f32 {
        (mass * self.g / (N_ROTORS as f32 * self.b)).sqrt()
    }

    pub fn reset(&self, p: &Params, key: &RngKey, desync: bool) -> State {
        let mut s = State {
            qw: 1.0,
            rotor: [self.hover_speed(p.mass); 8],
            ..State::default()
        };
        if desync {
            s.step = key.index(streams::RESET + 80, self.max_steps);
        }
        s
    }

    pub fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        let mut out = StepOutcome::default();
        for _ in 0..self.decision {
            let w_ref = self.controller(s, a);
            let e = self.control_step_to(p, s, &w_ref);
            self.settle(s);
            if trace.measuring() {
                trace.measure(&self.measure_row(p, s, &w_ref), key, s.step);
            }
            if trace.enabled() {
                trace.push(&self.trace_row(s));
            } else {
                trace.t += 1;
            }
            if self.score(s, e, &mut out) {
                break;
            }
        }
        self.finish(s, &mut out);
        out
    }

    /// Marks the control step just taken as unsettled when x is outside the band.
    pub(crate) fn settle(&self, s: &mut State) {
        let x_err = (s.px - self.reference_at(s.step as f32 * self.dt)[0]).abs();
        if x_err >= self.settle_band {
            s.x_unsettled = s.step;
        }
    }

    /// Adds the reward of a control step with tracking error `e`; true when it ends the episode.
    pub(crate) fn score(&self, s: &State, e: f32, out: &mut StepOutcome) -> bool {
        out.reward += (10.0 - e) / 10.0;
        out.metric += e;
        out.inner_steps += 1;
        out.terminated = e > self.term_dist;
        out.truncated = !out.terminated && s.step >= self.max_steps;
        out.terminated || out.truncated
    }

    /// The x settling time of the agent step: the end of the last control step outside the
    /// band, −1 if the episode ends outside it (never settled).
    pub(crate) fn finish(&self, s: &State, out: &mut StepOutcome) {
        let never = out.terminated || s.x_unsettled >= s.step;
        out.aux = if never {
            -1.0
        } else {
            s.x_unsettled as f32 * self.dt
        };
    }

    pub fn observe(&self, p: &Params, s: &State, obs: &mut [f32]) {
        obs[..N_ROTORS].copy_from_slice(&p.r);
        if self.obs_error != 0 {
            let e = self.reference_at(s.step as f32 * self.dt) - V3::from(s.position());
            obs[8..11].copy_from_slice(&e.to_array());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::octorotor::{OctoConfig, Octorotor};

    fn cfg() -> GpuConfig {
        Octorotor::new(OctoConfig::default()).unwrap().gpu
    }

    fn rest() -> Body<f32> {
        Body {
            p: V3::splat(0.0),
            v: V3::splat(0.0),
            q: v4(1.0, 0.0, 0.0, 0.0),
            w: V3::splat(0.0),
        }
    }

    #[test]
    fn the_written_out_forces_are_the_arm_and_sign_tables() {
        let c = cfg();
        let rotor = [410.0f32, 395.5, 402.25, 388.0, 420.75, 399.0, 405.5, 391.25];
        let (t, tau) = c.forces(&rotor);
        let w2 = rotor.map(|w| (w as f64).powi(2));
        let dot = |k: &[f32; 8]| (0..8).map(|i| k[i] as f64 * w2[i]).sum::<f64>();
        let (b, l, d) = (c.b as f64, c.arm as f64, c.d as f64);
        let want = [
            dot(&ROLL_ARM) * b * l,
            dot(&PITCH_ARM) * b * l,
            dot(&YAW_SIGN) * d,
        ];
        assert!((t as f64 - b * w2.iter().sum::<f64>()).abs() < 1e-6 * t as f64);
        for k in 0..3 {
            // A wrong sign or rotor would be off by b·l·w² ≈ 1e-1 N·m, far above rounding.
            assert!(
                (tau[k] as f64 - want[k]).abs() < 1e-4,
                "{k}: {} vs {}",
                tau[k],
                want[k]
            );
        }
    }

    #[test]
    fn free_fall_accelerates_at_g() {
        let c = cfg();
        let (thrust, tau) = c.forces(&[0.0; 8]);
        assert_eq!((thrust, tau), (0.0, V3::splat(0.0)));
        let mut x = rest();
        for _ in 0..200 {
            x = c.body_rk4(&x, thrust, tau, 0.5, 0.005);
        }
        // 1 s of free fall: v = −g, z = −g/2 (RK4 is exact for constant acceleration).
        assert!((x.v[2] + c.g).abs() < 1e-4, "v_z {}", x.v[2]);
        assert!((x.p[2] + 0.5 * c.g).abs() < 1e-4, "z {}", x.p[2]);
        assert_eq!(x.p[0], 0.0);
    }

    #[test]
    fn a_torque_free_spinning_body_conserves_angular_momentum() {
        let c = cfg();
        let j = [c.ixx, c.iyy, c.izz];
        let momentum = |x: &Body<f32>| {
            // L_world = R(q)·J·ω via q ⊗ (0, Jω) ⊗ q*.
            let jw = v4(0.0, j[0] * x.w[0], j[1] * x.w[1], j[2] * x.w[2]);
            let conj = v4(x.q[0], -x.q[1], -x.q[2], -x.q[3]);
            let l = quat_mul(quat_mul(x.q, jw), conj);
            [l[1], l[2], l[3]]
        };
        let mut x = Body {
            w: v3(1.0, 0.3, 2.0),
            ..rest()
        };
        let l0 = momentum(&x);
        let energy = |x: &Body<f32>| {
            j[0] * x.w[0] * x.w[0] + j[1] * x.w[1] * x.w[1] + j[2] * x.w[2] * x.w[2]
        };
        let e0 = energy(&x);
        for _ in 0..2000 {
            x = c.body_rk4(&x, c.g * 2.0, V3::splat(0.0), 0.5, 0.005);
        }
        let l1 = momentum(&x);
        for k in 0..3 {
            assert!((l1[k] - l0[k]).abs() < 1e-4, "L {l0:?} → {l1:?}");
        }
        assert!((energy(&x) - e0).abs() / e0 < 1e-4);
        assert!(x.w[0] != 1.0, "the body tumbles: ω changes while L stays");
    }

    #[test]
    fn quaternion_helpers_agree_with_euler_angles() {
        // q for (φ, θ, ψ) = (0.1, −0.2, 0.3), ZYX: q = qz(ψ)·qy(θ)·qx(φ).
        let (r, p, y) = (0.1f32, -0.2f32, 0.3f32);
        let qx = v4((r / 2.0).cos(), (r / 2.0).sin(), 0.0, 0.0);
        let qy = v4((p / 2.0).cos(), 0.0, (p / 2.0).sin(), 0.0);
        let qz = v4((y / 2.0).cos(), 0.0, 0.0, (y / 2.0).sin());
        let q = quat_mul(qz, quat_mul(qy, qx));
        let e = euler_of(q);
        assert!(
            (e[0] - r).abs() < 1e-6 && (e[1] - p).abs() < 1e-6 && (e[2] - y).abs() < 1e-6,
            "{e:?}"
        );
        // R(η)·e_z from the spec's ZYX matrix.
        let z = quat_rotate_z(q);
        let expect = [
            r.cos() * p.sin() * y.cos() + r.sin() * y.sin(),
            r.cos() * p.sin() * y.sin() - r.sin() * y.cos(),
            r.cos() * p.cos(),
        ];
        for k in 0..3 {
            assert!((z[k] - expect[k]).abs() < 1e-6, "{z:?} vs {expect:?}");
        }
    }
}
