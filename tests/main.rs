//! The integration tests, one binary.

// The assist env: GPU/CPU parity, determinism, impairment effects, the fly CLI.
mod assist;
