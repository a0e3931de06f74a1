//! The octorotor's equations over [`Real`] (one env's `f32` or a batch of env lanes): the
//! reference trajectories, the cascade PD controller and allocation, the backward-Euler
//! motors and the quaternion RK4 rigid body, operation for operation as in
//! `shaders/envs/octorotor/octorotor.wgsl` (products commuted to put the lane operand first, sums in the
//! shader's order, so every lane gives the scalar path's bits). The Euler angles' `atan2`
//! and `asin` are [`crate::engine::lanes`]' polynomials, which the shader evaluates too
//! (`poly_atan2`, `poly_asin` in `shaders/engine/common.wgsl`).

use crate::engine::lanes::{asin, atan2, Real};
use crate::engine::vector::{v3, v4, V3, V4};

use super::model::{GpuConfig, C45, REF_LEMNISCATE, REF_WAYPOINTS};

/// R(q)·e_z of a unit quaternion q = (w, x, y, z), its w in `q.x` as in the shader.
#[inline(always)]
pub fn quat_rotate_z<R: Real>(q: V4<R>) -> V3<R> {
    let [w, x, y, z] = q.to_array();
    v3(
        (x * z + w * y) * 2.0,
        (y * z - w * x) * 2.0,
        R::splat(1.0) - (x * x + y * y) * 2.0,
    )
}

/// ZYX Euler angles (φ, θ, ψ) of a unit quaternion.
#[inline(always)]
pub fn euler_of<R: Real>(q: V4<R>) -> V3<R> {
    let [w, x, y, z] = q.to_array();
    let one = R::splat(1.0);
    let roll = atan2((w * x + y * z) * 2.0, one - (x * x + y * y) * 2.0);
    let pitch = asin(((w * y - z * x) * 2.0).clamp(-1.0, 1.0));
    let yaw = atan2((w * z + x * y) * 2.0, one - (y * y + z * z) * 2.0);
    v3(roll, pitch, yaw)
}

/// The rigid body: position, velocity, attitude (w, x, y, z; its w in `q.x` as in the
/// shader), body rates.
#[derive(Clone, Copy)]
pub struct Body<R> {
    pub p: V3<R>,
    pub v: V3<R>,
    pub q: V4<R>,
    pub w: V3<R>,
}

/// What one rotor's backward-Euler step needs of a control period (twin of the shader's
/// `MotorPlan`): the speeds below which the root lies on the V_max piece and above which on
/// the 0 V piece, g·v0 and g. Made once per period, used by every motor sub-step of it.
#[derive(Clone, Copy)]
pub struct MotorPlan<R> {
    w_sat_hi: R,
    w_sat_lo: R,
    gv_lin: R,
    g: R,
}

impl GpuConfig {
    /// The position reference at time `t`, s.
    #[inline(always)]
    pub fn reference_at<R: Real>(&self, t: R) -> V3<R> {
        let xyz = |w: &[f32; 4]| v3(R::splat(w[1]), R::splat(w[2]), R::splat(w[3]));
        match self.ref_kind {
            REF_WAYPOINTS => {
                let mut out = xyz(&self.waypoints[0]);
                for j in 1..self.n_waypoints as usize {
                    let (a, b) = (self.waypoints[j - 1], self.waypoints[j]);
                    let frac = (t - a[0]) / (b[0] - a[0]);
                    let lerp = |k: usize| frac * (b[k] - a[k]) + a[k];
                    let between = [lerp(1), lerp(2), lerp(3)];
                    let (past, inside) = (t.ge(R::splat(b[0])), t.gt(R::splat(a[0])));
                    for k in 0..3 {
                        out[k] = R::select(past, xyz(&b)[k], R::select(inside, between[k], out[k]));
                    }
                }
                out
            }
            REF_LEMNISCATE => {
                let ph = t * (2.0 * std::f32::consts::PI) / self.lem_period;
                let s = ph.sin();
                v3(
                    s * self.lem_amp + self.goal[0],
                    s * self.lem_amp * ph.cos() + self.goal[1],
                    R::splat(self.goal[2] + 0.0),
                )
            }
            _ => xyz(&[0.0, self.goal[0], self.goal[1], self.goal[2]]),
        }
    }

