//! A batch whose every episode draws one of several parameter distributions (the
//! "conditions") and then ξ from it: a mixture of joint distributions, which one
//! distribution per parameter cannot express (the blending study's `mixture` training
//! distribution: general, limits only, tremor only or weakness only, one per episode).
//!
//! At a reset and whenever an env's episode ends, the env draws condition c uniformly from
//! stream [`COND_STREAM`] of key (seed ^ [`SALT`], env, episode) and its parameters from
//! that condition's distributions on the engine's parameter streams of the same key, and
//! they are written with `set_xi` before its next step (autoreset is same-step, so the new
//! episode's first step already runs under them; the assist env's start state does not
//! depend on ξ). Everything else is the inner batch's. Deterministic in the seed, and its
//! snapshot holds the episode counters, so a resumed run draws what an uninterrupted one
//! would.

use crate::engine::rng::RngKey;
use crate::engine::spec::{EnvSpec, RolloutStats, StepBatch, VecEnv};
use crate::error::{Error, Result};
use crate::randomize::{PackedParams, ParamSet, MAX_PARAMS};

/// Salt of the mixture's keys.
pub const SALT: u64 = 0x6d17_0000_0000_0000;
/// The stream of the condition draw (below the engine's parameter streams).
pub const COND_STREAM: u32 = 77;

/// The batch with one condition per episode.
pub struct MixtureEnv {
    inner: Box<dyn VecEnv>,
    names: Vec<String>,
    packed: Vec<PackedParams>,
    seed: u64,
    /// Episodes begun per env (the key's episode counter).
    episodes: Vec<u32>,
    /// The condition each env's current episode drew.
    current: Vec<usize>,
    /// Episodes begun per condition.
    drawn: Vec<u64>,
}

const SNAPSHOT_MAGIC: &[u8; 8] = b"PMXMIXT1";

impl MixtureEnv {
    /// `conditions`: (name, distribution) pairs, at least one, each a set of `inner`'s
    /// parameters without a table (every parameter drawn from its own distribution).
    pub fn new(inner: Box<dyn VecEnv>, conditions: Vec<(String, ParamSet)>) -> Result<Self> {
        if conditions.is_empty() {
            return Err(Error::config("conditions", "a mixture needs at least one"));
        }
        let p = inner.spec().num_params();
        for (name, set) in &conditions {
            if set.specs().len() != p || set.table_rows().is_some() {
                return Err(Error::config(
                    "conditions",
                    format!(
                        "`{name}` is not a set of the {} env's parameters without a table",
                        inner.spec().name
                    ),
                ));
            }
        }
        let n = inner.num_envs();
        let k = conditions.len();
        Ok(Self {
            inner,
            names: conditions.iter().map(|(n, _)| n.clone()).collect(),
            packed: conditions.iter().map(|(_, s)| s.to_gpu()).collect(),
            seed: 0,
            episodes: vec![0; n],
            current: vec![0; n],
            drawn: vec![0; k],
        })
    }

    /// The conditions' names, in the order given.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Episodes begun under each condition so far.
    pub fn drawn(&self) -> &[u64] {
        &self.drawn
    }

    /// The condition of each env's current episode.
    pub fn current(&self) -> &[usize] {
        &self.current
    }

    /// Draws a condition and ξ for each of `envs` (a new episode each) and writes them.
    fn draw(&mut self, envs: &[usize]) -> Result<()> {
        if envs.is_empty() {
            return Ok(());
        }
        let p = self.inner.spec().num_params();
        let mut rows = Vec::with_capacity(envs.len() * p);
        for &e in envs {
            let key = RngKey::new(self.seed ^ SALT, e as u32, self.episodes[e]);
            let c = key.index(COND_STREAM, self.packed.len() as u32) as usize;
            let mut out = [0.0f32; MAX_PARAMS];
            self.packed[c].sample_into(p, &key, &mut out);
            rows.extend_from_slice(&out[..p]);
            self.episodes[e] += 1;
            self.current[e] = c;
            self.drawn[c] += 1;
        }
        self.inner.set_xi(envs, &rows)
    }
}

impl VecEnv for MixtureEnv {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn backend_name(&self) -> String {
        self.inner.backend_name()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let obs = self.inner.reset(seed)?;
        self.seed = seed;
        self.episodes.iter_mut().for_each(|e| *e = 0);
        self.drawn.iter_mut().for_each(|d| *d = 0);
        let all: Vec<usize> = (0..self.num_envs()).collect();
        self.draw(&all)?;
        Ok(obs)
    }
    fn step(&mut self, actions: &[f32]) -> Result<StepBatch> {
        let batch = self.inner.step(actions)?;
        let ended: Vec<usize> = batch.ended.iter().map(|e| e.env).collect();
        self.draw(&ended)?;
        Ok(batch)
    }
    fn rollout(&mut self, actions: &[f32], k: u32) -> Result<RolloutStats> {
        crate::engine::spec::rollout_by_steps(self, actions, k)
    }
    crate::engine::spec::delegate_to_inner!();
    fn snapshot(&mut self) -> Result<Vec<u8>> {
        let mut out = crate::engine::spec::wrap_snapshot(SNAPSHOT_MAGIC, &self.inner.snapshot()?);
        out.extend_from_slice(&self.seed.to_le_bytes());
        for e in &self.episodes {
            out.extend_from_slice(&e.to_le_bytes());
        }
        for &c in &self.current {
            out.extend_from_slice(&(c as u32).to_le_bytes());
        }
        for d in &self.drawn {
            out.extend_from_slice(&d.to_le_bytes());
        }
        Ok(out)
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let bad = |msg: &str| Error::Checkpoint {
            path: "mixture env snapshot".into(),
            msg: msg.into(),
        };
        let (inner, rest) = crate::engine::spec::unwrap_snapshot(SNAPSHOT_MAGIC, bytes, "mixture")?;
        let n = self.num_envs();
        let k = self.drawn.len();
        if rest.len() != 8 + 4 * n + 4 * n + 8 * k {
            return Err(bad("the mixture part has the wrong size"));
        }
        self.inner.restore(inner)?;
        let u32_at =
            |o: usize| u32::from_le_bytes([rest[o], rest[o + 1], rest[o + 2], rest[o + 3]]);
        let mut s = [0u8; 8];
        s.copy_from_slice(&rest[..8]);
        self.seed = u64::from_le_bytes(s);
        for e in 0..n {
            self.episodes[e] = u32_at(8 + 4 * e);
            self.current[e] = u32_at(8 + 4 * n + 4 * e) as usize;
        }
        for c in 0..k {
            let o = 8 + 8 * n + 8 * c;
            s.copy_from_slice(&rest[o..o + 8]);
            self.drawn[c] = u64::from_le_bytes(s);
        }
        if self.current.iter().any(|&c| c >= k) {
            return Err(bad("a condition index outside the mixture"));
        }
        Ok(())
    }
}
