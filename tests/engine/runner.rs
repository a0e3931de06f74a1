//! The batched engine: GPU runner vs CPU reference, determinism, chunking, sizes, bad input.

use std::sync::Arc;

use paramix::engine::gpu_runner::{bytes_per_env, ENGINE_UNIFORM_BYTES};
use paramix::engine::spec::Slot;
use paramix::envs::octorotor::{
    self, Decision, OctoConfig, Octorotor, Reference, State, NOMINAL_GAINS,
};
use paramix::gpu::shader;
use paramix::randomize::GpuDist;
use paramix::{
    CpuRunner, Dist, EnvModel, EnvName, Error, GpuContext, GpuRunner, RunnerOptions, VecEnv,
};

use crate::gpu_or_skip;

/// A batch that exercises everything: randomised faults and mass, noisy estimates, and a
/// reference that holds (3, 3, 0) for 1.5 s then jumps to (−2.5, 0, 0) with a 5 m
/// termination, so that the envs that flew furthest terminate at the jump (≈ 200 episodes in
/// 500 control steps of 256 envs) while the others run to the 4 s truncation (≈ 150).
fn randomised_model() -> Octorotor {
    let mut cfg = OctoConfig {
        decision: Decision::Every(10),
        episode_seconds: 4.0,
        obs_error: true,
        term_dist: 5.0,
        reference: Reference::Waypoints(vec![
            [0.0, 3.0, 3.0, 0.0],
            [1.5, 3.0, 3.0, 0.0],
            [1.51, -2.5, 0.0, 0.0],
        ]),
        ..OctoConfig::default()
    };
    cfg.params
        .set("r3", Dist::Uniform { lo: 1.0, hi: 6.0 })
        .unwrap()
        .set(
            "r5",
            Dist::Choice {
                values: vec![1.0, 4.0],
                weights: None,
            },
        )
        .unwrap()
        .set(
            "mass",
            Dist::Normal {
                mean: 2.0,
                std: 0.1,
                lo: 1.8,
                hi: 2.2,
            },
        )
        .unwrap();
    Octorotor::new(cfg).unwrap()
}

/// Per-env gains spread over the action box (plus entries out of bounds, which are clipped).
fn spread_actions(n: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| {
            let t = i as f32 / n as f32;
            [
                0.1 + 0.9 * t,
                0.1 + 0.5 * (1.0 - t),
                0.5,
                if i % 7 == 0 { 1.5 } else { 0.1 },
            ]
        })
        .collect()
}

/// Parity tolerance: the GPU and the CPU run the same f32 operations, but the shader
/// compiler's sqrt/atan2/asin/log/cos differ from Rust's libm in the last bits (and may fuse
/// multiply-adds). Positions: 2 mm; rotor speeds: 0.05 rad/s + 0.1 %; rewards: 2e-3 per
/// agent step.
fn assert_states_close(gpu: &[State], cpu: &[State], what: &str) -> (f32, f32) {
    let (mut worst_p, mut worst_w) = (0.0f32, 0.0f32);
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        assert_eq!(g.step, c.step, "{what}: env {i} step counter");
        for (a, b) in g.position().iter().zip(c.position()) {
            worst_p = worst_p.max((a - b).abs());
            assert!(
                (a - b).abs() <= 2e-3,
                "{what}: env {i} position {:?} vs {:?}",
                g.position(),
                c.position()
            );
        }
        for (a, b) in g.rotor.iter().zip(c.rotor) {
            worst_w = worst_w.max((a - b).abs() / b.abs().max(1.0));
            assert!(
                (a - b).abs() <= 0.05 + 1e-3 * b.abs(),
                "{what}: env {i} rotors {:?} vs {:?}",
                g.rotor,
                c.rotor
            );
        }
    }
    (worst_p, worst_w)
}

