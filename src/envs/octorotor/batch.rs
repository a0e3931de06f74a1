//! The CPU twin stepping [`LANES`] octorotor envs at once: their states gathered into
//! structure-of-arrays lanes ([`LaneReal`]: [`Lanes`], or one AVX register per value), the
//! physics of [`super::physics`] run once for all of them (SIMD), each env's bookkeeping
//! (settling, reward, end of episode) done per env as in [`GpuConfig::step`]. Bit for bit
//! the results of `step`, env by env.

use std::array::from_fn;

#[cfg(target_arch = "x86_64")]
use crate::engine::lanes::avx::Avx;
use crate::engine::lanes::{LaneReal, Lanes, LANES};
use crate::engine::spec::{StepOutcome, MAX_ACTION};

use super::model::{body_of, set_body, GpuConfig, Params, State};
use super::physics::Body;
use crate::engine::vector::V3;

/// Field `f` of every lane's state, as lanes.
#[inline(always)]
fn gather<R: LaneReal>(s: &[State; LANES], f: impl Fn(&State) -> f32) -> R {
    R::from_lanes(from_fn(|j| f(&s[j])))
}

impl GpuConfig {
    /// One agent step of each of `LANES` untraced, unmeasured envs: [`GpuConfig::step`]
    /// with tracing and measuring off. An env whose episode ends stops there while the others
    /// go on. Compiled twice, for the build's baseline ([`Lanes`]) and for AVX2 (`Avx`, one
    /// 8-lane register per value) when the CPU has it; both give the same bits (no fused
    /// multiply-add).
    pub fn step_lanes(
        &self,
        p: &[Params; LANES],
        s: &mut [State; LANES],
        a: &[[f32; MAX_ACTION]; LANES],
    ) -> [StepOutcome; LANES] {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { self.step_lanes_avx2(p, s, a) };
        }
        self.step_lanes_in::<Lanes>(p, s, a)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn step_lanes_avx2(
        &self,
        p: &[Params; LANES],
        s: &mut [State; LANES],
        a: &[[f32; MAX_ACTION]; LANES],
    ) -> [StepOutcome; LANES] {
        self.step_lanes_in::<Avx>(p, s, a)
    }

    #[inline(always)]
    fn step_lanes_in<R: LaneReal>(
        &self,
        p: &[Params; LANES],
        s: &mut [State; LANES],
        a: &[[f32; MAX_ACTION]; LANES],
    ) -> [StepOutcome; LANES] {
        let mut out = [StepOutcome::default(); LANES];
        let mut active = [true; LANES];
        let g: [R; 8] = from_fn(|r| R::from_lanes(from_fn(|j| p[j].g[r])));
        let inv_mass = R::from_lanes(from_fn(|j| p[j].inv_mass));
        let gains: [R; 4] = from_fn(|k| R::from_lanes(from_fn(|j| a[j][k])));
        for _ in 0..self.decision {
            if !active.contains(&true) {
                break;
            }
            let bodies = s.each_ref().map(body_of);
            let mut x = Body {
                p: V3::from(from_fn(|k| R::from_lanes(from_fn(|j| bodies[j].p[k])))),
                v: V3::from(from_fn(|k| R::from_lanes(from_fn(|j| bodies[j].v[k])))),
                q: from_fn(|k| R::from_lanes(from_fn(|j| bodies[j].q[k]))).into(),
                w: V3::from(from_fn(|k| R::from_lanes(from_fn(|j| bodies[j].w[k])))),
            };
            let mut rotor: [R; 8] = from_fn(|r| gather(s, |s| s.rotor[r]));
            let t = gather(s, |s| s.step as f32 * self.dt);
            let w_ref = self.controller_at(&x, t, &gains);
            self.integrate(&g, inv_mass, &mut x, &mut rotor, &w_ref);
            let t_next = gather(s, |s| (s.step + 1) as f32 * self.dt);
            let e = (x.p - self.reference_at(t_next)).length().to_lanes();
            // Each lane is read through a reference: an array taken by value and indexed
            // by the lane would be copied to the stack once per component and lane (≈ 9 %
            // of the whole step at 16 Ki envs).
            let (xp, xv, xq, xw) = (
                x.p.map(R::to_lanes).to_array(),
                x.v.map(R::to_lanes).to_array(),
                x.q.map(R::to_lanes).to_array(),
                x.w.map(R::to_lanes).to_array(),
            );
            let rotor = rotor.map(R::to_lanes);
            for (j, s) in s.iter_mut().enumerate() {
                if !active[j] {
                    continue;
                }
                let lane = |c: &[f32; LANES]| c[j];
                let body = Body {
                    p: xp.each_ref().map(lane).into(),
                    v: xv.each_ref().map(lane).into(),
                    q: xq.each_ref().map(lane).into(),
                    w: xw.each_ref().map(lane).into(),
                };
                set_body(s, &body);
                s.rotor = rotor.each_ref().map(lane);
                s.step += 1;
                self.settle(s);
                if self.score(s, e[j], &mut out[j]) {
                    active[j] = false;
                }
            }
        }
        for (s, o) in s.iter().zip(out.iter_mut()) {
            self.finish(s, o);
        }
        out
    }
}
