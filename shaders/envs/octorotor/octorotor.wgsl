// envs/octorotor/octorotor.wgsl — the octorotor env (model: docs/envs/octorotor.md). Per control period
// (dt = 10 ms): the cascade PD controller and the allocation give eight speed references;
// then `substeps` sub-steps of backward-Euler motors (closed-form root of the implicit
// quadratic, voltage clip handled piecewise) and an RK4 rigid body with the attitude carried
// as a unit quaternion. Euler angles are recovered once per control period for the
// controller. Rust twins: OCTOROTOR_TWINS in src/envs/octorotor/mod.rs.

const N_ROTORS: u32 = 8u;
const TRACE_DIM: u32 = 15u;
// The diagonal rotors' lever arm in units of l (cos 45°). The eight rotors are carried as two
// vec4 (rotors 1–4, 5–8) so that the shader compiler keeps them in registers (no dynamically
// indexed arrays in the hot loop).
const C45: f32 = 0.7071067811865476;

const REF_STEP: u32 = 0u;
const REF_WAYPOINTS: u32 = 1u;
const REF_LEMNISCATE: u32 = 2u;

// Constant across envs: `struct EnvConfig` and `const cfg` are generated in front of this
// file from the Rust config (GpuConfig::fields in src/envs/octorotor/model.rs): g, mass (the
// controller's nominal mass), arm, b, d, w2_max, inertia and its inverses, motor constants
// (r0, km, ke, izzm, k_w, inv_k_w, v_max), inner-loop gains, angle_clip, dt, h (sub-step),
// h_motor (motor sub-step), term_dist, settle_band, the reference (ref_kind, goal,
// lem_amp, lem_period, waypoints, n_waypoints), substeps, motor_substeps, max_steps,
// decision (control steps per agent step), obs_error, and the allocation
// (ω²_1..4) = alloc_lo · (T, τx, τy, τz), (ω²_5..8) = alloc_hi · (T, τx, τy, τz).

struct State {
    px: f32, py: f32, pz: f32,
    vx: f32, vy: f32, vz: f32,
    qw: f32, qx: f32, qy: f32, qz: f32,
    wx: f32, wy: f32, wz: f32,
    rotor: array<f32, 8>,
    step: u32,
    x_unsettled: u32,   // last control step after which |x − x_ref| ≥ 0.1 m
}

struct Params {
    g: array<f32, 8>,     // km / R per rotor (R: winding resistance, Ω)
    r: array<f32, 8>,     // R per rotor, Ω: the R̂ the observation tells (the oracle's; sysid replaces it)
    mass: f32,            // the plant's mass, kg
    inv_mass: f32,
    _pad0: f32,
    _pad1: f32,
}

struct Rotors {
    lo: vec4<f32>,
    hi: vec4<f32>,
}

struct Body {
    p: vec3<f32>,
    v: vec3<f32>,
    q: vec4<f32>,   // (w, x, y, z)
    w: vec3<f32>,
}

fn reference_at(t: f32) -> vec3<f32> {
    if (cfg.ref_kind == REF_WAYPOINTS) {
        var out = cfg.waypoints[0].yzw;
        for (var j = 1u; j < cfg.n_waypoints; j = j + 1u) {
            let a = cfg.waypoints[j - 1u];
            let b = cfg.waypoints[j];
            if (t >= b.x) {
                out = b.yzw;
            } else if (t > a.x) {
                out = a.yzw + (b.yzw - a.yzw) * ((t - a.x) / (b.x - a.x));
            }
        }
        return out;
    }
    if (cfg.ref_kind == REF_LEMNISCATE) {
        // Lemniscate of Gerono around the centre: x = A sin(ωt), y = A sin(ωt) cos(ωt).
        let ph = 2.0 * PI * t / cfg.lem_period;
        let s = sin(ph);
        return cfg.goal.xyz + vec3<f32>(cfg.lem_amp * s, cfg.lem_amp * s * cos(ph), 0.0);
    }
    return cfg.goal.xyz;
}

// ZYX Euler angles (φ, θ, ψ) of a unit quaternion, by the twin's polynomials
// (engine/common.wgsl's poly_atan2 and poly_asin), not the built-ins.
fn euler_of(q: vec4<f32>) -> vec3<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    let roll = poly_atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
    let pitch = poly_asin(clamp(2.0 * (w * y - z * x), -1.0, 1.0));
    let yaw = poly_atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z));
    return vec3<f32>(roll, pitch, yaw);
}

