// envs/assist/arm.wgsl — the assist env's human arm: its parameters from ξ (`env_make_params`),
// the joints' trigonometry carried by rotation (`Trig`), the arm's pose, the tool's spring
// contact and one backward-Euler sub-step of the PD-driven joints (`human_advance`). Composed
// before envs/assist/assist.wgsl (the env) and before sysid/assist/ukf/kernel.wgsl (the UKF, which replays these
// sub-steps without contact); both need `cfg`, COS_SERIES and SIN_SERIES (Consts::wgsl) and
// engine/common.wgsl. Rust twins: ARM_TWINS in src/envs/assist/mod.rs.

const FAR: f32 = 1000.0;

struct Params {
    strength: f32,
    grav_res: f32,                              // 1 − s·gravity_comp
    skp0: f32, skp1: f32, skp2: f32,            // s·Kp
    dinv0: f32, dinv1: f32, dinv2: f32,         // 1 / (b + s·Kd + h·s·Kp)
    lo0: f32, lo1: f32, lo2: f32,               // scaled joint limits, rad
    hi0: f32, hi1: f32, hi2: f32,
    trem0: f32, trem1: f32, trem2: f32,         // tremor amplitudes, rad
}

struct HumanFrame {
    elbow: vec3<f32>,
    wrist: vec3<f32>,
    d1: vec3<f32>,
    d2: vec3<f32>,
    lat: vec3<f32>,
    a1: vec3<f32>,      // anterior axis of the upper arm, lat × d1
    s1: f32,
    s13: f32,
}

struct Touch {
    delta: vec3<f32>,   // tool tip − closest axis point
    inv: f32,           // 1 / |delta| (|delta| ≥ 1e-6)
    n: vec3<f32>,       // delta · inv
    axis: vec3<f32>,
    point: vec3<f32>,
    depth: f32,
    force: f32,
}

// Cosines and sines of four angles. A step computes them once and its sub-steps rotate
// them by their angle changes (Trig::rotate in Rust): a software adapter's sin and cos cost
// a range reduction each, and a sub-step moves a joint by a small angle.
struct Trig {
    c: vec4<f32>,
    s: vec4<f32>,
}

// cos a and sin a of four angles (|a| ≤ 100 rad) in plain f32 operations, op for op as the
// twin: the nearest quarter turn k (ties to even) taken out
// in three parts (k·P1 and k·P2 exact), the rest (|r| ≤ π/4) by Taylor polynomials to r⁹ and
// r¹⁰, then rotated by k quarter turns: k's two low bits, read from the bits of k + 1.5·2²³,
// pick the swap and the signs, which are flipped in the sign bit. Cheaper than a software
// adapter's sin and cos (one range reduction for both, no float-to-int conversion), and the
// twin gets the kernel's bits instead of libm's.
fn trig_of(a: vec4<f32>) -> Trig {
    let k = round(a * 0.63661975f);
    let r = ((a - k * 1.5703125f) - k * 4.8387050628662e-4f) - k * -4.3711388e-8f;
    let z = r * r;
    let sr = r + r * z * (-0.16666667f + z * (0.008333334f + z * (-0.0001984127f + z * 2.7557319e-6f)));
    let cr = 1.0f + z * (-0.5f + z * (0.041666668f + z * (-0.0013888889f + z * (2.4801588e-5f + z * -2.7557319e-7f))));
    // k + 1.5·2²³ (exact for |k| < 2²²) holds k in its low mantissa bits, two's complement.
    let q = bitcast<vec4<u32>>(k + 12582912.0f);
    let odd = (q & vec4<u32>(1u)) != vec4<u32>(0u);
    let c1 = select(cr, sr, odd);
    let s1 = select(sr, cr, odd);
    let cos_sign = ((q + vec4<u32>(1u)) & vec4<u32>(2u)) << vec4<u32>(30u);
    let sin_sign = (q & vec4<u32>(2u)) << vec4<u32>(30u);
    return Trig(bitcast<vec4<f32>>(bitcast<vec4<u32>>(c1) ^ cos_sign), bitcast<vec4<f32>>(bitcast<vec4<u32>>(s1) ^ sin_sign));
}

// Angle addition with cos d and sin d from their Taylor series to the 8th and 9th order
// (COS_SERIES, SIN_SERIES: generated with the config), each evaluated in Estrin's form (in
// d² and d⁴): the human joints' rotation is on the sub-step's critical dependency chain,
// and Estrin's form is 3 operations shorter there than Horner's.
fn rotate(t: Trig, d: vec4<f32>) -> Trig {
    return rotate_with(t, d, COS_SERIES, SIN_SERIES);
}

