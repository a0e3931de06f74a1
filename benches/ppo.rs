//! PPO benchmarks (feature `learn`): one Adam step (forward + backward + update of both
//! 2×64 MLPs) vs minibatch size on each CPU device, and full train-loop env-steps/s (rollout
//! and GAE and update) vs N on the pendulum, for the CPU-twin runner and the wgpu runner;
//! with `learn-wgpu` also rollout env-steps/s of burn on wgpu with observations through the
//! host vs on the engine's shared device.

#[cfg(feature = "learn")]
mod ppo_bench {
    use std::time::Instant;

    use criterion::{BenchmarkId, Criterion, Throughput};
    use paramix::envs::EnvName;
    use paramix::ppo::{LearnDevice, Learner, PpoConfig, RunnerKind};

    fn config(n: usize, device: LearnDevice, runner: RunnerKind) -> PpoConfig {
        PpoConfig {
            num_envs: n,
            steps_per_env: 16,
            total_steps: u64::MAX / 4,
            epochs: 1,
            minibatches: 1,
            device,
            runner,
            ..PpoConfig::preset(EnvName::Pendulum)
        }
    }

    pub fn update_step(c: &mut Criterion) {
        let mut g = c.benchmark_group("ppo_adam_step");
        g.sample_size(10);
        let mut devices = vec![LearnDevice::Flex];
        if cfg!(feature = "learn-ndarray") {
            devices.push(LearnDevice::Ndarray);
        }
        for device in devices {
            for batch in [1024usize, 4096, 16384] {
                let mut l = Learner::new(config(batch / 16, device, RunnerKind::Cpu), None)
                    .expect("learner");
                let r = l.collect().expect("rollout");
                let (adv, ret) = l.advantages(&r);
                g.throughput(Throughput::Elements(batch as u64));
                g.bench_with_input(
                    BenchmarkId::new(format!("{device:?}"), batch),
                    &batch,
                    |b, _| b.iter(|| l.optimise(&r, adv.clone(), &ret, 1e-4).expect("update")),
                );
            }
        }
        g.finish();
    }

    pub fn train_loop(c: &mut Criterion) {
        let mut g = c.benchmark_group("ppo_train_loop_env_steps");
        g.sample_size(10);
        let runners: Vec<RunnerKind> = match paramix::GpuContext::from_env() {
            Ok(_) => vec![RunnerKind::Cpu, RunnerKind::Wgpu],
            Err(_) => vec![RunnerKind::Cpu],
        };
        for runner in runners {
            for n in [64usize, 256, 1024, 4096] {
                let mut cfg = config(n, LearnDevice::Flex, runner);
                (cfg.epochs, cfg.minibatches) = (4, 4);
                let mut l = Learner::new(cfg, None).expect("learner");
                let start = Instant::now();
                g.throughput(Throughput::Elements((n * 16) as u64));
                g.bench_with_input(BenchmarkId::new(format!("{runner:?}"), n), &n, |b, _| {
                    b.iter(|| l.step(start).expect("update"))
                });
            }
        }
        g.finish();
    }

    /// Rollout collection alone (T = 16 policy forwards + env steps), where sharing the
    /// device matters: flex + CPU twin, burn wgpu + WGSL runner through the host, and the
    /// same with observations and actions kept on the shared device.
    #[cfg(feature = "learn-wgpu")]
    pub fn rollout(c: &mut Criterion) {
        if paramix::GpuContext::from_env().is_err() {
            eprintln!("ppo_rollout: no wgpu adapter, skipped");
            return;
        }
        let mut g = c.benchmark_group("ppo_rollout_env_steps");
        g.sample_size(10);
        let setups = [
            ("flex_cpu_runner", LearnDevice::Flex, RunnerKind::Cpu, false),
            ("wgpu_via_host", LearnDevice::Wgpu, RunnerKind::Wgpu, false),
            (
                "wgpu_shared_device",
                LearnDevice::Wgpu,
                RunnerKind::Wgpu,
                true,
            ),
        ];
        for (name, device, runner, share) in setups {
            for n in [1024usize, 16384] {
                let mut cfg = config(n, device, runner);
                cfg.share_device = share;
                let mut l = Learner::new(cfg, None).expect("learner");
                g.throughput(Throughput::Elements((n * 16) as u64));
                g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                    b.iter(|| l.collect().expect("rollout"))
                });
            }
        }
        g.finish();
    }
}

#[cfg(all(feature = "learn", not(feature = "learn-wgpu")))]
criterion::criterion_group!(benches, ppo_bench::update_step, ppo_bench::train_loop);
#[cfg(feature = "learn-wgpu")]
criterion::criterion_group!(
    benches,
    ppo_bench::update_step,
    ppo_bench::train_loop,
    ppo_bench::rollout
);
#[cfg(feature = "learn")]
criterion::criterion_main!(benches);

#[cfg(not(feature = "learn"))]
fn main() {
    eprintln!("benches/ppo.rs needs `--features learn`");
}
