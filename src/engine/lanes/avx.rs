//! [`Real`] for [`LANES`] envs in one AVX register: the same IEEE operations as [`Lanes`]
//! (no fused multiply-add), written as intrinsics so that every value of a twin's physics
//! is one `ymm` register rather than an array LLVM may or may not vectorise.
//!
//! Only for code that runs inside a `#[target_feature(enable = "avx2")]` function entered
//! after `is_x86_feature_detected!("avx2")`: the methods are `#[inline(always)]` without a
//! target feature of their own, so they and the intrinsics inline into that function. An
//! [`Avx`] made anywhere else would execute AVX instructions the CPU may lack, which is why
//! the type is crate-private and every construction site is such a function.

use std::arch::x86_64::*;
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Sub};

use super::{LaneReal, Real, LANES};

/// One value per env of a lane batch, in a `ymm` register.
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub(crate) struct Avx(__m256);

/// A comparison per lane: all ones where it holds.
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub(crate) struct AvxMask(__m256);

/// Runs an AVX intrinsic. SAFETY (for every use): an `Avx` value only exists inside a
/// function that has checked for AVX2 (module doc).
macro_rules! avx {
    ($e:expr) => {
        unsafe { $e }
    };
}

#[inline(always)]
fn splat(v: f32) -> __m256 {
    avx!(_mm256_set1_ps(v))
}

#[inline(always)]
fn sign_bit() -> __m256 {
    splat(-0.0)
}

macro_rules! avx_op {
    ($tr:ident, $f:ident, $intr:ident) => {
        impl $tr for Avx {
            type Output = Avx;
            #[inline(always)]
            fn $f(self, b: Avx) -> Avx {
                Avx(avx!($intr(self.0, b.0)))
            }
        }
        impl $tr<f32> for Avx {
            type Output = Avx;
            #[inline(always)]
            fn $f(self, b: f32) -> Avx {
                Avx(avx!($intr(self.0, splat(b))))
            }
        }
    };
}
avx_op!(Add, add, _mm256_add_ps);
avx_op!(Sub, sub, _mm256_sub_ps);
avx_op!(Mul, mul, _mm256_mul_ps);
avx_op!(Div, div, _mm256_div_ps);

impl Neg for Avx {
    type Output = Avx;
    #[inline(always)]
    fn neg(self) -> Avx {
        Avx(avx!(_mm256_xor_ps(self.0, sign_bit())))
    }
}

impl BitAnd for AvxMask {
    type Output = AvxMask;
    #[inline(always)]
    fn bitand(self, b: AvxMask) -> AvxMask {
        AvxMask(avx!(_mm256_and_ps(self.0, b.0)))
    }
}

impl BitOr for AvxMask {
    type Output = AvxMask;
    #[inline(always)]
    fn bitor(self, b: AvxMask) -> AvxMask {
        AvxMask(avx!(_mm256_or_ps(self.0, b.0)))
    }
}

impl Avx {
    /// The same `f32` routine per lane (for the rarely used sin and cos).
    #[inline(always)]
    fn per_lane(self, f: impl Fn(f32) -> f32) -> Avx {
        Avx::from_lanes(self.to_lanes().map(f))
    }

    #[inline(always)]
    fn cmp<const OP: i32>(self, o: Avx) -> AvxMask {
        AvxMask(avx!(_mm256_cmp_ps::<OP>(self.0, o.0)))
    }
}

impl Real for Avx {
    type Mask = AvxMask;

