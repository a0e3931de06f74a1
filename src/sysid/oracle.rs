//! The oracle: the true parameters, or Normal(true, σ) per parameter with one draw per
//! env and episode (the study's "oracle + noise" robustness test, σ = 0.5·R0 there).
//! Draws: `RngKey::new(seed, global env, episode).normal(ESTIMATOR + j)` for parameter j.

use crate::engine::rng::{streams, RngKey};
use crate::engine::VecEnv;
use crate::error::{Error, Result};
use crate::sysid::{check_envs, check_sigma, Estimate, Estimator, Method};

pub struct Oracle {
    /// Indices into ξ of the parameters told, with their names.
    params: Vec<(usize, String)>,
    sigma: f32,
    seed: u64,
    env_offset: u32,
    /// Episodes begun per env (the noise draw's counter).
    episodes: Vec<u32>,
}

impl Oracle {
    /// The oracle of the parameters `names` of `env`; `sigma` (in each parameter's unit) 0
    /// gives the exact values.
    pub fn new(
        env: &dyn VecEnv,
        names: &[&str],
        sigma: f32,
        seed: u64,
        env_offset: usize,
    ) -> Result<Self> {
        check_sigma("oracle sigma", sigma)?;
        let spec = env.spec();
        let params = names
            .iter()
            .map(|&n| {
                spec.params
                    .iter()
                    .position(|p| p.name == n)
                    .map(|j| (j, n.to_string()))
                    .ok_or_else(|| {
                        Error::config(
                            "oracle",
                            format!("env {} has no parameter `{n}`", spec.name),
                        )
                    })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            params,
            sigma,
            seed,
            env_offset: env_offset as u32,
            episodes: vec![0; env.num_envs()],
        })
    }
}

impl Estimator for Oracle {
    fn method(&self) -> Method {
        if self.sigma > 0.0 {
            Method::Noisy
        } else {
            Method::Oracle
        }
    }

    fn names(&self) -> Vec<String> {
        self.params.iter().map(|(_, n)| n.clone()).collect()
    }

    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        check_envs(envs, self.episodes.len())?;
        for &e in envs {
            self.episodes[e] += 1;
        }
        Ok(())
    }

    fn update(&mut self, _env: &mut dyn VecEnv, _rows: usize) -> Result<()> {
        Ok(())
    }

    fn estimate(&mut self, env: &mut dyn VecEnv) -> Result<Estimate> {
        let p = env.spec().num_params();
        let xi = env.xi()?;
        let n = env.num_envs();
        let mut mean = Vec::with_capacity(n * self.params.len());
        for e in 0..n {
            let key = RngKey::new(self.seed, self.env_offset + e as u32, self.episodes[e]);
            for (k, (j, _)) in self.params.iter().enumerate() {
                let noise = if self.sigma > 0.0 {
                    self.sigma * key.normal(streams::ESTIMATOR + k as u32)
                } else {
                    0.0
                };
                mean.push(xi[e * p + j] + noise);
            }
        }
        Ok(Estimate {
            names: self.names(),
            n,
            std: vec![self.sigma; mean.len()],
            mean,
        })
    }
}
