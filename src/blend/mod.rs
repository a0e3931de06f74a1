//! Policy blending (feature `learn`): a bank of frozen sub-policies evaluated for every env
//! in one batched pass ([`bank`]), the mixers that combine their actions ([`mixer`]:
//! `linear` (1/N)·Σᵢ wᵢ·πᵢ(s), `convex` and `gated` softmax weights, `product` the
//! precision-weighted mean of their Gaussians), the mixer's batch ([`env`]) whose
//! observation is the estimated system parameters ξ̂ (and s for the state-dependent
//! mixers) and whose action is the mixer's, the ξ̂-conditioned baseline's batch ([`xi`]),
//! a batch that draws one of several conditions per episode ([`mixture`]), and the
//! estimator both wrappers track ξ̂ with ([`tracked`]).
//! Method: `docs/studies/blend.md`.

pub mod bank;
pub mod env;
pub mod mixer;
pub mod mixture;
pub mod tracked;
pub mod xi;

pub use bank::{Mixed, PolicyBank};
pub use env::BlendEnv;
pub use mixer::MixerKind;
pub use mixture::MixtureEnv;
pub use xi::XiEnv;
