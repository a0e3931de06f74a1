//! The mixers: how the mixer's action (one number per sub-policy) and the N sub-policies'
//! mean actions πᵢ(s) become the env action. Each is evaluated for every env and every
//! policy in one batched tensor pass by [`crate::blend::PolicyBank::mix`]; the functions
//! here are the per-env reference the batched pass is tested against.
//!
//! | mixer | sees | mixer action | weights w | env action |
//! |---|---|---|---|---|
//! | `linear` | ξ̂ | w ∈ [0, N]ᴺ | w itself | (1/N)·Σᵢ wᵢ·πᵢ(s) (the study's) |
//! | `convex` | ξ̂ | logits z ∈ [−L, L]ᴺ | softmax(z) | Σᵢ wᵢ·πᵢ(s) |
//! | `gated` | ξ̂ and s | logits z ∈ [−L, L]ᴺ | softmax(z), state-dependent | Σᵢ wᵢ·πᵢ(s) |
//! | `product` | ξ̂ and s | logits z ∈ [−L, L]ᴺ | softmax(z) | Σᵢ (wᵢ/σᵢ²)·πᵢ(s) / Σᵢ (wᵢ/σᵢ²), per action entry |
//!
//! `linear` can shrink the motion (Σw < N scales it down); the other three give a convex
//! combination of the sub-actions, so the action always lies in their hull. `product` is the
//! multiplicative composition of the sub-policies' Gaussians N(πᵢ(s), σᵢ²) with exponents wᵢ
//! (MCP): the product's mean is the precision-weighted mean above. Its weights are a
//! softmax, not MCP's independent sigmoids: the mean is unchanged by a common factor on
//! every wᵢ, so both reach the same actions. L = [`LOGIT_BOUND`] lets one weight reach
//! 1 − 2e⁻⁸ ≈ 0.9993 of three.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The logits' bound L: z ∈ [−L, L].
pub const LOGIT_BOUND: f32 = 4.0;

/// How the sub-policies' actions are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MixerKind {
    Linear,
    Convex,
    Gated,
    Product,
}

impl MixerKind {
    pub const ALL: [MixerKind; 4] = [
        MixerKind::Linear,
        MixerKind::Convex,
        MixerKind::Gated,
        MixerKind::Product,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            MixerKind::Linear => "linear",
            MixerKind::Convex => "convex",
            MixerKind::Gated => "gated",
            MixerKind::Product => "product",
        }
    }

    /// Whether the mixer observes the env's own observation s beside ξ̂.
    pub fn sees_state(self) -> bool {
        matches!(self, MixerKind::Gated | MixerKind::Product)
    }

    /// Whether the mixer's action is a vector of logits (softmax weights).
    pub fn logits(self) -> bool {
        !matches!(self, MixerKind::Linear)
    }

    /// The bounds of each entry of the mixer's action for `n` sub-policies.
    pub fn action_bounds(self, n: usize) -> (f32, f32) {
        match self {
            MixerKind::Linear => (0.0, n as f32),
            _ => (-LOGIT_BOUND, LOGIT_BOUND),
        }
    }

    /// The action that weighs every sub-policy alike (w = 1, or z = 0).
    pub fn neutral_action(self) -> f32 {
        match self {
            MixerKind::Linear => 1.0,
            _ => 0.0,
        }
    }

    /// A comma-separated list (`linear,convex,gated,product`, or `all`), each named once.
    pub fn parse_list(s: &str) -> Result<Vec<MixerKind>> {
        if s.trim() == "all" {
            return Ok(Self::ALL.to_vec());
        }
        let mut out = Vec::new();
        for part in s.split(',') {
            let k: MixerKind = part.trim().parse()?;
            if out.contains(&k) {
                return Err(Error::config(
                    "mixer",
                    format!("`{}` is named twice in `{s}`", k.as_str()),
                ));
            }
            out.push(k);
        }
        Ok(out)
    }
}

impl fmt::Display for MixerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for MixerKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                Error::config(
                    "mixer",
                    format!("unknown mixer `{s}` (one of linear, convex, gated, product)"),
                )
            })
    }
}

/// softmax(z), computed from its largest entry (so it cannot overflow).
pub fn softmax(z: &[f32]) -> Vec<f32> {
    let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f64> = z.iter().map(|&x| ((x - m) as f64).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|&x| (x / s) as f32).collect()
}

/// The weights one env's mixer action `z` (N entries, already inside its bounds) gives.
pub fn weights(kind: MixerKind, z: &[f32]) -> Vec<f32> {
    if kind.logits() {
        softmax(z)
    } else {
        z.to_vec()
    }
}

