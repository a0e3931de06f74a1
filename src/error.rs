//! The library's one error type. Every message names the offending value.

use thiserror::Error;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, Error)]
pub enum Error {
    /// wgpu found no adapter (or none matching the request).
    #[error("no {wanted} graphics adapter found{found}. {advice}")]
    NoAdapter {
        wanted: String,
        found: String,
        advice: String,
    },

    /// The adapter refused the device (limits or features).
    #[error("could not open a device on adapter {adapter}: {msg}")]
    Device { adapter: String, msg: String },

    /// A shader failed to parse or validate.
    #[error("shader {name} is invalid: {msg}")]
    Shader { name: String, msg: String },

    /// A system-parameter distribution is invalid.
    #[error("invalid parameter `{param}`: {msg}")]
    InvalidParam { param: String, msg: String },

    /// A configuration value is invalid.
    #[error("invalid {field}: {msg}")]
    InvalidConfig { field: String, msg: String },

    /// A configuration file could not be read or parsed.
    #[error("cannot read {path}: {msg}")]
    Config { path: String, msg: String },

    /// The requested number of envs is impossible.
    #[error("invalid number of envs N = {n}: {msg}")]
    InvalidSize { n: u64, msg: String },

    /// The requested batch does not fit in the memory of the device (or host) it runs on.
    #[error(
        "N = {n} envs need {need_mib} MiB (their state, per-step outputs and any trace or \
         measurement rows) but {adapter} allows {budget_mib} MiB \
         (set PARAMIX_DEVICE_MEMORY_MIB to change the budget)"
    )]
    OutOfMemory {
        n: u64,
        need_mib: u64,
        budget_mib: u64,
        adapter: String,
    },

    /// An allocation sized by the user (`field`: the CLI option or config key) exceeds a
    /// memory budget or an adapter limit; refused before anything is allocated.
    #[error("{field}: {what} would need {need}, more than {limit}")]
    TooLarge {
        field: String,
        what: String,
        need: String,
        limit: String,
    },

    /// A run directory is in use by another process.
    #[error(
        "{dir} is in use by paramix process {pid} (lock {lock}); wait for it to finish or \
         choose another directory (remove the lock only if that process is not paramix)"
    )]
    Locked { dir: String, pid: u32, lock: String },

    /// The env name is not one the engine knows.
    #[error("unknown env `{name}`; known envs: {known}")]
    UnknownEnv { name: String, known: String },

    /// A buffer handed to the engine has the wrong shape.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        what: String,
        expected: usize,
        got: usize,
    },

    /// The device reported an error while running.
    #[error("device error: {0}")]
    Gpu(String),

    /// A training checkpoint is missing, truncated, corrupted or does not fit the run.
    #[error("checkpoint {path}: {msg}")]
    Checkpoint { path: String, msg: String },

    /// An env snapshot does not fit the batch it is restored into.
    #[error("env snapshot: {msg}")]
    Snapshot { msg: String },

    /// An episode that had to end (an evaluation, a fixed-length flight) did not.
    #[error("{what}: an episode did not end within {steps} agent steps")]
    EpisodeDidNotEnd { what: String, steps: u64 },

    /// Training diverged (NaN or infinite actions, losses or weights).
    #[error("training diverged: {0}")]
    Diverged(String),

    /// A sweep directory cannot be used as asked: shards missing, of another sweep or
    /// modified (what `merge` refuses), or results of another sweep file in the directory.
    #[error("sweep {dir}: {msg}")]
    Sweep { dir: String, msg: String },

    /// Writing a CSV/JSON result, a report or a figure failed.
    #[error("cannot write {path}: {msg}")]
    Write { path: String, msg: String },

    /// The OS error is shown once, in the message (it is not also a `source`, which would
    /// repeat it in a chain).
    #[error("I/O error on {path}: {cause}")]
    Io { path: String, cause: std::io::Error },
}

impl Error {
    pub fn config(field: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::InvalidConfig {
            field: field.into(),
            msg: msg.into(),
        }
    }

    pub fn io(path: impl std::fmt::Display, cause: std::io::Error) -> Self {
        Error::Io {
            path: path.to_string(),
            cause,
        }
    }
}