// Cascade PD (position → attitude, altitude) and allocation: the rotor speed references.
fn controller(s: State, gains: array<f32, MAX_ACTION>) -> Rotors {
    let q = vec4<f32>(s.qw, s.qx, s.qy, s.qz);
    let eta = euler_of(q);
    let pref = reference_at(f32(s.step) * cfg.dt);
    let ex = pref.x - s.px;
    let ey = pref.y - s.py;
    // cos ψ and sin ψ straight from the quaternion (ψ = atan2(yn, yd)): no trigonometry.
    let yn = 2.0 * (q.x * q.w + q.y * q.z);
    let yd = 1.0 - 2.0 * (q.z * q.z + q.w * q.w);
    let yr = 1.0 / sqrt(yn * yn + yd * yd);
    let cy = yd * yr;
    let sy = yn * yr;
    let exb = ex * cy + ey * sy;
    let eyb = ey * cy - ex * sy;
    let theta_d = clamp(gains[0] * (exb - s.vx) - gains[1] * s.vx, -cfg.angle_clip, cfg.angle_clip);
    let phi_d = clamp(-(gains[2] * (eyb - s.vy) - gains[3] * s.vy), -cfg.angle_clip, cfg.angle_clip);
    let tx = -cfg.ixx * (cfg.kp_att * (eta.x - phi_d) + cfg.kd_att * s.wx);
    let ty = -cfg.iyy * (cfg.kp_att * (eta.y - theta_d) + cfg.kd_att * s.wy);
    let tz = -cfg.izz * (cfg.kp_att * eta.z + cfg.kd_att * s.wz);
    let thrust = cfg.mass * (cfg.g - cfg.kd_z * s.vz - cfg.kp_z * (s.pz - pref.z));
    let u = vec4<f32>(thrust, tx, ty, tz);
    return Rotors(sqrt(clamp(cfg.alloc_lo * u, vec4<f32>(0.0), vec4<f32>(cfg.w2_max))),
                  sqrt(clamp(cfg.alloc_hi * u, vec4<f32>(0.0), vec4<f32>(cfg.w2_max))));
}

// The speed controller's voltage at ω = 0 (before the clip): v(ω) = v0 − k_ω·ω with
// v0 = (k_ω + ke + (R0·d/km)·ω_ref)·ω_ref.
fn speed_law_v0(w_ref: vec4<f32>) -> vec4<f32> {
    return w_ref * (cfg.k_w + cfg.ke + (cfg.r0 * cfg.d / cfg.km) * w_ref);
}

// One backward-Euler step, for four rotors, of Izzm·dω/dt = (km/R)·v − d·ω² − (km·ke/R)·ω
// with the speed controller v = clip(k_ω·(ω_ref − ω) + ke·ω_ref + (R0·d/km)·ω_ref², 0, V_max)
// evaluated at the new ω (it is an analogue loop); g = km/R, a = Izzm/h_motor. The implicit
// residual F(ω⁺) = a·(ω⁺ − ω) + d·ω⁺² + g·ke·ω⁺ − g·v(ω⁺) is increasing, so its sign at the
// two speeds where the linear law reaches V_max (w_hi) and 0 (w_lo) tells which piece holds
// the root: the V_max piece where F(w_hi) > 0 (and w_hi > 0), i.e. ω < w_sat_hi; the 0 V
// piece where F(w_lo) < 0, i.e. ω > w_sat_lo; else the linear one. Each piece is
// d·ω⁺² + bq·ω⁺ − (a·ω + g·v) = 0, solved by one square root. What depends only on ω_ref and
// g is made once per control period (the plan: the two speeds, g·v0, and g itself); a step
// is two comparisons, bq and g·v from g by a multiply-add, and the root. Holding bq and
// g·V_max in the plan as well ran 1.17× slower on llvmpipe (more values live across the
// sub-steps; docs/perf.md).
struct MotorPlan {
    w_sat_hi: vec4<f32>,
    w_sat_lo: vec4<f32>,
    gv_lin: vec4<f32>,
    g: vec4<f32>,
}

