//! The PPO loss pieces on burn tensors: clipped surrogate, clipped value loss, and the
//! diagnostics (approximate KL, clip fraction). The entropy bonus comes from
//! [`ActorCritic::evaluate`](crate::ppo::model::ActorCritic::evaluate).

use burn::tensor::Tensor;

/// −E[min(r·A, clip(r, 1 ± ε)·A)] with r = exp(log π_new − log π_old).
pub fn policy_loss(
    new_logp: Tensor<1>,
    old_logp: Tensor<1>,
    adv: Tensor<1>,
    clip: f32,
) -> Tensor<1> {
    let ratio = (new_logp - old_logp).exp();
    let pg1 = adv.clone().neg() * ratio.clone();
    let pg2 = adv.neg() * ratio.clamp(1.0 - clip, 1.0 + clip);
    pg1.max_pair(pg2).mean()
}

/// ½·E[max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²)] when `clipped`, else ½·E[(V − R)²].
pub fn value_loss(
    value: Tensor<1>,
    old_value: Tensor<1>,
    returns: Tensor<1>,
    clip: f32,
    clipped: bool,
) -> Tensor<1> {
    let unclipped = (value.clone() - returns.clone()).square();
    let loss = if clipped {
        let v_clip = old_value.clone() + (value - old_value).clamp(-clip, clip);
        unclipped.max_pair((v_clip - returns).square())
    } else {
        unclipped
    };
    loss.mean().mul_scalar(0.5)
}

/// Advantages scaled to zero mean and unit (sample) std, as CleanRL does per minibatch.
pub fn normalize_advantages(adv: Tensor<1>) -> Tensor<1> {
    let n = adv.dims()[0];
    let mean = adv.clone().mean();
    let centred = adv - mean.expand([n]);
    let var = centred
        .clone()
        .square()
        .sum()
        .div_scalar((n.max(2) - 1) as f32);
    centred / var.sqrt().add_scalar(1e-8).expand([n])
}

/// (approx-KL E[(r − 1) − log r], clip fraction E[|r − 1| > ε]).
pub fn diagnostics(new_logp: Tensor<1>, old_logp: Tensor<1>, clip: f32) -> (Tensor<1>, Tensor<1>) {
    let log_ratio = new_logp - old_logp;
    let ratio = log_ratio.clone().exp();
    let kl = (ratio.clone().sub_scalar(1.0) - log_ratio).mean();
    let clipped = ratio
        .sub_scalar(1.0)
        .abs()
        .greater_elem(clip)
        .float()
        .mean();
    (kl, clipped)
}
