//! `paramix accuracy`: how far the production integrator (f32, backward-Euler motors,
//! quaternion RK4 body, `substeps` per 10 ms) drifts from the fine-step f64 reference of the
//! same equations, over a set of 20 s reference flights. The production integrator is the
//! CPU twin by default, or the WGSL kernel itself (`--backend wgpu`), flown as one env.

use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::app::cli::{one_backend, progress, BackendArg};
use crate::app::fly::{fly, FlySpec};
use crate::engine::rng::RngKey;
use crate::engine::spec::{EnvModel, MAX_ACTION};
use crate::engine::Backend;
use crate::envs::octorotor::fine::FineReference;
use crate::envs::octorotor::{OctoConfig, Octorotor, Reference, State, NOMINAL_GAINS, TRACE_DIM};
use crate::error::Result;
use crate::randomize::{Dist, MAX_PARAMS};

/// Accuracy of the production integrator against a fine-step f64 reference, per sub-step count.
#[derive(Args)]
pub struct AccuracyArgs {
    /// Sub-step counts to measure, comma-separated.
    #[arg(long, default_value = "1,2,3,4")]
    substeps: String,
    /// Fine reference step, s.
    #[arg(long, default_value_t = 1e-4)]
    fine_step: f64,
    /// Backward-Euler motor steps per body sub-step.
    #[arg(long, default_value_t = 1)]
    motor_substeps: u32,
    /// The production integrator: the CPU twin, or the WGSL kernel flying each flight
    /// as one env.
    #[arg(long, value_enum, default_value = "cpu")]
    backend: BackendArg,
    /// One JSON line per (flight, sub-steps).
    #[arg(long)]
    json: bool,
}