/// The reference env action of one env: the sub-policies' mean actions `actions[i]` (A
/// each), their standard deviations `sigma[i]` (A each; used by `product` only) and the
/// mixer's action `z` (N entries, inside its bounds). f64 inside.
pub fn mix_one(kind: MixerKind, actions: &[Vec<f32>], sigma: &[Vec<f32>], z: &[f32]) -> Vec<f32> {
    let n = actions.len();
    let a = actions.first().map_or(0, |x| x.len());
    let w = weights(kind, z);
    (0..a)
        .map(|j| match kind {
            MixerKind::Linear => {
                (0..n).map(|i| (w[i] * actions[i][j]) as f64).sum::<f64>() / n as f64
            }
            MixerKind::Convex | MixerKind::Gated => (0..n)
                .map(|i| w[i] as f64 * actions[i][j] as f64)
                .sum::<f64>(),
            MixerKind::Product => {
                let p: Vec<f64> = (0..n)
                    .map(|i| w[i] as f64 / (sigma[i][j] as f64).powi(2))
                    .collect();
                (0..n).map(|i| p[i] * actions[i][j] as f64).sum::<f64>() / p.iter().sum::<f64>()
            }
        } as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_bad_ones_are_named() {
        assert_eq!(
            MixerKind::parse_list("linear,convex,gated,product").unwrap(),
            MixerKind::ALL.to_vec()
        );
        assert_eq!(MixerKind::parse_list("all").unwrap().len(), 4);
        assert_eq!(
            MixerKind::parse_list(" gated ").unwrap(),
            vec![MixerKind::Gated]
        );
        let e = MixerKind::parse_list("linear,bogus")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus") && e.contains("mixer"), "{e}");
        let e = MixerKind::parse_list("convex,convex")
            .unwrap_err()
            .to_string();
        assert!(e.contains("twice"), "{e}");
        assert!(MixerKind::parse_list("").is_err());
    }

    #[test]
    fn each_formula_against_a_hand_computation() {
        let actions = vec![vec![1.0, -1.0], vec![0.5, 0.0], vec![-0.5, 1.0]];
        let sigma = vec![vec![1.0, 0.5], vec![0.5, 0.5], vec![2.0, 1.0]];
        // linear: (1/3)·(2·π₀ + 0·π₁ + 1·π₂) = ((2 − 0.5)/3, (−2 + 1)/3).
        let a = mix_one(MixerKind::Linear, &actions, &sigma, &[2.0, 0.0, 1.0]);
        assert!(
            (a[0] - 0.5).abs() < 1e-6 && (a[1] + 1.0 / 3.0).abs() < 1e-6,
            "{a:?}"
        );
        // w = N·e₁ picks π₁ exactly.
        assert_eq!(
            mix_one(MixerKind::Linear, &actions, &sigma, &[0.0, 3.0, 0.0]),
            vec![0.5, 0.0]
        );
        // convex with z = (ln 1, ln 2, ln 1): w = (1/4, 1/2, 1/4).
        let z = [0.0, 2f32.ln(), 0.0];
        let w = weights(MixerKind::Convex, &z);
        assert!((w[0] - 0.25).abs() < 1e-6 && (w[1] - 0.5).abs() < 1e-6);
        let a = mix_one(MixerKind::Convex, &actions, &sigma, &z);
        // (0.25 + 0.25 − 0.125, −0.25 + 0 + 0.25)
        assert!((a[0] - 0.375).abs() < 1e-6 && a[1].abs() < 1e-6, "{a:?}");
        assert_eq!(a, mix_one(MixerKind::Gated, &actions, &sigma, &z));
        // product, same weights: entry 0 precisions w/σ² = (0.25, 2, 0.0625), sum 2.3125;
        // mean (0.25·1 + 2·0.5 − 0.0625·0.5)/2.3125.
        let a = mix_one(MixerKind::Product, &actions, &sigma, &z);
        let want0 = (0.25 + 1.0 - 0.03125) / 2.3125;
        // entry 1: (1, 2, 0.25), sum 3.25; (−1 + 0 + 0.25)/3.25.
        let want1 = -0.75 / 3.25;
        assert!(
            (a[0] - want0).abs() < 1e-6 && (a[1] - want1).abs() < 1e-6,
            "{a:?}"
        );
        // Equal σ: the product is the convex blend.
        let same = vec![vec![0.7, 0.7]; 3];
        let p = mix_one(MixerKind::Product, &actions, &same, &z);
        let c = mix_one(MixerKind::Convex, &actions, &same, &z);
        assert!(p.iter().zip(&c).all(|(x, y)| (x - y).abs() < 1e-6));
    }

    #[test]
    fn convex_weights_sum_to_one_and_stay_in_the_hull() {
        let actions = vec![
            vec![0.9, -0.2, 0.4],
            vec![-0.3, 0.8, 0.1],
            vec![0.2, 0.2, -0.9],
        ];
        let sigma = vec![
            vec![0.3, 1.0, 0.6],
            vec![0.8, 0.2, 0.5],
            vec![1.2, 0.9, 0.1],
        ];
        for k in 0..200 {
            let z: Vec<f32> = (0..3)
                .map(|i| ((k * 7 + i * 13) % 17) as f32 / 17.0 * 2.0 * LOGIT_BOUND - LOGIT_BOUND)
                .collect();
            let w = weights(MixerKind::Convex, &z);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{w:?}");
            assert!(w.iter().all(|&x| x > 0.0));
            for kind in [MixerKind::Convex, MixerKind::Gated, MixerKind::Product] {
                let a = mix_one(kind, &actions, &sigma, &z);
                for j in 0..3 {
                    let lo = actions.iter().map(|x| x[j]).fold(f32::INFINITY, f32::min);
                    let hi = actions
                        .iter()
                        .map(|x| x[j])
                        .fold(f32::NEG_INFINITY, f32::max);
                    assert!(a[j] >= lo - 1e-6 && a[j] <= hi + 1e-6, "{kind}: {a:?}");
                }
            }
        }
        // At the bound one weight takes nearly everything.
        let w = weights(
            MixerKind::Convex,
            &[LOGIT_BOUND, -LOGIT_BOUND, -LOGIT_BOUND],
        );
        assert!(w[0] > 0.999, "{w:?}");
    }
}
