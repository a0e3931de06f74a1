//! The one env registry. Each env implements [`Env`] in its own folder; [`envs!`] lists
//! them, one line each (in `src/envs/mod.rs`), and generates from that list [`EnvName`]
//! (every name, its list, parsing), [`EnvConfig`] (one serialisable config for any env, which
//! builds its batch) and the dispatch of every per-env fact the layers above ask for (the
//! PPO preset, the sweep metrics, a held action's episode length). No other code matches
//! on the envs.

use std::fmt;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::engine::{EnvModel, EpisodeEnd};
use crate::error::{Error, Result};
use crate::randomize::ParamSet;

/// An env as the registry knows it: its model, built from a serialisable config, and the
/// facts about it that the layers above (sweeps, the PPO presets) need. Implemented in the
/// env's own folder.
pub trait Env: EnvModel + Sized {
    /// Everything about a batch of this env but its size (its fields are the keys of the
    /// env's TOML/JSON config, beside `name`).
    type Config: Clone + fmt::Debug + PartialEq + Default + Serialize + DeserializeOwned;

    /// Validates `config` and builds the model.
    fn from_config(config: Self::Config) -> Result<Self>;
    /// The system-parameter distributions of `config`.
    fn params(config: &Self::Config) -> &ParamSet;
    fn params_mut(config: &mut Self::Config) -> &mut ParamSet;
    /// Agent steps of one episode under a held action (a sweep's fixed actor runs them in
    /// one dispatch).
    fn held_steps(config: &Self::Config) -> u32;
    /// Sets `config` up for an actor that holds one action for a whole episode (default:
    /// as it is).
    fn hold_actions(_config: &mut Self::Config) {}
    /// Env steps in an episode that ended, in `paramix bench`'s unit (default: its agent
    /// steps).
    fn env_steps(end: &EpisodeEnd) -> u64 {
        end.length as u64
    }
    /// What the env states for the twin checks (`gpu::twins`): the twin table of each of
    /// its shader files, the layouts of its `State` and `Params`, and its step kernel as
    /// its default config composes it ([`check_kernel`](crate::engine::twins::check_kernel)).
    fn twin_set() -> Result<crate::gpu::twins::TwinSet>;

    /// The env's tuned PPO settings: keys of the learner's `PpoConfig` over its defaults, as
    /// TOML (an `[env]` table is merged key by key into the env's default config).
    const PPO_PRESET: &'static str = "";
    /// The sweep metrics kept when a sweep file names none.
    const SWEEP_METRICS: &'static [&'static str] =
        &["return", "return_std", "metric_mean", "terminated_fraction"];
    /// The sweep metrics only this env has (others are refused for it).
    const OWN_METRICS: &'static [&'static str] = &[];
}