fn motor_plan(w_ref: vec4<f32>, g: vec4<f32>) -> MotorPlan {
    let a = cfg.izzm / cfg.h_motor;
    let v0 = speed_law_v0(w_ref);
    let w_hi = (v0 - cfg.v_max) * cfg.inv_k_w;
    let w_lo = v0 * cfg.inv_k_w;
    // F(w_x) + a·ω = w_x·(d·w_x + g·ke + a), less g·V_max on the V_max piece.
    let bq_sat = fma(g, vec4<f32>(cfg.ke), vec4<f32>(a));
    let f_hi = fma(w_hi, fma(vec4<f32>(cfg.d), w_hi, bq_sat), -(g * cfg.v_max));
    let f_lo = w_lo * fma(vec4<f32>(cfg.d), w_lo, bq_sat);
    var m: MotorPlan;
    m.w_sat_hi = select(vec4<f32>(-3.0e38), f_hi * (1.0 / a), w_hi > vec4<f32>(0.0));
    m.w_sat_lo = f_lo * (1.0 / a);
    m.gv_lin = g * v0;
    m.g = g;
    return m;
}

fn motor_step(w: vec4<f32>, m: MotorPlan) -> vec4<f32> {
    let a = cfg.izzm / cfg.h_motor;
    let sat_hi = w < m.w_sat_hi;
    let sat = sat_hi | (w > m.w_sat_lo);
    // bq = g·(k_ω + ke) + a on the linear piece, g·ke + a on the clipped ones; g·v likewise.
    let bq = fma(m.g, select(vec4<f32>(cfg.k_w + cfg.ke), vec4<f32>(cfg.ke), sat), vec4<f32>(a));
    let gv = select(m.gv_lin, m.g * select(vec4<f32>(0.0), vec4<f32>(cfg.v_max), sat_hi), sat);
    return motor_root(bq, fma(vec4<f32>(a), w, gv));
}

// The body's RK4 step uses the structure of its equations: ṗ = v and v̇ = R(q)·e_z·T/m − g·e_z
// depend on neither p nor v, so the stages carry only q and ω. With z_i = R(q_i)·e_z the
// classical combination is p⁺ = p + h·v + (h²/6)·(T/m·(z1 + z2 + z3) − 3g·e_z) and
// v⁺ = v + (h/6)·T/m·(z1 + 2z2 + 2z3 + z4) − h·g·e_z: the same RK4 step in fewer operations.
// The attitude stages use 2q̇ = q ⊗ (0, ω), the ½ folded into the step sizes; the attitude is
// renormalised after the step. `fma` marks each multiply-add (a GPU fuses it; llvmpipe
// evaluates it as a product and a sum, as the CPU twin does).

// 2q̇ = q ⊗ (0, ω), written out: the zero scalar part saves a third of the product.
fn quat_rate2(q: vec4<f32>, w: vec3<f32>) -> vec4<f32> {
    let qv = q.yzw;
    let cr = fma(qv.yzx, w.zxy, -(qv.zxy * w.yzx));
    let d = fma(qv.x, w.x, fma(qv.y, w.y, qv.z * w.z));
    return vec4<f32>(-d, fma(vec3<f32>(q.x), w, cr));
}

// ω̇ = J⁻¹·(τ − ω × Jω) for the diagonal J: ω × Jω = ((Izz − Iyy)·ωy·ωz, (Ixx − Izz)·ωz·ωx,
// (Iyy − Ixx)·ωx·ωy); tau_j = J⁻¹·τ.
fn omega_rate(w: vec3<f32>, tau_j: vec3<f32>) -> vec3<f32> {
    let gyro = vec3<f32>((cfg.iyy - cfg.izz) * cfg.inv_ixx, (cfg.izz - cfg.ixx) * cfg.inv_iyy,
                         (cfg.ixx - cfg.iyy) * cfg.inv_izz);
    return fma(w.yzx * w.zxy, gyro, tau_j);
}

// One RK4 stage at attitude q and rates w: R(q)·e_z, 2q̇ and ω̇.
struct Stage {
    z: vec3<f32>,
    dq: vec4<f32>,
    dw: vec3<f32>,
}

fn rk_stage(q: vec4<f32>, w: vec3<f32>, tau_j: vec3<f32>) -> Stage {
    return Stage(quat_rotate_z(q), quat_rate2(q, w), omega_rate(w, tau_j));
}

