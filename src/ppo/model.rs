//! The actor-critic: two separate 2×64 tanh MLPs (policy mean and value) and a
//! state-independent log-std, orthogonally initialised (gain √2 for hidden layers, 0.01 for
//! the actor head, 1 for the critic head, zero biases) from the run's seed, plus the
//! diagonal-Gaussian log-density and entropy, and the map from policy actions in [−1, 1] to
//! the env's action bounds.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};

use super::tanh::tanh;
use crate::engine::rng::RngKey;
use crate::engine::spec::EnvSpec;

/// ln √(2π).
pub const LOG_SQRT_2PI: f32 = 0.918_938_5;

/// Three linear layers with tanh between them.
#[derive(Module, Debug)]
pub struct Mlp {
    pub l1: Linear,
    pub l2: Linear,
    pub out: Linear,
}

impl Mlp {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = tanh(self.l1.forward(x));
        let h = tanh(self.l2.forward(h));
        self.out.forward(h)
    }
}

/// A `[rows, cols]` matrix with orthonormal columns (rows ≥ cols) or rows, times `gain`:
/// Gram–Schmidt on Gaussian draws in f64, column signs fixed so the result is unique given
/// the draws (the sign convention of `torch.nn.init.orthogonal_`).
pub fn orthogonal(rows: usize, cols: usize, gain: f64, key: RngKey) -> Vec<f32> {
    let (tall, short) = (rows.max(cols), rows.min(cols));
    // Columns of a tall × short Gaussian matrix.
    let mut q: Vec<Vec<f64>> = (0..short)
        .map(|c| {
            (0..tall)
                .map(|r| key.normal((c * tall + r) as u32) as f64)
                .collect()
        })
        .collect();
    for c in 0..short {
        for p in 0..c {
            let dot: f64 = (0..tall).map(|r| q[c][r] * q[p][r]).sum();
            for r in 0..tall {
                q[c][r] -= dot * q[p][r];
            }
        }
        let norm = q[c].iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        q[c].iter_mut().for_each(|x| *x /= norm);
    }
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let v = if rows >= cols { q[c][r] } else { q[r][c] };
            out[r * cols + c] = (v * gain) as f32;
        }
    }
    out
}

/// A linear layer `[d_in, d_out]` with orthogonal weights and zero bias.
pub(crate) fn linear(d_in: usize, d_out: usize, gain: f64, key: RngKey, device: &Device) -> Linear {
    let w = orthogonal(d_in, d_out, gain, key);
    Linear {
        weight: Param::from_data(TensorData::new(w, [d_in, d_out]), device),
        bias: Some(Param::from_data(
            TensorData::new(vec![0.0f32; d_out], [d_out]),
            device,
        )),
    }
}

fn mlp(
    d_in: usize,
    hidden: usize,
    d_out: usize,
    head_gain: f64,
    seed: u64,
    which: u32,
    device: &Device,
) -> Mlp {
    let key = |layer: u32| RngKey::new(seed ^ 0x5eed_0000_0000_0000, which, layer);
    Mlp {
        l1: linear(d_in, hidden, std::f64::consts::SQRT_2, key(0), device),
        l2: linear(hidden, hidden, std::f64::consts::SQRT_2, key(1), device),
        out: linear(hidden, d_out, head_gain, key(2), device),
    }
}

/// Policy mean, value and log-std.
#[derive(Module, Debug)]
pub struct ActorCritic {
    pub actor: Mlp,
    pub critic: Mlp,
    /// `[action_dim]`.
    pub log_std: Param<Tensor<1>>,
}

impl ActorCritic {
    pub fn new(
        obs_dim: usize,
        action_dim: usize,
        hidden: usize,
        init_log_std: f32,
        seed: u64,
        device: &Device,
    ) -> Self {
        Self {
            actor: mlp(obs_dim, hidden, action_dim, 0.01, seed, 0, device),
            critic: mlp(obs_dim, hidden, 1, 1.0, seed, 1, device),
            log_std: Param::from_data(
                TensorData::new(vec![init_log_std; action_dim], [action_dim]),
                device,
            ),
        }
    }

    pub fn action_dim(&self) -> usize {
        self.log_std.val().dims()[0]
    }

    /// `[B, obs] → [B, action]`.
    pub fn mean(&self, obs: Tensor<2>) -> Tensor<2> {
        self.actor.forward(obs)
    }