/// Declares the envs, one line each: `module::Type as Variant = "name";`. Generates the
/// modules, [`EnvName`], [`EnvConfig`] and their per-env dispatch.
macro_rules! envs {
    ($($module:ident :: $ty:ident as $variant:ident = $name:literal;)*) => {
        $(pub mod $module;)*

        /// The envs the engine knows, by CLI name.
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum EnvName {
            $($variant,)*
        }

        impl EnvName {
            /// Every env, in declaration order.
            pub const ALL: &'static [EnvName] = &[$(EnvName::$variant,)*];

            pub fn as_str(self) -> &'static str {
                match self {
                    $(EnvName::$variant => $name,)*
                }
            }

            /// The env's tuned PPO settings ([`Env::PPO_PRESET`]).
            pub fn ppo_preset(self) -> &'static str {
                match self {
                    $(EnvName::$variant => <$module::$ty as $crate::envs::registry::Env>::PPO_PRESET,)*
                }
            }

            /// The sweep metrics kept when a sweep file names none ([`Env::SWEEP_METRICS`]).
            pub fn sweep_metrics(self) -> &'static [&'static str] {
                match self {
                    $(EnvName::$variant => <$module::$ty as $crate::envs::registry::Env>::SWEEP_METRICS,)*
                }
            }

            /// What the env states for the twin checks ([`Env::twin_set`]).
            pub fn twin_set(self) -> $crate::error::Result<$crate::gpu::twins::TwinSet> {
                match self {
                    $(EnvName::$variant => <$module::$ty as $crate::envs::registry::Env>::twin_set(),)*
                }
            }

            /// The sweep metrics only this env has ([`Env::OWN_METRICS`]).
            pub fn own_metrics(self) -> &'static [&'static str] {
                match self {
                    $(EnvName::$variant => <$module::$ty as $crate::envs::registry::Env>::OWN_METRICS,)*
                }
            }
        }

        /// Everything about a batch of one env except its size, for any env: what a policy's
        /// `config.json` stores to rebuild the env it was trained on. In TOML or JSON the
        /// env is named by the `name` key, the other keys being that env's config fields
        /// (`name = "octorotor"`, `decision = "episode"`, `[params.params] r3 = {...}`).
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(tag = "name")]
        pub enum EnvConfig {
            $(#[serde(rename = $name)] $variant(<$module::$ty as $crate::envs::registry::Env>::Config),)*
        }

        impl EnvConfig {
            /// The default configuration of env `name`.
            pub fn default_for(name: EnvName) -> Self {
                match name {
                    $(EnvName::$variant => EnvConfig::$variant(Default::default()),)*
                }
            }

            pub fn name(&self) -> EnvName {
                match self {
                    $(EnvConfig::$variant(_) => EnvName::$variant,)*
                }
            }

            /// The system-parameter distributions.
            pub fn params(&self) -> &$crate::randomize::ParamSet {
                match self {
                    $(EnvConfig::$variant(c) => <$module::$ty as $crate::envs::registry::Env>::params(c),)*
                }
            }

            pub fn params_mut(&mut self) -> &mut $crate::randomize::ParamSet {
                match self {
                    $(EnvConfig::$variant(c) => <$module::$ty as $crate::envs::registry::Env>::params_mut(c),)*
                }
            }

            /// Agent steps of one episode under a held action ([`Env::held_steps`]).
            pub fn held_steps(&self) -> u32 {
                match self {
                    $(EnvConfig::$variant(c) => <$module::$ty as $crate::envs::registry::Env>::held_steps(c),)*
                }
            }

            /// Sets the config up for an actor that holds one action per episode ([`Env::hold_actions`]).
            pub fn hold_actions(&mut self) {
                match self {
                    $(EnvConfig::$variant(c) => <$module::$ty as $crate::envs::registry::Env>::hold_actions(c),)*
                }
            }

            /// Env steps in an episode that ended, in `paramix bench`'s unit ([`Env::env_steps`]).
            pub fn env_steps(&self, end: &$crate::engine::EpisodeEnd) -> u64 {
                match self {
                    $(EnvConfig::$variant(_) => <$module::$ty as $crate::envs::registry::Env>::env_steps(end),)*
                }
            }

            /// Validates the configuration and returns the env's spec.
            pub fn spec(&self) -> $crate::error::Result<$crate::engine::EnvSpec> {
                use $crate::engine::EnvModel;
                match self {
                    $(EnvConfig::$variant(c) => Ok(<$module::$ty as $crate::envs::registry::Env>::from_config(c.clone())?.spec()),)*
                }
            }

            /// Builds a batch of `n` envs on `backend`.
            pub fn make(
                &self,
                n: usize,
                backend: &$crate::engine::Backend,
                opts: $crate::engine::RunnerOptions,
            ) -> $crate::error::Result<Box<dyn $crate::engine::VecEnv>> {
                match self {
                    $(EnvConfig::$variant(c) => $crate::engine::make_vec_env(
                        <$module::$ty as $crate::envs::registry::Env>::from_config(c.clone())?,
                        n,
                        backend,
                        opts,
                    ),)*
                }
            }
        }
    };
}
pub(crate) use envs;

use crate::envs::{EnvConfig, EnvName};

impl std::str::FromStr for EnvName {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        EnvName::ALL
            .iter()
            .copied()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| Error::UnknownEnv {
                name: s.to_string(),
                known: EnvName::ALL
                    .iter()
                    .map(|e| e.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

impl EnvConfig {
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
