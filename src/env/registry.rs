//! The one env registry: every env's configuration in one serialisable enum that builds
//! its batch, gives its spec and names its parameters. Adding an env touches this file, the
//! env's module and its shader.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::assist::{Assist, AssistConfig};
use crate::env::dummy::{Dummy, DummyConfig};
use crate::env::octorotor::{OctoConfig, Octorotor};
use crate::env::pendulum::{Pendulum, PendulumConfig};
use crate::env::{make_vec_env, Backend, EnvModel, EnvName, EnvSpec, RunnerOptions, VecEnv};
use crate::error::{Error, Result};
use crate::randomize::ParamSet;

/// Everything about a batch of one env except its size, for any env: what a policy's
/// `config.json` stores to rebuild the env it was trained on. In TOML or JSON the env is
/// named by the `name` key, the other keys being that env's config fields
/// (`name = "octorotor"`, `decision = "episode"`, `[params.params] r3 = {...}`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum EnvConfig {
    Octorotor(OctoConfig),
    Assist(AssistConfig),
    Pendulum(PendulumConfig),
    Dummy(DummyConfig),
}

/// Runs `$body` with `$m` bound to the built model of `$cfg`, whatever the env.
macro_rules! with_model {
    ($cfg:expr, $m:ident => $body:expr) => {
        match $cfg {
            EnvConfig::Octorotor(c) => {
                let $m = Octorotor::new(c.clone())?;
                $body
            }
            EnvConfig::Assist(c) => {
                let $m = Assist::new(c.clone())?;
                $body
            }
            EnvConfig::Pendulum(c) => {
                let $m = Pendulum::new(c.clone())?;
                $body
            }
            EnvConfig::Dummy(c) => {
                let $m = Dummy::new(c.clone())?;
                $body
            }
        }
    };
}

impl EnvConfig {
    /// The default configuration of env `name`.
    pub fn default_for(name: EnvName) -> Self {
        match name {
            EnvName::Octorotor => EnvConfig::Octorotor(OctoConfig::default()),
            EnvName::Assist => EnvConfig::Assist(AssistConfig::default()),
            EnvName::Pendulum => EnvConfig::Pendulum(PendulumConfig::default()),
            EnvName::Dummy => EnvConfig::Dummy(DummyConfig::default()),
        }
    }

    pub fn name(&self) -> EnvName {
        match self {
            EnvConfig::Octorotor(_) => EnvName::Octorotor,
            EnvConfig::Assist(_) => EnvName::Assist,
            EnvConfig::Pendulum(_) => EnvName::Pendulum,
            EnvConfig::Dummy(_) => EnvName::Dummy,
        }
    }

    /// The system-parameter distributions.
    pub fn params(&self) -> &ParamSet {
        match self {
            EnvConfig::Octorotor(c) => &c.params,
            EnvConfig::Assist(c) => &c.params,
            EnvConfig::Pendulum(c) => &c.params,
            EnvConfig::Dummy(c) => &c.params,
        }
    }

    pub fn params_mut(&mut self) -> &mut ParamSet {
        match self {
            EnvConfig::Octorotor(c) => &mut c.params,
            EnvConfig::Assist(c) => &mut c.params,
            EnvConfig::Pendulum(c) => &mut c.params,
            EnvConfig::Dummy(c) => &mut c.params,
        }
    }

    /// Validates the configuration and returns the env's spec.
    pub fn spec(&self) -> Result<EnvSpec> {
        with_model!(self, m => Ok(m.spec()))
    }

    /// Builds a batch of `n` envs on `backend`.
    pub fn make(
        &self,
        n: usize,
        backend: &Backend,
        opts: RunnerOptions,
    ) -> Result<Box<dyn VecEnv>> {
        with_model!(self, m => make_vec_env(m, n, backend, opts))
    }

    /// Reads a configuration from TOML (`.toml`) or JSON (anything else).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
        let parsed = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| e.to_string())
        } else {
            serde_json::from_str(&text).map_err(|e| e.to_string())
        };
        parsed.map_err(|msg| Error::Config {
            path: path.display().to_string(),
            msg,
        })
    }

    /// The configuration as pretty JSON (what `load` reads back to the same value).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}
