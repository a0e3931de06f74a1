//! The assist twins' `vec3<f32>` and `vec4<f32>`: each operator and method is the WGSL
//! operator or built-in of the same name, component by component, so a twin reads as its
//! kernel does (`g1 * (-t1.force) + g2 * (-t2.force)`) and evaluates the same operations in
//! the same order. Rust's operators associate as WGSL's do (`a + b + c` is `(a + b) + c`);
//! [`V3::dot`] sums x + y + z from the left.

use std::ops::{Add, Div, Index, IndexMut, Mul, Neg, Sub};

use bytemuck::{Pod, Zeroable};

/// A `vec3<f32>`; serialised as `[x, y, z]`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, serde::Serialize)]
#[serde(into = "[f32; 3]")]
pub struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// A `vec4<f32>`; serialised as `[x, y, z, w]`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, serde::Serialize)]
#[serde(into = "[f32; 4]")]
pub struct V4 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub w: f32,
}

/// `vec3<f32>(x, y, z)`.
#[inline]
pub const fn v3(x: f32, y: f32, z: f32) -> V3 {
    V3 { x, y, z }
}

/// `vec4<f32>(x, y, z, w)`.
#[inline]
pub const fn v4(x: f32, y: f32, z: f32, w: f32) -> V4 {
    V4 { x, y, z, w }
}

/// WGSL's `select(f, t, c)`: `t` where `c`, else `f`.
#[inline]
pub fn select<T>(f: T, t: T, c: bool) -> T {
    if c {
        t
    } else {
        f
    }
}

macro_rules! vector {
    ($v:ident, $n:literal, $($c:ident),+) => {
        impl $v {
            /// Every component `s` (`vec(s)`).
            #[inline]
            pub const fn splat(s: f32) -> Self {
                Self { $($c: s),+ }
            }
            #[inline]
            pub const fn to_array(self) -> [f32; $n] {
                [$(self.$c),+]
            }
            #[inline]
            pub fn map(self, f: impl Fn(f32) -> f32) -> Self {
                Self { $($c: f(self.$c)),+ }
            }
            /// Component by component, `f32::max` (WGSL's `max` of numbers).
            #[inline]
            pub fn max(self, o: Self) -> Self {
                Self { $($c: self.$c.max(o.$c)),+ }
            }
            /// Component by component, `f32::min`.
            #[inline]
            pub fn min(self, o: Self) -> Self {
                Self { $($c: self.$c.min(o.$c)),+ }
            }
            /// The components as a slice.
            #[inline]
            pub fn as_slice(&self) -> &[f32] {
                self.as_ref()
            }
        }
        impl AsRef<[f32]> for $v {
            #[inline]
            fn as_ref(&self) -> &[f32] {
                let a: &[f32; $n] = bytemuck::cast_ref(self);
                a
            }
        }
        impl From<[f32; $n]> for $v {
            #[inline]
            fn from(a: [f32; $n]) -> Self {
                let [$($c),+] = a;
                Self { $($c),+ }
            }
        }
        impl From<$v> for [f32; $n] {
            #[inline]
            fn from(v: $v) -> Self {
                v.to_array()
            }
        }
        impl PartialEq<[f32; $n]> for $v {
            #[inline]
            fn eq(&self, o: &[f32; $n]) -> bool {
                self.to_array() == *o
            }
        }
        impl PartialEq<$v> for [f32] {
            #[inline]
            fn eq(&self, o: &$v) -> bool {
                *self == *o.as_slice()
            }
        }
        impl Index<usize> for $v {
            type Output = f32;
            #[inline]
            fn index(&self, i: usize) -> &f32 {
                &self.as_ref()[i]
            }
        }
        impl IndexMut<usize> for $v {
            #[inline]
            fn index_mut(&mut self, i: usize) -> &mut f32 {
                let a: &mut [f32; $n] = bytemuck::cast_mut(self);
                &mut a[i]
            }
        }
        impl Add for $v {
            type Output = Self;
            #[inline]
            fn add(self, o: Self) -> Self {
                Self { $($c: self.$c + o.$c),+ }
            }
        }
        impl Sub for $v {
            type Output = Self;
            #[inline]
            fn sub(self, o: Self) -> Self {
                Self { $($c: self.$c - o.$c),+ }
            }
        }
        /// Component by component.
        impl Mul for $v {
            type Output = Self;
            #[inline]
            fn mul(self, o: Self) -> Self {
                Self { $($c: self.$c * o.$c),+ }
            }
        }
        impl Mul<f32> for $v {
            type Output = Self;
            #[inline]
            fn mul(self, s: f32) -> Self {
                Self { $($c: self.$c * s),+ }
            }
        }
        /// `s * v`, the product `s·v_i` of each component, as WGSL writes it.
        impl Mul<$v> for f32 {
            type Output = $v;
            #[inline]
            fn mul(self, v: $v) -> $v {
                $v { $($c: self * v.$c),+ }
            }
        }
        impl Div<f32> for $v {
            type Output = Self;
            #[inline]
            fn div(self, s: f32) -> Self {
                Self { $($c: self.$c / s),+ }
            }
        }
        /// `s / v`, the quotient `s / v_i` of each component.
        impl Div<$v> for f32 {
            type Output = $v;
            #[inline]
            fn div(self, v: $v) -> $v {
                $v { $($c: self / v.$c),+ }
            }
        }
        /// `s + v`, the sum `s + v_i` of each component.
        impl Add<$v> for f32 {
            type Output = $v;
            #[inline]
            fn add(self, v: $v) -> $v {
                $v { $($c: self + v.$c),+ }
            }
        }
        impl Neg for $v {
            type Output = Self;
            #[inline]
            fn neg(self) -> Self {
                Self { $($c: -self.$c),+ }
            }
        }
    };
}

vector!(V3, 3, x, y, z);
vector!(V4, 4, x, y, z, w);

impl V3 {
    /// `dot(a, b)`: a.x·b.x + a.y·b.y + a.z·b.z, summed from the left.
    #[inline]
    pub fn dot(self, o: Self) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// `cross(a, b)`.
    #[inline]
    pub fn cross(self, o: Self) -> Self {
        v3(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// `length(a)`: √(a·a).
    #[inline]
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
}

impl V4 {
    /// `v.yzw`.
    #[inline]
    pub fn yzw(self) -> V3 {
        v3(self.y, self.z, self.w)
    }

    /// `v.xyz`.
    #[inline]
    pub fn xyz(self) -> V3 {
        v3(self.x, self.y, self.z)
    }
}
