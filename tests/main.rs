//! The one integration-test binary, laid out as `src/` is. Tests that need a wgpu adapter
//! use the software adapter (Mesa lavapipe) and go through `common::no_adapter` where none
//! exists: a `SKIP` line, or a failure under `PARAMIX_REQUIRE_ADAPTER=1`.

mod common;

// The layout's rules, checked on the sources.
mod architecture;
// Every kernel's functions and buffer structs against their Rust twins' tables.
mod twins;
// The engine: runners, ξ as data, device-resident stepping.
mod engine;
// The envs, one module each.
mod envs;
// System identification, by env then method.
mod sysid;
// The CLI as a user runs it.
mod cli;
// The fault-tolerant-control study end to end at a tiny size.
mod ftc;
// Sweeps: shard invariance, resume, merge's refusals, bad files, Slurm.
mod sweep;
// PPO (feature `learn`): loss pieces, checkpoints, resume, learning thresholds, CLI.
#[cfg(feature = "learn")]
mod ppo;
// Policy blending (feature `learn`): the bank and mixer batch, the blend study end to end.
#[cfg(feature = "learn")]
mod blend;