// `rotate` with the series coefficients cc, ss; cfg.robot_cos and cfg.robot_sin are cut to
// the robot's speed limit, their zero coefficients folded away by the shader compiler.
fn rotate_with(t: Trig, d: vec4<f32>, cc: vec4<f32>, ss: vec4<f32>) -> Trig {
    let d2 = d * d;
    let d4 = d2 * d2;
    let cd = (1.0 + d2 * cc.x) + d4 * ((cc.y + d2 * cc.z) + d4 * cc.w);
    let sd = d * ((1.0 + d2 * ss.x) + d4 * ((ss.y + d2 * ss.z) + d4 * ss.w));
    return Trig(t.c * cd - t.s * sd, t.s * cd + t.c * sd);
}

// Heading (facing + ψ), θ1 and θ1 + θ3 of the human arm.
fn human_trig(q: vec3<f32>) -> Trig {
    return trig_of(vec4<f32>(cfg.facing + q.y, q.x, q.x + q.z, 0.0));
}

fn frame_of(t: Trig) -> HumanFrame {
    let cy = t.c.x;
    let sy = t.s.x;
    let c1 = t.c.y;
    let s1 = t.s.y;
    let c13 = t.c.z;
    let s13 = t.s.z;
    let d1 = vec3<f32>(-sy * s1, cy * s1, -c1);
    let d2 = vec3<f32>(-sy * s13, cy * s13, -c13);
    let elbow = cfg.shoulder + d1 * cfg.upper_len;
    let wrist = elbow + d2 * cfg.fore_len;
    return HumanFrame(elbow, wrist, d1, d2, vec3<f32>(cy, sy, 0.0), vec3<f32>(-sy * c1, cy * c1, s1), s1, s13);
}

fn human_frame(q: vec3<f32>) -> HumanFrame {
    return frame_of(human_trig(q));
}

fn touch(p: vec3<f32>, a: vec3<f32>, d: vec3<f32>, len: f32, radius: f32) -> Touch {
    let pa = p - a;
    let t = min(max(dot(pa, d), 0.0), len);
    let c = a + d * t;
    let delta = pa - d * t;
    let dist = sqrt(dot(delta, delta));
    let depth = radius + cfg.tool_radius - dist;
    let inv = 1.0 / max(dist, 1e-6);
    let n = delta * inv;
    return Touch(delta, inv, n, c, c + n * radius, depth, cfg.stiffness * max(depth, 0.0));
}

fn gravity(f: HumanFrame, grav_res: f32) -> vec3<f32> {
    return vec3<f32>(-(cfg.grav_upper * f.s1 + cfg.grav_fore * f.s13), 0.0, -cfg.grav_fore * f.s13) * grav_res;
}

struct ContactDirs {
    g1: vec3<f32>,
    g2: vec3<f32>,
}

// g = ∂depth/∂q of the two capsule contacts: pitch about the lateral axis through the
// shoulder, yaw about z through the shoulder, elbow about the lateral axis through the elbow.
// n·(a × r) = a·(r × n), and r × n is the same for the axis point as for the surface point,
// so one cross product per contact serves every joint. The cross products take the
// unnormalised delta and the result is scaled by 1/|delta| last, so that they run beside
// the square root and the division instead of after them.
fn contact_dirs(f: HumanFrame, t1: Touch, t2: Touch) -> ContactDirs {
    let m1 = cross(t1.axis - cfg.shoulder, t1.delta);
    let m2 = cross(t2.axis - cfg.shoulder, t2.delta);
    let p1 = f.lat.x * m1.x + f.lat.y * m1.y;
    let p2 = f.lat.x * m2.x + f.lat.y * m2.y;
    return ContactDirs(vec3<f32>(p1, m1.z, 0.0) * t1.inv, vec3<f32>(p2, m2.z, p2 - cfg.upper_len * dot(t2.delta, f.a1)) * t2.inv);
}

