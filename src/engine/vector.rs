//! The twins' `vec3` and `vec4`: each operator and method is the WGSL operator or built-in
//! of the same name, component by component, so a twin reads as its kernel does
//! (`g1 * (-t1.force) + g2 * (-t2.force)`, `dq2 * 2.0 + dq1` for `fma(k2.dq, vec4(2.0),
//! k1.dq)`) and evaluates the same operations in the same order. Rust's operators associate
//! as WGSL's do (`a + b + c` is `(a + b) + c`); [`V3::dot`] sums x + y + z from the left.
//!
//! The components are any [`Real`]: one env's `f32` (the default), or the lanes of several
//! envs stepped together, with a scalar operand (`v * s`) an `f32` for every lane.

use std::ops::{Add, Div, Index, IndexMut, Mul, Neg, Sub};

use crate::engine::lanes::Real;

/// A `vec3`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3<R = f32> {
    pub x: R,
    pub y: R,
    pub z: R,
}

/// A `vec4`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V4<R = f32> {
    pub x: R,
    pub y: R,
    pub z: R,
    pub w: R,
}

/// `vec3(x, y, z)`.
#[inline(always)]
pub const fn v3<R>(x: R, y: R, z: R) -> V3<R> {
    V3 { x, y, z }
}

/// `vec4(x, y, z, w)`.
#[inline(always)]
pub const fn v4<R>(x: R, y: R, z: R, w: R) -> V4<R> {
    V4 { x, y, z, w }
}

/// WGSL's `select(f, t, c)`: `t` where `c`, else `f`.
#[inline(always)]
pub fn select<T>(f: T, t: T, c: bool) -> T {
    if c {
        t
    } else {
        f
    }
}

macro_rules! vector {
    ($v:ident, $n:literal, $($c:ident $i:literal),+) => {
        impl<R: Copy> $v<R> {
            /// Every component `s` (`vec(s)`).
            #[inline(always)]
            pub const fn splat(s: R) -> Self {
                Self { $($c: s),+ }
            }
            #[inline(always)]
            pub const fn to_array(self) -> [R; $n] {
                [$(self.$c),+]
            }
            /// `f` of every component.
            #[inline(always)]
            pub fn map<U>(self, f: impl Fn(R) -> U) -> $v<U> {
                $v { $($c: f(self.$c)),+ }
            }
        }
        impl $v<f32> {
            /// Component by component, `f32::max` (WGSL's `max` of numbers).
            #[inline(always)]
            pub fn max(self, o: Self) -> Self {
                Self { $($c: self.$c.max(o.$c)),+ }
            }
            /// Component by component, `f32::min`.
            #[inline(always)]
            pub fn min(self, o: Self) -> Self {
                Self { $($c: self.$c.min(o.$c)),+ }
            }
        }
        impl<R> From<[R; $n]> for $v<R> {
            #[inline(always)]
            fn from(a: [R; $n]) -> Self {
                let [$($c),+] = a;
                Self { $($c),+ }
            }
        }
        impl<R> From<$v<R>> for [R; $n] {
            #[inline(always)]
            fn from(v: $v<R>) -> Self {
                [$(v.$c),+]
            }
        }
        impl PartialEq<[f32; $n]> for $v<f32> {
            #[inline]
            fn eq(&self, o: &[f32; $n]) -> bool {
                self.to_array() == *o
            }
        }
        impl PartialEq<$v<f32>> for [f32] {
            #[inline]
            fn eq(&self, o: &$v<f32>) -> bool {
                *self == o.to_array()
            }
        }
        /// The array's form, `[x, y, …]`.
        impl<R: serde::Serialize> serde::Serialize for $v<R> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                [$(&self.$c),+].serialize(s)
            }
        }
        impl<R> Index<usize> for $v<R> {
            type Output = R;
            #[inline(always)]
            fn index(&self, i: usize) -> &R {
                match i {
                    $($i => &self.$c,)+
                    _ => panic!("component {i} of a vector of {}", $n),
                }
            }
        }
        impl<R> IndexMut<usize> for $v<R> {
            #[inline(always)]
            fn index_mut(&mut self, i: usize) -> &mut R {
                match i {
                    $($i => &mut self.$c,)+
                    _ => panic!("component {i} of a vector of {}", $n),
                }
            }
        }
        impl<R: Real> Add for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn add(self, o: Self) -> Self {
                Self { $($c: self.$c + o.$c),+ }
            }
        }
        impl<R: Real> Sub for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn sub(self, o: Self) -> Self {
                Self { $($c: self.$c - o.$c),+ }
            }
        }
        /// Component by component.
        impl<R: Real> Mul for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn mul(self, o: Self) -> Self {
                Self { $($c: self.$c * o.$c),+ }
            }
        }
        impl<R: Real> Mul<f32> for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn mul(self, s: f32) -> Self {
                Self { $($c: self.$c * s),+ }
            }
        }
        impl<R: Real> Div<f32> for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn div(self, s: f32) -> Self {
                Self { $($c: self.$c / s),+ }
            }
        }
        impl<R: Real> Neg for $v<R> {
            type Output = Self;
            #[inline(always)]
            fn neg(self) -> Self {
                Self { $($c: -self.$c),+ }
            }
        }
        /// `s * v`: the product `s·v_i` of each component, as WGSL writes it.
        impl Mul<$v<f32>> for f32 {
            type Output = $v<f32>;
            #[inline(always)]
            fn mul(self, v: $v<f32>) -> $v<f32> {
                $v { $($c: self * v.$c),+ }
            }
        }
        /// `s / v`: the quotient `s / v_i` of each component.
        impl Div<$v<f32>> for f32 {
            type Output = $v<f32>;
            #[inline(always)]
            fn div(self, v: $v<f32>) -> $v<f32> {
                $v { $($c: self / v.$c),+ }
            }
        }
        /// `s + v`: the sum `s + v_i` of each component.
        impl Add<$v<f32>> for f32 {
            type Output = $v<f32>;
            #[inline(always)]
            fn add(self, v: $v<f32>) -> $v<f32> {
                $v { $($c: self + v.$c),+ }
            }
        }
    };
}

