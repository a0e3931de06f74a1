//! Generalised advantage estimation over a [T, N] rollout that tells termination from
//! truncation: a terminated step has no future (next value 0), a truncated one bootstraps
//! from the value of its final observation (the env was reset in the same step, so the next
//! row's observation belongs to another episode), and the λ-trace is cut at either.

/// One rollout's per-step quantities, each `[T, N]` row-major (step-major).
pub struct GaeInput<'a> {
    pub num_envs: usize,
    pub rewards: &'a [f32],
    /// V(s_t) under the rollout's policy.
    pub values: &'a [f32],
    pub terminated: &'a [bool],
    /// Terminated or truncated.
    pub ended: &'a [bool],
    /// V(final observation) where the step ended by truncation (other entries unused).
    pub final_values: &'a [f32],
    /// `[N]`: V(s_T), the observation after the last step.
    pub last_values: &'a [f32],
}

/// Advantages and returns (advantage + value), both `[T, N]`.
pub fn gae(x: &GaeInput, gamma: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let n = x.num_envs;
    let len = x.rewards.len();
    let t_max = len / n;
    let mut adv = vec![0.0f32; len];
    let mut carry = vec![0.0f32; n];
    for t in (0..t_max).rev() {
        for e in 0..n {
            let i = t * n + e;
            let next_value = if x.terminated[i] {
                0.0
            } else if x.ended[i] {
                x.final_values[i]
            } else if t + 1 == t_max {
                x.last_values[e]
            } else {
                x.values[i + n]
            };
            let delta = x.rewards[i] + gamma * next_value - x.values[i];
            let trace = if x.ended[i] { 0.0 } else { carry[e] };
            carry[e] = delta + gamma * lambda * trace;
            adv[i] = carry[e];
        }
    }
    let returns = adv.iter().zip(x.values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two envs, four steps, γ = λ = 0.5. Env 0 is truncated at t = 1 (final value 10) and
    /// terminated at t = 2; env 1 never ends. By hand, env 0:
    ///   t=3: δ = 4 + 0.5·3 − 2 = 3.5                 A = 3.5
    ///   t=2: terminated, δ = 3 + 0 − 1.5 = 1.5        A = 1.5 (trace cut)
    ///   t=1: truncated, δ = 2 + 0.5·10 − 1 = 6        A = 6   (trace cut)
    ///   t=0: δ = 1 + 0.5·1 − 0.5 = 1                  A = 1 + 0.25·6 = 2.5
    /// env 1 (r = 0, V = 0, V(s_T) = 4): A3 = 2, A2 = 0.5, A1 = 0.125, A0 = 0.03125.
    #[test]
    fn hand_computed_example_with_a_truncation_and_a_termination() {
        let rewards = [1.0, 0.0, 2.0, 0.0, 3.0, 0.0, 4.0, 0.0];
        let values = [0.5, 0.0, 1.0, 0.0, 1.5, 0.0, 2.0, 0.0];
        let terminated = [false, false, false, false, true, false, false, false];
        let ended = [false, false, true, false, true, false, false, false];
        let final_values = [0.0, 0.0, 10.0, 0.0, 99.0, 0.0, 0.0, 0.0];
        let x = GaeInput {
            num_envs: 2,
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            ended: &ended,
            final_values: &final_values,
            last_values: &[3.0, 4.0],
        };
        let (adv, ret) = gae(&x, 0.5, 0.5);
        let want_adv = [2.5, 0.03125, 6.0, 0.125, 1.5, 0.5, 3.5, 2.0];
        for (a, w) in adv.iter().zip(want_adv) {
            assert!((a - w).abs() < 1e-6, "{adv:?}");
        }
        let want_ret = [3.0, 0.03125, 7.0, 0.125, 3.0, 0.5, 5.5, 2.0];
        for (r, w) in ret.iter().zip(want_ret) {
            assert!((r - w).abs() < 1e-6, "{ret:?}");
        }
    }

    #[test]
    fn lambda_one_gives_discounted_returns_minus_values() {
        // One env, no ends: A_t = Σ γ^k r_{t+k} + γ^{T−t} V(s_T) − V(s_t).
        let x = GaeInput {
            num_envs: 1,
            rewards: &[1.0, 1.0, 1.0],
            values: &[0.2, 0.3, 0.4],
            terminated: &[false; 3],
            ended: &[false; 3],
            final_values: &[0.0; 3],
            last_values: &[2.0],
        };
        let (adv, _) = gae(&x, 0.9, 1.0);
        let want0 = 1.0 + 0.9 + 0.81 + 0.729 * 2.0 - 0.2;
        assert!((adv[0] - want0).abs() < 1e-5, "{adv:?}");
    }
}
