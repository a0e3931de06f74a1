// sysid/octorotor/filter.wgsl — the octorotor filters' motor model and the UKF's row: functions only,
// no bindings, shared by the separate identification kernels (sysid/octorotor/kernels.wgsl) and the UKF
// fused into the runner's K-step loop (sysid/octorotor/ukf_fused.wgsl). Each lane of a vec4 is one rotor's
// filter on (ω, θ = ln(R/R0)). Twins: FILTER_TWINS in src/sysid/octorotor/kernels.rs.
// Needs engine/common.wgsl, the env's `cfg`, envs/octorotor/motor.wgsl and the
// constants N_SUB, SAT_BAND, THETA_MIN, THETA_MAX and the filter's coefficients (UKF_C,
// UKF_WM0, UKF_WC0, UKF_WI, R_W, R_I, Q_W2, Q_T2, GATE2, JUMP_VAR, P0_T, W0, P0_W2,
// USE_CURRENT; src/sysid/octorotor/kernels.rs), written in front as WGSL `const`s.

fn finite4(x: vec4<f32>) -> vec4<bool> {
    // Not NaN and not ±∞ (the largest f32 is 3.4e38).
    return (x == x) & (abs(x) <= vec4<f32>(3.4e38));
}

fn clamp_theta(t: vec4<f32>) -> vec4<f32> {
    return clamp(t, vec4<f32>(THETA_MIN), vec4<f32>(THETA_MAX));
}

// ω at the end of a control period that began at `w`, under the measured voltage `v`, for
// θ = ln(R/R0).
fn predict_w(w: vec4<f32>, th: vec4<f32>, v_in: vec4<f32>) -> vec4<f32> {
    return predict_w_e(w, exp(th), v_in);
}

// The same for R/R0 = e_th given (the particle filter brings its own exp).
fn predict_w_e(w: vec4<f32>, e_th: vec4<f32>, v_in: vec4<f32>) -> vec4<f32> {
    let v = clamp(v_in, vec4<f32>(0.0), vec4<f32>(cfg.v_max));
    let g = cfg.km / (cfg.r0 * e_th);
    // Saturated lanes take the env's N_SUB backward-Euler steps with the voltage held;
    // the others end at the equilibrium root(g·ke, g·v). One chain serves both: with the
    // inertia term a zeroed the step is that root whatever the start (0·ω adds exactly 0),
    // so every lane gets its own path's bits without a branch (a software adapter runs an
    // `if` body under a lane mask even where no lane takes it).
    let sat = (v >= vec4<f32>(cfg.v_max - SAT_BAND)) | (v <= vec4<f32>(SAT_BAND));
    let a = select(vec4<f32>(0.0), vec4<f32>(cfg.izzm / cfg.h_motor), sat);
    let bq = a + g * cfg.ke;
    let gv = g * v;
    var out = max(w, vec4<f32>(0.0));
    for (var j = 0u; j < N_SUB; j++) {
        out = motor_root(bq, a * out + gv);
    }
    return out;
}

fn current_of(w: vec4<f32>, th: vec4<f32>, v_in: vec4<f32>) -> vec4<f32> {
    return (clamp(v_in, vec4<f32>(0.0), vec4<f32>(cfg.v_max)) - cfg.ke * w) / (cfg.r0 * exp(th));
}

// ---------------------------------------------------------------------------------------
// UKF

// Four rotors' UKF: means (m_ω, m_θ) and covariance (P_ωω, P_ωθ, P_θθ), one rotor a lane.
struct UkfLanes {
    mw: vec4<f32>,
    mt: vec4<f32>,
    pww: vec4<f32>,
    pwt: vec4<f32>,
    ptt: vec4<f32>,
}

fn ukf_prior() -> UkfLanes {
    return UkfLanes(vec4<f32>(W0), vec4<f32>(0.0), vec4<f32>(P0_W2), vec4<f32>(0.0), vec4<f32>(P0_T * P0_T));
}

