//! `atan2` and `asin` written over [`Real`] (range reduction and a polynomial, selects in
//! place of branches), so that a lane batch evaluates them in SIMD instead of one libm
//! call per lane, and the scalar path gives the same bits. Errors against the exact values
//! (tests below): atan2 ≤ 1.8 ulp, asin ≤ 2.5 ulp, where the system's libm measured 1.5
//! and 0.9 ulp. `shaders/engine/common.wgsl` has the same two functions op for op (`poly_atan2`,
//! `poly_asin`), used by the octorotor shader instead of the WGSL built-ins.

use std::f32::consts::{FRAC_PI_2, PI};

use super::Real;

/// π/2 − `FRAC_PI_2` (the part of π/2 an f32 drops), for sums accurate past one rounding.
const FRAC_PI_2_LO: f32 = -4.371_139e-8;

/// atan2(y, x) for finite y and x (the quadrant and signed zeros as `f32::atan2`; NaN in,
/// NaN out). atan of the smaller over the larger magnitude, t ∈ [0, 1], by an odd
/// polynomial (SLEEF's `atan2kf` coefficients), then moved to its quadrant with π/2 and π
/// in two parts each (one rounding for the sum).
#[inline(always)]
pub fn atan2<R: Real>(y: R, x: R) -> R {
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay.gt(ax);
    let num = R::select(swap, ax, ay);
    let den = R::select(swap, ay, ax);
    // den = 0 only at x = y = 0: t = 0 there (atan2(±0, ±0) is 0 or π).
    let t = num / R::select(den.eq(R::splat(0.0)), R::splat(1.0), den);
    let z = t * t;
    let u = ((((((z * 0.002_823_639 - 0.015_956_903) * z + 0.042_504_99) * z - 0.074_890_09) * z
        + 0.106_347_93)
        * z
        - 0.142_027_36)
        * z
        + 0.199_926_96)
        * z
        - 0.333_331_02;
    let r = u * z * t + t;
    // atan2(|y|, x) = base ± r: 0 + r, π/2 − r (|y| > x ≥ 0), π/2 + r (|y| > |x|, x < 0),
    // π − r (x < 0); the sign bit of x decides, so atan2(±0, −0) = ±π.
    let x_negative = R::splat(1.0).copysign(x).lt(R::splat(0.0));
    let r = R::select(swap, -r, r);
    let r = R::select(x_negative, -r, r);
    let zero = R::splat(0.0);
    let base_lo = R::select(
        swap,
        R::splat(FRAC_PI_2_LO),
        R::select(x_negative, R::splat(2.0 * FRAC_PI_2_LO), zero),
    );
    let base = R::select(
        swap,
        R::splat(FRAC_PI_2),
        R::select(x_negative, R::splat(PI), zero),
    );
    ((r + base_lo) + base).copysign(y)
}

