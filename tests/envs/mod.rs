//! One module per env: its physics against the model's facts, kernel/twin parity.

// Octorotor physics: the model's equilibrium and fault facts, reference flights, accuracy.
mod octorotor;
// The assist env: GPU/CPU parity, determinism, impairment effects, the fly CLI.
mod assist;
// The pendulum env against hand-computed Pendulum-v1 steps, GPU/CPU parity, snapshots.
mod pendulum;