    /// `[B, obs] → [B]`.
    pub fn value(&self, obs: Tensor<2>) -> Tensor<1> {
        self.critic.forward(obs).squeeze_dim(1)
    }

    /// Log-density of `actions` `[B, A]` under the policy at `obs`, the policy's entropy
    /// (the same for every row: the std does not depend on the state), and V(obs).
    pub fn evaluate(
        &self,
        obs: Tensor<2>,
        actions: Tensor<2>,
    ) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let (logp, entropy) = self.policy_terms(obs.clone(), actions);
        (logp, entropy, self.value(obs))
    }

    /// The actor's half of [`Self::evaluate`]: log-density of `actions` and entropy. It
    /// touches only the actor and the log-std, so its graph shares nothing with the
    /// critic's and the two halves can run (and back-propagate) on separate threads.
    pub fn policy_terms(&self, obs: Tensor<2>, actions: Tensor<2>) -> (Tensor<1>, Tensor<1>) {
        let mean = self.mean(obs);
        let log_std = self.log_std.val();
        let logp = gaussian_log_prob(mean, log_std.clone(), actions);
        let entropy = log_std
            .sum()
            .add_scalar(self.action_dim() as f32 * (0.5 + LOG_SQRT_2PI));
        (logp, entropy)
    }
}

/// Σ_j log N(a_j; μ_j, σ_j) per row.
pub fn gaussian_log_prob(mean: Tensor<2>, log_std: Tensor<1>, actions: Tensor<2>) -> Tensor<1> {
    let ls = log_std.unsqueeze_dim::<2>(0);
    let z = (actions - mean) * ls.clone().neg().exp();
    let a = z.dims()[1] as f32;
    (z.square().mul_scalar(-0.5) - ls)
        .sum_dim(1)
        .squeeze_dim::<1>(1)
        .sub_scalar(a * LOG_SQRT_2PI)
}

/// Per action dimension, the map from policy actions (unbounded; [−1, 1] spans the range)
/// to the env's bounds: centre + half · clamp(a, lo, hi), where a bounded entry has
/// lo, hi = ∓1, centre = (lo + hi)/2, half = (hi − lo)/2 of its range, and an unbounded one
/// ∓∞, 0 and 1 (the identity).
#[derive(Clone, Debug, PartialEq)]
pub struct ActionBounds {
    pub lo: Vec<f32>,
    pub hi: Vec<f32>,
    pub centre: Vec<f32>,
    pub half: Vec<f32>,
}

impl ActionBounds {
    pub fn of(spec: &EnvSpec) -> Self {
        let mut b = Self {
            lo: Vec::new(),
            hi: Vec::new(),
            centre: Vec::new(),
            half: Vec::new(),
        };
        for f in &spec.action {
            let bounded = f.lo.is_finite() && f.hi.is_finite();
            let (lo, hi, centre, half) = if bounded {
                (-1.0, 1.0, 0.5 * (f.lo + f.hi), 0.5 * (f.hi - f.lo))
            } else {
                (f32::NEG_INFINITY, f32::INFINITY, 0.0, 1.0)
            };
            b.lo.push(lo);
            b.hi.push(hi);
            b.centre.push(centre);
            b.half.push(half);
        }
        b
    }
}

/// Maps policy actions `[N, action_dim]` to the env's bounds with [`ActionBounds`].
pub fn to_env_actions(spec: &EnvSpec, actions: &[f32]) -> Vec<f32> {
    let b = ActionBounds::of(spec);
    let d = spec.action_dim();
    actions
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let j = i % d;
            b.centre[j] + b.half[j] * a.clamp(b.lo[j], b.hi[j])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_columns_are_orthonormal_times_gain() {
        for (r, c) in [(3, 64), (64, 64), (64, 1)] {
            let w = orthogonal(r, c, 2.0, RngKey::new(3, 0, 0));
            let (tall, short) = (r.max(c), r.min(c));
            let at = |i: usize, k: usize| if r >= c { w[k * c + i] } else { w[i * c + k] } as f64;
            for i in 0..short {
                for j in 0..short {
                    let dot: f64 = (0..tall).map(|k| at(i, k) * at(j, k)).sum();
                    let want = if i == j { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{r}×{c}: <{i},{j}> = {dot}");
                }
            }
        }
    }
}
