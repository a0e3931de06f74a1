//! Checkpoints: everything a run needs to continue bit for bit (config, counters, metrics,
//! normaliser statistics, the current observation, model weights and Adam state as burnpack,
//! and the env batch's snapshot) in one file with a checksum, written atomically. A missing,
//! truncated or corrupted file is a typed error that says which.
//!
//! Layout: `PMXCKPT1`, then four sections each as a little-endian u64 length and its bytes
//! (state JSON, model burnpack, optimiser burnpack, env snapshot), then the FNV-1a 64 hash of
//! everything before it.

use std::path::Path;
use std::sync::Arc;

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::hash::fnv1a;
use crate::ppo::config::PpoConfig;
use crate::ppo::model::ActorCritic;
use crate::ppo::normalize::{ObsNormalizer, RewardScaler};
use crate::ppo::train::{Learner, UpdateMetrics};
use crate::report::write_atomic;

/// The checkpoint's name inside a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
const MAGIC: &[u8; 8] = b"PMXCKPT1";

/// The non-tensor part of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub config: PpoConfig,
    pub update: usize,
    pub global_step: u64,
    pub obs_norm: ObsNormalizer,
    pub rewards: RewardScaler,
    /// Raw current observation `[N, obs_dim]`.
    pub obs: Vec<f32>,
    pub history: Vec<UpdateMetrics>,
    pub time_s: f64,
}

/// A decoded checkpoint.
pub struct Checkpoint {
    pub state: TrainState,
    pub model: Vec<u8>,
    pub optim: Vec<u8>,
    pub env: Vec<u8>,
}

fn record_err(what: &str) -> impl Fn(burn::store::RecordError) -> Error + '_ {
    move |e| Error::Checkpoint {
        path: what.to_string(),
        msg: e.to_string(),
    }
}

impl Checkpoint {
    /// Captures `learner` (reads the env batch back from its runner).
    pub fn of(learner: &mut Learner, time_s: f64) -> Result<Self> {
        let state = TrainState {
            config: learner.config.clone(),
            update: learner.update,
            global_step: learner.global_step,
            obs_norm: learner.obs_norm.clone(),
            rewards: learner.rewards.clone(),
            obs: learner.current_obs()?,
            history: learner.history.clone(),
            time_s,
        };
        let model = learner
            .model
            .clone()
            .into_record()
            .into_bytes()
            .map_err(record_err("model"))?
            .to_vec();
        let optim = learner
            .optim
            .into_bytes()
            .map_err(record_err("optimiser"))?
            .to_vec();
        let env = learner.env.snapshot()?;
        Ok(Self {
            state,
            model,
            optim,
            env,
        })
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let json = serde_json::to_vec(&self.state).map_err(|e| Error::Checkpoint {
            path: "state".into(),
            msg: e.to_string(),
        })?;
        let mut out = MAGIC.to_vec();
        for part in [&json, &self.model, &self.optim, &self.env] {
            out.extend_from_slice(&(part.len() as u64).to_le_bytes());
            out.extend_from_slice(part);
        }
        let h = fnv1a(&[&out]);
        out.extend_from_slice(&h.to_le_bytes());
        Ok(out)
    }

    /// Decodes a checkpoint; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Self> {
        let err = |msg: &str| Error::Checkpoint {
            path: path.to_string(),
            msg: msg.to_string(),
        };
        if bytes.len() < MAGIC.len() + 8 || &bytes[..8] != MAGIC {
            return Err(err("not a paramix checkpoint (bad magic)"));
        }
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        if fnv1a(&[body]) != u64::from_le_bytes(tail.try_into().map_err(|_| err("truncated"))?) {
            return Err(err("checksum mismatch: the file is truncated or corrupted"));
        }
        let mut at = MAGIC.len();
        let mut parts = Vec::with_capacity(4);
        for _ in 0..4 {
            let len = body
                .get(at..at + 8)
                .ok_or_else(|| err("truncated section header"))?;
            let len = u64::from_le_bytes(len.try_into().map_err(|_| err("truncated"))?) as usize;
            let part = body
                .get(at + 8..at + 8 + len)
                .ok_or_else(|| err("truncated section"))?;
            parts.push(part.to_vec());
            at += 8 + len;
        }
        let state: TrainState =
            serde_json::from_slice(&parts[0]).map_err(|e| err(&format!("bad state: {e}")))?;
        let [_, model, optim, env]: [Vec<u8>; 4] = parts.try_into().map_err(|_| err("sections"))?;
        Ok(Self {
            state,
            model,
            optim,
            env,
        })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Reads `path`, or `path/checkpoint.bin` when `path` is a run directory.
    pub fn load(path: &Path) -> Result<Self> {
        let file = if path.is_dir() {
            path.join(CHECKPOINT_FILE)
        } else {
            path.to_path_buf()
        };
        let bytes = std::fs::read(&file).map_err(|e| Error::Checkpoint {
            path: file.display().to_string(),
            msg: if e.kind() == std::io::ErrorKind::NotFound {
                "no checkpoint there (train first, or check the path)".into()
            } else {
                e.to_string()
            },
        })?;
        Self::from_bytes(&bytes, &file.display().to_string())
    }

    /// The model's weights loaded into a fresh actor-critic on `device`.
    pub fn model_on(
        &self,
        device: &Device,
        obs_dim: usize,
        action_dim: usize,
    ) -> Result<ActorCritic> {
        let c = &self.state.config;
        let fresh = ActorCritic::new(
            obs_dim,
            action_dim,
            c.hidden,
            c.init_log_std,
            c.seed,
            device,
        );
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(self.model.clone()))
            .map_err(record_err("model"))?;
        fresh.try_load_record(record).map_err(record_err("model"))
    }

    /// The learner continued from this checkpoint: same config, weights, optimiser state,
    /// normalisers, env batch and counters.
    pub fn into_learner(self, gpu: Option<&Arc<GpuContext>>) -> Result<Learner> {
        let c = &self.state.config;
        let env = crate::ppo::train::make_env(c, c.num_envs, c.desync, gpu)?;
        self.resume_on(env)
    }

    /// The learner continued from this checkpoint on `env`, a batch the caller built the
    /// way the run built its own (e.g. a wrapper such as the blend mixer's, which the config
    /// does not describe); its snapshot is put back.
    pub fn resume_on(self, env: Box<dyn crate::engine::VecEnv>) -> Result<Learner> {
        let mut l = Learner::with_env(self.state.config.clone(), env)?;
        let (od, ad) = (l.spec().obs_dim(), l.spec().action_dim());
        l.model = self.model_on(&l.device.clone(), od, ad)?;
        l.optim = l
            .optim
            .from_bytes(Bytes::from_bytes_vec(self.optim))
            .map_err(record_err("optimiser"))?;
        l.env.restore(&self.env)?;
        let s = self.state;
        let n = s.obs.len();
        l.set_obs(s.obs).map_err(|_| Error::Checkpoint {
            path: "state".into(),
            msg: format!("{n} observation values for {} envs", l.config.num_envs),
        })?;
        (
            l.update,
            l.global_step,
            l.obs_norm,
            l.rewards,
            l.history,
            l.time_before_s,
        ) = (
            s.update,
            s.global_step,
            s.obs_norm,
            s.rewards,
            s.history,
            s.time_s,
        );
        Ok(l)
    }
}
