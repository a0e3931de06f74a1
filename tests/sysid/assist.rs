//! The assist filters: the UKF and the particle filter on the human arm's impairments
//! (kernels against their twins, the accuracy targets, bad input, the CLI).

use paramix::app::identify::{identify, Identification, IdentifySpec};
use paramix::envs::assist::model::Consts;
use paramix::envs::assist::model::MEASURE_DIM;
use paramix::envs::assist::Scripted;
use paramix::envs::assist::{Assist, AssistConfig, Impairment, Mode};
use paramix::envs::EnvName;
use paramix::sysid::assist::model::{predict, ModelConsts};
use paramix::sysid::assist::model::{AssistFilterModel, AssistNoise};
use paramix::sysid::assist::pf::{AssistPf, AssistPfConfig, MAX_PARTICLES};
use paramix::sysid::assist::ukf::row::LANE_FLOATS;
use paramix::sysid::assist::ukf::{AssistUkf, AssistUkfConfig};
use paramix::sysid::{Estimator, Method};
use paramix::{Backend, CpuRunner, GpuRunner, RunnerOptions, VecEnv};

use crate::common::{json_line, paramix as run_cli, stderr};
use crate::gpu_or_skip;

fn spec(envs: usize, seconds: f32) -> IdentifySpec {
    IdentifySpec {
        env: EnvName::Assist,
        methods: vec![Method::Ukf, Method::Noisy],
        envs,
        seconds,
        oracle_sigma: 0.1,
        ..IdentifySpec::default()
    }
}