fn body_rk4(x: Body, thrust: f32, tau: vec3<f32>, inv_mass: f32, h: f32) -> Body {
    let a_thrust = thrust * inv_mass;
    let tau_j = tau * vec3<f32>(cfg.inv_ixx, cfg.inv_iyy, cfg.inv_izz);
    let hq = vec4<f32>(0.25 * h);
    let hw = vec3<f32>(0.5 * h);
    let k1 = rk_stage(x.q, x.w, tau_j);
    let k2 = rk_stage(fma(k1.dq, hq, x.q), fma(k1.dw, hw, x.w), tau_j);
    // The sums are formed as the stages are made: fewer stage values stay alive.
    var z123 = k1.z + k2.z;
    var dq = fma(k2.dq, vec4<f32>(2.0), k1.dq);
    var dw = fma(k2.dw, vec3<f32>(2.0), k1.dw);
    let k3 = rk_stage(fma(k2.dq, hq, x.q), fma(k2.dw, hw, x.w), tau_j);
    z123 = z123 + k3.z;
    dq = fma(k3.dq, vec4<f32>(2.0), dq);
    dw = fma(k3.dw, vec3<f32>(2.0), dw);
    let k4 = rk_stage(fma(k3.dq, vec4<f32>(0.5 * h), x.q), fma(k3.dw, vec3<f32>(h), x.w), tau_j);
    dq = dq + k4.dq;
    dw = dw + k4.dw;
    // z1 + 2z2 + 2z3 + z4 = 2·(z1 + z2 + z3) + (z4 − z1).
    let z1224 = fma(z123, vec3<f32>(2.0), k4.z - k1.z);
    let ez = vec3<f32>(0.0, 0.0, 1.0);
    var out: Body;
    // p⁺ = p + h·(v + (h/6)·(T/m·(z1 + z2 + z3) − 3g·e_z)), v⁺ = v + (h/6)·(T/m·(z1 + 2z2 + 2z3 +
    // z4) − 6g·e_z): each state gets its increment as one product, so it is rounded once per
    // sub-step (a sum of sums would let the shader compiler reassociate it into two).
    let h6 = vec3<f32>(h / 6.0);
    out.p = fma(vec3<f32>(h), fma(h6, fma(z123, vec3<f32>(a_thrust), (-3.0 * cfg.g) * ez), x.v), x.p);
    out.v = fma(h6, fma(z1224, vec3<f32>(a_thrust), (-6.0 * cfg.g) * ez), x.v);
    let q = fma(dq, vec4<f32>(h / 12.0), x.q);
    out.q = q * (1.0 / sqrt(fma(q.x, q.x, fma(q.y, q.y, fma(q.z, q.z, q.w * q.w)))));
    out.w = fma(dw, vec3<f32>(h / 6.0), x.w);
    return out;
}

// What a sub-step carries: the body and the rotor speeds.
struct Sub {
    x: Body,
    lo: vec4<f32>,
    hi: vec4<f32>,
}

// What holds over a control period: the motor plans (from the speed references and
// g = km/R per rotor) and 1/mass.
struct SubConst {
    m_lo: MotorPlan,
    m_hi: MotorPlan,
    inv_mass: f32,
}

// One rigid-body sub-step: `motor_substeps` motor steps, then RK4 with the mean forces.
fn substep(c: SubConst, y: Sub) -> Sub {
    var lo = y.lo;
    var hi = y.hi;
    let inv_m = 1.0 / f32(cfg.motor_substeps);
    // The body sees the mean of the forces after each motor sub-step.
    var thrust = 0.0;
    var tau = vec3<f32>(0.0);
    for (var j = 0u; j < cfg.motor_substeps; j = j + 1u) {
        lo = motor_step(lo, c.m_lo);
        hi = motor_step(hi, c.m_hi);
        // Thrust and torques, the rotor geometry (the twin's ROLL_ARM, PITCH_ARM, YAW_SIGN)
        // written out:
        // rotors 1, 3, 5, 7 turn one way, 2, 4, 6, 8 the other.
        let w2l = lo * lo;
        let w2h = hi * hi;
        let odd = (w2l.x + w2l.z) + (w2h.x + w2h.z);
        let even = (w2l.y + w2l.w) + (w2h.y + w2h.w);
        thrust = thrust + cfg.b * (odd + even);
        let roll = (w2l.x - w2h.x) + C45 * ((w2l.y + w2h.w) - (w2l.w + w2h.y));
        let pitch = (w2h.z - w2l.z) + C45 * ((w2h.y + w2h.w) - (w2l.y + w2l.w));
        tau = tau + vec3<f32>(roll, pitch, even - odd) * vec3<f32>(cfg.b * cfg.arm, cfg.b * cfg.arm, cfg.d);
    }
    return Sub(body_rk4(y.x, thrust * inv_m, tau * inv_m, c.inv_mass, cfg.h), lo, hi);
}

