//! Device-resident stepping (`DeviceIo`) and device-side noise: the same results as the
//! host path, bit for bit, across buffer chunks; bad buffers are refused with a message.

use std::sync::Arc;

use paramix::engine::rng::RngKey;
use paramix::engine::{DeviceRows, GpuRunner, RunnerOptions, VecEnv};
use paramix::envs::pendulum::Pendulum;
use paramix::gpu::buffers;
use paramix::gpu::noise::NoiseKernel;
use paramix::GpuContext;

use crate::gpu_or_skip;

fn read_f32(ctx: &Arc<GpuContext>, buf: &wgpu::Buffer, offset: u64, n: usize) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(&buffers::read_back(ctx, buf, offset, 4 * n as u64).unwrap())
}

fn runner(ctx: &Arc<GpuContext>, n: usize) -> GpuRunner<Pendulum> {
    let opts = RunnerOptions {
        desync: true,
        max_chunk_envs: Some(64),
        ..RunnerOptions::default()
    };
    GpuRunner::new(ctx.clone(), Pendulum::default(), n, opts).unwrap()
}

#[test]
fn device_steps_match_host_steps_bit_for_bit_across_chunks() {
    let ctx = gpu_or_skip!();
    let n = 150; // three chunks of at most 64 envs
    let (od, ad) = (3, 1);
    let mut host = runner(&ctx, n);
    let mut dev = runner(&ctx, n);
    assert_eq!(dev.num_chunks(), 3);
    // Offsets inside larger buffers, as a tensor allocator would hand them out.
    let (act_off, obs_off, fin_off) = (16u64, 40u64, 4u64);
    let actions = buffers::storage(&ctx.device, "actions", act_off + 4 * (n * ad) as u64);
    let obs = buffers::storage(&ctx.device, "obs", obs_off + 4 * (n * od) as u64);
    let fin = buffers::storage(&ctx.device, "final", fin_off + 4 * (n * od) as u64);
    let at = |buffer, offset| DeviceRows { buffer, offset };

    let h0 = host.reset(9).unwrap();
    dev.device_io()
        .unwrap()
        .reset_to(9, at(&obs, obs_off))
        .unwrap();
    assert_eq!(read_f32(&ctx, &obs, obs_off, n * od), h0);

    let mut ends = 0;
    for t in 0..230u32 {
        let a: Vec<f32> = (0..n)
            .map(|e| 2.0 * RngKey::new(5, e as u32, t).uniform(0) - 1.0)
            .collect();
        ctx.queue
            .write_buffer(&actions, act_off, bytemuck::cast_slice(&a));
        let hb = host.step(&a).unwrap();
        let db = dev
            .device_io()
            .unwrap()
            .step_from(at(&actions, act_off), at(&obs, obs_off), at(&fin, fin_off))
            .unwrap();
        assert!(db.obs.is_empty() && db.final_obs.is_empty());
        assert_eq!(db.reward, hb.reward, "rewards at step {t}");
        assert_eq!(db.truncated, hb.truncated, "truncations at step {t}");
        assert_eq!(db.ended, hb.ended, "finished episodes at step {t}");
        assert_eq!(read_f32(&ctx, &obs, obs_off, n * od), hb.obs, "obs at {t}");
        let f = read_f32(&ctx, &fin, fin_off, n * od);
        for e in (0..n).filter(|&e| hb.truncated[e]) {
            assert_eq!(f[e * od..(e + 1) * od], hb.final_obs[e * od..(e + 1) * od]);
            ends += 1;
        }
    }
    // Desynchronised starts: envs of every chunk reached their 200-step truncation.
    assert!(ends >= n, "only {ends} truncations");
}

#[test]
fn nan_actions_read_from_the_device_are_sanitised_and_counted() {
    let ctx = gpu_or_skip!();
    let n = 10;
    let mut dev = runner(&ctx, n);
    let actions = buffers::storage(&ctx.device, "actions", 4 * n as u64);
    let obs = buffers::storage(&ctx.device, "obs", 12 * n as u64);
    let fin = buffers::storage(&ctx.device, "final", 12 * n as u64);
    let mut a = vec![0.5f32; n];
    a[3] = f32::NAN;
    a[7] = f32::INFINITY;
    ctx.queue
        .write_buffer(&actions, 0, bytemuck::cast_slice(&a));
    let io = dev.device_io().unwrap();
    io.reset_to(
        1,
        DeviceRows {
            buffer: &obs,
            offset: 0,
        },
    )
    .unwrap();
    let b = io
        .step_from(
            DeviceRows {
                buffer: &actions,
                offset: 0,
            },
            DeviceRows {
                buffer: &obs,
                offset: 0,
            },
            DeviceRows {
                buffer: &fin,
                offset: 0,
            },
        )
        .unwrap();
    assert!(b.reward.iter().all(|r| r.is_finite()));
    assert!(read_f32(&ctx, &obs, 0, 3 * n).iter().all(|x| x.is_finite()));
    assert_eq!(dev.nan_actions().unwrap(), 2);
}

#[test]
fn too_small_or_misaligned_device_buffers_are_refused() {
    let ctx = gpu_or_skip!();
    let n = 100;
    let mut dev = runner(&ctx, n);
    let small = buffers::storage(&ctx.device, "small", 4 * n as u64); // room for 1 of 3 dims
    let big = buffers::storage(&ctx.device, "big", 16 * n as u64);
    let io = dev.device_io().unwrap();
    let e = io
        .reset_to(
            1,
            DeviceRows {
                buffer: &small,
                offset: 0,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("observation buffer") && e.contains("100 × 3"),
        "{e}"
    );
    let e = io
        .step_from(
            DeviceRows {
                buffer: &big,
                offset: 2,
            },
            DeviceRows {
                buffer: &big,
                offset: 0,
            },
            DeviceRows {
                buffer: &big,
                offset: 0,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("action buffer") && e.contains("multiple of 4"),
        "{e}"
    );
}

#[test]
fn device_noise_is_the_host_rng_normal() {
    let ctx = gpu_or_skip!();
    let (rows, dim) = (1000, 3);
    let k = NoiseKernel::new(ctx.clone(), rows, dim).unwrap();
    let seed = 0xac71_0000_0000_0007u64;
    let got = k.draw_host(seed, 42).unwrap();
    let mut worst = 0.0f32;
    for r in 0..rows {
        for j in 0..dim {
            let want = RngKey::new(seed, r as u32, 42).normal(j as u32);
            worst = worst.max((got[r * dim + j] - want).abs() / want.abs().max(1.0));
        }
    }
    assert!(worst < 1e-5, "worst relative difference {worst}");
    let other = k.draw_host(seed, 43).unwrap();
    let same = got.iter().zip(&other).filter(|(a, b)| a == b).count();
    assert!(same < 5, "{same} equal draws for another counter");
    assert!(NoiseKernel::new(ctx, 0, 3).is_err());
}