    /// Cascade PD (position → attitude, altitude) and allocation at time `t`: the rotor
    /// speed references; `gains` are (Kpx, Kdx, Kpy, Kdy).
    #[inline(always)]
    pub fn controller_at<R: Real>(&self, x: &Body<R>, t: R, gains: &[R; 4]) -> [R; 8] {
        let q = x.q;
        let eta = euler_of(q);
        let pref = self.reference_at(t);
        let ex = pref.x - x.p.x;
        let ey = pref.y - x.p.y;
        // cos ψ and sin ψ straight from the quaternion (ψ = atan2(yn, yd)).
        let yn = (q.x * q.w + q.y * q.z) * 2.0;
        let yd = R::splat(1.0) - (q.z * q.z + q.w * q.w) * 2.0;
        let yr = R::splat(1.0) / (yn * yn + yd * yd).sqrt();
        let (cy, sy) = (yd * yr, yn * yr);
        let exb = ex * cy + ey * sy;
        let eyb = ey * cy - ex * sy;
        let [vx, vy, vz] = x.v.to_array();
        let clip = self.angle_clip;
        let theta_d = ((exb - vx) * gains[0] - vx * gains[1]).clamp(-clip, clip);
        let phi_d = (-((eyb - vy) * gains[2] - vy * gains[3])).clamp(-clip, clip);
        let tx = ((eta.x - phi_d) * self.kp_att + x.w.x * self.kd_att) * -self.ixx;
        let ty = ((eta.y - theta_d) * self.kp_att + x.w.y * self.kd_att) * -self.iyy;
        let tz = (eta.z * self.kp_att + x.w.z * self.kd_att) * -self.izz;
        let thrust =
            (R::splat(self.g) - vz * self.kd_z - (x.p.z - pref.z) * self.kp_z) * self.mass;
        let u = [thrust, tx, ty, tz];
        let mut w_ref = [R::splat(0.0); 8];
        for (i, w) in w_ref.iter_mut().enumerate() {
            let m = if i < 4 {
                &self.alloc_lo
            } else {
                &self.alloc_hi
            };
            let r = i % 4;
            let w2 = u[0] * m[0][r] + u[1] * m[1][r] + u[2] * m[2][r] + u[3] * m[3][r];
            *w = w2.clamp(0.0, self.w2_max).sqrt();
        }
        w_ref
    }

    /// The speed controller's voltage at ω = 0 before the clip: v(ω) = v0 − k_ω·ω.
    #[inline(always)]
    pub(crate) fn speed_law_v0<R: Real>(&self, w_ref: R) -> R {
        w_ref * (w_ref * (self.r0 * self.d / self.km) + (self.k_w + self.ke))
    }

    /// The period-constant part of the motor step towards `w_ref` with g = km / R.
    #[inline(always)]
    pub fn motor_plan<R: Real>(&self, w_ref: R, g: R) -> MotorPlan<R> {
        let a = self.izzm / self.h_motor;
        let v0 = self.speed_law_v0(w_ref);
        let w_hi = (v0 - self.v_max) * self.inv_k_w;
        let w_lo = v0 * self.inv_k_w;
        let bq_sat = g * self.ke + a;
        // F(w_x) + a·ω = w_x·(d·w_x + g·ke + a), less g·V_max on the V_max piece.
        let f_hi = w_hi * (w_hi * self.d + bq_sat) - g * self.v_max;
        let f_lo = w_lo * (w_lo * self.d + bq_sat);
        let inv_a = 1.0 / a;
        MotorPlan {
            w_sat_hi: R::select(w_hi.gt(R::splat(0.0)), f_hi * inv_a, R::splat(-3.0e38)),
            w_sat_lo: f_lo * inv_a,
            gv_lin: g * v0,
            g,
        }
    }

