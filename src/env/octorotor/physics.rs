//! The octorotor's equations over [`Real`] (one env's `f32` or a batch of env lanes): the
//! reference trajectories, the cascade PD controller and allocation, the backward-Euler
//! motors and the quaternion RK4 rigid body, operation for operation as in
//! `shaders/octorotor.wgsl` (products commuted to put the lane operand first, sums in the
//! shader's order, so every lane gives the scalar path's bits). The Euler angles' `atan2`
//! and `asin` are [`crate::env::lanes`]' polynomials, which the shader evaluates too
//! (`poly_atan2`, `poly_asin` in `shaders/common.wgsl`).

use crate::env::lanes::{asin, atan2, Real};

use super::model::{GpuConfig, PITCH_ARM, REF_LEMNISCATE, REF_WAYPOINTS, ROLL_ARM, YAW_SIGN};

#[inline(always)]
pub(crate) fn add3<R: Real>(a: [R; 3], b: [R; 3]) -> [R; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
pub(crate) fn sub3<R: Real>(a: [R; 3], b: [R; 3]) -> [R; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
pub(crate) fn scale3<R: Real>(a: [R; 3], s: R) -> [R; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
pub(crate) fn len3<R: Real>(a: [R; 3]) -> R {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// R(q)·e_z; twin of `quat_rotate_z`.
#[inline(always)]
pub fn quat_rotate_z<R: Real>(q: [R; 4]) -> [R; 3] {
    let [w, x, y, z] = q;
    [
        (x * z + w * y) * 2.0,
        (y * z - w * x) * 2.0,
        R::splat(1.0) - (x * x + y * y) * 2.0,
    ]
}

/// ZYX Euler angles (φ, θ, ψ) of a unit quaternion; twin of `euler_of`.
#[inline(always)]
pub fn euler_of<R: Real>(q: [R; 4]) -> [R; 3] {
    let [w, x, y, z] = q;
    let one = R::splat(1.0);
    let roll = atan2((w * x + y * z) * 2.0, one - (x * x + y * y) * 2.0);
    let pitch = asin(((w * y - z * x) * 2.0).clamp(-1.0, 1.0));
    let yaw = atan2((w * z + x * y) * 2.0, one - (y * y + z * z) * 2.0);
    [roll, pitch, yaw]
}

/// The rigid body: position, velocity, attitude (w, x, y, z), body rates.
#[derive(Clone, Copy)]
pub struct Body<R> {
    pub p: [R; 3],
    pub v: [R; 3],
    pub q: [R; 4],
    pub w: [R; 3],
}

/// The parts of one rotor's backward-Euler step that depend only on its g = km/R and its
/// speed reference, which hold over a control period: made once per period, used by every
/// motor sub-step of it. The shader's `motor_step` makes the same products at every motor
/// sub-step (a per-period plan there measured no faster on llvmpipe, docs/perf.md); the
/// values, and so the bits, are the same.
#[derive(Clone, Copy)]
pub struct MotorPlan<R> {
    w_hi: R,
    w_lo: R,
    f_hi_rest: R,
    f_hi_gk: R,
    g_vmax: R,
    f_lo_rest: R,
    f_lo_gk: R,
    g_v0: R,
    bq_lin: R,
    bq_sat: R,
    bq2_lin: R,
    bq2_sat: R,
}

impl GpuConfig {
    /// The position reference at time `t`, s.
    #[inline(always)]
    pub fn reference_at<R: Real>(&self, t: R) -> [R; 3] {
        let xyz = |w: &[f32; 4]| [R::splat(w[1]), R::splat(w[2]), R::splat(w[3])];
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
                [
                    s * self.lem_amp + self.goal[0],
                    s * self.lem_amp * ph.cos() + self.goal[1],
                    R::splat(self.goal[2] + 0.0),
                ]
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
        let ex = pref[0] - x.p[0];
        let ey = pref[1] - x.p[1];
        // cos ψ and sin ψ straight from the quaternion (ψ = atan2(yn, yd)).
        let yn = (q[0] * q[3] + q[1] * q[2]) * 2.0;
        let yd = R::splat(1.0) - (q[2] * q[2] + q[3] * q[3]) * 2.0;
        let yr = R::splat(1.0) / (yn * yn + yd * yd).sqrt();
        let (cy, sy) = (yd * yr, yn * yr);
        let exb = ex * cy + ey * sy;
        let eyb = ey * cy - ex * sy;
        let [vx, vy, vz] = x.v;
        let clip = self.angle_clip;
        let theta_d = ((exb - vx) * gains[0] - vx * gains[1]).clamp(-clip, clip);
        let phi_d = (-((eyb - vy) * gains[2] - vy * gains[3])).clamp(-clip, clip);
        let tx = ((eta[0] - phi_d) * self.kp_att + x.w[0] * self.kd_att) * -self.ixx;
        let ty = ((eta[1] - theta_d) * self.kp_att + x.w[1] * self.kd_att) * -self.iyy;
        let tz = (eta[2] * self.kp_att + x.w[2] * self.kd_att) * -self.izz;
        let thrust =
            (R::splat(self.g) - vz * self.kd_z - (x.p[2] - pref[2]) * self.kp_z) * self.mass;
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

    /// The speed controller's voltage at ω = 0 before the clip: v(ω) = v0 − k_ω·ω (twin of
    /// `speed_law_v0`).
    #[inline(always)]
    pub(crate) fn speed_law_v0<R: Real>(&self, w_ref: R) -> R {
        w_ref * self.k_w + w_ref * self.ke + w_ref * (self.r0 * self.d / self.km) * w_ref
    }

    /// The period-constant part of the motor step towards `w_ref` with g = km / R.
    #[inline(always)]
    pub fn motor_plan<R: Real>(&self, w_ref: R, g: R) -> MotorPlan<R> {
        let a = self.izzm / self.h_motor;
        let v0 = self.speed_law_v0(w_ref);
        let w_hi = (v0 - self.v_max) * self.inv_k_w;
        let w_lo = v0 * self.inv_k_w;
        let gk = g * self.ke;
        let bq_lin = g * (self.k_w + self.ke) + a;
        let bq_sat = gk + a;
        MotorPlan {
            w_hi,
            w_lo,
            f_hi_rest: w_hi * self.d * w_hi,
            f_hi_gk: gk * w_hi,
            g_vmax: g * self.v_max,
            f_lo_rest: w_lo * self.d * w_lo,
            f_lo_gk: gk * w_lo,
            g_v0: g * v0,
            bq_lin,
            bq_sat,
            bq2_lin: bq_lin * bq_lin,
            bq2_sat: bq_sat * bq_sat,
        }
    }

    /// One backward-Euler step of the motor with its speed controller at the new ω. The
    /// sign of the (increasing) implicit residual at the speeds where the linear law reaches
    /// V_max and 0 picks the piece; one root solves it (twin of `motor_step` and `motor_root`).
    #[inline(always)]
    pub fn motor_step_planned<R: Real>(&self, w: R, m: &MotorPlan<R>) -> R {
        let a = self.izzm / self.h_motor;
        let zero = R::splat(0.0);
        let f_hi = (m.w_hi - w) * a + m.f_hi_rest + m.f_hi_gk - m.g_vmax;
        let f_lo = (m.w_lo - w) * a + m.f_lo_rest + m.f_lo_gk;
        let sat_hi = m.w_hi.gt(zero) & f_hi.gt(zero);
        let sat = sat_hi | f_lo.lt(zero);
        let g_v_fixed = R::select(sat_hi, m.g_vmax, zero);
        let bq = R::select(sat, m.bq_sat, m.bq_lin);
        let bq2 = R::select(sat, m.bq2_sat, m.bq2_lin);
        let c = w * a + R::select(sat, g_v_fixed, m.g_v0);
        // motor_root(bq, c) with bq² from the plan.
        c * 2.0 / (bq + (bq2 + c * (4.0 * self.d)).sqrt())
    }

    /// Thrust and body torques of the rotors at speeds `rotor` (summed in halves of four,
    /// as the shader's vec4 dot products do).
    #[inline(always)]
    pub fn forces<R: Real>(&self, rotor: &[R; 8]) -> (R, [R; 3]) {
        let w2 = rotor.map(|w| w * w);
        let dot = |c: &[f32; 8]| {
            let half = |o: usize| {
                w2[o] * c[o] + w2[o + 1] * c[o + 1] + w2[o + 2] * c[o + 2] + w2[o + 3] * c[o + 3]
            };
            half(0) + half(4)
        };
        let (bl, d) = (self.b * self.arm, self.d);
        let thrust = dot(&[1.0; 8]) * self.b;
        (
            thrust,
            [
                dot(&ROLL_ARM) * bl,
                dot(&PITCH_ARM) * bl,
                dot(&YAW_SIGN) * d,
            ],
        )
    }

    #[inline(always)]
    fn body_deriv<R: Real>(&self, x: &Body<R>, thrust: R, tau: [R; 3], inv_mass: R) -> Body<R> {
        let rz = quat_rotate_z(x.q);
        let jw = [x.w[0] * self.ixx, x.w[1] * self.iyy, x.w[2] * self.izz];
        let c = [
            x.w[1] * jw[2] - x.w[2] * jw[1],
            x.w[2] * jw[0] - x.w[0] * jw[2],
            x.w[0] * jw[1] - x.w[1] * jw[0],
        ];
        let tm = thrust * inv_mass;
        let (q, w) = (x.q, x.w);
        Body {
            p: x.v,
            v: sub3(
                scale3(rz, tm),
                [R::splat(0.0), R::splat(0.0), R::splat(self.g)],
            ),
            // q ⊗ (0, ω) / 2, written out as in the shader.
            q: [
                -(q[1] * w[0] + q[2] * w[1] + q[3] * w[2]) * 0.5,
                (q[0] * w[0] + (q[2] * w[2] - q[3] * w[1])) * 0.5,
                (q[0] * w[1] + (q[3] * w[0] - q[1] * w[2])) * 0.5,
                (q[0] * w[2] + (q[1] * w[1] - q[2] * w[0])) * 0.5,
            ],
            w: [
                (tau[0] - c[0]) * self.inv_ixx,
                (tau[1] - c[1]) * self.inv_iyy,
                (tau[2] - c[2]) * self.inv_izz,
            ],
        }
    }

    /// Classical RK4 with the attitude renormalised; k1 + 2·k2 + 2·k3 + k4 is accumulated
    /// as each stage is made (the same order of additions).
    #[inline(always)]
    pub(crate) fn body_rk4<R: Real>(
        &self,
        x: &Body<R>,
        thrust: R,
        tau: [R; 3],
        inv_mass: R,
        h: f32,
    ) -> Body<R> {
        #[inline(always)]
        fn each<R: Real>(a: &Body<R>, b: &Body<R>, f: impl Fn(R, R) -> R) -> Body<R> {
            let mut o = *a;
            for i in 0..3 {
                o.p[i] = f(a.p[i], b.p[i]);
                o.v[i] = f(a.v[i], b.v[i]);
                o.w[i] = f(a.w[i], b.w[i]);
            }
            for i in 0..4 {
                o.q[i] = f(a.q[i], b.q[i]);
            }
            o
        }
        let stage = |d: &Body<R>, h: f32| {
            let y = each(x, d, |x, d| x + d * h);
            self.body_deriv(&y, thrust, tau, inv_mass)
        };
        let k1 = self.body_deriv(x, thrust, tau, inv_mass);
        let k2 = stage(&k1, 0.5 * h);
        let acc = each(&k1, &k2, |a, k| a + k * 2.0);
        let k3 = stage(&k2, 0.5 * h);
        let acc = each(&acc, &k3, |a, k| a + k * 2.0);
        let k4 = stage(&k3, h);
        let s = h / 6.0;
        let sum = each(&acc, &k4, |a, k| a + k);
        let mut out = each(x, &sum, |x, k| x + k * s);
        let q = out.q;
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let inv = R::splat(1.0) / n;
        out.q = q.map(|c| c * inv);
        out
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
            let (mut thrust, mut tau) = (R::splat(0.0), [R::splat(0.0); 3]);
            for _ in 0..self.motor_substeps {
                for i in 0..8 {
                    rotor[i] = self.motor_step_planned(rotor[i], &plans[i]);
                }
                let (t, q) = self.forces(rotor);
                thrust = thrust + t;
                tau = add3(tau, q);
            }
            let inv_m = R::splat(inv_m);
            *x = self.body_rk4(x, thrust * inv_m, scale3(tau, inv_m), inv_mass, self.h);
        }
    }
}