/// asin(x) for x ∈ [−1, 1] (cephes' `asinf`: a polynomial in x² up to |x| = 1/2, beyond
/// it π/2 − 2·asin(√((1 − |x|)/2))).
#[inline(always)]
pub fn asin<R: Real>(x: R) -> R {
    let a = x.abs();
    let far = a.gt(R::splat(0.5));
    let z = R::select(far, (-a + 1.0) * 0.5, a * a);
    let s = R::select(far, z.sqrt(), a);
    let p = ((((z * 4.216_32e-2 + 2.418_131_2e-2) * z + 4.547_002_5e-2) * z + 7.495_300_5e-2) * z
        + 0.166_667_52)
        * z;
    let r = p * s + s;
    let r = R::select(far, -(r + r) + FRAC_PI_2, r);
    r.copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::lanes::{Lanes, LANES};

    /// |got − exact| in units of the last place of the exact value rounded to f32.
    fn ulps(got: f32, exact: f64) -> f64 {
        let e = (exact as f32).abs();
        let ulp = if e == 0.0 {
            f64::from(f32::from_bits(1))
        } else {
            f64::from(f32::from_bits(e.to_bits() + 1) - e)
        };
        (f64::from(got) - exact).abs() / ulp
    }

    /// Every `stride`-th f32 in [0, hi] (by bit pattern), both signs.
    fn sweep(hi: f32, stride: u32) -> impl Iterator<Item = f32> {
        (0..=hi.to_bits())
            .step_by(stride as usize)
            .chain([hi.to_bits()])
            .map(f32::from_bits)
            .flat_map(|v| [v, -v])
    }

    fn worst(pairs: impl Iterator<Item = (f32, f64)>) -> f64 {
        pairs.map(|(g, e)| ulps(g, e)).fold(0.0, f64::max)
    }

    #[test]
    fn asin_is_within_2_5_ulp_over_minus_one_to_one() {
        // 1.07e9 f32 in [0, 1]: every 97th, and every one around the branch point 1/2,
        // where the error peaks (2.40 ulp).
        let near_half = (0.5f32.to_bits() - 40_000..0.5f32.to_bits() + 60_000).map(f32::from_bits);
        let e = worst(
            sweep(1.0, 97)
                .chain(near_half)
                .map(|x| (asin(x), f64::from(x).asin())),
        );
        assert!(e <= 2.5, "asin: {e} ulp");
        assert_eq!(asin(1.0f32), FRAC_PI_2);
        assert_eq!(asin(-1.0f32), -FRAC_PI_2);
        assert_eq!(asin(-0.0f32).to_bits(), (-0.0f32).to_bits());
    }

    #[test]
    fn atan2_is_within_1_8_ulp_in_every_quadrant() {
        // The ratio |y|/|x| over all of [0, 1] and its inverse (every 127th f32 against ±1,
        // both signs of both), then pairs of magnitudes 2^-60 … 2^60 from a fixed sequence.
        let ratio = sweep(1.0, 127).flat_map(|r| [(r, 1.0f32), (r, -1.0), (1.0, r), (-1.0, r)]);
        let mut h = 0x9e37_79b9_7f4a_7c15u64;
        let pairs = (0..2_000_000).map(move |_| {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            let v = |b: u64| {
                let m = f32::from_bits(0x3f80_0000 | (b as u32 & 0x007f_ffff));
                let sign = if b & (1 << 40) != 0 { -1.0 } else { 1.0 };
                sign * m * 2f32.powi(((b >> 24) % 121) as i32 - 60)
            };
            (v(h), v(h.rotate_left(29)))
        });
        let e = worst(
            ratio
                .chain(pairs)
                .map(|(y, x)| (atan2(y, x), f64::from(y).atan2(f64::from(x)))),
        );
        assert!(e <= 1.8, "atan2: {e} ulp");
    }

    #[test]
    fn atan2_keeps_libm_s_signed_zeros_axes_and_nan() {
        for (y, x) in [
            (0.0f32, 0.0f32),
            (-0.0, 0.0),
            (0.0, -0.0),
            (-0.0, -0.0),
            (0.0, 2.0),
            (-0.0, 2.0),
            (0.0, -2.0),
            (-0.0, -2.0),
            (3.0, 0.0),
            (-3.0, -0.0),
            (3.0, -0.0),
            (-3.0, 0.0),
        ] {
            assert_eq!(
                atan2(y, x).to_bits(),
                y.atan2(x).to_bits(),
                "atan2({y}, {x})"
            );
        }
        assert!(atan2(f32::NAN, 0.0).is_nan() && atan2(0.0, f32::NAN).is_nan());
        assert!(asin(f32::NAN).is_nan());
    }

    #[test]
    fn lanes_give_the_scalar_bits() {
        let y = Lanes([-3.5, -1.0, -0.0, 0.25, 0.5, 1.0, 2.0, 1e-20]);
        let x = Lanes([0.3, -2.0, -7.0, 0.25, -0.5, 0.0, 1e10, 9.0]);
        let (a, s) = (atan2(y, x), asin((y * 0.3).clamp(-1.0, 1.0)));
        for i in 0..LANES {
            assert_eq!(
                a.0[i].to_bits(),
                atan2(y.0[i], x.0[i]).to_bits(),
                "lane {i}"
            );
            let v = (y.0[i] * 0.3).clamp(-1.0, 1.0);
            assert_eq!(s.0[i].to_bits(), asin(v).to_bits(), "lane {i}");
        }
    }
}
