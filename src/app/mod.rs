//! The CLI's commands as library functions: parse in `main`, run here, print in `main`.

pub mod accuracy;
pub mod bench;
pub mod fault;
pub mod fly;
pub mod fly_assist;
pub mod identify;
pub mod identify_assist;

use indicatif::{ProgressBar, ProgressStyle};

use crate::engine::EnvSpec;
use crate::envs::{EnvConfig, EnvName};
use crate::error::Result;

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

/// A progress bar on stderr (hidden when stderr is not a terminal), so stdout stays clean.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta} {per_sec}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}
