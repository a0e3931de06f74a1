//! Octorotor physics against the spec's numbers (docs/envs/octorotor.md §2, §3, §8).

use paramix::app::accuracy::{self, production_positions};
use paramix::envs::octorotor::{
    Allocation, Decision, GpuConfig, OctoConfig, Octorotor, NOMINAL_GAINS, R0,
};
use paramix::{CpuRunner, EnvModel, RunnerOptions, VecEnv};

use crate::gpu_or_skip;

fn packed(cfg: OctoConfig) -> GpuConfig {
    Octorotor::new(cfg).unwrap().gpu
}

/// Steady state of one motor held at `w_ref` with resistance `mult`·R0: iterate the
/// production backward-Euler step to its fixed point (which is the ODE's equilibrium).
fn motor_steady_state(c: &GpuConfig, w_ref: f32, mult: f32) -> f32 {
    let g = c.km / (mult * c.r0);
    let mut w = w_ref;
    for _ in 0..20_000 {
        w = c.motor_step(w, w_ref, g);
    }
    w
}

fn voltage(c: &GpuConfig, w: f32, w_ref: f32) -> f32 {
    (c.k_w * (w_ref - w) + c.ke * w_ref + (c.r0 * c.d / c.km) * w_ref * w_ref).clamp(0.0, c.v_max)
}

#[test]
fn hover_speed_voltage_and_yaw_torques_match_the_spec() {
    let c = packed(OctoConfig::default());
    let w = c.hover_speed(2.0);
    assert!((w - 535.62).abs() < 0.01, "hover speed {w}");
    assert!(
        (voltage(&c, w, w) - 6.601).abs() < 0.001,
        "hover voltage {}",
        voltage(&c, w, w)
    );
    assert!(
        (motor_steady_state(&c, w, 1.0) - w).abs() < 1e-3,
        "nominal R tracks ω_ref exactly"
    );
    let each = c.d * w * w;
    assert!((each - 0.03924).abs() < 1e-5, "yaw torque per rotor {each}");
    let (thrust, tau) = c.forces(&[w; 8]);
    assert!((thrust - 2.0 * 9.81).abs() < 1e-3, "hover thrust {thrust}");
    assert!(
        tau.to_array().iter().all(|t| t.abs() < 1e-6),
        "the eight torques cancel: {tau:?}"
    );
}

#[test]
fn faulted_rotor_thrust_fractions_and_voltages_match_the_spec() {
    let c = packed(OctoConfig::default());
    let wh = c.hover_speed(2.0);
    // (multiplier, thrust fraction, voltage or None when saturated at V_max)
    let cases = [
        (3.0, 0.9968, Some(8.32)),
        (6.0, 0.9920, Some(10.88)),
        (1.7 / R0, 0.9056, None),
        (8.0, 0.8404, None),
    ];
    for (mult, fraction, volts) in cases {
        let w = motor_steady_state(&c, wh, mult);
        let f = (w / wh).powi(2);
        assert!(
            (f - fraction).abs() < 5e-4,
            "{mult}×: thrust fraction {f} vs {fraction}"
        );
        let v = voltage(&c, w, wh);
        match volts {
            Some(expect) => assert!((v - expect).abs() < 0.01, "{mult}×: {v} V vs {expect}"),
            None => assert_eq!(v, c.v_max, "{mult}×: the voltage saturates"),
        }
    }
}

/// e-folding time of one motor's speed after a small step of ω_ref, from an independent
/// fine RK4 of the continuous motor ODE.
fn motor_time_constant(c: &GpuConfig, mult: f64) -> f64 {
    let (km, ke, kw, r0, d, izzm, vmax) = (
        c.km as f64,
        c.ke as f64,
        c.k_w as f64,
        c.r0 as f64,
        c.d as f64,
        c.izzm as f64,
        c.v_max as f64,
    );
    let r = mult * r0;
    let rhs = |w: f64, wr: f64| {
        let v = (kw * (wr - w) + ke * wr + (r0 * d / km) * wr * wr).clamp(0.0, vmax);
        ((km / r) * v - d * w * w - (km * ke / r) * w) / izzm
    };
    let wr = c.hover_speed(2.0) as f64;
    // Settle at ω_ref, then step ω_ref by −1 rad/s and time the 1/e point.
    let mut w = wr;
    let h = 1e-6;
    let rk4 = |w: f64, wr: f64| {
        let k1 = rhs(w, wr);
        let k2 = rhs(w + 0.5 * h * k1, wr);
        let k3 = rhs(w + 0.5 * h * k2, wr);
        let k4 = rhs(w + h * k3, wr);
        w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    };
    for _ in 0..2_000_000 {
        w = rk4(w, wr);
    }
    let (w0, target) = (w, wr - 1.0);
    let mut w_end = w0;
    for _ in 0..2_000_000 {
        w_end = rk4(w_end, target);
    }
    let goal = w_end + (w0 - w_end) / std::f64::consts::E;
    let mut t = 0.0;
    let mut x = w0;
    while x > goal {
        x = rk4(x, target);
        t += h;
    }
    t
}

