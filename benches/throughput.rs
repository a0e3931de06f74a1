//! Env-steps/s of each env on the wgpu adapter and on the CPU reference (rayon), for
//! N ∈ {1 Ki, 16 Ki, 256 Ki, 1 Mi}, one step per dispatch and K = 100 steps per dispatch,
//! with the env's default action held (the nominal gains for the octorotor; one assist step
//! is one 0.1 s step with its 5 sub-steps). Each iteration includes the dispatch, the wait
//! and the readback of the per-env results.
//!
//! The `octorotor-measure` group repeats the octorotor at 16 Ki and 256 Ki envs with every
//! control step's 24 measurement signals recorded (the cost of measuring).
//!
//! The `octorotor-sysid` group prices online identification: the octorotor recording its
//! measurements with the UKF kernel updating on them after every dispatch (256 Ki envs,
//! K = 100) beside the plain env and the UKF fused into the step kernel (`ukf-fused`: no
//! recording, no second kernel), both on rotor speeds with the σ = 2 rad/s sensor noise the
//! filters assume, the particle filter (128 particles per env and rotor) at
//! 8 Ki envs (its clouds take 100 MB there, within one 128 MiB binding), and the UKF's Rust twin on the CPU runner.
//!
//! The `assist-sysid` group does the same for the assist env in co-optimisation mode (the
//! scripted robot, general impairments, 16 Ki envs, K = 100, every step's 13 signals with the
//! pose tracker's noise): the plain env, the env recording its rows, the recording env with
//! the assist UKF's kernel updating on them after every dispatch, and the UKF fused into the
//! step kernel (`ukf-fused`: no recording, no second kernel).
//!
//! `cargo bench --bench throughput` (set PARAMIX_ADAPTER to pick the adapter).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

use paramix::app::bench::{bench_env, BenchFilter, BenchSpec};
use paramix::envs::assist::{Assist, AssistConfig, Impairment, Mode, Scripted};
use paramix::envs::octorotor::{Decision, OctoConfig};
use paramix::sysid::assist::model::AssistNoise;
use paramix::sysid::assist::ukf::{AssistUkf, AssistUkfConfig};
use paramix::sysid::octorotor::model::SensorNoise;
use paramix::sysid::octorotor::pf::{Pf, PfConfig};
use paramix::sysid::octorotor::ukf::{Ukf, UkfConfig};
use paramix::sysid::Estimator;
use paramix::{Backend, EnvConfig, EnvName, GpuContext, RunnerOptions, VecEnv};

const SIZES: [usize; 4] = [1 << 10, 1 << 14, 1 << 18, 1 << 20];
const KS: [u32; 2] = [1, 100];
/// The CPU reference runs at a few M env-steps/s: cap one iteration's work so a sample
/// stays near a second (the K = 100 figures at large N use K = 10 there, named as such).
const CPU_MAX_STEPS_PER_ITER: usize = 16 << 20;

fn backends() -> Vec<(&'static str, Backend)> {
    let mut backends = vec![("cpu", Backend::Cpu)];
    match GpuContext::from_env() {
        Ok(ctx) => {
            eprintln!("wgpu adapter: {}", ctx.summary);
            backends.insert(0, ("wgpu", Backend::Wgpu(ctx)));
        }
        Err(e) => eprintln!("no wgpu adapter, CPU only: {e}"),
    }
    backends
}

