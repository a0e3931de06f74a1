//! The integration test binary: one `mod` per area.

// The pendulum env against hand-computed Pendulum-v1 steps, GPU/CPU parity, snapshots.
mod pendulum;
// PPO (feature `learn`): loss pieces, checkpoints, resume, learning thresholds, CLI.
#[cfg(feature = "learn")]
mod ppo;