#[test]
fn gpu_matches_cpu_reference_over_500_steps_with_autoresets() {
    let ctx = gpu_or_skip!();
    let n = 256;
    let model = randomised_model();
    let mut g = GpuRunner::new(ctx, model.clone(), n, RunnerOptions::default()).unwrap();
    let mut c = CpuRunner::new(model, n, RunnerOptions::default()).unwrap();
    let og = g.reset(42).unwrap();
    let oc = c.reset(42).unwrap();
    assert_eq!(og.len(), n * 11);
    for (a, b) in og.iter().zip(&oc) {
        assert!((a - b).abs() < 1e-5, "reset obs {a} vs {b}");
    }
    let actions = spread_actions(n);
    let (mut ended, mut terminated) = (0, 0);
    let mut worst = (0.0f32, 0.0f32);
    // 50 agent steps of 10 control steps = 500 control steps, 4 s episodes.
    for step in 0..50 {
        let bg = g.step(&actions).unwrap();
        let bc = c.step(&actions).unwrap();
        assert_eq!(
            bg.terminated, bc.terminated,
            "terminated flags at step {step}"
        );
        assert_eq!(bg.truncated, bc.truncated, "truncated flags at step {step}");
        for (a, b) in bg.reward.iter().zip(&bc.reward) {
            assert!((a - b).abs() < 2e-3, "reward {a} vs {b} at step {step}");
        }
        for (a, b) in bg.obs.iter().zip(&bc.obs) {
            assert!((a - b).abs() < 2e-3, "obs {a} vs {b} at step {step}");
        }
        for e in &bg.ended {
            let row = e.env * 11..(e.env + 1) * 11;
            for (a, b) in bg.final_obs[row.clone()].iter().zip(&bc.final_obs[row]) {
                assert!((a - b).abs() < 2e-3, "final obs {a} vs {b}");
            }
        }
        assert_eq!(bg.ended.len(), bc.ended.len());
        for (a, b) in bg.ended.iter().zip(&bc.ended) {
            assert_eq!(
                (a.env, a.length, a.inner_steps, a.terminated),
                (b.env, b.length, b.inner_steps, b.terminated)
            );
            assert!(
                (a.episode_return - b.episode_return).abs() < 0.01,
                "{a:?} vs {b:?}"
            );
            assert!(
                (a.aux - b.aux).abs() < 0.011,
                "settling time {a:?} vs {b:?}"
            );
        }
        ended += bg.ended.len();
        terminated += bg.ended.iter().filter(|e| e.terminated).count();
        let (p, w) =
            assert_states_close(&g.states().unwrap(), &c.states(), &format!("step {step}"));
        worst = (worst.0.max(p), worst.1.max(w));
    }
    eprintln!(
        "parity over 500 control steps: worst position {:.2e} m, worst rotor speed {:.2e} relative",
        worst.0, worst.1
    );
    assert!(
        ended >= n,
        "expected ≥ 1 autoreset per env, got {ended} in all"
    );
    assert!(terminated > 0, "the batch should contain terminations");
}

#[test]
fn k_step_rollout_matches_single_steps_and_the_cpu() {
    let ctx = gpu_or_skip!();
    let n = 128;
    let model = randomised_model();
    let actions = spread_actions(n);
    let mut a = GpuRunner::new(ctx.clone(), model.clone(), n, RunnerOptions::default()).unwrap();
    let mut b = GpuRunner::new(ctx, model.clone(), n, RunnerOptions::default()).unwrap();
    let mut c = CpuRunner::new(model, n, RunnerOptions::default()).unwrap();
    a.reset(3).unwrap();
    b.reset(3).unwrap();
    c.reset(3).unwrap();
    let ra = a.rollout(&actions, 25).unwrap();
    let rc = c.rollout(&actions, 25).unwrap();
    let mut sums = vec![0.0f32; n];
    let mut done = vec![0u32; n];
    for _ in 0..25 {
        let s = b.step(&actions).unwrap();
        for i in 0..n {
            sums[i] += s.reward[i];
            done[i] += u32::from(s.terminated[i] || s.truncated[i]);
        }
    }
    assert_eq!(
        a.states().unwrap(),
        b.states().unwrap(),
        "one dispatch of K steps = K dispatches of one"
    );
    assert_eq!(ra.episodes_done, done);
    assert_eq!(ra.episodes_done, rc.episodes_done);
    for i in 0..n {
        assert!(
            (ra.reward_sum[i] - sums[i]).abs() < 1e-3,
            "env {i}: {} vs {}",
            ra.reward_sum[i],
            sums[i]
        );
        let tol = 2e-3 * 25.0;
        assert!(
            (ra.reward_sum[i] - rc.reward_sum[i]).abs() < tol,
            "env {i} vs CPU: {} vs {}",
            ra.reward_sum[i],
            rc.reward_sum[i]
        );
    }
}