fn substeps2(c: SubConst, y: Sub) -> Sub {
    return substep(c, substep(c, y));
}

fn substeps4(c: SubConst, y: Sub) -> Sub {
    return substeps2(c, substeps2(c, y));
}

fn substeps8(c: SubConst, y: Sub) -> Sub {
    return substeps4(c, substeps4(c, y));
}

// The period's cfg.substeps sub-steps, unrolled: blocks of 8 in a loop, then the binary
// digits of the rest (constant conditions, folded by the compiler; the default 2 need no
// loop). A software adapter runs a loop under a lane mask and keeps its loop-carried values
// in memory, blending each write with the mask; straight-line sub-steps keep them in
// registers (as in envs/assist/assist.wgsl; docs/perf.md). The same operations in the same order.
fn substeps(c: SubConst, y: Sub) -> Sub {
    var z = y;
    for (var k = 0u; k < cfg.substeps / 8u; k = k + 1u) {
        z = substeps8(c, z);
    }
    if ((cfg.substeps & 4u) != 0u) {
        z = substeps4(c, z);
    }
    if ((cfg.substeps & 2u) != 0u) {
        z = substeps2(c, z);
    }
    if ((cfg.substeps & 1u) != 0u) {
        z = substep(c, z);
    }
    return z;
}