/// The targets: RMSE 0.03 for strength and limit scale, 0.75° per tremor.
fn targets() -> [(&'static str, f32); 5] {
    let tremor = 0.75f32.to_radians();
    [
        ("strength", 0.03),
        ("limit_scale", 0.03),
        ("tremor1", tremor),
        ("tremor2", tremor),
        ("tremor3", tremor),
    ]
}

fn rmse(id: &Identification, run: usize, name: &str) -> f32 {
    id.runs[run].summary.params[name].rmse
}

/// The filter's measurement model is the env's own step: replayed from the true pose
/// with the true ξ, it reproduces every noiseless measured (q, q̇) of steps without
/// contact (robot at home, human driven by constant commands into its limits).
#[test]
fn the_filter_model_replays_the_env_step() {
    let cfg = AssistConfig {
        mode: Mode::CoOptimisation,
        ..AssistConfig::default().with_impairment(Impairment::General)
    };
    let model = Assist::new(cfg).unwrap();
    let c = model.consts;
    let n = 64;
    let opts = RunnerOptions {
        measure_steps: 1,
        ..RunnerOptions::default()
    };
    let mut env = CpuRunner::new(model, n, opts).unwrap();
    env.reset(5).unwrap();
    let p = env.spec().num_params();
    let xi = env.xi().unwrap();
    let k = ModelConsts::new(&AssistFilterModel::default(), c.dt, &AssistNoise::default());
    let mut prev: Vec<[f32; 3]> = vec![c.rest.into(); n];
    let mut checked = 0;
    for step in 0..60u32 {
        let s = if (step / 15) % 2 == 0 { 0.7 } else { -0.9 };
        let a = [0.0, 0.0, 0.0, 0.0, s, -s, s];
        env.rollout(&a.repeat(n), 1).unwrap();
        let m = env.measurements().unwrap();
        for e in 0..n {
            let r = &m[e * MEASURE_DIM..(e + 1) * MEASURE_DIM];
            let x = std::array::from_fn(|j| xi[e * p + j]);
            let sign = if step % 2 == 0 { 1.0 } else { -1.0 };
            let t0 = c.human_trig(prev[e].into());
            let y = predict(
                &c,
                &k,
                x,
                prev[e].into(),
                &t0,
                [r[6], r[7], r[8]].into(),
                sign,
            );
            if r[9] == 0.0 {
                for j in 0..6 {
                    let tol = if j < 3 { 1e-6 } else { 1e-5 };
                    assert!(
                        (y[j] - r[j]).abs() < tol,
                        "env {e} step {step} signal {j}: {} vs {}",
                        y[j],
                        r[j]
                    );
                }
                checked += 1;
            }
            prev[e] = [r[0], r[1], r[2]];
        }
    }
    assert!(checked > 60 * n * 9 / 10, "{checked} contact-free rows");
}

/// Co-optimisation, general impairments, 1000 envs, 20 s, pose noise 0.5°: strength
/// and limit scale within RMSE 0.03, each tremor amplitude within 0.75° — three times
/// better than the study's own estimator — while the noisy oracle (σ 0.1) is far off.
/// On a CPU batch the filter is the kernel's Rust twin.
#[test]
fn ukf_meets_the_assist_accuracy_targets() {
    meets_the_targets(&identify(&spec(1000, 20.0), &Backend::Cpu, false).unwrap());
}

/// The same on a wgpu batch, where the filter is the kernel on the batch's device.
#[test]
fn ukf_kernel_meets_the_assist_accuracy_targets() {
    let ctx = gpu_or_skip!();
    let id = identify(&spec(1000, 20.0), &Backend::Wgpu(ctx), false).unwrap();
    assert_ne!(id.runs[0].summary.adapter, "cpu");
    meets_the_targets(&id);
}

fn meets_the_targets(id: &Identification) {
    for (name, band) in targets() {
        let (ukf, noisy) = (rmse(id, 0, name), rmse(id, 1, name));
        assert!(ukf <= band, "{name}: UKF RMSE {ukf} > {band}");
        assert!(noisy > 2.0 * band, "{name}: noisy oracle RMSE {noisy}");
    }
    // Every env's commands reached some limit (the excitation sweeps the range), so
    // no env is in limit scale's unobservable situation.
    assert_eq!(id.runs[0].summary.observability["limit_scale"].envs_in, 0);
}

/// A wgpu batch of `n` envs (co-optimisation, general impairments, scripted robot, one
/// episode longer than the run) recording 10 rows per dispatch.
fn assist_gpu_batch(
    ctx: std::sync::Arc<paramix::GpuContext>,
    n: usize,
    seed: u64,
) -> (GpuRunner<Assist>, Consts) {
    assist_gpu_batch_with(ctx, n, seed, None)
}

/// [`assist_gpu_batch`] with `filter` fused into its step kernel.
fn assist_gpu_batch_with(
    ctx: std::sync::Arc<paramix::GpuContext>,
    n: usize,
    seed: u64,
    filter: Option<paramix::engine::FusedFilter>,
) -> (GpuRunner<Assist>, Consts) {
    let cfg = AssistConfig {
        mode: Mode::CoOptimisation,
        scripted: Some(Scripted::default()),
        episode_steps: 1000,
        ..AssistConfig::default().with_impairment(Impairment::General)
    };
    let model = Assist::new(cfg).unwrap();
    let consts = model.consts;
    let opts = RunnerOptions {
        measure_steps: 10,
        measure_sigma: AssistNoise::default().measure_sigma(),
        // Several chunks: every chunk's rows, lanes and reset flags are bound apart.
        max_chunk_envs: Some(48),
        filter,
        ..RunnerOptions::default()
    };
    let mut env = GpuRunner::new(ctx, model, n, opts).unwrap();
    env.reset(seed).unwrap();
    (env, consts)
}

/// `dispatches` × 10 steps, the human's targets driven by square waves (full speed, held
/// for 1–3 dispatches by env and joint, so they reach and leave their limits), each
/// filter updated after each dispatch.
fn drive(env: &mut dyn VecEnv, filters: &mut [&mut dyn Estimator], dispatches: u32) {
    let n = env.num_envs();
    for d in 0..dispatches {
        let mut a = vec![0.0f32; n * 7];
        for e in 0..n {
            for j in 0..3 {
                let hold = 1 + ((e + 3 * j) % 3) as u32;
                a[e * 7 + 4 + j] = if (d / hold).is_multiple_of(2) {
                    1.0
                } else {
                    -1.0
                };
            }
        }
        env.rollout(&a, 10).unwrap();
        for f in filters.iter_mut() {
            f.update(env, 10).unwrap();
        }
    }
}

/// The largest kernel − twin differences: mean (absolute), P (relative to
/// √(P_aa·P_bb)), and q_prev, l_min (exact: they are measurements and their maximum).
fn kernel_vs_twin(env: &mut dyn VecEnv, dev: &AssistUkf, host: &AssistUkf) -> [f32; 3] {
    let (a, b) = (dev.raw_state(env).unwrap(), host.raw_state(env).unwrap());
    assert_eq!(a.len(), b.len());
    let mut worst = [0.0f32; 3];
    for (x, y) in a.chunks_exact(LANE_FLOATS).zip(b.chunks_exact(LANE_FLOATS)) {
        for f in 0..LANE_FLOATS {
            let d = (x[f] - y[f]).abs();
            let (class, scale) = match f {
                0..5 => (0, 1.0),
                5..30 => {
                    let (r, c) = ((f - 5) / 5, (f - 5) % 5);
                    (1, (y[5 + 6 * r] * y[5 + 6 * c]).sqrt().max(1e-12))
                }
                _ => (2, 1.0),
            };
            worst[class] = worst[class].max(d / scale);
        }
    }
    worst
}

/// The filter did identify (the parity is not comparing two priors): strength within
/// 0.05 RMSE.
fn assert_identified(env: &mut dyn VecEnv, est: &paramix::sysid::Estimate) {
    let xi = env.xi().unwrap();
    let p = env.spec().num_params();
    let se: f32 = (0..est.n)
        .map(|e| (est.row(e)[0] - xi[e * p]).powi(2))
        .sum();
    let rmse = (se / est.n as f32).sqrt();
    assert!(rmse < 0.05, "strength RMSE {rmse}");
}

/// The kernel and its Rust twin (`AssistUkf::on_host`) on the same recorded rows of a
/// wgpu batch (three chunks) agree lane for lane, before and after resetting lanes in
/// several chunks; same seed, same estimates. Measured: mean within 5.0e-5, P within
/// 4.7e-4 of its scale (128 envs × 200 rows); the tolerances leave about 2× room.
#[test]
fn ukf_kernel_matches_its_rust_twin() {
    kernel_and_twin_agree(false);
}

/// The same with the UKF fused into the batch's step kernel (it filters the rows as the
/// envs take them; the twin reads the same rows recorded).
#[test]
fn the_fused_ukf_matches_its_rust_twin() {
    kernel_and_twin_agree(true);
}

fn kernel_and_twin_agree(fused: bool) {
    let ctx = gpu_or_skip!();
    let n = 128;
    let (cfg, noise) = (AssistUkfConfig::default(), AssistNoise::default());
    let batch = |seed| {
        let consts = Assist::new(AssistConfig::default()).unwrap().consts;
        let filter = fused.then(|| AssistUkf::fused_filter(&consts, &cfg, noise).unwrap());
        assist_gpu_batch_with(ctx.clone(), n, seed, filter)
    };
    let (mut env, consts) = batch(11);
    let mut dev = AssistUkf::new(&mut env, consts, cfg.clone(), noise).unwrap();
    let mut host = AssistUkf::on_host(&mut env, consts, cfg.clone(), noise).unwrap();
    assert!(dev.on_device() && !host.on_device());
    assert_eq!(dev.is_fused(), fused);
    drive(&mut env, &mut [&mut dev, &mut host], 20);
    let worst = kernel_vs_twin(&mut env, &dev, &host);
    eprintln!(
        "kernel (fused: {fused}) vs twin: mean {:.2e}, P (relative) {:.2e}, rest {:.2e}",
        worst[0], worst[1], worst[2]
    );
    assert!(
        worst[0] <= 1e-4 && worst[1] <= 1e-3 && worst[2] == 0.0,
        "{worst:?}"
    );
    let (ea, eb) = (
        dev.estimate(&mut env).unwrap(),
        host.estimate(&mut env).unwrap(),
    );
    assert_eq!(ea.names, eb.names);
    assert_identified(&mut env, &ea);
    // Same seed, same estimates.
    let (mut again, _) = batch(11);
    let mut dev2 = AssistUkf::new(&mut again, consts, cfg.clone(), noise).unwrap();
    drive(&mut again, &mut [&mut dev2], 20);
    assert_eq!(ea, dev2.estimate(&mut again).unwrap());
    // Lanes reset in the first, second and last chunk go back to the prior and agree
    // again after more rows.
    let reset = [0, 47, 48, 127];
    for f in [&mut dev, &mut host] {
        f.reset(&reset).unwrap();
    }
    let prior = host.estimate(&mut env).unwrap();
    let now = dev.estimate(&mut env).unwrap();
    for &e in &reset {
        assert_eq!(now.row(e), prior.row(e), "env {e}");
    }
    assert_eq!(now.row(1), ea.row(1));
    drive(&mut env, &mut [&mut dev, &mut host], 5);
    let worst = kernel_vs_twin(&mut env, &dev, &host);
    assert!(
        worst[0] <= 1e-4 && worst[1] <= 1e-3 && worst[2] == 0.0,
        "{worst:?}"
    );
    if fused {
        // A filter of other settings than the batch fuses is refused by name.
        let other = AssistUkfConfig {
            scaling: paramix::sysid::unscented::Scaling {
                alpha: 0.5,
                ..cfg.scaling
            },
            ..cfg
        };
        let e = AssistUkf::new(&mut env, consts, other, noise)
            .err()
            .expect("other settings")
            .to_string();
        assert!(e.contains("other settings"), "{e}");
    }
}

/// The kernel refuses a batch that records no measurements, and more rows than the
/// batch records, by name.
#[test]
fn the_ukf_kernel_refuses_a_batch_without_its_rows() {
    let ctx = gpu_or_skip!();
    let model = Assist::new(AssistConfig::default()).unwrap();
    let consts = model.consts;
    let mut env = GpuRunner::new(ctx.clone(), model, 4, RunnerOptions::default()).unwrap();
    env.reset(0).unwrap();
    let e = AssistUkf::new(
        &mut env,
        consts,
        AssistUkfConfig::default(),
        AssistNoise::default(),
    )
    .err()
    .expect("no measurements")
    .to_string();
    assert!(e.contains("measure_steps"), "{e}");
    let (mut env, consts) = assist_gpu_batch(ctx, 4, 0);
    let mut f = AssistUkf::new(
        &mut env,
        consts,
        AssistUkfConfig::default(),
        AssistNoise::default(),
    )
    .unwrap();
    let e = f.update(&mut env, 11).unwrap_err().to_string();
    assert!(e.contains("fewer than the 11"), "{e}");
}

/// With a small excitation a third of the envs never command a joint to its limit:
/// there limit scale is not seen, and the filter says so (its std stays near the
/// prior's) while it is exact elsewhere. Same seed, same estimates.
#[test]
fn limit_scale_is_unobservable_until_a_limit_is_reached() {
    let s = IdentifySpec {
        methods: vec![Method::Ukf],
        excitation_amp: 0.2,
        ..spec(300, 10.0)
    };
    let id = identify(&s, &Backend::Cpu, false).unwrap();
    let o = &id.runs[0].summary.observability["limit_scale"];
    assert!(o.envs_in >= 30 && o.envs_in <= 270, "{o:?}");
    let (ri, ro) = (o.rmse_in.unwrap(), o.rmse_out.unwrap());
    let (si, so) = (o.std_in.unwrap(), o.std_out.unwrap());
    assert!(ri > 5.0 * ro && ro < 0.02, "{o:?}");
    assert!(si > 5.0 * so, "{o:?}");
    let again = identify(&s, &Backend::Cpu, false).unwrap();
    assert_eq!(
        id.runs[0].estimates.last().unwrap(),
        again.runs[0].estimates.last().unwrap()
    );
}

/// The particle filter on the same model and envs as the UKF: it identifies every
/// parameter, if more coarsely (it is measured beside the UKF in docs/sysid.md), and is
/// far better than the noisy oracle; same seed, same estimates. On a CPU batch the
/// filter is the kernel's Rust twin.
#[test]
fn pf_identifies_the_impairments_beside_the_ukf() {
    pf_meets_its_bounds(&Backend::Cpu);
}

/// The same on a wgpu batch, where the filter is the kernel on the batch's device.
#[test]
fn pf_kernel_identifies_the_impairments_beside_the_ukf() {
    let ctx = gpu_or_skip!();
    pf_meets_its_bounds(&Backend::Wgpu(ctx));
}

fn pf_meets_its_bounds(backend: &Backend) {
    let s = IdentifySpec {
        methods: vec![Method::Pf, Method::Ukf, Method::Noisy],
        ..spec(200, 10.0)
    };
    let id = identify(&s, backend, false).unwrap();
    for (name, band) in targets() {
        let (pf, ukf, noisy) = (rmse(&id, 0, name), rmse(&id, 1, name), rmse(&id, 2, name));
        assert!(pf <= 2.0 * band, "{name}: PF RMSE {pf} (UKF {ukf})");
        assert!(noisy > 2.0 * pf, "{name}: PF {pf} vs noisy oracle {noisy}");
    }
    // Its reported std is a spread, not a constant.
    let est = id.runs[0].estimates.last().unwrap();
    assert!(est.std.iter().all(|s| s.is_finite() && *s > 0.0));
    let again = identify(
        &IdentifySpec {
            methods: vec![Method::Pf],
            ..s
        },
        backend,
        false,
    )
    .unwrap();
    assert_eq!(est, again.runs[0].estimates.last().unwrap());
}

/// Per env, whether the kernel's and the twin's estimates agree: every parameter within
/// `tol` (strength, limit scale, tremor rad).
fn pf_agreement(a: &paramix::sysid::Estimate, b: &paramix::sysid::Estimate) -> Vec<f32> {
    (0..a.n)
        .map(|e| {
            (0..5)
                .map(|j| (a.row(e)[j] - b.row(e)[j]).abs() / PF_TOL[j])
                .fold(0.0, f32::max)
        })
        .collect()
}

/// The parity tolerance per parameter: 0.005 on strength and limit scale, 0.05° on the
/// tremors (a sixth of the UKF's RMSE targets or less).
const PF_TOL: [f32; 5] = [0.005, 0.005, 8.7e-4, 8.7e-4, 8.7e-4];

fn pf_parity(dev: &mut AssistPf, host: &mut AssistPf, env: &mut dyn VecEnv, what: &str) {
    let (a, b) = (dev.estimate(env).unwrap(), host.estimate(env).unwrap());
    let d = pf_agreement(&a, &b);
    let close = d.iter().filter(|&&x| x <= 1.0).count();
    let worst = d.iter().cloned().fold(0.0, f32::max);
    eprintln!(
        "pf parity {what}: {close} of {} envs within tolerance; worst {worst:.2} × it",
        d.len()
    );
    assert!(
        close as f32 >= 0.65 * d.len() as f32 && worst <= 80.0,
        "{what}: {close} of {} envs agree; worst {worst} × the tolerance",
        d.len()
    );
}

/// The kernel and its Rust twin (`AssistPf::on_host`) on the same recorded rows of a
/// wgpu batch (three chunks): the same draws and operations, but Mesa's compiler
/// reassociates and contracts the kernel's arithmetic, and a resampling that flips on a
/// last bit moves that env's cloud, more of them the more rows. So: at least 65 % of
/// the envs agree within [`PF_TOL`], and none is off by more than 80 times it, before
/// and after resetting envs in several chunks (a reset env is back at the prior, to
/// rounding); measured (64 particles) 107 of 128 after 200 rows, the worst 27.7 ×, and
/// 93 of 128, the worst 48.4 ×, after a reset and 50 rows more. Same seed, same
/// estimates: the kernel twice, the twin twice.
#[test]
fn pf_kernel_matches_its_rust_twin() {
    let ctx = gpu_or_skip!();
    let n = 128;
    let (mut env, consts) = assist_gpu_batch(ctx.clone(), n, 11);
    let (cfg, noise) = (
        AssistPfConfig {
            particles: 64,
            ..AssistPfConfig::default()
        },
        AssistNoise::default(),
    );
    let mut dev = AssistPf::new(&mut env, consts, cfg.clone(), noise, 5, 0).unwrap();
    let mut host = AssistPf::on_host(&mut env, consts, cfg.clone(), noise, 5, 0).unwrap();
    assert!(dev.on_device() && !host.on_device());
    let prior = host.estimate(&mut env).unwrap();
    let d = pf_agreement(&dev.estimate(&mut env).unwrap(), &prior);
    assert!(d.iter().all(|&x| x < 1e-3), "prior: {d:?}");
    drive(&mut env, &mut [&mut dev, &mut host], 20);
    pf_parity(&mut dev, &mut host, &mut env, "after 200 rows");
    let (ea, eb) = (
        dev.estimate(&mut env).unwrap(),
        host.estimate(&mut env).unwrap(),
    );
    assert_identified(&mut env, &ea);
    // Same seed, same estimates.
    let (mut again, _) = assist_gpu_batch(ctx, n, 11);
    let mut dev2 = AssistPf::new(&mut again, consts, cfg.clone(), noise, 5, 0).unwrap();
    let mut host2 = AssistPf::on_host(&mut again, consts, cfg, noise, 5, 0).unwrap();
    drive(&mut again, &mut [&mut dev2, &mut host2], 20);
    assert_eq!(ea, dev2.estimate(&mut again).unwrap());
    assert_eq!(eb, host2.estimate(&mut again).unwrap());
    // Envs reset in the first, second and last chunk go back to the prior (their draws
    // keyed by the rows consumed, the same on both sides), and agree again after more
    // rows; the others are untouched.
    let reset = [0, 47, 48, 127];
    for f in [&mut dev, &mut host] {
        f.reset(&reset).unwrap();
    }
    let (now, then) = (
        dev.estimate(&mut env).unwrap(),
        host.estimate(&mut env).unwrap(),
    );
    let d = pf_agreement(&now, &then);
    for &e in &reset {
        assert!(d[e] < 1e-3, "env {e}: {}", d[e]);
        assert!(
            (now.row(e)[0] - 0.66).abs() < 0.15,
            "env {e}: {:?}",
            now.row(e)
        );
    }
    assert_eq!(now.row(1), ea.row(1));
    drive(&mut env, &mut [&mut dev, &mut host], 5);
    pf_parity(&mut dev, &mut host, &mut env, "after a reset and 50 rows");
}

/// A cloud the kernel cannot hold (in one buffer of the adapter for a chunk; on a
/// software adapter, in the loop trips its limiter allows a tempering stage) is refused
/// by name, as is one beyond the filter's stream layout on any backend.
#[test]
fn pf_particle_counts_beyond_the_kernel_are_refused() {
    let ctx = gpu_or_skip!();
    let p = MAX_PARTICLES;
    // Envs whose clouds (two copies of five f32 a particle) overflow one binding.
    let envs = (ctx.max_binding_bytes() / (40 * p as u64) + 1) as usize;
    let model = Assist::new(AssistConfig {
        mode: Mode::CoOptimisation,
        ..AssistConfig::default()
    })
    .unwrap();
    let consts = model.consts;
    let opts = RunnerOptions {
        measure_steps: 1,
        max_chunk_envs: Some(envs),
        ..RunnerOptions::default()
    };
    let mut env = GpuRunner::new(ctx, model, envs, opts).unwrap();
    let cfg = AssistPfConfig {
        particles: p,
        ..AssistPfConfig::default()
    };
    let noise = AssistNoise::default();
    let e = AssistPf::new(&mut env, consts, cfg.clone(), noise, 0, 0)
        .err()
        .expect("too many particles for the device")
        .to_string();
    assert!(
        e.contains("pf.particles") && e.contains(&format!("{p} particles")),
        "{e}"
    );
    let e = AssistPf::new(
        &mut env,
        consts,
        AssistPfConfig {
            particles: p + 1,
            ..cfg
        },
        noise,
        0,
        0,
    )
    .err()
    .expect("beyond MAX_PARTICLES")
    .to_string();
    assert!(e.contains(&format!("{} particles", p + 1)), "{e}");
}

#[test]
fn bad_assist_identification_input_is_named() {
    let base = spec(4, 1.0);
    let cases: Vec<(IdentifySpec, &str)> = vec![
        (
            IdentifySpec {
                methods: vec![Method::Pf],
                assist_pf: AssistPfConfig {
                    particles: 0,
                    ..AssistPfConfig::default()
                },
                ..base.clone()
            },
            "0 particles",
        ),
        (
            IdentifySpec {
                methods: vec![Method::Pf],
                assist_pf: AssistPfConfig {
                    particles: MAX_PARTICLES + 1,
                    ..AssistPfConfig::default()
                },
                ..base.clone()
            },
            "65537 particles",
        ),
        (
            IdentifySpec {
                methods: vec![Method::Pf],
                assist_pf: AssistPfConfig {
                    discount: 0.2,
                    ..AssistPfConfig::default()
                },
                ..base.clone()
            },
            "pf.discount",
        ),
        (
            IdentifySpec {
                assist_noise: AssistNoise {
                    q: f32::NAN,
                    ..AssistNoise::default()
                },
                ..base.clone()
            },
            "sigma_q",
        ),
        (
            IdentifySpec {
                excitation_flip: 2.0,
                ..base.clone()
            },
            "not a probability",
        ),
        (
            IdentifySpec {
                excitation_amp: -1.0,
                ..base.clone()
            },
            "outside the action range",
        ),
        (
            IdentifySpec {
                faults: vec![paramix::app::identify::parse_fault("3:2@0.5").unwrap()],
                ..base.clone()
            },
            "motor faults",
        ),
    ];
    for (s, what) in cases {
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains(what), "{what}: {e}");
    }
}