// The estimate of R/R0 per lane, e^m_θ, and its std by the delta method.
fn ukf_mean(st: UkfLanes) -> vec4<f32> {
    return exp(st.mt);
}

fn ukf_std(st: UkfLanes) -> vec4<f32> {
    return exp(st.mt) * sqrt(max(st.ptt, vec4<f32>(0.0)));
}

fn ukf_row(st: UkfLanes, z_w: vec4<f32>, v: vec4<f32>, z_i: vec4<f32>) -> UkfLanes {
    let ok = finite4(z_w) & finite4(v) & finite4(z_i);
    let mw = st.mw;
    let mt = st.mt;
    // The prediction's five sigma points written out (no array indexed in a loop: a
    // software adapter keeps such arrays in memory, per lane): as in `sigma_points` of
    // src/sysid/octorotor/ukf.rs, (m_ω, m_θ), (m_ω ± c·L11, m_θ ± c·L21), (m_ω, m_θ ± c·L22).
    let l11 = sqrt(max(st.pww, vec4<f32>(1e-12)));
    let l21 = st.pwt / l11;
    let l22 = sqrt(max(st.ptt - l21 * l21, vec4<f32>(1e-12)));
    let t1 = mt + UKF_C * l21;
    let t2 = mt + UKF_C * l22;
    let t3 = mt - UKF_C * l21;
    let t4 = mt - UKF_C * l22;
    let wf0 = predict_w(mw, clamp_theta(mt), v);
    let wf1 = predict_w(mw + UKF_C * l11, clamp_theta(t1), v);
    let wf2 = predict_w(mw, clamp_theta(t2), v);
    let wf3 = predict_w(mw - UKF_C * l11, clamp_theta(t3), v);
    let wf4 = predict_w(mw, clamp_theta(t4), v);
    let mean_w = UKF_WM0 * wf0 + UKF_WI * (wf1 + wf2 + wf3 + wf4);
    var qww = UKF_WC0 * (wf0 - mean_w) * (wf0 - mean_w);
    var qwt = vec4<f32>(0.0);
    let d1 = wf1 - mean_w;
    qww += UKF_WI * d1 * d1;
    qwt += UKF_WI * d1 * (t1 - mt);
    let d2 = wf2 - mean_w;
    qww += UKF_WI * d2 * d2;
    qwt += UKF_WI * d2 * (t2 - mt);
    let d3 = wf3 - mean_w;
    qww += UKF_WI * d3 * d3;
    qwt += UKF_WI * d3 * (t3 - mt);
    let d4 = wf4 - mean_w;
    qww += UKF_WI * d4 * d4;
    qwt += UKF_WI * d4 * (t4 - mt);
    let pww = qww + Q_W2;
    let pwt = qwt;
    let ptt = st.ptt + Q_T2;
    // The update's sigma points, redrawn around (m̄_ω, m_θ), written out as above; the
    // current's terms only with a current sensor (USE_CURRENT is a constant).
    let use_i = USE_CURRENT;
    var zhat_i = vec4<f32>(0.0);
    var s_wi = vec4<f32>(0.0);
    var s_ii = vec4<f32>(0.0);
    var c_ti = vec4<f32>(0.0);
    if (use_i) {
        let u11 = sqrt(max(pww, vec4<f32>(1e-12)));
        let u21 = pwt / u11;
        let u22 = sqrt(max(ptt - u21 * u21, vec4<f32>(1e-12)));
        let w1 = mean_w + UKF_C * u11;
        let w3 = mean_w - UKF_C * u11;
        let r1 = mt + UKF_C * u21;
        let r2 = mt + UKF_C * u22;
        let r3 = mt - UKF_C * u21;
        let r4 = mt - UKF_C * u22;
        let z0 = current_of(mean_w, clamp_theta(mt), v);
        let z1 = current_of(w1, clamp_theta(r1), v);
        let z2 = current_of(mean_w, clamp_theta(r2), v);
        let z3 = current_of(w3, clamp_theta(r3), v);
        let z4 = current_of(mean_w, clamp_theta(r4), v);
        zhat_i = UKF_WM0 * z0 + UKF_WI * (z1 + z2 + z3 + z4);
        let e0 = z0 - zhat_i;
        s_wi += UKF_WC0 * (mean_w - mean_w) * e0;
        s_ii += UKF_WC0 * e0 * e0;
        c_ti += UKF_WC0 * (mt - mt) * e0;
        let e1 = z1 - zhat_i;
        s_wi += UKF_WI * (w1 - mean_w) * e1;
        s_ii += UKF_WI * e1 * e1;
        c_ti += UKF_WI * (r1 - mt) * e1;
        let e2 = z2 - zhat_i;
        s_wi += UKF_WI * (mean_w - mean_w) * e2;
        s_ii += UKF_WI * e2 * e2;
        c_ti += UKF_WI * (r2 - mt) * e2;
        let e3 = z3 - zhat_i;
        s_wi += UKF_WI * (w3 - mean_w) * e3;
        s_ii += UKF_WI * e3 * e3;
        c_ti += UKF_WI * (r3 - mt) * e3;
        let e4 = z4 - zhat_i;
        s_wi += UKF_WI * (mean_w - mean_w) * e4;
        s_ii += UKF_WI * e4 * e4;
        c_ti += UKF_WI * (r4 - mt) * e4;
    }
    let a = pww + R_W;
    let nu_w = z_w - mean_w;
    // K = Pxz·Pzz⁻¹ and P − K·Pxzᵀ; the gain's ω and θ steps. Without a current sensor
    // Pzz is the scalar a and the current's terms are zeros: the general form reduced by
    // hand gives the same bits (the compiler may not drop 0·x, which is NaN for x = ∞).
    var k_ww: vec4<f32>;
    var k_tw: vec4<f32>;
    var new_mw: vec4<f32>;
    var dt: vec4<f32>;
    var new_ww0: vec4<f32>;
    var new_wt: vec4<f32>;
    var new_tt: vec4<f32>;
    if (USE_CURRENT) {
        let b = s_wi;
        let d = s_ii + R_I;
        let det = a * d - b * b;
        let ia = d / det;
        let ib = -b / det;
        let id = a / det;
        let nu_i = z_i - zhat_i;
        k_ww = pww * ia + s_wi * ib;
        let k_wi = pww * ib + s_wi * id;
        k_tw = pwt * ia + c_ti * ib;
        let k_ti = pwt * ib + c_ti * id;
        new_mw = mean_w + k_ww * nu_w + k_wi * nu_i;
        dt = k_tw * nu_w + k_ti * nu_i;
        new_ww0 = pww - (k_ww * pww + k_wi * s_wi);
        new_wt = pwt - (k_ww * pwt + k_wi * c_ti);
        new_tt = ptt - (k_tw * pwt + k_ti * c_ti);
    } else {
        let ia = 1.0 / a;
        k_ww = pww * ia;
        k_tw = pwt * ia;
        new_mw = mean_w + k_ww * nu_w;
        dt = k_tw * nu_w;
        new_ww0 = pww - k_ww * pww;
        new_wt = pwt - k_ww * pwt;
        new_tt = ptt - k_tw * pwt;
    }
    let nis = nu_w * nu_w / a;
    new_tt += select(vec4<f32>(0.0), vec4<f32>(JUMP_VAR), nis > vec4<f32>(GATE2));
    let reach = UKF_C * sqrt(ptt);
    let new_ww = max(new_ww0, vec4<f32>(1e-6));
    new_tt = max(new_tt, vec4<f32>(1e-12));
    let lim = 0.999 * sqrt(new_ww * new_tt);
    var out: UkfLanes;
    out.mw = select(mw, new_mw, ok);
    out.mt = select(mt, clamp_theta(mt + clamp(dt, -reach, reach)), ok);
    out.pww = select(st.pww, new_ww, ok);
    out.pwt = select(st.pwt, clamp(new_wt, -lim, lim), ok);
    out.ptt = select(st.ptt, new_tt, ok);
    return out;
}

