//! The CLI's commands, one module each: the command's options as a `clap::Args` struct, their
//! checks and its `run()`, beside the library functions it calls (which the tests, benches
//! and studies call too). [`cli`] holds what the commands share; `main` only parses and maps
//! errors to exit codes.

pub mod accuracy;
pub mod bench;
pub mod cli;
pub mod experiment;
pub mod fault;
pub mod fly;
pub mod fly_assist;
pub mod identify;
pub mod info;
pub mod spec;
pub mod sweep;
#[cfg(feature = "learn")]
pub mod train;

pub use cli::progress;
pub use spec::{spec_markdown, spec_of};