#[test]
fn identify_cli_runs_assist_and_refuses_the_other_envs_options() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("id");
    let o = run_cli(&[
        "identify",
        "--env",
        "assist",
        "--backend",
        "cpu",
        "--envs",
        "8",
        "--seconds",
        "2",
        "--method",
        "ukf,oracle",
        "--impairment",
        "tremor",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json_line(&o);
    assert_eq!(v["env"], "assist");
    assert_eq!(v["impairment"], "tremor");
    for p in ["strength", "limit_scale", "tremor1", "tremor2", "tremor3"] {
        assert!(v["params"][p]["rmse"].is_number(), "{p}: {v}");
        assert!(v["observability"][p]["situation"].is_string(), "{p}: {v}");
    }
    let m = std::fs::read_to_string(out.join("measurements_env0.csv")).unwrap();
    let header = m.lines().next().unwrap();
    assert!(
        header.starts_with("time,q_shoulder_pitch") && header.ends_with("command_elbow"),
        "{header}"
    );
    assert_eq!(m.lines().count(), 21, "a header and 20 steps");
    for f in ["convergence_strength.png", "convergence_tremor3.svg"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    for (env, flag, value) in [
        ("assist", "--fault", "3:2@1"),
        ("assist", "--sigma-w", "1"),
        ("octorotor", "--sigma-q", "0.01"),
        ("octorotor", "--excitation-amp", "0.5"),
    ] {
        let o = run_cli(&[
            "identify",
            "--env",
            env,
            "--backend",
            "cpu",
            "--envs",
            "2",
            "--seconds",
            "0.5",
            flag,
            value,
        ]);
        assert!(
            !o.status.success() && stderr(&o).contains(flag),
            "{flag}: {}",
            stderr(&o)
        );
    }
}
