//! The pendulum env against Gymnasium's Pendulum-v1 formulas computed by hand (f64), the
//! WGSL runner against the CPU twin, desynchronised starts and runner snapshots.

use paramix::engine::spec::{Slot, Snapshot};
use paramix::envs::pendulum::{angle_normalize, Params, Pendulum, State};
use paramix::{CpuRunner, EnvModel, GpuRunner, RunnerOptions, VecEnv};

/// Pendulum-v1's step in f64: (new θ, new θ̇, reward) for g = 10, m = l = 1, dt = 0.05.
fn gym_step(th: f64, thdot: f64, u: f64) -> (f64, f64, f64) {
    let u = u.clamp(-2.0, 2.0);
    let pi = std::f64::consts::PI;
    let an = (th + pi).rem_euclid(2.0 * pi) - pi;
    let cost = an * an + 0.1 * thdot * thdot + 0.001 * u * u;
    let newthdot = (thdot + (3.0 * 10.0 / 2.0 * th.sin() + 3.0 * u) * 0.05).clamp(-8.0, 8.0);
    (th + newthdot * 0.05, newthdot, -cost)
}

/// A CPU batch whose envs start at the given (θ, θ̇, step).
fn batch_at(starts: &[(f32, f32, u32)]) -> CpuRunner<Pendulum> {
    let model = Pendulum::default();
    let mut r = CpuRunner::new(model.clone(), starts.len(), RunnerOptions::default()).unwrap();
    r.reset(7).unwrap();
    let params = r.params();
    let xi = r.xi().unwrap();
    let snap = Snapshot::<State, Params> {
        env: "pendulum",
        xi,
        xi_dim: 3,
        seed: 7,
        nan_actions: 0,
        states: starts
            .iter()
            .map(|&(th, thdot, step)| State {
                th,
                thdot,
                step,
                _pad: 0,
            })
            .collect(),
        params,
        slots: vec![
            Slot {
                ep_len: 0,
                ..Slot::default()
            };
            starts.len()
        ],
    };
    r.restore(&snap.to_bytes()).unwrap();
    r
}

#[test]
fn one_step_matches_hand_computed_values() {
    // θ = 1, θ̇ = 0.5, u = 1: cost = 1 + 0.025 + 0.001 = 1.026;
    // θ̇' = 0.5 + (15·sin 1 + 3)·0.05 = 1.2811033, θ' = 1 + 0.05·θ̇' = 1.0640552.
    let mut r = batch_at(&[(1.0, 0.5, 0)]);
    let b = r.step(&[1.0]).unwrap();
    assert!((b.reward[0] + 1.026).abs() < 1e-6, "{}", b.reward[0]);
    let s = r.states()[0];
    assert!(
        (s.thdot - 1.281_103_3).abs() < 1e-5 && (s.th - 1.064_055_2).abs() < 1e-6,
        "{s:?}"
    );
    assert!(
        (b.obs[0] - 1.064_055_2f32.cos()).abs() < 1e-6
            && (b.obs[1] - 1.064_055_2f32.sin()).abs() < 1e-6
    );
    assert!((b.obs[2] - 1.281_103_3).abs() < 1e-5);
    assert!(!b.terminated[0] && !b.truncated[0]);
}

#[test]
fn clips_torque_and_speed_and_wraps_the_angle_in_the_cost() {
    // u = 5 is clipped to 2; θ̇ = 7.9 with a large push exceeds 8 and is clipped; θ = 4 rad
    // is charged as 4 − 2π in the cost.
    let starts = [
        (0.3f32, -0.2f32, 0u32),
        (1.5, 7.9, 0),
        (4.0, 0.0, 0),
        (-3.0, -7.5, 0),
    ];
    let actions = [5.0f32, 2.0, 0.0, -9.0];
    let mut r = batch_at(&starts);
    let b = r.step(&actions).unwrap();
    let states = r.states();
    for (i, (&(th, thdot, _), &u)) in starts.iter().zip(&actions).enumerate() {
        let (nth, nthdot, rew) = gym_step(th as f64, thdot as f64, u as f64);
        assert!(
            (states[i].th as f64 - nth).abs() < 1e-5,
            "env {i}: θ {} vs {nth}",
            states[i].th
        );
        assert!(
            (states[i].thdot as f64 - nthdot).abs() < 1e-5,
            "env {i}: θ̇ {} vs {nthdot}",
            states[i].thdot
        );
        assert!(
            (b.reward[i] as f64 - rew).abs() < 1e-4,
            "env {i}: r {} vs {rew}",
            b.reward[i]
        );
    }
    assert_eq!(states[1].thdot, 8.0, "speed clip");
    assert!((angle_normalize(4.0) - (4.0 - 2.0 * std::f32::consts::PI)).abs() < 1e-6);
}

