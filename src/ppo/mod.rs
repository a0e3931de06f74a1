//! Batched PPO in burn on the engine's envs (feature `learn`): config, actor-critic model,
//! observation/reward normalisation, rollout collection, GAE, loss pieces, the training loop,
//! checkpoints, evaluation and the learning-curve plot. Method: `docs/ppo.md`.

pub mod checkpoint;
pub mod config;
#[cfg(feature = "learn-wgpu")]
pub mod device_rollout;
pub mod eval;
pub mod gae;
pub mod loss;
pub mod model;
pub mod normalize;
pub mod plot;
pub mod rollout;
pub mod run;
#[cfg(feature = "learn-wgpu")]
pub mod shared;
pub mod tanh;
pub mod train;

pub use checkpoint::{Checkpoint, CHECKPOINT_FILE};
pub use config::{LearnDevice, PpoConfig, RunnerKind};
pub use eval::{evaluate, EvalEpisode, EvalSummary};
pub use train::{Learner, UpdateMetrics};