#[test]
fn motor_time_constants_match_the_spec() {
    let c = packed(OctoConfig::default());
    let nominal = motor_time_constant(&c, 1.0);
    assert!((nominal - 0.22e-3).abs() < 0.02e-3, "nominal τ {nominal}");
    let faulted = motor_time_constant(&c, 8.0);
    assert!((faulted - 0.097).abs() < 0.01, "8× τ {faulted}");
}

#[test]
fn hover_is_an_equilibrium_for_20_s() {
    let cfg = OctoConfig {
        reference: paramix::envs::octorotor::Reference::Step([0.0, 0.0, 0.0]),
        ..OctoConfig::default()
    };
    let pos = production_positions(&cfg, &[1.0; 8]).unwrap();
    assert_eq!(pos.len(), 2000);
    let drift = pos
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0.0f32, f32::max);
    assert!(drift < 1e-4, "hover drifted {drift} m");
}

struct Flight {
    ret: f32,
    /// The env's reported x settling time (−1: never).
    settle: f32,
    mean_e: f32,
    xs: Vec<f32>,
    ys: Vec<f32>,
    terminated: bool,
}

fn fly(faults: &[(usize, f32)], allocation: Allocation) -> Flight {
    let mut cfg = OctoConfig {
        decision: Decision::Every(1),
        allocation,
        ..OctoConfig::default()
    };
    for &(m, k) in faults {
        cfg = cfg.with_fault(m, k).unwrap();
    }
    let model = Octorotor::new(cfg).unwrap();
    let mut env = CpuRunner::new(
        model,
        1,
        RunnerOptions {
            serial: true,
            ..RunnerOptions::default()
        },
    )
    .unwrap();
    env.reset(0).unwrap();
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    loop {
        let b = env.step(&NOMINAL_GAINS).unwrap();
        if let Some(e) = b.ended.first() {
            return Flight {
                ret: e.episode_return,
                settle: e.aux,
                mean_e: e.metric_sum / e.inner_steps as f32,
                xs,
                ys,
                terminated: e.terminated,
            };
        }
        let s = env.states()[0];
        xs.push(s.px);
        ys.push(s.py);
    }
}

#[test]
fn reference_flights_of_spec_section_8() {
    let f = fly(&[], Allocation::Paired);
    assert!(!f.terminated);
    assert!((f.ret - 1868.3).abs() < 0.5, "no-fault return {}", f.ret);
    assert!(
        (f.mean_e - 0.659).abs() < 0.005,
        "no-fault mean error {}",
        f.mean_e
    );
    // x, y after 2 s and 5 s (index k holds the state after k + 1 control steps)
    assert!(
        (f.xs[199] - 3.18).abs() < 0.02 && (f.ys[199] - 3.19).abs() < 0.02,
        "at 2 s: {} {}",
        f.xs[199],
        f.ys[199]
    );
    assert!(
        (f.xs[499] - 4.94).abs() < 0.02 && (f.ys[499] - 4.93).abs() < 0.02,
        "at 5 s: {} {}",
        f.xs[499],
        f.ys[499]
    );

    let f = fly(&[(3, 0.7 / R0)], Allocation::Paired);
    assert!((f.ret - 1868.4).abs() < 0.5, "0.7 Ω return {}", f.ret);
    let overshoot = f.xs.iter().copied().fold(f32::MIN, f32::max) - 5.0;
    assert!(
        (0.0..0.01).contains(&overshoot),
        "0.7 Ω x overshoot {overshoot} m (spec: 4 mm)"
    );

    let f = fly(&[(5, 4.0), (6, 4.0)], Allocation::Paired);
    assert!((f.ret - 1864.5).abs() < 0.5, "dual 4×/4× return {}", f.ret);
    let over = f.xs.iter().chain(&f.ys).copied().fold(f32::MIN, f32::max) - 5.0;
    assert!(over < 0.001, "dual 4×/4× must not overshoot: {over}");
}

