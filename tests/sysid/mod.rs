//! Identification, by env then method, as in `src/sysid/`.

// The octorotor's UKF and particle filter: kernels vs twins, the accuracy band, bad input.
mod octorotor;
// The assist filters on the human arm's impairments.
mod assist;
// The search-parameter model (feature `learn`).
#[cfg(feature = "learn")]
mod spm;