vector!(V3, 3, x 0, y 1, z 2);
vector!(V4, 4, x 0, y 1, z 2, w 3);

impl<R: Real> V3<R> {
    /// `dot(a, b)`: a.x·b.x + a.y·b.y + a.z·b.z, summed from the left.
    #[inline(always)]
    pub fn dot(self, o: Self) -> R {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// `cross(a, b)`.
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        v3(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// `length(a)`: √(a·a).
    #[inline(always)]
    pub fn length(self) -> R {
        self.dot(self).sqrt()
    }
}

impl<R: Copy> V4<R> {
    /// `v.xyz`.
    #[inline(always)]
    pub fn xyz(self) -> V3<R> {
        v3(self.x, self.y, self.z)
    }

    /// `v.yzw`.
    #[inline(always)]
    pub fn yzw(self) -> V3<R> {
        v3(self.y, self.z, self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operators_are_the_component_operations_in_order() {
        let (a, b) = (v3(1.5f32, -2.0, 0.25), v3(0.1f32, 3.0, -7.0));
        assert_eq!(
            a + b * 2.0,
            [1.5 + 0.1 * 2.0, -2.0 + 3.0 * 2.0, 0.25 + -7.0 * 2.0]
        );
        assert_eq!(a.dot(b), 1.5 * 0.1 + -2.0 * 3.0 + 0.25 * -7.0);
        assert_eq!(
            v3(1.0f32, 0.0, 0.0).cross(v3(0.0, 1.0, 0.0)),
            [0.0, 0.0, 1.0]
        );
        assert_eq!(1.0 / v4(2.0f32, 4.0, -8.0, 0.5), [0.5, 0.25, -0.125, 2.0]);
        assert_eq!(v4(1.0f32, 2.0, 3.0, 4.0).yzw(), [2.0, 3.0, 4.0]);
        let mut c = a;
        c[2] = 9.0;
        assert_eq!((c[0], c.z), (1.5, 9.0));
        assert_eq!(serde_json::to_string(&a).unwrap(), "[1.5,-2.0,0.25]");
    }
}
