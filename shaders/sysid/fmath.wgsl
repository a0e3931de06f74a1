// sysid/fmath.wgsl — exp, ln and the sine and cosine of a turn in plain f32 operations (range
// reduction and a polynomial), op for op as their twins (TWINS in src/sysid/fmath.rs), for the particle filter:
// the WGSL built-ins and the host's libm are different functions, and a resampling
// decision that flipped on their last bits sent a lane of the kernel and its twin apart.
// On a software adapter (IEEE operations, no contraction) the two give the same bits.
// Needs engine/common.wgsl (rng_u32).

const FM_LOG2E: f32 = 1.44269502f;
const FM_LN2_HI: f32 = 0.693359375f;
const FM_LN2_LO: f32 = -2.1219444e-4f;
const FM_SQRT2: f32 = 1.41421354f;
const FM_TWO_PI: f32 = 6.28318548f;

// e^x for x ∈ [−87, 88] (clamped there): x = n·ln 2 + r, |r| ≤ ln 2 / 2, e^r by its
// Taylor polynomial to r⁷, times 2ⁿ from the exponent bits.
fn poly_exp(x_in: f32) -> f32 {
    let x = clamp(x_in, -87.0f, 88.0f);
    let n = floor(x * FM_LOG2E + 0.5f);
    let r = (x - n * FM_LN2_HI) - n * FM_LN2_LO;
    let p = ((((((r * (1.0f / 5040.0f) + (1.0f / 720.0f)) * r + (1.0f / 120.0f)) * r + (1.0f / 24.0f)) * r
        + (1.0f / 6.0f)) * r + 0.5f) * r + 1.0f) * r + 1.0f;
    return p * bitcast<f32>(u32(i32(n) + 127) << 23u);
}

// `poly_exp` per lane (a vector costs its lanes' scalar operations on any adapter).
fn poly_exp4(x: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(poly_exp(x.x), poly_exp(x.y), poly_exp(x.z), poly_exp(x.w));
}

// ln x for a positive normal x: x = m·2ᵉ, m ∈ [√½, √2), ln m = 2·atanh(s) with
// s = (m − 1)/(m + 1) by its series to s⁹, plus e·ln 2 in two parts.
fn poly_ln(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    var e = i32((bits >> 23u) & 0xffu) - 127;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    let big = m > FM_SQRT2;
    m = select(m, m * 0.5f, big);
    e = e + select(0, 1, big);
    let s = (m - 1.0f) / (m + 1.0f);
    let z = s * s;
    let t = (((z * (1.0f / 9.0f) + (1.0f / 7.0f)) * z + (1.0f / 5.0f)) * z + (1.0f / 3.0f)) * z;
    let lm = 2.0f * s + 2.0f * s * t;
    let ef = f32(e);
    return ef * FM_LN2_HI + (ef * FM_LN2_LO + lm);
}

// (sin 2πt, cos 2πt) for t ∈ [0, 1): the nearest quarter turn taken out, the rest
// (|a| ≤ π/4) by Taylor polynomials to a⁹ and a¹⁰, then rotated by the quarter turns.
fn poly_sincos_turn(t: f32) -> vec2<f32> {
    let q = floor(t * 4.0f + 0.5f);
    let a = (t - q * 0.25f) * FM_TWO_PI;
    let z = a * a;
    let s = a + a * z * ((((z * (1.0f / 362880.0f) - (1.0f / 5040.0f)) * z + (1.0f / 120.0f)) * z) - (1.0f / 6.0f));
    let c = 1.0f + z * ((((-z * (1.0f / 3628800.0f) + (1.0f / 40320.0f)) * z - (1.0f / 720.0f)) * z
        + (1.0f / 24.0f)) * z - 0.5f);
    let k = u32(q) & 3u;
    let sin_q = select(select(select(s, c, k == 1u), -s, k == 2u), -c, k == 3u);
    let cos_q = select(select(select(c, -s, k == 1u), -c, k == 2u), s, k == 3u);
    return vec2<f32>(sin_q, cos_q);
}

// Two independent standard normals (r·cos, r·sin of Box–Muller) from the draws
// `2·stream` and `2·stream + 1` of `k`.
fn rng_normal_pair(k: RngKey, stream: u32) -> vec2<f32> {
    let u1 = (f32(rng_u32(k, 2u * stream) >> 8u) + 0.5f) * (1.0f / 16777216.0f);
    let u2 = f32(rng_u32(k, 2u * stream + 1u) >> 8u) * (1.0f / 16777216.0f);
    let r = sqrt(-2.0f * poly_ln(u1));
    let sc = poly_sincos_turn(u2);
    return vec2<f32>(r * sc.y, r * sc.x);
}