fn run_states(ctx: &Arc<GpuContext>, n: usize, seed: u64, opts: RunnerOptions) -> Vec<State> {
    let mut g = GpuRunner::new(ctx.clone(), randomised_model(), n, opts).unwrap();
    g.reset(seed).unwrap();
    let actions = spread_actions(n);
    let actions: Vec<f32> = actions.chunks(4).flat_map(|_| NOMINAL_GAINS).collect();
    // 25 agent steps of 10 control steps: mid-flight (before any episode ends).
    g.rollout(&actions, 25).unwrap();
    g.states().unwrap()
}

#[test]
fn same_seed_same_result_different_seed_different_and_independent_of_n() {
    let ctx = gpu_or_skip!();
    let a = run_states(&ctx, 256, 9, RunnerOptions::default());
    let b = run_states(&ctx, 256, 9, RunnerOptions::default());
    let other = run_states(&ctx, 256, 10, RunnerOptions::default());
    let small = run_states(&ctx, 64, 9, RunnerOptions::default());
    assert_eq!(a, b, "same seed must give identical results");
    let differing = a
        .iter()
        .zip(&other)
        .filter(|(x, y)| x.position() != y.position())
        .count();
    assert!(
        differing > 200,
        "different seeds should change most envs, changed {differing}"
    );
    assert_eq!(
        &a[..64],
        &small[..],
        "env i must not depend on the batch size"
    );
}

#[test]
fn chunked_buffers_give_the_same_results() {
    let ctx = gpu_or_skip!();
    let whole = run_states(&ctx, 300, 5, RunnerOptions::default());
    let opts = RunnerOptions {
        max_chunk_envs: Some(64),
        ..RunnerOptions::default()
    };
    let g = GpuRunner::new(ctx.clone(), randomised_model(), 300, opts.clone()).unwrap();
    assert_eq!(g.num_chunks(), 5);
    let chunked = run_states(&ctx, 300, 5, opts);
    assert_eq!(whole, chunked);
}

#[test]
fn desynchronised_starts_spread_the_episode_phase() {
    let ctx = gpu_or_skip!();
    let opts = RunnerOptions {
        desync: true,
        ..RunnerOptions::default()
    };
    let model = randomised_model();
    let mut g = GpuRunner::new(ctx, model.clone(), 512, opts.clone()).unwrap();
    let mut c = CpuRunner::new(model, 512, opts).unwrap();
    g.reset(1).unwrap();
    c.reset(1).unwrap();
    let steps: Vec<u32> = g.states().unwrap().iter().map(|s| s.step).collect();
    assert_eq!(steps, c.states().iter().map(|s| s.step).collect::<Vec<_>>());
    let distinct: std::collections::BTreeSet<u32> = steps.iter().copied().collect();
    // 512 uniform draws over 400 steps hit ≈ 400·(1 − e^(−512/400)) ≈ 289 distinct steps.
    assert!(
        distinct.len() > 250,
        "start steps should spread over the 400-step episode: {}",
        distinct.len()
    );
    assert!(steps.iter().all(|s| *s < 400));
}

#[test]
fn nan_and_infinite_actions_are_sanitised_and_counted() {
    let ctx = gpu_or_skip!();
    let n = 64;
    let model = randomised_model();
    let clean = NOMINAL_GAINS.repeat(n);
    let mut dirty = clean.clone();
    dirty[0] = f32::NAN;
    dirty[5] = f32::INFINITY;
    dirty[4 * 10 + 3] = f32::NEG_INFINITY;
    let mut runners: Vec<Box<dyn VecEnv>> = vec![
        Box::new(GpuRunner::new(ctx.clone(), model.clone(), n, RunnerOptions::default()).unwrap()),
        Box::new(CpuRunner::new(model.clone(), n, RunnerOptions::default()).unwrap()),
    ];
    for r in &mut runners {
        let mut reference =
            GpuRunner::new(ctx.clone(), model.clone(), n, RunnerOptions::default()).unwrap();
        reference.reset(2).unwrap();
        r.reset(2).unwrap();
        let got = r.step(&dirty).unwrap();
        let want = reference.step(&clean).unwrap();
        assert!(
            got.obs.iter().all(|x| x.is_finite()),
            "{}: NaN leaked into obs",
            r.backend_name()
        );
        for (a, b) in got.reward.iter().zip(&want.reward) {
            assert!(
                (a - b).abs() < 2e-3,
                "{}: a bad entry must act as the default gain",
                r.backend_name()
            );
        }
        assert_eq!(r.nan_actions().unwrap(), 3, "{}", r.backend_name());
        r.step(&dirty).unwrap();
        assert_eq!(
            r.nan_actions().unwrap(),
            6,
            "{}: the count accumulates",
            r.backend_name()
        );
    }
}

