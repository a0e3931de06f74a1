//! The dummy env (EnvPool's `dummy`): no physics, only what the runners' plumbing needs to
//! be tested on — per-env parameters, autoreset, termination vs truncation, traces and
//! measurements. The CPU twin of `shaders/envs/dummy/dummy.wgsl` (`TWINS`).
//!
//! | obs index | meaning |
//! |---|---|
//! | 0 | gain ξ₀ |
//! | 1 | steps taken in this episode |
//! | 2 | the last action |
//! | 3 | a Uniform(0, 1) drawn at reset (stream `RESET`) |
//!
//! | action index | meaning | range |
//! |---|---|---|
//! | 0 | a | [−1, 1] |
//!
//! Reward gain·a per step. Terminated when a reaches +1; truncated after `length` steps
//! (ξ₁, per env). Measurements per step: the gain and the step count (for sensor-noise
//! tests on a known value). Autoreset is same-step.

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use crate::engine::rng::{streams, RngKey};
use crate::envs::Env;
use crate::engine::spec::{EnvModel, EnvSpec, Field, StepOutcome, TraceSink, MAX_ACTION};
use crate::error::Result;
use crate::gpu::shader::{wgsl, Wgsl};
use crate::gpu::twins::{layout, twins, Layout, Twins};
use crate::randomize::{deserialize_over, ParamSet, ParamSpec, MAX_PARAMS};

/// The env's WGSL.
pub const WGSL: [Wgsl; 1] = [wgsl!("envs/dummy/dummy.wgsl")];

pub(crate) const TWINS: Twins = twins!(WGSL[0];
    "env_make_params" => <Dummy as EnvModel>::make_params,
    "env_reset" => <Dummy as EnvModel>::reset,
    "env_step" => <Dummy as EnvModel>::step,
    "env_observe" => <Dummy as EnvModel>::observe,
);

/// The layouts of [`State`] and [`Params`] against the shader's.
pub(crate) fn layouts() -> Vec<Layout> {
    vec![
        layout!(WGSL[0], "State" = State { step, start, last_a, _pad => "_pad0" }),
        layout!(WGSL[0], "Params" = Params { gain, length, _pad => ["_pad0", "_pad1"] }),
    ]
}

/// The dummy env's configuration: only its parameter set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DummyConfig {
    /// System parameters: `gain`, `length`.
    #[serde(deserialize_with = "deserialize_params")]
    pub params: ParamSet,
}

fn deserialize_params<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ParamSet, D::Error> {
    deserialize_over(d, &param_specs())
}

impl Default for DummyConfig {
    fn default() -> Self {
        Self {
            params: ParamSet::defaults(&param_specs()),
        }
    }
}

/// The system parameters, in the order `env_make_params` reads them.
pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: "gain",
            unit: "",
            doc: "reward per unit of action",
            min: -100.0,
            max: 100.0,
            default: 1.0,
        },
        ParamSpec {
            name: "length",
            unit: "steps",
            doc: "episode length (rounded to a whole number of steps)",
            min: 1.0,
            max: 1.0e6,
            default: 10.0,
        },
    ]
}

/// Mirrors `State` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct State {
    pub step: u32,
    pub start: f32,
    pub last_a: f32,
    pub _pad: u32,
}

/// Mirrors `Params` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Params {
    pub gain: f32,
    pub length: u32,
    pub _pad: [u32; 2],
}

/// The dummy env model.
#[derive(Clone, Debug, Default)]
pub struct Dummy {
    pub config: DummyConfig,
}

impl Dummy {
    pub fn new(config: DummyConfig) -> Result<Self> {
        Ok(Self { config })
    }
}

impl Env for Dummy {
    type Config = DummyConfig;

    fn from_config(config: DummyConfig) -> Result<Self> {
        Self::new(config)
    }
    fn params(config: &DummyConfig) -> &ParamSet {
        &config.params
    }
    fn params_mut(config: &mut DummyConfig) -> &mut ParamSet {
        &mut config.params
    }
    /// An episode's length differs per env; a held action is one agent step.
    fn held_steps(_: &DummyConfig) -> u32 {
        1
    }
}

impl EnvModel for Dummy {
    type State = State;
    type Params = Params;

    fn spec(&self) -> EnvSpec {
        let inf = f32::INFINITY;
        EnvSpec {
            name: "dummy",
            obs: vec![
                Field::new("gain", "", -100.0, 100.0, "ξ₀"),
                Field::new("step", "steps", 0.0, inf, "steps taken in this episode"),
                Field::new("last_action", "", -1.0, 1.0, "the last action"),
                Field::new("start", "", 0.0, 1.0, "a uniform drawn at reset"),
            ],
            action: vec![Field::new(
                "a",
                "",
                -1.0,
                1.0,
                "reward gain·a; +1 terminates",
            )],
            action_default: vec![0.0],
            params: self.config.params.specs().to_vec(),
            trace: vec![
                Field::new("step", "steps", 0.0, inf, "step count"),
                Field::new("reward", "", -inf, inf, "step reward"),
            ],
            measure: vec![
                Field::new("gain", "", -inf, inf, "the gain, as a sensor would read it"),
                Field::new("step", "steps", 0.0, inf, "step count"),
            ],
            metric: "action",
            aux: "steps",
        }
    }

    fn param_set(&self) -> &ParamSet {
        &self.config.params
    }

    fn wgsl(&self) -> &'static [Wgsl] {
        &WGSL
    }

    fn wgsl_consts(&self) -> String {
        String::new()
    }

    fn make_params(&self, xi: &[f32; MAX_PARAMS], _key: &RngKey) -> Params {
        Params {
            gain: xi[0],
            length: xi[1].round() as u32,
            _pad: [0; 2],
        }
    }

    fn reset(&self, p: &Params, key: &RngKey, desync: bool) -> State {
        let mut s = State {
            start: key.uniform(streams::RESET),
            ..State::default()
        };
        if desync {
            s.step = key.index(streams::RESET + 1, p.length);
        }
        s
    }

    fn step(
        &self,
        p: &Params,
        s: &mut State,
        a: &[f32; MAX_ACTION],
        key: &RngKey,
        trace: &mut TraceSink,
    ) -> StepOutcome {
        s.step += 1;
        s.last_a = a[0];
        let reward = p.gain * a[0];
        if trace.measuring() {
            trace.measure(&[p.gain, s.step as f32], key, s.step);
        }
        if trace.enabled() {
            trace.push(&[s.step as f32, reward]);
        } else {
            trace.t += 1;
        }
        let terminated = a[0] >= 1.0;
        StepOutcome {
            reward,
            metric: a[0],
            inner_steps: 1,
            aux: s.step as f32,
            terminated,
            truncated: !terminated && s.step >= p.length,
        }
    }

    fn observe(&self, p: &Params, s: &State, obs: &mut [f32]) {
        obs[0] = p.gain;
        obs[1] = s.step as f32;
        obs[2] = s.last_a;
        obs[3] = s.start;
    }
}
