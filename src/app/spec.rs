//! `paramix spec`: an env's observation, action, system-parameter and measurement tables.

use std::process::ExitCode;

use clap::Args;

use crate::engine::EnvSpec;
use crate::envs::{EnvConfig, EnvName};
use crate::error::Result;

/// Print an env's observation, action and system-parameter tables.
#[derive(Args)]
pub struct SpecArgs {
    #[arg(long, default_value = "octorotor")]
    env: String,
    /// The spec as one JSON object.
    #[arg(long)]
    json: bool,
}

impl SpecArgs {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let spec = spec_of(self.env.parse()?)?;
        if self.json {
            println!("{}", serde_json::to_string(&spec)?);
        } else {
            print!("{}", spec_markdown(&spec));
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// The interface of env `name` with its default configuration.
pub fn spec_of(name: EnvName) -> Result<EnvSpec> {
    EnvConfig::default_for(name).spec()
}

/// The spec as markdown tables (observation, action, system parameters).
pub fn spec_markdown(spec: &EnvSpec) -> String {
    let mut s = format!(
        "# {}\n\n| obs | name | unit | range |\n|---|---|---|---|\n",
        spec.name
    );
    for (i, f) in spec.obs.iter().enumerate() {
        s += &format!("| {i} | {} | {} | [{}, {}] |\n", f.name, f.unit, f.lo, f.hi);
    }
    s += "\n| action | name | unit | range | default |\n|---|---|---|---|---|\n";
    for (i, f) in spec.action.iter().enumerate() {
        s += &format!(
            "| {i} | {} ({}) | {} | [{}, {}] | {} |\n",
            f.name, f.doc, f.unit, f.lo, f.hi, spec.action_default[i]
        );
    }
    s += "\n| parameter | unit | valid range | default | meaning |\n|---|---|---|---|---|\n";
    for p in &spec.params {
        s += &format!(
            "| {} | {} | [{}, {}] | {} | {} |\n",
            p.name, p.unit, p.min, p.max, p.default, p.doc
        );
    }
    if !spec.measure.is_empty() {
        s += "\n| measure | name | unit | meaning |\n|---|---|---|---|\n";
        for (i, f) in spec.measure.iter().enumerate() {
            s += &format!("| {i} | {} | {} | {} |\n", f.name, f.unit, f.doc);
        }
    }
    s
}