#[test]
fn many_steps_track_the_hand_formula_and_truncate_at_200() {
    let mut r = batch_at(&[(2.5, -0.7, 0)]);
    let (mut th, mut thdot) = (2.5f64, -0.7f64);
    for t in 0..200 {
        let u = (t as f64 * 0.37).sin() * 2.5;
        let b = r.step(&[u as f32]).unwrap();
        let (nth, nthdot, rew) = gym_step(th, thdot, u);
        assert!(
            (b.reward[0] as f64 - rew).abs() < 2e-3 * rew.abs().max(1.0),
            "step {t}: {} vs {rew}",
            b.reward[0]
        );
        (th, thdot) = (nth, nthdot);
        if t < 199 {
            assert!(!b.truncated[0], "step {t}");
            let s = r.states()[0];
            assert!(
                (s.thdot as f64 - thdot).abs() < 2e-3 && (s.th as f64 - th).abs() < 2e-3,
                "step {t}: {s:?} vs ({th}, {thdot})"
            );
        } else {
            assert!(
                b.truncated[0] && !b.terminated[0],
                "truncated after 200 steps, never terminated"
            );
            assert_eq!(b.ended.len(), 1);
            assert_eq!(b.ended[0].length, 200);
            // Same-step autoreset: final_obs is the last state, obs the new episode's first.
            assert!((b.final_obs[2] as f64 - thdot).abs() < 2e-3);
            let s = r.states()[0];
            assert_eq!(s.step, 0);
            assert!(
                (-std::f32::consts::PI..std::f32::consts::PI).contains(&s.th)
                    && (-1.0..1.0).contains(&s.thdot)
            );
        }
    }
}

#[test]
fn reset_draws_gymnasium_start_states_and_desync_spreads_step_counters() {
    let n = 2000;
    let mut r = CpuRunner::new(Pendulum::default(), n, RunnerOptions::default()).unwrap();
    r.reset(3).unwrap();
    let s = r.states();
    assert!(s.iter().all(
        |s| (-std::f32::consts::PI..std::f32::consts::PI).contains(&s.th)
            && (-1.0..1.0).contains(&s.thdot)
            && s.step == 0
    ));
    let mean_th = s.iter().map(|s| s.th as f64).sum::<f64>() / n as f64;
    let max_th = s.iter().map(|s| s.th).fold(f32::MIN, f32::max);
    assert!(
        mean_th.abs() < 0.15 && max_th > 3.0,
        "θ ~ U(−π, π): mean {mean_th}, max {max_th}"
    );
    let mut d = CpuRunner::new(
        Pendulum::default(),
        n,
        RunnerOptions {
            desync: true,
            ..Default::default()
        },
    )
    .unwrap();
    d.reset(3).unwrap();
    let steps: Vec<u32> = d.states().iter().map(|s| s.step).collect();
    assert!(steps.iter().all(|&k| k < 200));
    let distinct = steps
        .iter()
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert!(
        distinct > 150,
        "desync spreads the step counters: {distinct} distinct"
    );
}

fn actions_at(n: usize, t: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7 + t) as f32 * 0.1).sin() * 2.2)
        .collect()
}

