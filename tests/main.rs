//! The one integration-test binary. Tests that need a wgpu adapter use the software adapter
//! (Mesa lavapipe) and skip, printing why, only where no adapter exists at all.

mod common;

// GPU runner vs CPU reference, determinism, chunking, sizes and bad input.
mod engine;
// Engine v2: ξ as data, tables/grids, offsets, measurements, streams, configs, layouts.
mod params;
// Device-resident stepping and device-side noise against the host path.
mod device_io;
// Octorotor physics: the spec's equilibrium and fault facts, reference flights, accuracy.
mod octorotor;
// The CLI as a user runs it.
mod cli;
// The assist env: GPU/CPU parity, determinism, impairment effects, the fly CLI.
mod assist;
// System identification: UKF/PF kernels vs twins, the accuracy band, bad input.
mod sysid;
// The fault-tolerant-control study end to end at a tiny size.
mod ftc;
// The pendulum env against hand-computed Pendulum-v1 steps, GPU/CPU parity, snapshots.
mod pendulum;
// Sweeps (issue 12): shard invariance, resume, merge's refusals, bad files, Slurm.
mod sweep;
// PPO (feature `learn`): loss pieces, checkpoints, resume, learning thresholds, CLI.
#[cfg(feature = "learn")]
mod ppo;
// PPO with burn on the engine's wgpu device (feature `learn-wgpu`).
#[cfg(feature = "learn-wgpu")]
mod ppo_shared;
// Policy blending (feature `learn`): the bank and mixer batch, the blend study end to end.
#[cfg(feature = "learn")]
mod blend;