// One sub-step of the massless, PD-driven human arm: backward Euler in the PD and contact
// stiffness, gravity explicit, joint angles clamped to the scaled limits. The implicit
// matrix is diagonal plus a rank-one term per contact: Woodbury reduces it to a 2×2 solve.
fn human_substep(p: Params, skp: vec3<f32>, dinv: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>,
                 q: vec3<f32>, f: HumanFrame, qstar: vec3<f32>, tool: vec3<f32>) -> vec3<f32> {
    let t1 = touch(tool, cfg.shoulder, f.d1, cfg.upper_len, cfg.upper_radius);
    let t2 = touch(tool, f.elbow, f.d2, cfg.fore_len, cfg.fore_radius);
    let g = contact_dirs(f, t1, t2);
    let g1 = g.g1;
    let g2 = g.g2;
    let w1 = select(0.0, cfg.hk, t1.depth > 0.0);
    let w2 = select(0.0, cfg.hk, t2.depth > 0.0);
    let contact = g1 * (-t1.force) + g2 * (-t2.force);
    let tau = human_torque(p, skp, q, f, qstar) + contact;
    let y = tau * cfg.h * dinv;
    let u1 = g1 * dinv;
    let u2 = g2 * dinv;
    let g12 = dot(g1, u2);
    let m00 = 1.0 + w1 * dot(g1, u1);
    let m01 = w1 * g12;
    let m10 = w2 * g12;
    let m11 = 1.0 + w2 * dot(g2, u2);
    let r1 = w1 * dot(g1, y);
    let r2 = w2 * dot(g2, y);
    let inv_det = 1.0 / (m00 * m11 - m01 * m10);
    let z1 = (m11 * r1 - m01 * r2) * inv_det;
    let z2 = (m00 * r2 - m10 * r1) * inv_det;
    let dq = y - u1 * z1 - u2 * z2;
    return min(max(q + dq, lo), hi);
}

// x clamped to [lo, hi] by comparison and selection. A software adapter's max and min with
// a bound that is not a compile-time constant add a NaN test of the bound and a blend (NIR's
// fmax returns the operand that is not NaN); a compare and a select need neither, so this
// is fewer instructions. On a dependency chain max and min are still the shorter (the NaN
// test of a bound known early is off the chain, a compare is 3 cycles), so the sub-step
// keeps them for its joints.
fn clamp_to(x: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>) -> vec3<f32> {
    let above_lo = select(x, lo, x < lo);
    return select(above_lo, hi, above_lo > hi);
}

struct HumanStep {
    q: vec3<f32>,
    t: Trig,
}

// The joints moved from q to q1, their trigonometry rotated along.
fn human_moved(q: vec3<f32>, t: Trig, q1: vec3<f32>) -> HumanStep {
    let d1 = q1.x - q.x;
    return HumanStep(q1, rotate(t, vec4<f32>(q1.y - q.y, d1, d1 + (q1.z - q.z), 0.0)));
}

fn human_advance(p: Params, skp: vec3<f32>, dinv: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>,
                 q: vec3<f32>, t: Trig, qstar: vec3<f32>, tool: vec3<f32>) -> HumanStep {
    return human_moved(q, t, human_substep(p, skp, dinv, lo, hi, q, frame_of(t), qstar, tool));
}

// The joint torques of the PD and the uncompensated gravity.
fn human_torque(p: Params, skp: vec3<f32>, q: vec3<f32>, f: HumanFrame, qstar: vec3<f32>) -> vec3<f32> {
    return skp * (qstar - q) + gravity(f, p.grav_res);
}

// `human_advance` with no contact (the UKF's model): both contact weights and forces are
// zero there, so its Woodbury terms vanish exactly and this gives the same values.
fn human_free_advance(p: Params, skp: vec3<f32>, dinv: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>,
                      q: vec3<f32>, t: Trig, qstar: vec3<f32>) -> HumanStep {
    let y = human_torque(p, skp, q, frame_of(t), qstar) * cfg.h * dinv;
    return human_moved(q, t, clamp_to(q + y, lo, hi));
}

fn env_make_params(xi: array<f32, MAX_PARAMS>, k: RngKey) -> Params {
    let s = xi[0];
    let l = xi[1];
    let skp = cfg.kp * s;
    let dinv = 1.0 / (cfg.damping + cfg.kd * s + skp * cfg.h);
    let lo = cfg.rest + (cfg.human_lo - cfg.rest) * l;
    let hi = cfg.rest + (cfg.human_hi - cfg.rest) * l;
    return Params(s, 1.0 - s * cfg.gravity_comp, skp.x, skp.y, skp.z, dinv.x, dinv.y, dinv.z,
                  lo.x, lo.y, lo.z, hi.x, hi.y, hi.z, xi[2], xi[3], xi[4]);
}
