//! Running mean and variance (the parallel-merge form Gymnasium's `RunningMeanStd` uses),
//! the observation normaliser built on it and the discounted-return reward scaler. Host-side
//! f64 statistics, saved in every checkpoint.

use serde::{Deserialize, Serialize};

/// Per-dimension running mean and (population) variance over every row seen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    /// Rows seen (starts at 1e-4 as in Gymnasium, so the first batch dominates).
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges a batch of rows `[n, dim]` (row-major).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        let n = rows.len() / d;
        if n == 0 {
            return;
        }
        let mut bmean = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for (m, &x) in bmean.iter_mut().zip(r) {
                *m += x as f64;
            }
        }
        bmean.iter_mut().for_each(|m| *m /= n as f64);
        let mut bvar = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for ((v, &x), m) in bvar.iter_mut().zip(r).zip(&bmean) {
                *v += (x as f64 - m) * (x as f64 - m);
            }
        }
        bvar.iter_mut().for_each(|v| *v /= n as f64);
        self.merge(&bmean, &bvar, n);
    }

    /// Merges a batch of `n` rows given by its mean and population variance (computed where
    /// the rows are, e.g. on the device).
    pub fn merge(&mut self, bmean: &[f64], bvar: &[f64], n: usize) {
        if n == 0 {
            return;
        }
        let (na, nb) = (self.count, n as f64);
        let tot = na + nb;
        for j in 0..self.dim() {
            let delta = bmean[j] - self.mean[j];
            let m2 = self.var[j] * na + bvar[j] * nb + delta * delta * na * nb / tot;
            self.mean[j] += delta * nb / tot;
            self.var[j] = m2 / tot;
        }
        self.count = tot;
    }
}

/// Observation normaliser: clip((x − μ)/√(σ² + 1e-8), ±clip), or the identity when off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    pub enabled: bool,
    pub clip: f32,
    pub stats: RunningMeanStd,
}

impl ObsNormalizer {
    pub fn new(dim: usize, enabled: bool, clip: f32) -> Self {
        Self {
            enabled,
            clip,
            stats: RunningMeanStd::new(dim),
        }
    }

    /// Per-dimension 1/√(σ² + 1e-8).
    pub fn scale(&self) -> Vec<f64> {
        self.stats
            .var
            .iter()
            .map(|v| 1.0 / (v + 1e-8).sqrt())
            .collect()
    }

    /// Normalised copy of `rows` with the current statistics.
    pub fn apply(&self, rows: &[f32]) -> Vec<f32> {
        if !self.enabled {
            return rows.to_vec();
        }
        let d = self.stats.dim();
        let scale = self.scale();
        rows.iter()
            .enumerate()
            .map(|(i, &x)| {
                let j = i % d;
                (((x as f64 - self.stats.mean[j]) * scale[j]) as f32).clamp(-self.clip, self.clip)
            })
            .collect()
    }

    /// Updates the statistics with `rows`, then normalises them (Gymnasium's order).
    pub fn update_apply(&mut self, rows: &[f32]) -> Vec<f32> {
        if self.enabled {
            self.stats.update(rows);
        }
        self.apply(rows)
    }
}

/// Multiplies rewards by a fixed factor, then (when enabled) divides them by the running std
/// of each env's discounted return (Gymnasium's `NormalizeReward`), resetting an env's
/// return when its episode ends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardScaler {
    pub factor: f32,
    pub enabled: bool,
    pub gamma: f64,
    pub clip: f32,
    pub returns: Vec<f64>,
    pub stats: RunningMeanStd,
}

impl RewardScaler {
    pub fn new(num_envs: usize, factor: f32, enabled: bool, gamma: f32, clip: f32) -> Self {
        Self {
            factor,
            enabled,
            gamma: gamma as f64,
            clip,
            returns: vec![0.0; num_envs],
            stats: RunningMeanStd::new(1),
        }
    }

    /// Scaled rewards of one step; `ended[i]` resets env i's return after this step.
    pub fn scale(&mut self, reward: &[f32], ended: &[bool]) -> Vec<f32> {
        let reward: Vec<f32> = reward.iter().map(|r| r * self.factor).collect();
        if !self.enabled {
            return reward;
        }
        for (g, &r) in self.returns.iter_mut().zip(&reward) {
            *g = *g * self.gamma + r as f64;
        }
        let rows: Vec<f32> = self.returns.iter().map(|&g| g as f32).collect();
        self.stats.update(&rows);
        for (g, &e) in self.returns.iter_mut().zip(ended) {
            if e {
                *g = 0.0;
            }
        }
        let s = 1.0 / (self.stats.var[0] + 1e-8).sqrt();
        reward
            .iter()
            .map(|&r| ((r as f64 * s) as f32).clamp(-self.clip, self.clip))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_statistics_equal_the_whole_sample() {
        // Two batches of 2-d rows merged incrementally vs the population moments of all rows.
        let a = [1.0f32, 10.0, 2.0, 20.0, 3.0, 30.0];
        let b = [4.0f32, 40.0, 5.0, 50.0];
        let mut s = RunningMeanStd {
            mean: vec![0.0; 2],
            var: vec![1.0; 2],
            count: 0.0,
        };
        s.update(&a);
        s.update(&b);
        assert!(
            (s.mean[0] - 3.0).abs() < 1e-12 && (s.mean[1] - 30.0).abs() < 1e-12,
            "{:?}",
            s.mean
        );
        assert!(
            (s.var[0] - 2.0).abs() < 1e-12 && (s.var[1] - 200.0).abs() < 1e-9,
            "{:?}",
            s.var
        );
        assert_eq!(s.count, 5.0);
    }

    #[test]
    fn gymnasium_prior_count_and_normalised_output() {
        let mut n = ObsNormalizer::new(1, true, 10.0);
        let out = n.update_apply(&[2.0, 4.0]);
        // count 1e-4 prior with mean 0, var 1: mean ≈ 3, var ≈ 1 (batch var 1, prior var 1, small shift).
        assert!((n.stats.mean[0] - 3.0).abs() < 1e-3, "{:?}", n.stats);
        assert!(
            (out[0] + 1.0).abs() < 1e-2 && (out[1] - 1.0).abs() < 1e-2,
            "{out:?}"
        );
        let clipped = n.apply(&[1e6]);
        assert_eq!(clipped, vec![10.0]);
        let off = ObsNormalizer::new(1, false, 10.0);
        assert_eq!(off.apply(&[5.0]), vec![5.0]);
    }

    #[test]
    fn reward_scaler_divides_by_the_return_std_and_resets_on_episode_end() {
        let mut r = RewardScaler::new(1, 1.0, true, 0.5, 10.0);
        r.scale(&[1.0], &[false]);
        assert_eq!(r.returns, vec![1.0]);
        r.scale(&[1.0], &[true]);
        assert_eq!(r.returns, vec![0.0], "return resets after the episode ends");
        // Returns seen: 1, 1.5 → var 0.0625 (population), plus the 1e-4 prior's pull.
        let s = r.stats.var[0];
        let out = r.scale(&[0.5], &[false]);
        assert!(
            out[0] > 0.5,
            "scaled up when the return std is below 1: {out:?} (var {s})"
        );
        let mut fixed = RewardScaler::new(1, 0.25, false, 0.5, 10.0);
        assert_eq!(fixed.scale(&[2.0], &[false]), vec![0.5]);
    }
}
