//! An independent fine-step reference of the same equations, in f64: Euler angles with
//! W(η) (no quaternions), the motor ODE with its speed controller inside the right-hand
//! side (no implicit step), and classic RK4 of the whole 20-state system at a small step.
//! It is the ground truth the production integrator's accuracy is measured against.

use super::model::{PITCH_ARM, ROLL_ARM, YAW_SIGN};
use super::{OctoConfig, N_ROTORS};

/// 12 rigid-body states (p, v, η, ω_b) then 8 rotor speeds.
type X = [f64; 20];

/// A flight of the fine reference: per control step, the position after it.
pub struct FineFlight {
    pub positions: Vec<[f64; 3]>,
    pub errors: Vec<f64>,
    pub ret: f64,
    pub terminated: bool,
}

/// Fine-step reference integrator for one env.
pub struct FineReference {
    c: OctoConfig,
    /// For the reference trajectory p_ref(t), shared with the production model.
    packed: super::GpuConfig,
    alloc: [[f64; 4]; 8],
    /// Resistance per rotor, Ω.
    pub r: [f64; 8],
    /// Plant mass, kg.
    pub mass: f64,
    /// Integration step, s.
    pub h: f64,
}

impl FineReference {
    /// `mult[i]` is rotor i's resistance multiplier.
    pub fn new(config: &OctoConfig, mult: [f64; 8], h: f64) -> Self {
        let r0 = config.motor.r0 as f64;
        Self {
            alloc: config.allocation_matrix(),
            packed: config.to_gpu(),
            c: config.clone(),
            r: mult.map(|k| k * r0),
            mass: config.airframe.mass as f64,
            h,
        }
    }

    fn reference_at(&self, t: f64) -> [f64; 3] {
        // p_ref(t) is an input to both integrators, not part of what is integrated: share it.
        let p = self.packed.reference_at(t as f32);
        [p[0] as f64, p[1] as f64, p[2] as f64]
    }

    fn controller(&self, x: &X, t: f64, gains: [f64; 4]) -> [f64; 8] {
        let (a, g) = (&self.c.airframe, &self.c.inner);
        let pref = self.reference_at(t);
        let (ex, ey) = (pref[0] - x[0], pref[1] - x[1]);
        let (phi, theta, psi) = (x[6], x[7], x[8]);
        let exb = ex * psi.cos() + ey * psi.sin();
        let eyb = ey * psi.cos() - ex * psi.sin();
        let clip = (g.angle_clip_deg as f64).to_radians();
        let theta_d = (gains[0] * (exb - x[3]) - gains[1] * x[3]).clamp(-clip, clip);
        let phi_d = (-(gains[2] * (eyb - x[4]) - gains[3] * x[4])).clamp(-clip, clip);
        let j = a.inertia.map(|v| v as f64);
        let (kp, kd) = (g.kp_att as f64, g.kd_att as f64);
        let tau = [
            -j[0] * (kp * (phi - phi_d) + kd * x[9]),
            -j[1] * (kp * (theta - theta_d) + kd * x[10]),
            -j[2] * (kp * psi + kd * x[11]),
        ];
        let thrust =
            a.mass as f64 * (a.g as f64 - g.kd_z as f64 * x[5] - g.kp_z as f64 * (x[2] - pref[2]));
        let u = [thrust, tau[0], tau[1], tau[2]];
        let mut w_ref = [0.0; 8];
        for (i, w) in w_ref.iter_mut().enumerate() {
            let w2: f64 = (0..4).map(|k| self.alloc[i][k] * u[k]).sum();
            *w = w2.clamp(0.0, a.w2_max as f64).sqrt();
        }
        w_ref
    }

