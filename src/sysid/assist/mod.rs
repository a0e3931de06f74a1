//! Identification of the assist env's human impairments (strength, limit scale, tremor
//! amplitudes) from the human arm's recorded joint angles and velocities: per env a UKF
//! ([`ukf`]) and a particle filter ([`pf`]) on the arm model of [`model`], each as a WGSL
//! kernel on a wgpu batch (shaders in `shaders/sysid/assist/`) with an op-for-op Rust twin of
//! its row that runs on a CPU batch.

pub mod model;
pub mod pf;
pub mod ukf;