    #[inline(always)]
    fn splat(v: f32) -> Self {
        Avx(splat(v))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Avx(avx!(_mm256_sqrt_ps(self.0)))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Avx(avx!(_mm256_andnot_ps(sign_bit(), self.0)))
    }
    #[inline(always)]
    fn sin(self) -> Self {
        self.per_lane(f32::sin)
    }
    #[inline(always)]
    fn cos(self) -> Self {
        self.per_lane(f32::cos)
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        let (m, s) = (sign_bit(), sign.0);
        Avx(avx!(_mm256_or_ps(
            _mm256_andnot_ps(m, self.0),
            _mm256_and_ps(m, s)
        )))
    }
    /// `max(lo, x)` is `if lo > x { lo } else { x }` (so NaN and −0 pass as in
    /// `f32::clamp`), then `min(hi, ·)` likewise.
    #[inline(always)]
    fn clamp(self, lo: f32, hi: f32) -> Self {
        assert!(lo <= hi);
        Avx(avx!(_mm256_min_ps(
            splat(hi),
            _mm256_max_ps(splat(lo), self.0)
        )))
    }
    #[inline(always)]
    fn eq(self, o: Self) -> AvxMask {
        self.cmp::<_CMP_EQ_OQ>(o)
    }
    #[inline(always)]
    fn lt(self, o: Self) -> AvxMask {
        self.cmp::<_CMP_LT_OQ>(o)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> AvxMask {
        self.cmp::<_CMP_GT_OQ>(o)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> AvxMask {
        self.cmp::<_CMP_GE_OQ>(o)
    }
    #[inline(always)]
    fn select(m: AvxMask, if_true: Self, if_false: Self) -> Self {
        Avx(avx!(_mm256_blendv_ps(if_false.0, if_true.0, m.0)))
    }
}

impl LaneReal for Avx {
    #[inline(always)]
    fn from_lanes(v: [f32; LANES]) -> Self {
        Avx(avx!(_mm256_loadu_ps(v.as_ptr())))
    }
    #[inline(always)]
    fn to_lanes(self) -> [f32; LANES] {
        let mut o = [0.0; LANES];
        avx!(_mm256_storeu_ps(o.as_mut_ptr(), self.0));
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::lanes::{asin, atan2, Lanes};

    /// Every operation of [`Real`] on `Avx` against the same on [`Lanes`], bit for bit
    /// (which the lanes' own test holds against `f32`), NaN and signed zeros included.
    #[target_feature(enable = "avx2")]
    fn same_bits_as_lanes() {
        let a = [-3.5, -1.0, -0.0, 0.25, f32::NAN, 1.0, 2.0, 1e-20];
        let b = [0.3, -2.0, 0.0, 0.25, -0.5, f32::NAN, 1e10, -0.0];
        let (la, lb) = (Lanes(a), Lanes(b));
        let (xa, xb) = (Avx::from_lanes(a), Avx::from_lanes(b));
        let same = |x: Avx, l: Lanes, what: &str| {
            let (x, l) = (x.to_lanes(), l.0);
            for i in 0..LANES {
                assert_eq!(x[i].to_bits(), l[i].to_bits(), "{what}, lane {i}");
            }
        };
        same(xa + xb, la + lb, "+");
        same(xa - xb, la - lb, "-");
        same(xa * xb, la * lb, "*");
        same(xa / xb, la / lb, "/");
        same(xa + 0.7, la + 0.7, "+ f32");
        same(xa - 0.7, la - 0.7, "- f32");
        same(xa * 0.7, la * 0.7, "* f32");
        same(xa / 0.7, la / 0.7, "/ f32");
        same(-xa, -la, "neg");
        same(xa.abs().sqrt(), la.abs().sqrt(), "abs sqrt");
        same(xa.sin().cos(), la.sin().cos(), "sin cos");
        same(xa.copysign(xb), la.copysign(lb), "copysign");
        same(xa.clamp(-1.0, 0.4), la.clamp(-1.0, 0.4), "clamp");
        same(xb.clamp(0.0, 1.0), lb.clamp(0.0, 1.0), "clamp at -0");
        same(atan2(xa, xb), atan2(la, lb), "atan2");
        same(
            asin((xa * 0.2).clamp(-1.0, 1.0)),
            asin((la * 0.2).clamp(-1.0, 1.0)),
            "asin",
        );
        for (k, (xm, lm)) in [
            (xa.eq(xb), la.eq(lb)),
            (xa.lt(xb), la.lt(lb)),
            (xa.gt(xb), la.gt(lb)),
            (xa.ge(xb), la.ge(lb)),
            (xa.lt(xb) | xa.ge(xb * 2.0), la.lt(lb) | la.ge(lb * 2.0)),
            (
                xa.gt(xb) & xb.gt(Avx::splat(0.0)),
                la.gt(lb) & lb.gt(Lanes::splat(0.0)),
            ),
        ]
        .into_iter()
        .enumerate()
        {
            same(
                Avx::select(xm, xa, -xb),
                Lanes::select(lm, la, -lb),
                &format!("select {k}"),
            );
        }
    }

    #[test]
    fn every_avx_operation_gives_the_lanes_bits() {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: nothing to compare");
            return;
        }
        // SAFETY: AVX2 is present (checked just above).
        unsafe { same_bits_as_lanes() }
    }
}
