//! Unit tests of the assist model (kinematics, dynamics, sampler, layout).
