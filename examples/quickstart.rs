//! paramix as a library: 4096 octorotors, each with its own motor-3 winding resistance drawn
//! from 1–10 × R0, fly one 20 s flight each with the nominal gains, on the best adapter
//! there is (the CPU reference where there is none). Prints the mean tracking error per
//! band of the fault.
//!
//! `cargo run --release --example quickstart`

use paramix::envs::octorotor::{Decision, OctoConfig};
use paramix::{Backend, Dist, EnvConfig, GpuContext, RunnerOptions};

fn main() -> paramix::Result<()> {
    let backend = match GpuContext::from_env() {
        Ok(ctx) => Backend::Wgpu(ctx),
        Err(e) => {
            eprintln!("{e}: flying on the CPU reference");
            Backend::Cpu
        }
    };
    // One action (the four position-loop gains) per flight; ξ holds R1..R8 in units of R0.
    let mut octo = OctoConfig {
        decision: Decision::Episode,
        ..OctoConfig::default()
    };
    octo.params.set("r3", Dist::Uniform { lo: 1.0, hi: 10.0 })?;
    let n = 4096;
    let mut envs = EnvConfig::Octorotor(octo).make(n, &backend, RunnerOptions::default())?;
    envs.reset(0)?;
    let p = envs.spec().num_params(); // r1..r8 (× R0), mass
    let xi = envs.xi()?; // [n, p]: the parameters each env flies with
    let gains = envs.spec().action_default.repeat(n); // kp_x, kd_x, kp_y, kd_y
    let batch = envs.step(&gains)?; // the whole flight, in one dispatch
    let mut bands = [(0.0f64, 0usize); 9];
    for end in &batch.ended {
        let r3 = xi[end.env * p + 2];
        let band = &mut bands[((r3 - 1.0) as usize).min(8)];
        band.0 += (end.metric_sum / end.inner_steps.max(1) as f32) as f64;
        band.1 += 1;
    }
    println!("{} flights on {}", batch.ended.len(), envs.backend_name());
    println!("R3 / R0   flights   mean tracking error (m)");
    for (i, (sum, count)) in bands.iter().enumerate() {
        if *count > 0 {
            println!(
                "{:>2}–{:<2}    {count:>7}   {:.3}",
                i + 1,
                i + 2,
                sum / *count as f64
            );
        }
    }
    Ok(())
}
