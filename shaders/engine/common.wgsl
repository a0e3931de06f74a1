// engine/common.wgsl — shared by every environment shader: the counter-based RNG, parameter
// distributions and small vector/quaternion helpers. Each function has a bit-identical
// (integer) or op-for-op (float) Rust twin (COMMON_TWINS in src/gpu/shader.rs).

const PI: f32 = 3.14159265358979;
const MAX_PARAMS: u32 = 16u;
const MAX_ACTION: u32 = 8u;

// ---------------------------------------------------------------------------------------
// Counter-based RNG: a pure hash of (seed, env, episode, stream). No state is carried, so a
// draw does not depend on the batch size, on the chunk an env lives in, or on the order
// envs are stepped in.

fn mix32(v: u32) -> u32 {
    // "lowbias32" integer finaliser (Chris Wellons' hash prospector).
    var x = v;
    x = x ^ (x >> 16u);
    x = x * 0x7feb352du;
    x = x ^ (x >> 15u);
    x = x * 0x846ca68bu;
    x = x ^ (x >> 16u);
    return x;
}

struct RngKey {
    seed_lo: u32,
    seed_hi: u32,
    env: u32,
    episode: u32,
}

fn rng_u32(k: RngKey, stream: u32) -> u32 {
    var h = mix32(k.seed_lo ^ 0x9e3779b9u);
    h = mix32(h ^ k.seed_hi ^ 0x85ebca6bu);
    h = mix32(h ^ k.env ^ 0xc2b2ae35u);
    h = mix32(h ^ k.episode ^ 0x27d4eb2fu);
    return mix32(h ^ stream ^ 0x165667b1u);
}

// Uniform in [0, 1) from draw `2·stream`: the top 24 bits, exact in f32. Streams own two
// draws each so that a uniform and a normal of different streams never share one.
fn rng_uniform(k: RngKey, stream: u32) -> f32 {
    return f32(rng_u32(k, 2u * stream) >> 8u) * (1.0 / 16777216.0);
}

// An index uniform in 0..n (n ≥ 1) from stream `stream`: a desynchronised start step.
fn rng_index(k: RngKey, stream: u32, n: u32) -> u32 {
    return min(u32(rng_uniform(k, stream) * f32(n)), n - 1u);
}

// Standard normal by Box–Muller from the draws at `2·stream` and `2·stream + 1`.
fn rng_normal(k: RngKey, stream: u32) -> f32 {
    let u1 = (f32(rng_u32(k, 2u * stream) >> 8u) + 0.5) * (1.0 / 16777216.0);
    let u2 = f32(rng_u32(k, 2u * stream + 1u) >> 8u) * (1.0 / 16777216.0);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * PI * u2);
}

// ---------------------------------------------------------------------------------------
// Parameter distributions (src/randomize.rs owns the Rust side and the validation).

const DIST_FIXED: u32 = 0u;
const DIST_UNIFORM: u32 = 1u;
const DIST_NORMAL: u32 = 2u;
const DIST_LOG_UNIFORM: u32 = 3u;
const DIST_CHOICE: u32 = 4u;
const DIST_LINSPACE: u32 = 5u;
// A parameter read from the runner's table (its column in `count`); see engine/runner.wgsl.
const DIST_TABLE: u32 = 6u;

struct Dist {
    kind: u32,
    count: u32,
    _pad0: u32,
    _pad1: u32,
    // fixed: (value); uniform/log-uniform: (lo, hi); normal: (mean, std, lo, hi);
    // linspace: (lo, hi)
    a: vec4<f32>,
    // choice: the values, then their cumulative weights
    values: array<vec4<f32>, 2>,
    cumulative: array<vec4<f32>, 2>,
}