// One 10 ms control period towards the speed references `w_ref`; returns the tracking
// error after it.
fn control_step(p: Params, s: ptr<function, State>, w_ref: Rotors) -> f32 {
    let x0 = Body(vec3<f32>((*s).px, (*s).py, (*s).pz), vec3<f32>((*s).vx, (*s).vy, (*s).vz),
                  vec4<f32>((*s).qw, (*s).qx, (*s).qy, (*s).qz), vec3<f32>((*s).wx, (*s).wy, (*s).wz));
    let lo0 = vec4<f32>((*s).rotor[0], (*s).rotor[1], (*s).rotor[2], (*s).rotor[3]);
    let hi0 = vec4<f32>((*s).rotor[4], (*s).rotor[5], (*s).rotor[6], (*s).rotor[7]);
    let g_lo = vec4<f32>(p.g[0], p.g[1], p.g[2], p.g[3]);
    let g_hi = vec4<f32>(p.g[4], p.g[5], p.g[6], p.g[7]);
    let end = substeps(SubConst(motor_plan(w_ref.lo, g_lo), motor_plan(w_ref.hi, g_hi), p.inv_mass), Sub(x0, lo0, hi0));
    let x = end.x;
    let lo = end.lo;
    let hi = end.hi;
    (*s).px = x.p.x; (*s).py = x.p.y; (*s).pz = x.p.z;
    (*s).vx = x.v.x; (*s).vy = x.v.y; (*s).vz = x.v.z;
    (*s).qw = x.q.x; (*s).qx = x.q.y; (*s).qy = x.q.z; (*s).qz = x.q.w;
    (*s).wx = x.w.x; (*s).wy = x.w.y; (*s).wz = x.w.z;
    (*s).rotor = array<f32, 8>(lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
    (*s).step = (*s).step + 1u;
    return length(x.p - reference_at(f32((*s).step) * cfg.dt));
}

// The voltage the speed controller applies at speed w (references w_ref): the linear law
// clipped to [0, V_max], as inside motor_step.
fn motor_voltage(w: vec4<f32>, w_ref: vec4<f32>) -> vec4<f32> {
    return clamp(speed_law_v0(w_ref) - cfg.k_w * w, vec4<f32>(0.0), vec4<f32>(cfg.v_max));
}

// Measurements after a control step: rotor speeds, the voltages and currents of the last
// motor sub-step (i = (V − ke·ω)/R = g·(V − ke·ω)/km).
fn write_measure(p: Params, local: u32, t: u32, s: State, w_ref: Rotors, key: RngKey) {
    let lo = vec4<f32>(s.rotor[0], s.rotor[1], s.rotor[2], s.rotor[3]);
    let hi = vec4<f32>(s.rotor[4], s.rotor[5], s.rotor[6], s.rotor[7]);
    let v_lo = motor_voltage(lo, w_ref.lo);
    let v_hi = motor_voltage(hi, w_ref.hi);
    let g_lo = vec4<f32>(p.g[0], p.g[1], p.g[2], p.g[3]);
    let g_hi = vec4<f32>(p.g[4], p.g[5], p.g[6], p.g[7]);
    let i_lo = g_lo * (v_lo - cfg.ke * lo) / cfg.km;
    let i_hi = g_hi * (v_hi - cfg.ke * hi) / cfg.km;
    measure_put4(local, t, 0u, lo, key, s.step);
    measure_put4(local, t, 4u, hi, key, s.step);
    measure_put4(local, t, 8u, v_lo, key, s.step);
    measure_put4(local, t, 12u, v_hi, key, s.step);
    measure_put4(local, t, 16u, i_lo, key, s.step);
    measure_put4(local, t, 20u, i_hi, key, s.step);
    measure_end();
}

fn write_trace(local: u32, t: u32, s: State) {
    let eta = euler_of(vec4<f32>(s.qw, s.qx, s.qy, s.qz));
    trace_put(local, t, 0u, f32(s.step) * cfg.dt);
    trace_put(local, t, 1u, s.px);
    trace_put(local, t, 2u, s.py);
    trace_put(local, t, 3u, s.pz);
    trace_put(local, t, 4u, eta.x);
    trace_put(local, t, 5u, eta.y);
    trace_put(local, t, 6u, eta.z);
    for (var i = 0u; i < N_ROTORS; i = i + 1u) {
        trace_put(local, t, 7u + i, s.rotor[i]);
    }
}

fn env_make_params(xi: array<f32, MAX_PARAMS>, k: RngKey) -> Params {
    var p: Params;
    for (var i = 0u; i < N_ROTORS; i = i + 1u) {
        let r = xi[i] * cfg.r0;
        p.g[i] = cfg.km / r;
        p.r[i] = r;
    }
    p.mass = xi[8];
    p.inv_mass = 1.0 / xi[8];
    return p;
}

fn env_reset(p: Params, k: RngKey, desync: bool) -> State {
    var s: State;
    s.qw = 1.0;
    let hover = sqrt(p.mass * cfg.g / (f32(N_ROTORS) * cfg.b));
    for (var i = 0u; i < N_ROTORS; i = i + 1u) {
        s.rotor[i] = hover;
    }
    if (desync) {
        s.step = rng_index(k, STREAM_RESET + 80u, cfg.max_steps);
    }
    return s;
}

fn env_step(p: Params, s: ptr<function, State>, a: array<f32, MAX_ACTION>, ctx: StepCtx,
            trace_t: ptr<function, u32>) -> StepOutcome {
    var out: StepOutcome;
    for (var m = 0u; m < cfg.decision; m = m + 1u) {
        let w_ref = controller(*s, a);
        let e = control_step(p, s, w_ref);
        let x_err = abs((*s).px - reference_at(f32((*s).step) * cfg.dt).x);
        (*s).x_unsettled = select((*s).x_unsettled, (*s).step, x_err >= cfg.settle_band);
        if (trace_enabled(ctx.local, *trace_t)) { write_trace(ctx.local, *trace_t, *s); }
        if (measure_enabled(*trace_t)) { write_measure(p, ctx.local, *trace_t, *s, w_ref, ctx.key); }
        *trace_t = *trace_t + 1u;
        out.reward = out.reward + (10.0 - e) / 10.0;
        out.metric = out.metric + e;
        out.inner_steps = out.inner_steps + 1u;
        out.terminated = e > cfg.term_dist;
        out.truncated = !out.terminated && (*s).step >= cfg.max_steps;
        if (out.terminated || out.truncated) { break; }
    }
    // x settling time: the end of the last control step outside the band, −1 if the episode
    // ends outside it (never settled).
    out.aux = select(f32((*s).x_unsettled) * cfg.dt, -1.0,
                     out.terminated || (*s).x_unsettled >= (*s).step);
    return out;
}

fn env_observe(p: Params, s: State) -> array<f32, MAX_OBS> {
    var o: array<f32, MAX_OBS>;
    for (var i = 0u; i < N_ROTORS; i = i + 1u) {
        o[i] = p.r[i];
    }
    if (cfg.obs_error != 0u) {
        let e = reference_at(f32(s.step) * cfg.dt) - vec3<f32>(s.px, s.py, s.pz);
        o[8] = e.x;
        o[9] = e.y;
        o[10] = e.z;
    }
    return o;
}