#[test]
fn one_mebi_envs_run_on_the_software_adapter() {
    let ctx = gpu_or_skip!();
    let n = 1 << 20;
    let cfg = OctoConfig {
        decision: Decision::Every(1),
        ..OctoConfig::default()
    };
    let mut g = GpuRunner::new(
        ctx.clone(),
        Octorotor::new(cfg).unwrap(),
        n,
        RunnerOptions::default(),
    )
    .unwrap();
    let obs = g.reset(0).unwrap();
    assert_eq!(obs.len(), n * 8);
    let r = g.rollout(&NOMINAL_GAINS.repeat(n), 3).unwrap();
    assert_eq!(r.reward_sum.len(), n);
    // From hover at the origin the first steps are ≈ 7 m from (5, 5, 0): reward ≈ 0.29 each.
    assert!(r
        .reward_sum
        .iter()
        .all(|x| (x - 3.0 * (10.0 - 50f32.sqrt()) / 10.0).abs() < 0.01));
    let total_state_bytes = n * size_of::<State>();
    let limit = ctx.max_binding_bytes() as usize;
    eprintln!(
        "1 Mi envs: {} chunk(s), state {} MiB, binding limit {} MiB",
        g.num_chunks(),
        total_state_bytes >> 20,
        limit >> 20
    );
}

#[test]
fn per_env_device_memory_is_at_most_320_bytes_beyond_observations() {
    // State 92 + Params 80 + Slot 64 + actions 16 + ξ 36 (9 parameters) = 288.
    let model = randomised_model();
    let spec = model.spec();
    let (device, _staging) = bytes_per_env::<Octorotor>(&spec, 0, None);
    let obs = 2 * 4 * spec.obs_dim() as u64;
    assert!(device - obs <= 320, "{} bytes per env", device - obs);
}

/// `PARAMIX_SHADER_DIR` pointed at the repository's `shaders/` composes every env's shader
/// exactly as the built-in copies do: each env (and a fused filter) names all the files its
/// WGSL is made of (before, the octorotor's override lacked `envs/octorotor/motor.wgsl` and did not build).
#[test]
fn the_shader_dir_override_reads_every_file_an_env_is_made_of() {
    use paramix::envs::assist::{Assist, AssistConfig};
    use paramix::envs::dummy::Dummy;
    use paramix::envs::pendulum::Pendulum;
    fn same<E: EnvModel>(m: &E, filter: Option<&paramix::engine::FusedFilter>) {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
        let built = shader::compose_from(None, m.wgsl(), "", filter).unwrap();
        let read = shader::compose_from(Some(&dir), m.wgsl(), "", filter).unwrap();
        let files: Vec<_> = m.wgsl().iter().map(|w| w.path).collect();
        assert!(
            read == built,
            "{}: {files:?} from disk differ",
            m.spec().name
        );
    }
    same(&randomised_model(), None);
    same(&Assist::new(AssistConfig::default()).unwrap(), None);
    same(&Pendulum::default(), None);
    same(&Dummy::default(), None);
    // And a filter fused into the step kernel names its files too.
    let ukf = paramix::sysid::octorotor::ukf::Ukf::fused_filter(
        &paramix::envs::octorotor::OctoConfig::default(),
        &paramix::sysid::octorotor::ukf::UkfConfig::default(),
        paramix::sysid::octorotor::model::SensorNoise {
            w: 2.0,
            v: 0.0,
            i: 0.0,
        },
    )
    .unwrap();
    same(&randomised_model(), Some(&ukf));
    let assist = Assist::new(AssistConfig::default()).unwrap();
    let assist_ukf = paramix::sysid::assist::ukf::AssistUkf::fused_filter(
        &assist.consts,
        &paramix::sysid::assist::ukf::AssistUkfConfig::default(),
        paramix::sysid::assist::model::AssistNoise::default(),
    )
    .unwrap();
    same(&assist, Some(&assist_ukf));
    let paths: Vec<_> = randomised_model().wgsl().iter().map(|w| w.path).collect();
    assert_eq!(
        paths,
        ["envs/octorotor/motor.wgsl", "envs/octorotor/octorotor.wgsl"]
    );
}

