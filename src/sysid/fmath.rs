//! `exp`, `ln` and the sine and cosine of a turn in plain f32 operations (range reduction
//! and a polynomial, no libm), written op for op as `poly_exp`, `poly_ln` and
//! `poly_sincos_turn` in `shaders/sysid/fmath.wgsl`. The particle filter's kernel and its Rust
//! twin use these instead of the WGSL built-ins and libm, which are different functions
//! (several ulp apart): a resampling decision that flipped on their last bits sent a lane
//! of the two apart. Evaluated alone on a software adapter the shader's functions give
//! these bits exactly (tested); inside a larger kernel its compiler may still reassociate
//! or fuse around them. Errors against f64 (tests below): exp ≤ 2 ulp, ln ≤ 2 ulp, sin/cos
//! of a turn ≤ 2 ulp of 1.

use crate::engine::rng::RngKey;
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{twins, Twins};

/// exp, ln, the normals and the sine and cosine of a turn in plain f32 operations, op for op
/// with this module (the particle filters' kernels compose it).
pub const WGSL: Wgsl = wgsl!("sysid/fmath.wgsl");

pub(crate) const TWINS: Twins = twins!(WGSL;
    "poly_exp" => exp,
    "poly_exp4" => exp,
    "poly_ln" => ln,
    "poly_sincos_turn" => sincos_turn,
    "rng_normal_pair" => normal_pair,
);

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// ln 2 in two parts: 355/512 (n·LN2_HI is exact for |n| < 2¹⁵) and the rest.
const LN2_HI: f32 = 0.693_359_375;
const LN2_LO: f32 = -2.121_944_4e-4;
const TWO_PI: f32 = std::f32::consts::TAU;

/// e^x for x ∈ [−87, 88] (clamped there): x = n·ln 2 + r with |r| ≤ ln 2 / 2, e^r by its
/// Taylor polynomial to r⁷, times 2ⁿ made from the exponent bits.
#[inline]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + 0.5).floor();
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = ((((((r * (1.0 / 5040.0) + 1.0 / 720.0) * r + 1.0 / 120.0) * r + 1.0 / 24.0) * r
        + 1.0 / 6.0)
        * r
        + 0.5)
        * r
        + 1.0)
        * r
        + 1.0;
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// e^d for a log weight d relative to the largest, 0 below e^−40: so small a weight counts
/// for nothing in a particle filter's sums, and its products would be subnormal (slow on a
/// CPU without flush-to-zero).
#[inline]
pub fn weight(d: f32) -> f32 {
    if d < -40.0 {
        0.0
    } else {
        exp(d)
    }
}

/// ln x for a positive normal x: x = m·2ᵉ with m ∈ [√½, √2), ln m = 2·atanh(s) with
/// s = (m − 1)/(m + 1) by its series to s⁹, plus e·ln 2 in two parts.
#[inline]
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let t = (((z * (1.0 / 9.0) + 1.0 / 7.0) * z + 1.0 / 5.0) * z + 1.0 / 3.0) * z;
    let lm = 2.0 * s + 2.0 * s * t;
    let ef = e as f32;
    ef * LN2_HI + (ef * LN2_LO + lm)
}

/// (sin 2πt, cos 2πt) for t ∈ [0, 1): the nearest quarter turn q/4 taken out, the rest
/// (|a| ≤ π/4) by Taylor polynomials to a⁹ and a¹⁰, then rotated by q quarter turns.
#[inline]
pub fn sincos_turn(t: f32) -> (f32, f32) {
    let q = (t * 4.0 + 0.5).floor();
    let a = (t - q * 0.25) * TWO_PI;
    let z = a * a;
    let s =
        a + a * z * ((((z * (1.0 / 362_880.0) - 1.0 / 5040.0) * z + 1.0 / 120.0) * z) - 1.0 / 6.0);
    let c = 1.0
        + z * ((((-z * (1.0 / 3_628_800.0) + 1.0 / 40_320.0) * z - 1.0 / 720.0) * z + 1.0 / 24.0)
            * z
            - 0.5);
    match q as u32 & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Two independent standard normals from the draws `2·stream` and `2·stream + 1` of `key`
/// (Box–Muller, both of its outputs: r·cos and r·sin), by the functions above.
#[inline]
pub fn normal_pair(key: &RngKey, stream: u32) -> (f32, f32) {
    let u1 = ((key.u32(2 * stream) >> 8) as f32 + 0.5) * (1.0 / 16_777_216.0);
    let u2 = (key.u32(2 * stream + 1) >> 8) as f32 * (1.0 / 16_777_216.0);
    let r = (-2.0 * ln(u1)).sqrt();
    let (s, c) = sincos_turn(u2);
    (r * c, r * s)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// |got − exact| in units of the f32 spacing at `exact` (at least `floor`'s).
    fn ulps(got: f32, exact: f64, floor: f64) -> f64 {
        let e = (exact as f32).abs().max(floor as f32);
        let ulp = f64::from(f32::from_bits(e.to_bits() + 1) - e);
        (f64::from(got) - exact).abs() / ulp
    }

    #[test]
    fn exp_is_within_two_ulp_over_its_range() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            worst = worst.max(ulps(exp(x), (x as f64).exp(), 0.0));
        }
        assert!(worst <= 2.0, "exp: {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        // Clamped outside [−87, 88] (finite, positive).
        assert_eq!(exp(-1e3), exp(-87.0));
        assert!(exp(-87.0) > 0.0 && exp(-87.0).is_normal());
    }

    #[test]
    fn ln_is_within_two_ulp_for_positive_normals() {
        let mut worst = 0.0f64;
        let mut bits = f32::MIN_POSITIVE.to_bits();
        while bits < f32::MAX.to_bits() {
            let x = f32::from_bits(bits);
            // Near 1 ln is tiny: measure against the spacing at 1e-7.
            worst = worst.max(ulps(ln(x), (x as f64).ln(), 1e-7));
            bits += 997;
        }
        for i in 1..=100_000 {
            let x = i as f32 / 100_000.0;
            worst = worst.max(ulps(ln(x), (x as f64).ln(), 1e-7));
        }
        assert!(worst <= 2.0, "ln: {worst} ulp");
        assert_eq!(ln(1.0), 0.0);
    }

    #[test]
    fn sincos_of_a_turn_is_within_two_ulp_of_one() {
        let mut worst = 0.0f64;
        for i in 0..(1 << 20) {
            let t = i as f32 / (1 << 20) as f32;
            let (s, c) = sincos_turn(t);
            let a = std::f64::consts::TAU * t as f64;
            worst = worst.max(ulps(s, a.sin(), 1.0)).max(ulps(c, a.cos(), 1.0));
        }
        assert!(worst <= 2.0, "sincos: {worst} ulp of 1");
    }

    #[test]
    fn normal_pairs_are_standard_and_uncorrelated() {
        let key = RngKey::new(7, 3, 1);
        let n = 200_000;
        let (mut m, mut v, mut w, mut c) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for s in 0..n {
            let (a, b) = normal_pair(&key, s);
            m += (a + b) as f64;
            v += (a * a) as f64;
            w += (b * b) as f64;
            c += (a * b) as f64;
        }
        let nf = n as f64;
        assert!((m / (2.0 * nf)).abs() < 0.01, "mean {}", m / (2.0 * nf));
        assert!((v / nf - 1.0).abs() < 0.02 && (w / nf - 1.0).abs() < 0.02);
        assert!((c / nf).abs() < 0.01, "correlation {}", c / nf);
    }
}