    fn deriv(&self, x: &X, w_ref: &[f64; 8]) -> X {
        let (a, m) = (&self.c.airframe, &self.c.motor);
        let (b, d, l, g) = (a.b as f64, a.d as f64, a.arm as f64, a.g as f64);
        let (km, ke, r0, kw, vmax, izzm) = (
            m.km as f64,
            m.ke as f64,
            m.r0 as f64,
            m.k_w as f64,
            m.v_max as f64,
            m.izzm as f64,
        );
        let mut dx = [0.0; 20];
        let (mut thrust, mut tau) = (0.0, [0.0; 3]);
        for i in 0..N_ROTORS {
            let w = x[12 + i];
            let wr = w_ref[i];
            let v = (kw * (wr - w) + ke * wr + (r0 * d / km) * wr * wr).clamp(0.0, vmax);
            dx[12 + i] = ((km / self.r[i]) * v - d * w * w - (km * ke / self.r[i]) * w) / izzm;
            let w2 = w * w;
            thrust += b * w2;
            tau[0] += b * l * ROLL_ARM[i] as f64 * w2;
            tau[1] += b * l * PITCH_ARM[i] as f64 * w2;
            tau[2] += d * YAW_SIGN[i] as f64 * w2;
        }
        let (phi, theta, psi) = (x[6], x[7], x[8]);
        let (sf, cf, st, ct, sp, cp) = (
            phi.sin(),
            phi.cos(),
            theta.sin(),
            theta.cos(),
            psi.sin(),
            psi.cos(),
        );
        // R(η)·[0, 0, T] for ZYX angles.
        let acc = [
            (cf * st * cp + sf * sp) * thrust / self.mass,
            (cf * st * sp - sf * cp) * thrust / self.mass,
            cf * ct * thrust / self.mass - g,
        ];
        let (p, q, r) = (x[9], x[10], x[11]);
        let tt = st / ct;
        let j = a.inertia.map(|v| v as f64);
        dx[0..3].copy_from_slice(&x[3..6]);
        dx[3..6].copy_from_slice(&acc);
        dx[6] = p + sf * tt * q + cf * tt * r;
        dx[7] = cf * q - sf * r;
        dx[8] = (sf / ct) * q + (cf / ct) * r;
        dx[9] = (tau[0] - (q * j[2] * r - r * j[1] * q)) / j[0];
        dx[10] = (tau[1] - (r * j[0] * p - p * j[2] * r)) / j[1];
        dx[11] = (tau[2] - (p * j[1] * q - q * j[0] * p)) / j[2];
        dx
    }

    fn rk4(&self, x: &X, w_ref: &[f64; 8], h: f64) -> X {
        let add = |x: &X, d: &X, s: f64| {
            let mut o = *x;
            for i in 0..20 {
                o[i] += d[i] * s;
            }
            o
        };
        let k1 = self.deriv(x, w_ref);
        let k2 = self.deriv(&add(x, &k1, h / 2.0), w_ref);
        let k3 = self.deriv(&add(x, &k2, h / 2.0), w_ref);
        let k4 = self.deriv(&add(x, &k3, h), w_ref);
        let mut o = *x;
        for i in 0..20 {
            o[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        o
    }

    /// Flies a whole episode (or until termination) with fixed gains.
    pub fn fly(&self, gains: [f64; 4]) -> FineFlight {
        let dt = self.c.dt as f64;
        let sub = (dt / self.h).round() as usize;
        let h = dt / sub as f64;
        let hover = (self.mass * self.c.airframe.g as f64
            / (N_ROTORS as f64 * self.c.airframe.b as f64))
            .sqrt();
        let mut x: X = [0.0; 20];
        for w in &mut x[12..] {
            *w = hover;
        }
        let mut out = FineFlight {
            positions: Vec::new(),
            errors: Vec::new(),
            ret: 0.0,
            terminated: false,
        };
        for k in 0..self.c.max_steps() {
            let w_ref = self.controller(&x, k as f64 * dt, gains);
            for _ in 0..sub {
                x = self.rk4(&x, &w_ref, h);
            }
            let pref = self.reference_at((k + 1) as f64 * dt);
            let e =
                ((x[0] - pref[0]).powi(2) + (x[1] - pref[1]).powi(2) + (x[2] - pref[2]).powi(2))
                    .sqrt();
            out.positions.push([x[0], x[1], x[2]]);
            out.errors.push(e);
            out.ret += (10.0 - e) / 10.0;
            if e > self.c.term_dist as f64 {
                out.terminated = true;
                break;
            }
        }
        out
    }
}