/// Step for step from the same state (the GPU batch is set to the CPU's before every step,
/// through the shared snapshot layout): rewards and observations agree to 1e-5 relative,
/// flags and autoresets exactly, over 300 steps in which every env resets at least once.
#[test]
fn the_wgsl_runner_matches_the_cpu_twin_step_for_step_over_autoresets() {
    let ctx = crate::gpu_or_skip!();
    let n = 256;
    let opts = RunnerOptions {
        desync: true,
        ..Default::default()
    };
    let mut gpu = GpuRunner::new(ctx, Pendulum::default(), n, opts.clone()).unwrap();
    let mut cpu = CpuRunner::new(Pendulum::default(), n, opts).unwrap();
    let (og, oc) = (gpu.reset(11).unwrap(), cpu.reset(11).unwrap());
    assert!(
        og.iter().zip(&oc).all(|(a, b)| (a - b).abs() < 1e-5),
        "desynchronised resets agree"
    );
    assert_eq!(
        gpu.snapshot().unwrap().len(),
        cpu.snapshot().unwrap().len(),
        "both runners snapshot in one layout"
    );
    let mut ends = 0;
    for t in 0..300 {
        gpu.restore(&cpu.snapshot().unwrap()).unwrap();
        let a = actions_at(n, t);
        let (bg, bc) = (gpu.step(&a).unwrap(), cpu.step(&a).unwrap());
        assert_eq!(
            (&bg.terminated, &bg.truncated),
            (&bc.terminated, &bc.truncated),
            "step {t}"
        );
        assert_eq!(bg.ended.len(), bc.ended.len(), "step {t}");
        let close = |x: f32, y: f32| (x - y).abs() <= 1e-5 * y.abs().max(1.0);
        for i in 0..n {
            assert!(
                close(bg.reward[i], bc.reward[i]),
                "step {t} env {i}: reward {} vs {}",
                bg.reward[i],
                bc.reward[i]
            );
        }
        for (k, (x, y)) in bg.obs.iter().zip(&bc.obs).enumerate() {
            assert!(close(*x, *y), "step {t} obs[{k}]: {x} vs {y}");
        }
        ends += bc.ended.len();
    }
    assert!(ends >= n, "every env autoreset at least once ({ends} ends)");
}

/// Free-running, the two drift apart only at float round-off (the pendulum is chaotic, so
/// the horizon is kept short): within 1e-3 over 40 steps.
#[test]
fn the_wgsl_runner_tracks_the_cpu_twin_free_running() {
    let ctx = crate::gpu_or_skip!();
    let n = 128;
    let mut gpu = GpuRunner::new(ctx, Pendulum::default(), n, RunnerOptions::default()).unwrap();
    let mut cpu = CpuRunner::new(Pendulum::default(), n, RunnerOptions::default()).unwrap();
    gpu.reset(4).unwrap();
    cpu.reset(4).unwrap();
    for t in 0..40 {
        let a = actions_at(n, t);
        let (bg, bc) = (gpu.step(&a).unwrap(), cpu.step(&a).unwrap());
        let worst = bg
            .obs
            .iter()
            .zip(&bc.obs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-3, "step {t}: obs differ by {worst}");
    }
}

#[test]
fn a_snapshot_restores_the_batch_exactly_and_a_foreign_one_is_refused() {
    let model = Pendulum::default();
    let mut a = CpuRunner::new(
        model.clone(),
        8,
        RunnerOptions {
            desync: true,
            ..Default::default()
        },
    )
    .unwrap();
    a.reset(5).unwrap();
    let actions = vec![0.3f32; 8];
    for _ in 0..50 {
        a.step(&actions).unwrap();
    }
    let snap = a.snapshot().unwrap();
    let mut b = CpuRunner::new(model.clone(), 8, RunnerOptions::default()).unwrap();
    b.reset(99).unwrap();
    b.restore(&snap).unwrap();
    for _ in 0..200 {
        assert_eq!(a.step(&actions).unwrap(), b.step(&actions).unwrap());
    }
    let mut c = CpuRunner::new(model, 9, RunnerOptions::default()).unwrap();
    let e = c.restore(&snap).unwrap_err().to_string();
    assert!(e.contains("snapshot"), "{e}");
    assert!(c.restore(&snap[..snap.len() - 3]).is_err());
    let _ = model_spec_is_declared(&Pendulum::default());
}

fn model_spec_is_declared(m: &Pendulum) -> usize {
    let s = m.spec();
    assert_eq!(
        (s.obs_dim(), s.action_dim(), s.action[0].lo, s.action[0].hi),
        (3, 1, -2.0, 2.0)
    );
    s.params.len()
}
