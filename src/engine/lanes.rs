//! The numbers a kernel's CPU twin computes with: one env's `f32`, or [`Lanes`] of
//! [`LANES`] envs in structure-of-arrays form, whose element-wise loops LLVM turns into SIMD
//! instructions. A twin's physics is written once over [`Real`]; every operation is the
//! same IEEE operation in each lane, so the lanes give bit-for-bit the results of the
//! scalar path. `atan2` and `asin` are written over [`Real`] too ([`trig`]); sin and cos
//! call the same `f32` routine per lane. On x86-64 with AVX2, `avx::Avx` holds the
//! lanes in one register.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Sub};

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx;
mod trig;

pub use trig::{asin, atan2};

/// Envs stepped together by a lane-batched twin.
pub const LANES: usize = 8;

/// A number of the physics: `f32` or [`Lanes`]. Arithmetic with an `f32` operand applies it
/// to every lane.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f32, Output = Self>
    + Sub<f32, Output = Self>
    + Mul<f32, Output = Self>
    + Div<f32, Output = Self>
{
    /// The result of a comparison, per lane.
    type Mask: Copy + BitAnd<Output = Self::Mask> + BitOr<Output = Self::Mask>;

    fn splat(v: f32) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    /// As `f32::copysign`: the magnitude of `self` with the sign bit of `sign`.
    fn copysign(self, sign: Self) -> Self;
    /// As `f32::clamp`.
    fn clamp(self, lo: f32, hi: f32) -> Self;
    fn eq(self, o: Self) -> Self::Mask;
    fn lt(self, o: Self) -> Self::Mask;
    fn gt(self, o: Self) -> Self::Mask;
    fn ge(self, o: Self) -> Self::Mask;
    /// `if_true` where `m` holds, else `if_false`.
    fn select(m: Self::Mask, if_true: Self, if_false: Self) -> Self;
}

impl Real for f32 {
    type Mask = bool;

