//! Identification of the octorotor's winding resistances R1..R8 from its motors' recorded
//! speeds and applied voltages: per env and rotor a UKF ([`ukf`]) and a particle filter
//! ([`pf`]) on the motor model of [`model`], both run by the kernels of [`kernels`] on a
//! wgpu batch (shaders in `shaders/sysid/octorotor/`), or as their Rust twins on a CPU batch.

pub mod kernels;
pub mod model;
pub mod pf;
pub mod ukf;