fn dist_sample(d: Dist, k: RngKey, stream: u32) -> f32 {
    switch d.kind {
        case 0u: { return d.a.x; }
        case 1u: { return d.a.x + (d.a.y - d.a.x) * rng_uniform(k, stream); }
        case 2u: { return clamp(d.a.x + d.a.y * rng_normal(k, stream), d.a.z, d.a.w); }
        case 3u: {
            let ll = log(d.a.x);
            return exp(ll + (log(d.a.y) - ll) * rng_uniform(k, stream));
        }
        case 4u: {
            let u = rng_uniform(k, stream);
            var pick = d.count - 1u;
            for (var j = 0u; j < d.count; j = j + 1u) {
                if (u < d.cumulative[j / 4u][j % 4u]) { pick = j; break; }
            }
            return d.values[pick / 4u][pick % 4u];
        }
        default: {
            // linspace over the env index: env i takes point i mod count.
            if (d.count <= 1u) { return d.a.x; }
            let j = k.env % d.count;
            return d.a.x + (d.a.y - d.a.x) * f32(j) / f32(d.count - 1u);
        }
    }
}

// ---------------------------------------------------------------------------------------
// Numeric helpers.

fn is_finite(x: f32) -> bool {
    // A bit test: `x != x` may be folded away by shader compilers.
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// The sign of `b` on the magnitude of `a` (bit operations, so ±0 and NaN keep their sign).
fn copysign(a: f32, b: f32) -> f32 {
    return bitcast<f32>((bitcast<u32>(a) & 0x7fffffffu) | (bitcast<u32>(b) & 0x80000000u));
}

// π/2 − f32(π/2): the part of π/2 an f32 drops, for sums accurate past one rounding.
const FRAC_PI_2_LO: f32 = -4.371139e-8;

// atan2(y, x) by range reduction and one polynomial, op for op as its twin (≤ 1.8 ulp; the quadrant and signed zeros as libm): atan of the
// smaller over the larger magnitude t ∈ [0, 1] (SLEEF's `atan2kf` coefficients, Horner in
// t²), moved to its quadrant with π/2 and π in two parts. Used instead of the built-in:
// llvmpipe lowers that to two divisions and odd powers up to t¹¹, which underflow into
// subnormals (a microcode assist per lane) for the near-level angles of a hovering craft.
fn poly_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let swap = ay > ax;
    let num = select(ay, ax, swap);
    let den = select(ax, ay, swap);
    // den = 0 only at x = y = 0: t = 0 there (atan2(±0, ±0) is 0 or π).
    let t = num / select(den, 1.0, den == 0.0);
    let z = t * t;
    let u = ((((((z * 0.002823639 - 0.015956903) * z + 0.04250499) * z - 0.07489009) * z
        + 0.10634793) * z - 0.14202736) * z + 0.19992696) * z - 0.33333102;
    var r = u * z * t + t;
    // atan2(|y|, x) = base ± r; the sign bit of x decides, so atan2(±0, −0) = ±π.
    let x_negative = (bitcast<u32>(x) & 0x80000000u) != 0u;
    r = select(r, -r, swap);
    r = select(r, -r, x_negative);
    let base_lo = select(select(0.0, 2.0 * FRAC_PI_2_LO, x_negative), FRAC_PI_2_LO, swap);
    let base = select(select(0.0, PI, x_negative), 0.5 * PI, swap);
    return copysign((r + base_lo) + base, y);
}

// asin(x) for x ∈ [−1, 1], op for op as its twin (cephes' `asinf`, ≤ 2.4 ulp): a
// polynomial in x² up to |x| = 1/2, beyond it π/2 − 2·asin(√((1 − |x|)/2)).
fn poly_asin(x: f32) -> f32 {
    let a = abs(x);
    let far = a > 0.5;
    let z = select(a * a, (-a + 1.0) * 0.5, far);
    let s = select(a, sqrt(z), far);
    let p = ((((z * 4.21632e-2 + 2.4181312e-2) * z + 4.5470025e-2) * z + 7.4953005e-2) * z
        + 0.16666752) * z;
    var r = p * s + s;
    r = select(r, -(r + r) + 0.5 * PI, far);
    return copysign(r, x);
}

// Hamilton product of quaternions stored as (w, x, y, z) in a vec4 (x = w component).
fn quat_mul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x,
    );
}

// Third column of the rotation matrix of unit quaternion q = (w, x, y, z): R·e_z.
fn quat_rotate_z(q: vec4<f32>) -> vec3<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    return vec3<f32>(
        2.0 * (x * z + w * y),
        2.0 * (y * z - w * x),
        1.0 - 2.0 * (x * x + y * y),
    );
}