#[test]
fn rust_and_wgsl_layouts_agree() {
    let model = randomised_model();
    let consts = format!(
        "{}\n{}",
        paramix::gpu::wgsl::runner_consts(&paramix::gpu::wgsl::RunnerConsts {
            action_dim: 4,
            obs_dim: 11,
            num_params: 10,
            measure_dim: 24,
            ..Default::default()
        }),
        model.wgsl_consts()
    );
    let src = shader::compose(model.wgsl(), &consts, None).unwrap();
    let module = shader::validate("octorotor", &src).unwrap();
    let size =
        |n| shader::struct_size(&module, n).unwrap_or_else(|| panic!("no struct {n}")) as usize;
    assert_eq!(size("State"), size_of::<State>());
    assert_eq!(size("Params"), size_of::<octorotor::Params>());
    assert_eq!(size("Engine"), ENGINE_UNIFORM_BYTES);
    assert_eq!(size("Slot"), size_of::<Slot>());
    assert_eq!(size("Dist"), size_of::<GpuDist>());
}

#[test]
fn bad_sizes_and_names_give_their_documented_errors() {
    let model = randomised_model();
    let e = CpuRunner::new(model.clone(), 0, RunnerOptions::default())
        .err()
        .unwrap();
    assert!(matches!(e, Error::InvalidSize { n: 0, .. }), "{e}");
    let e = CpuRunner::new(model.clone(), 4 << 30, RunnerOptions::default())
        .err()
        .unwrap();
    assert!(matches!(e, Error::InvalidSize { .. }), "{e}");
    let e = "cartpole".parse::<EnvName>().unwrap_err().to_string();
    assert!(e.contains("cartpole") && e.contains("octorotor"), "{e}");
    let mut c = CpuRunner::new(model, 4, RunnerOptions::default()).unwrap();
    c.reset(0).unwrap();
    let e = c.step(&[0.5; 3]).unwrap_err().to_string();
    assert!(e.contains("expected 16") && e.contains("got 3"), "{e}");
}

#[test]
fn a_batch_beyond_device_memory_is_refused_with_n_and_the_budget() {
    let Some(mut own) = crate::common::own_gpu_for(crate::test_name!()) else {
        return;
    };
    Arc::get_mut(&mut own)
        .expect("a new context is not shared")
        .memory_budget = 64 << 20;
    let e = GpuRunner::new(own, randomised_model(), 1 << 20, RunnerOptions::default())
        .err()
        .unwrap();
    let msg = e.to_string();
    assert!(matches!(e, Error::OutOfMemory { n: 1048576, .. }), "{msg}");
    assert!(msg.contains("1048576") && msg.contains("64 MiB"), "{msg}");
}

#[test]
fn invalid_parameters_are_rejected_with_name_and_value() {
    let mut cfg = OctoConfig::default();
    let e = cfg
        .params
        .set("mass", Dist::Fixed { value: f32::NAN })
        .unwrap_err()
        .to_string();
    assert!(e.contains("mass") && e.contains("NaN"), "{e}");
    let e = cfg
        .params
        .set("mass", Dist::Fixed { value: -2.0 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("mass") && e.contains("-2"), "{e}");
    let e = cfg
        .params
        .set("r3", Dist::Uniform { lo: 8.0, hi: 3.0 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("r3") && e.contains("inverted"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let e = cfg.params.load_file(&missing).unwrap_err().to_string();
    assert!(e.contains("missing.toml"), "{e}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[params]\nr3 = { kind = \"uniform\", lo = 1.0 }\n").unwrap();
    let e = cfg.params.load_file(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("hi"), "{e}");
}

/// Runs the compute kernel `src` (entry `main`, workgroups of 64) over `invocations` and
/// returns its `out` buffer of `out_bytes`: binding 0 is `out`, or, with `args`, binding 0
/// holds `args` (read-only) and binding 1 is `out`.
fn run_kernel(
    ctx: &paramix::GpuContext,
    label: &str,
    src: &str,
    args: Option<&[u8]>,
    invocations: u32,
    out_bytes: u64,
) -> Vec<u8> {
    use paramix::gpu::buffers;
    let device = &ctx.device;
    let module = shader::load(device, label, src).unwrap();
    let pipe = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: None,
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let arg_buf = args.map(|a| {
        let b = buffers::storage(device, "args", a.len() as u64);
        ctx.queue.write_buffer(&b, 0, a);
        b
    });
    let out = buffers::storage(device, "out", out_bytes);
    let staging = buffers::staging(device, "staging", out_bytes);
    let mut entries = Vec::new();
    if let Some(b) = &arg_buf {
        entries.push(wgpu::BindGroupEntry {
            binding: 0,
            resource: b.as_entire_binding(),
        });
    }
    entries.push(wgpu::BindGroupEntry {
        binding: entries.len() as u32,
        resource: out.as_entire_binding(),
    });
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipe.get_bind_group_layout(0),
        entries: &entries,
    });
    let mut enc = device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipe);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(invocations.div_ceil(64), 1, 1);
    }
    enc.copy_buffer_to_buffer(&out, 0, &staging, 0, out_bytes);
    ctx.queue.submit([enc.finish()]);
    buffers::read_staging(ctx, &[(&staging, out_bytes)])
        .unwrap()
        .remove(0)
}