impl AccuracyArgs {
    pub fn run(self, adapter: &str) -> anyhow::Result<ExitCode> {
        let backend = one_backend(self.backend, adapter, "accuracy")?;
        let subs: Vec<u32> = self
            .substeps
            .split(',')
            .map(|s| s.trim().parse::<u32>())
            .collect::<std::result::Result<_, _>>()
            .context("--substeps takes comma-separated whole numbers")?;
        let fine_step = self.fine_step;
        if !(fine_step > 0.0 && fine_step <= 1e-3) {
            anyhow::bail!("--fine-step {fine_step} must be in (0, 1e-3] s");
        }
        let flights = reference_flights();
        let bar = progress(flights.len() as u64, "flights");
        let mut worst = vec![0.0f64; subs.len()];
        for f in &flights {
            let fine = fine_positions(f, fine_step);
            for (j, &k) in subs.iter().enumerate() {
                let row = deviation_on(f, k, self.motor_substeps, &fine, &backend)?;
                worst[j] = worst[j].max(row.max_deviation_m);
                if self.json {
                    println!("{}", serde_json::to_string(&row)?);
                } else {
                    println!(
                        "{:<30} substeps {k}: max {:.2} cm, final {:.2} cm",
                        row.flight,
                        row.max_deviation_m * 100.0,
                        row.final_deviation_m * 100.0
                    );
                }
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        if !self.json {
            for (k, w) in subs.iter().zip(worst) {
                println!(
                    "substeps {k}: worst max deviation over {} flights {:.2} cm",
                    flights.len(),
                    w * 100.0
                );
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// A reference flight: a name, resistance multipliers and a reference trajectory.
#[derive(Clone, Debug)]
pub struct Flight {
    pub name: &'static str,
    pub mult: [f32; 8],
    pub reference: Reference,
}

fn faulted(name: &'static str, faults: &[(usize, f32)]) -> Flight {
    let mut mult = [1.0; 8];
    for &(motor, k) in faults {
        mult[motor - 1] = k;
    }
    Flight {
        name,
        mult,
        reference: Reference::Step([5.0, 5.0, 0.0]),
    }
}

/// The eleven flights of the accuracy table (step to (5, 5, 0) unless named otherwise).
pub fn reference_flights() -> Vec<Flight> {
    let r = |ohm: f32| ohm / crate::envs::octorotor::R0;
    let mut v = vec![
        faulted("no fault", &[]),
        faulted("motor 3 at 0.7 Ω", &[(3, r(0.7))]),
        faulted("motor 3 at 1.7 Ω", &[(3, r(1.7))]),
        faulted("motor 3 at 1.9 Ω", &[(3, r(1.9))]),
        faulted("motor 3 at 3×", &[(3, 3.0)]),
        faulted("motor 1 at 6×", &[(1, 6.0)]),
        faulted("motor 2 at 1.7 Ω", &[(2, r(1.7))]),
        faulted("motors 5/6 at 4×/4×", &[(5, 4.0), (6, 4.0)]),
        faulted("motors 5/6 at 4×/8×", &[(5, 4.0), (6, 8.0)]),
    ];
    // Flights that all complete their 20 s (a flight that trips the 10 m termination
    // measures a crash, not the integrator).
    let mut lem = faulted("lemniscate, no fault", &[]);
    lem.reference = Reference::Lemniscate {
        centre: [0.0, 0.0, 0.0],
        amplitude: 3.0,
        period: 10.0,
    };
    v.push(lem);
    let mut wp = faulted("waypoints, motor 3 at 1.7 Ω", &[(3, r(1.7))]);
    wp.reference = Reference::Waypoints(vec![
        [0.0, 0.0, 0.0, 0.0],
        [2.0, 3.0, 0.0, 1.0],
        [8.0, 3.0, 4.0, 1.0],
        [14.0, 0.0, 4.0, 0.0],
    ]);
    v.push(wp);
    v
}

/// Production-integrator positions after every control step of one flight (CPU twin).
pub fn production_positions(config: &OctoConfig, mult: &[f32; 8]) -> Result<Vec<[f32; 3]>> {
    let model = Octorotor::new(config.clone())?;
    let mut xi = [0.0; MAX_PARAMS];
    xi[..8].copy_from_slice(mult);
    xi[8] = config.airframe.mass;
    let key = RngKey::new(0, 0, 0);
    let p = model.make_params(&xi, &key);
    let mut s: State = model.reset(&p, &key, false);
    let mut gains = [0.0; MAX_ACTION];
    gains[..4].copy_from_slice(&NOMINAL_GAINS);
    let mut out = Vec::with_capacity(config.max_steps() as usize);
    for _ in 0..config.max_steps() {
        let e = model.gpu.control_step(&p, &mut s, &gains);
        out.push(s.position());
        if e > config.term_dist {
            break;
        }
    }
    Ok(out)
}

/// [`production_positions`] on `backend`: the CPU twin stepped directly on a CPU backend;
/// on wgpu the env's kernel flies the flight as one env (its resistances fixed, the trace
/// recorded), so the table measures the shader's own arithmetic.
pub fn production_positions_on(
    config: &OctoConfig,
    mult: &[f32; 8],
    backend: &Backend,
) -> Result<Vec<[f32; 3]>> {
    if !matches!(backend, Backend::Wgpu(_)) {
        return production_positions(config, mult);
    }
    let mut cfg = config.clone();
    for (i, &m) in mult.iter().enumerate() {
        cfg.params
            .set(&format!("r{}", i + 1), Dist::Fixed { value: m })?;
    }
    cfg.params.set(
        "mass",
        Dist::Fixed {
            value: config.airframe.mass,
        },
    )?;
    let spec = FlySpec {
        seconds: config.episode_seconds,
        config: cfg,
        ..FlySpec::default()
    };
    let flight = fly(&spec, backend)?;
    // One env: trace row t is control step t + 1; the episode's steps end the flight.
    let steps = flight.summaries[0].steps as usize;
    Ok(flight
        .trace
        .chunks_exact(TRACE_DIM)
        .take(steps)
        .map(|r| [r[1], r[2], r[3]])
        .collect())
}

/// One row of the accuracy table.
#[derive(Clone, Debug, Serialize)]
pub struct AccuracyRow {
    pub flight: &'static str,
    pub substeps: u32,
    /// Largest distance between production and fine positions over the flight, m.
    pub max_deviation_m: f64,
    /// Final distance, m.
    pub final_deviation_m: f64,
}

/// Fine-step reference positions of `flight` (step `h` seconds).
pub fn fine_positions(flight: &Flight, h: f64) -> Vec<[f64; 3]> {
    let config = OctoConfig {
        reference: flight.reference.clone(),
        ..OctoConfig::default()
    };
    let fine = FineReference::new(&config, flight.mult.map(|k| k as f64), h);
    fine.fly(NOMINAL_GAINS.map(|g| g as f64)).positions
}

/// Deviation of the production integrator at `substeps` from precomputed fine positions.
pub fn deviation(flight: &Flight, substeps: u32, fine: &[[f64; 3]]) -> Result<AccuracyRow> {
    deviation_with(flight, substeps, 1, fine)
}

/// [`deviation`] with `motor_substeps` backward-Euler motor steps per body sub-step.
pub fn deviation_with(
    flight: &Flight,
    substeps: u32,
    motor_substeps: u32,
    fine: &[[f64; 3]],
) -> Result<AccuracyRow> {
    deviation_on(flight, substeps, motor_substeps, fine, &Backend::CpuSerial)
}

/// [`deviation_with`] with the production integrator run on `backend`
/// ([`production_positions_on`]).
pub fn deviation_on(
    flight: &Flight,
    substeps: u32,
    motor_substeps: u32,
    fine: &[[f64; 3]],
    backend: &Backend,
) -> Result<AccuracyRow> {
    let config = OctoConfig {
        reference: flight.reference.clone(),
        substeps,
        motor_substeps,
        ..OctoConfig::default()
    };
    let prod = production_positions_on(&config, &flight.mult, backend)?;
    let dist = |a: &[f32; 3], b: &[f64; 3]| {
        ((a[0] as f64 - b[0]).powi(2) + (a[1] as f64 - b[1]).powi(2) + (a[2] as f64 - b[2]).powi(2))
            .sqrt()
    };
    let n = prod.len().min(fine.len());
    let max = (0..n).map(|i| dist(&prod[i], &fine[i])).fold(0.0, f64::max);
    // A flight that ends early in one integrator only is a divergence.
    let max = if prod.len() != fine.len() {
        f64::INFINITY
    } else {
        max
    };
    Ok(AccuracyRow {
        flight: flight.name,
        substeps,
        max_deviation_m: max,
        final_deviation_m: if n > 0 {
            dist(&prod[n - 1], &fine[n - 1])
        } else {
            0.0
        },
    })
}