/// First time after which |x − 5| < 0.1 m for the rest of the recorded flight.
fn settling_time(xs: &[f32]) -> f32 {
    let last_out = xs
        .iter()
        .rposition(|x| (x - 5.0).abs() >= 0.1)
        .expect("starts outside the band");
    (last_out + 1) as f32 * 0.01
}

#[test]
fn the_reported_x_settling_time_matches_the_trajectory() {
    for faults in [vec![], vec![(3, 0.7 / R0)], vec![(5, 4.0), (6, 4.0)]] {
        let f = fly(&faults, Allocation::Paired);
        let expect = settling_time(&f.xs);
        assert!(
            (f.settle - expect).abs() < 1e-4,
            "{faults:?}: {} vs {expect}",
            f.settle
        );
    }
    // At 1.7 Ω the nominal gains leave a steady x offset of 0.144 m: never inside 0.1 m.
    let faulted = fly(&[(3, 1.7 / R0)], Allocation::Paired);
    assert!((faulted.xs.last().unwrap() - 5.144).abs() < 0.002);
    assert_eq!(faulted.settle, -1.0);
    let crashed = fly(&[(3, 1.7 / R0)], Allocation::PseudoInverse);
    assert!(
        crashed.terminated && crashed.settle == -1.0,
        "never settled: {}",
        crashed.settle
    );
}

#[test]
fn the_allocation_decides_the_faulted_flight() {
    let paired = fly(&[(3, 1.7 / R0)], Allocation::Paired);
    assert!(!paired.terminated, "the paired inverse recovers");
    let overshoot = paired.xs.iter().copied().fold(f32::MIN, f32::max) - 5.0;
    assert!(
        (overshoot - 3.9).abs() < 0.15,
        "paired 1.7 Ω overshoot {overshoot} (spec 3.9 m)"
    );
    let pinv = fly(&[(3, 1.7 / R0)], Allocation::PseudoInverse);
    assert!(
        pinv.terminated,
        "the pseudo-inverse trips the 10 m termination"
    );
    let reach = pinv.xs.iter().copied().fold(f32::MIN, f32::max) - 5.0;
    assert!(reach > 9.0, "pinv overshoot {reach}");
}

#[test]
fn a_fault_makes_tracking_worse() {
    let nominal = fly(&[], Allocation::Paired);
    let faulted = fly(&[(3, 1.9 / R0)], Allocation::Paired);
    assert!(
        faulted.mean_e > nominal.mean_e + 0.3,
        "{} vs {}",
        faulted.mean_e,
        nominal.mean_e
    );
}

#[test]
fn production_integrator_is_within_1_cm_of_the_fine_reference_on_the_1_7_ohm_flight() {
    let flight = accuracy::reference_flights()
        .into_iter()
        .find(|f| f.name == "motor 3 at 1.7 Ω")
        .unwrap();
    let fine = accuracy::fine_positions(&flight, 1e-4);
    let fine_half = accuracy::fine_positions(&flight, 5e-5);
    let ref_err = fine
        .iter()
        .zip(&fine_half)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    assert!(
        ref_err < 1e-4,
        "the fine reference itself is converged: {ref_err}"
    );
    let default_substeps = OctoConfig::default().substeps;
    let row = accuracy::deviation(&flight, default_substeps, &fine).unwrap();
    assert!(row.max_deviation_m < 0.01, "{row:?}");
}

#[test]
fn the_kernel_flies_the_accuracy_flights_as_the_twin_does() {
    let ctx = gpu_or_skip!();
    let backend = paramix::engine::Backend::Wgpu(ctx);
    // A fault flight and a waypoint flight (the second ends its reference in 14 s).
    for name in ["motor 3 at 1.7 Ω", "waypoints, motor 3 at 1.7 Ω"] {
        let flight = accuracy::reference_flights()
            .into_iter()
            .find(|f| f.name == name)
            .unwrap();
        let config = OctoConfig {
            reference: flight.reference.clone(),
            ..OctoConfig::default()
        };
        let twin = production_positions(&config, &flight.mult).unwrap();
        let kernel = accuracy::production_positions_on(&config, &flight.mult, &backend).unwrap();
        assert_eq!(
            kernel.len(),
            twin.len(),
            "{name}: one position per control step"
        );
        assert_eq!(kernel.len() as u32, config.max_steps());
        let gap = kernel
            .iter()
            .zip(&twin)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0f32, f32::max);
        // The same operations: rounding apart (≈ µm); a wrong fault or reference is metres off.
        assert!(gap < 1e-4, "{name}: kernel vs twin {gap} m");
        // The trajectory moves: not a trace of zeros or of the reset state.
        let travel = (0..3)
            .map(|k| (kernel[kernel.len() - 1][k] - kernel[0][k]).abs())
            .sum::<f32>();
        assert!(travel > 1.0, "{name}: travelled {travel} m");
    }
}