#[test]
fn the_shader_rng_is_bit_identical_to_the_rust_twin() {
    use paramix::engine::rng::RngKey;
    let ctx = gpu_or_skip!();
    let n = 4096u32;
    let src = format!(
        "{}\n@group(0) @binding(0) var<storage, read_write> out: array<u32>;\n\
         @compute @workgroup_size(64) fn main(@builtin(global_invocation_id) g: vec3<u32>) {{\n\
           let k = RngKey(0x89abcdefu, 0x01234567u, g.x, g.x / 7u);\n\
           out[g.x * 2u] = rng_u32(k, g.x % 13u);\n\
           out[g.x * 2u + 1u] = bitcast<u32>(rng_uniform(k, 3u));\n}}",
        shader::COMMON.text
    );
    let got: Vec<u32> =
        bytemuck::pod_collect_to_vec(&run_kernel(&ctx, "rng", &src, None, n, n as u64 * 8));
    for i in 0..n {
        let k = RngKey::new(0x0123_4567_89ab_cdef, i, i / 7);
        assert_eq!(got[2 * i as usize], k.u32(i % 13), "raw draw of env {i}");
        assert_eq!(
            got[2 * i as usize + 1],
            k.uniform(3).to_bits(),
            "uniform of env {i}"
        );
    }
}

/// `poly_atan2` and `poly_asin` of `shaders/engine/common.wgsl` (the octorotor's Euler angles)
/// against their Rust twins `lanes::atan2` and `lanes::asin`, over all four quadrants, both
/// orders of magnitude, signed zeros and axes, and asin over [−1, 1]. A software adapter
/// runs the same IEEE operations without contraction: the same bits. A GPU may fuse
/// multiply-adds and divide to 2.5 ulp (WGSL's bound), so there within 4 ulp.
#[test]
fn the_shader_atan2_and_asin_are_the_rust_twin_s() {
    use paramix::engine::lanes::{asin, atan2};
    let ctx = gpu_or_skip!();
    // (y, x) pairs: ratios over [0, 1] both ways round in every quadrant, magnitudes from
    // 2^-60 to 2^60, the axes and signed zeros; asin's argument runs over [−1, 1].
    let mut yx: Vec<[f32; 2]> = Vec::new();
    for i in 0..=512u32 {
        let r = i as f32 / 512.0;
        for (y, x) in [(r, 1.0), (1.0, r), (r * 3e-5, 0.7), (0.7, r * 3e-5)] {
            for (sy, sx) in [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
                yx.push([sy * y, sx * x]);
            }
        }
    }
    for e in -60..=60 {
        let m = 2f32.powi(e);
        yx.extend([[1.3 * m, 0.9], [-0.9, 1.7 * m], [m, -m * 0.75]]);
    }
    for z in [0.0f32, -0.0] {
        yx.extend([
            [z, 0.0],
            [z, -0.0],
            [z, 2.0],
            [z, -2.0],
            [3.0, z],
            [-3.0, z],
        ]);
    }
    yx.resize(yx.len().div_ceil(64) * 64, [0.0, 1.0]);
    let n = yx.len();
    let asin_arg = |i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
    // Per entry (y, x, asin's argument, unused): the shader computes nothing of its inputs.
    let input: Vec<[f32; 4]> = (0..n)
        .map(|i| [yx[i][0], yx[i][1], asin_arg(i), 0.0])
        .collect();
    let src = format!(
        "{}\n@group(0) @binding(0) var<storage, read> args: array<vec4<f32>>;\n\
         @group(0) @binding(1) var<storage, read_write> out: array<f32>;\n\
         @compute @workgroup_size(64) fn main(@builtin(global_invocation_id) g: vec3<u32>) {{\n\
           let v = args[g.x];\n\
           out[g.x * 2u] = poly_atan2(v.x, v.y);\n\
           out[g.x * 2u + 1u] = poly_asin(v.z);\n}}",
        shader::COMMON.text
    );
    let args: &[u8] = bytemuck::cast_slice(input.as_slice());
    let got: Vec<f32> = bytemuck::pod_collect_to_vec(&run_kernel(
        &ctx,
        "trig",
        &src,
        Some(args),
        n as u32,
        n as u64 * 8,
    ));
    // Distance in f32 steps (the ordered bit patterns; ±0 are one apart).
    let steps = |a: f32, b: f32| {
        let key = |v: f32| {
            let b = v.to_bits() as i64;
            if b < 0x8000_0000 {
                b
            } else {
                0x8000_0000 - b - 1
            }
        };
        (key(a) - key(b)).abs()
    };
    let max_steps = if ctx.summary.is_software() { 0 } else { 4 };
    let mut worst = 0;
    for (i, &[y, x]) in yx.iter().enumerate() {
        let (a, s) = (got[2 * i], got[2 * i + 1]);
        let (ta, ts) = (atan2(y, x), asin(asin_arg(i)));
        worst = worst.max(steps(a, ta)).max(steps(s, ts));
        assert!(
            steps(a, ta) <= max_steps,
            "atan2({y:e}, {x:e}): shader {a:e}, twin {ta:e}"
        );
        assert!(
            steps(s, ts) <= max_steps,
            "asin({:e}): shader {s:e}, twin {ts:e}",
            asin_arg(i)
        );
    }
    eprintln!("shader atan2/asin against the twin over {n} inputs: worst {worst} f32 steps");
}