/// One criterion group for `env` over `sizes`; `cpu_cap` caps the CPU reference's steps per
/// iteration; `measure` records the env's measurement signals at every inner step.
fn group(c: &mut Criterion, env_name: EnvName, cpu_cap: usize, sizes: &[usize], measure: bool) {
    let title = if measure {
        format!("{}-measure", env_name.as_str())
    } else {
        env_name.as_str().to_string()
    };
    let mut group = c.benchmark_group(title);
    group.sample_size(10);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(4));
    for (name, backend) in &backends() {
        for &n in sizes {
            let mut done = Vec::new();
            for &k_wanted in &KS {
                let mut k = k_wanted;
                if *name == "cpu" {
                    while k > 1 && n * k as usize > cpu_cap {
                        k /= 10;
                    }
                }
                // A capped K can fall onto one already measured (assist at 1 Mi on the CPU).
                if done.contains(&k) {
                    continue;
                }
                done.push(k);
                let spec = BenchSpec {
                    env: env_name,
                    envs: n,
                    steps: k as u64,
                    steps_per_dispatch: k,
                    // Octorotor-only settings (the assist env keeps its 5 sub-steps).
                    substeps: OctoConfig::default().substeps,
                    motor_substeps: OctoConfig::default().motor_substeps,
                    measure,
                    filter: BenchFilter::None,
                };
                let mut env = match bench_env(&spec, backend) {
                    Ok((e, _)) => e,
                    Err(e) => {
                        eprintln!("skip {} {name} N={n}: {e}", env_name.as_str());
                        continue;
                    }
                };
                let actions = env.spec().action_default.repeat(n);
                env.reset(0).expect("reset");
                group.throughput(Throughput::Elements((n * k as usize) as u64));
                group.bench_with_input(BenchmarkId::new(format!("{name}/K={k}"), n), &n, |b, _| {
                    b.iter(|| env.rollout(&actions, k).expect("rollout"))
                });
            }
        }
    }
    group.finish();
}

fn octorotor(c: &mut Criterion) {
    group(c, EnvName::Octorotor, CPU_MAX_STEPS_PER_ITER, &SIZES, false);
}

fn octorotor_measure(c: &mut Criterion) {
    group(
        c,
        EnvName::Octorotor,
        CPU_MAX_STEPS_PER_ITER,
        &SIZES[1..3],
        true,
    );
}

/// The assist CPU twin is ~5× slower per step than the octorotor's: a quarter of the cap.
fn assist(c: &mut Criterion) {
    group(
        c,
        EnvName::Assist,
        CPU_MAX_STEPS_PER_ITER / 4,
        &SIZES,
        false,
    );
}

/// Which filter rides along in `octorotor-sysid`.
#[derive(Clone, Copy)]
enum Filter {
    None,
    Ukf,
    /// The UKF inside the step kernel.
    UkfFused,
    Pf(u32),
}

fn octorotor_sysid(c: &mut Criterion) {
    let mut group = c.benchmark_group("octorotor-sysid");
    group.sample_size(10);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(4));
    let noise = SensorNoise {
        w: 2.0,
        v: 0.0,
        i: 0.0,
    };
    let cfg = OctoConfig {
        decision: Decision::Every(1),
        ..OctoConfig::default()
    };
    let mut runs: Vec<(&str, Backend, usize, u32, Filter)> = Vec::new();
    for (name, backend) in backends() {
        if name == "wgpu" {
            runs.push(("wgpu/plain", backend.clone(), 1 << 18, 100, Filter::None));
            runs.push(("wgpu/ukf", backend.clone(), 1 << 18, 100, Filter::Ukf));
            runs.push((
                "wgpu/ukf-fused",
                backend.clone(),
                1 << 18,
                100,
                Filter::UkfFused,
            ));
            runs.push(("wgpu/plain", backend.clone(), 1 << 13, 100, Filter::None));
            runs.push(("wgpu/pf128", backend.clone(), 1 << 13, 100, Filter::Pf(128)));
        } else {
            runs.push(("cpu/plain", backend.clone(), 1 << 14, 10, Filter::None));
            runs.push(("cpu/ukf", backend.clone(), 1 << 14, 10, Filter::Ukf));
        }
    }
    for (name, backend, n, k, filter) in runs {
        // The filters see the sensors they assume (σ_ω = 2 rad/s): the recorded rows (or
        // the fused filter's) carry that noise, drawn in the step kernel.
        let opts = match filter {
            Filter::None => Ok(RunnerOptions::default()),
            Filter::UkfFused => {
                Ukf::fused_filter(&cfg, &UkfConfig::default(), noise).map(|f| RunnerOptions {
                    filter: Some(f),
                    measure_sigma: noise.measure_sigma(),
                    ..RunnerOptions::default()
                })
            }
            Filter::Ukf | Filter::Pf(_) => Ok(RunnerOptions {
                measure_steps: k as usize,
                measure_sigma: noise.measure_sigma(),
                ..RunnerOptions::default()
            }),
        };
        let made = opts.and_then(|o| EnvConfig::Octorotor(cfg.clone()).make(n, &backend, o));
        let mut env: Box<dyn VecEnv> = match made {
            Ok(e) => e,
            Err(e) => {
                eprintln!("skip octorotor-sysid {name} N={n}: {e}");
                continue;
            }
        };
        env.reset(0).expect("reset");
        let mut est: Option<Box<dyn Estimator>> = match filter {
            Filter::None => None,
            Filter::Ukf | Filter::UkfFused => Some(Box::new(
                Ukf::new(env.as_mut(), &cfg, UkfConfig::default(), noise).expect("ukf"),
            )),
            Filter::Pf(p) => {
                let pcfg = PfConfig {
                    particles: p,
                    ..PfConfig::default()
                };
                match Pf::new(env.as_mut(), &cfg, pcfg, noise, 0, 0) {
                    Ok(f) => Some(Box::new(f)),
                    Err(e) => {
                        eprintln!("skip octorotor-sysid {name} N={n}: {e}");
                        continue;
                    }
                }
            }
        };
        let actions = env.spec().action_default.repeat(n);
        group.throughput(Throughput::Elements((n * k as usize) as u64));
        group.bench_with_input(BenchmarkId::new(format!("{name}/K={k}"), n), &n, |b, _| {
            b.iter(|| {
                // The rollout's readback waits for the previous iteration's filter too.
                env.rollout(&actions, k).expect("rollout");
                if let Some(f) = est.as_mut() {
                    f.update(env.as_mut(), k as usize).expect("filter update");
                }
            })
        });
    }
    group.finish();
}

