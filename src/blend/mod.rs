//! Policy blending (feature `learn`): a bank of frozen sub-policies evaluated for every env
//! in one batched pass ([`bank`]), and the mixer's batch ([`env`]) whose observation is the
//! estimated system parameters ξ̂ and whose action is the blending weights,
//! a = (1/N)·Σᵢ wᵢ·πᵢ(s). Method: `docs/studies/blend.md`.

pub mod bank;
pub mod env;

pub use bank::PolicyBank;
pub use env::BlendEnv;