/// The CPU runner's lane-batched path (rayon; the octorotor steps `LANES` envs together in
/// structure-of-arrays lanes) against its scalar path (serial, one env at a time): the same
/// bits in every state, reward and episode end, over waypoint references, terminations
/// inside a decision interval, truncations and autoresets, with N not a multiple of the
/// lane count (the last envs take the scalar path).
#[test]
fn lane_batched_cpu_steps_equal_the_scalar_steps_bit_for_bit() {
    let n = 8 * 5 + 3;
    let run = |serial: bool| {
        let opts = RunnerOptions {
            serial,
            ..RunnerOptions::default()
        };
        let mut env = CpuRunner::new(randomised_model(), n, opts).unwrap();
        env.reset(7).unwrap();
        let a = spread_actions(n);
        let (mut rewards, mut ends) = (Vec::new(), Vec::new());
        for _ in 0..50 {
            let b = env.step(&a).unwrap();
            rewards.extend(b.reward.iter().map(|r| r.to_bits()));
            ends.extend(b.ended.iter().map(|e| (e.env, e.episode_return.to_bits())));
        }
        let r = env.rollout(&a, 30).unwrap();
        rewards.extend(r.reward_sum.iter().map(|r| r.to_bits()));
        let states: Vec<u32> = bytemuck::cast_slice(&env.states()).to_vec();
        (states, rewards, ends)
    };
    let (lanes, scalar) = (run(false), run(true));
    assert!(!scalar.2.is_empty(), "the flights end and reset");
    assert_eq!(lanes.1, scalar.1, "rewards");
    assert_eq!(lanes.2, scalar.2, "episode ends");
    assert_eq!(lanes.0, scalar.0, "states");
}