    /// One backward-Euler step of the motor with its speed controller at the new ω. The
    /// implicit residual is increasing, so where ω lies against the plan's two speeds picks
    /// the piece; one root solves it.
    #[inline(always)]
    pub fn motor_step_planned<R: Real>(&self, w: R, m: &MotorPlan<R>) -> R {
        let a = self.izzm / self.h_motor;
        let sat_hi = w.lt(m.w_sat_hi);
        let sat = sat_hi | w.gt(m.w_sat_lo);
        // bq = g·(k_ω + ke) + a on the linear piece, g·ke + a on the clipped ones.
        let bq = m.g * R::select(sat, R::splat(self.ke), R::splat(self.k_w + self.ke)) + a;
        let g_vmax = m.g * R::select(sat_hi, R::splat(self.v_max), R::splat(0.0));
        let gv = R::select(sat, g_vmax, m.gv_lin);
        self.motor_root(bq, w * a + gv)
    }

    /// Thrust and body torques of the rotors at speeds `rotor` (the sums in the
    /// shader's `substep`).
    #[inline(always)]
    pub fn forces<R: Real>(&self, rotor: &[R; 8]) -> (R, V3<R>) {
        // The geometry of ROLL_ARM, PITCH_ARM and YAW_SIGN written out (as in the shader):
        // rotors 1, 3, 5, 7 turn one way, 2, 4, 6, 8 the other.
        let w = rotor.map(|w| w * w);
        let odd = (w[0] + w[2]) + (w[4] + w[6]);
        let even = (w[1] + w[3]) + (w[5] + w[7]);
        let roll = (w[0] - w[4]) + ((w[1] + w[7]) - (w[3] + w[5])) * C45;
        let pitch = (w[6] - w[2]) + ((w[5] + w[7]) - (w[1] + w[3])) * C45;
        let bl = self.b * self.arm;
        (
            (odd + even) * self.b,
            v3(roll * bl, pitch * bl, (even - odd) * self.d),
        )
    }

