//! Engine v2: system parameters ξ as data (read, set mid-episode, tables, grids, global
//! offsets, run-time distribution changes), recorded measurements with sensor noise, the RNG
//! stream layout, serialisable env configs, snapshots that know their env, and the WGSL
//! constant structs generated from one field list.

use paramix::engine::rng::RngKey;
use paramix::envs::assist::{Assist, AssistConfig, Impairment, Mode};
use paramix::envs::dummy::{Dummy, DummyConfig};
use paramix::envs::octorotor::{self, Decision, OctoConfig, Octorotor, NOMINAL_GAINS};
use paramix::envs::pendulum::{self, Pendulum, PendulumConfig};
use paramix::gpu::shader;
use paramix::{
    Axis, Backend, CpuRunner, Dist, EnvConfig, EnvModel, Error, GpuRunner, Grid, ParamSet,
    RunnerOptions, Table, VecEnv,
};

use crate::gpu_or_skip;

fn dummy_with(set: impl FnOnce(&mut ParamSet)) -> Dummy {
    let mut config = DummyConfig::default();
    set(&mut config.params);
    Dummy::new(config).unwrap()
}

/// Both runners of `model`, GPU first (`max_chunk_envs` forces several chunks on the GPU).
fn both<E: EnvModel>(
    model: E,
    n: usize,
    opts: RunnerOptions,
    max_chunk: Option<usize>,
) -> Vec<Box<dyn VecEnv>> {
    let mut v: Vec<Box<dyn VecEnv>> = Vec::new();
    if let Some(ctx) = crate::gpu_part!() {
        let o = RunnerOptions {
            max_chunk_envs: max_chunk,
            ..opts.clone()
        };
        v.push(Box::new(GpuRunner::new(ctx, model.clone(), n, o).unwrap()));
    }
    v.push(Box::new(CpuRunner::new(model, n, opts).unwrap()));
    v
}

#[test]
fn table_and_grid_rows_land_on_their_global_envs_on_both_runners_and_across_chunks() {
    let table = Table {
        columns: vec!["length".into(), "gain".into()],
        rows: vec![vec![3.0, -1.0], vec![5.0, 2.0], vec![7.0, 0.5]],
    };
    let grid = Grid {
        axes: vec![
            Axis {
                param: "gain".into(),
                values: vec![1.0, 2.0, 3.0],
            },
            Axis {
                param: "length".into(),
                values: vec![10.0, 20.0, 30.0, 40.0],
            },
        ],
    };
    let (n, offset) = (50, 7);
    let opts = RunnerOptions {
        env_offset: offset,
        ..RunnerOptions::default()
    };
    let tabled = dummy_with(|p| {
        p.set_table(table.clone()).unwrap();
    });
    let gridded = dummy_with(|p| {
        p.set_grid(grid.clone()).unwrap();
    });
    for mut env in both(tabled, n, opts.clone(), Some(16)) {
        env.reset(3).unwrap();
        let xi = env.xi().unwrap();
        for i in 0..n {
            let row = &table.rows[(offset + i) % 3];
            assert_eq!(
                [xi[2 * i], xi[2 * i + 1]],
                [row[1], row[0]],
                "{} env {i}",
                env.backend_name()
            );
        }
    }
    for mut env in both(gridded, n, opts.clone(), Some(16)) {
        env.reset(3).unwrap();
        let xi = env.xi().unwrap();
        for i in 0..n {
            // Point g of the 3 × 4 grid: gain index g / 4, length index g mod 4.
            let g = (offset + i) % 12;
            let want = [1.0 + (g / 4) as f32, 10.0 * (1 + g % 4) as f32];
            assert_eq!(
                [xi[2 * i], xi[2 * i + 1]],
                want,
                "{} env {i}",
                env.backend_name()
            );
        }
        // The envs really run under their rows: the episode lengths follow the grid.
        let a = vec![0.0; n];
        let mut lengths = vec![0u32; n];
        for _ in 0..41 {
            for e in env.step(&a).unwrap().ended {
                lengths[e.env] = lengths[e.env].max(e.length);
            }
        }
        for (i, l) in lengths.iter().enumerate() {
            assert_eq!(*l as f32, xi[2 * i + 1], "env {i}");
        }
    }
    // The grid covers the plane, not the diagonal: all 12 distinct pairs appear.
    let t = grid.to_table().unwrap();
    let mut pairs: Vec<(u32, u32)> = t.rows.iter().map(|r| (r[0] as u32, r[1] as u32)).collect();
    pairs.dedup();
    assert_eq!(pairs.len(), 12);
}