fn assist_sysid(c: &mut Criterion) {
    let mut group = c.benchmark_group("assist-sysid");
    group.sample_size(10);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(4));
    let noise = AssistNoise::default();
    let cfg = AssistConfig {
        mode: Mode::CoOptimisation,
        scripted: Some(Scripted::default()),
        ..AssistConfig::default().with_impairment(Impairment::General)
    };
    let (n, k) = (1 << 14, 100u32);
    for (name, backend) in backends() {
        if name != "wgpu" {
            continue;
        }
        let consts = Assist::new(cfg.clone()).expect("assist").consts;
        let ukf_cfg = AssistUkfConfig::default();
        // (name, rows recorded, a UKF, fused into the step kernel)
        for (run, record, ukf, fused) in [
            ("plain", false, false, false),
            ("recorded", true, false, false),
            ("ukf", true, true, false),
            ("ukf-fused", false, true, true),
        ] {
            let opts = RunnerOptions {
                measure_steps: if record { k as usize } else { 0 },
                measure_sigma: if record || fused {
                    noise.measure_sigma()
                } else {
                    Vec::new()
                },
                filter: fused
                    .then(|| AssistUkf::fused_filter(&consts, &ukf_cfg, noise).expect("fused ukf")),
                ..RunnerOptions::default()
            };
            let mut env = match EnvConfig::Assist(cfg.clone()).make(n, &backend, opts) {
                Ok(e) => e,
                Err(e) => {
                    eprintln!("skip assist-sysid {run} N={n}: {e}");
                    continue;
                }
            };
            env.reset(0).expect("reset");
            let mut est: Option<Box<dyn Estimator>> = ukf.then(|| {
                Box::new(
                    AssistUkf::new(env.as_mut(), consts, ukf_cfg.clone(), noise)
                        .expect("assist ukf"),
                ) as Box<dyn Estimator>
            });
            let actions = env.spec().action_default.repeat(n);
            group.throughput(Throughput::Elements((n * k as usize) as u64));
            group.bench_with_input(
                BenchmarkId::new(format!("{name}/{run}/K={k}"), n),
                &n,
                |b, _| {
                    b.iter(|| {
                        env.rollout(&actions, k).expect("rollout");
                        if let Some(f) = est.as_mut() {
                            f.update(env.as_mut(), k as usize).expect("filter update");
                        }
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(
    benches,
    octorotor,
    octorotor_measure,
    assist,
    octorotor_sysid,
    assist_sysid
);
criterion_main!(benches);