    /// Classical RK4 of the rigid body with the attitude renormalised, in the shader's form:
    /// ṗ = v and v̇ = R(q)·e_z·T/m − g·e_z depend on neither p nor v,
    /// so the stages carry only q and ω, and with z_i = R(q_i)·e_z the combination is
    /// p⁺ = p + h·v + (h²/6)·(T/m·(z1 + z2 + z3) − 3g·e_z), v⁺ = v + (h/6)·T/m·(z1 + 2z2 + 2z3 +
    /// z4) − h·g·e_z. The attitude stages use 2q̇ = q ⊗ (0, ω), the ½ folded into the steps.
    #[inline(always)]
    pub(crate) fn body_rk4<R: Real>(
        &self,
        x: &Body<R>,
        thrust: R,
        tau: V3<R>,
        inv_mass: R,
        h: f32,
    ) -> Body<R> {
        // 2q̇ = q ⊗ (0, ω), written out (the shader's qv is q.yzw).
        #[inline(always)]
        fn quat_rate2<R: Real>(q: V4<R>, w: V3<R>) -> V4<R> {
            let d = q.y * w.x + (q.z * w.y + q.w * w.z);
            v4(
                -d,
                q.x * w.x + (q.z * w.z - q.w * w.y),
                q.x * w.y + (q.w * w.x - q.y * w.z),
                q.x * w.z + (q.y * w.y - q.z * w.x),
            )
        }
        // J⁻¹·(τ − ω × Jω) for the diagonal J.
        let gyro = v3(
            (self.iyy - self.izz) * self.inv_ixx,
            (self.izz - self.ixx) * self.inv_iyy,
            (self.ixx - self.iyy) * self.inv_izz,
        );
        let tau_j = v3(
            tau.x * self.inv_ixx,
            tau.y * self.inv_iyy,
            tau.z * self.inv_izz,
        );
        let omega_rate = |w: V3<R>| {
            v3(
                w.y * w.z * gyro.x + tau_j.x,
                w.z * w.x * gyro.y + tau_j.y,
                w.x * w.y * gyro.z + tau_j.z,
            )
        };
        let a_thrust = thrust * inv_mass;
        let (hq, hw) = (0.25 * h, 0.5 * h);
        // One stage's R(q)·e_z, 2q̇ and ω̇.
        let stage = |q: V4<R>, w: V3<R>| (quat_rotate_z(q), quat_rate2(q, w), omega_rate(w));
        // Each `a * s + b` is the shader's fma(a, vec(s), b).
        let (z1, dq1, dw1) = stage(x.q, x.w);
        let (z2, dq2, dw2) = stage(dq1 * hq + x.q, dw1 * hw + x.w);
        let (z123, dq, dw) = (z1 + z2, dq2 * 2.0 + dq1, dw2 * 2.0 + dw1);
        let (z3, dq3, dw3) = stage(dq2 * hq + x.q, dw2 * hw + x.w);
        let (z123, dq, dw) = (z123 + z3, dq3 * 2.0 + dq, dw3 * 2.0 + dw);
        let (z4, dq4, dw4) = stage(dq3 * (0.5 * h) + x.q, dw3 * h + x.w);
        let dq = dq + dq4;
        let dw = dw + dw4;
        let z1224 = z123 * 2.0 + (z4 - z1);
        // The e_z terms: a zero x and y (adding −0 changes no value), −3g and −6g in z. Each
        // state gets its increment as one product (the shader's grouping).
        let h6 = h / 6.0;
        let q = dq * (h / 12.0) + x.q;
        let n = (q.x * q.x + (q.y * q.y + (q.z * q.z + q.w * q.w))).sqrt();
        let inv = R::splat(1.0) / n;
        Body {
            p: v3(
                (z123.x * a_thrust * h6 + x.v.x) * h + x.p.x,
                (z123.y * a_thrust * h6 + x.v.y) * h + x.p.y,
                ((z123.z * a_thrust + (-3.0 * self.g)) * h6 + x.v.z) * h + x.p.z,
            ),
            v: v3(
                z1224.x * a_thrust * h6 + x.v.x,
                z1224.y * a_thrust * h6 + x.v.y,
                (z1224.z * a_thrust + (-6.0 * self.g)) * h6 + x.v.z,
            ),
            q: q.map(|c| c * inv),
            w: dw * (h / 6.0) + x.w,
        }
    }

    /// One control period of the motors and the body towards the speed references `w_ref`,
    /// with the env's g = km / R per rotor and 1 / mass.
    #[inline(always)]
    pub fn integrate<R: Real>(
        &self,
        g: &[R; 8],
        inv_mass: R,
        x: &mut Body<R>,
        rotor: &mut [R; 8],
        w_ref: &[R; 8],
    ) {
        let inv_m = 1.0 / self.motor_substeps as f32;
        let mut plans = [self.motor_plan(w_ref[0], g[0]); 8];
        for i in 1..8 {
            plans[i] = self.motor_plan(w_ref[i], g[i]);
        }
        for _ in 0..self.substeps {
            // The body sees the mean of the forces after each motor sub-step.
            let (mut thrust, mut tau) = (R::splat(0.0), V3::splat(R::splat(0.0)));
            for _ in 0..self.motor_substeps {
                for i in 0..8 {
                    rotor[i] = self.motor_step_planned(rotor[i], &plans[i]);
                }
                let (t, q) = self.forces(rotor);
                thrust = thrust + t;
                tau = tau + q;
            }
            let inv_m = R::splat(inv_m);
            *x = self.body_rk4(x, thrust * inv_m, tau.map(|c| c * inv_m), inv_mass, self.h);
        }
    }
}