#[test]
fn bad_tables_and_grids_name_what_is_wrong() {
    let mut p = DummyConfig::default().params;
    let e = p
        .set_table(Table {
            columns: vec!["gain".into(), "mass".into()],
            rows: vec![vec![1.0, 1.0]],
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("mass") && e.contains("gain"), "{e}");
    let e = p
        .set_table(Table {
            columns: vec!["length".into()],
            rows: vec![vec![5.0], vec![0.0]],
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("length") && e.contains("row 1"), "{e}");
    let e = p
        .set_table(Table {
            columns: vec!["gain".into()],
            rows: vec![vec![1.0, 2.0]],
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 values for 1 columns"), "{e}");
    let e = p
        .set_grid(Grid {
            axes: vec![Axis {
                param: "gain".into(),
                values: vec![],
            }],
        })
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("gain") && e.contains("at least one value"),
        "{e}"
    );
    p.set_grid(Grid {
        axes: vec![Axis {
            param: "gain".into(),
            values: vec![1.0, 2.0],
        }],
    })
    .unwrap();
    let e = p
        .set("gain", Dist::Fixed { value: 3.0 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("gain") && e.contains("table"), "{e}");
}

#[test]
fn offset_batches_are_bit_identical_to_slices_of_one_big_batch() {
    let mut cfg = PendulumConfig::default();
    cfg.params
        .set("g", Dist::Uniform { lo: 5.0, hi: 15.0 })
        .unwrap()
        .set("length", Dist::LogUniform { lo: 0.5, hi: 2.0 })
        .unwrap();
    cfg.max_steps = 37;
    let model = Pendulum::new(cfg).unwrap();
    let (n, first, m) = (96, 40, 33);
    let desync = RunnerOptions {
        desync: true,
        ..RunnerOptions::default()
    };
    let shard = RunnerOptions {
        env_offset: first,
        ..desync.clone()
    };
    let bigs = both(model.clone(), n, desync, Some(32));
    let smalls = both(model, m, shard, Some(16));
    for (mut big, mut small) in bigs.into_iter().zip(smalls) {
        let (ob, os) = (big.reset(9).unwrap(), small.reset(9).unwrap());
        assert_eq!(
            &ob[first * 3..(first + m) * 3],
            &os[..],
            "{}",
            big.backend_name()
        );
        let (xb, xs) = (big.xi().unwrap(), small.xi().unwrap());
        assert_eq!(&xb[first * 3..(first + m) * 3], &xs[..]);
        for t in 0..80 {
            let ab: Vec<f32> = (0..n).map(|i| ((i * 7 + t) % 5) as f32 - 2.0).collect();
            let bb = big.step(&ab).unwrap();
            let bs = small.step(&ab[first..first + m]).unwrap();
            assert_eq!(&bb.obs[first * 3..(first + m) * 3], &bs.obs[..], "step {t}");
            assert_eq!(&bb.reward[first..first + m], &bs.reward[..], "step {t}");
        }
    }
}

#[test]
fn set_xi_mid_flight_is_a_fault_from_that_step_on() {
    // Four agent steps of 5 s each (the episode lasts 25 s, so no reset); motor 3 of env 1
    // fails (7.17 R0) after the first.
    let cfg = OctoConfig {
        decision: Decision::Every(500),
        episode_seconds: 25.0,
        ..OctoConfig::default()
    };
    let model = Octorotor::new(cfg).unwrap();
    let n = 3;
    let a = NOMINAL_GAINS.repeat(n);
    // Built another way: the CPU model stepped by hand, its Params rebuilt at t = 5 s.
    let key = RngKey::new(11, 1, 0);
    let mut xi = [0.0; paramix::randomize::MAX_PARAMS];
    let defaults: Vec<f32> = model.spec().params.iter().map(|p| p.default).collect();
    xi[..defaults.len()].copy_from_slice(&defaults);
    let mut p = model.make_params(&xi, &key);
    let mut s = model.reset(&p, &key, false);
    let mut gains = [0.0; paramix::engine::spec::MAX_ACTION];
    gains[..4].copy_from_slice(&NOMINAL_GAINS);
    for step in 0..2000 {
        if step == 500 {
            xi[2] = 7.17;
            p = model.make_params(&xi, &key);
        }
        model.gpu.control_step(&p, &mut s, &gains);
    }
    let mut row = defaults.clone();
    row[2] = 7.17;
    let fly = |env: &mut dyn VecEnv| {
        env.reset(11).unwrap();
        env.step(&a).unwrap();
        env.set_xi(&[1], &row).unwrap();
        let xi_now = env.xi().unwrap();
        assert_eq!(xi_now[defaults.len() + 2], 7.17);
        assert_eq!(xi_now[2], 1.0, "env 0 untouched");
        for _ in 0..3 {
            env.step(&a).unwrap();
        }
    };
    let check = |states: Vec<octorotor::State>, tol: f32, what: &str| {
        let (got, healthy) = (states[1], states[0]);
        for (g, w) in got.position().iter().zip(s.position()) {
            assert!(
                (g - w).abs() <= tol,
                "{what}: {:?} vs {:?}",
                got.position(),
                s.position()
            );
        }
        // The fault changed the flight: it is not the healthy one.
        let d = (got.px - healthy.px).abs() + (got.py - healthy.py).abs();
        assert!(d > 0.05, "{what}: the fault had no effect ({d} m)");
    };
    let mut cpu = CpuRunner::new(model.clone(), n, RunnerOptions::default()).unwrap();
    fly(&mut cpu);
    check(cpu.states(), 0.0, "cpu");
    if let Some(ctx) = crate::gpu_part!() {
        let mut gpu = GpuRunner::new(ctx, model, n, RunnerOptions::default()).unwrap();
        fly(&mut gpu);
        check(gpu.states().unwrap(), 2e-3, "gpu");
    }
}

#[test]
fn set_param_set_switches_distributions_without_rebuilding() {
    let n = 40;
    for mut env in both(Dummy::default(), n, RunnerOptions::default(), Some(16)) {
        env.reset(1).unwrap();
        assert!(env.xi().unwrap().chunks(2).all(|r| r == [1.0, 10.0]));
        let mut set = env.param_set().clone();
        set.set("gain", Dist::Fixed { value: 5.0 }).unwrap();
        // A table larger than the one the batch was built with (the buffer grows).
        set.set_table(Table {
            columns: vec!["length".into()],
            rows: (0..1000).map(|i| vec![2.0 + (i % 3) as f32]).collect(),
        })
        .unwrap();
        env.set_param_set(set.clone()).unwrap();
        assert_eq!(env.param_set(), &set);
        // Nothing changes before an env's next reset.
        let a = vec![0.0; n];
        env.step(&a).unwrap();
        assert!(env.xi().unwrap().chunks(2).all(|r| r == [1.0, 10.0]));
        for _ in 0..10 {
            env.step(&a).unwrap();
        }
        let xi = env.xi().unwrap();
        for i in 0..n {
            assert_eq!(
                [xi[2 * i], xi[2 * i + 1]],
                [5.0, 2.0 + (i % 3) as f32],
                "env {i}"
            );
        }
        let e = env
            .set_param_set(PendulumConfig::default().params)
            .unwrap_err()
            .to_string();
        assert!(e.contains("dummy") && e.contains("g, mass, length"), "{e}");
    }
}

#[test]
fn set_xi_refuses_bad_rows() {
    for mut env in both(Dummy::default(), 4, RunnerOptions::default(), None) {
        env.reset(0).unwrap();
        let e = env.set_xi(&[9], &[1.0, 2.0]).unwrap_err().to_string();
        assert!(e.contains("env 9") && e.contains("N = 4"), "{e}");
        let e = env.set_xi(&[1], &[1.0]).unwrap_err();
        assert!(matches!(e, Error::Shape { .. }), "{e}");
        let e = env.set_xi(&[1], &[f32::NAN, 2.0]).unwrap_err().to_string();
        assert!(e.contains("gain") && e.contains("NaN"), "{e}");
        let e = env.set_xi(&[1], &[1.0, 0.0]).unwrap_err().to_string();
        assert!(e.contains("length") && e.contains("valid range"), "{e}");
        // Held parameters survive resets, so a set_xi then lasts the env's lifetime.
        env.set_xi(&[2], &[3.0, 4.0]).unwrap();
        assert_eq!(&env.xi().unwrap()[4..6], &[3.0, 4.0]);
    }
    let mut held = DummyConfig::default();
    held.params.resample_on_reset = false;
    for mut env in both(Dummy::new(held).unwrap(), 4, RunnerOptions::default(), None) {
        env.reset(0).unwrap();
        env.set_xi(&[2], &[3.0, 4.0]).unwrap();
        for _ in 0..9 {
            env.step(&[0.0; 4]).unwrap();
        }
        let b = env.step(&[0.0; 4]).unwrap();
        assert_eq!(b.reward[2], 0.0);
        assert_eq!(
            &env.xi().unwrap()[4..6],
            &[3.0, 4.0],
            "{}",
            env.backend_name()
        );
        let b = env.step(&[1.0; 4]).unwrap();
        assert_eq!(
            b.reward[2], 3.0,
            "the gain set by set_xi is in force after resets"
        );
    }
}

/// `[t, N, M]` measurements of both runners, after a reset with `seed` and `steps` held steps.
fn measured<E: EnvModel>(
    model: E,
    n: usize,
    k: u32,
    sigma: Vec<f32>,
    action: &[f32],
) -> Vec<Vec<f32>> {
    let opts = RunnerOptions {
        measure_steps: k as usize,
        measure_sigma: sigma,
        ..RunnerOptions::default()
    };
    both(model, n, opts, Some(n / 2 + 1))
        .into_iter()
        .map(|mut env| {
            env.reset(5).unwrap();
            env.rollout(&action.repeat(n), k).unwrap();
            env.measurements().unwrap()
        })
        .collect()
}

fn assert_close(gpu: &[f32], cpu: &[f32], rel: f32, abs: f32, what: &str) {
    assert_eq!(gpu.len(), cpu.len(), "{what}");
    let worst = gpu
        .iter()
        .zip(cpu)
        .map(|(g, c)| (g - c).abs() / (abs + rel * c.abs()))
        .fold(0.0f32, f32::max);
    assert!(worst <= 1.0, "{what}: worst {worst} of tolerance");
}

#[test]
fn measurements_match_the_cpu_twin_for_every_env() {
    let _ = gpu_or_skip!();
    // Octorotor: 24 signals per control step, faults and mass randomised.
    let mut oc = OctoConfig {
        decision: Decision::Every(1),
        ..OctoConfig::default()
    };
    oc.params
        .set("r3", Dist::Uniform { lo: 1.0, hi: 8.0 })
        .unwrap()
        .set("r6", Dist::Uniform { lo: 1.0, hi: 4.0 })
        .unwrap();
    let m = measured(Octorotor::new(oc).unwrap(), 64, 30, vec![], &NOMINAL_GAINS);
    assert_eq!(m[0].len(), 30 * 64 * 24);
    assert_close(&m[0], &m[1], 1e-3, 1e-3, "octorotor");
    // Near hover (535.6 rad/s) while it flies off towards (5, 5, 0); voltages inside the
    // supply's [0, 11.1] V; the current has the sign of V − ke·ω (a motor whose voltage is
    // clipped to 0 while it spins down regenerates).
    let ke = OctoConfig::default().motor.ke;
    for r in m[1].chunks(24) {
        assert!(r[..8].iter().all(|w| (300.0..800.0).contains(w)), "{r:?}");
        assert!(r[8..16].iter().all(|v| (0.0..=11.1).contains(v)), "{r:?}");
        for k in 0..8 {
            let emf = r[8 + k] - ke * r[k];
            assert!(
                emf * r[16 + k] > 0.0 || emf.abs() < 1e-3,
                "motor {k}: {r:?}"
            );
        }
    }
    // Assist (co-optimisation, tremor and weakness): 13 signals per 0.1 s step.
    let ac = AssistConfig {
        mode: Mode::CoOptimisation,
        ..AssistConfig::default().with_impairment(Impairment::General)
    };
    let m = measured(
        Assist::new(ac).unwrap(),
        48,
        25,
        vec![],
        &[0.2, -0.3, 0.1, 0.0, 0.5, -0.5, 0.3],
    );
    assert_close(&m[0], &m[1], 1e-3, 1e-4, "assist");
    // Velocities are the mean over the step: q(t+1) − q(t) = q̇·dt.
    let (n, md) = (48, 13);
    assert_eq!(m[1].len(), 25 * n * md);
    for t in 1..25 {
        for j in 0..3 {
            let (q0, q1) = (m[1][((t - 1) * n) * md + j], m[1][(t * n) * md + j]);
            let v = m[1][(t * n) * md + 3 + j];
            assert!((q1 - q0 - 0.1 * v).abs() < 1e-5, "t {t} joint {j}");
        }
    }
    // The target is the command clamped to the limits: equal, or nearer the rest pose; the
    // constant +0.5 / −0.5 commands drive the first two joints into their limits.
    let rest = AssistConfig::default().to_consts().rest;
    let mut clamped = [0usize; 3];
    for r in m[1].chunks(md) {
        assert!(r[9] >= 0.0, "force {r:?}");
        for j in 0..3 {
            let (target, command) = (r[6 + j], r[10 + j]);
            if (target - command).abs() > 1e-6 {
                clamped[j] += 1;
                assert!(
                    (target - rest[j]).abs() < (command - rest[j]).abs(),
                    "joint {j}: {r:?}"
                );
            }
        }
    }
    assert!(clamped[0] > 0 && clamped[1] > 0, "{clamped:?}");
    // Pendulum: θ and θ̇ after each step.
    let m = measured(Pendulum::default(), 32, 20, vec![], &[1.0]);
    assert_close(&m[0], &m[1], 1e-4, 1e-5, "pendulum");
}

#[test]
fn sensor_noise_has_the_stated_sigma_and_its_own_stream() {
    let model = dummy_with(|p| {
        p.set("gain", Dist::Fixed { value: 2.0 })
            .unwrap()
            .set("length", Dist::Fixed { value: 1000.0 })
            .unwrap();
    });
    let (n, k) = (4096, 10);
    let noisy = measured(model.clone(), n, k, vec![0.5, 0.0], &[0.0]);
    let clean = measured(model, n, k, vec![], &[0.0]);
    for (m, c) in noisy.iter().zip(&clean) {
        let g: Vec<f64> = m.chunks(2).map(|r| r[0] as f64).collect();
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        let sd = (g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / g.len() as f64).sqrt();
        assert!((mean - 2.0).abs() < 0.01, "mean {mean}");
        assert!((sd - 0.5).abs() < 0.01, "sd {sd}");
        // σ = 0 leaves its signal exact; the noiseless run reads the true value.
        for (a, b) in m.chunks(2).zip(c.chunks(2)) {
            assert_eq!(a[1], b[1]);
            assert_eq!(b[0], 2.0);
        }
    }
    if noisy.len() == 2 {
        assert_close(&noisy[0], &noisy[1], 1e-5, 1e-5, "noise GPU vs CPU");
    }
    let e = CpuRunner::new(
        Dummy::default(),
        4,
        RunnerOptions {
            measure_steps: 1,
            measure_sigma: vec![0.1],
            ..RunnerOptions::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("1 values for the 2 measurement signals"), "{e}");
    let e = CpuRunner::new(
        Dummy::default(),
        4,
        RunnerOptions {
            measure_sigma: vec![0.1, 0.1],
            ..RunnerOptions::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("measure_sigma") && e.contains("measure_steps = 0"),
        "{e}"
    );
}

/// Pearson correlation.
fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn randomised_parameters_are_independent_of_the_initial_state() {
    // Before the stream layout, g and θ₀ came from the same draw (correlation 1).
    let mut cfg = PendulumConfig::default();
    for name in ["g", "mass", "length"] {
        cfg.params
            .set(name, Dist::Uniform { lo: 1.0, hi: 2.0 })
            .unwrap();
    }
    let n = 100_000;
    let mut env = CpuRunner::new(
        Pendulum::new(cfg).unwrap(),
        n,
        RunnerOptions {
            desync: true,
            ..RunnerOptions::default()
        },
    )
    .unwrap();
    let obs = env.reset(4).unwrap();
    let xi = env.xi().unwrap();
    let col = |j: usize| -> Vec<f64> { xi.chunks(3).map(|r| r[j] as f64).collect() };
    let theta: Vec<f64> = obs
        .chunks(3)
        .map(|o| (o[1] as f64).atan2(o[0] as f64))
        .collect();
    let thdot: Vec<f64> = obs.chunks(3).map(|o| o[2] as f64).collect();
    let step: Vec<f64> = env.states().iter().map(|s| s.step as f64).collect();
    for (a, b, what) in [
        (col(0), theta, "g vs θ₀"),
        (col(1), thdot, "mass vs θ̇₀"),
        (col(2), step, "length vs start step"),
    ] {
        let r = corr(&a, &b);
        assert!(r.abs() < 0.01, "{what}: correlation {r}");
    }
    // The parameters themselves are independent of each other.
    assert!(corr(&col(0), &col(1)).abs() < 0.01);
}

#[test]
fn env_configs_round_trip_through_json_and_toml() {
    let mut oc = OctoConfig {
        decision: Decision::Every(50),
        obs_error: true,
        ..OctoConfig::default()
    }
    .with_fault(3, 8.0)
    .unwrap();
    oc.params
        .set_grid(Grid {
            axes: vec![
                Axis {
                    param: "r5".into(),
                    values: vec![1.0, 4.0],
                },
                Axis {
                    param: "r6".into(),
                    values: vec![1.0, 8.0],
                },
            ],
        })
        .unwrap();
    oc.params.resample_on_reset = false;
    let mut pc = PendulumConfig::default();
    pc.params
        .set_table(Table {
            columns: vec!["g".into()],
            rows: vec![vec![9.81], vec![1.62]],
        })
        .unwrap();
    let configs = [
        EnvConfig::Octorotor(oc),
        EnvConfig::Assist(AssistConfig {
            mode: Mode::CoOptimisation,
            action_noise_std: 0.1,
            ..AssistConfig::default().with_impairment(Impairment::Tremor)
        }),
        EnvConfig::Pendulum(pc),
        EnvConfig::Dummy(DummyConfig::default()),
    ];
    let dir = tempfile::tempdir().unwrap();
    for c in &configs {
        let json = serde_json::to_string(c).unwrap();
        let back: EnvConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(&back, c, "{json}");
        let toml_text = toml::to_string(c).unwrap();
        let back: EnvConfig = toml::from_str(&toml_text).unwrap();
        assert_eq!(&back, c, "{toml_text}");
        let p = dir.path().join(format!("{}.toml", c.name().as_str()));
        std::fs::write(&p, &toml_text).unwrap();
        assert_eq!(&EnvConfig::load(&p).unwrap(), c);
        // The rebuilt config builds the same batch: same ξ for every env.
        let mut a = c.make(6, &Backend::Cpu, RunnerOptions::default()).unwrap();
        let mut b = back
            .make(6, &Backend::Cpu, RunnerOptions::default())
            .unwrap();
        a.reset(2).unwrap();
        b.reset(2).unwrap();
        assert_eq!(a.xi().unwrap(), b.xi().unwrap());
    }
    // A typo is refused, naming the key.
    let e = toml::from_str::<EnvConfig>("name = \"pendulum\"\nmax_stepz = 3\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_stepz"), "{e}");
    let e = toml::from_str::<EnvConfig>(
        "name = \"pendulum\"\n[params.params]\nmass = { kind = \"fixed\", value = -1 }\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("mass") && e.contains("valid range"), "{e}");
}

#[test]
fn a_snapshot_of_one_env_is_refused_by_another_with_the_same_record_sizes() {
    assert_eq!(
        size_of::<pendulum::State>(),
        size_of::<paramix::envs::dummy::State>()
    );
    assert_eq!(
        size_of::<pendulum::Params>(),
        size_of::<paramix::envs::dummy::Params>()
    );
    let mut p = CpuRunner::new(Pendulum::default(), 4, RunnerOptions::default()).unwrap();
    p.reset(1).unwrap();
    let snap = p.snapshot().unwrap();
    let mut d = CpuRunner::new(Dummy::default(), 4, RunnerOptions::default()).unwrap();
    let e = d.restore(&snap).unwrap_err().to_string();
    assert!(e.contains("pendulum") && e.contains("dummy"), "{e}");
    let mut p8 = CpuRunner::new(Pendulum::default(), 8, RunnerOptions::default()).unwrap();
    let e = p8.restore(&snap).unwrap_err().to_string();
    assert!(e.contains("N = 4") && e.contains("N = 8"), "{e}");
    // ξ is part of the snapshot: a restored batch has the ξ that set_xi wrote.
    p.set_xi(&[3], &[3.7, 1.0, 1.0]).unwrap();
    let snap = p.snapshot().unwrap();
    let mut q = CpuRunner::new(Pendulum::default(), 4, RunnerOptions::default()).unwrap();
    q.restore(&snap).unwrap();
    assert_eq!(q.xi().unwrap()[9], 3.7);
}

/// Parses the full shader of `model` (generated constants included).
fn module_of<E: EnvModel>(model: &E) -> naga::Module {
    let spec = model.spec();
    let consts = format!(
        "{}\n{}",
        paramix::gpu::wgsl::runner_consts(&paramix::gpu::wgsl::RunnerConsts {
            action_dim: spec.action_dim(),
            obs_dim: spec.obs_dim(),
            num_params: spec.num_params(),
            measure_dim: spec.measure_dim(),
            ..Default::default()
        }),
        model.wgsl_consts()
    );
    let src = shader::compose(model.wgsl(), &consts, None).unwrap();
    shader::validate(spec.name, &src).unwrap()
}

#[test]
fn every_generated_config_member_holds_the_rust_field_of_its_name() {
    let octo = Octorotor::new(OctoConfig::default().with_fault(2, 3.0).unwrap()).unwrap();
    let n = shader::check_const_struct(
        &module_of(&octo),
        "cfg",
        &serde_json::to_value(octo.gpu).unwrap(),
    )
    .unwrap();
    assert_eq!(n, octo.gpu.fields().len());
    let pend = Pendulum::default();
    shader::check_const_struct(
        &module_of(&pend),
        "cfg",
        &serde_json::to_value(&pend.config).unwrap(),
    )
    .unwrap();
    let assist = Assist::new(AssistConfig::default()).unwrap();
    shader::check_const_struct(
        &module_of(&assist),
        "cfg",
        &serde_json::to_value(assist.consts).unwrap(),
    )
    .unwrap();
}

#[test]
fn the_layout_check_fails_when_two_fields_are_swapped() {
    // The octorotor's field list with the values of kp_z and kd_z exchanged: the shader then
    // holds 24 where the Rust field says 144.
    let octo = Octorotor::new(OctoConfig::default()).unwrap();
    let mut fields = octo.gpu.fields();
    let a = fields.iter().position(|(n, _)| *n == "kp_z").unwrap();
    let b = fields.iter().position(|(n, _)| *n == "kd_z").unwrap();
    let (va, vb) = (fields[a].1.clone(), fields[b].1.clone());
    fields[a].1 = vb;
    fields[b].1 = va;
    let swapped = paramix::gpu::wgsl::const_struct("EnvConfig", "cfg", &fields);
    let module = naga::front::wgsl::parse_str(&swapped).unwrap();
    let e = shader::check_const_struct(&module, "cfg", &serde_json::to_value(octo.gpu).unwrap())
        .unwrap_err();
    assert!(e.contains("kp_z") && e.contains("144"), "{e}");
}

#[test]
fn measurement_rows_past_a_dispatch_read_zero_not_stale_values() {
    let opts = RunnerOptions {
        measure_steps: 15,
        ..RunnerOptions::default()
    };
    let (n, md) = (20, 2);
    for mut env in both(Dummy::default(), n, opts, Some(8)) {
        env.reset(1).unwrap();
        env.rollout(&vec![0.5; n], 10).unwrap();
        let m = env.measurements().unwrap();
        assert_eq!(m.len(), 15 * n * md);
        assert!(m[..10 * n * md]
            .chunks(2)
            .all(|r| r[0] == 1.0 && r[1] >= 1.0));
        assert!(
            m[10 * n * md..].iter().all(|x| *x == 0.0),
            "{}",
            env.backend_name()
        );
        env.rollout(&vec![0.5; n], 4).unwrap();
        let m = env.measurements().unwrap();
        assert!(m[..4 * n * md].chunks(2).all(|r| r[0] == 1.0));
        assert!(
            m[4 * n * md..].iter().all(|x| *x == 0.0),
            "{}",
            env.backend_name()
        );
        // The step column follows each env's episode clock (length 10: steps 1..=10).
        let steps: Vec<f32> = m[..4 * n * md].chunks(2).map(|r| r[1]).collect();
        assert!(steps.iter().all(|s| (1.0..=10.0).contains(s)), "{steps:?}");
    }
}

#[test]
fn impossible_measurement_requests_are_refused_before_allocating() {
    // 1 Mi envs × 2³⁰ rows × 2 signals: far beyond any host budget, refused on the CPU.
    let e = CpuRunner::new(
        Dummy::default(),
        1 << 20,
        RunnerOptions {
            measure_steps: 1 << 30,
            ..RunnerOptions::default()
        },
    )
    .err()
    .unwrap();
    assert!(matches!(e, Error::OutOfMemory { .. }), "{e}");
    assert!(e.to_string().contains("CPU runner"), "{e}");
    // One env's rows larger than a binding: refused on the GPU, naming the option.
    let ctx = gpu_or_skip!();
    let rows = (ctx.max_binding_bytes() / 8 + 1) as usize;
    let e = GpuRunner::new(
        ctx,
        Dummy::default(),
        1,
        RunnerOptions {
            measure_steps: rows,
            ..RunnerOptions::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("measure_steps") && e.contains("binds at most"),
        "{e}"
    );
}