    #[inline(always)]
    fn splat(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn sin(self) -> Self {
        f32::sin(self)
    }
    #[inline(always)]
    fn cos(self) -> Self {
        f32::cos(self)
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        f32::copysign(self, sign)
    }
    #[inline(always)]
    fn clamp(self, lo: f32, hi: f32) -> Self {
        f32::clamp(self, lo, hi)
    }
    #[inline(always)]
    fn eq(self, o: Self) -> bool {
        self == o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn ge(self, o: Self) -> bool {
        self >= o
    }
    #[inline(always)]
    fn select(m: bool, if_true: Self, if_false: Self) -> Self {
        if m {
            if_true
        } else {
            if_false
        }
    }
}

/// One value per env of a lane batch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes(pub [f32; LANES]);

/// A comparison per lane: all ones where it holds (so a select is two bit operations).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LaneMask(pub [u32; LANES]);

impl Lanes {
    #[inline(always)]
    fn map(self, f: impl Fn(f32) -> f32) -> Self {
        let mut o = self;
        for v in o.0.iter_mut() {
            *v = f(*v);
        }
        o
    }
    #[inline(always)]
    fn zip(self, b: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut o = self;
        for i in 0..LANES {
            o.0[i] = f(self.0[i], b.0[i]);
        }
        o
    }
    #[inline(always)]
    fn test(self, b: Self, f: impl Fn(f32, f32) -> bool) -> LaneMask {
        let mut m = [0u32; LANES];
        for i in 0..LANES {
            m[i] = if f(self.0[i], b.0[i]) { u32::MAX } else { 0 };
        }
        LaneMask(m)
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $f(self, b: Lanes) -> Lanes {
                self.zip(b, |x, y| x $op y)
            }
        }
        impl $tr<f32> for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $f(self, b: f32) -> Lanes {
                self.map(|x| x $op b)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        self.map(|x| -x)
    }
}

impl BitAnd for LaneMask {
    type Output = LaneMask;
    #[inline(always)]
    fn bitand(self, b: LaneMask) -> LaneMask {
        let mut m = self.0;
        for i in 0..LANES {
            m[i] &= b.0[i];
        }
        LaneMask(m)
    }
}

impl BitOr for LaneMask {
    type Output = LaneMask;
    #[inline(always)]
    fn bitor(self, b: LaneMask) -> LaneMask {
        let mut m = self.0;
        for i in 0..LANES {
            m[i] |= b.0[i];
        }
        LaneMask(m)
    }
}

impl Real for Lanes {
    type Mask = LaneMask;

    #[inline(always)]
    fn splat(v: f32) -> Self {
        Lanes([v; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f32::sqrt)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f32::abs)
    }
    #[inline(always)]
    fn sin(self) -> Self {
        self.map(f32::sin)
    }
    #[inline(always)]
    fn cos(self) -> Self {
        self.map(f32::cos)
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        self.zip(sign, f32::copysign)
    }
    #[inline(always)]
    fn clamp(self, lo: f32, hi: f32) -> Self {
        self.map(|x| x.clamp(lo, hi))
    }
    #[inline(always)]
    fn eq(self, o: Self) -> LaneMask {
        self.test(o, |x, y| x == y)
    }
    #[inline(always)]
    fn lt(self, o: Self) -> LaneMask {
        self.test(o, |x, y| x < y)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> LaneMask {
        self.test(o, |x, y| x > y)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> LaneMask {
        self.test(o, |x, y| x >= y)
    }
    #[inline(always)]
    fn select(m: LaneMask, if_true: Self, if_false: Self) -> Self {
        let mut o = if_false;
        for i in 0..LANES {
            let (t, f) = (if_true.0[i].to_bits(), if_false.0[i].to_bits());
            o.0[i] = f32::from_bits((t & m.0[i]) | (f & !m.0[i]));
        }
        o
    }
}

/// A [`Real`] of [`LANES`] envs, made from and taken apart into one value per env.
pub trait LaneReal: Real {
    fn from_lanes(v: [f32; LANES]) -> Self;
    fn to_lanes(self) -> [f32; LANES];
}

impl LaneReal for Lanes {
    #[inline(always)]
    fn from_lanes(v: [f32; LANES]) -> Self {
        Lanes(v)
    }
    #[inline(always)]
    fn to_lanes(self) -> [f32; LANES] {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spread() -> Lanes {
        Lanes([-3.5, -1.0, -0.0, 0.25, 0.5, 1.0, 2.0, 1e-20])
    }

    #[test]
    fn every_lane_matches_the_scalar_operation_bit_for_bit() {
        let (a, b) = (
            spread(),
            Lanes([0.3, -2.0, 7.0, 0.25, -0.5, 3.0, 1e10, 9.0]),
        );
        let same = |l: Lanes, f: &dyn Fn(f32, f32) -> f32| {
            for i in 0..LANES {
                assert_eq!(l.0[i].to_bits(), f(a.0[i], b.0[i]).to_bits(), "lane {i}");
            }
        };
        same(a + b, &|x, y| x + y);
        same(a - b, &|x, y| x - y);
        same(a * b, &|x, y| x * y);
        same(a / b, &|x, y| x / y);
        same(a * 0.7, &|x, _| x * 0.7);
        same(a.copysign(b), &|x, y| x.copysign(y));
        same(Lanes::select(a.eq(b * 0.0 - 1.0), a, b), &|x, y| {
            if x == y * 0.0 - 1.0 {
                x
            } else {
                y
            }
        });
        same(a.abs().sqrt(), &|x, _| x.abs().sqrt());
        same(a.clamp(-1.0, 0.4), &|x, _| x.clamp(-1.0, 0.4));
        same((a * 0.2).sin().cos(), &|x, _| (x * 0.2).sin().cos());
        same(Lanes::select(a.lt(b) | a.ge(b * 2.0), a, b), &|x, y| {
            if x < y || x >= y * 2.0 {
                x
            } else {
                y
            }
        });
        same(
            Lanes::select(a.gt(b) & b.gt(Lanes::splat(0.0)), a, -b),
            &|x, y| {
                if x > y && y > 0.0 {
                    x
                } else {
                    -y
                }
            },
        );
    }

    #[test]
    fn a_select_keeps_each_lane_of_the_chosen_side() {
        let m = Lanes::splat(1.0).lt(spread());
        let picked = Lanes::select(m, Lanes::splat(9.0), Lanes::splat(-9.0));
        assert_eq!(picked.0, [-9.0, -9.0, -9.0, -9.0, -9.0, -9.0, 9.0, -9.0]);
    }
}