/// The particle filter's `poly_exp4`, `poly_ln`, `poly_sincos_turn` and `rng_normal_pair`
/// (`shaders/sysid/fmath.wgsl`) against their Rust twins in `sysid::fmath`: the same bits on a
/// software adapter (IEEE operations, no contraction), within 4 f32 steps on a GPU.
#[test]
fn the_shader_exp_ln_sincos_and_normals_are_the_rust_twin_s() {
    use paramix::engine::rng::RngKey;
    use paramix::sysid::fmath;
    let ctx = gpu_or_skip!();
    let n = 8192usize;
    // exp over [−100, 100] (clamped outside [−87, 88]); ln over positive normals from
    // 2^-126 to 2^127 and over (0, 1]; the turn over [0, 1).
    let input: Vec<[f32; 4]> = (0..n)
        .map(|i| {
            let f = i as f32 / n as f32;
            let ln_arg = if i % 2 == 0 {
                f32::from_bits(0x0080_0000 + (i as u32) * ((0x7f7f_ffff - 0x0080_0000) / n as u32))
            } else {
                (i + 1) as f32 / n as f32
            };
            [-100.0 + 200.0 * f, ln_arg, f, 0.0]
        })
        .collect();
    let src = format!(
        "{}\n{}\n@group(0) @binding(0) var<storage, read> args: array<vec4<f32>>;\n\
         @group(0) @binding(1) var<storage, read_write> out: array<f32>;\n\
         @compute @workgroup_size(64) fn main(@builtin(global_invocation_id) g: vec3<u32>) {{\n\
           let v = args[g.x];\n\
           out[g.x * 6u] = poly_exp4(vec4<f32>(v.x)).x;\n\
           out[g.x * 6u + 1u] = poly_ln(v.y);\n\
           let sc = poly_sincos_turn(v.z);\n\
           out[g.x * 6u + 2u] = sc.x;\n\
           out[g.x * 6u + 3u] = sc.y;\n\
           let z = rng_normal_pair(RngKey(5u, 0u, g.x, 2u), g.x * 3u);\n\
           out[g.x * 6u + 4u] = z.x;\n\
           out[g.x * 6u + 5u] = z.y;\n}}",
        shader::COMMON.text,
        paramix::sysid::fmath::WGSL.text
    );
    let got: Vec<f32> = bytemuck::pod_collect_to_vec(&run_kernel(
        &ctx,
        "fmath",
        &src,
        Some(bytemuck::cast_slice(input.as_slice())),
        n as u32,
        n as u64 * 24,
    ));
    for (i, v) in input.iter().enumerate() {
        let (s, c) = fmath::sincos_turn(v[2]);
        let (z0, z1) = fmath::normal_pair(&RngKey::new(5, i as u32, 2), i as u32 * 3);
        let want = [fmath::exp(v[0]), fmath::ln(v[1]), s, c, z0, z1];
        for (j, w) in want.iter().enumerate() {
            assert_twin_bits(&ctx, got[6 * i + j], *w, || {
                format!("input {i} ({v:?}) output {j}")
            });
        }
    }
}

/// A shader's value against its twin's: the same bits on a software adapter (IEEE
/// operations, no contraction), within 4 f32 steps on a GPU (near zero, within 4e-7: the bit
/// distance is measured within one sign).
fn assert_twin_bits(ctx: &GpuContext, got: f32, want: f32, what: impl Fn() -> String) {
    let steps = (got.to_bits() as i64 - want.to_bits() as i64).abs();
    let max_steps = if ctx.summary.is_software() { 0 } else { 4 };
    assert!(
        steps <= max_steps || (got - want).abs() <= 1e-7 * max_steps as f32,
        "{}: shader {got:e}, twin {want:e}",
        what()
    );
}

/// The assist env's `trig_of` (`shaders/envs/assist/arm.wgsl`) against its Rust twin
/// `assist::model::cos_sin`: the same bits on a software adapter, within 4 f32 steps on a
/// GPU, over ±100 rad.
#[test]
fn the_assist_shader_cosine_and_sine_are_the_rust_twin_s() {
    use paramix::envs::assist::{model, Assist, AssistConfig};
    let ctx = gpu_or_skip!();
    let n = 16384usize;
    let input: Vec<[f32; 4]> = (0..n)
        .map(|i| {
            let f = i as f32 / n as f32;
            [-100.0 + 200.0 * f, -4.0 + 8.0 * f, 1e-4 * f, -7.0 * f]
        })
        .collect();
    let assist = Assist::new(AssistConfig::default()).unwrap();
    let src = format!(
        "{}\n{}\n{}\n@group(0) @binding(0) var<storage, read> args: array<vec4<f32>>;\n\
         @group(0) @binding(1) var<storage, read_write> out: array<vec4<f32>>;\n\
         @compute @workgroup_size(64) fn main(@builtin(global_invocation_id) g: vec3<u32>) {{\n\
           let t = trig_of(args[g.x]);\n\
           out[2u * g.x] = t.c;\n\
           out[2u * g.x + 1u] = t.s;\n}}",
        assist.wgsl_consts(),
        shader::COMMON.text,
        paramix::envs::assist::ARM.text
    );
    let got: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&run_kernel(
        &ctx,
        "assist trig",
        &src,
        Some(bytemuck::cast_slice(input.as_slice())),
        n as u32,
        n as u64 * 32,
    ));
    for (i, v) in input.iter().enumerate() {
        let want = model::Trig::of((*v).into());
        for j in 0..4 {
            for (g, w) in [(got[2 * i][j], want.c[j]), (got[2 * i + 1][j], want.s[j])] {
                assert_twin_bits(&ctx, g, w, || format!("angle {}", v[j]));
            }
        }
    }
}