#[test]
fn halving_the_sub_step_moves_the_faulted_flight_by_less_than_1_cm() {
    let cfg = |k| OctoConfig {
        substeps: k,
        ..OctoConfig::default().with_fault(3, 1.7 / R0).unwrap()
    };
    let a = production_positions(&cfg(2), &[1.0, 1.0, 1.7 / R0, 1.0, 1.0, 1.0, 1.0, 1.0]).unwrap();
    let b = production_positions(&cfg(4), &[1.0, 1.0, 1.7 / R0, 1.0, 1.0, 1.0, 1.0, 1.0]).unwrap();
    assert_eq!(a.len(), b.len());
    let d = a
        .iter()
        .zip(&b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0f32, f32::max);
    assert!(d < 0.01, "{d} m");
}

#[test]
fn waypoints_and_lemniscate_references_are_tracked() {
    use paramix::envs::octorotor::Reference;
    let wp = Reference::Waypoints(vec![
        [0.0, 0.0, 0.0, 0.0],
        [5.0, 2.0, 1.0, 0.5],
        [20.0, 2.0, 1.0, 0.5],
    ]);
    let c = packed(OctoConfig {
        reference: wp.clone(),
        ..OctoConfig::default()
    });
    assert_eq!(c.reference_at(2.5), [1.0, 0.5, 0.25]);
    assert_eq!(c.reference_at(30.0), [2.0, 1.0, 0.5]);
    let pos = production_positions(
        &OctoConfig {
            reference: wp,
            ..OctoConfig::default()
        },
        &[1.0; 8],
    )
    .unwrap();
    let end = pos.last().unwrap();
    assert!(
        (end[0] - 2.0).abs() < 0.05 && (end[1] - 1.0).abs() < 0.05 && (end[2] - 0.5).abs() < 0.05,
        "{end:?}"
    );
    let lem = Reference::Lemniscate {
        centre: [0.0, 0.0, 1.0],
        amplitude: 2.0,
        period: 10.0,
    };
    let c = packed(OctoConfig {
        reference: lem,
        ..OctoConfig::default()
    });
    let p = c.reference_at(2.5);
    assert!(
        (p[0] - 2.0).abs() < 1e-5 && p[1].abs() < 1e-5 && (p[2] - 1.0).abs() < 1e-6,
        "{p:?}"
    );
}

#[test]
fn the_spec_describes_every_parameter_and_entry() {
    let m = Octorotor::new(OctoConfig {
        obs_error: true,
        ..OctoConfig::default()
    })
    .unwrap();
    let s = m.spec();
    assert_eq!(s.obs_dim(), 11);
    assert_eq!(s.action_dim(), 4);
    assert_eq!(s.params.len(), 9);
    assert!(s.action.iter().all(|a| a.lo == 0.1 && a.hi == 1.0));
}

/// Why the dual 4×/8× flight's accuracy row reads 4–5 cm: the flight itself is
/// ill-conditioned. In the f64 reference alone, a 0.1 % change of motor 6's resistance moves
/// it by over 2 cm, while the same change moves the 4×/4× flight by under 0.1 mm; so a
/// centimetre-level deviation there measures the flight's sensitivity, not a modelling error.
#[test]
fn the_dual_4x_8x_flight_is_ill_conditioned() {
    let flights = accuracy::reference_flights();
    let moved = |name: &str| {
        let f = flights.iter().find(|f| f.name == name).unwrap();
        let base = accuracy::fine_positions(f, 1e-4);
        let mut g = f.clone();
        g.mult[5] *= 1.001;
        let p = accuracy::fine_positions(&g, 1e-4);
        assert_eq!(base.len(), p.len(), "{name}: both complete");
        base.iter()
            .zip(&p)
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max)
    };
    let (dual, even) = (moved("motors 5/6 at 4×/8×"), moved("motors 5/6 at 4×/4×"));
    assert!(dual > 0.02, "4×/8× moved {dual} m");
    assert!(even < 1e-4, "4×/4× moved {even} m");
}
