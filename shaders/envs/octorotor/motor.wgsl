// envs/octorotor/motor.wgsl — the positive root ω of d·ω² + bq·ω − c = 0 (bq, c ≥ 0) in the
// cancellation-free form: one backward-Euler step of the octorotor's motor ODE. Shared by
// the env (envs/octorotor/octorotor.wgsl) and the identification kernels (sysid/octorotor/kernels.wgsl); Rust twin:
// MOTOR_TWINS in src/envs/octorotor/mod.rs. Needs the env's `cfg`.
fn motor_root(bq: vec4<f32>, c: vec4<f32>) -> vec4<f32> {
    return 2.0 * c / (bq + sqrt(bq * bq + 4.0 * cfg.d * c));
}
