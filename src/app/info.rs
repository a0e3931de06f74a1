//! `paramix info`: the adapters wgpu finds, the one chosen and its limits.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use crate::gpu::context::describe_adapters;
use crate::gpu::GpuContext;

/// List the adapters wgpu finds, the one chosen and its limits.
#[derive(Args)]
pub struct InfoArgs {
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

impl InfoArgs {
    /// Exits with failure when no adapter matches `adapter`.
    pub fn run(self, adapter: &str) -> Result<ExitCode> {
        let all = describe_adapters();
        let chosen = GpuContext::new(&adapter.parse()?);
        if self.json {
            let found: Vec<_> = all.iter().map(|(s, _)| s).collect();
            let chosen_v = match &chosen {
                Ok(c) => serde_json::json!({
                    "adapter": c.summary,
                    "max_storage_buffer_binding_size": c.limits().max_storage_buffer_binding_size,
                    "max_buffer_size": c.limits().max_buffer_size,
                    "max_compute_workgroups_per_dimension": c.limits().max_compute_workgroups_per_dimension,
                    "memory_budget_mib": c.memory_budget >> 20,
                }),
                Err(e) => serde_json::json!({ "error": e.to_string() }),
            };
            println!(
                "{}",
                serde_json::json!({ "found": found, "chosen": chosen_v })
            );
        } else {
            println!("adapters found: {}", all.len());
            for (s, _) in &all {
                println!("  - {s} [{}]", s.driver);
            }
            match &chosen {
                Ok(c) => {
                    let l = c.limits();
                    println!("chosen ({adapter}): {}", c.summary);
                    println!(
                        "  max storage binding: {} MiB",
                        l.max_storage_buffer_binding_size >> 20
                    );
                    println!("  max buffer:          {} MiB", l.max_buffer_size >> 20);
                    println!(
                        "  max workgroups/dim:  {}",
                        l.max_compute_workgroups_per_dimension
                    );
                    println!("  memory budget:       {} MiB", c.memory_budget >> 20);
                }
                Err(e) => println!("chosen ({adapter}): none — {e}"),
            }
        }
        Ok(if chosen.is_ok() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        })
    }
}
